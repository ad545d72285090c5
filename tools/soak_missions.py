#!/usr/bin/env python3
"""Soak the mission service with many missions back to back, and watch what its process holds.

    python tools/soak_missions.py [--missions 1000] [--speed 150] [--points T1-front,C4]
                                  [--site configs/sites/demo/site.yaml] [--out soak-missions/]
                                  [--smaps-every N] [--serve-env KEY=VALUE ...]

Three processes, as on a site: ``patrol serve`` listening on a free port of 127.0.0.1 (its
records and state file in ``OUT/records``), and one ``patrol robot`` per robot of the site
connected to it, driving ``--speed`` times faster than real time. From here, one mission at a
time is requested over the service's queryable (``mission.service.client.request_mission``), for
every robot of the site and the few ``--points`` given (small missions keep the soak fast: the
service does the same work per mission whatever its size, in proportion), and waited for until
the state file says it ended. After each one, the service's process is sampled from /proc: its
resident memory (VmRSS), its threads, its open file descriptors, and the size of the state file
(with its write-ahead log) and of the records folder; with ``--smaps-every N``, a copy of its
``/proc/PID/smaps`` after mission 1 and every N (``OUT/smaps/``: where the memory is, by mapping).

It writes ``OUT/soak.csv`` (one row per mission) and ``OUT/soak.png`` (the four curves against
the mission number), prints progress on stderr, and at the end the resident memory after the
last mission as a ratio of its value after mission 50 (issue 38's target: within 5 %, with the
threads and file descriptors constant). ``--missions`` can be cut short with Ctrl-C or SIGTERM: what was
sampled is written all the same.
"""

from __future__ import annotations

import argparse
import csv
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIELDS = ("mission", "wall_s", "status", "rss_mb", "threads", "fds", "state_mb", "records_mb", "mission_id")
REFERENCE = 50  # the mission whose resident memory the last one is compared with


def sample(pid: int) -> dict:
    """What process ``pid`` holds now, from /proc: resident memory (MB), threads, open file descriptors."""
    status = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        status[key] = value.strip()
    return {"rss_mb": int(status["VmRSS"].split()[0]) / 1024, "threads": int(status["Threads"]),
            "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def folder_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def state_mb(records: Path) -> float:
    """The state file and its write-ahead log, MB."""
    return sum(f.stat().st_size for f in records.glob("state.sqlite*") if f.is_file()) / 1e6


def mission_status(records: Path, mission_id: str) -> str:
    """The mission's status in the service's state file ('' while not there yet), read only."""
    path = records / "state.sqlite"  # (mission.service.store.STATE_FILE)
    if not path.is_file():
        return ""
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=5.0)
    try:
        row = db.execute("SELECT status FROM missions WHERE id = ?", (mission_id,)).fetchone()
    except sqlite3.OperationalError:  # (locked a moment, or not made yet)
        return ""
    finally:
        db.close()
    return row[0] if row else ""


def ratio(rows: list[dict], key: str = "rss_mb", reference: int = REFERENCE) -> float | None:
    """The value after the last mission over its value after mission ``reference`` (None: not that many)."""
    ref = next((r[key] for r in rows if r["mission"] == reference), None)
    return rows[-1][key] / ref if ref and len(rows) > reference else None


def slope_per_mission(rows: list[dict], key: str = "rss_mb", after: int = REFERENCE) -> float | None:
    """The least-squares growth per mission of ``key`` over the missions after ``after``."""
    import numpy as np

    tail = [(r["mission"], r[key]) for r in rows if r["mission"] > after]
    if len(tail) < 3:
        return None
    x, y = np.array(tail, dtype=float).T
    return float(np.polyfit(x, y, 1)[0])


def read_csv(path: Path) -> list[dict]:
    """Rows of an earlier ``soak.csv``, numbers as numbers."""
    with open(path, newline="") as f:
        return [{k: (v if k in ("status", "mission_id") else float(v) if "." in v else int(v)) for k, v in r.items()} for r in csv.DictReader(f)]


def plot(rows: list[dict], path: Path, title: str, other: list[dict] | None = None, labels=("this run", "compared")) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["mission"] for r in rows]
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, key, label in zip(axes, ("rss_mb", "threads", "fds", "state_mb"),
                              ("resident memory (MB)", "threads", "open file descriptors", "state file (MB)")):
        ax.plot(n, [r[key] for r in rows], lw=1, label=labels[0])
        if other:
            ax.plot([r["mission"] for r in other], [r[key] for r in other], lw=1, alpha=0.8, label=labels[1])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if key == "rss_mb":
            ax.set_ylim(0, max(r[key] for r in [*rows, *(other or [])]) * 1.1)
            if other:
                ax.legend(loc="lower right")
    axes[-1].set_xlabel("missions ended")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _free_endpoint() -> str:
    sys.path.insert(0, str(ROOT))
    from transport.loopback import free_endpoint

    return free_endpoint()


def _start(args, out: Path, endpoint: str) -> tuple[subprocess.Popen, list[subprocess.Popen]]:
    """``patrol serve`` and the robots, their output in OUT/*.log."""
    patrol = str(Path(sys.executable).with_name("patrol"))
    site = str(args.site)
    serve = subprocess.Popen([patrol, "serve", "--site", site, "--records", str(out / "records"), "--fresh", "--listen", endpoint,
                              "--lost-grace", str(args.lost_grace)], stdout=subprocess.DEVNULL, stderr=open(out / "serve.log", "w"),
                             env={**os.environ, **dict(kv.split("=", 1) for kv in args.serve_env)})
    from mission.site.loading import load_site

    robots = [subprocess.Popen([patrol, "robot", "--site", site, "--id", r.id, "--speed", str(args.speed), "--rate", "20",
                                "--connect", endpoint], stdout=subprocess.DEVNULL, stderr=open(out / f"{r.id}.log", "w"))
              for r in load_site(args.site).config.robots]
    return serve, robots


def _one(session, site_name: str, args, records: Path) -> tuple[str, str]:
    """Request one mission and wait for its end: (mission id, status)."""
    from mission.service.client import request_mission
    from planner.errors import PlanningError

    deadline = time.monotonic() + args.mission_timeout
    while True:
        try:
            reply = request_mission(session, site_name, {"points": args.points, "robots": "all"}, timeout=args.mission_timeout)
            break
        except PlanningError as exc:  # (the service not up yet, or the robots not back: asked again)
            if time.monotonic() > deadline:
                raise
            if "robots busy" not in str(exc) and "no mission service is reachable" not in str(exc):
                raise
            time.sleep(0.2)
    mid = reply["mission_id"]
    while time.monotonic() < deadline:
        status = mission_status(records, mid)
        if status and status != "active":
            return mid, status
        time.sleep(0.1)
    return mid, "timed out"


def soak(args) -> list[dict]:
    from mission.site.loading import load_site
    from transport.zenoh import LinkOptions, open_session

    out = Path(args.out)
    (out / "records").mkdir(parents=True, exist_ok=True)
    site_name = load_site(args.site).config.site
    endpoint = _free_endpoint()
    serve, robots = _start(args, out, endpoint)
    rows: list[dict] = []
    t0 = time.monotonic()
    session = open_session(LinkOptions(connect=(endpoint,)))
    try:
        with open(out / "soak.csv", "w", newline="") as f:
            w = csv.DictWriter(f, FIELDS)
            w.writeheader()
            for k in range(1, args.missions + 1):
                if serve.poll() is not None:
                    print(f"patrol serve ended (exit {serve.returncode}): see {out / 'serve.log'}", file=sys.stderr)
                    break
                mid, status = _one(session, site_name, args, out / "records")
                time.sleep(args.settle)
                row = {"mission": k, "wall_s": round(time.monotonic() - t0, 1), "status": status, **sample(serve.pid),
                       "state_mb": state_mb(out / "records"), "records_mb": folder_mb(out / "records"), "mission_id": mid}
                rows.append(row)
                if args.smaps_every and (k == 1 or k % args.smaps_every == 0):
                    (out / "smaps").mkdir(exist_ok=True)
                    (out / "smaps" / f"mission-{k:04d}.txt").write_text(Path(f"/proc/{serve.pid}/smaps").read_text())
                w.writerow({key: (round(v, 3) if isinstance(v, float) else v) for key, v in row.items()})
                f.flush()
                if k == 1 or k % args.every == 0:
                    print(f"mission {k}: {status}, RSS {row['rss_mb']:.1f} MB, {row['threads']} threads, {row['fds']} fds, "
                          f"state {row['state_mb']:.2f} MB, records {row['records_mb']:.1f} MB, {row['wall_s']:.0f} s", file=sys.stderr)
    except KeyboardInterrupt:
        print("cut short: writing what was sampled", file=sys.stderr)
    finally:
        session.close()
        for p in (*robots, serve):
            p.send_signal(signal.SIGINT)
        for p in (*robots, serve):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    return rows


def summary(rows: list[dict]) -> str:
    if not rows:
        return "no mission ended"
    last = rows[-1]
    r = ratio(rows)
    slope = slope_per_mission(rows)
    after = [x for x in rows if x["mission"] >= REFERENCE]
    lines = [f"{len(rows)} missions; statuses: " + ", ".join(f"{s} {sum(1 for x in rows if x['status'] == s)}" for s in sorted({x['status'] for x in rows})),
             f"RSS after mission 1: {rows[0]['rss_mb']:.1f} MB; after the last ({last['mission']}): {last['rss_mb']:.1f} MB"]
    if r is not None:
        lines.append(f"RSS after the last / after mission {REFERENCE}: {r:.3f} (target within 5 %: {'met' if abs(r - 1) <= 0.05 else 'NOT met'}); "
                     f"trend after mission {REFERENCE}: {slope * 1000:+.1f} kB a mission")
        lines.append(f"threads from mission {REFERENCE} on: {min(x['threads'] for x in after)} to {max(x['threads'] for x in after)}; "
                     f"fds: {min(x['fds'] for x in after)} to {max(x['fds'] for x in after)}")
    lines.append(f"state file: {rows[0]['state_mb']:.2f} MB after mission 1, {last['state_mb']:.2f} MB after the last; "
                 f"records {last['records_mb']:.1f} MB")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", type=int, default=1000)
    ap.add_argument("--speed", type=float, default=150.0, help="the robots' time factor (default 150)")
    ap.add_argument("--points", default="T1-front,C4", help="the points of each mission, comma-separated (default T1-front,C4)")
    ap.add_argument("--site", type=Path, default=ROOT / "configs/sites/demo/site.yaml")
    ap.add_argument("--out", type=Path, default=Path("soak-missions"))
    ap.add_argument("--lost-grace", type=float, default=10.0)
    ap.add_argument("--mission-timeout", type=float, default=300.0, help="wall seconds one mission may take (default 300)")
    ap.add_argument("--settle", type=float, default=0.5, help="wall seconds after a mission ends before sampling (default 0.5)")
    ap.add_argument("--serve-env", action="append", default=[], metavar="KEY=VALUE",
                    help="an environment variable for patrol serve (repeatable; e.g. MALLOC_ARENA_MAX=2)")
    ap.add_argument("--smaps-every", type=int, default=0, metavar="N",
                    help="copy /proc/PID/smaps of patrol serve to OUT/smaps/mission-NNNN.txt after mission 1 and every N")
    ap.add_argument("--every", type=int, default=10, help="a progress line every this many missions")
    ap.add_argument("--compare", type=Path, help="an earlier run's soak.csv, drawn beside this one")
    ap.add_argument("--label", default="this run", help="this run's name on the plot, with --compare")
    ap.add_argument("--compare-label", default="compared", help="the earlier run's name on the plot")
    ap.add_argument("--plot-only", action="store_true", help="run nothing: plot OUT/soak.csv again (with --compare)")
    args = ap.parse_args(argv)
    args.points = [p for p in args.points.split(",") if p]
    sys.path.insert(0, str(ROOT))

    def stop(*_):
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):  # (a run started in the background has SIGINT ignored: either stops it, what was sampled kept)
        signal.signal(sig, stop)
    rows = read_csv(args.out / "soak.csv") if args.plot_only else soak(args)
    other = read_csv(args.compare) if args.compare else None
    if rows:
        plot(rows, args.out / "soak.png", f"patrol serve, {len(rows)} missions of {len(args.points)} points, {args.speed:g}x", other,
             (args.label, args.compare_label))
    print(summary(rows))
    print(f"wrote {args.out / 'soak.csv'} and {args.out / 'soak.png'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
