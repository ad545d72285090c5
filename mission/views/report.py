"""The patrol report (``patrol report --records DIR --mission ID --out DIR``, **fixed**):
``report.html``, ``report.pdf`` (the same HTML rendered by WeasyPrint) and ``results.csv``.

``build`` is pure: from the mission as stored, the site's points, the readings and findings
kept, and what the record's integrity checks said, it makes a ``Report``: the alarms first
(worst first), every point of the patrol (value, limit, status, rule), the points not read and
why, each measured point's trend over its last patrols, and the record's digest and signature.
``html`` and ``csv_text`` render it; ``write_report`` is the edge: it opens the state and the
record, draws the map and the trends, and writes the files (each whole or not at all).
"""

from __future__ import annotations

import csv
import html as _html
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

from mission.results.grading import RANK
from mission.site.units import shown
from mission.results.summary import _finals, iso, shown_value

TREND_OF = 8  # patrols a trend chart shows
NOT_VISITED = "not visited"


@dataclass(frozen=True)
class Row:
    """One point of the patrol."""

    point: str
    name: str
    kind: str
    value: object
    unit: str
    limit: str
    status: str
    rule: str
    text: str
    robot: str = ""
    at: str = ""
    attempts: int = 0
    finding: str = ""  # its finding's number and answer (F3, acknowledged by ...)


@dataclass(frozen=True)
class Report:
    site: str
    mission_id: str
    status: str
    reason: str
    started: str
    robots: tuple[str, ...]
    rows: tuple[Row, ...]
    findings: tuple[dict, ...]  # the mission's warnings and alarms, worst first
    integrity: tuple[str, ...]  # per record part: its digest and signature, or what is wrong
    trends: tuple = ()  # (point, unit, [(label, value, status)], {limit: value})
    carried: tuple[str, ...] = ()

    @property
    def unread(self) -> list[Row]:
        return [r for r in self.rows if r.status == "not-read"]

    def counts(self) -> dict:
        out: dict = {}
        for r in self.rows:
            out[r.status] = out.get(r.status, 0) + 1
        return out


def limit_text(measure) -> str:
    if measure is None:
        return ""
    if measure.kind == "position":
        return f"expect {measure.expect}"
    parts = [f"{name} {sign} {getattr(measure, key):g} {shown(measure.unit)}" for key, name, sign in
             (("alarm", "alarm", ">"), ("warn", "warn", ">"), ("warn_below", "warn", "<"), ("alarm_below", "alarm", "<"))
             if getattr(measure, key) is not None]
    if measure.group:
        parts.append(f"vs group {measure.group}")
    return ", ".join(parts) or "no limits"


def build(mission, points, readings, findings, integrity, carried=()) -> Report:
    """``mission``: mission.service.tables MissionRow; ``points``: the site's PointConfigs; ``readings``:
    every stored reading of the site (for the trends; this mission's fill the table);
    ``findings``: the mission's; ``integrity``: one line per record part."""
    by_id = {p.id: p for p in points}
    asked = [pid for rev in mission.revisions[:1] if isinstance(rev.get("points"), list) for pid in rev["points"]]
    planned = list(dict.fromkeys([*asked, *(s for r in mission.robots for s in r.stops if s in by_id)]))
    finals = _finals(readings)
    mine = {r["point"]: r for r in finals if r["mission_id"] == mission.id}
    attempts: dict = {}
    for r in readings:
        if r["mission_id"] == mission.id:
            attempts[r["point"]] = attempts.get(r["point"], 0) + 1
    answer = {}
    for f in findings:
        how = ("rejected as a false alarm" if f["rejected"] else "acknowledged") + f" by {f['closed_by']}" if f["closed_by"] else (
            f["resolved"] or "open")
        answer[f["point"]] = f"F{f['id']} {how}" + (f": {f['note']}" if f.get("note") else "")
    rows = []
    for pid in planned:
        p = by_id.get(pid)
        m = p.measure if p is not None else None
        r = mine.get(pid)
        if r is None:
            rows.append(Row(pid, p.name if p else "", m.kind if m else "", None, m.unit if m else "", limit_text(m), NOT_VISITED,
                            "", "no reading came: the robot did not reach it", finding=answer.get(pid, "")))
            continue
        rows.append(Row(pid, p.name if p else "", m.kind if m else "", shown_value(r), r["unit"] or "", limit_text(m), r["status"], r["rule"],
                        r["grade"].get("text", ""), r["robot"], iso(r["at"]), attempts.get(pid, 1), answer.get(pid, "")))
    rows.sort(key=lambda row: (-RANK.get(row.status, 2.5), planned.index(row.point)))  # (the alarms first)
    trends = []
    for pid in planned:
        p = by_id.get(pid)
        if p is None or p.measure is None or p.measure.kind == "position":
            continue
        mine_up_to = [r for r in finals if r["point"] == pid and isinstance(shown_value(r), (int, float))]  # (not-read: no point on it)
        if not mine_up_to:
            continue
        limits = {k: getattr(p.measure, k) for k in ("alarm", "warn", "warn_below", "alarm_below") if getattr(p.measure, k) is not None}
        last = mine_up_to[-TREND_OF:]
        trends.append((pid, p.measure.unit, [(iso(r["at"])[5:10], r["value"], r["status"]) for r in last], limits))
    worst = sorted((f for f in findings if f["status"] in ("alarm", "warn")), key=lambda f: (-RANK[f["status"]], f["at"]))
    return Report(mission.site, mission.id, mission.status, mission.reason, iso(mission.started_at), tuple(r.robot for r in mission.robots),
                  tuple(rows), tuple(worst), tuple(integrity), tuple(trends), tuple(carried))


def _value(v) -> str:
    if v is None:
        return ""
    return f"{v:g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


CSS = """
body { font-family: "DejaVu Sans", sans-serif; font-size: 10pt; color: #222; margin: 1.5em; }
h1 { font-size: 16pt; margin-bottom: 0.2em; } h2 { font-size: 12pt; margin-top: 1.4em; border-bottom: 1px solid #bbb; }
table { border-collapse: collapse; width: 100%; margin: 0.4em 0; } th, td { border: 1px solid #ccc; padding: 3px 5px; text-align: left; vertical-align: top; }
th { background: #eee; } td.num { text-align: right; white-space: nowrap; }
.ok { background: #e3f4e3; } .warn { background: #fff0d0; } .alarm { background: #fbd5d5; font-weight: bold; }
.not-read { background: #e6e6e6; } .not-visited { background: #fff; color: #777; }
.meta td { border: none; padding: 1px 8px 1px 0; } img { max-width: 100%; } img.trends { max-height: 245mm; display: block; margin: 0 auto; } h2 { break-after: avoid; } .small { font-size: 8pt; color: #555; }
@page { size: A4; margin: 12mm; @bottom-right { content: "page " counter(page) " of " counter(pages); font-size: 8pt; } }
"""


def html(report: Report, images: dict) -> str:
    """The report as one HTML page; ``images``: {"map": src, "trends": src} (files beside it)."""
    e = _html.escape
    counts = report.counts()
    out = [f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>Patrol report {e(report.mission_id)}</title>",
           f"<style>{CSS}</style></head><body>",
           f"<h1>Patrol report: {e(report.site)}</h1><table class='meta'>",
           f"<tr><td>mission</td><td>{e(report.mission_id)}</td></tr><tr><td>started</td><td>{e(report.started)}</td></tr>",
           f"<tr><td>status</td><td>{e(report.status)}{(': ' + e(report.reason)) if report.reason else ''}</td></tr>",
           f"<tr><td>robots</td><td>{e(', '.join(report.robots))}</td></tr>",
           "<tr><td>points</td><td>" + e(", ".join(f"{n} {s}" for s, n in sorted(counts.items(), key=lambda kv: -RANK.get(kv[0], 2.5)))) + "</td></tr>",
           "</table>"]
    out.append("<h2>Alarms and warnings</h2>")
    if report.findings:
        out.append("<table><tr><th>finding</th><th>point</th><th>status</th><th>reading and rule</th><th>robot, time</th><th>answer</th></tr>")
        for f in report.findings:
            how = (("rejected (false alarm)" if f["rejected"] else "acknowledged") + f" by {f['closed_by']}"
                   + (f": {f['note']}" if f.get("note") else "")) if f["closed_by"] else (f["resolved"] or "open")
            out.append(f"<tr class='{e(f['status'])}'><td>F{f['id']}</td><td>{e(f['point'])}</td><td>{e(f['status'])}</td>"
                       f"<td>{e(f['text'])}</td><td class='small'>{e(f['robot'])}, {e(iso(f['at']))}</td><td>{e(how)}</td></tr>")
        out.append("</table>")
    else:
        out.append("<p>None.</p>")
    out.append("<h2>The map</h2>")
    if images.get("map"):
        out.append(f"<img src='{e(images['map'])}' alt='the site map, each point coloured by its status'>")
    out.append("<h2>Every point</h2><table><tr><th>point</th><th>kind</th><th>value</th><th>limit</th><th>status</th><th>rule</th><th>robot, time, attempts</th></tr>")
    for r in report.rows:
        cls = r.status.replace(" ", "-")
        out.append(f"<tr class='{e(cls)}'><td>{e(r.point)}<br><span class='small'>{e(r.name)}</span></td><td>{e(r.kind)}</td>"
                   f"<td class='num'>{e(_value(r.value))} {e(shown(r.unit))}</td><td class='small'>{e(r.limit)}</td><td>{e(r.status)}</td>"
                   f"<td class='small'>{e(r.rule)}</td><td class='small'>{e(r.robot)} {e(r.at)}{(' x' + str(r.attempts)) if r.attempts > 1 else ''}"
                   f"{('<br>' + e(r.finding)) if r.finding else ''}</td></tr>")
    out.append("</table>")
    out.append("<h2>Not read</h2>")
    missing = [r for r in report.rows if r.status in ("not-read", NOT_VISITED)]
    if missing:
        out.append("<table><tr><th>point</th><th>why</th><th>attempts</th><th>carried into the next patrol</th></tr>")
        for r in missing:
            carried = "no: " + r.finding if r.finding and "by" in r.finding else "yes, until it is read or answered"
            out.append(f"<tr class='{e(r.status.replace(' ', '-'))}'><td>{e(r.point)}</td><td>{e(r.text.removeprefix('not read: '))}</td>"
                       f"<td>{r.attempts}</td><td>{e(carried)}</td></tr>")
        out.append("</table>")
    else:
        out.append("<p>Every point was read.</p>")
    if report.carried:
        out.append("<p class='small'>Carried over into this patrol, not read before: " + e(", ".join(report.carried)) + "</p>")
    out.append("<h2>Trends over the last patrols</h2>")
    if images.get("trends"):
        out.append(f"<img class='trends' src='{e(images['trends'])}' alt='each measured point over its last patrols with its limits'>")
    else:
        out.append("<p>No measured point has readings yet.</p>")
    out.append("<h2>The record</h2><ul>" + "".join(f"<li>{e(line)}</li>" for line in report.integrity) + "</ul>")
    out.append("<p class='small'>Grades: limits from the site file; similar components compared by NETA MTS Table 100.18 (ΔT 1-3 °C "
               "investigate, 4-15 °C repair as time permits, above 15 °C repair immediately), or by DL/T 664's relative temperature "
               "difference δ with an ambient reference; each point against the median of its last good readings.</p></body></html>")
    return "\n".join(out)


CSV_FIELDS = ("point", "name", "kind", "value", "unit", "limit", "status", "rule", "robot", "at", "attempts", "finding")


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")  # what a spreadsheet may take for a formula (OWASP: CSV injection)


def csv_cell(value) -> str:
    """A cell of results.csv: a number as itself (a finite one; -3.5 stays a number); any
    other text that a spreadsheet would run as a formula (it begins with = + - @, a tab or a
    CR) is neutralised with a leading apostrophe, as OWASP's CSV-injection rule says."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return _value(value) if math.isfinite(value) else ""
    text = "" if value is None else str(value)
    return "'" + text if text.startswith(FORMULA_START) else text


def csv_text(report: Report) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_FIELDS)
    for r in report.rows:
        w.writerow([csv_cell(v) for v in (r.point, r.name, r.kind, r.value, shown(r.unit), r.limit, r.status, r.rule, r.robot, r.at,
                                          r.attempts, r.finding)])
    return buf.getvalue()


REPORT_FILES = ("map.png", "trends.png", "report.html", "results.csv", "report.pdf")


@dataclass
class Written:
    out_dir: Path
    files: list = field(default_factory=list)
    report: Report | None = None


def integrity_of(paths) -> list[str]:
    """One line per record part: its digest and signature, or what is wrong with it."""
    from transport.errors import TransportError
    from transport.record import check_digest, check_signature, read

    out = []
    for p in paths:
        p = Path(p)
        if not p.is_file():
            out.append(f"{p.name}: missing")
            continue
        try:
            contents = read(p)
        except TransportError as exc:
            out.append(f"{p.name}: {exc}".replace(str(p), p.name))
            continue
        try:
            check_digest(p.name, contents)
            sig = check_signature(contents)
            out.append(f"{p.name}: {len(contents.messages)} messages, SHA-256 {contents.metadata['digest']['sha256']}; {sig}")
        except TransportError as exc:
            out.append(f"{p.name}: {exc}")
    return out


def write_report(records_dir, mission_id: str, out_dir) -> Written:
    """Write the report of ``mission_id`` (kept in the state of ``records_dir``) into ``out_dir``.
    StateError / ConfigError name what is missing."""
    import os
    import tempfile

    from mission.audit.check import recorded_site
    from mission.errors import ConfigError, StateError
    from mission.service.store import STATE_FILE, StateStore
    from transport.errors import TransportError
    from transport.record import read

    state = Path(records_dir) / STATE_FILE
    if not state.is_file():
        raise StateError(f"{state}: no mission state here (patrol serve --records {records_dir} writes it)")
    store = StateStore(state)
    try:
        mission = next((m for m in store.missions() if m.id == mission_id), None)
        if mission is None:
            raise StateError(f"{state}: no mission {mission_id!r} (patrol missions --records {records_dir} lists them)")
        readings = store.readings(site=mission.site)
        findings = [f for f in store.findings(mission.site) if f["mission_id"] == mission_id]
    finally:
        store.close()
    if not mission.records:
        raise StateError(f"mission {mission_id}: no record was written (it ran without --records?)")
    first = Path(mission.records[0])
    try:
        contents = read(first)
    except TransportError as exc:
        raise ConfigError(f"{first}: the mission's record cannot be read: {exc}") from None
    import json

    from mission.audit.check import _plans
    from mission.views.figures import draw_findings, draw_trends
    from mission.audit.log import EVENTS_TOPIC

    carried = tuple(json.loads(d).get("text", "").split(":")[0] for topic, _s, _t, d in contents.messages
                    if topic == EVENTS_TOPIC and json.loads(d).get("kind") == "carried over")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"{out_dir}: not a folder: the report cannot be written there")
    taken = [out_dir / n for n in REPORT_FILES if (out_dir / n).exists() and not (out_dir / n).is_file()]
    if taken:  # (checked before anything is written: a report is written whole or not at all)
        raise ConfigError(f"{taken[0]}: not a file (a folder?): the report's {taken[0].name} cannot replace it; move it away")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".report-") as tmp:
        tmp = Path(tmp)
        site = recorded_site(contents, contents.metadata["inputs"], tmp / "site")
        report = build(mission, site.config.inspection, readings, findings, integrity_of(mission.records), carried)
        status = {r.point: r.status for r in report.rows}
        points = [(p.id, p.pose[0], p.pose[1], status[p.id]) for p in site.config.inspection if p.id in status]
        plans = _plans(contents)
        routes = [list(zip(rp["trajectory"]["x"], rp["trajectory"]["y"])) for rp in (plans[-1]["robots"] if plans else [])]
        draw_findings(tmp / "map.png", site.grid, points, routes, f"{report.site}: {report.mission_id}")
        images = {"map": "map.png"}
        if report.trends:
            draw_trends(tmp / "trends.png", report.trends)
            images["trends"] = "trends.png"
        page = html(report, images)
        (tmp / "report.html").write_text(page, encoding="utf-8")
        (tmp / "results.csv").write_text(csv_text(report), encoding="utf-8")
        import logging
        import warnings

        from weasyprint import HTML

        for name in ("weasyprint", "fontTools"):  # (their notes on fonts are not the reader's business)
            logging.getLogger(name).setLevel(logging.ERROR)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            HTML(string=page, base_url=str(tmp)).write_pdf(tmp / "report.pdf")
        files = []
        for name in REPORT_FILES:
            if (tmp / name).exists():
                os.replace(tmp / name, out_dir / name)
                files.append(out_dir / name)
        if "trends" not in images:
            (out_dir / "trends.png").unlink(missing_ok=True)
    return Written(out_dir, files, report)
