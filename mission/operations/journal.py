"""Log records as journald entries with fields (MISSION=, ROBOT=, POINT=, PRIORITY=, ...).

Under systemd a command's stderr goes to the journal as plain lines; written with the journal's
native protocol instead, each record keeps its fields, so that ``journalctl -u patrol-serve
MISSION=demo-...`` finds a mission's lines. The protocol (systemd's "Native Journal Protocol"):
one datagram per entry to ``/run/systemd/journal/socket``, each field ``NAME=value\\n``, or, for a
value with a newline, ``NAME\\n`` + its length (64-bit little-endian) + the value + ``\\n``; an entry
too large for a datagram goes as a sealed memfd passed over the socket. Written here: the
maintained binding (``cysystemd``) needs glibc 2.34 as a wheel and links libsystemd, whose fixed
socket path a test cannot point at a socket of its own; the protocol is these lines.

The service says what a line is about with ``extra={"mission": ..., "robot": ..., "point": ...}``.
"""

from __future__ import annotations

import array
import logging
import os
import socket
import struct
import sys

SOCKET = "/run/systemd/journal/socket"
FIELDS = ("mission", "robot", "point")  # record attributes kept as fields of their upper-case names
PRIORITY = {logging.CRITICAL: 2, logging.ERROR: 3, logging.WARNING: 4, logging.INFO: 6, logging.DEBUG: 7}


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (journalctl -p)."""
    return next((p for level, p in sorted(PRIORITY.items(), reverse=True) if levelno >= level), 7)


def field(name: str, value) -> bytes:
    """One field of an entry, in the native protocol."""
    data = str(value).encode("utf-8", "replace")
    key = name.encode("ascii")
    if b"\n" in data:
        return key + b"\n" + struct.pack("<Q", len(data)) + data + b"\n"
    return key + b"=" + data + b"\n"


def entry(record: logging.LogRecord, message: str, identifier: str = "patrol") -> bytes:
    """The journal entry of ``record`` (``message``: its text as formatted)."""
    fields = [("MESSAGE", message), ("PRIORITY", priority(record.levelno)), ("SYSLOG_IDENTIFIER", identifier),
              ("LOGGER", record.name), ("THREAD_NAME", record.threadName), ("CODE_FILE", record.pathname),
              ("CODE_LINE", record.lineno), ("CODE_FUNC", record.funcName)]
    for name in FIELDS:
        value = getattr(record, name, "")
        if value:
            fields.append((name.upper(), value))
    return b"".join(field(k, v) for k, v in fields)


def journal_stream(env=None, stderr_fd: int = 2) -> bool:
    """Whether stderr is the journal's stream (systemd sets ``JOURNAL_STREAM`` to its device and
    inode; a child whose stderr was redirected elsewhere must not write to the journal)."""
    env = os.environ if env is None else env
    dev_ino = env.get("JOURNAL_STREAM", "")
    try:
        dev, ino = (int(v) for v in dev_ino.split(":"))
        st = os.fstat(stderr_fd)
    except (ValueError, OSError):
        return False
    return (st.st_dev, st.st_ino) == (dev, ino)


class JournalHandler(logging.Handler):
    """A logging handler writing each record as a journal entry to ``path`` (a unix datagram socket)."""

    def __init__(self, path: str = SOCKET, identifier: str = "patrol", level=logging.NOTSET):
        super().__init__(level)
        self.path, self.identifier = path, identifier
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)

    def emit(self, record: logging.LogRecord) -> None:
        try:
            data = entry(record, self.format(record), self.identifier)
            try:
                self.sock.sendto(data, self.path)
            except OSError as exc:
                if exc.errno not in (90, 105):  # EMSGSIZE, ENOBUFS: too large for a datagram
                    raise
                self._send_large(data)
        except Exception:
            self.handleError(record)

    def _send_large(self, data: bytes) -> None:
        fd = os.memfd_create("journal-entry", os.MFD_CLOEXEC | os.MFD_ALLOW_SEALING)
        try:
            os.write(fd, data)
            import fcntl

            fcntl.fcntl(fd, fcntl.F_ADD_SEALS, fcntl.F_SEAL_SHRINK | fcntl.F_SEAL_GROW | fcntl.F_SEAL_WRITE | fcntl.F_SEAL_SEAL)
            self.sock.sendmsg([], [(socket.SOL_SOCKET, socket.SCM_RIGHTS, array.array("i", [fd]))], 0, self.path)
        finally:
            os.close(fd)

    def close(self) -> None:
        self.sock.close()
        super().close()


def handler_for(verbose_format: str, datefmt: str, env=None, path: str | None = None) -> logging.Handler:
    """Where a command's log goes: the journal (native protocol) when its stderr is the
    journal's stream and the socket (``path``, default ``SOCKET``) is there, else plain lines on stderr as ever."""
    path = path or SOCKET
    if journal_stream(env) and os.path.exists(path):
        h: logging.Handler = JournalHandler(path)
        h.setFormatter(logging.Formatter("%(message)s"))  # (the journal keeps time, level and logger as fields)
        return h
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter(verbose_format, datefmt=datefmt))
    return h
