"""A top-down Foxglove scene of the robot: `foxglove.SceneUpdate` from the stack's messages.

Shared by the live viewer (services/foxglove) and the recorder (its `viz/scene`
channel), so a live view and a recording's 3D panel draw the same thing. It
keeps the newest message of each input and draws, in the robot frame
(`base_link`, where tracks and detections already are):

- the robot: a 0.5 m box at the origin with an arrow for its heading;
- tracks: cylinders labelled with their id, the target one larger and green;
- detections: small spheres, laser red and RGB-D blue;
- the pilot's chosen point (`pilot/target` with a point): a yellow ring;
- the expert's goal pose, when a simulator publishes `sim/truth` with one:
  an arrow, moved from the world frame into the robot frame with the truth pose.

Encoded as protobuf with the schemas of foxglove-schemas-protobuf (the
well-known schemas Foxglove's 3D panel reads); `schema_data()` is the
FileDescriptorSet an MCAP schema record or a WebSocket advertisement carries.
"""

from __future__ import annotations

import math

from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor

from schemas.messages import Detections, Message, SimTruth, TargetSelection, Tracks

SCHEMA_NAME = "foxglove.SceneUpdate"
#: The relative key of the scene channel (a view of other topics, not in the topic table).
SCENE_TOPIC = "viz/scene"
FRAME = "base_link"
#: What the scene is drawn from (relative keys).
INPUTS = ("perception/tracks", "sensors/laser", "sensors/rgbd", "pilot/target", "sim/truth")

_RED = (0.9, 0.2, 0.2, 0.9)
_BLUE = (0.2, 0.4, 0.95, 0.9)
_GREY = (0.7, 0.7, 0.7, 0.8)
_GREEN = (0.1, 0.8, 0.3, 0.9)
_YELLOW = (0.95, 0.85, 0.1, 0.9)
_ROBOT = (0.3, 0.3, 0.35, 1.0)


def schema_data() -> bytes:
    """The FileDescriptorSet of foxglove.SceneUpdate and every file it imports."""
    files = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(file: FileDescriptor) -> None:
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:  # dependencies first, as protoc writes them
            add(dependency)
        file.CopyToProto(files.file.add())

    add(SceneUpdate.DESCRIPTOR.file)
    return files.SerializeToString()


class SceneBuilder:
    """Keeps the newest input of each kind; `scene()` draws them all at once."""

    def __init__(self) -> None:
        self.tracks: Tracks | None = None
        self.scans: dict[str, Detections] = {}
        self.selection: TargetSelection | None = None
        self.truth: SimTruth | None = None

    def update(self, topic: str, message: Message) -> bool:
        """Take one message of an input topic; True if it is one the scene draws."""
        if topic == "perception/tracks" and isinstance(message, Tracks):
            self.tracks = message
        elif topic.startswith("sensors/") and isinstance(message, Detections):
            self.scans[message.sensor] = message
        elif topic == "pilot/target" and isinstance(message, TargetSelection):
            self.selection = message
        elif topic == "sim/truth" and isinstance(message, SimTruth):
            self.truth = message
        else:
            return False
        return True

    def scene(self, stamp: float) -> SceneUpdate:
        """The whole scene at `stamp` (s): one entity per kind, replacing the last."""
        update = SceneUpdate()
        self._robot(update, stamp)
        self._tracks(update, stamp)
        for sensor, color in (("laser", _RED), ("rgbd", _BLUE)):
            self._detections(update, stamp, sensor, color)
        self._selection(update, stamp)
        self._goal(update, stamp)
        return update

    def encode(self, stamp: float) -> bytes:
        return self.scene(stamp).SerializeToString()

    # -- entities -----------------------------------------------------------

    @staticmethod
    def _entity(update: SceneUpdate, stamp: float, entity_id: str):
        entity = update.entities.add()
        entity.timestamp.FromNanoseconds(round(stamp * 1e9))
        entity.frame_id = FRAME
        entity.id = entity_id
        # No lifetime: each update replaces the entity of the same id (a stale one stays
        # drawn until the next update; the panel's time shows its age).
        return entity

    def _robot(self, update: SceneUpdate, stamp: float) -> None:
        e = self._entity(update, stamp, "robot")
        cube = e.cubes.add()
        cube.size.x, cube.size.y, cube.size.z = 0.5, 0.5, 0.3
        _place(cube.pose, 0.0, 0.0, 0.15)
        _color(cube.color, _ROBOT)
        arrow = e.arrows.add()
        _place(arrow.pose, 0.0, 0.0, 0.35)
        arrow.shaft_length, arrow.shaft_diameter = 0.5, 0.05
        arrow.head_length, arrow.head_diameter = 0.15, 0.12
        _color(arrow.color, _ROBOT)

    def _tracks(self, update: SceneUpdate, stamp: float) -> None:
        e = self._entity(update, stamp, "tracks")
        if self.tracks is None:
            return
        for track in self.tracks.tracks:
            cylinder = e.cylinders.add()
            size = 0.5 if track.is_target else 0.4
            _place(cylinder.pose, track.x, track.y, 0.85)
            cylinder.size.x = cylinder.size.y = size
            cylinder.size.z = 1.7
            cylinder.bottom_scale = cylinder.top_scale = 1.0
            _color(cylinder.color, _GREEN if track.is_target else _GREY)
            text = e.texts.add()
            _place(text.pose, track.x, track.y, 1.9)
            text.billboard, text.font_size, text.scale_invariant = True, 14.0, True
            text.text = f"{track.id}{' target' if track.is_target else ''}"
            _color(text.color, (1.0, 1.0, 1.0, 1.0))

    def _detections(self, update: SceneUpdate, stamp: float, sensor: str, color: tuple) -> None:
        e = self._entity(update, stamp, f"detections/{sensor}")
        scan = self.scans.get(sensor)
        for d in [] if scan is None else scan.detections:
            sphere = e.spheres.add()
            _place(sphere.pose, d.x, d.y, 0.9)
            sphere.size.x = sphere.size.y = sphere.size.z = 0.15
            _color(sphere.color, color)

    def _selection(self, update: SceneUpdate, stamp: float) -> None:
        e = self._entity(update, stamp, "pilot/target")
        s = self.selection
        if s is None or s.x is None or s.y is None:
            return
        ring = e.cylinders.add()
        _place(ring.pose, s.x, s.y, 0.01)
        ring.size.x = ring.size.y = 0.7
        ring.size.z = 0.02
        ring.bottom_scale = ring.top_scale = 1.0
        _color(ring.color, _YELLOW)

    def _goal(self, update: SceneUpdate, stamp: float) -> None:
        e = self._entity(update, stamp, "expert/goal")
        truth = self.truth
        if truth is None or truth.goal is None:
            return
        # World -> robot frame: shift by the robot's true pose, then turn by -theta.
        r, g = truth.robot, truth.goal
        c, s = math.cos(-r.theta), math.sin(-r.theta)
        dx, dy = g.x - r.x, g.y - r.y
        arrow = e.arrows.add()
        _place(arrow.pose, c * dx - s * dy, s * dx + c * dy, 0.05, g.theta - r.theta)
        arrow.shaft_length, arrow.shaft_diameter = 0.6, 0.06
        arrow.head_length, arrow.head_diameter = 0.2, 0.16
        _color(arrow.color, _GREEN)


def _color(color, rgba: tuple) -> None:
    color.r, color.g, color.b, color.a = rgba


def _place(pose, x: float, y: float, z: float, yaw: float = 0.0) -> None:
    """A pose at (x, y, z) turned by `yaw` about z; an unset quaternion would be all zeros."""
    pose.position.x, pose.position.y, pose.position.z = x, y, z
    pose.orientation.x = pose.orientation.y = 0.0
    pose.orientation.z, pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
