"""Mission records: a real mission recorded to MCAP, read back with the mcap reader, validated
(Foxglove schemas), audited, tampered with, truncated and recovered, replayed."""

from __future__ import annotations

import json
import shutil
import threading
import time

from pathlib import Path

import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.decoder import DecoderFactory

from mission.audit.check import audit
from mission.cli import main
from mission.site.loading import load_site
from tests.running import Bus, mission
from tests.sites import make_site
from transport.errors import TransportError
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


FOXGLOVE = {"/map": "foxglove.Grid", "/routes": "foxglove.SceneUpdate", "/zones": "foxglove.SceneUpdate", "/tf": "foxglove.FrameTransform"}
OLD_RECORD = Path(__file__).parents[1] / "data" / "v0-record.mcap"  # written by 0.1.0 before the SDK: Foxglove channels in JSON


def test_record_reads_back_with_the_mcap_reader(record):
    with open(record, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic: (c.message_encoding, summary.schemas[c.schema_id]) for c in summary.channels.values()}
        attachments = {a.name for a in reader.iter_attachments()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    for topic, name in FOXGLOVE.items():  # Foxglove's channels: protobuf with the official schemas
        encoding, schema = topics[topic]
        assert (encoding, schema.encoding, schema.name) == ("protobuf", "protobuf", name)
    poses = [t for t in topics if t.startswith("/robots/")]
    assert len(poses) == 2 and all(topics[t][1].name == "foxglove.PoseInFrame" for t in poses)
    ours = {t: v for t, v in topics.items() if t.startswith("patrol/")}
    assert {"patrol/plan", "patrol/events"} <= set(ours)
    for encoding, schema in ours.values():  # ours and VDA 5050's: JSON with a JSON schema
        assert (encoding, schema.encoding) == ("json", "jsonschema") and schema.name.startswith("patrol.")
        json.loads(schema.data)
    assert {"patrol.Order", "patrol.State", "patrol.TrajectoryMessage", "patrol.Plan", "patrol.Event"} <= {s.name for _e, s in ours.values()}
    assert {"site.yaml", "map.yaml", "map.pgm"} <= attachments
    assert metadata["inputs"]["mission_id"] == record.stem and len(metadata["digest"]["sha256"]) == 64
    assert summary.statistics.message_count == int(metadata["digest"]["messages"])


def test_every_channel_decodes_and_says_what_happened(record, site):
    """Every message decodes (protobuf by its schema, JSON); the map is the site's map, each
    reported pose is the pose of the state recorded just before it, the routes and the robots'
    frames are there."""
    grids, poses, states, frames, entities = [], [], {}, set(), set()
    with open(record, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory(), JsonDecoders()])
        for _schema, channel, _msg, decoded in reader.iter_decoded_messages(log_time_order=False):
            if channel.topic.endswith("/state"):
                states[decoded["serialNumber"]] = decoded["agvPosition"]
            elif channel.topic == "/map":
                grids.append(decoded)
            elif channel.topic == "/tf":
                frames.add((decoded.parent_frame_id, decoded.child_frame_id))
            elif channel.topic == "/routes":
                entities.update(e.id for e in decoded.entities)
            elif channel.topic.startswith("/robots/"):
                poses.append((channel.topic.split("/")[2], decoded.pose.position.x, decoded.pose.position.y))
    (grid,) = grids
    rows = len(grid.data) // grid.column_count
    assert (grid.column_count, rows) == (site.grid.occ.shape[1], site.grid.occ.shape[0])
    assert grid.data.count(100) == int(site.grid.occ.sum()) and abs(grid.cell_size.x - site.grid.resolution) < 1e-12
    assert {("world", "map"), ("map", "dog-1"), ("map", "dog-2")} <= frames
    assert entities == {"route/dog-1", "route/dog-2"}
    assert len(poses) > 10 and {p[0] for p in poses} == {"dog-1", "dog-2"}
    last = {robot: (x, y) for robot, x, y in poses}
    for robot, (x, y) in last.items():  # the last pose recorded is the last state's position
        assert abs(states[robot]["x"] - x) < 1e-9 and abs(states[robot]["y"] - y) < 1e-9


class JsonDecoders(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        return json.loads if message_encoding == "json" else None


def test_a_record_from_before_the_sdk_still_audits_and_replays(tmp_path):
    """0.1.0 wrote Foxglove's channels as JSON: such a record still passes every check of the
    file (CRCs, digest, signature), a bit flipped in it is still caught, it replays to a live view
    unchanged, and its plan is to be re-computed with 0.1.0: 0.2.0 orders differently, so the
    audit skips that check, says how, and passes (``--strict`` fails it); a changed byte fails."""
    report = audit(OLD_RECORD)
    checks = {name: (ok, detail) for name, ok, detail in report.checks}
    assert checks["complete MCAP, CRCs valid"][0] and checks["SHA-256 digest of messages, attachments, metadata"][0]
    assert checks["signature"][0]
    # the re-plan is skipped, naming the version and how to install it; everything else is checked, and the audit passes
    passed, why = checks["plan re-computed from the inputs"]
    assert passed and report.skipped == ["plan re-computed from the inputs"] and report.ok
    assert "recorded with version 0.1.0, this is 0.2.0" in why and "git worktree add ../patrol-0.1.0 v0.1.0" in why and "pip install" in why
    assert checks["robots followed their plans"][0]
    assert {r.robot for r in report.robots} == {"dog-1", "dog-2"} and all(s.reached_s is not None for r in report.robots for s in r.stops)
    assert all(r.states > 0 and r.max_deviation_m < 0.5 for r in report.robots)
    assert main(["audit", str(OLD_RECORD)]) == 0 and main(["audit", str(OLD_RECORD), "--strict"]) == 1
    # one byte of one message changed: the audit fails
    contents = read(OLD_RECORD)
    assert contents.channels["/map"][:3] == ("json", "foxglove.Grid", "jsonschema")
    edited = tmp_path / "edited.mcap"
    rewrite(OLD_RECORD, edited, lambda topic, data: data.replace(b'"x":', b'"x": ') if topic == "/map" else data)
    assert not dict((name, ok) for name, ok, _ in audit(edited).checks)["SHA-256 digest of messages, attachments, metadata"]
    assert main(["audit", str(edited)]) == 1
    # a record that names no version is not skipped: its re-plan check fails
    unversioned = tmp_path / "unversioned.mcap"
    rewrite(OLD_RECORD, unversioned, lambda _t, data: data,
            lambda name, m: {k: v for k, v in m.items() if k != "version"} if name == "inputs" else m)
    passed, why = dict((n, (ok, d)) for n, ok, d in audit(unversioned).checks)["plan re-computed from the inputs"]
    assert not passed and "names no version" in why


def test_audit_passes_and_reports_the_robots(record, capsys):
    report = audit(record)
    assert report.ok, report.checks
    assert [c[0] for c in report.checks] == ["complete MCAP, CRCs valid", "SHA-256 digest of messages, attachments, metadata", "signature",
                                            "plan re-computed from the inputs", "readings graded as recorded", "robots followed their plans"]
    assert len(report.robots) == 2
    for r in report.robots:
        assert r.states > 0 and all(s.reached_s is not None for s in r.stops)
        assert r.max_deviation_m < 0.05  # the simulated robots follow the plan
    assert main(["audit", str(record), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["ok"] is True


def rewrite(src, dst, change, metadata=lambda name, m: m, attachment=lambda name, data: data):
    """Copy a record message by message, applying change(topic, data) -> data (and
    metadata(name, record) -> record to each metadata record, attachment(name, data as stored)
    -> data to each attachment)."""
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
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, attachment(a.name, a.data))
        for m in reader.iter_metadata():
            w.add_metadata(m.name, metadata(m.name, dict(m.metadata)))
        w.finish()


def test_attachments_are_kept_compressed_and_read_back_as_the_site_files_were(record, site, tmp_path, monkeypatch):
    import zstandard

    import transport.record as rec

    with open(record, "rb") as f:
        stored = {a.name: a for a in make_reader(f).iter_attachments()}
    assert {a.media_type for a in stored.values()} == {rec.ZSTD_MEDIA}
    files = read(record).attachments
    assert files["map.pgm"] == (site.path.parent / "map.pgm").read_bytes() and files["site.yaml"] == site.path.read_bytes()
    assert len(stored["map.pgm"].data) * 20 < len(files["map.pgm"])  # (a generated map: mostly free cells)

    def map_as(data):
        return lambda name, was: data if name == "map.pgm" else was

    # the map changed, compressed again: the audit names it altered
    other = bytearray(files["map.pgm"])
    other[-1] ^= 0xFF
    altered = tmp_path / "altered.mcap"
    rewrite(record, altered, lambda _t, d: d, attachment=map_as(zstandard.ZstdCompressor().compress(bytes(other))))
    detail = dict((n, d) for n, _ok, d in audit(altered).checks)["SHA-256 digest of messages, attachments, metadata"]
    assert "attachment 'map.pgm' does not match its stored SHA-256" in detail
    # not zstd at all, or saying it is larger than is read: refused, naming the file and the attachment
    garbage = tmp_path / "garbage.mcap"
    rewrite(record, garbage, lambda _t, d: d, attachment=map_as(b"not zstd data"))
    with pytest.raises(TransportError, match=rf"{garbage}: attachment 'map.pgm': not zstd data"):
        read(garbage)
    # a second frame after the first (which zstd -d would show, and the digest would not cover): refused
    two = tmp_path / "two-frames.mcap"
    rewrite(record, two, lambda _t, d: d, attachment=map_as(stored["map.pgm"].data + zstandard.ZstdCompressor().compress(b"P5 1 1 255 x")))
    with pytest.raises(TransportError, match=rf"{two}: attachment 'map.pgm': not zstd data: .*unused data"):
        read(two)
    # the attachments together larger uncompressed than is read: refused, however they are split
    total = sum(len(d) for d in files.values())
    monkeypatch.setattr(rec, "MAX_ATTACHMENT_BYTES", total)
    assert read(record).attachments == files
    monkeypatch.setattr(rec, "MAX_ATTACHMENT_BYTES", total - 1)
    with pytest.raises(TransportError, match=rf"{record}: attachment '[^']+': \d+ bytes uncompressed \(at most \d+ are read\)"):
        read(record)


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
    from mcap.reader import make_reader

    cut = tmp_path / "cut.mcap"
    data = record.read_bytes()
    with open(record, "rb") as f:  # (a crash cuts the tail: halfway into the last chunk, and the summary after it)
        last = max(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    size = last.chunk_start_offset + last.chunk_length // 2  # (a 10 % cut may fall in the summary alone: nothing lost)
    cut.write_bytes(data[:size])
    report = audit(cut)
    assert not report.ok and ("incomplete" in report.checks[0][2] or "damaged" in report.checks[0][2])
    # the cut-short tail is lost: the audit says how much and fails unless the loss is accepted
    assert main(["audit", str(cut), "--recover"]) == 1
    err = capsys.readouterr().err
    assert "[FAIL] nothing lost in recovery" in err and f"of {size} bytes lost" in err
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
    from mission.audit.check import max_deviation

    traj = {"x": [0.0, 10.0, 10.0], "y": [0.0, 0.0, 10.0]}
    assert max_deviation(traj, [5.0], [0.0]) == pytest.approx(0.0)
    assert max_deviation(traj, [5.0, 12.0], [0.3, 5.0]) == pytest.approx(2.0)
    assert max_deviation(traj, [-3.0], [-4.0]) == pytest.approx(5.0)
    assert max_deviation(traj, [], []) == 0.0
