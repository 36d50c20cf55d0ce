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
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import secrets as _random
import socket
import subprocess
from dataclasses import dataclass
from pathlib import Path

from telesocial.access import (
    HUMAN_ROLES,
    LAUNCHER_ROLE,
    ROLES,
    SERVICE_ROLES,
    SERVICE_USERS,
    TOOL_USERS,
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
    **{role: role for role in (*SERVICE_ROLES, *HUMAN_ROLES, LAUNCHER_ROLE)},
    **SERVICE_USERS,
    **TOOL_USERS,
}


class SecretsError(TelesocialError, ValueError):
    pass


def default_dir() -> Path:
    return Path(os.environ.get(SECRETS_ENV) or DEFAULT_DIR)


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read, never briefly readable by others."""
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def new_password() -> str:
    # URL-safe: no ':' (the dictionary's separator) and nothing a shell would expand.
    return _random.token_urlsafe(24)


@dataclass(frozen=True)
class User:
    name: str
    role: str
    password: str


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
        """Every user; SecretsError if the file is missing or malformed."""
        if self.none:
            raise SecretsError("no secrets directory (--secrets none)")
        try:
            raw = json.loads(self.users_file.read_text())
            return {
                name: User(name, str(u["role"]), str(u["password"]))
                for name, u in raw["users"].items()
            }
        except FileNotFoundError:
            raise SecretsError(
                f"no secrets at {self.users_file} (`telesocial up` makes them on first start, "
                "or `telesocial users init`)"
            ) from None
        except PermissionError:
            raise SecretsError(f"cannot read {self.users_file}: permission denied") from None
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise SecretsError(f"{self.users_file} is malformed: {exc}") from None

    def _save(self, users: dict[str, User]) -> None:
        body = {"users": {u.name: {"role": u.role, "password": u.password} for u in users.values()}}
        self.dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        os.chmod(self.dir, 0o700)
        _write_private(self.users_file, json.dumps(body, indent=2) + "\n")

    def ensure(self) -> bool:
        """Make users.json with the DEFAULT_USERS if there is none, or add those of them
        it lacks (a directory made before a service was added: the console); True if
        anything was written. Existing users, their roles and passwords stay as they are.
        """
        if self.none:
            raise SecretsError("authentication needs a secrets directory, not --secrets none")
        users = self.users() if self.exists() else {}
        missing = {n: r for n, r in DEFAULT_USERS.items() if n not in users}
        if not missing:
            return False
        users.update({n: User(n, r, new_password()) for n, r in missing.items()})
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
        path = self.dir / "router" / "usrpwd.txt"
        lines = [f"{u.name}:{u.password}\n" for u in self.users().values()]
        _write_private(path, "".join(lines))
        return path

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
        if self.ca_file.is_file() and cert.is_file() and key.is_file():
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
        if cert.is_file() and key.is_file():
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
    (directory / "ca.pem").write_bytes(ca.public_bytes(pem))
    issue_certificate(directory, "router", names, days)


def issue_certificate(directory: Path, name: str, names: list[str], days: int = 3650) -> None:
    """`NAME.pem`/`NAME.key` in `directory`: a server certificate for `names` (SANs),
    signed by the CA there (`ca.pem`, `ca.key`)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    ca = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
    ca_key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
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
    (directory / f"{name}.pem").write_bytes(cert.public_bytes(pem))
