"""The ROS 2 bridge's wire format, checked against rosbags and the documented hashes, and
both directions over the launcher's router (authenticated, access control on), with a raw
session playing the ROS 2 side as the robot side's user.

The hashes are RIHS01 of the Jazzy (and Humble: identical for these types)
definitions, as rosbags computes them, and as ROS 2 itself reports them:
`ros2 topic info --verbose` prints RIHS01_9c45bf16... for geometry_msgs/msg/Twist
and RIHS01_64c19139... for sensor_msgs/msg/LaserScan (public outputs of real
ROS 2 installs), and rmw_zenoh-compatible client libraries list
RIHS01_3cc97dc7... for nav_msgs/msg/Odometry. No ROS 2 runs here: what a real
rmw_zenoh node would do with these samples is not checked.
"""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
import zenoh.ext

from schemas.messages import Detections, Header, Odometry, Twist
from services.ros2.convert import LASER_SCAN, ODOMETRY, TWIST, ros_twist
from services.ros2.legs import people
from services.ros2.wire import Attachment, RosNode, RosTopic, WireError, from_cdr, to_cdr, typestore
from tests.access_probe import RouterProcess, node_as, session
from tests.helpers import wait_for

ROOT = Path(__file__).resolve().parents[1]
ROBOT = "rosbot"
pytestmark = pytest.mark.timeout(90)
HASHES = {
    TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    LASER_SCAN: "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    ODOMETRY: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
}
KEYS = {
    TWIST: f"0/cmd_vel/geometry_msgs::msg::dds_::Twist_/{HASHES[TWIST]}",
    LASER_SCAN: f"0/scan/sensor_msgs::msg::dds_::LaserScan_/{HASHES[LASER_SCAN]}",
    ODOMETRY: f"0/odom/nav_msgs::msg::dds_::Odometry_/{HASHES[ODOMETRY]}",
}


def test_keys_hashes_and_tokens() -> None:
    for ros_type, name in ((TWIST, "/cmd_vel"), (LASER_SCAN, "/scan"), (ODOMETRY, "/odom")):
        topic = RosTopic(name, ros_type)
        assert topic.type_hash == HASHES[ros_type]
        assert topic.data_key(0) == KEYS[ros_type]
    from rosbags.typesys import Stores, get_typestore

    humble = get_typestore(Stores.ROS2_HUMBLE)
    assert all(humble.hash_rihs01(t) == h for t, h in HASHES.items())
    node = RosNode(0, "abc123", "telesocial_bridge")
    assert node.node_token() == "@ros2_lv/0/abc123/0/0/NN/%/%/telesocial_bridge"
    token = node.entity_token(1, "MP", RosTopic("/cmd_vel", TWIST))
    assert token == (
        "@ros2_lv/0/abc123/0/1/MP/%/%/telesocial_bridge/%cmd_vel/"
        f"geometry_msgs::msg::dds_::Twist_/{HASHES[TWIST]}/::,10:,:,:,,"
    )
    with pytest.raises(WireError, match="absolute"):
        RosTopic("cmd_vel", TWIST)


def test_twist_cdr_bytes_and_the_attachment() -> None:
    command = Twist(header=Header(stamp=1.0), v=0.5, omega=-0.25, source="safety")
    data = to_cdr(ros_twist(command), TWIST)
    # Encapsulation header (CDR little-endian), then linear xyz and angular xyz as float64.
    assert data == bytes([0, 1, 0, 0]) + struct.pack("<6d", 0.5, 0, 0, 0, 0, -0.25)
    store = typestore()
    vector = store.types["geometry_msgs/msg/Vector3"]
    same = store.types[TWIST](linear=vector(x=0.5, y=0.0, z=0.0), angular=vector(x=0, y=0, z=-0.25))
    assert data == bytes(store.serialize_cdr(same, TWIST))
    gid = bytes(range(16))
    attachment = Attachment(7, 1_700_000_000_123_456_789, gid).encode()
    # zenoh-ext's own serialiser, as rmw_zenoh's C++ uses it: int64, int64, 16-byte sequence.
    reference = zenoh.ext.z_serialize(
        (zenoh.ext.Int64(7), zenoh.ext.Int64(1_700_000_000_123_456_789), gid)
    ).to_bytes()
    assert attachment == reference and len(attachment) == 33
    assert Attachment.decode(attachment) == Attachment(7, 1_700_000_000_123_456_789, gid)
    with pytest.raises(WireError, match="33 bytes"):
        Attachment.decode(attachment[:-1])
    with pytest.raises(WireError, match="bad"):
        from_cdr(b"\x00\x01\x00\x00\x01", LASER_SCAN)


def scan(people_at: list[tuple[float, float]]) -> object:
    """A 360-degree 0.5-degree scan of a wall at 6 m with two legs per person."""
    store = typestore()
    n = 720
    increment = 2 * math.pi / n
    ranges = [6.0] * n
    for px, py in people_at:
        b = math.atan2(py, px)
        for side in (0.12, -0.12):  # legs 0.24 m apart across the line of sight, 0.12 m wide
            lx, ly = px - side * math.sin(b), py + side * math.cos(b)
            r, bearing = math.hypot(lx, ly), math.atan2(ly, lx)
            half = math.atan2(0.06, r)
            for i in range(n):
                a = -math.pi + i * increment
                if abs(math.remainder(a - bearing, 2 * math.pi)) <= half:
                    ranges[i] = min(ranges[i], r - 0.05)
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=100, nanosec=500_000_000),
        frame_id="laser",
    )
    return store.types[LASER_SCAN](
        header=header,
        angle_min=-math.pi,
        angle_max=math.pi - increment,
        angle_increment=increment,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=10.0,
        ranges=np.array(ranges, dtype=np.float32),
        intensities=np.array([], dtype=np.float32),
    )


def test_the_leg_detector_finds_people_between_their_legs() -> None:
    found = people(scan([(2.0, 0.0), (0.0, -3.0)]))
    assert len(found) == 2
    # The legs' near surfaces are 5 cm in front of their centres: people found within 10 cm.
    for person in ((2.0, 0.0), (0.0, -3.0)):
        assert min(math.dist((d.x, d.y), person) for d in found) < 0.1, found
    assert all(d.confidence == 0.9 for d in found)
    assert people(scan([])) == []  # a wall is no one


def start_bridge(router: str, secrets: Path) -> subprocess.Popen[str]:
    """The bridge, logged in as its own user (`ros2`) from the router's secrets."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("TELESOCIAL_")}
    env.update(PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "services.ros2", "--connect", router, "--robot", ROBOT]
        + ["--domain", "0", "--clock", "wall", "--log-level", "WARNING"]
        + ["--secrets", str(secrets)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=ROOT,
    )


@pytest.fixture
def acl_router(tmp_path: Path) -> Iterator[RouterProcess]:
    """The launcher's router: authenticated, access control on, deny by default."""
    router = RouterProcess(tmp_path / "secrets", ROBOT)
    try:
        yield router
    finally:
        router.stop()


def test_both_directions_under_the_router_s_access_control(acl_router: RouterProcess) -> None:
    """The bridge as user `ros2`, the ROS side as a ROS base driver would log in (the
    robot side, user `sim`), the limiter's commands from user `safety`, a monitor
    reading: everything the bridge does passes the real ACL. And issue 35's first case:
    a ROS Twist put on `/cmd_vel` by anyone but the bridge (the replay tool, a monitor,
    the operator, the robot side itself) never reaches the ROS base, nor a LaserScan
    put by anyone but the robot side the stack."""
    router = acl_router
    proc = start_bridge(router.endpoint, router.secrets.dir)
    ros = session(router.endpoint, "sim", router.secrets.password_of("sim"))
    got: list[tuple[bytes, bytes | None]] = []
    try:
        sub = ros.declare_subscriber(
            KEYS[TWIST],
            lambda s: got.append(
                (s.payload.to_bytes(), None if s.attachment is None else s.attachment.to_bytes())
            ),
        )
        with node_as(router, "safety") as node, node_as(router, "monitor") as reader:
            seen: dict[str, object] = {}
            reader.subscribe("sensors/laser", lambda m: seen.setdefault("laser", m))
            reader.subscribe("base/odom", lambda m: seen.setdefault("odom", m))

            def tokens() -> set[str]:
                replies = ros.liveliness().get("@ros2_lv/0/**", timeout=0.5)
                return {str(r.ok.key_expr) for r in replies if r.ok is not None}

            assert wait_for(lambda: len(tokens()) == 4, 30, 0.2), proc
            kinds = sorted(t.split("/")[5] for t in tokens())
            assert kinds == ["MP", "MS", "MS", "NN"], tokens()
            # Stack -> ROS: base/cmd_vel as a Twist, CDR with rmw_zenoh's attachment.
            for _ in range(50):
                node.publish(
                    "base/cmd_vel",
                    Twist(header=Header(stamp=1.0), v=0.3, omega=0.1, source="safety"),
                )
                if wait_for(lambda: len(got) >= 2, 0.1):
                    break
            data, attachment = got[-1]
            assert data == bytes([0, 1, 0, 0]) + struct.pack("<6d", 0.3, 0, 0, 0, 0, 0.1)
            assert attachment is not None
            first, last = Attachment.decode(got[0][1] or b""), Attachment.decode(attachment)
            assert last.sequence_number > first.sequence_number >= 1 and last.gid == first.gid
            assert abs(last.source_timestamp / 1e9 - time.time()) < 5
            # Forged ROS commands (1.5 m/s) from every other user: none reaches the base.
            forged = to_cdr(ros_twist(Twist(header=Header(), v=1.5, omega=0.0, source="x")), TWIST)
            others = ("replay", "monitor", "operator", "visitor", "perception", "policy")
            sessions = [session(router.endpoint, u, router.secrets.password_of(u)) for u in others]
            try:
                time.sleep(0.5)
                before = len(got)
                for _ in range(40):
                    for s in sessions:
                        s.put(KEYS[TWIST], forged)
                time.sleep(1.0)
                reached = [d for d, _a in got[before:] if d == forged]
                print(
                    f"\nforged ROS Twists from {len(others)} users: {len(reached)} of 240 reached"
                )
                assert reached == [], len(reached)
                # A LaserScan from anyone but the robot side does not become sensors/laser.
                seen.clear()
                for _ in range(10):
                    sessions[0].put(KEYS[LASER_SCAN], to_cdr(scan([(2.0, 0.0)]), LASER_SCAN))
                time.sleep(1.0)
                assert "laser" not in seen, seen
            finally:
                for s in sessions:
                    s.close()
            # ROS -> stack: a LaserScan and an Odometry, with attachments as rmw_zenoh puts them.
            store = typestore()
            t = store.types
            header = t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](sec=100, nanosec=500_000_000),
                frame_id="odom",
            )
            pose = t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=1.0, y=2.0, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(0.25), w=math.cos(0.25)
                    ),
                ),
                covariance=np.zeros(36),
            )
            v3 = t["geometry_msgs/msg/Vector3"]
            twist = t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t[TWIST](linear=v3(x=0.4, y=0.0, z=0.0), angular=v3(x=0, y=0, z=0.2)),
                covariance=np.zeros(36),
            )
            ros_odom = t[ODOMETRY](
                header=header, child_frame_id="base_link", pose=pose, twist=twist
            )
            ros_att = Attachment(1, time.time_ns(), bytes(16)).encode()
            for _ in range(20):
                ros.put(
                    KEYS[LASER_SCAN], to_cdr(scan([(2.0, 0.0)]), LASER_SCAN), attachment=ros_att
                )
                ros.put(KEYS[ODOMETRY], to_cdr(ros_odom, ODOMETRY), attachment=ros_att)
                ros.put(KEYS[ODOMETRY], b"not cdr", attachment=ros_att)
                if wait_for(lambda: len(seen) == 2, 0.2):
                    break
            people_seen, moved = seen.get("laser"), seen.get("odom")
            assert isinstance(people_seen, Detections) and isinstance(moved, Odometry), seen
            assert people_seen.header.stamp == 100.5 and len(people_seen.detections) == 1
            d = people_seen.detections[0]
            assert math.dist((d.x, d.y), (2.0, 0.0)) < 0.1
            assert (moved.x, moved.y, round(moved.theta, 9), moved.v, moved.omega) == (
                1.0,
                2.0,
                0.5,
                0.4,
                0.2,
            )
            stats = reader.query("node/ros2/stats", timeout=2)
            assert stats and stats[0].data["counters"].get("rejected_odom", 0) >= 1
        sub.undeclare()
    finally:
        ros.close()
        proc.terminate()
        out = proc.communicate(timeout=10)[0]
    print("\nROS 2 keys used:\n  " + "\n  ".join(KEYS.values()))
    assert "ros2: /cmd_vel on " + KEYS[TWIST] in out, out
