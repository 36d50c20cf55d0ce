"""Who is at the browser: logins against the stack's users, and the sessions they open.

A person logs in with a user name and password of the stack's secrets
(`telesocial users add ana --role visitor`; telesocial/secrets.py), read at each
login so a user added or rotated counts at once. Only people log in: the human
roles (operator, visitor, monitor); a service's or the console's own user is
refused, since its password sits on the robot for a process, not a person.
A session is a random token in an HttpOnly, SameSite=Strict cookie; it lasts
`ttl` seconds.

Without a secrets directory (`telesocial up --no-auth`, `--secrets none`) there
is nobody to check a password against and the router is open to every process
on the machine: then the console, on loopback only, makes every browser an
operator without a login — it guards nothing the open router does not give
away already. __main__ refuses that off loopback.
"""

from __future__ import annotations

import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from telesocial.access import HUMAN_ROLES
from telesocial.errors import TelesocialError
from telesocial.secrets import User

COOKIE = "telesocial_console"
#: The users a person may not log in as: processes' own.
SERVICE_USERS = frozenset({"console"})


class LoginError(TelesocialError, ValueError):
    pass


@dataclass(frozen=True)
class Session:
    token: str
    user: str
    role: str
    expires: float


class Logins:
    """Thread-safe sessions; `users` is None for the open (no secrets) console."""

    def __init__(
        self,
        users: Callable[[], dict[str, User]] | None,
        ttl: float = 12 * 3600,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._users = users
        self.ttl = ttl
        self._clock = clock
        self._lock = threading.Lock()
        self._sessions: dict[str, Session] = {}
        self.counters = {"logins": 0, "login_failures": 0}

    @property
    def open(self) -> bool:
        """No login: every browser is an operator (no secrets; loopback only)."""
        return self._users is None

    def login(self, name: object, password: object) -> Session:
        """A new session for a human user with this password; LoginError says why not
        (the same words for a wrong password as for an unknown user)."""
        if self._users is None:
            return self._new("operator", "operator")
        if not isinstance(name, str) or not isinstance(password, str) or not name:
            self._fail()
            raise LoginError("give a user name and a password")
        user = self._users().get(name)
        # Compare even for an unknown user, so the time taken does not tell who exists.
        expected = user.password if user is not None else secrets.token_urlsafe(24)
        if not hmac.compare_digest(expected.encode(), password.encode()) or user is None:
            self._fail()
            raise LoginError("wrong user name or password")
        if user.role not in HUMAN_ROLES or user.name in SERVICE_USERS:
            self._fail()
            raise LoginError(
                f"user {name!r} is a service's ({user.role}), not a person's: log in as an "
                f"{', '.join(HUMAN_ROLES)} user (`telesocial users add NAME --role ROLE`)"
            )
        return self._new(user.name, user.role)

    def _fail(self) -> None:
        with self._lock:
            self.counters["login_failures"] += 1

    def _new(self, user: str, role: str) -> Session:
        session = Session(secrets.token_urlsafe(32), user, role, self._clock() + self.ttl)
        with self._lock:
            self.counters["logins"] += 1
            self._sessions[session.token] = session
        return session

    def session(self, token: str | None) -> Session | None:
        """The live session of a cookie's token, or None."""
        if not token:
            return None
        with self._lock:
            session = self._sessions.get(token)
            if session is not None and session.expires < self._clock():
                del self._sessions[token]
                return None
            return session

    def logout(self, token: str | None) -> None:
        with self._lock:
            self._sessions.pop(token or "", None)
