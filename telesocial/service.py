"""The `main()` every service shares: flags, logging, a Node, run, close.

A service module supplies only what is its own: extra flags and a `start`
function that wires its library objects to the node. Keeping this in one place
is what makes every service take the same Zenoh flags and stop the same way.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Sequence

from telesocial.instances import DuplicateServiceError
from telesocial.logs import setup_logging
from telesocial.node import Node
from telesocial.zenoh_config import add_zenoh_args, zenoh_args

log = logging.getLogger(__name__)

StartFn = Callable[[Node, argparse.Namespace], object]
AddArgsFn = Callable[[argparse.ArgumentParser], None]


def service_main(
    name: str,
    start: StartFn,
    *,
    description: str = "",
    add_args: AddArgsFn | None = None,
    argv: Sequence[str] | None = None,
) -> int:
    """Parse flags, open a Node, call `start(node, ns)`, run until signalled.

    Returns the process exit code: 0 on a clean stop (SIGINT/SIGTERM included),
    1 if the router never came or `start` failed, 2 for bad flags (argparse).
    """
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    add_zenoh_args(parser)
    parser.add_argument("--log-level", default=None, help="DEBUG, INFO, WARNING, ERROR")
    parser.add_argument(
        "--allow-duplicate",
        action="store_true",
        help="start even beside a live instance of this service under this robot (for tests:"
        " two limiters must never drive one base)",
    )
    if add_args is not None:
        add_args(parser)
    ns = parser.parse_args(argv)
    setup_logging(ns.log_level)
    try:
        args = zenoh_args(ns)
    except ValueError as exc:
        parser.error(str(exc))
    node = Node(name, args, ready_later=True, allow_duplicate=ns.allow_duplicate)
    try:
        node.open()
    except ConnectionError as exc:
        if node.stopping:
            return 0
        log.error("%s", exc)
        return 1
    except DuplicateServiceError as exc:
        log.error("refusing to start: %s", exc)
        node.close()
        return 1
    try:
        start(node, ns)
        node.ready()
        node.run()
    except DuplicateServiceError as exc:
        log.error("refusing to start: %s", exc)
        return 1
    except Exception:
        log.exception("%s failed", name)
        return 1
    finally:
        node.close()
    return 0
