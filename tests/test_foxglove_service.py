"""The live Foxglove viewer for real: the service on a Zenoh router, a WebSocket client.

The client speaks the Foxglove WebSocket protocol as the app does. It offers
the subprotocol `foxglove.sdk.v1`, which is what foxglove-sdk 0.30's server
negotiates (it refuses a client that offers only the older
`foxglove.websocket.v1`). It checks the server offers no capability (read-only),
that every topic is advertised as a JSON channel with its JSON Schema beside
the protobuf scene, and decodes the scene updates with foxglove-schemas-protobuf.
"""

from __future__ import annotations

import asyncio
import json
import os
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
import websockets
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

from schemas.codec import json_schema
from schemas.messages import (
    Detection,
    Detections,
    Header,
    Pose,
    SimTruth,
    Track,
    Tracks,
)
from schemas.topics import TOPICS
from telesocial.node import Node
from telesocial.zenoh_config import ZenohArgs

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(90)


def track(tid: int, x: float, y: float, target: bool = False) -> Track:
    return Track(
        id=tid,
        rho=1.0,
        phi=0.0,
        rho_dot=0.0,
        phi_dot=0.0,
        x=x,
        y=y,
        vx=0.0,
        vy=0.0,
        confidence=0.9,
        age=1.0,
        is_target=target,
    )


def start_viewer(router: str) -> tuple[subprocess.Popen[str], int]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.foxglove", "--connect", router, "--robot", "testbot"]
        + ["--port", "0", "--scene-rate", "20", "--clock", "wall"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=ROOT,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("foxglove: ws://"):
            return proc, int(line.split(":")[3].split()[0])
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"the viewer did not start: {proc.stdout.read()}")


async def client(port: int, publish: object) -> dict:
    seen: dict = {"scenes": [], "json": []}
    uri = f"ws://127.0.0.1:{port}"
    async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
        seen["subprotocol"] = ws.subprotocol
        seen["info"] = json.loads(await ws.recv())
        channels: dict[str, dict] = {}
        while len(channels) < len(TOPICS) + 1:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        seen["channels"] = channels
        scene = channels["testbot/viz/scene"]["id"]
        laser = channels["testbot/sensors/laser"]["id"]
        subscribe = [{"id": 1, "channelId": scene}, {"id": 2, "channelId": laser}]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscribe}))
        # A client that tries to publish: the server has no clientPublish, so it goes nowhere.
        bogus = {"id": 9, "topic": "testbot/base/cmd_vel", "encoding": "json", "schemaName": "x"}
        await ws.send(json.dumps({"op": "advertise", "channels": [bogus]}))
        await asyncio.sleep(0.5)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and not (seen["scenes"] and seen["json"]):
            await asyncio.to_thread(publish)  # type: ignore[arg-type]
            try:
                data = await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            if isinstance(data, bytes) and data[0] == 0x01:  # messageData
                sub_id, _log_ns = struct.unpack_from("<IQ", data, 1)
                body = data[13:]
                if sub_id == 1:
                    seen["scenes"].append(SceneUpdate.FromString(body))
                else:
                    seen["json"].append(json.loads(body))
    return seen


def test_foxglove_client_sees_every_channel_and_decodes_the_scene(router: str) -> None:
    proc, port = start_viewer(router)
    args = ZenohArgs(mode="client", connect=[router], robot="testbot", clock="wall")
    try:
        with Node("driver", args, handle_signals=False, announce=False, open_timeout=5) as node:
            forged: list[str] = []
            node.subscribe_raw("testbot/base/cmd_vel", lambda s: forged.append(s.key))

            def publish() -> None:
                stamp = time.time()
                node.publish(
                    "perception/tracks",
                    Tracks(
                        header=Header(stamp=stamp),
                        tracks=[track(3, 1.5, 0.2, True), track(7, 2.0, -1.0)],
                        target_id=3,
                    ),
                )
                scan = [Detection(x=1.5, y=0.2), Detection(x=2.0, y=-1.0)]
                node.publish(
                    "sensors/laser",
                    Detections(header=Header(stamp=stamp), sensor="laser", detections=scan),
                )
                node.publish(
                    "sim/truth",
                    SimTruth(
                        header=Header(stamp=stamp, frame="world"),
                        task="group",
                        robot=Pose(x=1.0, y=1.0, theta=0.0),
                        goal=Pose(x=2.0, y=1.0, theta=0.0),
                    ),
                )

            seen = asyncio.run(client(port, publish))
            assert not forged
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"\nsubprotocol {seen['subprotocol']}; capabilities {seen['info']['capabilities']}")
    print("channels advertised:")
    for topic, c in sorted(seen["channels"].items()):
        print(f"  {topic:32} {c['encoding']:8} {c['schemaEncoding']:10} {c['schemaName']}")
    assert seen["subprotocol"] == "foxglove.sdk.v1"
    assert seen["info"]["capabilities"] == []  # no clientPublish, parameters, services
    for name, spec in TOPICS.items():
        c = seen["channels"][f"testbot/{name}"]
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema")
        assert c["schemaName"] == spec.type.schema_name
        assert json.loads(c["schema"]) == json_schema(spec.type)
    scene_channel = seen["channels"]["testbot/viz/scene"]
    assert (scene_channel["encoding"], scene_channel["schemaName"]) == (
        "protobuf",
        "foxglove.SceneUpdate",
    )
    scene = seen["scenes"][-1]
    entities = {e.id: e for e in scene.entities}
    assert {"robot", "tracks", "detections/laser", "expert/goal"} <= set(entities)
    tracks = entities["tracks"]
    assert [round(c.pose.position.x, 6) for c in tracks.cylinders] == [1.5, 2.0]
    assert [t.text for t in tracks.texts] == ["3 target", "7"]
    assert len(entities["detections/laser"].spheres) == 2
    goal = entities["expert/goal"].arrows[0].pose.position
    assert (round(goal.x, 6), round(goal.y, 6)) == (1.0, 0.0)  # 1 m ahead of the robot
    assert seen["json"][-1]["sensor"] == "laser"
