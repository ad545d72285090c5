"""What a site tells a control room, and what the control room makes of the answers: pure."""

from __future__ import annotations

from datetime import datetime, timedelta

from pydantic import BaseModel, ConfigDict, ValidationError

UPCOMING = 5  # next scheduled patrols a site lists
HORIZON_DAYS = 7  # how far ahead it looks for them


def robot_row(rid: str, prog, plans: dict) -> dict:
    """One robot as the service knows it (``prog``: mission.vda.reports.RobotProgress)."""
    st = prog.last_state
    pos = st.agvPosition if st is not None else None
    running = prog.mission in plans and not prog.finished
    return {"id": rid, "alive": bool(prog.alive), "lost": bool(prog.lost),
            "mission_id": prog.mission if running else "",
            "state": "lost" if prog.lost else ("paused" if st is not None and st.paused else
                                               ("driving" if st is not None and st.driving else ("idle" if not running else "waiting"))),
            "last_node": st.lastNodeId if st is not None else "",
            "position": [round(pos.x, 2), round(pos.y, 2)] if pos is not None else None,
            "battery": round(st.batteryState.batteryCharge, 1) if st is not None and st.batteryState is not None else None}


def upcoming(site, now: datetime, n: int = UPCOMING, off=frozenset(), bookings=()) -> list[dict]:
    """The site's next ``n`` patrols after ``now`` (aware, any zone), in its local time: its
    scheduled ones (less the entries switched ``off``) and the ``bookings`` (mission.site.schedule)."""
    from mission.site.schedule import runs_on

    local = now.astimezone(site.zone)
    runs = [(b.when, {"key": b.key, "kind": "booked", "booking": b.id, "by": b.by}, b) for b in bookings if b.when > local]
    for k in range(HORIZON_DAYS + 1):
        runs += [(r.when, {"key": r.key, "kind": "daily", "entry": r.entry.name}, r) for r in runs_on(site, local.date() + timedelta(days=k), off)
                 if r.when > local]
        if len(runs) >= n + len(bookings):
            break
    runs.sort(key=lambda t: (t[0], t[1]["key"]))
    return [{**row, "at": when.astimezone(site.zone).isoformat(timespec="minutes"), "robots": run.request["robots"]}
            for when, row, run in runs[:n]]


def site_status(site_name: str, started_at: float, core, alarms: list[dict], next_runs: list[dict]) -> dict:
    """The site's answer on ``patrol/{site}/fleet``: its running missions, robots, open alarms
    (``alarms``: the open findings, as ``patrol alarms`` lists them) and next patrols; ``started_at``: when its
    service started (a restart shows as a later one)."""
    running = [{"mission_id": mid, "status": "running", "robots": [rp.robot.id for rp in plan.robots]}
               for mid, plan in sorted(core.plans.items()) if mid not in core.ended]
    return {"site": site_name, "alive": True, "started_at": started_at, "missions": running,
            "robots": [robot_row(rid, core.progress[rid], core.plans) for rid in sorted(core.progress)],
            "alarms": list(alarms),
            "next": next_runs}


def claim_conflict(site: str, me: str, claims) -> str:
    """What a site's service makes of the claims it sees on its keys (``claims``: (site,
    claimant) of every service's ``claim_key`` token, its own ``me`` among them): "" when they
    are its own alone; else why not: its site served by a second process too, or another
    site's service on the same keys (sites without namespaces linked), whose robots it cannot
    tell from its own."""
    others = sorted({(s, c) for s, c in claims if c and c != me})
    twins = [c for s, c in others if s == site]
    foreign = sorted({s for s, _c in others if s != site})
    why = []
    if twins:
        why.append(f"site {site} is served by another process too (claimant {', '.join(twins)}): two services would give its robots two orders")
    if foreign:
        why.append(f"the service of {'site' if len(foreign) == 1 else 'sites'} {', '.join(foreign)} is on this site's keys: "
                   "their robots cannot be told from this site's (start each site with --namespace)")
    return "; ".join(why)


def claims_seen(keys) -> dict:
    """Site -> {namespace: claimants} from the service liveliness a control room hears (``keys``:
    (namespace, key) of each ``service_key`` and ``claim_key`` token; a service of an older
    version holds only the first, claimant "")."""
    from transport.keys import parse_claim_key

    out: dict = {}
    for ns, key in keys:
        parsed = parse_claim_key(key)
        if parsed is not None:
            site, claimant = parsed
            out.setdefault(site, {}).setdefault(ns, set()).add(claimant)
    return {site: {ns: ({c for c in cs if c} or {""}) for ns, cs in by_ns.items()} for site, by_ns in out.items()}


def history_doc(site_name: str, missions: list, findings: list[dict], since: float | None = None) -> dict:
    """The site's answer on ``patrol/{site}/history``: its missions (mission.service.store rows, as
    ``patrol missions --json`` prints them) and findings, those since ``since`` if given."""
    rows = [m.to_dict() for m in missions if since is None or m.updated_at >= since]
    return {"site": site_name, "missions": rows,
            "findings": [f for f in findings if since is None or f["at"] >= since]}


MAX_STATUS_BYTES = 1_000_000  # a site's status larger than this is malformed (a real one is a few kB)


class _Doc(BaseModel):
    model_config = ConfigDict(extra="allow", strict=True)


class _Mission(_Doc):
    mission_id: str
    status: str
    robots: list[str] = []


class _Robot(_Doc):
    id: str
    alive: bool
    state: str
    last_node: str = ""


class _Alarm(_Doc):
    id: str
    status: str
    point: str
    text: str


class _Next(_Doc):
    key: str
    at: str


class SiteStatus(_Doc):
    """The schema of a site's answer on ``patrol/{site}/fleet`` (``site_status``), as far as a
    control room reads it: more keys may come, those it reads must be of their types."""

    site: str
    alive: bool = True
    missions: list[_Mission]
    robots: list[_Robot]
    alarms: list[_Alarm] = []
    next: list[_Next] = []


def read_status(site: str, raw: bytes) -> tuple[dict | None, str]:
    """A site's status reply: (the document, '') or (None, why it is malformed): too large, not
    JSON, not of the schema, or about another site."""
    from transport.errors import TransportError
    from transport.messages import decode_json

    if len(raw) > MAX_STATUS_BYTES:
        return None, f"its status is {len(raw):,} bytes, over the {MAX_STATUS_BYTES:,} a control room reads"
    try:  # (as every message is read: no NaN, nothing nested deeper than a status is, valid UTF-8)
        doc = decode_json(raw, "status")
    except TransportError as exc:
        return None, f"its status is not JSON a control room reads: {str(exc).removeprefix('status: ')}"
    try:
        SiteStatus.model_validate(doc)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "the document"
        return None, f"its status does not follow the schema: {where}: {first['msg']}"
    if doc["site"] != site:
        return None, f"its status names site {doc['site']!r}"
    return doc, ""


NO_NAMESPACE = ("its service runs without a namespace: linked with another site, the two sites' robots cannot be told apart "
                "(start the site's service, robots and router with --namespace SITE)")


def conflict_entry(site: str, claimants: list[dict]) -> dict:
    """A site that more than one service answers for (``claimants``: each {"namespace",
    "claimant"} and what its status said, if it answered): listed as a conflict, each claimant
    shown, none believed."""
    where = "; ".join(f"{c['claimant'] or 'a service'}" + (f" under namespace {c['namespace']}" if c["namespace"] else " without namespace")
                      for c in claimants)
    return {"site": site, "namespace": "", "alive": True, "missions": [], "robots": [], "alarms": [], "next": [],
            "conflict": claimants, "note": f"{len(claimants)} services answer for this site ({where}): which one is the site's is not known"}


def fleet_view(alive: dict, replies: dict, expect=(), malformed=None, conflicts=None) -> dict:
    """The control room's view (``patrol fleet --json``, **fixed**): ``alive``: site -> the
    namespace its service's token came from; ``replies``: site -> (namespace, its status);
    ``expect``: sites that should be there; ``malformed``: site -> (namespace, why) for those
    whose status ``read_status`` refused; ``conflicts``: site -> its claimants, for those more
    than one service answers for (``conflict_entry``). A site whose token is there but whose
    status did not come is alive with nothing more known; one expected and absent is not alive;
    one whose status was malformed is listed with why (``malformed``); one whose service has no
    namespace carries a ``warning``; and no site hides another."""
    malformed, conflicts = malformed or {}, conflicts or {}
    out = []
    for name in sorted(set(alive) | set(replies) | set(expect) | set(malformed) | set(conflicts)):
        if name in conflicts:
            out.append(conflict_entry(name, conflicts[name]))
        elif name in malformed and name not in replies:
            ns, why = malformed[name]
            out.append({"site": name, "namespace": ns, "alive": name in alive, "missions": [], "robots": [], "alarms": [], "next": [],
                        "malformed": why, "note": why})
        elif name in replies:
            ns, doc = replies[name]
            out.append({**doc, "site": name, "namespace": ns, "alive": name in alive or bool(doc.get("alive"))})
        elif name in alive:
            out.append({"site": name, "namespace": alive[name], "alive": True, "missions": [], "robots": [], "alarms": [], "next": [],
                        "note": "its service is alive and did not answer in time"})
        else:
            out.append({"site": name, "namespace": "", "alive": False, "missions": [], "robots": [], "alarms": [], "next": [],
                        "note": "no answer: its service is not running or the link to it is down"})
    for entry in out:
        if entry["site"] in alive and not entry["namespace"] and entry["site"] not in conflicts:
            entry["warning"] = NO_NAMESPACE
    return {"sites": out}
