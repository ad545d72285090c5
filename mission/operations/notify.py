"""systemd's ``sd_notify``: READY=1 once serving, STOPPING=1 on the way out, WATCHDOG=1 from a thread.

The protocol is one datagram of ``KEY=value`` lines to the unix socket ``$NOTIFY_SOCKET``
(a name starting with ``@`` is in the abstract namespace); without that variable (not run
by systemd, or not ``Type=notify``) every call does nothing. The watchdog pings at half of
``$WATCHDOG_USEC`` (the unit's ``WatchdogSec=``), each time only if ``check()`` says the
process is alive (""), so that a stuck service misses its pings and systemd restarts it.
Written here rather than taken from a library: the protocol is these few lines, and
``cysystemd`` (the maintained binding) links libsystemd, whose socket paths a test cannot
point at a socket of its own.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
from collections.abc import Callable

log = logging.getLogger("patrol.systemd")


def notify(message: str, env=None) -> bool:
    """Send ``message`` (e.g. "READY=1\\nSTATUS=serving") to systemd; False when not under it."""
    env = os.environ if env is None else env
    where = env.get("NOTIFY_SOCKET", "")
    if not where:
        return False
    address = "\0" + where[1:] if where.startswith("@") else where
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
        try:
            sock.sendto(message.encode("utf-8"), address)
        except OSError as exc:
            log.warning("sd_notify to %s failed: %s", where, exc)
            return False
    return True


def watchdog_interval_s(env=None) -> float | None:
    """Seconds between watchdog pings (half ``WATCHDOG_USEC``), or None when systemd expects
    none of this process (no watchdog, or ``WATCHDOG_PID`` another's)."""
    env = os.environ if env is None else env
    usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
    if not usec.isdigit() or int(usec) == 0 or (pid and pid != str(os.getpid())):
        return None
    return int(usec) / 2e6


class Watchdog:
    """Pings ``WATCHDOG=1`` every ``interval_s`` while ``check()`` returns "" (else logs why it
    does not, once per episode); ``close()`` stops it. Started only under a watchdog."""

    def __init__(self, check: Callable[[], str], interval_s: float, env=None):
        self.check, self.interval_s, self.env = check, interval_s, env
        self.stopped = threading.Event()
        self.pings = 0
        self.thread = threading.Thread(target=self._run, name="watchdog", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        why_before = ""
        while not self.stopped.wait(self.interval_s):
            try:
                why = self.check()
            except Exception as exc:  # (a check that fails is a service that is not well)
                why = f"the check failed: {type(exc).__name__}: {exc}"
            if why:
                if why != why_before:
                    log.error("watchdog: not pinging systemd: %s", why)
            elif notify("WATCHDOG=1", self.env):
                self.pings += 1
            why_before = why

    def close(self) -> None:
        self.stopped.set()
        self.thread.join(timeout=self.interval_s + 1.0)


class Supervised:
    """A command under systemd: ``ready(status)`` once it serves, a watchdog over ``check``
    if the unit asks for one, ``stopping()`` on the way out. Harmless when not under systemd."""

    def __init__(self, check: Callable[[], str] = lambda: "", env=None):
        self.check, self.env, self.watchdog = check, env, None

    def ready(self, status: str = "") -> None:
        notify("READY=1" + (f"\nSTATUS={status}" if status else ""), self.env)
        interval = watchdog_interval_s(self.env)
        if interval is not None and self.watchdog is None:
            self.watchdog = Watchdog(self.check, interval, self.env)

    def stopping(self) -> None:
        if self.watchdog is not None:
            self.watchdog.close()
        notify("STOPPING=1", self.env)
