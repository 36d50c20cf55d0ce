"""`python -m services.ros2`: a ROS 2 base and laser, driven and read over Zenoh, no ROS installed.

Speaks rmw_zenoh's wire format (services/ros2/wire.py) on the same Zenoh
network: the robot's `base/cmd_vel` goes out as `geometry_msgs/msg/Twist` on
`/cmd_vel`; `sensor_msgs/msg/LaserScan` on `/scan` comes in as `sensors/laser`
(people found by the leg detector, services/ros2/legs.py) and
`nav_msgs/msg/Odometry` on `/odom` as `base/odom`. It declares the liveliness
tokens of a ROS node with one publisher and two subscriptions, so `ros2 node
list` and `ros2 topic info` on the ROS side see it.

    --domain N            ROS domain id (default $ROS_DOMAIN_ID or 0)
    --cmd-vel /cmd_vel --scan /scan --odom /odom    the ROS topic names
    --node-name telesocial_bridge

It logs in as `ros2`, role `ros2` (telesocial/access.py): on the robot it reads
base/cmd_vel and puts sensors/laser and base/odom; on one ROS domain it may put
only `/cmd_vel` and read `/scan` and `/odom` (`ros2_grants`). A ROS base driver
on the other side logs in with the robot side's role, `sim`, which may put
`/scan` and `/odom` and read `/cmd_vel`; nobody else may put `/cmd_vel`, so no
user but this bridge, forwarding the limiter's `base/cmd_vel`, drives a ROS
base. The rules name the default topics: renamed ones (`--cmd-vel`) are not in
them. Samples that do not parse
(bad CDR, a short scan) are dropped and counted ("rejected_<topic>").
A ROS message's header stamp becomes the header stamp, or the stack's clock
when the driver left it at zero.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from typing import Any

from schemas.messages import Twist
from services.ros2.convert import LASER_SCAN, ODOMETRY, TWIST, detections, odometry, ros_twist
from services.ros2.convert import stamp_of as ros_stamp
from services.ros2.wire import Attachment, RosNode, RosTopic, WireError, from_cdr, gid_of, to_cdr
from telesocial.access import ros_domain
from telesocial.endpoints import RawSample
from telesocial.node import Node
from telesocial.service import service_main

log = logging.getLogger(__name__)


def add_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--domain", type=int, default=None, help="ROS domain id")
    parser.add_argument("--cmd-vel", default="/cmd_vel", help="ROS topic of the base command")
    parser.add_argument("--scan", default="/scan", help="ROS topic of the laser scan")
    parser.add_argument("--odom", default="/odom", help="ROS topic of the odometry")
    parser.add_argument("--node-name", default="telesocial_bridge", help="its ROS node name")


class Ros2Bridge:
    """The robot's keys on one side, a ROS 2 node's topics on the other."""

    def __init__(self, node: Node, domain: int, ns: argparse.Namespace) -> None:
        self.node = node
        self.domain = domain
        self.cmd_vel = RosTopic(ns.cmd_vel, TWIST)
        self.scan = RosTopic(ns.scan, LASER_SCAN)
        self.odom = RosTopic(ns.odom, ODOMETRY)
        zid = str(node.session.info.zid())
        self.ros_node = RosNode(domain, zid, ns.node_name)
        self.publisher_token = self.ros_node.entity_token(1, "MP", self.cmd_vel)
        self.gid = gid_of(self.publisher_token)
        self.sequence = 0
        self._tokens: list[Any] = []
        self._publisher: Any = None

    def start(self) -> None:
        liveliness = self.node.session.liveliness()
        for token in (
            self.ros_node.node_token(),
            self.publisher_token,
            self.ros_node.entity_token(2, "MS", self.scan),
            self.ros_node.entity_token(3, "MS", self.odom),
        ):
            self._tokens.append(liveliness.declare_token(token))
        self._publisher = self.node.session.declare_publisher(self.cmd_vel.data_key(self.domain))
        self.node.subscribe("base/cmd_vel", self.on_command, capacity=4)
        self.node.subscribe_raw(self.scan.data_key(self.domain), self.on_scan, capacity=8)
        self.node.subscribe_raw(self.odom.data_key(self.domain), self.on_odom, capacity=16)

    def close(self) -> None:
        for token in self._tokens:
            token.undeclare()
        if self._publisher is not None:
            self._publisher.undeclare()

    def on_command(self, command: Twist) -> None:
        self.sequence += 1
        attachment = Attachment(self.sequence, time.time_ns(), self.gid)
        self._publisher.put(to_cdr(ros_twist(command), TWIST), attachment=attachment.encode())
        self.node.count("ros_cmd_vel_sent")

    def _parse(self, sample: RawSample, topic: RosTopic, counter: str) -> Any | None:
        try:
            return from_cdr(sample.payload, topic.type)
        except WireError as exc:
            self.node.count(f"rejected_{counter}")
            log.warning("ros2: dropped a %s sample: %s", topic.name, exc)
            return None

    def _stamp(self, ros_header: Any) -> float:
        stamp = ros_stamp(ros_header)
        return stamp if stamp > 0 else self.node.clock.now()

    def on_scan(self, sample: RawSample) -> None:
        scan = self._parse(sample, self.scan, "scan")
        if scan is not None:
            self.node.publish("sensors/laser", detections(scan, self._stamp(scan.header)))

    def on_odom(self, sample: RawSample) -> None:
        odom = self._parse(sample, self.odom, "odom")
        if odom is not None:
            self.node.publish("base/odom", odometry(odom, self._stamp(odom.header)))


def start(node: Node, ns: argparse.Namespace) -> None:
    domain = ros_domain() if ns.domain is None else ns.domain
    if not 0 <= domain <= 232:
        raise ValueError(f"--domain must be in 0..232, not {domain}")
    bridge = Ros2Bridge(node, domain, ns)
    bridge.start()
    for topic in (bridge.cmd_vel, bridge.scan, bridge.odom):
        print(f"ros2: {topic.name} on {topic.data_key(domain)}", flush=True)
    node.ready()
    try:
        node.run()
    finally:
        bridge.close()


if __name__ == "__main__":
    sys.exit(service_main("ros2", start, description=__doc__ or "", add_args=add_args))
