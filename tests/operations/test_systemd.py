"""Under systemd: the journal's native protocol and sd_notify, each against a real unix datagram
socket the test binds (standing for journald and for systemd), and the units in
configs/systemd checked by systemd-analyze verify and by patrol's own argument parser."""

from __future__ import annotations

import array
import configparser
import logging
import os
import shlex
import shutil
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from mission.operations import journal, notify

UNITS = Path(__file__).resolve().parents[2] / "configs" / "systemd"
COMMANDS = ("serve", "router", "mqtt-bridge", "console")


@pytest.fixture
def listener(tmp_path):
    """A unix datagram socket bound in tmp_path: (its path, the socket)."""
    path = tmp_path / "sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(30)
    yield str(path), sock
    sock.close()


def parse_entry(data: bytes) -> dict:
    """A native-protocol journal entry back into its fields (as journald reads it)."""
    fields, i = {}, 0
    while i < len(data):
        nl = data.index(b"\n", i)
        line = data[i:nl]
        if b"=" in line:
            key, value = line.split(b"=", 1)
            i = nl + 1
        else:
            key, (size,) = line, struct.unpack("<Q", data[nl + 1:nl + 9])
            value, i = data[nl + 9:nl + 9 + size], nl + 9 + size
            assert data[i:i + 1] == b"\n"
            i += 1
        fields[key.decode()] = value.decode()
    return fields


def receive(sock) -> bytes:
    """One entry: a datagram, or the memfd passed with it (an entry too large for a datagram)."""
    data, anc, _flags, _addr = sock.recvmsg(1 << 20, socket.CMSG_SPACE(4))
    for level, kind, payload in anc:
        if level == socket.SOL_SOCKET and kind == socket.SCM_RIGHTS:
            fd = array.array("i", payload[:4])[0]
            with os.fdopen(fd, "rb") as f:  # (as journald maps it: from its start, whatever the offset the writer left)
                f.seek(0)
                return f.read()
    return data


def test_a_log_line_about_a_mission_arrives_as_journal_fields(listener):
    path, sock = listener
    logger = logging.getLogger("patrol.test.journal")
    logger.propagate = False
    logger.setLevel(logging.DEBUG)
    handler = journal.JournalHandler(path)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    try:
        logger.warning("mission %s: %s reached %s", "m-1", "dog-1", "T3-front", extra={"mission": "m-1", "robot": "dog-1", "point": "T3-front"})
        got = parse_entry(receive(sock))
        assert got["MESSAGE"] == "mission m-1: dog-1 reached T3-front"
        assert (got["MISSION"], got["ROBOT"], got["POINT"], got["PRIORITY"]) == ("m-1", "dog-1", "T3-front", "4")
        assert got["SYSLOG_IDENTIFIER"] == "patrol" and got["LOGGER"] == "patrol.test.journal" and got["CODE_FUNC"].startswith("test_a_log")
        # a line about nothing in particular has no such fields; a multi-line one (a traceback) is kept whole
        try:
            raise ValueError("bad\nworse")
        except ValueError:
            logger.exception("state not handled")
        got = parse_entry(receive(sock))
        assert got["PRIORITY"] == "3" and "MISSION" not in got
        assert got["MESSAGE"].startswith("state not handled\nTraceback") and got["MESSAGE"].endswith("ValueError: bad\nworse")
        # an entry larger than a datagram goes as a sealed memfd
        logger.info("x" * 3_000_000, extra={"robot": "dog-2"})
        got = parse_entry(receive(sock))
        assert len(got["MESSAGE"]) == 3_000_000 and got["ROBOT"] == "dog-2" and got["PRIORITY"] == "6"
    finally:
        logger.removeHandler(handler)
        handler.close()


def test_the_journal_is_written_only_where_stderr_is_its_stream(tmp_path, listener):
    path, _sock = listener
    out = tmp_path / "stderr.txt"
    with out.open("w") as f:
        st = os.fstat(f.fileno())
        assert journal.journal_stream({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}, f.fileno())
        assert not journal.journal_stream({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino + 1}"}, f.fileno())  # (stderr redirected elsewhere)
        assert not journal.journal_stream({"JOURNAL_STREAM": "nonsense"}, f.fileno()) and not journal.journal_stream({}, f.fileno())
    assert isinstance(journal.handler_for("%(message)s", "%H", env={}, path=path), logging.StreamHandler)
    assert [journal.priority(lv) for lv in (logging.DEBUG, logging.INFO, logging.WARNING, logging.ERROR, logging.CRITICAL)] == [7, 6, 4, 3, 2]


def test_patrol_writes_its_log_to_the_journal_under_systemd_and_plain_lines_otherwise(tmp_path):
    """A real ``patrol`` process whose stderr is a file named by JOURNAL_STREAM, with the
    journal's socket path pointed at the test's: its log lines arrive as entries."""
    code = ("import logging, sys; from mission.operations import journal; journal.SOCKET = sys.argv[1]; "
            "from mission.cli.common import _logging; _logging(); "
            "logging.getLogger('patrol.service').info('robot %s is online', 'dog-1', extra={'robot': 'dog-1'})")
    sock_path = tmp_path / "journal"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(sock_path))
        sock.settimeout(30)
        err = tmp_path / "err.txt"
        with err.open("w") as f:
            st = os.fstat(f.fileno())
            env = os.environ | {"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}
            subprocess.run([sys.executable, "-c", code, str(sock_path)], stderr=f, env=env, check=True, timeout=60)
        got = parse_entry(receive(sock))
    assert (got["MESSAGE"], got["ROBOT"], got["LOGGER"]) == ("robot dog-1 is online", "dog-1", "patrol.service") and err.read_text() == ""
    plain = subprocess.run([sys.executable, "-c", code, str(sock_path)], capture_output=True, text=True, check=True, timeout=60,
                           env={k: v for k, v in os.environ.items() if k != "JOURNAL_STREAM"})
    assert plain.stderr.rstrip().endswith("patrol.service: robot dog-1 is online")


def test_sd_notify_says_ready_and_stopping_and_the_watchdog_pings_only_while_alive(listener):
    path, sock = listener
    env = {"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "20000", "WATCHDOG_PID": str(os.getpid())}
    assert notify.watchdog_interval_s(env) == 0.01
    assert notify.watchdog_interval_s({**env, "WATCHDOG_PID": "1"}) is None and notify.watchdog_interval_s({}) is None
    assert not notify.notify("READY=1", {})  # (not under systemd: nothing)
    failing = threading.Event()
    seen = {"calls_failing": 0, "pings_then": None}
    enough = threading.Event()

    def check() -> str:
        if not failing.is_set():
            return ""
        if seen["pings_then"] is None:  # (the loop is sequential: every earlier ping was sent before this call)
            seen["pings_then"] = sup.watchdog.pings
        seen["calls_failing"] += 1
        if seen["calls_failing"] >= 5:
            enough.set()
        return "stuck for the test"

    sup = notify.Supervised(check, env)
    sup.ready("serving demo")
    assert sock.recv(4096) == b"READY=1\nSTATUS=serving demo"
    assert sock.recv(4096) == b"WATCHDOG=1"  # (alive: pinged)
    failing.set()
    assert enough.wait(30)
    assert sup.watchdog.pings == seen["pings_then"]  # (stuck: five checks, no ping)
    sup.stopping()
    rest = []
    sock.settimeout(0.0)
    while True:
        try:
            rest.append(sock.recv(4096))
        except BlockingIOError:
            break
    assert rest[-1] == b"STOPPING=1" and set(rest[:-1]) <= {b"WATCHDOG=1"}


def test_sd_notify_reaches_an_abstract_socket(listener):
    name = f"patrol-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(30)
        assert notify.notify("READY=1", {"NOTIFY_SOCKET": "@" + name})
        assert sock.recv(100) == b"READY=1"


def unit(command: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string((UNITS / f"patrol-{command}.service").read_text(encoding="utf-8"))
    return cp


@pytest.mark.parametrize("command", COMMANDS)
def test_each_unit_is_a_watched_restarted_hardened_service_whose_command_patrol_takes(command):
    from mission.cli import build_parser

    svc = unit(command)["Service"]
    assert (svc["Type"], svc["Restart"], svc["User"], svc["StateDirectory"]) == ("notify", "on-failure", "patrol", "substation-patrol")
    assert int(svc["WatchdogSec"]) >= 30 and svc["NoNewPrivileges"] == "yes" and svc["CapabilityBoundingSet"] == ""
    for key, value in {"ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes", "PrivateDevices": "yes",
                       "SystemCallFilter": "~@privileged"}.items():  # (configparser keeps the last of a repeated key)
        assert svc[key] == value, key
    assert "AF_INET" in svc["RestrictAddressFamilies"].split()
    argv = shlex.split(svc["ExecStart"])
    assert argv[0] == "/opt/substation-patrol/bin/patrol" and argv[1] == command
    args = build_parser().parse_args(argv[1:])  # (a flag patrol does not know fails here)
    assert args.command == command
    if command == "serve":
        assert args.metrics == "127.0.0.1:9101" and args.records.startswith("/var/lib/substation-patrol/")


def test_the_units_pass_systemd_analyze_verify(tmp_path):
    """With ExecStart pointed at this checkout's patrol (verify wants the binary there); any
    warning it prints (a misspelt key or value is only a warning) fails the test."""
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed here (Debian: apt-get install systemd)")
    patrol = Path(sys.executable).with_name("patrol")
    assert patrol.exists(), patrol
    copies = []
    for command in COMMANDS:
        text = (UNITS / f"patrol-{command}.service").read_text(encoding="utf-8")
        copies.append(tmp_path / f"patrol-{command}.service")
        copies[-1].write_text(text.replace("/opt/substation-patrol/bin/patrol", str(patrol)), encoding="utf-8")
    done = subprocess.run([analyze, "verify", "--man=no", *map(str, copies)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout + done.stderr == "", done.stdout + done.stderr
    bad = tmp_path / "patrol-bad.service"  # (the check can fail: a wrong value is reported)
    bad.write_text(copies[0].read_text().replace("Restart=on-failure", "Restart=sometimes"), encoding="utf-8")
    done = subprocess.run([analyze, "verify", "--man=no", str(bad)], capture_output=True, text=True, timeout=120)
    assert "Failed to parse service restart specifier" in done.stderr
