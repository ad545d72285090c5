"""``patrol fleet`` and ``patrol missions --site --connect``: the control room's view of the sites."""

from __future__ import annotations

import json

from mission.cli.common import _link, _n, _say, link_args, say_missions, site_name
from mission.errors import UsageError
from mission.site.text import printable


def _session(args):
    from transport.zenoh import open_session

    if getattr(args, "namespace", None):
        raise UsageError("--namespace: a control room asks every site, under its own namespace; give it no namespace")
    if not args.connect and not args.zenoh_config:
        raise UsageError("give --connect ENDPOINT (the control room's router, or a site's) or --zenoh-config FILE")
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
    code = 0 if all(s["alive"] and not s.get("conflict") for s in sites) else 3
    if args.json:
        print(json.dumps(view))
        return code
    _say(f"{_n(len(sites), 'site')}, {sum(s['alive'] for s in sites)} alive")
    for s in sites:  # (what a site says is escaped for the terminal: a site may be hostile)
        state = "alive" if s["alive"] else "NOT ALIVE"
        state = "CONFLICT" if s.get("conflict") else (f"MALFORMED ({state})" if s.get("malformed") else state)
        _say(printable(f"{s['site']}: {state}" + (f" (namespace {s['namespace']})" if s["namespace"] else "")
                       + (f": {s['note']}" if s.get("note") else "")))
        for c in s.get("conflict", ()):
            _say(printable(f"    claimant {c['claimant'] or '(an older service)'} " + (f"under namespace {c['namespace']}" if c["namespace"] else "without namespace")
                           + f": {c['status']}" + (f", robots {', '.join(c['robots'])}" if c.get("robots") else "")))
        if s.get("claim_conflict"):  # (what the site's service itself says of the claims on its keys)
            _say(printable(f"    ALARM: {s['claim_conflict']}"))
        if s.get("warning"):
            _say(printable(f"    WARNING: {s['warning']}"))
        for m in s["missions"]:
            _say(printable(f"    mission {m['mission_id']} {m['status']} ({', '.join(m.get('robots', ()))})"))
        for r in s["robots"]:
            where = f" at {r['last_node']}" if r.get("last_node") else ""
            _say(printable(f"    robot {r['id']}: {r['state']}{where}" + ("" if r["alive"] else " (not alive)")))
        for a in s.get("alarms", ()):
            _say(printable(f"    {a['status'].upper()} {a['id']} {a['point']}: {a['text']}"))
        for n in s.get("next", ()):
            _say(printable(f"    next {n['key']} at {n['at']}"))
    return code


def remote_missions(args) -> int:
    """``patrol missions --site NAME --connect ENDPOINT``: that site's history over the mesh."""
    from mission.site.models import site_zone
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
    try:
        zone = site_zone(doc.get("timezone"))[0]  # (times in the site's own zone)
    except Exception:  # (a zone this host does not know: its own)
        zone = site_zone(None)[0]
    say_missions(doc["missions"], zone)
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
    add_mesh(sub)


def _cmd_mesh_config(args) -> int:
    from pathlib import Path

    from mission.site.loading import load_site
    from transport.secure import (
        CONTROL_CN,
        CONTROLLER_CN,
        SITE_ROLES,
        VIEWER_CN,
        client_config,
        control_router_config,
        make_certs,
        mesh_cn,
        site_client_config,
        site_router_config,
        write_config,
    )

    sites = [load_site(f) for f in args.site_files]
    names = [s.config.site for s in sites]
    if len(set(names)) != len(names):
        raise UsageError(f"patrol mesh-config: two site files name the same site ({', '.join(sorted(n for n in names if names.count(n) > 1))})")
    listen = {}
    for item in args.site_listen or ():
        site, sep, endpoint = item.partition("=")
        if not sep or site not in names:
            raise UsageError(f"--site-listen {item!r}: give SITE=ENDPOINT for one of the sites ({', '.join(names)})")
        listen[site] = endpoint
    certs, out = Path(args.certs), Path(args.out)
    if args.make_certs:
        every = [CONTROL_CN, VIEWER_CN, CONTROLLER_CN] + [mesh_cn(n, s.config.site) for s in sites
                                                          for n in (*SITE_ROLES, *(r.id for r in s.config.robots))]
        make_certs(certs, every)
        certs = certs.resolve()
        _say(f"throw-away CA and {len(every)} certificates in {certs}/ (for trials: use your own PKI)")
    written = [write_config(control_router_config(args.control_listen or args.control, certs, names), out / "control-room.json5")]
    written += [write_config(client_config(args.control, certs, cn), out / f"{cn}.json5") for cn in (VIEWER_CN, CONTROLLER_CN)]
    for s in sites:
        name, robots = s.config.site, [r.id for r in s.config.robots]
        here = listen.get(name, args.site_listen_default)
        written.append(write_config(site_router_config(here, args.control, certs, name, robots), out / name / "router.json5"))
        for who in (*SITE_ROLES[1:], *robots):
            written.append(write_config(site_client_config(here, certs, who, name), out / name / f"{who}.json5"))
    _say(f"wrote {len(written)} configs in {out}/: control-room.json5 (the control room's router), control-viewer.json5 and "
         f"control-operator.json5 (its clients), and for each site SITE/router.json5 and one per process of the site")
    _say(f"run: patrol router --zenoh-config {out / 'control-room.json5'}; at each site: patrol router --zenoh-config "
         f"{out / names[0] / 'router.json5'}; patrol serve {args.site_files[0]} --zenoh-config {out / names[0] / 'mission-service.json5'}; "
         f"in the control room: patrol fleet --zenoh-config {out / 'control-viewer.json5'}")
    return 0


def add_mesh(sub) -> None:
    mesh = sub.add_parser("mesh-config", help="zenoh configs for sites meshed with a control room",
                          description="Write the Zenoh configs of a secured mesh: the control room's router (each site's router may "
                                      "carry only its own site's keys; a viewer reads every site, a controller may also control), "
                                      "each site's router (linked to the control room over mutual TLS) and one config per process of "
                                      "each site, under the site's namespace with its own certificate (ROLE@SITE).")
    mesh.add_argument("site_files", nargs="+", metavar="SITE.yaml")
    mesh.add_argument("--control", required=True, metavar="ENDPOINT", help="the control room router's tls/ endpoint the sites connect to")
    mesh.add_argument("--control-listen", metavar="ENDPOINT", help="what it listens on (default: --control)")
    mesh.add_argument("--site-listen", action="append", metavar="SITE=ENDPOINT", help="a site router's tls/ endpoint (repeatable)")
    mesh.add_argument("--site-listen-default", default="tls/127.0.0.1:7447", metavar="ENDPOINT",
                      help="the site routers' endpoint where --site-listen names none (default tls/127.0.0.1:7447, each on its own host)")
    mesh.add_argument("--out", default="zenoh-mesh", help="folder for the json5 files (default ./zenoh-mesh)")
    mesh.add_argument("--certs", default="certs", help="folder of ca.pem and <CN>.pem / <CN>.key (default ./certs)")
    mesh.add_argument("--make-certs", action="store_true", help="also write a throw-away CA and every certificate into --certs")
    mesh.set_defaults(func=_cmd_mesh_config)
