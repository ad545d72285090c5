"""``patrol results``, ``report``, ``alarms`` and ``ack``: what the patrols found."""

from __future__ import annotations

import json
from pathlib import Path

from mission.cli.common import _link, _n, _say, link_args, site_name
from mission.errors import StateError
from mission.site.units import shown
from mission.site.text import printable


def _store(records: str):
    from mission.service.store import STATE_FILE, StateStore

    path = Path(records) / STATE_FILE
    if not path.is_file():
        raise StateError(f"{path}: no mission state here (patrol serve --records {records} writes it)")
    return StateStore(path)


def _cmd_results(args) -> int:
    from mission.results import summary

    site = site_name(args.site) if args.site else None
    store = _store(args.records)
    try:
        readings, findings = store.readings(site=site), store.findings(site)
    finally:
        store.close()
    if args.point:
        doc = summary.history(readings, findings, args.point)
        if not doc["history"]:
            raise StateError(f"{args.records}: no readings of point {args.point!r}" + (f" on site {site}" if site else ""))
        _say(f"{args.point}: {_n(len(doc['history']), 'patrol')}, {_n(doc['false_alarms'], 'false alarm')}")
        for h in doc["history"]:
            _say(printable(f"  {h['at']}  {h['status']:<8} {_value(h['value']):>10}  {h['mission_id']}"))
    else:
        doc = summary.latest(readings, findings)
        _say(f"{_n(len(doc['points']), 'point')} read" + (f" on {site}" if site else "") + f" (state in {args.records})")
        for p in doc["points"]:
            false = f"  ({_n(p['false_alarms'], 'false alarm')})" if p["false_alarms"] else ""
            _say(printable(f"  {p['id']:<16} {p['status']:<8} {_value(p['value']):>10} {shown(p['unit']):<6} {p['at']}  {p['rule']}{false}"))
    if args.json:
        print(json.dumps(doc))
    return 0


def _value(v) -> str:
    return "" if v is None else (f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v))


def _cmd_report(args) -> int:
    from mission.views.report import write_report

    done = write_report(args.records, args.mission, args.out)
    counts = done.report.counts()
    _say(f"report of {args.mission}: " + ", ".join(f"{n} {s}" for s, n in sorted(counts.items())))
    for f in done.report.findings:
        _say(f"  {f['status'].upper()} F{f['id']} {f['point']}: {f['text']}")
    _say("wrote " + ", ".join(str(p) for p in done.files))
    if args.json:
        print(json.dumps({"files": [str(p) for p in done.files], "counts": counts}))
    return 0


def _cmd_alarms(args) -> int:
    """``alarms`` and ``ack``: one request to the service's alarms queryable."""
    from mission.service.client import request_alarms
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    site = site_name(args.site)
    if args.command == "ack":
        request = {"reject" if args.reject else "ack": args.finding, "by": args.by, "note": args.note or ""}
    else:
        request = {"all": True} if args.all else {}
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        reply = request_alarms(session, site, request, args.timeout)
    finally:
        session.close()
    if "finding" in reply:
        f = reply["finding"]
        _say(f"{f['id']} {f['point']} {'rejected as a false alarm' if f['rejected'] else 'acknowledged'} by {f['closed_by']}"
             + (f": {f['note']}" if f["note"] else ""))
    else:
        _say(f"{_n(len(reply['findings']), 'finding' if args.command != 'ack' and args.all else 'open finding')} on {site}")
        for f in reply["findings"]:
            false = f"; {_n(f['false_alarms'], 'false alarm')} on this point" if f.get("false_alarms") else ""
            closed = f"; {'rejected' if f['rejected'] else 'acknowledged'} by {f['closed_by']}" if f.get("closed_at") is not None and f.get("closed_by") else ""
            _say(printable(f"  {f['id']:<5} {f['status']:<8} {f['point']:<16} {f['text']}  ({f['robot']}, mission {f['mission_id']}{false}{closed})"))
    if args.json:
        print(json.dumps(reply))
    return 0


def add(sub) -> None:
    res = sub.add_parser("results", help="what the patrols read", description="The last reading of every point (or one point's history), "
                         "from the service's state beside its records.")
    res.add_argument("--records", default="missions", help="the service's records folder (default ./missions)")
    res.add_argument("--site", help="only this site (its name or its site file)")
    res.add_argument("--point", metavar="ID", help="this point's history, one reading per patrol")
    res.add_argument("--json", action="store_true", help="print JSON on stdout")
    res.set_defaults(func=_cmd_results)
    rep = sub.add_parser("report", help="a mission's patrol report", description="Write report.html, report.pdf and results.csv of a mission.")
    rep.add_argument("--records", default="missions", help="the service's records folder (default ./missions)")
    rep.add_argument("--mission", required=True, metavar="ID", help="the mission (patrol missions lists them)")
    rep.add_argument("--out", required=True, metavar="DIR", help="folder to write the report into")
    rep.add_argument("--json", action="store_true", help="print the files written as JSON on stdout")
    rep.set_defaults(func=_cmd_report)
    al = sub.add_parser("alarms", help="the open alarms of a site", description="List the open findings (warnings, alarms, points left "
                        "unread), through the running service.")
    al.add_argument("--all", action="store_true", help="every finding, acknowledged and rejected ones too, newest first")
    ack = sub.add_parser("ack", help="answer an alarm", description="Acknowledge a finding (or --reject it: a false alarm), through the "
                         "running service; the answer is kept with it.")
    ack.add_argument("finding", metavar="ALARM", help="the finding's number (F12 or 12), as patrol alarms lists it")
    ack.add_argument("--by", required=True, metavar="NAME", help="who answers")
    ack.add_argument("--note", metavar="TEXT", help="why, what was done")
    ack.add_argument("--reject", action="store_true", help="a false alarm: it counts against the point's false alarms")
    for cmd in (al, ack):
        cmd.add_argument("--site", required=True, help="the site's name (or its site file)")
        cmd.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for the reply (default 30)")
        cmd.add_argument("--json", action="store_true", help="print the service's reply as JSON on stdout")
        link_args(cmd)
        cmd.set_defaults(func=_cmd_alarms)
