"""``patrol audit``, ``patrol replay`` and ``patrol records prune``: check a mission record, play
it back, prune the records folder."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from mission.cli.common import (
    EXIT_PLANNING,
    _link,
    _load_site,
    _n,
    _public_key,
    _say,
    _site_path,
    _stop_event,
    link_args,
)
from mission.errors import ConfigError, UsageError
from mission.site.text import printable


def _cmd_audit(args) -> int:
    from mission.audit.check import audit
    from mission.retention.pruning import recovered_copy
    from transport.record import recover

    path = Path(args.file)
    if not path.is_file():
        raise ConfigError(f"{path}: record not found")
    if args.recover:
        out = recovered_copy(path)
        n = recover(path, out)
        _say(f"recovered {_n(n, 'message')} from {path} into {out}")
        path = out
    report = audit(path, trusted_key=_public_key(args.public_key), accept_loss=args.accept_loss)
    for name, passed, detail in report.checks:
        _say(f"  [{'skip' if name in report.skipped else 'ok' if passed else 'FAIL'}] {name}: {detail}")
    for r in report.robots:
        done = [s for s in r.stops if s.reached_s is not None]
        clock = f"; times in the robot's time (it ran at {r.time_factor:g}x)" if r.time_factor != 1.0 else ""
        _say(f"  {r.robot}: {len(done)}/{_n(len(r.stops), 'stop')} reached, {_n(r.states, 'state')}, "
             f"largest deviation from the plan {r.max_deviation_m:.2f} m{clock}" + (f"; CANCELLED, {r.cancelled}" if r.cancelled else ""))
        for st in r.stops:
            when = f"{st.reached_s:8.1f} s" if st.reached_s is not None else "     not reached"
            _say(f"      {st.id:<16} planned {st.planned_eta_s:8.1f} s, reached {when}")
    if report.sampling:
        _say(f"  judged on: {report.sampling}")
    for line in report.operators:
        _say(printable(f"  operator: {line}"))
    strict = args.strict and report.skipped
    _say(f"audit of {path}: " + ("FAILED" if not report.ok else "FAILED (--strict: checks skipped)" if strict else "passed"
                                  + (f", {len(report.skipped)} check(s) skipped" if report.skipped else "")))
    if args.json:
        print(json.dumps(report.to_dict() | {"strict": bool(args.strict)}))
    return 0 if report.ok and not strict else EXIT_PLANNING


def _cmd_replay(args) -> int:
    import fnmatch
    import time

    from tqdm import tqdm

    from transport.keys import is_ours
    from transport.record import read
    from transport.zenoh import DEFAULT_ENDPOINT, open_session, reliable_publisher

    if not args.speed > 0:
        raise UsageError(f"--speed must be > 0, got {args.speed}")
    contents = read(args.file)
    messages = sorted((m for m in contents.messages if args.foxglove or is_ours(m[0])), key=lambda m: m[2])
    if args.topics:
        topics = sorted({m[0] for m in messages})
        messages = [m for m in messages if any(fnmatch.fnmatch(m[0], pat) for pat in args.topics)]
        if not messages:
            raise UsageError(f"--topics {' '.join(args.topics)}: no topic of {args.file} matches; its topics: {', '.join(topics)}")
    if not messages:
        raise ConfigError(f"{args.file}: no patrol/... messages to replay")
    if args.foxglove:
        return _replay_to_foxglove(args, contents, messages)
    stop = _stop_event()
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    publishers = {}
    try:
        for topic in dict.fromkeys(m[0] for m in messages):  # reliable, BLOCKing: a fast replay loses nothing
            publishers[topic] = reliable_publisher(session, topic)
        time.sleep(args.settle)
        start_wall, start_log = time.monotonic(), messages[0][2] if messages else 0
        for topic, _schema, t, data in tqdm(messages, desc="replay", unit="msg", file=sys.stderr, disable=None):
            delay = (t - start_log) / 1e9 / args.speed - (time.monotonic() - start_wall)
            if delay > 0 and stop.wait(delay):
                break
            publishers[topic].put(data)
    finally:
        for p in publishers.values():
            p.undeclare()
        session.close()
    _say(f"replayed {_n(len(messages), 'message')} from {args.file}")
    return 0


def _replay_to_foxglove(args, contents, messages) -> int:
    from tqdm import tqdm

    from transport.live import LiveServer, parse_address, play

    stop = _stop_event()
    host, port = parse_address(args.foxglove)
    server = LiveServer(host, port, name=f"substation-patrol replay {Path(args.file).name}")
    channels = {t: contents.channels[t] for t in dict.fromkeys(m[0] for m in messages)}
    try:
        server.advertise(channels)
        _say(f"replay: Foxglove live view on {server.url}; waiting for a client to subscribe (Ctrl-C to stop)")
        while not server.subscribed.wait(0.2):
            if stop.is_set():
                return 0
        if stop.wait(args.settle):
            return 0
        with tqdm(total=len(messages), desc="replay", unit="msg", file=sys.stderr, disable=None) as bar:
            n = play(server, ((t, when, data) for t, _s, when, data in messages), channels, args.speed, wait=stop.wait,
                     progress=lambda k: bar.update(k - bar.n))
        stop.wait(args.settle)  # the last frames reach the client
    finally:
        server.close()
    _say(f"replayed {_n(n, 'message')} from {args.file} to Foxglove")
    return 0


def _cmd_prune(args) -> int:
    from datetime import datetime, timezone

    from mission.service.recording import prune_records

    settings = _load_site(args).config.records
    if args.keep_days is None and settings.keep_days is None:
        raise UsageError(f"{_site_path(args)}: records.keep_days is not set (records are kept for ever); set it, or give --keep-days")
    report = prune_records(args.records, settings, dry_run=args.dry_run, keep_days=args.keep_days)
    verb = "would be" if args.dry_run else "archived" if settings.expired == "archive" else "deleted"
    when = datetime.fromtimestamp(report.cutoff, tz=timezone.utc).isoformat(timespec="seconds")
    for r in report.records:
        _say(f"  {r.mission_id} part {r.part}: {r.path} ({r.bytes / 1e6:.1f} MB) {verb}" + (f" -> {r.to}" if r.to else "")
             + (f"; {r.note}" if r.note else ""))
    _say(f"{_n(len(report.records), 'record part')} of missions ended before {when} ({report.keep_days} days) {verb}, "
         f"{report.bytes / 1e6:.1f} MB" + (f"; {report.resumed} prune(s) a cut-short run had begun finished" if report.resumed else ""))
    for f in report.failed:
        _say(f"  {f['mission_id']} part {f['part']}: {f['path']} could not be {verb}: {f['error']} (tried again the next run)")
    if report.state:
        st = report.state
        _say(f"state compacted: {st.get('readings', 0)} old readings folded into summaries, "
             f"{sum(st.get(k, 0) for k in ('revisions', 'robots', 'holds'))} rows of ended missions dropped, "
             f"{st['bytes_before'] / 1e6:.2f} MB -> {st['bytes_after'] / 1e6:.2f} MB")
    if args.json:
        print(json.dumps(report.to_dict()))
    return 1 if report.failed else 0


def add(sub) -> None:
    """Register these commands' parsers on ``sub``."""
    aud = sub.add_parser("audit", help="verify a mission record", description="Check a mission's MCAP record: complete, CRCs, digest, re-plan, stops, deviations.")
    aud.add_argument("file", help="MCAP record")
    aud.add_argument("--recover", action="store_true", help="first rewrite a truncated file into FILE.recovered.mcap, then audit that")
    aud.add_argument("--accept-loss", action="store_true", help="a recovered record that lost its cut-short tail may pass (the loss is stated)")
    aud.add_argument("--public-key", metavar="PEM", help="the service's public key: the record must be signed with its private key")
    aud.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    aud.add_argument("--strict", action="store_true", help="a check skipped (the re-plan of a record an earlier version wrote) fails the audit")
    aud.set_defaults(func=_cmd_audit)

    rep = sub.add_parser("replay", help="replay a mission record over Zenoh", description="Republish a record's messages with their relative timing.")
    rep.add_argument("file", help="MCAP record")
    rep.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (default 1)")
    rep.add_argument("--topics", action="append", metavar="PATTERN", help="only topics matching this pattern (fnmatch, repeatable), e.g. '*/state'")
    rep.add_argument("--settle", type=float, default=0.5, help="seconds to wait for subscribers before the first message, and after the last (default 0.5)")
    rep.add_argument("--foxglove", metavar="[HOST:]PORT", help="play every channel to the Foxglove app instead, on a live WebSocket server "
                     "(127.0.0.1 unless a host is given); starts when a client subscribes")
    link_args(rep)
    rep.set_defaults(func=_cmd_replay)

    rec = sub.add_parser("records", help="look after the records folder", description="The records folder of patrol serve.")
    rsub = rec.add_subparsers(dest="records_command", required=True)
    pru = rsub.add_parser("prune", help="delete or archive the records past records.keep_days",
                          description="Delete (or archive, records.expired: archive) the records of missions that ended more than "
                                      "records.keep_days ago, their digests kept in the state first; then compact the state. "
                                      "Active missions are never touched. patrol serve does this itself once a day.")
    pru.add_argument("site_file", nargs="?", metavar="SITE.yaml", help="the site file (its records: keys)")
    pru.add_argument("--site", help="the site file (instead of the positional)")
    pru.add_argument("--records", default="missions", help="the service's records folder (default ./missions)")
    pru.add_argument("--keep-days", type=_positive_days, help="instead of the site's records.keep_days")
    pru.add_argument("--dry-run", action="store_true", help="say what would be pruned; change nothing")
    pru.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    pru.set_defaults(func=_cmd_prune)


def _positive_days(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number of days, got {text!r}") from None
    if not 1 <= n <= 36500:
        raise argparse.ArgumentTypeError(f"must be 1 to 36500 days, got {n}")
    return n
