"""Two sites and a control room on three hosts (network namespaces joined by veth links, RFC
2544 addresses): each site its router, its service and two robots named as the other site's,
every process a real ``patrol`` command; the WAN links cut during both patrols and restored."""

from __future__ import annotations

import json
import re
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from mission.site.nodes import order_of
from mission.service.store import STATE_FILE, StateStore
from tests.netns import Hosts, need_namespaces
from tests.running import wait_for as wait
from tests.sites import make_site

CUT_S = 15.0  # (the 60 s of the target: tools/bench_mesh.py --cut 60)


@pytest.fixture
def hosts(tmp_path):
    need_namespaces()
    h = Hosts(tmp_path)
    try:
        yield h
    finally:
        h.close()


def missions_in(records) -> list:
    path = records / STATE_FILE
    if not path.is_file():
        return []
    store = StateStore(path)
    try:
        return store.missions()
    finally:
        store.close()


@pytest.mark.long(45)
def test_two_sites_across_hosts_patrol_apart_and_go_on_alone_while_the_wan_is_down(hosts, tmp_path):
    ctl = hosts.host("ctl")
    sites = {}
    for name in ("site-a", "site-b"):
        ns = hosts.host(name)
        wan_ctl, wan_site, if_ctl, _if_site = hosts.link(ctl, ns)
        sites[name] = {"ns": ns, "wan": f"tcp/{wan_ctl}:7447", "if_ctl": if_ctl, "records": tmp_path / name / "missions",
                       "file": str(make_site(tmp_path / name, points=4, robots=2, site=name))}
    hosts.run(ctl, "ctl-router", "router", *sum((["--listen", s["wan"]] for s in sites.values()), []))
    local = "tcp/127.0.0.1:7447"  # (each host's own loopback)
    robots = {}
    for name, s in sites.items():
        hosts.run(s["ns"], f"{name}-router", "router", "--listen", local, "--connect", s["wan"])
        site_link = ["--namespace", name, "--mode", "client", "--connect", local]
        hosts.run(s["ns"], f"{name}-serve", "serve", s["file"], "--records", str(s["records"]), "--lost-grace", "30", *site_link)
        for rid in ("dog-1", "dog-2"):
            robots[(name, rid)] = hosts.run(s["ns"], f"{name}-{rid}", "robot", s["file"], "--id", rid, "--speed", "5", "--rate", "10", *site_link)
    first = sites["site-a"]["wan"]

    def fleet(*extra):
        done = hosts.call(ctl, "fleet", "--connect", first, "--json", *extra)
        return done.returncode, (json.loads(done.stdout) if done.stdout.strip() else {"sites": []})

    def robots_up(view):
        return len(view["sites"]) == 2 and all(s["alive"] and len(s["robots"]) == 2 and all(r["alive"] for r in s["robots"]) for s in view["sites"])

    wait(lambda: robots_up(fleet("--expect", "site-a,site-b")[1]), 90, "both sites and their robots in the control room")
    # a patrol at each site, asked at the site, both at once (one after the other, a loaded host
    # let the first patrol end before the control room was asked about it)
    with ThreadPoolExecutor(len(sites)) as pool:
        asked = {name: pool.submit(hosts.call, s["ns"], "request", s["file"], "--namespace", name, "--mode", "client", "--connect", local, "--json")
                 for name, s in sites.items()}
    ids = {}
    for name, got in asked.items():
        done = got.result()
        assert done.returncode == 0, done.stderr
        ids[name] = json.loads(done.stdout)["mission_id"]
    code, view = fleet("--expect", "site-a,site-b", "--timeout", "10")  # (a loaded host answers later than the default 2 s)
    assert code == 0 and {s["site"]: [m["mission_id"] for m in s["missions"]] for s in view["sites"]} == {n: [ids[n]] for n in sites}, [
        (s["site"], s.get("note"), s.get("malformed")) for s in view["sites"]]
    # the WAN links down: both patrols go on and finish at their sites
    for s in sites.values():
        hosts.down(ctl, s["if_ctl"])
    cut_at = time.monotonic()
    # the control room sees them away once the links' Zenoh lease (10 s) has run out
    wait(lambda: (lambda cv: cv[0] == 3 and not any(s["alive"] for s in cv[1]["sites"]))(fleet("--expect", "site-a,site-b", "--timeout", "1")),
         30, "the control room to see both sites away")
    for name, s in sites.items():
        wait(lambda s=s, name=name: any(m.id == ids[name] and m.status == "finished" for m in missions_in(s["records"])), 120,
             f"{name}'s patrol to finish while its WAN link is down")
    time.sleep(max(0.0, CUT_S - (time.monotonic() - cut_at)))
    for s in sites.values():
        hosts.up(ctl, s["if_ctl"])
    wait(lambda: len([s for s in fleet()[1]["sites"] if s["alive"]]) == 2, 60, "both sites back in the control room")
    # the control room lists every mission of each site once, as the site has it
    for name, s in sites.items():
        done = hosts.call(ctl, "missions", "--site", name, "--connect", first, "--json", "--mode", "client")
        assert done.returncode == 0, done.stderr
        remote = json.loads(done.stdout)
        assert [m["mission_id"] for m in remote] == [ids[name]] and remote[0]["status"] == "finished"
        assert [m["mission_id"] for m in remote] == [m.id for m in missions_in(s["records"])]
    # no order crossed sites: every order each robot took is its own site's, its own
    for (name, rid), proc in robots.items():
        taken = set(re.findall(rf"{rid}: order (\S+) update", hosts.log(proc)))
        assert taken == {order_of(ids[name], rid)}, (name, rid, taken)
