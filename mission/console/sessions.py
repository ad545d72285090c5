"""Logins and their sessions, pure (the clock is given): a session is a random token in an
HttpOnly cookie with a CSRF token beside it, both expiring; failed logins for a user are slowed
once there have been ``FREE_FAILURES``, each further wait twice the one before."""

from __future__ import annotations

import hmac
import secrets
from dataclasses import dataclass, field

SESSION_S = 8 * 3600.0  # a login lasts a working shift ...
IDLE_S = 3600.0  # ... unless unused this long
FREE_FAILURES = 5  # wrong passwords for one user before the next attempts are slowed
FIRST_WAIT_S = 1.0  # the wait after the sixth failure; doubled with each further one
MAX_WAIT_S = 300.0
MAX_SESSIONS = 1000  # the oldest goes when a new one would pass this


@dataclass
class Session:
    user: str
    role: str
    csrf: str
    created: float
    used: float


@dataclass
class Sessions:
    sessions: dict = field(default_factory=dict)  # token -> Session
    failures: dict = field(default_factory=dict)  # user -> (failures in a row, the time of the last)

    def wait_s(self, user: str, now: float) -> float:
        """How long ``user`` must wait before a password is checked again (0: now)."""
        n, last = self.failures.get(user, (0, 0.0))
        if n < FREE_FAILURES:
            return 0.0
        return max(0.0, last + min(MAX_WAIT_S, FIRST_WAIT_S * 2 ** (n - FREE_FAILURES)) - now)

    def failed(self, user: str, now: float) -> None:
        n, _last = self.failures.get(user, (0, 0.0))
        self.failures[user] = (n + 1, now)
        if len(self.failures) > 10 * MAX_SESSIONS:  # (names tried that are no users: the oldest forgotten)
            del self.failures[min(self.failures, key=lambda u: self.failures[u][1])]

    def open(self, user: str, role: str, now: float) -> tuple[str, Session]:
        """A new session for ``user`` (whose password was right): (its token, the session)."""
        self.failures.pop(user, None)
        if len(self.sessions) >= MAX_SESSIONS:
            del self.sessions[min(self.sessions, key=lambda t: self.sessions[t].used)]
        token = secrets.token_urlsafe(32)
        self.sessions[token] = s = Session(user, role, secrets.token_urlsafe(32), now, now)
        return token, s

    def get(self, token: str | None, now: float) -> Session | None:
        """The live session of ``token``, or None (unknown, expired or idle too long)."""
        s = self.sessions.get(token) if token else None
        if s is None:
            return None
        if now - s.created > SESSION_S or now - s.used > IDLE_S:
            del self.sessions[token]
            return None
        s.used = now
        return s

    def close(self, token: str | None) -> None:
        self.sessions.pop(token, None)

    def drop_user(self, user: str) -> None:
        """Every session of ``user`` ends (their role changed, or they were removed)."""
        for t in [t for t, s in self.sessions.items() if s.user == user]:
            del self.sessions[t]


def csrf_ok(session: Session, given: str | None) -> bool:
    """The CSRF token sent with a request that changes something is the session's."""
    return bool(given) and hmac.compare_digest(session.csrf.encode(), given.encode("utf-8", "replace"))
