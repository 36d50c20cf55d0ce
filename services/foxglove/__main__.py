"""`python -m services.foxglove`: the robot live in the Foxglove app, over WebSocket.

A foxglove-sdk WebSocket server (open Foxglove, "Open connection",
ws://HOST:8765) with:

- every topic of the table as a JSON channel named by its Zenoh key
  (`robot/sensors/laser`, as in a recording), its JSON Schema as the schema,
  advertised from the start so a layout can be set up before data flows;
- `robot/viz/scene`, a top-down `foxglove.SceneUpdate` (protobuf) of the robot,
  its tracks, the target, the detections and, with a simulator, the expert's goal
  (telesocial/scene.py), at most `--scene-rate` Hz, for the 3D panel.

Read-only: the server offers no capability (no client publish, parameters or
services), and the service logs in as `foxglove`, role `monitor`, which may
put nothing. The protocol has no authentication of its own, and the SDK no
hook on the upgrade request, so the SDK server listens on a private loopback
port behind a front (front.py) that checks each request (gate.py): a browser
Origin on the allowlist (`--allow-origin`; default the Foxglove app and
loopback origins), the token where one is required (`--token`,
`--token-file`), TLS (`--tls`). Refusals get HTTP 403 and are counted
("refused_origin", "refused_token"). It listens on loopback by default; off
loopback (`--host`) it refuses to start (exit 2) without TLS and a token. From
another machine, an SSH tunnel (`ssh -L 8765:localhost:8765 robot`) needs neither.
Messages that do not decode as their topic's type are dropped, never
forwarded, and counted (`telesocial top --json`: the node's counters,
"rejected_<topic>"); nothing is decoded for a channel no client subscribes to,
unless the scene draws it.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import sys
import time

import foxglove

from schemas.codec import decode, json_schema_bytes
from schemas.errors import SchemaError
from schemas.topics import TOPICS, relative
from services.foxglove.front import Front
from services.foxglove.gate import FrontSettings, StartRefused, add_front_args, front_settings
from services.foxglove.inner import HOST, private_tls
from telesocial.endpoints import RawSample
from telesocial.node import Node
from telesocial.scene import INPUTS, SCENE_TOPIC, SCHEMA_NAME, SceneBuilder, schema_data
from telesocial.service import service_main
from telesocial.zenoh_config import add_zenoh_args

log = logging.getLogger(__name__)
PORT_ENV = "TELESOCIAL_FOXGLOVE_PORT"


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="listen address (default loopback; off loopback only with TLS and a token)",
    )
    parser.add_argument(
        "--port",
        type=int,
        default=int(os.environ.get(PORT_ENV, "8765")),
        help=f"WebSocket port (default ${PORT_ENV} or 8765; 0: any free one)",
    )
    parser.add_argument("--scene-rate", type=float, default=10.0, help="scene updates/s at most")
    add_front_args(parser)


class FoxgloveBridge:
    """Zenoh samples in, Foxglove channels out; one instance per server."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.channels: dict[str, foxglove.Channel] = {}
        for name, spec in TOPICS.items():
            schema = foxglove.Schema(
                name=spec.type.schema_name,
                encoding="jsonschema",
                data=json_schema_bytes(spec.type),
            )
            self.channels[name] = foxglove.Channel(
                node.key(name), schema=schema, message_encoding="json"
            )
        self.scene_channel = foxglove.Channel(
            node.key(SCENE_TOPIC),
            schema=foxglove.Schema(name=SCHEMA_NAME, encoding="protobuf", data=schema_data()),
            message_encoding="protobuf",
        )
        self.scene = SceneBuilder()
        self._scene_changed = False
        self._last_stamp = 0.0

    def on_sample(self, raw: RawSample) -> None:
        name = relative(self.node.robot, raw.key)
        channel = self.channels.get(name or "")
        if name is None or channel is None:
            self.node.count("foreign_keys")  # e.g. node stats, a recorder's own channels
            return
        wanted = channel.has_sinks()
        if not wanted and name not in INPUTS:
            return  # nobody looks and the scene does not need it: not even decoded
        try:
            message = decode(raw.payload, TOPICS[name].type)
        except SchemaError as exc:
            self.node.count(f"rejected_{name.replace('/', '_')}")
            log.debug("foxglove: dropped a bad %s: %s", name, exc)
            return
        log_ns = time.time_ns()
        if wanted:
            channel.log(raw.payload, log_time=log_ns)
        if self.scene.update(name, message):
            self._scene_changed = True
            self._last_stamp = max(self._last_stamp, message.header.stamp)

    def publish_scene(self) -> None:
        """The scene, if anything in it changed and a client shows it."""
        if not self._scene_changed or not self.scene_channel.has_sinks():
            return
        self._scene_changed = False
        self.scene_channel.log(self.scene.encode(self._last_stamp), log_time=time.time_ns())

    def close(self) -> None:
        for channel in [*self.channels.values(), self.scene_channel]:
            channel.close()


def start(node: Node, ns: argparse.Namespace, settings: FrontSettings) -> None:
    if not 0 < ns.scene_rate <= 100:
        raise ValueError(f"--scene-rate must be in (0, 100], not {ns.scene_rate}")
    bridge = FoxgloveBridge(node)
    # No capabilities: Foxglove clients can look, never publish, set or call anything.
    # Loopback, any port, a certificate only the front trusts: only the front gets in.
    inner = private_tls()
    server = foxglove.start_server(
        name=f"telesocial {node.robot}",
        host=HOST,
        port=0,
        capabilities=[],
        tls_cert=inner.cert_pem,
        tls_key=inner.key_pem,
    )
    front = Front(settings.gate, server.port, node.count, settings.ssl, inner.client_context())
    log.info("foxglove: the SDK server on %s:%d, for the front only", HOST, server.port)
    try:
        port = front.start(ns.host, ns.port)
        print(
            f"foxglove: {settings.scheme}://{shown(ns.host)}:{port} ({describe(settings)}; "
            f"robot {node.robot})",
            flush=True,
        )
        node.subscribe_raw(node.key("**"), bridge.on_sample)
        node.every(1.0 / ns.scene_rate, bridge.publish_scene, name="scene")
        node.ready()
        node.run()
    finally:
        front.stop()
        server.stop()
        bridge.close()


def shown(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def describe(settings: FrontSettings) -> str:
    gate = settings.gate
    origins = sorted(gate.origins) + (["loopback"] if gate.loopback_origins else [])
    token = "token required" if gate.token else "no token"
    return f"{token}; origins {', '.join(origins)}"


def main(argv: list[str] | None = None) -> int:
    """The front's settings first, so a refusal costs no Zenoh session; then the service."""
    early = argparse.ArgumentParser(prog="python -m services.foxglove", add_help=False)
    add_zenoh_args(early)
    add_args(early)
    ns, _ = early.parse_known_args(argv)  # service_main parses the same flags again, fully
    try:
        settings = front_settings(ns)
    except StartRefused as exc:
        print(f"foxglove: {exc}", file=sys.stderr, flush=True)
        return 2
    return service_main(
        "foxglove",
        functools.partial(start, settings=settings),
        description=__doc__ or "",
        add_args=add_args,
        argv=argv,
    )


if __name__ == "__main__":
    sys.exit(main())
