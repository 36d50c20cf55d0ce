"""`python -m services.recorder`: record everything under the robot prefix to MCAP.

Samples go from Zenoh's callback into the subscription's inbox (large, drops
the oldest when full and counts it: the DROP column of `telesocial top`), from
its worker into the recorder's bounded write queue, and from there to disk on
the recorder's own thread: nothing on the control path ever waits for a disk.
Control: the `recorder/control` queryable ({"op": "start"|"stop"|"split"|
"status", "name": ...}) and `telesocial record`.
"""

from __future__ import annotations

import argparse
import logging
import socket
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from services.recorder.recording import Recorder, RecorderConfig
from telesocial.node import Node
from telesocial.service import service_main

log = logging.getLogger(__name__)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dir", type=Path, default=Path("recordings"), help="output folder")
    parser.add_argument("--name", default=None, help="first recording's name (default: time)")
    parser.add_argument(
        "--keys", nargs="+", default=["**"], help="key expressions under the robot prefix"
    )
    parser.add_argument("--rotate-size", type=float, default=256.0, help="MiB per part, 0: never")
    parser.add_argument("--rotate-seconds", type=float, default=3600.0, help="0: never")
    parser.add_argument("--flush-seconds", type=float, default=0.5, help="at most 1")
    parser.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    parser.add_argument("--fsync", action="store_true", help="fsync every flush")
    parser.add_argument("--capacity", type=int, default=65536, help="subscription inbox size")
    parser.add_argument("--compose", type=Path, default=Path("compose.yaml"))
    parser.add_argument("--no-autostart", action="store_true", help="wait for `record start`")


def compose_services(path: Path) -> str:
    """The service names of the compose file, for the metadata ("" if unreadable)."""
    try:
        import yaml

        data = yaml.safe_load(path.read_text()) or {}
        return ",".join(sorted(data.get("services", {})))
    except (OSError, ValueError, AttributeError) as exc:
        log.debug("compose services from %s: %s", path, exc)
        return ""


def _version() -> str:
    try:
        return version("telesocial")
    except PackageNotFoundError:
        return "0"


def start(node: Node, ns: argparse.Namespace) -> None:
    config = RecorderConfig(
        directory=ns.dir,
        robot=node.robot,
        rotate_bytes=int(ns.rotate_size * 1024 * 1024),
        rotate_seconds=ns.rotate_seconds,
        flush_seconds=ns.flush_seconds,
        compression=ns.compression,
        fsync=ns.fsync,
    )
    metadata = {
        "robot": node.robot,
        "compose_services": compose_services(ns.compose),
        "version": _version(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "host": socket.gethostname(),
        "keys": " ".join(ns.keys),
    }
    # Log times are when samples arrived (wall); its own messages carry the stack's stamps.
    recorder = Recorder(config, metadata, stamps=node.clock.now)
    subs = [
        node.subscribe_raw(
            node.key(k), lambda s: recorder.offer(s, timeout=None), capacity=ns.capacity
        )
        for k in ns.keys
    ]
    seen = {"dropped": 0}

    def drops() -> None:
        # Inbox drops: the subscription counts them (top shows them); the file gets them too.
        total = sum(sub.stats()["dropped"] for sub in subs)
        if total > seen["dropped"]:
            node.count("dropped", total - seen["dropped"])
            seen["dropped"] = total
        recorder.note_inbox_drops(total)

    node.every(0.25, drops, name="drop-watch")
    node.queryable("recorder/control", recorder.control)
    if not ns.no_autostart:
        recorder.start(ns.name)
    node.ready()  # recording: a simulator waiting for the stack may start its clock
    try:
        node.run()
    finally:
        # Before the node closes: write what is queued, end the file with its summary.
        recorder.close()


if __name__ == "__main__":
    sys.exit(service_main("recorder", start, description=__doc__ or "", add_args=add_args))
