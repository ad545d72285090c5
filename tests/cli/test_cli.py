"""The patrol command: route and scen, JSON on stdout, errors with exit codes, pictures."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

from mission.cli import main
from planner.scenarios import load_scen


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_route_cells_json_matches_scenario_optimum(capsys, movingai):
    p = load_scen(movingai / "den312d.map.scen")[-1]
    code, out, err = run(
        capsys, "route", movingai / "den312d.map", "--cells", "--algorithm", "optimal", "--json",
        "--from", f"{p.start[0]},{p.start[1]}", "--to", f"{p.goal[0]},{p.goal[1]}",
    )
    assert code == 0
    doc = json.loads(out)
    assert abs(doc["cost"] - p.optimal) <= p.tolerance
    assert doc["cells"][0] == list(p.start) and doc["cells"][-1] == list(p.goal)
    assert doc["algorithm"] == "optimal" and doc["expanded"] > 0 and "turns" in doc
    assert "optimal:" in err  # the human summary goes to stderr


def test_route_world_coordinates_with_png(capsys, demo_map, tmp_path):
    png = tmp_path / "route.png"
    code, out, _ = run(capsys, "route", demo_map, "--from", "4,4", "--to", "60,55", "--radius", "0.4", "--json", "--png", png)
    assert code == 0
    doc = json.loads(out)
    (x0, y0), (x1, y1) = doc["path_m"][0], doc["path_m"][-1]
    assert abs(x0 - 4) <= 0.1 and abs(y0 - 4) <= 0.1 and abs(x1 - 60) <= 0.1 and abs(y1 - 55) <= 0.1
    assert doc["length_m"] >= ((60 - 4) ** 2 + (55 - 4) ** 2) ** 0.5 - 0.2
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 500
    assert not list(tmp_path.glob("*.tmp*"))


def test_route_errors_exit_non_zero_and_say_why(capsys, demo_map, tmp_path):
    code, out, err = run(capsys, "route", demo_map, "--from", "10,68", "--to", "60,55")  # inside the building
    assert code == 1 and out == "" and "start" in err and "blocked" in err
    code, _, err = run(capsys, "route", demo_map, "--from", "4,4", "--to", "500,55")
    assert code == 1 and "goal" in err and "outside" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text("image: gone.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    code, _, err = run(capsys, "route", bad, "--from", "1,1", "--to", "2,2")
    assert code == 2 and str(bad) in err and "gone.pgm" in err
    with pytest.raises(SystemExit) as exit_:
        main(["route", str(demo_map), "--from", "4;4", "--to", "1,1"])
    assert exit_.value.code == 2


def test_scen_json_summary_and_exit_code(capsys, movingai):
    code, out, err = run(capsys, "scen", movingai / "arena.map.scen", "--json")
    assert code == 0
    doc = json.loads(out)
    n = len(load_scen(movingai / "arena.map.scen"))
    assert doc["summary"]["problems"] == n == len(doc["problems"])
    assert doc["summary"]["matching_optimal"] == n
    assert "problems" in err
    code, out, _ = run(capsys, "scen", movingai / "room-32-32-4-random-1.scen", "--algorithm", "improved")
    assert code == 0 and out.startswith("line\tbucket\tcost")


def test_scen_reports_wrong_optimum(capsys, movingai, tmp_path):
    shutil.copy(movingai / "arena.map", tmp_path / "arena.map")
    lines = (movingai / "arena.map.scen").read_text().splitlines()
    fields = lines[5].split("\t")
    fields[8] = str(float(fields[8]) - 1.0)  # claim a shorter optimum than exists
    lines[5] = "\t".join(fields)
    (tmp_path / "arena.map.scen").write_text("\n".join(lines) + "\n")
    code, _, err = run(capsys, "scen", tmp_path / "arena.map.scen", "--json")
    assert code == 1 and "line 6: found" in err


def test_console_script_installed():
    exe = Path(sys.executable).with_name("patrol")
    if not exe.exists():
        pytest.skip("the patrol console script is installed by `pip install -e .` (make test does it)")
    done = subprocess.run([exe, "--help"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "route" in done.stdout and "scen" in done.stdout


def test_route_smooth_json_and_pictures(capsys, demo_map, tmp_path):
    png, speed = tmp_path / "route.png", tmp_path / "speed.png"
    code, out, err = run(
        capsys, "route", demo_map, "--from", "4,4", "--to", "60,55", "--radius", "0.4", "--smooth",
        "--vmax", "1.0", "--json", "--png", png, "--speed-png", speed,
    )
    assert code == 0, err
    doc = json.loads(out)
    sm = doc["smooth"]
    traj = sm["trajectory"]
    assert set(traj) == {"t", "x", "y", "yaw", "v", "a", "s"}
    assert len(traj["t"]) == len(traj["v"]) > 100
    assert max(traj["v"]) <= 1.0 * 1.01 and traj["v"][0] == 0.0 and traj["v"][-1] == 0.0
    assert (traj["x"][-1], traj["y"][-1]) == pytest.approx((60.0, 55.0))
    assert sm["turns_after"] < sm["turns_before"] and sm["length_m"] <= doc["length_m"]
    assert sm["duration_s"] == pytest.approx(traj["t"][-1])
    for f in (png, speed):
        with Image.open(f) as im:
            assert im.format == "PNG"
    assert "smoothed:" in err
    code, _, err = run(capsys, "route", demo_map, "--from", "4,4", "--to", "60,55", "--speed-png", speed)
    assert code == 2 and "--smooth" in err


def test_demo_runs_service_and_robots_to_the_end(tmp_path, capsys):
    from tests.sites import make_site

    site = make_site(tmp_path / "site", points=4, robots=2)
    code = main(["demo", str(site), "--speed", "200", "--out", str(tmp_path / "out"), "--records", str(tmp_path / "missions")])
    _, err = capsys.readouterr()
    assert code == 0, err
    assert "completed" in err and err.count("finished;") == 2
    assert (tmp_path / "out" / "plan.json").is_file()
    assert len(list((tmp_path / "missions").rglob("*.mcap"))) == 1 and (tmp_path / "missions" / "state.sqlite").is_file()
    from tests.running import audited

    assert audited(tmp_path / "missions") == 1  # (two robots: the demo's record audits)


def test_router_starts_and_stops_cleanly(tmp_path):
    import signal
    import socket
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "router", "--listen", f"tcp/127.0.0.1:{port}"],
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            with socket.socket() as c:
                if c.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.1)
        else:
            pytest.fail("the router never listened")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        proc.kill()
        proc.wait()
