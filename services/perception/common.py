"""What every people tracker shares: the interface, poses and frame changes.

Trackers keep their state in the odom frame, so the robot's own motion does
not look like people moving, and answer in the robot frame at the frame's
stamp (the Track convention of services/perception/tracks.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numpy as np

from schemas.messages import Detections, Odometry, TargetSelection, Tracks


class Pose2D(NamedTuple):
    """The robot's pose in the odom frame."""

    x: float
    y: float
    theta: float


#: Without odometry a tracker tracks in the robot frame: people seem to move when it does.
IDENTITY = Pose2D(0.0, 0.0, 0.0)


def pose_of(odom: Odometry | None) -> Pose2D:
    return IDENTITY if odom is None else Pose2D(odom.x, odom.y, odom.theta)


class PeopleTracker(Protocol):
    """A tracker of people from sensor frames, with the pilot's target selection.

    `step` is one frame: `update` (predict to `stamp`, then each scan in turn,
    one sensor after the other), `select` if the pilot chose (the point is in
    the robot frame at `selection_pose`), and `output`, the Tracks of that
    instant in the robot frame.
    """

    def reset(self) -> None: ...

    def update(self, stamp: float, pose: Pose2D, scans: Sequence[Detections]) -> None: ...

    def select(self, selection: TargetSelection, pose: Pose2D) -> None: ...

    def output(self) -> Tracks: ...

    def step(
        self,
        stamp: float,
        pose: Pose2D,
        scans: Sequence[Detections],
        selection: TargetSelection | None = None,
        selection_pose: Pose2D | None = None,
    ) -> Tracks:
        """One frame: update, select, output; the Tracks of `stamp`. Shared by the
        trackers that subclass this protocol.

        `selection_pose` is the odometry at the selection's stamp (default: `pose`).
        """
        self.update(stamp, pose, scans)
        if selection is not None:
            self.select(selection, selection_pose or pose)
        return self.output()


class ChoiceFilter:
    """Tells the pilot's new choices from refreshes of the one a tracker has taken.

    The pilot republishes its choice with the person's current position
    (TargetSelection.chosen_at), for a perception that joins late. A tracker
    that took that choice already must not take it again: re-binding to
    whoever is nearest the refreshed point would undo what the tracker keeps
    through occlusions. After `reset` (a new episode, a restart) the next
    refresh is a new choice again.
    """

    def __init__(self) -> None:
        self.taken: float | None = None

    def reset(self) -> None:
        self.taken = None

    def is_new(self, selection: TargetSelection) -> bool:
        if selection.chosen_at is not None and selection.chosen_at == self.taken:
            return False
        self.taken = selection.choice
        return True


def robot_to_odom(pose: Pose2D, points: np.ndarray) -> np.ndarray:
    """(k, 2) robot-frame points (or vectors with the translation left out) in the odom frame."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = np.empty_like(points)
    out[:, 0] = pose.x + c * points[:, 0] - s * points[:, 1]
    out[:, 1] = pose.y + s * points[:, 0] + c * points[:, 1]
    return out


def odom_to_robot(pose: Pose2D, points: np.ndarray) -> np.ndarray:
    """(k, 2) odom-frame points in the robot frame."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    dx = points[:, 0] - pose.x
    dy = points[:, 1] - pose.y
    out = np.empty_like(points)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    return out


def rotate_to_robot(pose: Pose2D, vectors: np.ndarray) -> np.ndarray:
    """(k, 2) odom-frame vectors (velocities) in the robot frame."""
    c, s = math.cos(pose.theta), math.sin(pose.theta)
    out = np.empty_like(vectors)
    out[:, 0] = c * vectors[:, 0] + s * vectors[:, 1]
    out[:, 1] = -s * vectors[:, 0] + c * vectors[:, 1]
    return out


def detection_arrays(scan: Detections) -> tuple[np.ndarray, np.ndarray]:
    """(k, 2) robot-frame positions and (k,) confidences of a scan."""
    dets = scan.detections
    k = len(dets)
    if not k:
        return np.zeros((0, 2)), np.zeros(0)
    flat = np.fromiter((v for d in dets for v in (d.x, d.y, d.confidence)), float, 3 * k)
    table = flat.reshape(k, 3)
    return table[:, :2], table[:, 2]
