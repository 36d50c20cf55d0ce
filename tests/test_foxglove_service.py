"""The live Foxglove viewer for real: the launcher's router with access control,
the service logged in as `foxglove` (role monitor), WebSocket clients at its front.

The client speaks the Foxglove WebSocket protocol as the app does. It offers
the subprotocol `foxglove.sdk.v1`, which is what foxglove-sdk 0.30's server
negotiates (it refuses a client that offers only the older
`foxglove.websocket.v1`). It checks the server offers no capability (read-only),
that every topic is advertised as a JSON channel with its JSON Schema beside
the protobuf scene, and decodes the scene updates with foxglove-schemas-protobuf.

The data comes from users of the roles that may put it (`sim`, `perception`),
across the router's access control. The front lets in only what its gate
allows: a browser Origin on the allowlist, the token where one is required, TLS
(`--tls` on loopback takes the path an address off loopback would: a test
cannot bind one); every refusal is a 403 counted in `telesocial top --json`.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
import signal
import ssl
import struct
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
import websockets
import zenoh
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from websockets.exceptions import InvalidStatus

from schemas.codec import encode, json_schema
from schemas.messages import (
    Detection,
    Detections,
    Header,
    Pose,
    SimTruth,
    Track,
    Tracks,
    Twist,
)
from schemas.topics import TOPICS
from services.foxglove import __main__ as service
from services.foxglove.front import UPSTREAM_FAILED, Front
from services.foxglove.gate import (
    REFUSED_ORIGIN,
    REFUSED_TOKEN,
    TOKEN_FILE,
    Gate,
    StartRefused,
    allowed_origins,
    front_settings,
)
from telesocial.node import Node
from tests.access_probe import REPO, RouterProcess, node_as, session
from tests.helpers import wait_for

ROBOT = "foxbot"
SUBPROTOCOL = "foxglove.sdk.v1"
APP = "https://app.foxglove.dev"
pytestmark = pytest.mark.timeout(120)


def clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    return dict(env, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")


class Viewer:
    """`python -m services.foxglove` against the router, until `stop()`."""

    def __init__(self, router: RouterProcess, *flags: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "services.foxglove", "--connect", router.endpoint]
            + ["--robot", ROBOT, "--secrets", str(router.secrets.dir), "--port", "0"]
            + ["--scene-rate", "20", "--clock", "wall", *flags],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=clean_env(),
            cwd=REPO,
        )
        self.inner_port = 0
        self.url = self._wait_for_url()

    def _wait_for_url(self) -> str:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + 40
        lines = []
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            lines.append(line)
            private = re.search(r"the SDK server on 127\.0\.0\.1:(\d+), for the front only", line)
            if private:
                self.inner_port = int(private.group(1))
            found = re.match(r"foxglove: (wss?://127\.0\.0\.1:\d+) ", line)
            if found:
                assert self.inner_port, "".join(lines)
                return found.group(1)
            if not line and self.proc.poll() is not None:
                break
        self.stop()
        raise AssertionError(f"the viewer did not start: {''.join(lines)}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RouterProcess]:
    router = RouterProcess(tmp_path_factory.mktemp("foxglove") / "secrets", ROBOT)
    try:
        yield router
    finally:
        router.stop()


@pytest.fixture(scope="module")
def guarded(router: RouterProcess) -> Iterator[Viewer]:
    """The viewer as it would be off loopback: TLS and a token."""
    viewer = Viewer(router, "--tls", "--token")
    try:
        yield viewer
    finally:
        viewer.stop()


@pytest.fixture
def plain(router: RouterProcess, guarded: Viewer) -> Iterator[Viewer]:
    """The default viewer (loopback, no token), beside the guarded one."""
    viewer = Viewer(router, "--allow-duplicate")
    try:
        yield viewer
    finally:
        viewer.stop()


def trusting(secrets: Path) -> ssl.SSLContext:
    return ssl.create_default_context(cafile=str(secrets / "tls" / "ca.pem"))


def token_of(router: RouterProcess) -> str:
    return (router.secrets.dir / TOKEN_FILE).read_text().strip()


def user_session(router: RouterProcess, user: str) -> zenoh.Session:
    return session(router.endpoint, user, router.secrets.password_of(user))


# -- the gate alone -------------------------------------------------------------


def gate(token: str | None = None, given: list[str] | None = None) -> Gate:
    return Gate(*allowed_origins(given), token=token)


@pytest.mark.parametrize(
    ("origins", "target", "authorization", "peer", "token", "expected"),
    [
        ([APP], "/", None, "127.0.0.1", None, None),
        (["HTTPS://App.Foxglove.Dev/"], "/", None, "127.0.0.1", None, None),
        (["http://localhost:3000"], "/", None, "127.0.0.1", None, None),
        (["http://[::1]:8080"], "/", None, "::1", None, None),
        (["https://evil.example"], "/", None, "127.0.0.1", None, REFUSED_ORIGIN),
        (["http://app.foxglove.dev"], "/", None, "127.0.0.1", None, REFUSED_ORIGIN),
        (["null"], "/", None, "127.0.0.1", None, REFUSED_ORIGIN),
        ([APP, APP], "/", None, "127.0.0.1", None, REFUSED_ORIGIN),  # which one?
        ([], "/", None, "127.0.0.1", None, None),  # the desktop app, on this machine
        ([], "/", None, "10.0.0.7", None, REFUSED_TOKEN),  # the same from elsewhere
        ([], "/?token=s3cret-s3cret-s3cret", None, "10.0.0.7", "s3cret-s3cret-s3cret", None),
        ([APP], "/?token=wrong", None, "10.0.0.7", "s3cret-s3cret-s3cret", REFUSED_TOKEN),
        ([APP], "/", None, "127.0.0.1", "s3cret-s3cret-s3cret", REFUSED_TOKEN),
        ([APP], "/?token=", None, "127.0.0.1", "s3cret-s3cret-s3cret", REFUSED_TOKEN),
        ([], "/", "Bearer s3cret-s3cret-s3cret", "10.0.0.7", "s3cret-s3cret-s3cret", None),
        (
            [],
            "/?token=s3cret-s3cret-s3cret&token=x",
            None,
            "10.0.0.7",
            "s3cret-s3cret-s3cret",
            REFUSED_TOKEN,
        ),
        # A stolen token does not let a foreign page in: browsers send its Origin.
        (
            ["https://evil.example"],
            "/?token=s3cret-s3cret-s3cret",
            None,
            "10.0.0.7",
            "s3cret-s3cret-s3cret",
            REFUSED_ORIGIN,
        ),
    ],
)
def test_the_gate_decides_by_origin_token_and_peer(
    origins: list[str],
    target: str,
    authorization: str | None,
    peer: str,
    token: str | None,
    expected: str | None,
) -> None:
    assert gate(token).refusal(origins, target, authorization, peer) == expected


def test_given_origins_replace_the_default() -> None:
    mine = gate(given=["https://viz.lab.example:8443"])
    assert mine.refusal(["https://viz.lab.example:8443"], "/", None, "127.0.0.1") is None
    for other in (APP, "http://localhost:3000", "https://viz.lab.example"):
        assert mine.refusal([other], "/", None, "127.0.0.1") == REFUSED_ORIGIN


def flags(**given: object) -> SimpleNamespace:
    defaults: dict[str, object] = {
        "host": "127.0.0.1",
        "port": 8765,
        "allow_origin": None,
        "token": False,
        "token_file": None,
        "tls": False,
        "tls_cert": None,
        "tls_key": None,
        "secrets": Path("none"),
    }
    return SimpleNamespace(**{**defaults, **given})


def test_bad_settings_are_one_clear_refusal(tmp_path: Path) -> None:
    short = tmp_path / "short.token"
    short.write_text("abc\n")
    short.chmod(0o600)
    shared = tmp_path / "shared.token"
    shared.write_text("a-long-enough-token-but-shared\n")
    shared.chmod(0o644)
    link = tmp_path / "link.token"
    link.symlink_to(shared)
    cases = {
        "bad origin": (flags(allow_origin=["app.foxglove.dev"]), "scheme://host"),
        "origin with a path": (flags(allow_origin=["https://a.example/x"]), "no path"),
        "short token": (flags(token_file=short), "16 characters"),
        "no token file": (flags(token_file=tmp_path / "absent"), "cannot read"),
        "a token others read": (flags(token_file=shared), "chmod 600"),
        "a linked token": (flags(token_file=link), "not a plain file"),
        "--token, no secrets": (flags(token=True), "give --secrets DIR or --token-file"),
        "--tls, no secrets": (flags(tls=True), "--tls needs the secrets directory"),
        "half a certificate": (flags(tls_cert=tmp_path / "c.pem"), "go together"),
        "off loopback, open": (flags(host="0.0.0.0"), "without TLS (--tls) and a token"),
        "off loopback, TLS only": (flags(host="10.1.2.3", tls=True), "without a token"),
        "off loopback, token only": (flags(host="::", token=True), "without TLS (--tls)"),
    }
    for name, (ns, message) in cases.items():
        with pytest.raises(StartRefused, match=re.escape(message)):
            front_settings(ns)  # type: ignore[arg-type]
        print(f"{name}: refused")


def test_the_token_is_made_once_private_and_url_safe(tmp_path: Path) -> None:
    first = front_settings(flags(token=True, secrets=tmp_path))  # type: ignore[arg-type]
    path = tmp_path / TOKEN_FILE
    assert path.stat().st_mode & 0o777 == 0o600
    assert first.gate.token and re.fullmatch(r"[A-Za-z0-9_-]{16,}", first.gate.token)
    again = front_settings(flags(token=True, secrets=tmp_path))  # type: ignore[arg-type]
    assert again.gate.token == first.gate.token


def test_off_loopback_without_tls_and_a_token_does_not_start() -> None:
    # No router at that endpoint: the refusal comes before any Zenoh session.
    for extra in ([], ["--token-file", "/dev/null"], ["--tls", "--secrets", "none"]):
        done = subprocess.run(
            [sys.executable, "-m", "services.foxglove", "--host", "0.0.0.0"]
            + ["--connect", "tcp/127.0.0.1:9", *extra],
            env=clean_env(),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert done.returncode == 2, done
        assert done.stdout == ""
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("foxglove: refusing to listen on 0.0.0.0")


def test_main_refuses_before_connecting(capsys: pytest.CaptureFixture[str]) -> None:
    assert service.main(["--host", "192.0.2.1", "--connect", "tcp/127.0.0.1:9"]) == 2
    assert "ssh -L 8765:localhost:8765" in capsys.readouterr().err


# -- the service, on the router with access control ------------------------------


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


def as_user(router: RouterProcess, user: str) -> Node:
    return node_as(router, user)


def publisher(sim: Node, perception: Node) -> Callable[[], None]:
    def publish() -> None:
        stamp = time.time()
        tracks = [track(3, 1.5, 0.2, True), track(7, 2.0, -1.0)]
        perception.publish(
            "perception/tracks", Tracks(header=Header(stamp=stamp), tracks=tracks, target_id=3)
        )
        scan = [Detection(x=1.5, y=0.2), Detection(x=2.0, y=-1.0)]
        sim.publish(
            "sensors/laser", Detections(header=Header(stamp=stamp), sensor="laser", detections=scan)
        )
        sim.publish(
            "sim/truth",
            SimTruth(
                header=Header(stamp=stamp, frame="world"),
                task="group",
                robot=Pose(x=1.0, y=1.0, theta=0.0),
                goal=Pose(x=2.0, y=1.0, theta=0.0),
            ),
        )

    return publish


async def watch(url: str, publish: Callable[[], None], **connect: object) -> dict:
    seen: dict = {"scenes": [], "json": []}
    async with websockets.connect(
        url, subprotocols=[SUBPROTOCOL], open_timeout=20, **connect
    ) as ws:  # type: ignore[arg-type]
        seen["subprotocol"] = ws.subprotocol
        seen["info"] = json.loads(await asyncio.wait_for(ws.recv(), 10))
        channels: dict[str, dict] = {}
        while len(channels) < len(TOPICS) + 1:
            message = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if message["op"] == "advertise":
                channels.update({c["topic"]: c for c in message["channels"]})
        seen["channels"] = channels
        scene = channels[f"{ROBOT}/viz/scene"]["id"]
        laser = channels[f"{ROBOT}/sensors/laser"]["id"]
        subscribe = [{"id": 1, "channelId": scene}, {"id": 2, "channelId": laser}]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscribe}))
        await forge_a_command(ws)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (seen["scenes"] and seen["json"]):
            await asyncio.to_thread(publish)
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


async def forge_a_command(ws: websockets.ClientConnection) -> None:
    """A client that tries to drive: advertise `base/cmd_vel` and send a Twist on it.

    The server has no clientPublish, and its user may put nothing: it goes nowhere.
    """
    bogus = {
        "id": 9,
        "topic": f"{ROBOT}/base/cmd_vel",
        "encoding": "json",
        "schemaName": "telesocial.Twist",
    }
    await ws.send(json.dumps({"op": "advertise", "channels": [bogus]}))
    body = json.dumps({"header": {"stamp": time.time()}, "v": 0.5, "omega": 0.0, "source": "x"})
    await ws.send(b"\x01" + struct.pack("<I", 9) + body.encode())  # clientMessageData
    await asyncio.sleep(0.5)


def test_a_client_with_the_token_sees_the_robot_over_tls_under_the_acl(
    router: RouterProcess, guarded: Viewer
) -> None:
    assert guarded.url.startswith("wss://")
    url = f"{guarded.url}/?token={token_of(router)}"
    operator = user_session(router, "operator")
    commands: list[str] = []
    operator.declare_subscriber(f"{ROBOT}/base/cmd_vel", lambda s: commands.append(str(s.key_expr)))
    try:
        with as_user(router, "sim") as sim, as_user(router, "perception") as perception:
            seen = asyncio.run(
                watch(url, publisher(sim, perception), origin=APP, ssl=trusting(router.secrets.dir))
            )
        # The viewer's own user cannot drive either, whatever its process would try...
        monitor = user_session(router, "foxglove")
        try:
            monitor.put(
                f"{ROBOT}/base/cmd_vel",
                encode(Twist(header=Header(stamp=1.0), v=0.5, omega=0.0, source="safety")),
            )
            time.sleep(1.0)
            assert commands == []  # ...neither the forged client command nor this came
        finally:
            monitor.close()
        # The subscriber does hear a put by the role that may: the silence above is the ACL's.
        driver = user_session(router, "safety")
        try:
            driver.put(
                f"{ROBOT}/base/cmd_vel",
                encode(Twist(header=Header(stamp=2.0), v=0.0, omega=0.0, source="safety")),
            )
            assert wait_for(lambda: commands == [f"{ROBOT}/base/cmd_vel"], timeout=10)
        finally:
            driver.close()
    finally:
        operator.close()
    check_the_protocol(seen)


def check_the_protocol(seen: dict) -> None:
    print(f"\nsubprotocol {seen['subprotocol']}; capabilities {seen['info']['capabilities']}")
    print("channels advertised:")
    for topic, c in sorted(seen["channels"].items()):
        print(f"  {topic:32} {c['encoding']:8} {c['schemaEncoding']:10} {c['schemaName']}")
    assert seen["subprotocol"] == SUBPROTOCOL
    assert seen["info"]["capabilities"] == []  # no clientPublish, parameters, services
    for name, spec in TOPICS.items():
        c = seen["channels"][f"{ROBOT}/{name}"]
        assert (c["encoding"], c["schemaEncoding"]) == ("json", "jsonschema")
        assert c["schemaName"] == spec.type.schema_name
        assert json.loads(c["schema"]) == json_schema(spec.type)
    scene_channel = seen["channels"][f"{ROBOT}/viz/scene"]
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


async def opening(url: str, **connect: object) -> int | str:
    """The upgrade's outcome: the HTTP status of a refusal, else the server's first op."""
    try:
        options = {"subprotocols": [SUBPROTOCOL], "open_timeout": 20, **connect}
        async with websockets.connect(url, **options) as ws:  # type: ignore[arg-type]
            return str(json.loads(await asyncio.wait_for(ws.recv(), 10))["op"])
    except InvalidStatus as exc:
        return exc.response.status_code


def test_the_token_and_the_origin_are_checked_and_refusals_counted(
    router: RouterProcess, guarded: Viewer
) -> None:
    tls = trusting(router.secrets.dir)
    token = token_of(router)
    outcomes = {
        "no token": asyncio.run(opening(f"{guarded.url}/", origin=APP, ssl=tls)),
        "a wrong token": asyncio.run(opening(f"{guarded.url}/?token=x{token}", ssl=tls)),
        "a foreign origin": asyncio.run(
            opening(f"{guarded.url}/?token={token}", origin="https://evil.example", ssl=tls)
        ),
        "the token": asyncio.run(opening(f"{guarded.url}/?token={token}", origin=APP, ssl=tls)),
        "the token as a bearer": asyncio.run(
            opening(
                f"{guarded.url}/",
                ssl=tls,
                additional_headers={"Authorization": f"Bearer {token}"},
            )
        ),
    }
    print(outcomes)
    assert outcomes == {
        "no token": 403,
        "a wrong token": 403,
        "a foreign origin": 403,
        "the token": "serverInfo",
        "the token as a bearer": "serverInfo",
    }
    # Plain ws:// to the TLS front gets no Foxglove server.
    with pytest.raises((OSError, websockets.exceptions.InvalidMessage, TimeoutError)):
        asyncio.run(opening(guarded.url.replace("wss://", "ws://") + f"/?token={token}"))
    counters = top_counters(router, guarded.proc.pid)
    assert counters.get(REFUSED_TOKEN, 0) >= 2 and counters.get(REFUSED_ORIGIN, 0) >= 1, counters


def top_counters(router: RouterProcess, pid: int) -> dict[str, int]:
    """The viewer's counters as `telesocial top --json` shows them (as the operator)."""
    done = subprocess.run(
        [sys.executable, "-m", "telesocial.cli", "top", "--once", "3", "--json"]
        + ["--connect", router.endpoint, "--robot", ROBOT, "--secrets", str(router.secrets.dir)],
        env=clean_env(),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    foxglove = json.loads(done.stdout)["services"]["foxglove"]
    mine = [i for i in foxglove["by_instance"].values() if i["pid"] == pid]
    assert mine, foxglove
    return mine[0]["counters"]


def test_the_default_viewer_lets_in_loopback_and_the_app_only(plain: Viewer) -> None:
    assert plain.url.startswith("ws://")
    outcomes = {
        origin: asyncio.run(opening(f"{plain.url}/", **({"origin": origin} if origin else {})))
        for origin in (None, APP, "http://localhost:3000", "https://evil.example", "null")
    }
    print(outcomes)
    assert outcomes == {
        None: "serverInfo",  # the desktop app or a script on this machine
        APP: "serverInfo",
        "http://localhost:3000": "serverInfo",
        "https://evil.example": 403,  # any web page the robot's browser opens
        "null": 403,
    }
    # A malformed subprotocol header: 400, and the front goes on serving.
    bad = asyncio.run(
        opening(f"{plain.url}/", additional_headers={"Sec-WebSocket-Protocol": "a b"})
    )
    assert bad == 400
    # A client of the older protocol only gets the SDK's own refusal, passed on.
    old = asyncio.run(opening(f"{plain.url}/", subprotocols=["foxglove.websocket.v1"]))
    assert isinstance(old, int) and old >= 400, old


def test_the_sdk_server_behind_the_front_takes_no_one_else(plain: Viewer) -> None:
    """A page that finds the private port gets no further: it is TLS with a certificate
    no browser trusts, and plain ws:// gets no WebSocket."""
    inner = f"127.0.0.1:{plain.inner_port}"
    assert asyncio.run(opening(f"ws://{plain.url.split('//')[1]}/")) == "serverInfo"
    with pytest.raises(ssl.SSLCertVerificationError):
        asyncio.run(opening(f"wss://{inner}/", ssl=ssl.create_default_context()))
    with pytest.raises((OSError, websockets.exceptions.InvalidMessage, TimeoutError)):
        asyncio.run(opening(f"ws://{inner}/", open_timeout=5))


def test_a_front_that_cannot_bind_says_so_and_stops_cleanly() -> None:
    counted: list[str] = []
    taken = Front(gate(), upstream_port=9, count=counted.append)
    port = taken.start("127.0.0.1", 0)
    second = Front(gate(), upstream_port=9, count=counted.append)
    try:
        with pytest.raises(OSError):
            second.start("127.0.0.1", port)
        second.stop()  # after a failed start: nothing to stop, no error
        # The upstream is down: a client let in by the gate gets 502, counted.
        assert asyncio.run(opening(f"ws://127.0.0.1:{port}/", open_timeout=10)) == 502
        assert counted == [UPSTREAM_FAILED]
    finally:
        taken.stop()
        taken.stop()
