"""The operator's console in a real browser (Debian's chromium through Playwright), against a
real service, real simulated robots and real Zenoh on loopback. Screenshots are kept
(``tests/browser.py``)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.browser import Browser, api, chromium_path, login, shot
from tests.running import wait_for

DEMO = Path(__file__).resolve().parents[2] / "configs" / "sites" / "demo" / "site.yaml"
PASSWORD = "a password for tests"


class World:
    """The demo site's service (records kept), its console endpoint, simulated robots (none
    when ``robots`` is 0) and a console served on a free port with three users."""

    def __init__(self, tmp_path, site_path=DEMO, speed: float = 20.0, robots: bool = True, namespace_site=None):
        from mission.console.endpoint import ConsoleEndpoint
        from mission.console.server import serve_console
        from mission.console.users import add_user
        from mission.service import MissionService
        from mission.site.loading import load_site
        from mission.sim.readings import load_readings
        from mission.sim.robot import RobotNode, limits_of, simulated
        from transport.loopback import Bus

        self.site = load_site(site_path)
        self.name = self.site.config.site
        self.bus = Bus()
        self.service = MissionService(self.site, self.bus.service_session, records_dir=tmp_path / "missions", resume=False)
        self.endpoint = ConsoleEndpoint(self.service)
        told = load_readings(site_path.parent / "readings.yaml") if (site_path.parent / "readings.yaml").is_file() else {}
        self.robots = [RobotNode(self.bus.open(), simulated(self.site, r.id, told, time.strftime("%Y-%m-%d"), speed=speed), rate_hz=10,
                                 limits=limits_of(r)) for r in self.site.config.robots] if robots else []
        self.users = tmp_path / "users.json"
        for name, role in (("olga", "operator"), ("vic", "viewer"), ("ada", "admin")):
            add_user(self.users, name, role, PASSWORD)
        self.states: dict = {}  # robot -> {"state/<headerId>" or "visualization/<headerId>": (x, y, paused)} as the bus carried them
        self.watch = self.bus.open()
        self.watch.declare_subscriber("patrol/uagv/v2/*/*/state", self._state)
        self.watch.declare_subscriber("patrol/uagv/v2/*/*/visualization", self._state)
        self.console = serve_console(self.bus.open(), self.name, self.users, "127.0.0.1:0")
        self.url = self.console.url

    def _state(self, sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        pos = doc.get("agvPosition") or {}
        topic = str(sample.key_expr).rsplit("/", 1)[-1]
        self.states.setdefault(doc["serialNumber"], {})[f"{topic}/{doc['headerId']}"] = (pos.get("x"), pos.get("y"), doc.get("paused"))

    def last(self, robot: str):
        """The robot's last state (x, y, paused) as the bus carried it."""
        got = {int(k.split("/")[1]): v for k, v in self.states.get(robot, {}).items() if k.startswith("state/")}
        return got[max(got)] if got else None

    def request(self) -> str:
        from tests.running import ask_when_up

        return ask_when_up(self.bus.open(), self.name, {"points": "all", "robots": "all"})["mission_id"]

    def close(self) -> None:
        self.console.close()
        for r in self.robots:
            r.close()
        self.endpoint.close()
        self.service.close(wait_s=0.5)
        self.bus.close()


@pytest.fixture
def browser():
    chromium_path()
    b = Browser()
    yield b
    b.close()


def live(page, world) -> dict:
    return api(page, f"{world.url}api/site/{world.name}/live")[1]


@pytest.mark.long(50)
def test_an_operator_follows_blocks_pauses_and_answers_an_alarm_and_the_record_keeps_who(tmp_path, browser):
    world = World(tmp_path)
    try:
        mission = world.request()
        page = browser.page()
        login(page, world.url, "olga", PASSWORD)
        # the site, live: both robots drawn where their states on the bus put them, and moving
        wait_for(lambda: len(page.evaluate("window.patrolView.drawn()")) == 2, 30, "both robots drawn")
        first = page.evaluate("window.patrolView.drawn()")
        for rid, d in first.items():
            x, y, _p = world.states[rid][d["header"]]
            assert abs(d["x"] - x) <= 0.5 and abs(d["y"] - y) <= 0.5
            back = page.evaluate(f"window.patrolView.toWorld({d['sx']}, {d['sy']})")
            assert abs(back[0] - x) <= 0.5 and abs(back[1] - y) <= 0.5  # (drawn on the map where the bus says)
        moved = lambda later: any(abs(later[r]["x"] - first[r]["x"]) + abs(later[r]["y"] - first[r]["y"]) > 0.05 for r in first)  # noqa: E731
        later = wait_for(lambda: (lambda d: d if moved(d) else None)(page.evaluate("window.patrolView.drawn()")), 60, "a robot's mark to move")
        for rid, d in later.items():  # (and still where the bus says)
            x, y, _p = world.states[rid][d["header"]]
            assert abs(d["x"] - x) <= 0.5 and abs(d["y"] - y) <= 0.5
        shot(page, "console-site")
        # pause dog-1 from the page: its state says paused (and it stays where a blockage can be drawn ahead of it)
        page.locator("#robots .robot", has_text="dog-1").get_by_role("button", name="Pause").click()
        wait_for(lambda: world.last("dog-1")[2] is True, 10, "dog-1 paused on the bus")
        # a blockage drawn across dog-1's next leg: its route changes; then removed
        before = next(r["line"] for r in live(page, world)["routes"] if r["robot"] == "dog-1")
        here = world.last("dog-1")
        ahead = next(p for p in before if abs(p[0] - here[0]) + abs(p[1] - here[1]) > 4.0 and
                     before.index(p) > min(range(len(before)), key=lambda k: abs(before[k][0] - here[0]) + abs(before[k][1] - here[1])))
        page.get_by_role("button", name="Add blockage").click()
        a = page.evaluate(f"window.patrolView.toScreen({ahead[0] - 1.2}, {ahead[1] + 1.2})")
        b = page.evaluate(f"window.patrolView.toScreen({ahead[0] + 1.2}, {ahead[1] - 1.2})")
        box = page.locator("#map").bounding_box()
        page.mouse.move(box["x"] + a[0], box["y"] + a[1])
        page.mouse.down()
        page.mouse.move(box["x"] + b[0], box["y"] + b[1], steps=5)
        page.mouse.up()
        page.get_by_label("Reason").fill("cable trench open")
        page.locator("#block-form").get_by_role("button", name="Add blockage").click()
        page.locator("#blockages").get_by_text("cable trench open").wait_for()
        wait_for(lambda: next((r["line"] for r in live(page, world)["routes"] if r["robot"] == "dog-1"), before) != before, 30, "dog-1's route to change")
        shot(page, "console-blockage")
        page.locator("#blockages").get_by_role("button", name="Remove").click()
        page.locator("#blockages").get_by_text("None.").wait_for()
        page.locator("#robots .robot", has_text="dog-1").get_by_role("button", name="Resume").click()
        wait_for(lambda: world.last("dog-1")[2] is False, 10, "dog-1 going on")
        # the hot bushing's alarm: acknowledged with a reason, by the user logged in, across a reload
        page.goto(f"{world.url}#/alarms/{world.name}")
        row = page.locator("table.findings tr", has_text="T3-front")
        row.first.wait_for(timeout=120_000)
        viewer = browser.page()
        login(viewer, world.url, "vic", PASSWORD)
        viewer.goto(f"{world.url}#/alarms/{world.name}")
        viewer.locator("table.findings tr", has_text="T3-front").first.wait_for()
        assert viewer.get_by_role("button", name="Acknowledge").count() == 0
        viewer.goto(f"{world.url}#/site/{world.name}")
        viewer.locator("#robots .robot").first.wait_for()
        assert viewer.get_by_role("button", name="Pause").count() == 0 and viewer.get_by_role("button", name="Add blockage").count() == 0
        shot(viewer, "console-viewer")
        me = api(viewer, f"{world.url}api/me")[1]
        status, refused = api(viewer, f"{world.url}api/site/{world.name}/pause", "POST", {"robots": ["dog-1"]}, {"X-CSRF-Token": me["csrf"]})
        assert status == 403 and "viewer may not pause" in refused["error"]
        status, no_csrf = api(page, f"{world.url}api/site/{world.name}/pause", "POST", {"robots": ["dog-1"]})
        assert status == 403 and "CSRF" in no_csrf["error"]
        stranger = browser.page()
        stranger.goto(world.url)
        assert api(stranger, f"{world.url}api/site/{world.name}/pause", "POST", {"robots": ["dog-1"]})[0] == 401
        assert api(stranger, f"{world.url}api/site/{world.name}/findings")[0] == 401
        number = row.first.get_attribute("data-finding")
        row.first.get_by_label(f"reason for {number}").fill("infrared camera confirms; maintenance called")
        row.first.get_by_role("button", name="Acknowledge").click()
        page.locator("table.findings tr", has_text="acknowledged by olga").first.wait_for()
        page.reload()
        done = page.locator("table.findings tr", has_text="acknowledged by olga")
        done.first.wait_for()
        assert "infrared camera confirms" in done.first.inner_text()
        shot(page, "console-alarms")
        out = subprocess.run([sys.executable, "-m", "mission.cli", "alarms", "--all", "--site", world.name, "--connect", world.bus.endpoint, "--json"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        closed = next(f for f in json.loads(out.stdout)["findings"] if f["id"] == number)
        assert closed["closed_by"] == "olga" and closed["note"].startswith("infrared camera") and not closed["rejected"]
        # the patrol ends; its record audits and lists who did what; its PDF report downloads
        assert world.service.wait_finished(mission, 240)
        wait_for(lambda: mission not in world.service.recorder.logs, 20, "the record closed")
        page.goto(f"{world.url}#/missions/{world.name}/{mission}")
        page.locator("#audit", has_text="Audit: passed").wait_for(timeout=200_000)  # (the console waits for an audit up to BUILT_WAIT_S)
        audit_text = page.locator("#audit").inner_text()
        assert "olga: pause dog-1" in audit_text and "olga: resume dog-1" in audit_text and "olga: blockage" in audit_text
        shot(page, "console-mission")
        with page.expect_download(timeout=200_000) as got:
            page.get_by_role("link", name="Download PDF").click()
        pdf = Path(got.value.path()).read_bytes()
        assert pdf.startswith(b"%PDF-") and len(pdf) > 10_000
        assert not page.errors and not viewer.errors, (page.errors, viewer.errors)
    finally:
        world.close()


def test_text_from_a_site_file_and_from_people_is_shown_as_text(tmp_path, browser):
    from tests.sites import edit_site, make_site

    site = make_site(tmp_path / "site", points=3, measures=True)
    hostile = "<img src=x onerror=alert(1)>"
    edit_site(site, lambda doc: doc["inspection"][0].update(name=hostile))
    world = World(tmp_path, site_path=site, robots=False)
    try:
        page = browser.page()
        dialogs = []
        page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
        login(page, world.url, "olga", PASSWORD)
        me = api(page, f"{world.url}api/me")[1]
        assert "csrf" in me, me
        status, reply = api(page, f"{world.url}api/site/{world.name}/block", "POST",
                            {"id": "b1", "polygon": [[5, 5], [7, 5], [7, 7], [5, 7]], "reason": "<script>alert(2)</script>"}, {"X-CSRF-Token": me["csrf"]})
        assert status == 200, reply
        page.goto(f"{world.url}#/site/{world.name}")
        page.locator("#blockages").get_by_text("<script>alert(2)</script>").wait_for()
        first = world.site.config.inspection[0]
        page.locator("#details").wait_for()
        xy = page.evaluate(f"window.patrolView.toScreen({first.pose[0]}, {first.pose[1]})")
        box = page.locator("#map").bounding_box()
        page.mouse.click(box["x"] + xy[0], box["y"] + xy[1])
        page.locator("#details").get_by_text(hostile).wait_for()
        assert page.locator("img[src=x]").count() == 0 and page.locator("#blockages script").count() == 0
        shot(page, "console-hostile-text")
        # a patrol requested from the page, of the points chosen, in the user's name
        page.get_by_role("link", name="Missions").click()
        page.locator("#r-points").select_option([p.id for p in world.site.config.inspection[:2]])
        page.get_by_role("button", name="Request patrol").click()
        page.locator("#mission h2").wait_for()
        mission = page.locator("#mission h2").inner_text().split()[1].rstrip(":")
        plan = world.service.core.plans[mission]
        assert sorted(s for rp in plan.robots for s in rp.stop_ids if s in {p.id for p in world.site.config.inspection}) == sorted(
            p.id for p in world.site.config.inspection[:2])
        time.sleep(0.5)
        assert dialogs == [] and not page.errors
    finally:
        world.close()


def test_an_operator_books_a_patrol_for_a_time_and_an_admin_switches_a_daily_one_off(tmp_path, browser):
    """Request patrol, start at a time: booked on the service's schedule in the operator's name,
    listed on the Schedule page, removed there. An admin switches the morning patrol off (and
    it stays off across a reload); an operator has no switch, a viewer no Remove either."""
    from datetime import datetime, timedelta

    world = World(tmp_path, robots=False)
    try:
        page = browser.page()
        login(page, world.url, "olga", PASSWORD)
        page.goto(f"{world.url}#/missions/{world.name}")
        at = (datetime.now(world.site.zone) + timedelta(hours=2)).strftime("%Y-%m-%dT%H:%M")
        page.locator("#request-form input[name=robot][value=dog-2]").uncheck()
        page.locator("#r-at").fill(at)
        page.get_by_role("button", name="Request patrol").click()
        booked = page.locator("#booked tr[data-booking=B1]")
        booked.wait_for()
        assert at.replace("T", " ") in booked.inner_text() and "olga" in booked.inner_text() and "dog-1" in booked.inner_text()
        (b,) = world.service.calendar.doc()["bookings"]
        assert (b["by"], b["robots"], b["at"][:16]) == ("olga", ["dog-1"], at)
        assert page.locator("#daily").get_by_role("button", name="Switch off").count() == 0  # (an operator's page has no switch)
        admin = browser.page()
        login(admin, world.url, "ada", PASSWORD)
        admin.goto(f"{world.url}#/schedule/{world.name}")
        admin.locator("#daily tr[data-entry=morning]").get_by_role("button", name="Switch off").click()
        admin.locator("#daily tr[data-entry=morning]", has_text="off (switched by ada").wait_for()
        admin.reload()
        admin.locator("#daily tr[data-entry=morning]", has_text="off (switched by ada").wait_for()
        assert all(n.get("entry") != "morning" for n in world.service.calendar.doc()["next"])
        shot(admin, "console-schedule")
        viewer = browser.page()
        login(viewer, world.url, "vic", PASSWORD)
        viewer.goto(f"{world.url}#/schedule/{world.name}")
        viewer.locator("#booked tr[data-booking=B1]").wait_for()
        assert viewer.get_by_role("button", name="Remove").count() == 0 and viewer.get_by_role("button", name="Switch on").count() == 0
        page.reload()
        page.locator("#booked tr[data-booking=B1]").get_by_role("button", name="Remove").click()
        page.locator("#booked", has_text="None.").wait_for()
        assert world.service.calendar.doc()["bookings"] == []
        assert not page.errors and not admin.errors and not viewer.errors, (page.errors, admin.errors, viewer.errors)
    finally:
        world.close()


def test_the_control_room_lists_two_sites_and_opens_one(tmp_path, browser):
    from mission.console.server import serve_console
    from mission.console.users import add_user
    from tests.many_sites import Site
    from transport.loopback import free_endpoint
    from transport.zenoh import LinkOptions, open_session

    control = free_endpoint()
    room = open_session(LinkOptions(mode="router", listen=(control,)))
    sites, served = [], None
    try:
        sites = [Site(tmp_path / n, n, control) for n in ("site-a", "site-b")]
        from mission.console.endpoint import ConsoleEndpoint

        endpoints = [ConsoleEndpoint(s.service) for s in sites]
        users = tmp_path / "users.json"
        add_user(users, "ada", "admin", PASSWORD)
        served = serve_console(open_session(LinkOptions(mode="client", connect=(control,))), None, users, "127.0.0.1:0")
        page = browser.page()
        login(page, served.url, "ada", PASSWORD)
        page.locator("#sites tr[data-site=site-b]", has_text="alive").wait_for()
        assert page.locator("#sites tr[data-site=site-a]", has_text="alive").count() == 1
        shot(page, "console-control-room")
        page.get_by_role("link", name="Open site-b").click()
        page.get_by_role("heading", name="Site site-b").wait_for()
        wait_for(lambda: len(page.evaluate("window.patrolView.drawn()")) == 2, 30, "both robots drawn")  # (site-b's robots, from under its namespace)
        page.locator("#robots").get_by_text("dog-1").wait_for()
        for e in endpoints:
            e.close()
    finally:
        if served is not None:
            served.close()
        for s in sites:
            s.close()
        room.close()
