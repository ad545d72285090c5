"""The console's pure core: roles, sessions and slowed logins, the users file, the map drawn at
screen resolution, where it may listen; and ``patrol console adduser``."""

from __future__ import annotations

import io
import json
import stat

import numpy as np
import pytest
from PIL import Image

from mission.console import access
from mission.console.picture import map_picture
from mission.console.server import parse_listen
from mission.console.sessions import FREE_FAILURES, IDLE_S, SESSION_S, Sessions, csrf_ok
from mission.console.users import add_user, check_password, read_users
from mission.errors import ConfigError, RequestError, UsageError
from planner.grid import Grid


def test_each_role_may_what_the_one_below_may_and_more():
    assert access.allowed("viewer", "view") and not access.allowed("viewer", "acknowledge") and not access.allowed("viewer", "pause")
    assert all(access.allowed("operator", a) for a in access.ACT) and not access.allowed("operator", "users")
    assert all(access.allowed("admin", a) for a in (*access.ACT, "users", "switch", "view"))
    assert not access.allowed("root", "view") and not access.allowed("admin", "format-disk")
    assert access.abilities("viewer") == ["view"]


def test_the_name_recorded_is_the_users_never_a_typed_one():
    assert access.service_request("acknowledge", {"finding": "F3", "note": "checked"}, "olga") == (
        "alarms", {"ack": "F3", "by": "olga", "note": "checked"})
    assert access.service_request("pause", {"robots": ["dog-1"]}, "olga") == ("control", {"pause": {"robots": ["dog-1"]}, "by": "olga"})
    with pytest.raises(RequestError, match="by: the name recorded is the logged-in user's"):
        access.service_request("acknowledge", {"finding": 3, "by": "someone else"}, "olga")
    with pytest.raises(RequestError, match="polygon"):
        access.service_request("block", {"id": "b1", "polygon": [[0, 0], [1, 1]]}, "olga")
    with pytest.raises(RequestError, match="robots"):
        access.service_request("pause", {"robots": "all"}, "olga")
    assert access.service_request("book", {"at": "2026-12-24T15:30", "robots": ["dog-1"]}, "olga") == (
        "schedule", {"book": {"at": "2026-12-24T15:30", "points": "all", "robots": ["dog-1"]}, "by": "olga"})
    assert access.service_request("switch", {"name": "morning", "on": False}, "root") == ("schedule", {"switch": "morning", "on": False, "by": "root"})
    with pytest.raises(RequestError, match="on: must be true or false"):
        access.service_request("switch", {"name": "morning", "on": "off"}, "root")
    assert not access.allowed("operator", "switch") and access.allowed("operator", "book")


def test_logins_are_slowed_after_five_failures_and_sessions_expire():
    s = Sessions()
    for k in range(FREE_FAILURES):
        assert s.wait_s("olga", 100.0 + k) == 0.0
        s.failed("olga", 100.0 + k)
    assert s.wait_s("olga", 104.0) == pytest.approx(1.0)  # (the sixth attempt waits a second after the fifth failure)
    s.failed("olga", 105.0)
    assert s.wait_s("olga", 105.0) == pytest.approx(2.0) and s.wait_s("vic", 105.0) == 0.0
    token, sess = s.open("olga", "operator", 110.0)
    assert s.wait_s("olga", 110.0) == 0.0 and s.get(token, 111.0) is sess
    assert csrf_ok(sess, sess.csrf) and not csrf_ok(sess, "") and not csrf_ok(sess, None) and not csrf_ok(sess, sess.csrf[:-1] + "x")
    assert s.get(token, 111.0 + IDLE_S + 1) is None  # (idle too long)
    token, _ = s.open("olga", "operator", 0.0)
    for t in range(0, int(SESSION_S), 1800):
        assert s.get(token, float(t)) is not None
    assert s.get(token, SESSION_S + 1) is None  # (a shift long at most)
    assert s.get("forged", 1.0) is None


def test_the_users_file_holds_argon2id_hashes_readable_by_its_owner_alone(tmp_path):
    path = tmp_path / "users.json"
    assert add_user(path, "olga", "operator", "correct horse") is True
    assert add_user(path, "olga", "admin", "battery staple") is False
    users = read_users(path)
    assert users["olga"]["role"] == "admin" and users["olga"]["hash"].startswith("$argon2id$") and "battery" not in path.read_text()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert check_password(users, "olga", "battery staple") == "admin"
    assert check_password(users, "olga", "correct horse") is None and check_password(users, "nobody", "no such user") is None
    with pytest.raises(UsageError, match="at least 8"):
        add_user(path, "vic", "viewer", "short")
    with pytest.raises(UsageError, match="role"):
        add_user(path, "vic", "god", "long enough")
    path.write_text(json.dumps({"users": {"eve": {"role": "admin", "hash": "plain"}}}))
    with pytest.raises(ConfigError, match=r"users.json: user 'eve'"):
        read_users(path)


def test_adduser_reads_one_line_from_standard_input(tmp_path, monkeypatch):
    from mission.cli import main

    path = tmp_path / "u.json"
    monkeypatch.setattr("sys.stdin", io.StringIO("a long password\n"))
    assert main(["console", "adduser", "vic", "--role", "viewer", "--users", str(path)]) == 0
    assert check_password(read_users(path), "vic", "a long password") == "viewer"
    assert main(["console", "adduser", "vic", "--users", str(path)]) == 2  # (no role: the usage named)


def test_a_5cm_map_of_24_million_cells_is_one_picture_and_a_wall_one_cell_thick_stays():
    occ = np.zeros((4000, 6000), dtype=bool)
    occ[:, 3001] = True  # a wall one cell (5 cm) thick
    occ[0, 0] = True  # the top-left cell
    png, where = map_picture(Grid.from_array(occ, resolution=0.05, origin=(10.0, 20.0)))
    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"))
    assert max(img.shape) <= 2048 and img.shape == (1334, 2000)  # (3 cells a pixel)
    assert (img[:, 1000] < 100).all() and (img[:, 999] > 200).all() and img[0, 0] < 100
    assert where["pixel_m"] == pytest.approx(0.15) and where["x0"] == 10.0 and where["y1"] == pytest.approx(220.0)
    assert where["x1"] == pytest.approx(10.0 + 2000 * 0.15) and where["y0"] == pytest.approx(220.0 - 1334 * 0.15)


def test_the_console_listens_beyond_loopback_only_over_tls():
    assert parse_listen("127.0.0.1:8080", tls=False) == ("127.0.0.1", 8080)
    assert parse_listen("[::1]:0", tls=False) == ("::1", 0)
    assert parse_listen("0.0.0.0:8443", tls=True) == ("0.0.0.0", 8443)
    with pytest.raises(UsageError, match="only over HTTPS"):
        parse_listen("0.0.0.0:8080", tls=False)
    with pytest.raises(UsageError, match="HOST:PORT"):
        parse_listen("8080", tls=False)
