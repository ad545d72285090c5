"""Many sites, one control room (mission.sites), on loopback: a control router, one router per
site linked to it, each site's service and robots under the site's namespace with the same
robot ids at both sites; the control room's ``patrol fleet`` and ``patrol missions --connect``;
the link to the control room cut and restored. (The same across network namespaces, with veth
links: tests/control_room/test_mesh_netns.py.)"""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from mission.cli import main
from mission.site.nodes import order_of
from mission.service import MissionService
from mission.sites.status import fleet_view, history_doc
from tests.many_sites import Site
from tests.running import GRACE_S, audited, wait_for
from transport.errors import TransportError
from transport.keys import split_namespace
from transport.loopback import free_endpoint
from transport.zenoh import LinkOptions, open_session, session_config


# --- pure ------------------------------------------------------------------------------------------
def test_a_key_seen_from_outside_names_its_namespace():
    assert split_namespace("site-a/patrol/site-a/fleet") == ("site-a", "patrol/site-a/fleet")
    assert split_namespace("patrol/lone/fleet") == ("", "patrol/lone/fleet")


def test_the_control_rooms_view_lists_every_site_once_and_says_which_is_away():
    replies = {"b": ("b", {"site": "b", "alive": True, "missions": [{"mission_id": "b-1", "status": "running"}], "robots": []})}
    view = fleet_view({"a": "a", "b": "b"}, replies, expect=("c",))
    assert [s["site"] for s in view["sites"]] == ["a", "b", "c"]
    a, b, c = view["sites"]
    assert a["alive"] and "did not answer" in a["note"] and a["missions"] == []
    assert b["alive"] and b["missions"] == [{"mission_id": "b-1", "status": "running"}] and b["namespace"] == "b"
    assert not c["alive"] and "link to it is down" in c["note"]


def test_a_history_since_keeps_what_changed_since():
    old = SimpleNamespace(updated_at=10.0, to_dict=lambda: {"mission_id": "m1"})
    new = SimpleNamespace(updated_at=20.0, to_dict=lambda: {"mission_id": "m2"})
    doc = history_doc("s", [old, new], [{"id": 1, "at": 5.0}, {"id": 2, "at": 25.0}], since=15.0)
    assert [m["mission_id"] for m in doc["missions"]] == ["m2"] and [f["id"] for f in doc["findings"]] == [2]


def test_a_namespace_is_one_chunk_and_not_our_root():
    assert json.loads(session_config(LinkOptions(namespace="site-a")).get_json("namespace")) == "site-a"
    for bad in ("a/b", "patrol", "*", ""):
        with pytest.raises(TransportError, match="namespace"):
            session_config(LinkOptions(namespace=bad))


# --- over loopback -------------------------------------------------------------------------------
def fleet(control: str, *extra) -> dict:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["fleet", "--connect", control, "--json", *extra])
    return {"code": code, **json.loads(out.getvalue())}


def missions_of(control: str, site: str, within_s: float = 60.0) -> list:
    """The site's missions as the control room reads them (``patrol missions --json``), asked
    again while no answer comes (a read: asking twice changes nothing) for ``within_s``."""
    import contextlib
    import io

    def ask():
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            code = main(["missions", "--site", site, "--connect", control, "--json", "--mode", "client"])
        return (json.loads(out.getvalue()),) if code == 0 else None  # (in a tuple: no missions is an answer too)

    return wait_for(ask, within_s, f"the control room to read {site}'s missions")[0]


@pytest.mark.long(18)
def test_two_sites_with_the_same_robot_ids_patrol_apart_and_the_control_room_sees_both_also_after_a_cut(tmp_path):
    control = free_endpoint()
    room = open_session(LinkOptions(mode="router", listen=(control,)))
    sites = []
    try:
        sites = [Site(tmp_path / n, n, control) for n in ("site-a", "site-b")]
        assert [r.id for r in sites[0].site.config.robots] == [r.id for r in sites[1].site.config.robots] == ["dog-1", "dog-2"]
        first = {s.name: s.request() for s in sites}
        # the control room sees both sites, their running missions and their robots
        view = fleet(control, "--expect", "site-a,site-b")
        assert view["code"] == 0 and [s["site"] for s in view["sites"]] == ["site-a", "site-b"]
        for s in view["sites"]:
            assert s["alive"] and s["namespace"] == s["site"] and {r["id"] for r in s["robots"]} == {"dog-1", "dog-2"}
            assert [m["mission_id"] for m in s["missions"]] == [first[s["site"]]] and s["missions"][0]["status"] == "running"
        for s in sites:
            assert s.service.wait_finished(first[s.name], 90)
        # the link to the control room cut: each site goes on alone, a second patrol starts and ends
        room.close()
        second = {s.name: s.request() for s in sites}
        for s in sites:
            assert s.service.wait_finished(second[s.name], 90)
        room = open_session(LinkOptions(mode="router", listen=(control,)))  # the link back
        wait_for(lambda: (lambda v: len(v["sites"]) == 2 and all(x["alive"] for x in v["sites"]))(fleet(control)), 30, "the sites back in the control room")
        for s in sites:
            rows = missions_of(control, s.name)
            assert [m["mission_id"] for m in rows] == [first[s.name], second[s.name]]  # every mission, once
            assert all(m["status"] == "finished" for m in rows)
        assert main(["missions", "--site", "site-a", "--connect", control, "--mode", "client"]) == 0  # (and as text)
        assert main(["fleet", "--connect", control]) == 0
        # no order crossed sites: every order a site's robots got is one of its own missions, its robot's own
        for s in sites:
            assert {m for _r, m in s.orders} == {order_of(mid, rid) for mid in (first[s.name], second[s.name]) for rid in ("dog-1", "dog-2")}
        for s in sites:  # (each site's two patrols of two robots: every record audits)
            wait_for(lambda: not s.service.recorder.logs, 10, f"{s.name}'s records to be closed")
            assert audited(tmp_path / s.name / "missions") == 2
        # a site's service restarting shows: the same site, alive, started later
        before = {s["site"]: s["started_at"] for s in fleet(control)["sites"]}
        a = sites[0]
        a.service.close()
        a.service = MissionService(a.site, a.open(), records_dir=tmp_path / a.name / "missions", lost_grace_s=GRACE_S)
        wait_for(lambda: {s["site"]: s["started_at"] for s in fleet(control)["sites"]}.get("site-a", 0) > before["site-a"], 15,
                 "site-a's restart seen in the control room")
        # a site that stays away: its service gone, the control room says so
        sites[1].service.close()
        wait_for(lambda: fleet(control, "--expect", "site-a,site-b")["code"] == 3, 10, "site-b's service seen gone")
        view = fleet(control, "--expect", "site-a,site-b")
        assert [s["alive"] for s in view["sites"]] == [True, False] and "link to it is down" in view["sites"][1]["note"]
    finally:
        for s in sites:
            s.close()
        room.close()
