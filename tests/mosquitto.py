"""A real Mosquitto broker for tests, on a free loopback port (Debian package ``mosquitto``)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
from contextlib import contextmanager
from pathlib import Path

import pytest

from transport.loopback import listening


def mosquitto_binary() -> str | None:
    return shutil.which("mosquitto") or next((p for p in ("/usr/sbin/mosquitto", "/usr/bin/mosquitto") if Path(p).is_file()), None)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def broker(folder: Path, config=None):
    """``127.0.0.1:PORT`` of a Mosquitto started for the with block (skips when there is none);
    ``config(port) -> text``: its mosquitto.conf (default: anonymous, plain TCP)."""
    binary = mosquitto_binary()
    if binary is None:
        pytest.skip("no mosquitto here (Debian package 'mosquitto'; .ci/run installs it): the MQTT tests need a real broker")
    port = free_port()
    conf = folder / "mosquitto.conf"
    # (as root, mosquitto would drop to user mosquitto, which cannot read the test's folder)
    user = "user root\n" if hasattr(os, "geteuid") and os.geteuid() == 0 else ""
    conf.write_text(user + (config(port) if config else f"listener {port} 127.0.0.1\nallow_anonymous true\npersistence false\n"))
    log = open(folder / "mosquitto.log", "wb")
    proc = subprocess.Popen([binary, "-c", str(conf)], stdout=log, stderr=log)
    try:
        if not listening(port, proc):
            raise AssertionError(f"mosquitto did not start: {(folder / 'mosquitto.log').read_text()[-500:]}")
        yield f"127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(10)
        log.close()
