"""``patrol console``: the operator's console in a browser (and ``patrol console adduser``)."""

from __future__ import annotations

import sys

from mission.cli.common import _link, _logging, _say, _stop_event, link_args, site_name
from mission.errors import UsageError


def _password() -> str:
    import getpass

    if sys.stdin.isatty():
        first = getpass.getpass("password: ")
        if getpass.getpass("again: ") != first:
            raise UsageError("the two passwords differ")
        return first
    return sys.stdin.readline().rstrip("\r\n")


def _cmd_console(args) -> int:
    from mission.console.server import serve_console
    from mission.console.users import add_user
    from mission.operations.notify import Supervised
    from transport.zenoh import DEFAULT_ENDPOINT, open_session

    if args.target == "adduser":
        if not args.name or not args.role or not args.users:
            raise UsageError("patrol console adduser NAME --role viewer|operator|admin --users FILE")
        new = add_user(args.users, args.name, args.role, _password())
        _say(f"{'added' if new else 'changed'} {args.name} ({args.role}) in {args.users}")
        return 0
    if args.name:
        raise UsageError(f"unexpected {args.name!r}: patrol console SITE.yaml, or patrol console --control-room --connect ENDPOINT")
    if args.control_room == bool(args.target):
        raise UsageError("give the site (patrol console SITE.yaml) or --control-room, one of them")
    if not args.users:
        raise UsageError("--users FILE: who may log in (patrol console adduser NAME --role ROLE --users FILE writes it)")
    _logging()
    stop = _stop_event()
    site = None if args.control_room else site_name(args.target)
    session = open_session(_link(args, connect_default=[DEFAULT_ENDPOINT]))
    try:
        served = serve_console(session, site, args.users, args.listen_http, args.tls_cert, args.tls_key)
        supervised = Supervised(lambda: "" if served.thread.is_alive() and not session.is_closed() else "its web server or Zenoh session is gone")
        try:
            _say(f"patrol console: {'control room' if site is None else site} on {served.url} (users in {args.users}); Ctrl-C to stop")
            supervised.ready("serving the console")  # (under systemd: READY=1 and the watchdog's pings)
            stop.wait()
        finally:
            supervised.stopping()
            served.close()
    finally:
        session.close()
    return 0


def add(sub) -> None:
    from mission.console.server import DEFAULT_LISTEN

    con = sub.add_parser("console", help="the operator's console in a browser",
                         description="Serve the operator's console (a web page) for a site, or with --control-room for every site "
                                     "the link answers for. patrol console adduser NAME --role ROLE --users FILE adds a login.")
    con.add_argument("target", nargs="?", metavar="SITE.yaml", help="the site file (or the site's name); or adduser")
    con.add_argument("name", nargs="?", metavar="NAME", help="with adduser: the user's name")
    con.add_argument("--role", choices=["viewer", "operator", "admin"], help="with adduser: what the user may do")
    con.add_argument("--users", metavar="FILE", help="the users file (argon2id hashes)")
    con.add_argument("--control-room", action="store_true", help="every site the link answers for, each under its namespace")
    con.add_argument("--listen", dest="listen_http", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                     help=f"where the console listens (default {DEFAULT_LISTEN}; another address than loopback needs TLS)")
    con.add_argument("--tls-cert", metavar="PEM", help="serve HTTPS with this certificate (patrol mesh-config --make-certs writes them)")
    con.add_argument("--tls-key", metavar="PEM", help="the certificate's private key")
    link_args(con, listen=False)
    con.set_defaults(func=_cmd_console)
