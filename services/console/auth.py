"""Who is at the browser: logins against the stack's users, and the sessions they open.

A person logs in with a user name and password of the stack's secrets
(`telesocial users add ana --role visitor`; telesocial/secrets.py). Only people
log in: the human roles (operator, visitor, monitor); a service's or the
console's own user is refused, since its password sits on the robot for a
process, not a person. A session is a random token in an HttpOnly,
SameSite=Strict cookie.

A session ends, and the app closes its open sockets, when its person logs
out, when its user's password changes (`telesocial users rotate`), when the
user is removed or its role changes (remove and add again), and after `ttl`
seconds. So a session records at login its user's role and a fingerprint of
the password (an HMAC under a key of this process, never the password), and
every check compares them with users.json as it is now: `UsersFile` re-reads
the file only when a stat says it changed, so the app may check every open
socket's session several times a second. A users.json that cannot be read
ends every session (fail closed: nobody's password can be confirmed).

Failed logins are throttled per user name and per client address: after
`FREE_FAILURES` failures each further try waits 1 s, then 2, 4 ... up to 60 s
(HTTP 429 with Retry-After in app.py), and a success forgives them. The wait
holds for the right password too, or the lock would tell a guesser nothing.

Without a secrets directory (`telesocial up --no-auth`, `--secrets none`) there
is nobody to check a password against and the router is open to every process
on the machine: then the console, on loopback only, makes every browser an
operator without a login — it guards nothing the open router does not give
away already. __main__ refuses that off loopback. Such sessions are not kept
and never end: there is nothing to revoke.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import math
import os
import secrets
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from telesocial.access import HUMAN_ROLES
from telesocial.errors import TelesocialError
from telesocial.secrets import Secrets, User

log = logging.getLogger(__name__)

COOKIE = "telesocial_console"
#: The users a person may not log in as: processes' own.
SERVICE_USERS = frozenset({"console"})
#: Failed logins of one user name, or from one address, before each further try waits.
FREE_FAILURES = 3
#: The first wait after those, doubled at each further failure up to LOCK_MAX.
LOCK_BASE = 1.0
LOCK_MAX = 60.0
#: Names and addresses whose failures are remembered at most (the stalest forgotten
#: first), so a flood of made-up names cannot grow the console's memory.
THROTTLE_KEYS = 10_000
#: A user name longer than this is throttled by its first this many characters.
NAME_KEY = 128

# Why a session ended: the close reason its sockets get.
LOGGED_OUT = "logged out"
PASSWORD_CHANGED = "password changed"
USER_REMOVED = "user removed"
ROLE_CHANGED = "role changed"
EXPIRED = "session expired"
USERS_UNREADABLE = "the users cannot be read"


class LoginError(TelesocialError, ValueError):
    pass


class Throttled(LoginError):
    """Too many failed logins of this user name or from this address; try later."""

    def __init__(self, retry_after: float) -> None:
        self.retry_after = retry_after
        super().__init__(f"too many failed logins: try again in {math.ceil(retry_after)} s")


@dataclass(frozen=True)
class Session:
    token: str
    user: str
    role: str
    expires: float
    #: HMAC of the user's password at login: a rotated password ends the session.
    fingerprint: str = ""


@dataclass(frozen=True)
class Ended:
    """A session that ended, and why (its sockets' close reason)."""

    token: str
    user: str
    reason: str


@dataclass
class _Failures:
    count: int = 0
    until: float = 0.0


class Throttle:
    """Failed tries per key (a user name, an address): the first `free` cost nothing,
    then each further one locks the key for `base`, 2 `base`, 4 `base` ... up to `cap`.
    Not locked itself: Logins calls it under its own lock."""

    def __init__(
        self,
        clock: Callable[[], float],
        free: int = FREE_FAILURES,
        base: float = LOCK_BASE,
        cap: float = LOCK_MAX,
        keys: int = THROTTLE_KEYS,
    ) -> None:
        self._clock = clock
        self.free, self.base, self.cap, self.keys = free, base, cap, keys
        self._failures: OrderedDict[str, _Failures] = OrderedDict()

    def wait(self, key: str | None) -> float:
        """Seconds until `key` may try again; 0 if now."""
        failures = self._failures.get(key) if key is not None else None
        return 0.0 if failures is None else max(0.0, failures.until - self._clock())

    def fail(self, key: str | None) -> None:
        if key is None:
            return
        failures = self._failures.pop(key, None) or _Failures()
        self._failures[key] = failures  # the newest last: the stalest is forgotten first
        failures.count += 1
        if failures.count >= self.free:
            lock = min(self.base * 2 ** (failures.count - self.free), self.cap)
            failures.until = self._clock() + lock
        while len(self._failures) > self.keys:
            self._failures.popitem(last=False)

    def reset(self, key: str | None) -> None:
        if key is not None:
            self._failures.pop(key, None)


class UsersFile:
    """A secrets directory's users, re-read only when users.json changed (its inode,
    size or mtime: every save replaces the file), so a check costs one stat."""

    def __init__(self, store: Secrets) -> None:
        self._store = store
        self._lock = threading.Lock()
        self._stamp: tuple[int, int, int] | None = None
        self._users: dict[str, User] = {}
        self.reads = 0

    def __call__(self) -> dict[str, User]:
        try:
            st = os.stat(self._store.users_file)
        except OSError:
            return self._store.users()  # raises the SecretsError that says why
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
        with self._lock:
            if stamp == self._stamp:
                return self._users
        # Read after the stat: what is read is at least as new as the stamp kept.
        users = self._store.users()
        with self._lock:
            self._stamp, self._users = stamp, users
            self.reads += 1
        return users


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
        self._key = secrets.token_bytes(32)  # fingerprints mean nothing outside this process
        self._lock = threading.Lock()
        self._sessions: dict[str, Session] = {}
        self._ended: list[Ended] = []
        self._by_user = Throttle(clock)
        self._by_address = Throttle(clock)
        self.counters = {
            "logins": 0,
            "login_failures": 0,
            "throttled": 0,
            "sessions_ended": 0,
            "users_unreadable": 0,
        }

    @property
    def open(self) -> bool:
        """No login: every browser is an operator (no secrets; loopback only)."""
        return self._users is None

    # -- logging in ------------------------------------------------------

    def login(self, name: object, password: object, address: str | None = None) -> Session:
        """A new session for a human user with this password; LoginError says why not
        (the same words for a wrong password as for an unknown user), Throttled while
        this name or `address` (the client's) has failed too often."""
        if self._users is None:
            return self._open_session()
        key = name[:NAME_KEY] if isinstance(name, str) and name else None
        self._check_throttle(key, address)
        try:
            user = self._check(name, password, self._users())
        except LoginError:
            self._fail(key, address)
            raise
        with self._lock:
            self._by_user.reset(key)
            self._by_address.reset(address)
        return self._new(user)

    def _check_throttle(self, key: str | None, address: str | None) -> None:
        with self._lock:
            wait = max(self._by_user.wait(key), self._by_address.wait(address))
            if wait > 0:
                self.counters["throttled"] += 1
        if wait > 0:
            raise Throttled(wait)

    @staticmethod
    def _check(name: object, password: object, users: dict[str, User]) -> User:
        if not isinstance(name, str) or not isinstance(password, str) or not name:
            raise LoginError("give a user name and a password")
        user = users.get(name)
        # Compare even for an unknown user, so the time taken does not tell who exists.
        expected = user.password if user is not None else secrets.token_urlsafe(24)
        if not hmac.compare_digest(expected.encode(), password.encode()) or user is None:
            raise LoginError("wrong user name or password")
        if user.role not in HUMAN_ROLES or user.name in SERVICE_USERS:
            raise LoginError(
                f"user {name!r} is a service's ({user.role}), not a person's: log in as an "
                f"{', '.join(HUMAN_ROLES)} user (`telesocial users add NAME --role ROLE`)"
            )
        return user

    def _fail(self, key: str | None, address: str | None) -> None:
        with self._lock:
            self.counters["login_failures"] += 1
            self._by_user.fail(key)
            self._by_address.fail(address)
            wait = max(self._by_user.wait(key), self._by_address.wait(address))
        if wait > 0:  # at most once a lock: the lock is what paces a guesser
            log.warning(
                "console: failed logins of %r from %s: the next try waits %.0f s",
                key,
                address,
                wait,
            )

    def _fingerprint(self, password: str) -> str:
        return hmac.new(self._key, password.encode(), hashlib.sha256).hexdigest()

    def _new(self, user: User) -> Session:
        session = Session(
            secrets.token_urlsafe(32),
            user.name,
            user.role,
            self._clock() + self.ttl,
            self._fingerprint(user.password),
        )
        with self._lock:
            self.counters["logins"] += 1
            self._sessions[session.token] = session
        return session

    def _open_session(self) -> Session:
        # Not kept: with no secrets there is nothing that could end it.
        with self._lock:
            self.counters["logins"] += 1
        return Session(secrets.token_urlsafe(32), "operator", "operator", math.inf)

    # -- sessions --------------------------------------------------------

    def session(self, token: str | None) -> Session | None:
        """The live session of a cookie's token, or None; checked against the users as
        they are now (one that ended is dropped, and `sweep` tells why)."""
        if not token:
            return None
        with self._lock:
            session = self._sessions.get(token)
        if session is None:
            return None
        reason = self._why_ended(session, self._read_users(), self._clock())
        if reason is not None:
            self._end(token, reason)
            return None
        return session

    def logout(self, token: str | None) -> None:
        if token:
            self._end(token, LOGGED_OUT)

    def sweep(self) -> list[Ended]:
        """Check every session against the users and the clock; the sessions that ended
        since the last sweep (here, at a logout or at a lookup), each once."""
        with self._lock:
            live = list(self._sessions.values())
        if live:  # no sessions, no read: a broken file is not reported 4 times a second
            users, now = self._read_users(), self._clock()
            for session in live:
                reason = self._why_ended(session, users, now)
                if reason is not None:
                    self._end(session.token, reason)
        with self._lock:
            ended, self._ended = self._ended, []
        return ended

    def _read_users(self) -> dict[str, User] | None:
        assert self._users is not None  # only kept sessions are checked: never open
        try:
            return self._users()
        except (TelesocialError, OSError, ValueError) as exc:
            with self._lock:
                self.counters["users_unreadable"] += 1
            log.warning("console: ending the sessions: %s", exc)
            return None

    def _why_ended(self, session: Session, users: dict[str, User] | None, now: float) -> str | None:
        if users is None:
            return USERS_UNREADABLE
        user = users.get(session.user)
        if user is None:
            return USER_REMOVED
        if user.role != session.role:
            return ROLE_CHANGED  # checked first: remove and add also changes the password
        if not hmac.compare_digest(self._fingerprint(user.password), session.fingerprint):
            return PASSWORD_CHANGED
        if session.expires < now:
            return EXPIRED
        return None

    def _end(self, token: str, reason: str) -> None:
        with self._lock:
            session = self._sessions.pop(token, None)
            if session is None:
                return  # ended already (a sweep and a lookup at once): told once
            self._ended.append(Ended(token, session.user, reason))
            self.counters["sessions_ended"] += 1
