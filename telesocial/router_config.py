"""The router's Zenoh config: listeners, user/password authentication, TLS off
loopback, and the access control generated from the topic table.

`telesocial up` opens its embedded router with it, and `telesocial users
router-config` writes the same thing as a file for the compose router
container (compose.yaml mounts it). Plain TCP is refused on any listener that
is not loopback: a password sent in the clear on a lab network is no password.
"""

from __future__ import annotations

import ipaddress
import json
import re
from pathlib import Path
from typing import Any

from telesocial.access import acl_config
from telesocial.errors import TelesocialError
from telesocial.secrets import Secrets, host_names


class ListenError(TelesocialError, ValueError):
    pass


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """('tcp', '127.0.0.1') of 'tcp/127.0.0.1:7447' (metadata after # or ? ignored)."""
    proto, _, addr = re.split(r"[#?]", endpoint, maxsplit=1)[0].partition("/")
    host = addr.rpartition(":")[0] if ":" in addr else addr
    return proto, host.strip("[]")


def is_loopback_host(host: str) -> bool:
    """Whether a host name or address is this machine's loopback."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def is_loopback(endpoint: str) -> bool:
    return is_loopback_host(endpoint_host(endpoint)[1])


def check_listeners(listen: list[str]) -> None:
    """ListenError for a plain listener off loopback (anything but tls/ there)."""
    for endpoint in listen:
        proto, host = endpoint_host(endpoint)
        if proto != "tls" and not is_loopback(endpoint):
            raise ListenError(
                f"{endpoint}: a listener off loopback must be TLS (tls/{host}:PORT): "
                "passwords and commands would cross the network in the clear"
            )


def router_settings(
    listen: list[str],
    robot: str,
    secrets: Secrets,
    *,
    tls_names: list[str] | None = None,
    paths_as: Path | None = None,
) -> dict[str, Any]:
    """The router's config as a dict (insert it key by key, or dump it as JSON5).

    Makes the users (first start) and, for a tls/ listener, the CA and the
    router's certificate, for this host's names plus `tls_names`. `paths_as`:
    where the secrets directory will be mounted (the compose container), for the
    file paths inside the config.
    """
    check_listeners(listen)
    secrets.ensure()
    secrets.write_dictionary()
    base = paths_as or secrets.dir.resolve()
    settings: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": str(base / "router/usrpwd.txt")}}},
        "access_control": acl_config(robot, secrets.roles()),
    }
    if any(e.startswith("tls/") for e in listen):
        hosts = [endpoint_host(e)[1] for e in listen]
        secrets.ensure_tls(host_names([*hosts, *(tls_names or [])]))
        cert, key = secrets.router_cert()
        tls = {
            "listen_certificate": str(base / "tls" / cert.name),
            "listen_private_key": str(base / "tls" / key.name),
            "root_ca_certificate": str(base / "tls/ca.pem"),
        }
        settings["transport"]["link"] = {"tls": tls}
    return settings


def open_settings(listen: list[str]) -> dict[str, Any]:
    """A router with no authentication and no access control, on loopback only."""
    for endpoint in listen:
        if not is_loopback(endpoint):
            raise ListenError(f"{endpoint}: an open router (--no-auth) listens on loopback only")
    return {
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}},
    }


def apply(config: Any, settings: dict[str, Any]) -> None:
    """Insert `settings` into a zenoh.Config, one top-level section at a time."""
    for name, value in settings.items():
        config.insert_json5(name, json.dumps(value))
