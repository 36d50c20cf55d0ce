"""The stack's messages to ROS 2 messages and back (rosbags types, Jazzy definitions)."""

from __future__ import annotations

import math
from typing import Any

from schemas.messages import Detections, Header, Odometry, Twist
from services.ros2.legs import LegConfig, people
from services.ros2.wire import typestore

TWIST = "geometry_msgs/msg/Twist"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"


def ros_twist(command: Twist) -> Any:
    """base/cmd_vel -> geometry_msgs/Twist: v along x, omega about z."""
    types = typestore().types
    vector = types["geometry_msgs/msg/Vector3"]
    return types[TWIST](
        linear=vector(x=float(command.v), y=0.0, z=0.0),
        angular=vector(x=0.0, y=0.0, z=float(command.omega)),
    )


def stamp_of(ros_header: Any) -> float:
    """A ROS header stamp in seconds (0 when the driver left it unset)."""
    return ros_header.stamp.sec + ros_header.stamp.nanosec * 1e-9


def yaw(q: Any) -> float:
    """The heading of a quaternion (rotation about z, the base being level)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def odometry(ros: Any, stamp: float) -> Odometry:
    """nav_msgs/Odometry -> base/odom: the pose in the odom frame, the body velocity."""
    pose, twist = ros.pose.pose, ros.twist.twist
    return Odometry(
        header=Header(stamp=stamp, frame="odom"),
        x=pose.position.x,
        y=pose.position.y,
        theta=yaw(pose.orientation),
        v=twist.linear.x,
        omega=twist.angular.z,
    )


def detections(scan: Any, stamp: float, config: LegConfig | None = None) -> Detections:
    """sensor_msgs/LaserScan -> sensors/laser, through the leg detector (legs.py). The
    laser is taken to be at base_link's origin, facing forward, as on the sim's robot."""
    return Detections(header=Header(stamp=stamp), sensor="laser", detections=people(scan, config))
