"""Under faults and attack (issue 14), over real Zenoh on loopback with real records: poisoned and
forged states, a robot killed mid-patrol, reports lost for a while, refused updates, bad
payloads, lost or damaged state files, a full disk, rewritten and bit-flipped records."""

from __future__ import annotations

import json
import os
import random
import subprocess
import time
from pathlib import Path

import pytest

from mission.audit.check import audit
from mission.cli import main
from mission.service.client import request_mission
from mission.site.loading import load_site
from mission.errors import RequestError, StateError
from mission.audit.log import REFUSED_TOPIC
from mission.service import MissionService, parse_request
from mission.service.store import open_state
from mission.site.nodes import order_of
from tests.disks import small_tmpfs
from tests.running import GRACE_S, Bus, serving, wait_for
from tests.sites import make_site
from transport.errors import TransportError
from transport.messages import State, decode, decode_json, encode
from transport.record import read
from transport.zenoh import robot_key


@pytest.fixture(scope="module")
def site_path(tmp_path_factory):
    return make_site(tmp_path_factory.mktemp("attacks"), points=6, robots=2)


def _events(record):
    return [json.loads(d) for t, _s, _l, d in read(record).messages if t == "patrol/events"]


def _reached_ids(prog):
    return {r.id for r in prog.reached}


def test_a_poison_state_a_forged_state_and_a_killed_robot_and_the_patrol_still_ends_with_every_point(site_path, tmp_path):
    site = load_site(site_path)
    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=40.0) as (bus, service, robots, _):
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {})
        mid = reply["mission_id"]
        wait_for(lambda: service.core.progress["dog-1"].last_state is not None and service.core.progress["dog-2"].last_state is not None, 20,
                 "both robots reporting")
        attacker = bus.open()
        real = service.core.progress["dog-1"].last_state
        # a poison state on dog-1's key: a headerId of 2^62 and a timestamp at the end of time
        poison = real.model_copy(update={"headerId": 2 ** 62, "timestamp": "9999-12-31T23:59:59.999Z", "lastNodeId": "POISON"})
        attacker.put(robot_key("patrol", "dog-1", "state"), encode(poison))
        # a forged state: on dog-2's own key, claiming to be dog-1 and done with everything
        forged = real.model_copy(update={"headerId": real.headerId + 1, "lastNodeId": "dog-1:start", "lastNodeSequenceId": 999,
                                         "nodeStates": (), "edgeStates": (), "driving": False})
        attacker.put(robot_key("patrol", "dog-2", "state"), encode(forged))
        # dog-2 killed mid-patrol: its session gone at once, no goodbye
        wait_for(lambda: len(service.core.progress["dog-2"].reached) >= 1, 60, "dog-2 to reach a point")
        dog2 = robots.pop("dog-2")
        dog2._stop.set()
        dog2.session.close()
        assert service.wait_finished(mid, 120), {r: (p.reached, p.stops) for r, p in service.core.progress.items()}
        assert service.core.progress["dog-2"].lost
        # the service was never blinded: dog-1 went on being followed after the poison
        assert "POISON" not in {r.id for r in service.core.progress["dog-1"].reached}
        done = _reached_ids(service.core.progress["dog-1"]) | _reached_ids(service.core.progress["dog-2"])
        assert {p.id for p in site.config.inspection} <= done  # every point reached by one robot or the other
    row = next(m for m in open_state(records).missions() if m.id == mid)
    assert row.status == "finished", row.reason
    record = Path(row.records[0])
    refused = [json.loads(d) for t, _s, _l, d in read(record).messages if t == REFUSED_TOPIC]
    reasons = " | ".join(r["reason"] for r in refused)
    assert "absurd" in reasons and "the body names patrol/dog-1, the key is patrol/dog-2's" in reasons
    assert audit(record).ok


def test_two_robots_started_with_one_id_raise_an_alarm(site_path, tmp_path):
    from tests.running import start_robot

    site = load_site(site_path)
    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=5.0) as (bus, service, robots, _):
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {"robots": ["dog-1"]})
        twin = start_robot(bus, site, "dog-1", speed=5.0)  # a second robot configured as dog-1
        try:
            wait_for(lambda: any("two robots report as dog-1" in a for a in _alarms(records, reply["mission_id"])), 20, "the alarm")
        finally:
            twin.close()
    record = Path(next(m for m in open_state(records).missions() if m.id == reply["mission_id"]).records[0])
    assert any(e["kind"] == "alarm" and "two robots report as dog-1" in e["text"] for e in _events(record))


def _alarms(records, mission_id):
    store = open_state(records)
    try:
        return next(m for m in store.missions() if m.id == mission_id).alarms
    finally:
        store.close()


def test_reports_lost_for_a_while_still_count_and_a_refused_update_is_planned_again(site_path, tmp_path):
    site = load_site(site_path)
    records = tmp_path / "missions"
    with serving(site, records_dir=records, speed=15.0) as (bus, service, robots, _):
        time.sleep(0.3)
        client = bus.open()
        reply = request_mission(client, site.config.site, {"robots": ["dog-1"]})
        mid = reply["mission_id"]
        dog1 = robots["dog-1"]
        wait_for(lambda: len(service.core.progress["dog-1"].reached) >= 1, 60, "dog-1 at its first point")
        dog1.mute(600)  # its reports no longer reach the service; it drives on
        seen = len(service.core.progress["dog-1"].reached)
        wait_for(lambda: _last_seq(dog1) >= 2 * (seen + 2), 60, "dog-1 to pass two more points unheard")
        # an update planned from what the service last heard: its stitching node is behind the robot
        stops = [s for s in reply["robots"][0]["stops"] if not s.endswith(":start")]
        keep = stops[:-1]
        request_mission(client, site.config.site, {"mission_id": mid, "points": keep})
        wait_for(lambda: any(e.errorType == "orderUpdateError" for e in dog1.sim.errors), 20, "the robot to refuse the update")
        dog1.mute(0)  # the link is back
        wait_for(lambda: service.core.progress["dog-1"].update_id >= 2, 30, "the refused update to be planned again")
        assert service.wait_finished(mid, 90)
        assert dog1.sim.order.orderUpdateId == service.core.progress["dog-1"].update_id
        reached = [r.id for r in service.core.progress["dog-1"].reached]
        assert set(keep) <= set(reached) and stops[-1] not in reached  # nothing unheard is lost, the dropped point skipped
        assert len(reached) == len(set(reached))
    record = Path(next(m for m in open_state(records).missions() if m.id == mid).records[0])
    assert any(e["kind"] == "order refused" and "update must start at the next node" in e["text"]
               and "it had passed the node the update starts at" in e["text"] for e in _events(record))
    assert not any("rejected" in a for a in _alarms(records, mid))  # overtaken, not the robot's fault: no alarm
    assert audit(record).ok


def _last_seq(node) -> int:
    """The sequenceId of the last node the simulated robot passed (its clock, not its reports)."""
    with node._lock:
        node.sim.next_node(node.clock())
        return node.sim.last_node[1]


def test_bad_payloads_are_refused_on_their_raw_bytes(site_path):
    with pytest.raises(TransportError, match="more than the"):
        parse_request(b" " * (5 * 1024 * 1024))  # whitespace is not an empty request
    with pytest.raises(TransportError, match="not valid JSON"):
        parse_request(b"   ")
    assert parse_request(b"") == {"points": "all", "robots": "all"}
    with pytest.raises(TransportError, match="out of range"):
        decode_json(b'{"x": 1e999}')
    site = load_site(site_path)
    with serving(site) as (bus, service, robots, _):
        time.sleep(0.3)
        st = service.core.progress["dog-1"].last_state or wait_for(lambda: service.core.progress["dog-1"].last_state, 10, "a state")
        text = encode(st).decode().replace('"x":', '"x":1e999,"_x":', 1)
        with pytest.raises(TransportError):
            decode(State, text.encode())
        with pytest.raises(TransportError):
            decode(State, encode(st) + b" " * (300 * 1024))  # a state of 300 kB
        with pytest.raises(Exception) as info:
            request_mission(bus.open(), site.config.site, {"points": ["NO-SUCH-POINT"]})
        assert "NO-SUCH-POINT" in str(info.value) and str(site_path) not in str(info.value) and "site test-site" in str(info.value)
        # a request whose caller gave up before it was planned is not carried out
        with pytest.raises(RequestError, match="dropped unplanned"):
            service.handle(json.dumps({"robots": ["dog-1"], "timeout_s": 1.0}).encode(), waited_s=2.0)
        assert not service.busy(["dog-1"])


def test_a_lost_or_damaged_state_file_is_refused_unless_starting_afresh(site_path, tmp_path):
    site = load_site(site_path)
    records = tmp_path / "missions"
    with serving(site, records_dir=records) as (bus, service, robots, _):
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {"robots": ["dog-1"]})
        assert service.wait_finished(reply["mission_id"], 60)
    state = records / "state.sqlite"
    for damage, says in ((lambda: state.write_bytes(b""), "empty"),
                         (lambda: state.write_bytes(b"SQLite format 3\0" + os.urandom(8192)), "damaged"),
                         (lambda: state.unlink(missing_ok=True), "not in the state file")):
        for suffix in ("-wal", "-shm"):
            Path(str(state) + suffix).unlink(missing_ok=True)
        damage()
        with pytest.raises(StateError, match=says):
            open_state(records)
        fresh = open_state(records, fresh=True)  # told to start afresh: the old file is kept aside
        assert fresh.missions() == []
        fresh.close()
        for suffix in ("", "-wal", "-shm"):
            Path(str(state) + suffix).unlink(missing_ok=True)
        # (the records are back to unknown for the next round)
    assert list(records.glob("state.sqlite.*.old"))


def test_the_service_refuses_to_start_on_a_full_disk_and_a_disk_filling_up_stops_only_the_record(site_path, tmp_path):
    mnt = small_tmpfs(tmp_path / "small", "64m")
    try:
        site = load_site(site_path)
        (mnt / "filler").write_bytes(b"\0" * (30 * 1024 * 1024))
        bus = Bus()
        try:
            with pytest.raises(StateError, match="MB free on its disk"):
                MissionService(site, bus.service_session, records_dir=mnt / "missions")
        finally:
            bus.close()
        (mnt / "filler").unlink()
        with serving(site, records_dir=mnt / "missions") as (bus, service, robots, _):
            time.sleep(0.3)
            with open(mnt / "filler", "wb") as f:  # the disk fills up, all but a few kB
                try:
                    while True:
                        f.write(b"\0" * 65536)
                except OSError:
                    pass
            reply = request_mission(bus.open(), site.config.site, {})
            wait_for(lambda: all(_reached_ids(service.core.progress[r]) for r in ("dog-1", "dog-2")), 30, "progress on a full disk")
            assert service.state.failing  # nothing could be written, and still the robots are followed
            (mnt / "filler").unlink()  # room again: what was kept in memory goes in
            assert service.wait_finished(reply["mission_id"], 60)
            assert not service.state.failing
        row = next(m for m in open_state(mnt / "missions").missions() if m.id == reply["mission_id"])
        assert row.status == "finished" and any("recording of" in a and "stopped" in a for a in row.alarms), row
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


@pytest.fixture(scope="module")
def signed_record(site_path, tmp_path_factory):
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    from transport.secure import make_signing_key

    folder = tmp_path_factory.mktemp("signed")
    key_path, pub_path = make_signing_key(folder / "keys")
    site = load_site(site_path)
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=folder / "missions", lost_grace_s=GRACE_S,
                             signing_key=load_pem_private_key(key_path.read_bytes(), password=None))
    from tests.running import start_robot

    robot = start_robot(bus, site, "dog-1")
    try:
        time.sleep(0.3)
        reply = request_mission(bus.open(), site.config.site, {"robots": ["dog-1"]})
        assert service.wait_finished(reply["mission_id"], 60)
    finally:
        robot.close()
        service.close()
        bus.close()
    return next((folder / "missions").rglob("*.mcap")), pub_path


def _rewrite(src: Path, dst: Path, edit) -> None:
    """Rewrite a record as a forger would: every message through ``edit(index, message)`` (None
    drops it), the digest recomputed (sha256, count, metadata), the rest as it was."""
    from mcap.writer import Writer

    from transport.record import RecordContents, digest_of, metadata_digest

    c = read(src)
    kept = [m for m in (edit(i, m) for i, m in enumerate(c.messages)) if m is not None]
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start()
        sid, cid = {}, {}
        for topic, schema, _t, _d in kept:
            if schema not in sid:
                sid[schema] = w.register_schema(schema, "jsonschema", b"{}")
            if topic not in cid:
                cid[topic] = w.register_channel(topic, "json", sid[schema])
        for topic, _schema, t, data in kept:
            w.add_message(cid[topic], log_time=t, data=data, publish_time=t)
        for name, data in c.attachments.items():
            w.add_attachment(create_time=0, log_time=0, name=name, media_type="application/octet-stream", data=data)
        meta = dict(c.metadata)
        digest = dict(meta.pop("digest"))
        digest["sha256"] = digest_of(RecordContents(messages=kept))
        digest["messages"] = str(len(kept))
        digest["metadata_sha256"] = metadata_digest(meta)
        for name, m in meta.items():
            w.add_metadata(name, m)
        w.add_metadata("digest", digest)
        w.finish()


def test_a_rewritten_record_with_its_digest_recomputed_fails_on_its_signature(signed_record, tmp_path, capsys):
    record, pub = signed_record
    report = audit(record)
    assert report.ok and "signature valid" in dict((n, d) for n, _p, d in report.checks)["signature"]
    assert main(["audit", str(record), "--public-key", str(pub)]) == 0
    capsys.readouterr()
    states = [i for i, m in enumerate(read(record).messages) if m[0].endswith("/state")]
    drop = set(states[::2])

    def edit(i, m):  # half of dog-1's states deleted, a position moved 5 m
        if i in drop:
            return None
        topic, schema, t, data = m
        if topic.endswith("/state"):
            doc = json.loads(data)
            if doc.get("agvPosition"):
                doc["agvPosition"]["x"] += 5.0
            data = json.dumps(doc).encode()
        return topic, schema, t, data

    forged = tmp_path / "forged.mcap"
    _rewrite(record, forged, edit)
    report = audit(forged)
    checks = {n: (p, d) for n, p, d in report.checks}
    assert checks["SHA-256 digest of messages, attachments, metadata"][0]  # the forger recomputed it ...
    assert not checks["signature"][0] and "altered" in checks["signature"][1]  # ... but cannot sign it
    assert not report.ok
    # the signature stripped: without a trusted key the audit says "not signed", with one it fails
    stripped = tmp_path / "stripped.mcap"

    def keep(_i, m):
        return m

    _rewrite(record, stripped, keep)
    _strip_signature(stripped)
    assert dict((n, d) for n, _p, d in audit(stripped).checks)["signature"] == "not signed"
    assert main(["audit", str(stripped), "--public-key", str(pub)]) == 1
    # the metadata are covered too: the recorded site digest changed
    meta_forged = tmp_path / "meta.mcap"
    _rewrite(record, meta_forged, keep)
    _edit_inputs(meta_forged)
    assert not audit(meta_forged).ok


def _strip_signature(path: Path) -> None:
    _copy_metadata(path, lambda name, m: None if name == "signature" else m)


def _edit_inputs(path: Path) -> None:
    _copy_metadata(path, lambda name, m: {**m, "site_sha256": "0" * 64} if name == "inputs" else m)


def _copy_metadata(path: Path, edit) -> None:
    from mcap.writer import Writer

    c = read(path)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f)
        w.start()
        sid, cid = {}, {}
        for topic, schema, t, data in c.messages:
            sid.setdefault(schema, w.register_schema(schema, "jsonschema", b"{}"))
            cid.setdefault(topic, w.register_channel(topic, "json", sid[schema]))
            w.add_message(cid[topic], log_time=t, data=data, publish_time=t)
        for name, data in c.attachments.items():
            w.add_attachment(create_time=0, log_time=0, name=name, media_type="application/octet-stream", data=data)
        for name, m in c.metadata.items():
            m = edit(name, m)
            if m is not None:
                w.add_metadata(name, m)
        w.finish()
    tmp.replace(path)


def test_random_bit_flips_are_each_a_failed_check_never_a_traceback(signed_record, tmp_path):
    record, _pub = signed_record
    data = bytearray(record.read_bytes())
    rng = random.Random(7)
    flipped = tmp_path / "flipped.mcap"
    missed = []
    for k in range(150):
        pos = rng.randrange(len(data))
        bit = 1 << rng.randrange(8)
        data[pos] ^= bit
        flipped.write_bytes(bytes(data))
        data[pos] ^= bit
        report = audit(flipped)  # never raises
        if report.ok:
            missed.append(pos)
    assert missed == [], f"flips at bytes {missed} of {len(data)} went unnoticed"


def test_a_flood_of_requests_is_bounded_and_never_starves_the_states(site_path):
    from mission.service import REQUEST_QUEUE

    site = load_site(site_path)
    with serving(site, speed=2.0) as (bus, service, robots, _):
        time.sleep(0.3)
        client = bus.open()
        mid = request_mission(client, site.config.site, {})["mission_id"]
        wait_for(lambda: all((st := service.core.progress[r].last_state) is not None and st.orderId == order_of(mid, r) and st.nodeStates
                             for r in ("dog-1", "dog-2")), 20, "both robots on the mission (so every update is planned)")
        points = [p.id for p in site.config.inspection]

        def reports():  # (states on events and heartbeats, positions between them: what the robots sent, what the service took)
            sent = sum(n.sim.header_id + n.visualization_header for n in robots.values())
            return sent, service.counts["states"] + service.counts["visualizations"]

        sent0, before = reports()
        # 200 route updates at once, each planned (slow), their callers waiting 3 s at most
        pending = [client.get(f"patrol/{site.config.site}/missions",
                              payload=json.dumps({"mission_id": mid, "points": points[: 1 + k % len(points)], "timeout_s": 3.0}), timeout=3.0)
                   for k in range(200)]
        time.sleep(1.0)
        sent1, after = reports()
        during = after - before  # states and positions are handled while the flood waits
        # Then the worker is held before its next answer, as one long plan would hold it: every
        # request still queued waits longer than its caller does (no race with how fast plans are)
        held = service.requests._answering
        held.acquire()
        try:
            held_at, left = time.monotonic(), service.requests.queue.qsize()
            answers = []
            for replies in pending:
                for reply in replies:
                    answers.append(reply.ok.payload.to_bytes().decode() if reply.ok is not None else reply.err.payload.to_bytes().decode())
            time.sleep(max(0.0, held_at + 3.1 - time.monotonic()))
        finally:
            held.release()
        assert left >= 1, "the flood was planned within a second: nothing left to expire"
        busy = sum("the service is busy" in a for a in answers)
        assert sent1 - sent0 >= 6 and during >= sent1 - sent0 - 3, (sent1 - sent0, during)  # never blocked behind the requests
        assert busy >= 200 - REQUEST_QUEUE - 5, (busy, answers[:3])  # the queue holds REQUEST_QUEUE, the rest refused at once
        wait_for(lambda: service.requests.queue.empty(), 60, "the queue to drain")
        assert service.counts["errors"] >= busy
        # those whose callers had given up were not carried out
        assert service.counts["expired"] >= left, (left, service.counts)
        assert service.counts["requests"] == 201  # every one answered or counted, none lost
