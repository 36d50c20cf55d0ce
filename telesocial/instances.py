"""Who is running: one liveliness token per service instance, and the check for duplicates.

Every service declares `<robot>/alive/<service>/<instance>`, the instance being
`<host>:<pid>`, so two processes of one service under one robot prefix are two
tokens, not one (a monitor that saw one key would show a duplicate as a single
live service). A service refuses to start when another instance of it is alive
(`DuplicateServiceError`, naming that instance): two limiters driving one base is
the failure a safety layer exists to prevent. `telesocial up` uses `find_stack`
to refuse a stack over a live one.
"""

from __future__ import annotations

import os
import re
import socket
from typing import Any

from schemas.topics import ALIVE, key
from telesocial.errors import TelesocialError

#: A key chunk holds no '/', '*', '$', '?', '#'; a host name has none, but be safe.
_UNSAFE = re.compile(r"[^A-Za-z0-9._:-]")


class DuplicateServiceError(TelesocialError, RuntimeError):
    """Another instance of this service is alive under the same robot prefix."""


def instance_id(pid: int | None = None, host: str | None = None) -> str:
    """This process as `<host>:<pid>`: unique among live processes, and says where to look."""
    host = socket.gethostname() if host is None else host
    return f"{_UNSAFE.sub('_', host) or 'host'}:{os.getpid() if pid is None else pid}"


def alive_key(robot: str, service: str, instance: str) -> str:
    return key(robot, f"{ALIVE}/{service}/{instance}")


def parse_alive(full_key: str) -> tuple[str, str]:
    """(service, instance) of a liveliness key `<robot>/alive/<service>[/<instance>]`."""
    chunks = full_key.split("/")
    try:
        at = chunks.index(ALIVE)
    except ValueError:
        return chunks[-1], ""
    rest = chunks[at + 1 :]
    return (rest[0] if rest else ""), "/".join(rest[1:])


def split_instance(instance: str) -> tuple[str, int | None]:
    """(host, pid) of an instance id; pid None when it is not `<host>:<pid>`."""
    host, _, pid = instance.rpartition(":")
    return (host, int(pid)) if pid.isdigit() else (instance, None)


def live_instances(
    session: Any, robot: str, service: str = "*", timeout: float = 1.0
) -> dict[str, list[str]]:
    """Every live instance per service (of `service`, or of all), from the router's view."""
    found: dict[str, list[str]] = {}
    selector = key(robot, f"{ALIVE}/{service}/**")
    for reply in session.liveliness().get(selector, timeout=timeout):
        if reply.ok is None:
            continue
        name, instance = parse_alive(str(reply.ok.key_expr))
        found.setdefault(name, [])
        if instance not in found[name]:
            found[name].append(instance)
    return {name: sorted(found[name]) for name in sorted(found)}


def describe(instances: dict[str, list[str]]) -> str:
    """'router (h:1), sim (h:2)' for a message."""
    return ", ".join(f"{name} ({', '.join(ids) or '?'})" for name, ids in instances.items())
