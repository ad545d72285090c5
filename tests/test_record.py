"""Mission records: a real mission recorded to MCAP, read back with the mcap reader, validated
(Foxglove schemas), audited, tampered with, truncated and recovered, replayed."""

from __future__ import annotations

import json
import shutil
import threading
import time

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from mission.audit import audit
from mission.cli import main
from mission.config import load_site
from tests.conftest import data_dir
from tests.running import Bus, mission
from tests.sites import make_site
from transport.record import read, recover


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    return load_site(make_site(tmp_path_factory.mktemp("rec"), points=4, robots=2))


@pytest.fixture(scope="module")
def record(site, tmp_path_factory):
    """A finished mission of two robots, recorded by the service."""
    records = tmp_path_factory.mktemp("missions")
    with mission(site, records_dir=records) as (_bus, service, _robots, reply, _):
        assert service.wait_finished(reply["mission_id"], 60.0)
        time.sleep(0.3)
    (path,) = records.rglob("*.mcap")
    assert path.name == f"{reply['mission_id']}.mcap" and path.parent.name == time.strftime("%Y-%m-%d", time.gmtime())
    return path


def test_record_reads_back_with_the_mcap_reader(record):
    with open(record, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        for c in summary.channels.values():
            assert c.message_encoding == "json" and schemas[c.schema_id].encoding == "jsonschema"
        names = {schemas[c.schema_id].name for c in summary.channels.values()}
        assert {"foxglove.Grid", "foxglove.SceneUpdate", "foxglove.PoseInFrame", "foxglove.FrameTransform",
                "patrol.Order", "patrol.State", "patrol.TrajectoryMessage", "patrol.Plan", "patrol.Event"} <= names
        assert {"/map", "/routes", "/tf", "patrol/plan", "patrol/events"} <= set(topics)
        attachments = {a.name for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert {"site.yaml", "map.yaml", "map.pgm"} <= attachments
    assert metadata["inputs"]["mission_id"] == record.stem and len(metadata["digest"]["sha256"]) == 64
    assert summary.statistics.message_count == int(metadata["digest"]["messages"])


def test_foxglove_messages_are_valid(record):
    d = data_dir() / "foxglove-jsonschema"
    if not (d / "Grid.json").is_file():
        pytest.skip(f"Foxglove schemas not found in {d}")
    store = {f.name: json.loads(f.read_text()) for f in d.glob("*.json")}
    contents = read(record)
    seen = set()
    for topic, schema, _t, data in contents.messages:
        if not schema.startswith("foxglove."):
            continue
        name = schema.split(".", 1)[1]
        official = store[f"{name}.json"]
        jsonschema.validators.validator_for(official)(official).validate(json.loads(data))
        seen.add(name)
    assert seen == {"Grid", "SceneUpdate", "PoseInFrame", "FrameTransform"}


def test_audit_passes_and_reports_the_robots(record, capsys):
    report = audit(record)
    assert report.ok, report.checks
    assert [c[0] for c in report.checks] == ["complete MCAP, CRCs valid", "SHA-256 digest of messages, attachments, metadata", "signature",
                                            "plan re-computed from the inputs"]
    assert len(report.robots) == 2
    for r in report.robots:
        assert r.states > 0 and all(s.reached_s is not None for s in r.stops)
        assert r.max_deviation_m < 0.05  # the simulated robots follow the plan
    assert main(["audit", str(record), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True


def rewrite(src, dst, change):
    """Copy a record message by message, applying change(topic, data) -> data."""
    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        w = Writer(g)
        w.start()
        ids, sids = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema.id not in sids:
                sids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in ids:
                ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sids[schema.id])
            w.add_message(ids[channel.id], log_time=msg.log_time, data=change(channel.topic, msg.data), publish_time=msg.publish_time)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        w.finish()


def test_an_edited_message_is_detected(record, tmp_path):
    edited = tmp_path / "edited.mcap"
    done = []

    def change(topic, data):
        if topic.endswith("/state") and not done:
            done.append(1)
            return data.replace(b'"driving":false', b'"driving":true ') if b'"driving":false' in data else data + b" "
        return data

    rewrite(record, edited, change)
    report = audit(edited)
    assert not report.ok
    (name, passed, detail) = report.checks[1]
    assert not passed and "altered" in detail
    assert main(["audit", str(edited)]) == 1


def test_a_flipped_byte_is_detected(record, tmp_path):
    flipped = tmp_path / "flipped.mcap"
    data = bytearray(record.read_bytes())
    data[len(data) // 3] ^= 0x40
    flipped.write_bytes(bytes(data))
    report = audit(flipped)
    integrity = dict((name, passed) for name, passed, _ in report.checks[:2])
    assert not report.ok and not all(integrity.values()), report.checks


def test_truncated_file_fails_and_recovers(record, tmp_path, capsys):
    cut = tmp_path / "cut.mcap"
    data = record.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.9)])  # a crash cuts the tail: the last chunk and the summary
    report = audit(cut)
    assert not report.ok and ("incomplete" in report.checks[0][2] or "damaged" in report.checks[0][2])
    # the cut-short tail is lost: the audit says how much and fails unless the loss is accepted
    assert main(["audit", str(cut), "--recover"]) == 1
    err = capsys.readouterr().err
    assert "[FAIL] nothing lost in recovery" in err and f"of {len(data) * 9 // 10} bytes lost" in err
    assert main(["audit", str(cut), "--recover", "--accept-loss"]) == 0, capsys.readouterr().err
    recovered = tmp_path / "cut.recovered.mcap"
    again = audit(recovered, accept_loss=True)
    assert again.ok, again.checks  # the inputs and the plan come first, so they survive
    assert not audit(recovered).ok
    contents = read(recovered)
    assert contents.metadata["digest"]["recovered"] == "true"
    assert 0 < len(contents.messages) < len(read(record).messages)


def test_not_an_mcap_file(tmp_path, capsys):
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("these are not the messages you are looking for\\n")
    report = audit(bogus)
    assert not report.ok and "not an MCAP file" in report.checks[0][2]
    assert main(["audit", str(tmp_path / "absent.mcap")]) == 2


def test_replay_reaches_a_subscriber_in_order(record):
    bus = Bus()
    got = []
    lock = threading.Lock()

    def on(sample):
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes()))

    sub = bus.service_session.declare_subscriber("patrol/**", on)
    try:
        code = main(["replay", str(record), "--speed", "1000", "--settle", "1.5", "--connect", bus.endpoint])
        assert code == 0
        expected_n = sum(1 for m in read(record).messages if m[0].startswith("patrol/"))
        deadline = time.monotonic() + 10
        while len(got) < expected_n and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        sub.undeclare()
        bus.close()
    expected = sorted((m for m in read(record).messages if m[0].startswith("patrol/")), key=lambda m: m[2])
    assert got == [(t, d) for t, _s, _l, d in expected]


def test_a_record_cut_mid_mission_keeps_what_was_flushed(site, tmp_path):
    records = tmp_path / "missions"
    with mission(site, speed=5.0, records_dir=records) as (_bus, _service, _robots, reply, _):
        time.sleep(2.5)  # still running: the file is open, flushed every second
        (live,) = records.rglob("*.mcap")
        snapshot = tmp_path / "snapshot.mcap"
        shutil.copy(live, snapshot)  # what a kill would leave behind
    assert not audit(snapshot).ok
    n = recover(snapshot, tmp_path / "saved.mcap")
    contents = read(tmp_path / "saved.mcap")
    topics = [m[0] for m in contents.messages]
    assert n == len(topics) and "patrol/plan" in topics and any(t.endswith("/state") for t in topics)
    assert reply["mission_id"] == contents.metadata["inputs"]["mission_id"]


def test_max_deviation_is_the_distance_to_the_polyline():
    from mission.audit import max_deviation

    traj = {"x": [0.0, 10.0, 10.0], "y": [0.0, 0.0, 10.0]}
    assert max_deviation(traj, [5.0], [0.0]) == pytest.approx(0.0)
    assert max_deviation(traj, [5.0, 12.0], [0.3, 5.0]) == pytest.approx(2.0)
    assert max_deviation(traj, [-3.0], [-4.0]) == pytest.approx(5.0)
    assert max_deviation(traj, [], []) == 0.0
