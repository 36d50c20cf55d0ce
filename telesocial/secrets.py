"""The stack's secrets: a user and password per service and human role, and the TLS files.

They live in one directory (default `.secrets` beside compose.yaml; `--secrets
DIR` or $TELESOCIAL_SECRETS), mode 0700, ignored by git and by the Docker
build, made on first `telesocial up`:

    users.json          {"users": {NAME: {"role": ROLE, "password": ...}}}  (0600)
    router/usrpwd.txt   the router's user:password dictionary, written from users.json
    router/router.json5 a router config for the compose router container
    tls/ca.pem, ca.key  a self-signed CA, made on first use of a non-loopback listener
    tls/router.pem, router.key  the router's certificate, signed by that CA
    tls/console.pem, console.key  the web console's, signed by the same CA (made when
                        the console listens off loopback: services/console)

To bring your own certificates, put your CA's `ca.pem` and the router's
`router.pem`/`router.key` (PEM, the key in PKCS#8) in `tls/` before the first
start: existing files are used as they are, never overwritten.

As ssh does with a private key, users.json, router/usrpwd.txt and the `tls/*.key`
files are refused when group or others may read or write them, when they are
symbolic links, or when their directory is writable by others (SecretsError, one
line naming the file, its mode and the `chmod`). Every file is written through a
fresh temporary file of an unguessable name (O_EXCL, O_NOFOLLOW), synced, then
renamed over the old one. `Secrets.export` writes the part of the directory one
host needs (HOSTS: `telesocial users export --for HOST`).
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import ipaddress
import json
import os
import re
import secrets as _random
import socket
import stat
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from telesocial.access import (
    HUMAN_ROLES,
    LAUNCHER_ROLE,
    ROLES,
    SERVICE_ROLES,
    SERVICE_USERS,
    TOOL_ROLES,
)
from telesocial.errors import TelesocialError

SECRETS_ENV = "TELESOCIAL_SECRETS"
DEFAULT_DIR = ".secrets"
#: `--secrets none` ($TELESOCIAL_SECRETS=none): no secrets, connect without credentials
#: (an open router: `telesocial up --no-auth`, a bare zenohd).
NONE = "none"
#: The users made on first start (name -> role): one per role, named after it; the web
#: console (services/console), a service that acts for the people logged in to it and so
#: holds the operator's rights (it checks each person's own role before it acts for
#: them); and one per service or tool that logs in with another role (telesocial/access.py).
DEFAULT_USERS: dict[str, str] = {
    **{role: role for role in (*SERVICE_ROLES, *TOOL_ROLES, *HUMAN_ROLES, LAUNCHER_ROLE)},
    **SERVICE_USERS,
}
#: Users an older directory made with the robot side's role, before they had roles of
#: their own: `ensure` moves them to their role (same password), or the bridge and the
#: replay tool would keep the right to drive the robot.
MOVED_USERS: dict[str, tuple[str, str]] = {"ros2": ("sim", "ros2"), "replay": ("sim", "replay")}


class SecretsError(TelesocialError, ValueError):
    pass


@dataclass(frozen=True)
class HostRole:
    """What one kind of host runs, and so the part of the secrets it gets
    (`telesocial users export --for NAME`); every export holds the CA's certificate
    (public: the host verifies the router with it), never the CA's key."""

    #: What it runs there, DIR being the export's copy (for the printout).
    runs: str
    #: The users its services and tools log in as; each must be in users.json.
    users: tuple[str, ...] = ()
    #: Users it gets where users.json has them (a directory older than the service).
    optional: tuple[str, ...] = ()
    #: Every person's user too: the web console checks their logins itself
    #: (services/console/auth.py), against their passwords.
    people: bool = False
    #: The router's dictionary (every user's password: it authenticates them all),
    #: certificate and key, and its config if `telesocial users router-config` made one.
    router: bool = False
    #: Server certificates of its own (`tls/NAME.pem`, `.key`) where they were made.
    serves: tuple[str, ...] = ()


#: The user `telesocial up --no-router` looks for a running stack with (liveliness
#: only): every host that runs services with `up` needs it.
_UP = LAUNCHER_ROLE
_UP_THERE = "telesocial up --no-router --secrets DIR --connect tls/ROUTER_HOST:7447"
#: Hosts of a stack split over machines (README, "The robot and the compute on two
#: machines"). User names are listed by name, not taken from SERVICE_ROLES, so that a
#: role added there (a tool's) reaches no host by itself.
HOSTS: dict[str, HostRole] = {
    # The robot, its router elsewhere: compose.yaml's robot-side services, and the
    # ROS 2 bridge (services/ros2) where a real base is driven.
    "robot": HostRole(
        f"{_UP_THERE} --only sim,perception,policy,safety,recorder",
        users=("sim", "perception", "policy", "safety", "recorder", _UP),
        optional=("ros2",),
    ),
    # A compute box beside the robot: the two services that need the GPU.
    "compute": HostRole(
        f"{_UP_THERE} --only perception,policy", users=("perception", "policy", _UP)
    ),
    # The web console: its own user (role operator) and the people who log in to it.
    "console": HostRole(
        f"{_UP_THERE} --only console", users=("console", _UP), people=True, serves=("console",)
    ),
    # The Foxglove bridge: reads everything as `monitor`, nothing else.
    "foxglove": HostRole(f"{_UP_THERE} --only foxglove", users=("foxglove", _UP)),
    # The ROS 2 bridge on a host of its own (beside a ROS 2 base's computer).
    "ros2": HostRole(
        "python -m services.ros2 --secrets DIR --connect tls/ROUTER_HOST:7447",
        users=("ros2", _UP),
    ),
    # `telesocial replay`: plays a recording's sensors back (a tool, not `up`).
    "replay": HostRole(
        "telesocial replay RECORDING --secrets DIR --connect tls/ROUTER_HOST:7447",
        users=("replay",),
    ),
    # A router of its own (compose.yaml's `zenoh`, a bare zenohd): logs in as nobody, so
    # no users.json, but its dictionary holds every user.
    "router": HostRole(
        "zenohd -c DIR/router/router.json5 (the paths in it are router-config's --paths-as)",
        router=True,
        serves=("router",),
    ),
}


def default_dir() -> Path:
    return Path(os.environ.get(SECRETS_ENV) or DEFAULT_DIR)


# -- files: read and written the way ssh treats a private key ---------------

#: Bits a private file may not have (ssh's rule for a key): any right of group or others.
OPEN_FILE_BITS = 0o077
#: Bits a secrets directory may not have: whoever may write to it may swap a file in it.
OPEN_DIR_BITS = 0o022


def refuse_open_dir(directory: Path) -> None:
    """SecretsError if others may write to `directory` (a missing one is fine)."""
    try:
        mode = stat.S_IMODE(directory.stat().st_mode)
    except FileNotFoundError:
        return
    if mode & OPEN_DIR_BITS:
        raise SecretsError(
            f"{directory} has mode {mode:04o}: others may write to it and replace the secrets "
            f"in it; `chmod 700 {directory}`"
        )


def _refuse_open_file(path: Path, st: os.stat_result) -> None:
    """SecretsError unless `st` (of `path`) is a regular file only its owner may use."""
    if stat.S_ISLNK(st.st_mode):
        raise SecretsError(
            f"{path} is a symbolic link: a secret must be a file of its own there, "
            f"not a link (copy it in, then `chmod 600 {path}`)"
        )
    if not stat.S_ISREG(st.st_mode):
        raise SecretsError(f"{path} is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & OPEN_FILE_BITS:
        raise SecretsError(
            f"{path} has mode {mode:04o}: group or others may read or change it; `chmod 600 {path}`"
        )


def check_private(path: Path) -> None:
    """SecretsError unless `path` (a file another process opens by name: the router's
    key and dictionary) and its directory are private; a missing file is fine."""
    refuse_open_dir(path.parent)
    try:
        st = path.lstat()
    except FileNotFoundError:
        return
    _refuse_open_file(path, st)


def _read(path: Path) -> tuple[bytes, os.stat_result]:
    """The bytes of `path` and the stat of what was read, never through a symbolic link
    (O_NOFOLLOW: the link's target could be anyone's file). FileNotFoundError and
    PermissionError as open(2) says; SecretsError for a link or anything not a file."""
    refuse_open_dir(path.parent)
    # O_NONBLOCK: a FIFO planted there must not hang the open; fstat refuses it below.
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            _refuse_open_file(path, path.lstat())  # names the link
        raise
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise SecretsError(f"{path} is not a regular file")
        return f.read(), st


def read_private(path: Path) -> bytes:
    """The bytes of a private file (a key), refused as ssh would before it is used."""
    data, st = _read(path)
    _refuse_open_file(path, st)
    return data


def _private_dir(directory: Path) -> None:
    """Make `directory` and any missing parent 0700; refuse one others may write to."""
    missing = [d for d in (directory, *directory.parents) if not d.exists()]
    for d in reversed(missing):
        with contextlib.suppress(FileExistsError):
            d.mkdir(mode=0o700)
    refuse_open_dir(directory)


def _fsync_dir(directory: Path) -> None:
    """Make a rename in `directory` survive a power cut, where the filesystem can."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_file(path: Path, data: bytes, mode: int = 0o600) -> None:
    """Write `path` whole or not at all, `mode` from its first byte, never through a
    planted link: a temporary file of a name nobody can guess beside it (mkstemp:
    O_CREAT|O_EXCL|O_NOFOLLOW, 0600), synced, then renamed over `path` (a rename
    replaces a link there instead of following it). Removed again on any failure."""
    directory = path.parent
    _private_dir(directory)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def _write_private(path: Path, text: str) -> None:
    """A file only its owner may read (0600), never briefly readable by others."""
    write_file(path, text.encode(), 0o600)


def _write_public(path: Path, data: bytes) -> None:
    """A certificate: anyone may read it (0644), only its owner replace it."""
    write_file(path, data, 0o644)


def new_password() -> str:
    # URL-safe: no ':' (the dictionary's separator) and nothing a shell would expand.
    return _random.token_urlsafe(24)


@dataclass(frozen=True)
class User:
    name: str
    role: str
    password: str


def _parse_users(data: bytes) -> dict[str, User]:
    """users.json's users; ValueError, KeyError, TypeError or AttributeError if malformed."""
    raw = json.loads(data)
    return {
        name: User(name, str(u["role"]), str(u["password"])) for name, u in raw["users"].items()
    }


def _users_json(users: dict[str, User]) -> str:
    body = {"users": {u.name: {"role": u.role, "password": u.password} for u in users.values()}}
    return json.dumps(body, indent=2) + "\n"


def _dictionary(users: dict[str, User]) -> str:
    """The router's usrpwd.txt: one `user:password` line per user."""
    return "".join(f"{u.name}:{u.password}\n" for u in users.values())


class Secrets:
    """The secrets directory; nothing is read or made until asked."""

    def __init__(self, directory: str | os.PathLike[str] | None = None) -> None:
        self.dir = Path(directory) if directory is not None else default_dir()

    @property
    def users_file(self) -> Path:
        return self.dir / "users.json"

    @property
    def tls_dir(self) -> Path:
        return self.dir / "tls"

    @property
    def none(self) -> bool:
        return str(self.dir) == NONE

    def exists(self) -> bool:
        return not self.none and self.users_file.is_file()

    # -- users -----------------------------------------------------------

    def users(self) -> dict[str, User]:
        """Every user; SecretsError if the file is missing, malformed, a symbolic link, or
        open to group or others (or its directory writable by them)."""
        if self.none:
            raise SecretsError("no secrets directory (--secrets none)")
        data, st = self._read_users()
        try:
            users = _parse_users(data)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise SecretsError(f"{self.users_file} is malformed: {exc}") from None
        # After the parse, on the very file read: nothing in it is used before this, and
        # a malformed file is reported as such whatever its mode.
        _refuse_open_file(self.users_file, st)
        return users

    def _read_users(self) -> tuple[bytes, os.stat_result]:
        try:
            return _read(self.users_file)
        except FileNotFoundError:
            raise SecretsError(
                f"no secrets at {self.users_file} (`telesocial up` makes them on first start, "
                "or `telesocial users init`)"
            ) from None
        except PermissionError:
            raise SecretsError(f"cannot read {self.users_file}: permission denied") from None

    def _save(self, users: dict[str, User]) -> None:
        _private_dir(self.dir)
        os.chmod(self.dir, 0o700)
        _write_private(self.users_file, _users_json(users))

    def ensure(self) -> bool:
        """Make users.json with the DEFAULT_USERS if there is none, or add those of them
        it lacks (a directory made before a service was added: the console); True if
        anything was written. Existing users, their roles and passwords stay as they are,
        but for MOVED_USERS (given their own roles, passwords kept).
        """
        if self.none:
            raise SecretsError("authentication needs a secrets directory, not --secrets none")
        users = self.users() if self.exists() else {}
        missing = {n: r for n, r in DEFAULT_USERS.items() if n not in users}
        moved = {
            n: User(n, new, users[n].password)
            for n, (old, new) in MOVED_USERS.items()
            if n in users and users[n].role == old
        }
        if not missing and not moved:
            return False
        users.update({n: User(n, r, new_password()) for n, r in missing.items()})
        users.update(moved)
        self._save(users)
        return True

    def password_of(self, name: str) -> str | None:
        user = self.users().get(name)
        return None if user is None else user.password

    def add(self, name: str, role: str) -> User:
        if role not in ROLES:
            raise SecretsError(f"unknown role {role!r}; roles: {', '.join(ROLES)}")
        if not name or any(c in name for c in ":\n\r\t ") or len(name) > 64:
            raise SecretsError(f"user name {name!r}: 1-64 characters, no ':' or whitespace")
        users = self.users() if self.exists() else {}
        if name in users:
            raise SecretsError(f"user {name!r} exists (role {users[name].role}); rotate it instead")
        users[name] = User(name, role, new_password())
        self._save(users)
        return users[name]

    def rotate(self, name: str) -> User:
        users = self.users()
        if name not in users:
            raise SecretsError(f"no user {name!r}; users: {', '.join(sorted(users))}")
        users[name] = User(name, users[name].role, new_password())
        self._save(users)
        return users[name]

    def remove(self, name: str) -> None:
        users = self.users()
        if name not in users:
            raise SecretsError(f"no user {name!r}; users: {', '.join(sorted(users))}")
        del users[name]
        self._save(users)

    def roles(self) -> dict[str, str]:
        """user name -> role."""
        return {u.name: u.role for u in self.users().values()}

    def write_dictionary(self) -> Path:
        """The router's user:password file, from users.json (0600)."""
        path = self.dictionary_file
        users = self.users()
        # An open one may have been read or edited: say so rather than quietly replace it.
        check_private(path)
        _write_private(path, _dictionary(users))
        return path

    @property
    def dictionary_file(self) -> Path:
        return self.dir / "router" / "usrpwd.txt"

    # -- TLS -------------------------------------------------------------

    @property
    def ca_file(self) -> Path:
        return self.tls_dir / "ca.pem"

    def router_cert(self) -> tuple[Path, Path]:
        return self.tls_dir / "router.pem", self.tls_dir / "router.key"

    def ensure_tls(self, names: list[str]) -> bool:
        """A CA and a router certificate for `names` (host names and IPs) if absent;
        True if made. Files already there (your own) are used as they are."""
        cert, key = self.router_cert()
        refuse_open_dir(self.dir)
        if self.ca_file.is_file() and cert.is_file() and key.is_file():
            check_private(key)  # the router opens it by name
            return False
        make_certificates(self.tls_dir, names)
        return True

    def server_cert(self, name: str) -> tuple[Path, Path]:
        return self.tls_dir / f"{name}.pem", self.tls_dir / f"{name}.key"

    def ensure_server_cert(self, name: str, names: list[str]) -> tuple[Path, Path]:
        """`tls/NAME.pem` and `NAME.key`, a server certificate for `names` signed by the
        stack's CA (made first if there is none), so a browser or client that trusts
        `ca.pem` trusts this server too. Files already there are used as they are."""
        cert, key = self.server_cert(name)
        refuse_open_dir(self.dir)
        if cert.is_file() and key.is_file():
            check_private(key)  # the web server opens it by name
            return cert, key
        ca_key_file = self.tls_dir / "ca.key"
        if not (self.ca_file.is_file() and ca_key_file.is_file()):
            if self.ca_file.is_file():
                raise SecretsError(
                    f"{self.ca_file} has no ca.key beside it to sign a {name} certificate: "
                    f"put {cert.name} and {key.name} (PEM, PKCS#8 key) in {self.tls_dir}"
                )
            make_certificates(self.tls_dir, names)
        issue_certificate(self.tls_dir, name, names)
        return cert, key

    # -- one host's part -------------------------------------------------

    def export(self, host: str, out: Path, *, force: bool = False) -> list[str]:
        """Write into `out` (0700, files 0600) only what a `host` (HOSTS) needs: its
        users, the CA's certificate, and for the router its dictionary and key. Refuses
        an `out` that is not empty unless `force`. Returns what it wrote, one line each,
        with user names and never a password."""
        role = host_role(host)
        users = self.users()
        files = {**self._export_users(host, role, users), **self._export_tls(role)}
        if role.router:
            files.update(self._export_router(users))
        _prepare_export_dir(out, self.dir, force)
        kept = _other_files(out, set(files))
        for relative, (data, _what) in files.items():
            write_file(out / relative, data, 0o600)
        return [f"{relative}{what}" for relative, (_, what) in files.items()] + [
            f"{name} (already there, not part of this export)" for name in kept
        ]

    def _export_users(
        self, host: str, role: HostRole, users: dict[str, User]
    ) -> dict[str, tuple[bytes, str]]:
        """users.json with the host's users; none for a host that logs in as nobody."""
        missing = [n for n in role.users if n not in users]
        if missing:
            raise SecretsError(
                f"{self.users_file} has no user {', '.join(missing)}, which a {host} host "
                "needs: `telesocial users init` adds the stack's users (then restart the router)"
            )
        names = [*role.users, *(n for n in role.optional if n in users)]
        if role.people:
            names += sorted(n for n, u in users.items() if _is_person(u) and n not in names)
        if not names:
            return {}
        chosen = {n: users[n] for n in names}
        return {"users.json": (_users_json(chosen).encode(), f": {', '.join(names)}")}

    def _export_tls(self, role: HostRole) -> dict[str, tuple[bytes, str]]:
        """The CA's certificate, and the host's own server certificates where made."""
        try:
            ca = _read(self.ca_file)[0]
        except FileNotFoundError:
            raise SecretsError(
                f"no {self.ca_file}: the router makes its CA on its first TLS listener "
                "(`telesocial users router-config --listen tls/0.0.0.0:7447`); export after"
            ) from None
        files = {"tls/ca.pem": (ca, " (the CA's certificate, to verify the router)")}
        for name in role.serves:
            cert, key = self.server_cert(name)
            if not (cert.is_file() and key.is_file()):
                if name == "router":
                    raise SecretsError(
                        f"no {cert} and {key.name}: make them for the router's host name first "
                        "(`telesocial users router-config --listen tls/0.0.0.0:7447 "
                        "--tls-name ROUTER_HOST`)"
                    )
                continue  # made where it first serves off loopback; not everyone does
            files[f"tls/{cert.name}"] = (_read(cert)[0], f" ({name}'s certificate)")
            files[f"tls/{key.name}"] = (read_private(key), f" ({name}'s key)")
        return files

    def _export_router(self, users: dict[str, User]) -> dict[str, tuple[bytes, str]]:
        """The router's dictionary, made afresh from users.json, and its config if any."""
        files = {
            "router/usrpwd.txt": (_dictionary(users).encode(), f": {len(users)} users"),
        }
        config = self.dir / "router" / "router.json5"
        if config.is_file():
            note = " (its file paths are those of `router-config --paths-as`)"
            files["router/router.json5"] = (_read(config)[0], note)
        return files


def host_role(host: str) -> HostRole:
    """HOSTS[host]; SecretsError naming the host roles there are."""
    try:
        return HOSTS[host]
    except KeyError:
        raise SecretsError(f"unknown host role {host!r}; host roles: {', '.join(HOSTS)}") from None


def _is_person(user: User) -> bool:
    """A user a person logs in with: a human role, and not one of the services that log
    in with such a role (console, foxglove), whose passwords the console never checks."""
    return user.role in HUMAN_ROLES and user.name not in SERVICE_USERS


def _prepare_export_dir(out: Path, source: Path, force: bool) -> None:
    """`out` made 0700; SecretsError for the source itself, a file, or a directory
    with something in it (unless `force`)."""
    if out.exists() and out.resolve() == source.resolve():
        raise SecretsError(f"{out} is the secrets directory itself: export to another one")
    if out.exists() and not out.is_dir():
        raise SecretsError(f"{out} is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise SecretsError(
            f"{out} is not empty: export into a new directory, or --force to replace "
            "the files of the export in it"
        )
    _private_dir(out)
    os.chmod(out, 0o700)
    for sub in ("tls", "router"):
        if (out / sub).is_dir():
            os.chmod(out / sub, 0o700)


def _other_files(out: Path, written: set[str]) -> list[str]:
    """Files already in `out` that the export does not replace (after --force)."""
    if not out.is_dir():
        return []
    there = (p.relative_to(out).as_posix() for p in out.rglob("*") if not p.is_dir())
    return sorted(p for p in there if p not in written)


def _interface_addresses() -> set[str]:
    """Every address of this machine's interfaces (`ip -o addr`), where `ip` is there."""
    try:
        out = subprocess.run(
            ["ip", "-o", "addr", "show"], capture_output=True, text=True, timeout=5
        ).stdout
    except (OSError, subprocess.SubprocessError):
        return set()
    return {m.split("/")[0] for m in re.findall(r"\binet6? (\S+)", out)}


def host_names(extra: list[str] | None = None) -> list[str]:
    """What a client on the lab network may call this machine: its names and addresses
    (plus `extra`), for the router certificate's subject alternative names."""
    names = {"localhost", "127.0.0.1", "::1", socket.gethostname(), "zenoh", *(extra or [])}
    names |= _interface_addresses()
    try:
        for info in socket.getaddrinfo(socket.gethostname(), None):
            names.add(str(info[4][0]))
    except OSError:
        pass
    return sorted(n for n in names if n and n not in ("0.0.0.0", "::") and "%" not in n)


def make_certificates(directory: Path, names: list[str], days: int = 3650) -> None:
    """A self-signed CA and a router certificate signed by it, for `names` (SANs)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "telesocial CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .sign(ca_key, hashes.SHA256())
    )
    pkcs8 = serialization.PrivateFormat.PKCS8
    pem = serialization.Encoding.PEM
    key_pem = ca_key.private_bytes(pem, pkcs8, serialization.NoEncryption()).decode()
    _write_private(directory / "ca.key", key_pem)
    _write_public(directory / "ca.pem", ca.public_bytes(pem))
    issue_certificate(directory, "router", names, days)


def issue_certificate(directory: Path, name: str, names: list[str], days: int = 3650) -> None:
    """`NAME.pem`/`NAME.key` in `directory`: a server certificate for `names` (SANs),
    signed by the CA there (`ca.pem`, `ca.key`)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca = x509.load_pem_x509_certificate(_read(directory / "ca.pem")[0])
    ca_key = serialization.load_pem_private_key(read_private(directory / "ca.key"), None)
    if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
        raise SecretsError(f"{directory / 'ca.key'}: not the EC key this code signs with")
    now = datetime.datetime.now(datetime.UTC)
    sans: list[x509.GeneralName] = []
    for host in names:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            sans.append(x509.DNSName(host))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"telesocial {name}")]))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(minutes=5))
        .not_valid_after(now + datetime.timedelta(days=days))
        .add_extension(x509.SubjectAlternativeName(sans), critical=False)
        .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    pkcs8 = serialization.PrivateFormat.PKCS8
    pem = serialization.Encoding.PEM
    key_pem = key.private_bytes(pem, pkcs8, serialization.NoEncryption()).decode()
    _write_private(directory / f"{name}.key", key_pem)
    _write_public(directory / f"{name}.pem", cert.public_bytes(pem))
