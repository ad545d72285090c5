"""``patrol fleet`` and ``patrol missions --site --connect``: the control room's view of the sites."""

from __future__ import annotations

import json

from mission.cli.common import _link, _n, _say, link_args, site_name
from mission.errors import UsageError


def _session(args):
    from transport.zenoh import open_session

    if getattr(args, "namespace", None):
        raise UsageError("--namespace: a control room asks every site, under its own namespace; give it no namespace")
    return open_session(_link(args))


def _cmd_fleet(args) -> int:
    from mission.sites.adapter import ask_fleet

    expect = [s.strip() for s in (args.expect or "").split(",") if s.strip()]
    session = _session(args)
    try:
        view = ask_fleet(session, expect, args.timeout)
    finally:
        session.close()
    sites = view["sites"]
    code = 0 if all(s["alive"] for s in sites) else 3
    if args.json:
        print(json.dumps(view))
        return code
    _say(f"{_n(len(sites), 'site')}, {sum(s['alive'] for s in sites)} alive")
    for s in sites:
        _say(f"{s['site']}: " + ("alive" if s["alive"] else "NOT ALIVE") + (f" (namespace {s['namespace']})" if s["namespace"] else "")
             + (f": {s['note']}" if s.get("note") else ""))
        for m in s["missions"]:
            _say(f"    mission {m['mission_id']} {m['status']} ({', '.join(m.get('robots', ()))})")
        for r in s["robots"]:
            where = f" at {r['last_node']}" if r.get("last_node") else ""
            _say(f"    robot {r['id']}: {r['state']}{where}" + ("" if r["alive"] else " (not alive)"))
        for a in s.get("alarms", ()):
            _say(f"    {a['status'].upper()} {a['id']} {a['point']}: {a['text']}")
        for n in s.get("next", ()):
            _say(f"    next {n['key']} at {n['at']}")
    return code


def remote_missions(args) -> int:
    """``patrol missions --site NAME --connect ENDPOINT``: that site's history over the mesh."""
    from mission.cli.fleet import say_missions
    from mission.config import site_zone
    from mission.sites.adapter import ask_history

    if not args.site:
        raise UsageError("patrol missions --connect: name the site (--site NAME): its service answers over the link")
    name = site_name(args.site)
    session = _session(args)
    try:
        doc = ask_history(session, name, args.timeout)
    finally:
        session.close()
    if args.json:
        print(json.dumps(doc["missions"]))
        return 0
    _say(f"{_n(len(doc['missions']), 'mission')} of site {name}, from its service")
    say_missions(doc["missions"], site_zone(None)[0])
    return 0


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
    fleet = sub.add_parser("fleet", help="every site on the link, from the control room",
                           description="List every site whose service answers on this link: its liveliness, running missions, robots "
                                       "and their state, open alarms, next scheduled patrols (in the site's local time). Exit 3 if an "
                                       "--expect-ed site does not answer.")
    fleet.add_argument("--json", action="store_true", help='print {"sites": [...]} as JSON on stdout')
    fleet.add_argument("--expect", metavar="SITES", help="comma-separated site names that should answer (listed not alive if they do not)")
    fleet.add_argument("--timeout", type=float, default=2.0, metavar="S", help="seconds to wait for the sites' answers (default 2)")
    link_args(fleet)
    fleet.set_defaults(func=_cmd_fleet, mode="client")
