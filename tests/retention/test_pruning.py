"""Pruning a records folder (``mission.retention.pruning``, ``patrol records prune``): real MCAP
files, a real state file; deleted or archived with the digests kept first, active missions
left alone, a run cut short finished by the next, the folder still opening as the service opens it."""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path

import pytest

from mission.cli import main
from mission.retention.expiry import DAY_S
from mission.retention.pruning import _carry_out, _entry, prune, recovered_copy
from mission.service.store import open_state
from mission.site.models import RecordsConfig
from mission.site.nodes import Node, RobotRow
from tests.sites import make_site
from transport.record import Recorder, stored_digest

NOW = time.time()  # (the CLI prunes by the clock: the missions' ages are counted back from it)


def _record(path: Path, text: str) -> str:
    r = Recorder(path, clock=lambda: 1)
    r.write("patrol/events", json.dumps({"kind": "note", "text": text}).encode(), "patrol.Event", {"type": "object"})
    return r.close()


def _mission(state, records: Path, mid: str, days_ago: float, status: str = "finished") -> Path:
    at = NOW - days_ago * DAY_S
    state.mission_started(mid, "s", {"points": ["p"]}, at, [RobotRow("r", 0, (Node("p", 2),), (), False, False)])
    path = records / "2027-01-01" / f"{mid}.mcap"
    state.record_part(mid, path)
    _record(path, mid)
    if status != "active":
        state.mission_ended(mid, status, "", at)
    return path


@pytest.fixture
def folder(tmp_path):
    records = tmp_path / "missions"
    state = open_state(records)
    paths = {mid: _mission(state, records, mid, days, status)
             for mid, days, status in (("old", 100, "finished"), ("older", 200, "incomplete"), ("young", 10, "finished"),
                                       ("running", 300, "active"))}
    yield records, state, paths
    state.close()


def test_a_dry_run_says_what_it_would_do_and_changes_nothing(folder):
    records, state, paths = folder
    report = prune(records, RecordsConfig(keep_days=90), state, NOW, dry_run=True)
    assert sorted(r.mission_id for r in report.records) == ["old", "older"]
    assert all(p.is_file() for p in paths.values()) and state.pruned() == [] and report.state == {}
    assert report.bytes == paths["old"].stat().st_size + paths["older"].stat().st_size


def test_expired_records_are_deleted_after_their_digests_are_kept(folder):
    records, state, paths = folder
    want = {mid: (hashlib.sha256(paths[mid].read_bytes()).hexdigest(), stored_digest(paths[mid])["sha256"]) for mid in ("old", "older")}
    report = prune(records, RecordsConfig(keep_days=90), state, NOW, active={"young"})
    assert sorted(r.mission_id for r in report.records) == ["old", "older"]
    assert not paths["old"].exists() and not paths["older"].exists()
    assert paths["young"].is_file() and paths["running"].is_file()  # (young: too young, and running here; running: active in the state)
    kept = {p["mission_id"]: (p["file_sha256"], p["record_sha256"]) for p in state.pruned()}
    assert kept == want and all(p["done"] and p["action"] == "delete" for p in state.pruned())
    assert report.state["revisions"] == 2 and report.state["robots"] == 2  # (the ended missions' rows folded)
    assert prune(records, RecordsConfig(keep_days=90), state, NOW).records == []  # nothing twice
    open_state(records).close()  # the folder opens as the service opens it


def test_expired_records_are_archived_and_the_state_names_where(folder):
    records, state, paths = folder
    before = paths["old"].read_bytes()
    prune(records, RecordsConfig(keep_days=150, expired="archive"), state, NOW)
    moved = records.resolve() / "archive" / "2027-01-01" / "older.mcap"
    assert moved.is_file() and not paths["older"].exists() and paths["old"].read_bytes() == before
    assert [m.records for m in state.missions() if m.id == "older"] == [(str(moved),)]
    assert state.record_parts()[0].mission_id != "older"  # (an archived part does not expire again)
    open_state(records).close()


@pytest.mark.parametrize("expired", ["delete", "archive"])
def test_a_copy_an_auditor_recovered_goes_with_its_record(folder, expired, capsys):
    records, state, paths = folder
    for mid in ("older", "young"):  # (a cut-short copy of each, as patrol audit --recover writes it)
        cut = paths[mid].with_name(f"{mid}-cut.mcap")
        cut.write_bytes(paths[mid].read_bytes()[:-40])
        assert main(["audit", str(cut), "--recover"]) in (0, 1)
        cut.with_name(f"{mid}-cut.recovered.mcap").replace(recovered_copy(paths[mid]))
        cut.unlink()
    kept = recovered_copy(paths["older"]).read_bytes()
    prune(records, RecordsConfig(keep_days=150, expired=expired), state, NOW)
    assert not paths["older"].exists() and not recovered_copy(paths["older"]).exists()
    if expired == "archive":  # (archived beside its part, the same bytes)
        assert recovered_copy(records.resolve() / "archive" / "2027-01-01" / "older.mcap").read_bytes() == kept
    assert recovered_copy(paths["young"]).is_file()  # (its record is kept: so is its copy)
    assert sorted(p.name for p in records.rglob("*.recovered.mcap")) == sorted(["young.recovered.mcap"] + (["older.recovered.mcap"] if expired == "archive" else []))
    open_state(records).close()


def test_a_prune_cut_short_is_finished_by_the_next(folder):
    records, state, paths = folder
    settings = RecordsConfig(keep_days=150, expired="archive")
    (part,) = [p for p in state.record_parts() if p.mission_id == "older"]
    e = _entry(part, "archive", str(records.resolve() / "archive" / "2027-01-01" / "older.mcap"))
    state.prune_begun(e, NOW)
    _carry_out(e)  # moved; the state not yet told (a kill here)
    open_state(records).close()  # the archived file is known: the service still starts
    report = prune(records, settings, state, NOW)
    assert report.resumed == 1 and report.records == []
    assert [m.records for m in state.missions() if m.id == "older"] == [(e.to,)] and state.pruned()[0]["done"]


def test_patrol_records_prune(tmp_path, folder, capsys):
    records, state, paths = folder
    site = make_site(tmp_path / "site", points=2, records={"keep_days": 90})
    bare = make_site(tmp_path / "bare", points=2)
    assert main(["records", "prune", str(site), "--records", str(records), "--dry-run", "--json"]) == 0
    out = capsys.readouterr()
    doc = json.loads(out.out)
    assert doc["dry_run"] and sorted(r["mission_id"] for r in doc["records"]) == ["old", "older"] and "would be" in out.err
    assert all(p.is_file() for p in paths.values())
    assert main(["records", "prune", str(bare), "--records", str(records)]) == 2
    assert "records.keep_days is not set" in capsys.readouterr().err
    assert main(["records", "prune", str(bare), "--records", str(records), "--keep-days", "150"]) == 0
    assert [mid for mid, p in paths.items() if not p.exists()] == ["older"] and "deleted" in capsys.readouterr().err


def test_an_archive_that_cannot_be_written_leaves_its_parts_begun_and_the_state_still_compacted(tmp_path, folder, capsys):
    records, state, paths = folder
    blocked = tmp_path / "disk-gone"
    blocked.write_text("not a folder")  # (the archive cannot be made under it: as a disk gone)
    settings = RecordsConfig(keep_days=90, expired="archive", archive_dir=str(blocked / "archive"))
    report = prune(records, settings, state, NOW)
    assert sorted(f["mission_id"] for f in report.failed) == ["old", "older"] and all(str(paths[f["mission_id"]]) == f["path"] for f in report.failed)
    assert report.records == [] and report.bytes == 0  # (not counted as pruned)
    assert paths["old"].is_file() and paths["older"].is_file()  # (nothing moved, nothing lost)
    assert report.state["revisions"] == 2  # compacted all the same
    assert sorted(e.mission_id for e in state.prunes_pending()) == ["old", "older"]
    open_state(records).close()  # the service still starts
    # the command says which and fails
    site = make_site(tmp_path / "site", points=2, records={"keep_days": 90, "expired": "archive", "archive_dir": str(blocked / "archive")})
    assert main(["records", "prune", str(site), "--records", str(records)]) == 1
    err = capsys.readouterr().err
    assert f"{paths['old']} could not be archived" in err and f"{paths['older']} could not be archived" in err
    # the disk back: the next run finishes both
    blocked.unlink()
    again = prune(records, settings, state, NOW)
    assert again.resumed == 2 and again.failed == [] and not paths["old"].exists() and not paths["older"].exists()
    assert (blocked / "archive" / "2027-01-01" / "old.mcap").is_file() and state.prunes_pending() == []
