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
put nothing. It listens on loopback by default: the protocol has no
authentication of its own, so reach it from another machine over an SSH
tunnel (`ssh -L 8765:localhost:8765 robot`) rather than opening it (`--host`).
Messages that do not decode as their topic's type are dropped, never
forwarded, and counted (`telesocial top --json`: the node's counters,
"rejected_<topic>"); nothing is decoded for a channel no client subscribes to,
unless the scene draws it.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time

import foxglove

from schemas.codec import decode, json_schema_bytes
from schemas.errors import SchemaError
from schemas.topics import TOPICS, relative
from telesocial.endpoints import RawSample
from telesocial.node import Node
from telesocial.scene import INPUTS, SCENE_TOPIC, SCHEMA_NAME, SceneBuilder, schema_data
from telesocial.service import service_main

log = logging.getLogger(__name__)
PORT_ENV = "TELESOCIAL_FOXGLOVE_PORT"


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="listen address (loopback)")
    parser.add_argument(
        "--port",
        type=int,
        default=int(os.environ.get(PORT_ENV, "8765")),
        help=f"WebSocket port (default ${PORT_ENV} or 8765; 0: any free one)",
    )
    parser.add_argument("--scene-rate", type=float, default=10.0, help="scene updates/s at most")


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


def start(node: Node, ns: argparse.Namespace) -> None:
    if not 0 < ns.scene_rate <= 100:
        raise ValueError(f"--scene-rate must be in (0, 100], not {ns.scene_rate}")
    bridge = FoxgloveBridge(node)
    # No capabilities: Foxglove clients can look, never publish, set or call anything.
    server = foxglove.start_server(
        name=f"telesocial {node.robot}", host=ns.host, port=ns.port, capabilities=[]
    )
    print(f"foxglove: ws://{ns.host}:{server.port} (robot {node.robot})", flush=True)
    node.subscribe_raw(node.key("**"), bridge.on_sample)
    node.every(1.0 / ns.scene_rate, bridge.publish_scene, name="scene")
    node.ready()
    try:
        node.run()
    finally:
        server.stop()
        bridge.close()


if __name__ == "__main__":
    sys.exit(service_main("foxglove", start, description=__doc__ or "", add_args=add_args))
