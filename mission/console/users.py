"""The users file: each user's role and password hash (argon2id, argon2-cffi's defaults), JSON,
written whole or not at all and readable by its owner alone."""

from __future__ import annotations

import functools
import json
import os
import re
import tempfile
from pathlib import Path

from mission.console.access import ROLES
from mission.errors import ConfigError, UsageError

NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,63}$")
MIN_PASSWORD = 8


def _hasher():
    from argon2 import PasswordHasher

    return PasswordHasher()  # (argon2id, RFC 9106's low-memory parameters)


def read_users(path) -> dict:
    """name -> {"role", "hash"}; ConfigError names the file and the user that is wrong."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: no users file (patrol console adduser NAME --role ROLE --users {path} makes one)") from None
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{path}: not a users file: {exc}") from None
    users = doc.get("users") if isinstance(doc, dict) else None
    if not isinstance(users, dict):
        raise ConfigError(f"{path}: not a users file: no \"users\" object")
    for name, u in users.items():
        if not NAME.match(name) or not isinstance(u, dict) or u.get("role") not in ROLES or not str(u.get("hash", "")).startswith("$argon2id$"):
            raise ConfigError(f"{path}: user {name!r}: must have a role ({', '.join(ROLES)}) and an argon2id hash")
    return users


def add_user(path, name: str, role: str, password: str) -> bool:
    """Add ``name`` (or change their role and password); True if they were new."""
    if not NAME.match(name):
        raise UsageError(f"user name {name!r}: 1-64 letters, digits, '.', '_', '@' or '-', starting with a letter or digit")
    if role not in ROLES:
        raise UsageError(f"--role must be one of {', '.join(ROLES)}, got {role!r}")
    if len(password) < MIN_PASSWORD:
        raise UsageError(f"the password must have at least {MIN_PASSWORD} characters")
    path = Path(path)
    users = read_users(path) if path.exists() else {}
    new = name not in users
    users[name] = {"role": role, "hash": _hasher().hash(password)}
    write_users(path, users)
    return new


def remove_user(path, name: str) -> None:
    users = read_users(path)
    if name not in users:
        raise UsageError(f"{path}: no user {name!r}")
    del users[name]
    write_users(path, users)


def write_users(path, users: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"users": dict(sorted(users.items()))}, f, indent=1)
        os.chmod(tmp, 0o600)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def check_password(users: dict, name: str, password: str) -> str | None:
    """The user's role if ``password`` is theirs, else None (a name that is no user's costs the
    same hash, so that the answer's time does not tell names)."""
    from argon2.exceptions import VerificationError

    u = users.get(name)
    try:
        _hasher().verify(u["hash"] if u else _no_user_hash(), password)
    except (VerificationError, ValueError):
        return None
    return u["role"] if u else None


@functools.cache
def _no_user_hash() -> str:
    """A hash no password of a user matches, checked for names that are no user's."""
    return _hasher().hash("no such user")
