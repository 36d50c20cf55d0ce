"""Who may open the Foxglove WebSocket: the Origin allowlist, the token, TLS.

The Foxglove protocol has no authentication of its own, and foxglove-sdk's
server offers no hook on the HTTP upgrade, so services/foxglove/front.py puts
a front before it that asks this module about each request. Two threats:

- a web page in a browser on the robot's side (any site) opening
  `ws://localhost:8765` and reading the robot's sensors (cross-site WebSocket
  hijacking; browsers send the page's Origin, which the page cannot forge):
  the Origin must be on the allowlist;
- anyone on the network, off loopback: a token, sent in the URL's query
  (`?token=...`, the only place a browser's WebSocket can put one) or as
  `Authorization: Bearer ...` (scripts), and TLS so it is not read on the way.

A request with no Origin is not a browser page (the desktop app, a script): on
loopback without a token it is let in, as the machine's own users could read the
robot through a tunnel anyway; anywhere else it needs the token.
"""

from __future__ import annotations

import argparse
import hmac
import os
import ssl
import stat
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from telesocial.errors import TelesocialError
from telesocial.router_config import is_loopback_host
from telesocial.secrets import Secrets, SecretsError, host_names, new_password

#: The Foxglove web app. Loopback origins (a locally served app) are allowed too, by default.
DEFAULT_ORIGINS = ("https://app.foxglove.dev",)
TOKEN_FILE = "foxglove.token"
CERT_NAME = "foxglove"
MIN_TOKEN = 16  # characters: below this a token is guessable, refused at start

#: What a refusal is counted as (`telesocial top --json`, the node's counters).
REFUSED_ORIGIN = "refused_origin"
REFUSED_TOKEN = "refused_token"


class StartRefused(TelesocialError, ValueError):
    """The flags would open the viewer wider than they secure it; one line, exit 2."""


@dataclass(frozen=True)
class Gate:
    """The decision on one upgrade request, from its headers and the peer's address."""

    origins: frozenset[str]
    loopback_origins: bool
    token: str | None

    def refusal(
        self, origins: list[str], target: str, authorization: str | None, peer: str
    ) -> str | None:
        """None to let the request in, else the counter it is refused under."""
        if len(origins) > 1 or (origins and not self.origin_allowed(origins[0])):
            return REFUSED_ORIGIN
        if self.token is not None:
            return None if self._token_ok(target, authorization) else REFUSED_TOKEN
        if not origins and not is_loopback_host(peer):
            return REFUSED_TOKEN  # not a browser page, from elsewhere: only with the token
        return None

    def origin_allowed(self, origin: str) -> bool:
        try:
            normal = normalize_origin(origin)
        except ValueError:
            return False  # "null" (a sandboxed page, file://) and anything malformed
        if normal in self.origins:
            return True
        return self.loopback_origins and is_loopback_host(urlsplit(normal).hostname or "")

    def _token_ok(self, target: str, authorization: str | None) -> bool:
        assert self.token is not None
        presented = parse_qs(urlsplit(target).query, keep_blank_values=True).get("token", [])
        if authorization and authorization[:7].lower() == "bearer ":
            presented.append(authorization[7:].strip())
        # Exactly one token, compared in constant time (no timing hint to a guesser).
        return len(presented) == 1 and hmac.compare_digest(
            presented[0].encode(), self.token.encode()
        )


@dataclass(frozen=True)
class FrontSettings:
    gate: Gate
    ssl: ssl.SSLContext | None

    @property
    def scheme(self) -> str:
        return "wss" if self.ssl else "ws"


def normalize_origin(text: str) -> str:
    """`scheme://host[:port]`, lowercase; ValueError for anything else (a path, "null")."""
    parts = urlsplit(text.strip().lower())
    try:
        port = parts.port  # ValueError for a port out of range
    except ValueError as exc:
        raise ValueError(f"origin {text!r}: bad port") from exc
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(
            f"origin {text!r}: give scheme://host[:port], like https://app.foxglove.dev"
        )
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(f"origin {text!r}: an origin has no path, query or user")
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"{parts.scheme}://{host}" + (f":{port}" if port is not None else "")


def add_front_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--allow-origin",
        action="append",
        metavar="ORIGIN",
        help="a browser origin allowed to connect, repeatable; replaces the default "
        f"({', '.join(DEFAULT_ORIGINS)} and any http(s) origin on loopback)",
    )
    parser.add_argument(
        "--token",
        action="store_true",
        help=f"require a token: DIR/{TOKEN_FILE} of the secrets directory, made on first use",
    )
    parser.add_argument(
        "--token-file", type=Path, metavar="FILE", help="require the token in this file"
    )
    parser.add_argument(
        "--tls",
        action="store_true",
        help=f"wss:// with a certificate of the stack's CA (DIR/tls/{CERT_NAME}.pem, made on "
        "first use)",
    )
    parser.add_argument(
        "--tls-cert", type=Path, metavar="FILE", help="your own certificate (PEM); implies TLS"
    )
    parser.add_argument("--tls-key", type=Path, metavar="FILE", help="its key (PEM, PKCS#8)")


def front_settings(ns: argparse.Namespace) -> FrontSettings:
    """What the front enforces, from the flags; StartRefused says what is missing."""
    check_exposure(ns)
    store = Secrets(ns.secrets)
    gate = Gate(*allowed_origins(ns.allow_origin), token=load_token(ns, store))
    return FrontSettings(gate, tls_context(ns, store))


def check_exposure(ns: argparse.Namespace) -> None:
    """Off loopback, TLS and a token or nothing: the data shows people around the robot."""
    if is_loopback_host(ns.host):
        return
    tls = ns.tls or ns.tls_cert or ns.tls_key
    token = ns.token or ns.token_file
    if not (tls and token):
        missing = " and ".join(
            what
            for what, given in (("TLS (--tls)", tls), ("a token (--token)", token))
            if not given
        )
        raise StartRefused(
            f"refusing to listen on {ns.host} without {missing}; or stay on loopback and "
            f"use `ssh -L {ns.port}:localhost:{ns.port} robot`"
        )


def allowed_origins(given: list[str] | None) -> tuple[frozenset[str], bool]:
    """The exact origins, and whether loopback origins are allowed (the default only)."""
    try:
        if given:
            return frozenset(normalize_origin(o) for o in given), False
        return frozenset(normalize_origin(o) for o in DEFAULT_ORIGINS), True
    except ValueError as exc:
        raise StartRefused(f"--allow-origin: {exc}") from exc


def load_token(ns: argparse.Namespace, store: Secrets) -> str | None:
    if ns.token_file is not None:
        return read_token(ns.token_file)
    if not ns.token:
        return None
    if store.none or not store.dir.is_dir():
        raise StartRefused(
            f"--token keeps the token in the secrets directory, and there is none "
            f"({store.dir}): give --secrets DIR or --token-file"
        )
    path = store.dir / TOKEN_FILE
    if not path.exists():
        make_token(path)
    return read_token(path)


def read_token(path: Path) -> str:
    """The token, from a file that is its owner's alone, as the stack keeps its secrets."""
    try:
        st = path.lstat()
    except OSError as exc:
        raise StartRefused(f"cannot read the token file {path}: {exc}") from exc
    if not stat.S_ISREG(st.st_mode):
        raise StartRefused(f"the token file {path} is not a plain file (a link?)")
    if st.st_mode & 0o077:
        raise StartRefused(f"the token file {path} is open to others: chmod 600 {path}")
    try:
        token = path.read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise StartRefused(f"cannot read the token file {path}: {exc}") from exc
    if len(token) < MIN_TOKEN or any(c.isspace() for c in token):
        raise StartRefused(f"{path}: a token is one word of {MIN_TOKEN} characters or more")
    return token


def make_token(path: Path) -> None:
    """A random URL-safe token (it goes in a URL), readable by its owner only."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return  # made meanwhile by another start: that one stands
    except OSError as exc:
        raise StartRefused(f"cannot make the token file {path}: {exc}") from exc
    with os.fdopen(fd, "w") as f:
        f.write(new_password() + "\n")


def tls_context(ns: argparse.Namespace, store: Secrets) -> ssl.SSLContext | None:
    if not (ns.tls or ns.tls_cert or ns.tls_key):
        return None
    try:
        cert, key = tls_files(ns, store)
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        context.load_cert_chain(cert, key)
    except (SecretsError, OSError, ssl.SSLError) as exc:
        raise StartRefused(f"TLS: {exc}") from exc
    return context


def tls_files(ns: argparse.Namespace, store: Secrets) -> tuple[Path, Path]:
    if ns.tls_cert or ns.tls_key:
        if not (ns.tls_cert and ns.tls_key):
            raise SecretsError("--tls-cert and --tls-key go together")
        return ns.tls_cert, ns.tls_key
    if store.none or not store.dir.is_dir():
        raise SecretsError(
            f"--tls needs the secrets directory ({store.dir}) for its certificate, or --tls-cert"
        )
    return store.ensure_server_cert(CERT_NAME, host_names([ns.host]))
