"""What the mission service keeps of the missions it ran: nothing of one that ended once its
robots are on the next (issue 38: memory flat over months of daily patrols). The pure rule on
the core; the records' Foxglove channels, made once and used again (the SDK never gives back
what a channel holds); then a short soak of the whole service over a loopback Zenoh bus; the
long soak is ``tools/soak_missions.py`` (figures in BENCHMARKS.md)."""

from __future__ import annotations

import gc
import json
import os
import threading
import time
import tracemalloc
from dataclasses import replace

import pytest

from mission.planning.plan import plan_site
from mission.service.client import request_mission
from mission.site.loading import load_site
from tests.coreloop import CoreLoop
from tests.running import serving, wait_for
from tests.sites import make_site


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("memory"), points=4, robots=2))


def mentions(core, mission: str) -> list[str]:
    """Where the core or one of its parts still names ``mission``: a key of one of their tables
    (the mission itself, or a tuple beginning with it), or a robot's progress."""
    found = []
    for owner, name in [(core, "core"), *((getattr(core, p), p) for p in ("passage", "findings", "operator", "trust", "losses", "updates"))]:
        for attr, value in vars(owner).items():
            if isinstance(value, (dict, set)) and any(k == mission or (isinstance(k, tuple) and k and k[0] == mission) for k in value):
                found.append(f"{name}.{attr}")
    found += [f"progress[{rid}]" for rid, p in core.progress.items() if p.mission == mission]
    return found


def test_the_core_holds_nothing_of_a_mission_once_its_robots_are_on_the_next(site):
    base = plan_site(site)
    horizon = max(rp.duration_s for rp in base.robots) * 3 + 60.0
    loop = CoreLoop(site, replace(base, mission_id="m1"))
    assert loop.run(horizon)
    first = loop.core.holds()
    # ended, and its robots' progress still names it: a late state of it is still told apart
    assert "m1" in loop.core.ended and "m1" in loop.core.plans and mentions(loop.core, "m1")
    for k in range(2, 6):
        for _ in range(25):  # (the robots' last states, as they settle at home)
            loop.step(0.2)
        loop.next_mission(replace(base, mission_id=f"m{k}"))
        assert mentions(loop.core, f"m{k - 1}") == []  # forgotten as its robots took the next one
        assert loop.run(loop.t + horizon), f"m{k} did not end"
        assert loop.core.holds() == first  # one mission's worth, however many ran
    assert [d.status for d in loop.of_kind(type(loop.ended()))] == ["finished"] * 5


def test_an_ended_mission_forgotten_takes_no_update_and_says_so(site):
    from mission.errors import RequestError

    base = plan_site(site)
    loop = CoreLoop(site, replace(base, mission_id="m1"))
    assert loop.run(max(rp.duration_s for rp in base.robots) * 3 + 60.0)
    loop.step(5.0)
    loop.next_mission(replace(base, mission_id="m2"))
    with pytest.raises(RequestError, match="unknown mission_id 'm1': no such mission is running"):
        loop.core.updates.begin("m1", "all", "all")


SCHEMA = {"type": "object", "properties": {"n": {"type": "integer"}}}


def _write(rec, topics, n: int, schema=SCHEMA) -> dict[str, int]:
    """One message ``{"n": n}`` on each topic; topic -> the id of the SDK channel it went on."""
    for t in topics:
        rec.write(t, json.dumps({"n": n}).encode(), "patrol.N", schema)
    return {t: rec.channel(t, None).id() for t in topics}


def _held_in(path) -> list[tuple[str, int]]:
    from transport.record import read

    return [(topic, json.loads(data)["n"]) for topic, _schema, _t, data in read(path).messages]


def test_records_one_after_another_use_the_channels_of_those_before(tmp_path):
    """The Foxglove SDK keeps every channel it ever made, with its schema's bytes, closed or not:
    a service that made new channels for every mission's record grew some 80 kB a mission. A
    record closed gives its channels to the next; each file still holds only its own messages
    and channels."""
    from transport.record import Recorder, read

    ids = []
    for k, topics in enumerate([("a", "b"), ("b", "c"), ("a", "b", "c"), ("c",)]):
        rec = Recorder(tmp_path / f"r{k}.mcap")
        ids.append(_write(rec, topics, k))
        rec.close()
        assert _held_in(tmp_path / f"r{k}.mcap") == [(t, k) for t in topics]
        assert sorted(read(tmp_path / f"r{k}.mcap").channels) == sorted(topics)
    assert ids[2] == {**ids[0], **ids[1]} and ids[3] == {"c": ids[1]["c"]}  # no channel made twice


def test_records_open_at_once_each_have_their_own_channels(tmp_path):
    from transport.record import Recorder

    one, two = Recorder(tmp_path / "one.mcap"), Recorder(tmp_path / "two.mcap")
    ids_one, ids_two = _write(one, ("a",), 1), _write(two, ("a",), 2)
    _write(one, ("a",), 11)
    two.close()
    three = Recorder(tmp_path / "three.mcap")  # (two's channels, while one still writes to its own)
    assert _write(three, ("a",), 3) == ids_two != ids_one
    _write(one, ("a",), 12)
    one.close(), three.close()
    assert _held_in(tmp_path / "one.mcap") == [("a", 1), ("a", 11), ("a", 12)]
    assert _held_in(tmp_path / "two.mcap") == [("a", 2)] and _held_in(tmp_path / "three.mcap") == [("a", 3)]


def test_a_topic_with_another_schema_gets_a_channel_of_its_own(tmp_path):
    from transport.record import Recorder, read

    first = Recorder(tmp_path / "first.mcap")
    before = _write(first, ("a",), 1)
    first.close()
    other = {"type": "object", "properties": {"n": {"type": "number"}}}
    second = Recorder(tmp_path / "second.mcap")
    assert _write(second, ("a",), 2, schema=other) != before
    second.close()
    assert json.loads(read(tmp_path / "second.mcap").channels["a"][3]) == other
    assert _held_in(tmp_path / "second.mcap") == [("a", 2)]


MISSIONS, WARM = 12, 4  # missions run, and those before the counts are taken as the baseline
BYTES_PER_MISSION = 100_000  # the most the service's Python heap (tracemalloc) may grow a mission, on average after the warm-up


def _held() -> tuple[int, int, int, int]:
    """(threads, open file descriptors, bytes allocated since tracemalloc started and still held,
    Foxglove channels the SDK keeps) of this process now."""
    from foxglove import channel as sdk

    gc.collect()
    return threading.active_count(), len(os.listdir("/proc/self/fd")), tracemalloc.get_traced_memory()[0], len(sdk._channels_by_id)


@pytest.mark.long(29)
def test_missions_back_to_back_leave_threads_fds_and_objects_flat(site, tmp_path):
    """The whole service and two simulated robots over a loopback bus: ``MISSIONS`` short
    missions back to back. After the warm-up the core holds one mission's worth, what Python
    allocated and still holds grows by no more than ``BYTES_PER_MISSION`` a mission on average
    (a mission's plan and ledger kept were about 300 kB here), the Foxglove SDK holds no more
    channels (20 a mission's record made), and the threads and file descriptors stay as they
    were (within one made once, late)."""
    points = [p.id for p in site.config.inspection][:2]
    samples, holds = [], []
    if tracemalloc.is_tracing():
        pytest.skip("tracemalloc is on already: the growth would not be this test's alone")
    with serving(site, records_dir=tmp_path / "records") as (bus, service, _robots, _):
        client = bus.open()
        time.sleep(0.3)
        for k in range(1, MISSIONS + 1):
            mid = request_mission(client, site.config.site, {"points": points, "robots": "all"})["mission_id"]
            assert service.wait_finished(mid, 60.0), f"mission {k} did not finish"
            wait_for(lambda: mid in service.core.ended and not service.busy("all"), what=f"mission {k}'s end")
            wait_for(lambda: not [t for t in threading.enumerate() if t.name in ("replan", "blocked", "queued")], what="threads aside")
            with service.lock:
                holds.append(service.core.holds())
            assert service.recorder.logs == {} and service.dispatcher.updating == {}
            if k == WARM - 1:  # (a mission traced before the first sample: what the first allocates once is not counted as growth)
                tracemalloc.start(1)
            if k >= WARM:
                samples.append(_held())
    tracemalloc.stop()
    threads, fds, held, channels = zip(*samples)
    assert all(h == holds[0] for h in holds[1:]), holds
    assert channels[-1] == channels[0], channels  # (the records' channels made once, whatever the missions)
    assert (held[-1] - held[0]) / (len(held) - 1) < BYTES_PER_MISSION, held
    # (one thread or socket made once, late, on a busy machine is no leak; one a mission would be one more every sample)
    assert max(threads) - min(threads) <= 1 and threads[-1] - threads[0] <= 1, threads
    assert max(fds) - min(fds) <= 1 and fds[-1] - fds[0] <= 1, fds
