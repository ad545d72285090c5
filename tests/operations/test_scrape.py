"""``/metrics`` and ``/healthz`` scraped over HTTP during a real patrol: the mission service on a
loopback Zenoh bus with two simulated robots that read the site's points, its records on disk;
the values checked against what happened (the mission running then finished, the findings the
readings make, the robots alive, the plan's own timing, the record's bytes)."""

from __future__ import annotations

import urllib.error
import urllib.request

import pytest
from prometheus_client.parser import text_string_to_metric_families

from mission.cli import main
from mission.operations.exporter import Watch, serve_metrics
from mission.service import MissionService
from mission.service.client import request_control, request_mission
from mission.site.loading import load_site
from mission.sim.robot import RobotNode, limits_of, simulated
from tests.running import GRACE_S, wait_for
from tests.sites import edit_site, make_site
from transport.loopback import Bus

MEASURES = {  # what each point of the generated site measures (as tests/results), and what the robots read there
    "T1-front": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0},
    "T1-rear": {"kind": "level", "unit": "%", "warn_below": 30.0, "alarm_below": 20.0},
    "B1.1-CB": {"kind": "position", "expect": "closed"},
    "B1.2-CB": {"kind": "pressure", "unit": "bar", "warn_below": 6.0, "alarm_below": 5.6},
    "B1.3-CB": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0},
    "C1": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0},
    "C3": {"kind": "temperature", "unit": "degC", "warn": 80.0, "alarm": 100.0},
}
TOLD = {"T1-front": 112.0, "T1-rear": 25.0, "B1.1-CB": "open", "B1.2-CB": 6.5, "B1.3-CB": 30.0, "C1": 85.0, "C3": 40.0}
OPEN = {"alarm": 2, "warn": 2, "not-read": 0}  # T1-front and B1.1-CB alarm, T1-rear and C1 warn
SPEED = 80.0


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    path = make_site(tmp_path_factory.mktemp("scrape"), width=60.0, height=40.0, points=12, robots=2, measures=True)
    edit_site(path, lambda d: [p.update(measure=MEASURES[p["id"]]) for p in d["inspection"]])
    return load_site(path)


def scrape(url: str) -> dict:
    """(name, sorted labels) -> value of every sample on ``url``/metrics (Prometheus' own parser)."""
    text = urllib.request.urlopen(url + "/metrics", timeout=30).read().decode()
    return {(s.name, tuple(sorted(s.labels.items()))): s.value for fam in text_string_to_metric_families(text) for s in fam.samples}


def health(url: str) -> tuple[int, str]:
    try:
        with urllib.request.urlopen(url + "/healthz", timeout=30) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def test_the_metrics_and_the_health_follow_a_real_patrol(site, tmp_path):
    records = tmp_path / "missions"
    bus = Bus()
    service = MissionService(site, bus.service_session, records_dir=records, lost_grace_s=GRACE_S)
    served = serve_metrics(Watch(service, "test"))
    robots = {r.id: RobotNode(bus.open(), simulated(site, r.id, TOLD, "2026-12-17", speed=SPEED), rate_hz=20, limits=limits_of(r))
              for r in site.config.robots}
    url, ids = served.url, sorted(robots)
    try:
        assert url.startswith("http://127.0.0.1:")
        wait_for(lambda: all(service.core.progress[r].alive for r in ids), 20, "the robots")
        before = scrape(url)
        assert before[("patrol_missions", (("status", "active"),))] == 0 and before[("patrol_robots_alive", ())] == 2
        assert health(url) == (200, "ok\n")
        # the patrol under way, its robots stood still by the operator (so that it is still running when scraped)
        client = bus.open()
        reply = request_mission(client, site.config.site, {})
        mid = reply["mission_id"]
        assert sorted(r["robot"] for r in reply["robots"]) == ids  # (both robots have a part)
        request_control(client, site.config.site, {"pause": {"robots": ids}})
        wait_for(lambda: scrape(url).get(("patrol_link_round_trip_seconds_count", (("robot", ids[1]),)), 0) >= 1
                 and scrape(url).get(("patrol_link_round_trip_seconds_count", (("robot", ids[0]),)), 0) >= 1, 20, "each order echoed")
        during = scrape(url)
        assert not service.core.finished(mid)
        assert during[("patrol_missions", (("status", "active"),))] == 1 and during[("patrol_missions_running", ())] == 1
        assert during[("patrol_robots_alive", ())] == 2 and during[("patrol_robots_lost", ())] == 0
        plan = service.core.plans[mid]
        assert during[("patrol_plan_seconds_count", (("kind", "dispatch"),))] == 1  # the one plan, its time as the planner measured it
        assert during[("patrol_plan_seconds_sum", (("kind", "dispatch"),))] == pytest.approx(sum(v for _k, v in plan.stages_s.items()))
        assert during[("patrol_plan_seconds_count", (("kind", "update"),))] == 0
        for r in ids:  # (one order each, echoed once: its round trip taken once)
            assert during[("patrol_link_round_trip_seconds_count", (("robot", r),))] == 1
            assert during[("patrol_link_round_trip_seconds_sum", (("robot", r),))] > 0
        assert during[("patrol_healthy", ())] == 1 and health(url) == (200, "ok\n")
        # on with the patrol, to its end
        request_control(client, site.config.site, {"resume": {"robots": ids}})
        assert service.wait_finished(mid, 120), "the patrol did not finish"
        wait_for(lambda: mid not in service.recorder.logs, 20, "the record to be closed")
        after = scrape(url)
        assert after[("patrol_missions", (("status", "finished"),))] == 1 and after[("patrol_missions", (("status", "active"),))] == 0
        assert after[("patrol_missions_running", ())] == 0
        stored = service.state.findings(site.config.site, open_only=True)
        assert {s: after[("patrol_findings_open", (("severity", s),))] for s in OPEN} == OPEN
        assert sorted(f["point"] for f in stored) == ["B1.1-CB", "C1", "T1-front", "T1-rear"]
        parts = sorted(records.rglob("*.mcap"))
        assert after[("patrol_record_files", ())] == len(parts) == 1
        assert after[("patrol_record_bytes", ())] == sum(p.stat().st_size for p in parts)
        assert after[("patrol_state_bytes", ())] >= (records / "state.sqlite").stat().st_size > 0
        assert 0 < after[("patrol_disk_free_bytes", ())] < after[("patrol_disk_size_bytes", ())]
        assert after[("patrol_states_received_total", ())] >= during[("patrol_states_received_total", ())] > 0
        assert after[("process_resident_memory_bytes", ())] > 0  # (the process' own figures beside)
        # a robot switched off: the health says which, the metrics too; the service goes on
        robots.pop(ids[1]).close()
        code, body = wait_for(lambda: (h := health(url))[0] == 503 and h, 30, "the health to see the robot gone")
        assert body == f"link: robot {ids[1]} is not on the link (no liveliness): switched off, or its link is down\n"
        gone = scrape(url)
        assert gone[("patrol_robot_alive", (("robot", ids[1]),))] == 0 and gone[("patrol_robots_alive", ())] == 1
        assert gone[("patrol_health_problem", (("check", "link"),))] == 1 and gone[("patrol_healthy", ())] == 0
        with pytest.raises(urllib.error.HTTPError, match="404"):  # (only those two paths)
            urllib.request.urlopen(url + "/elsewhere", timeout=30)
    finally:
        for r in robots.values():
            r.close()
        served.close()
        service.close()
        bus.close()


def test_patrol_serve_refuses_a_malformed_metrics_address(capsys):
    assert main(["serve", "--metrics", "localhost:http", "--records", "nowhere"]) == 2
    assert "--metrics must be HOST:PORT, e.g. 127.0.0.1:9101" in capsys.readouterr().err


def test_patrol_serve_under_a_watchdog_says_ready_pings_serves_its_metrics_and_says_stopping(tmp_path):
    """``patrol serve --metrics`` as systemd runs it: a real process, ``NOTIFY_SOCKET`` a socket
    the test binds (standing for systemd) and ``WATCHDOG_USEC`` set; its health names the robots
    that are not there, and SIGTERM ends it with STOPPING=1 and status 0."""
    import os
    import signal
    import socket
    import subprocess
    import sys

    from transport.loopback import free_endpoint
    from tests.sites import demo_copy

    site = demo_copy(tmp_path)
    port = int(free_endpoint().rsplit(":", 1)[1])
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(tmp_path / "notify"))
        sock.settimeout(120)
        env = os.environ | {"NOTIFY_SOCKET": str(tmp_path / "notify"), "WATCHDOG_USEC": "1000000"}
        env.pop("WATCHDOG_PID", None)
        proc = subprocess.Popen([sys.executable, "-m", "mission.cli", "serve", str(site), "--records", str(tmp_path / "missions"),
                                 "--listen", free_endpoint(), "--metrics", f"127.0.0.1:{port}"], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            ready = sock.recv(4096)
            assert ready == b"READY=1\nSTATUS=serving demo-substation", ready
            assert sock.recv(4096) == b"WATCHDOG=1"  # (alive: pinged at half the watchdog's time)
            url = f"http://127.0.0.1:{port}"
            code, body = health(url)
            assert code == 503 and body.splitlines() == [f"link: robot {r} is not on the link (no liveliness): switched off, or its link is down"
                                                         for r in ("dog-1", "dog-2")]
            got = scrape(url)
            assert got[("patrol_robots_alive", ())] == 0 and got[("patrol_missions", (("status", "active"),))] == 0
            assert got[("patrol_schedule_next_run_timestamp_seconds", ())] > got[("patrol_service_start_time_seconds", ())]
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(60) == 0, proc.stderr.read()
            said = []
            sock.settimeout(0.0)
            while True:
                try:
                    said.append(sock.recv(4096))
                except BlockingIOError:
                    break
            assert said[-1] == b"STOPPING=1" and set(said[:-1]) <= {b"WATCHDOG=1"}
            assert f"metrics on {url}/metrics, health on {url}/healthz" in proc.stderr.read()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
