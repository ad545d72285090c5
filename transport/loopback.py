"""A loopback link: one listening Zenoh session on a free port of 127.0.0.1 and any number of
sessions connected to it. ``patrol demo``, the tests, the fuzzer and the link benchmark run the
service and robots on one, each party on its own real session."""

from __future__ import annotations

import socket

from transport.zenoh import LinkOptions, open_session


def listening(port: int, proc, timeout_s: float = 10.0) -> bool:
    """Wait until something listens on ``port`` of 127.0.0.1 (a server just started as ``proc``,
    a subprocess.Popen): True once it does, False if ``proc`` ended or ``timeout_s`` passed first."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return True
        except OSError:
            if proc.poll() is not None or time.monotonic() > deadline:
                return False
            time.sleep(0.05)


def free_endpoint() -> str:
    """A TCP endpoint on a port of 127.0.0.1 that is free now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Bus:
    """A session listening on ``endpoint`` (a free port unless given), for the service, and
    sessions connecting to it (``open()``); ``close()`` closes them all, the last opened first."""

    def __init__(self, endpoint: str | None = None):
        self.endpoint = endpoint or free_endpoint()
        self.sessions = []
        self.service_session = self.open(listen=True)

    def open(self, listen: bool = False):
        s = open_session(LinkOptions(listen=(self.endpoint,)) if listen else LinkOptions(connect=(self.endpoint,)))
        self.sessions.append(s)
        return s

    def close(self) -> None:
        for s in reversed(self.sessions):
            s.close()
        self.sessions = []

    def __enter__(self):
        return self

    def __exit__(self, *_exc):
        self.close()
