"""Hosts on one machine for tests and benchmarks of several sites: Linux network namespaces
(``ip netns``, as root) joined by veth links with addresses of the RFC 2544 test range
(198.18.0.0/15). Everything made is removed on close, also when the test fails, and nothing is
routed off the machine (the namespaces have no link but their veths and their own loopback).
Used by the tests of several hosts (``tests/netns.py`` skips them where it cannot) and
``tools/bench_mesh.py``."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path


PATROL = ("-m", "mission.cli")  # what runs in a host unless told otherwise: the patrol command
ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict:
    return {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}  # (a tool's script finds the project too)


def why_not() -> str:
    """Why namespaces cannot be made here ("" if they can)."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        return "network namespaces need root (.ci/run runs the suite as root)"
    if shutil.which("ip") is None:
        return "no 'ip' command (Debian package iproute2)"
    probe = f"ptprobe{os.getpid() % 100000}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add fails here: {made.stderr.strip()}"
    try:
        veth = subprocess.run(["ip", "-n", probe, "link", "add", "pprobe0", "type", "veth", "peer", "name", "pprobe1"],
                              capture_output=True, text=True)
        if veth.returncode != 0:
            return f"no veth links here: {veth.stderr.strip()}"
    finally:
        subprocess.run(["ip", "netns", "del", probe], capture_output=True)  # (its veths go with it)
    return ""


def _ip(*args: str, ns: str | None = None) -> None:
    cmd = (["ip", "netns", "exec", ns, "ip"] if ns else ["ip"]) + list(args)
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)}: {done.stderr.strip()}")


class Hosts:
    """Namespaces ("hosts") and veth links between them; processes run inside them."""

    def __init__(self, folder: Path):
        self.tag = f"pt{os.getpid() % 100000}"  # (names unique to this test process: xdist workers run side by side)
        self.folder = folder
        self.hosts: list[str] = []
        self.procs: list[subprocess.Popen] = []
        self.links = 0

    def host(self, name: str) -> str:
        ns = f"{self.tag}-{name}"
        _ip("netns", "add", ns)
        self.hosts.append(ns)
        _ip("link", "set", "lo", "up", ns=ns)
        return ns

    def link(self, a: str, b: str) -> tuple[str, str, str, str]:
        """A veth link between hosts ``a`` and ``b``: (a's address, b's address, a's interface,
        b's interface), a /24 of 198.18.0.0/15 each (the k-th link 198.18.k.0/24, past 255 in
        198.19; namespaces side by side may use the same addresses: each has its own stack)."""
        self.links += 1
        third, second = self.links % 256, 18 + self.links // 256
        ia, ib = f"v{self.tag[2:]}{self.links}a"[:15], f"v{self.tag[2:]}{self.links}b"[:15]
        _ip("link", "add", ia, "type", "veth", "peer", "name", ib)
        _ip("link", "set", ia, "netns", a)
        _ip("link", "set", ib, "netns", b)
        aa, ab = f"198.{second}.{third}.1", f"198.{second}.{third}.2"
        _ip("addr", "add", f"{aa}/24", "dev", ia, ns=a)
        _ip("addr", "add", f"{ab}/24", "dev", ib, ns=b)
        _ip("link", "set", ia, "up", ns=a)
        _ip("link", "set", ib, "up", ns=b)
        return aa, ab, ia, ib

    def down(self, ns: str, iface: str) -> None:
        _ip("link", "set", iface, "down", ns=ns)

    def up(self, ns: str, iface: str) -> None:
        _ip("link", "set", iface, "up", ns=ns)

    @staticmethod
    def _argv(ns: str, program, args) -> list[str]:
        return ["ip", "netns", "exec", ns, sys.executable, *program, *args]

    def run(self, ns: str, name: str, *args: str, program=PATROL) -> subprocess.Popen:
        """``patrol ARGS`` (or ``python PROGRAM ARGS``) inside host ``ns``; its output in FOLDER/NAME.log."""
        log = open(self.folder / f"{name}.log", "wb")
        proc = subprocess.Popen(self._argv(ns, program, args), stdout=log, stderr=subprocess.STDOUT, env=_env())
        proc.log_path = self.folder / f"{name}.log"  # type: ignore[attr-defined]
        log.close()
        self.procs.append(proc)
        return proc

    def call(self, ns: str, *args: str, program=PATROL, timeout: float = 60.0) -> subprocess.CompletedProcess:
        """``patrol ARGS`` (or ``python PROGRAM ARGS``) inside host ``ns``, to its end."""
        return subprocess.run(self._argv(ns, program, args), capture_output=True, text=True, timeout=timeout, env=_env())

    def log(self, proc) -> str:
        return Path(proc.log_path).read_text(errors="replace")

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + 10
        for p in self.procs:
            try:
                p.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for ns in reversed(self.hosts):  # (a namespace's veths go with it)
            for pid in subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (OSError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        left = [ns for ns in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split() if ns.startswith(self.tag + "-")]
        self.hosts = []
        assert not left, f"namespaces left behind: {left}"
