"""What every command shares: the site argument, the link options (built once, the way
zenoh-python's examples share ``add_config_arguments``), errors and exit codes, logging, signals."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mission.errors import ConfigError, UsageError
from mission.site.text import clock as _clock  # noqa: F401  (re-exported for the command modules)
from mission.site.text import counted as _n  # noqa: F401

EXIT_PLANNING = 1
EXIT_CONFIG = 2
DEMO = "the demo site"


def _point(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers separated by a comma), got {text!r}") from None
    return x, y


def _say(*parts) -> None:
    print(*parts, file=sys.stderr)


def _load_site(args):
    """The site of a command (positional or --site), its doubts printed on stderr."""
    from mission.site.loading import load_site

    site = load_site(_site_path(args), cache=False if getattr(args, "no_cache", False) else getattr(args, "cache", None) or True)
    for w in site.warnings:
        _say(f"warning: {w}")
    return site


def _site_path(args) -> str:
    pos, opt = getattr(args, "site_file", None), getattr(args, "site", None)
    if pos and opt and Path(pos) != Path(opt):
        raise UsageError(f"two site files given: {pos} and --site {opt}")
    path = pos or opt or getattr(args, "site_default", None)
    if path == DEMO:
        from mission.site.loading import demo_site

        path = str(demo_site())
    if not path:
        raise UsageError(f"patrol {args.command}: a site file is needed (SITE.yaml or --site SITE.yaml)")
    return path


def _ids(text: str | None):
    return "all" if text in (None, "all") else [t for t in text.split(",") if t]


def _point_ids(site, text: str | None):
    """--points: ids or tags of inspection points, or all."""
    return site.point_ids(_ids(text), "--points")


def _report_limits(plan) -> int:
    """Say what the plan could not do: points left out, windows missed, missions too long.
    Returns how many such things there are."""
    lim = plan.limits
    for rp in plan.robots:
        if "time limit" in rp.order.method:
            _say(f"  WARNING {rp.robot.id}: order {rp.order.method}")
    for u in lim.unserved:
        _say(f"  NOT SERVED {u.id}: {u.reason}")
    for late in lim.late:
        _say(f"  LATE {late.robot} at {late.id}: arrives {late.eta_s:.0f} s, window {late.window_s[0]:.0f}-{late.window_s[1]:.0f} s")
    for over in lim.over_max_mission:
        _say(f"  TOO LONG {over.robot}: {over.duration_s:.0f} s, max_mission_s {over.max_mission_s:.0f} s")
    if lim.reorders:
        factors = ", ".join(f"{r} x{f:.3f}" for r, f in lim.calibration)
        _say(f"  ordered again {_n(lim.reorders, 'time')} to meet the windows and max_mission_s (driving times scaled: {factors})")
    return lim.missed


def _link(args, listen_default=(), connect_default=()):
    from transport.zenoh import LinkOptions

    namespace = getattr(args, "namespace", None)
    if args.zenoh_config:  # the file says how to link; only options given on the command line go on top
        return LinkOptions(mode=args.mode, listen=tuple(args.listen or ()), connect=tuple(args.connect or ()), config_file=args.zenoh_config,
                           namespace=namespace)
    mode = args.mode or "peer"
    listen = args.listen or (list(listen_default) if mode != "client" else [])
    connect = args.connect or list(connect_default)
    return LinkOptions(mode=mode, listen=tuple(listen), connect=tuple(connect), namespace=namespace)


def _logging(verbose: bool = True) -> None:
    """The log: plain lines on stderr, or under systemd journal entries whose fields say the
    mission, robot and point a line is about (``mission.operations.journal``)."""
    import logging

    from mission.operations.journal import handler_for

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        handlers=[handler_for("%(asctime)s %(name)s: %(message)s", "%H:%M:%S")])


def _stop_event(interrupt: bool = False):
    """An event set by SIGINT or SIGTERM; installed before any session opens, so a signal that
    comes early still ends the command cleanly. ``interrupt``: the signal also raises
    KeyboardInterrupt in the main thread, to stop work in progress (drawing, waiting) at once;
    ``finally`` blocks close what is open."""
    import signal
    import threading

    done = threading.Event()

    def handler(*_):
        first = not done.is_set()
        done.set()
        if interrupt and first:
            raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return done


def _signing_key(path):
    """The Ed25519 private key (PEM) the records are signed with, or None."""
    if not path:
        return None
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    try:
        return load_pem_private_key(Path(path).read_bytes(), password=None)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a usable signing key: {exc}") from None


def _public_key(path) -> bytes | None:
    """The raw Ed25519 public key of a PEM file, or None."""
    if not path:
        return None
    from cryptography.hazmat.primitives.serialization import (
        Encoding,
        PublicFormat,
        load_pem_public_key,
    )

    try:
        return load_pem_public_key(Path(path).read_bytes()).public_bytes(Encoding.Raw, PublicFormat.Raw)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a usable public key: {exc}") from None


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("substation-patrol")
    except metadata.PackageNotFoundError:
        return "0+unknown"


def site_args(p, default=None) -> None:
    """The site file, as SITE.yaml or --site SITE.yaml (both forms on every command)."""
    p.add_argument("site_file", nargs="?", metavar="SITE.yaml", help="site YAML file" + (f" (default: {default})" if default else ""))
    p.add_argument("--site", metavar="SITE.yaml", help="the same, as an option")
    p.add_argument("--cache", metavar="DIR", help="where the map's derived grids are kept between runs (default: $PATROL_CACHE, "
                   "else the user's cache folder; docs/site-files.md#the-map-cache)")
    p.add_argument("--no-cache", action="store_true", help="derive the map's grids again, and keep nothing")
    p.set_defaults(site_default=default)


def link_args(p, listen: bool = True) -> None:
    """--listen, --connect, --mode, --zenoh-config: one set for every command that opens a session
    (``listen``: False where --listen is the command's own, as for ``patrol console``)."""
    if not listen:
        p.set_defaults(listen=None)
    else:
        p.add_argument("--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--mode", choices=["peer", "client", "router"], default=None, help="zenoh mode (default peer; with --zenoh-config, the file's)")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh json5 config file (e.g. a secured one: patrol secure-config); "
                   "the options above go on top, and without it the defaults (peer, 127.0.0.1, no multicast) apply")
    p.add_argument("--namespace", metavar="NAME", help="a site on a mesh of sites: every key of this process under NAME on the wire, "
                   "the same for every process of the site (its service, robots, bridge, tools; docs/deployment.md)")


def site_name(text: str) -> str:
    """``--site``: a site's name, or its site file (whose ``site`` key names it)."""
    if Path(text).is_file():
        import yaml

        doc = yaml.safe_load(Path(text).read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or not isinstance(doc.get("site"), str):
            raise ConfigError(f"{text}: no 'site' name in this site file")
        return doc["site"]
    return text


def say_missions(rows: list[dict], zone) -> None:
    """The missions (``patrol missions --json`` documents), one block each, times in ``zone``."""
    from datetime import datetime

    for m in rows:
        when = datetime.fromtimestamp(m["started_at"], tz=zone).isoformat(timespec="seconds")
        robots = ", ".join(f"{r['robot']} {r['reached']}/{r['stops']}{' lost' if r['lost'] else ''}" for r in m["robots"])
        _say(f"{when}  {m['mission_id']:<36} {m['status']:<10} rev {m['revisions'] - 1}  {robots}  {m['reason']}")
        for part in m["records"]:
            _say(f"    {part}")
        for alarm in m["alarms"]:
            _say(f"    ALARM {alarm}")
        for h in m["holds"]:
            how = f"held {h['until'] - h['at']:.1f} s" if h["until"] is not None else "holding now"
            _say(f"    HOLD {h['robot']} {how} {h['text']}")
