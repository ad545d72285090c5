"""The console served: its link, its application under uvicorn in a thread of its own, and
where it listens (127.0.0.1 by default; another address only over TLS)."""

from __future__ import annotations

import ipaddress
import logging
import threading
from dataclasses import dataclass
from pathlib import Path

from mission.errors import UsageError

DEFAULT_LISTEN = "127.0.0.1:8080"


def parse_listen(text: str, tls: bool) -> tuple[str, int]:
    """(host, port) of ``--listen HOST:PORT``; UsageError for one that is malformed, or that is
    not loopback while there is no TLS."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"--listen must be HOST:PORT, e.g. {DEFAULT_LISTEN}, got {text!r}")
    loopback = host == "localhost"
    try:
        loopback = loopback or ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    if not loopback and not tls:
        raise UsageError(f"--listen {text}: the console listens beyond this machine only over HTTPS, or its logins and cookies "
                         "would cross the network in clear: give --tls-cert and --tls-key (patrol mesh-config's certificates do), "
                         "or listen on 127.0.0.1")
    return host, int(port)


@dataclass
class Served:
    """A console being served: its address, and how to stop it."""

    url: str
    server: object
    thread: threading.Thread
    link: object

    def close(self) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=5.0)
        self.link.close()


def serve_console(session, site: str | None, users_file, listen: str = DEFAULT_LISTEN, tls_cert=None, tls_key=None,
                  timeout: float = 30.0) -> Served:
    """Start the console of ``site`` (None: the control room, over every site the link answers
    for) on ``session``; returns once it listens."""
    import uvicorn

    from mission.console.app import Console, build_app
    from mission.console.link import ConsoleLink

    if bool(tls_cert) != bool(tls_key):
        raise UsageError("--tls-cert and --tls-key go together")
    for f in (tls_cert, tls_key):
        if f and not Path(f).is_file():
            raise UsageError(f"{f}: no such file")
    host, port = parse_listen(listen, bool(tls_cert))
    link = ConsoleLink(session, site, timeout)
    try:
        app = build_app(Console(link, Path(users_file), secure=bool(tls_cert)))
        config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="off",
                                ssl_certfile=tls_cert, ssl_keyfile=tls_key, timeout_graceful_shutdown=1)
        server = uvicorn.Server(config)
        thread = threading.Thread(target=server.run, name="console", daemon=True)
        thread.start()
        while not server.started and thread.is_alive():
            thread.join(0.05)
        if not server.started:
            raise UsageError(f"--listen {listen}: the console cannot listen there (in use?)")
    except BaseException:
        link.close()
        raise
    bound = server.servers[0].sockets[0].getsockname()
    shown = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
    url = f"{'https' if tls_cert else 'http'}://{shown}:{bound[1]}/"
    logging.getLogger("patrol.console").info("console on %s", url)
    return Served(url, server, thread, link)
