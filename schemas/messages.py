"""Every message type that travels on telesocial's Zenoh topics.

Frames and units (docs/DESIGN.md): robot frame x forward, y left; angles in radians,
counter-clockwise, 0 = straight ahead; metres, seconds, m/s, rad/s.

Structs are strict: unknown fields are an error, numbers that must be finite are
declared `Finite` (a bound of 1e12 rejects NaN and ±inf, and no physical
quantity of a room-scale robot comes near it). Construction in Python does not
validate; `schemas.codec.encode` does, so a bad value never reaches the wire.
"""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

import msgspec

#: A float that must be finite. The bound is what rejects NaN (every comparison
#: with NaN is false) and ±inf, on decode and on validated encode.
Finite = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e12)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Count = Annotated[int, msgspec.Meta(ge=0)]
#: Bounded strings keep a malformed message from carrying megabytes of text.
Name = Annotated[str, msgspec.Meta(max_length=256)]
Text = Annotated[str, msgspec.Meta(max_length=4096)]


class Message(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every wire message; `schema_name` travels in the Zenoh encoding."""

    schema_name: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        cls.schema_name = f"telesocial.{cls.__name__}"


class Header(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Stamp in seconds (sim time in simulation), per-publisher sequence, frame."""

    stamp: NonNegative = 0.0
    seq: Count = 0
    frame: Name = "base_link"


#: An appearance descriptor: a detector's vector of how a person looks (a unit
#: vector, e.g. a re-identification embedding); at most 64 numbers.
Descriptor = Annotated[
    list[Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]], msgspec.Meta(max_length=64)
]


class Detection(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One detected person, a point in the header's frame.

    `appearance`: how the person looks, where the detector tells (RGB-D ones
    do; a leg detector on a laser scan cannot): the tracker uses it to keep
    people apart (services/perception/appearance.py).
    """

    x: Finite
    y: Finite
    confidence: Unit = 1.0
    appearance: Descriptor | None = None


class Detections(Message):
    """One sensor frame of people detections (laser or RGB-D)."""

    header: Header
    sensor: Literal["laser", "rgbd"]
    detections: list[Detection] = []


class Odometry(Message):
    """Pose of the base in the odom frame and its body velocity."""

    header: Header
    x: Finite
    y: Finite
    theta: Finite
    v: Finite = 0.0
    omega: Finite = 0.0


class Twist(Message):
    """A velocity command, attributable to whoever produced it.

    `source` is the producer ("pilot", "policy", "safety", ...); policies add
    their name and artifact hash; safety lists the limits it applied and its
    `instance` (`<host>:<pid>`), so that a base obeys one limiter only.
    """

    header: Header
    v: Finite
    omega: Finite
    source: Name
    policy: Name = ""
    artifact: Name = ""
    limits: list[Name] = []
    instance: Name = ""
    #: On base/cmd_vel: the header stamp of the command it passes on (the policy's is
    #: its tracks message's, which is the sensor frame's), None when there is none, so
    #: a base command can be traced to the frame it acted on (bench/control_path.py).
    acts_on: NonNegative | None = None


class TargetSelection(Message):
    """The pilot's choice of primary interaction target: a track id or a point.

    A point is in the header's frame. Both absent clears the selection.

    `pilot/target` is a state topic: the pilot republishes its current choice
    with the chosen person's current position (a *refresh*), so that a
    perception that starts, restarts or reconnects late learns the target now,
    not where the person stood when they were chosen. `chosen_at` is the stamp
    of the choice a message belongs to: a refresh repeats it, and a tracker
    that has already taken that choice ignores the refresh (so a refresh never
    moves the target it keeps). None: a choice made at the header's stamp.
    """

    header: Header
    track_id: Count | None = None
    x: Finite | None = None
    y: Finite | None = None
    chosen_at: NonNegative | None = None

    @property
    def choice(self) -> float:
        """Which choice of the pilot this message states (its stamp)."""
        return self.header.stamp if self.chosen_at is None else self.chosen_at

    def __post_init__(self) -> None:
        # msgspec runs this on decode and validation too: a half point is refused.
        if (self.x is None) != (self.y is None):
            raise ValueError("a target point needs both x and y")


class Clock(Message):
    """The stack's time base, published by the simulator every tick (ROS's `/clock`).

    The header stamp is the sim time; every service of a simulated stack stamps
    its messages with it (telesocial/clock.py). `speed` (sim seconds per wall
    second) and `period` (sim seconds per tick) tell a service how fast that
    time runs; `paused` tells a stopped clock from a dead one.
    """

    header: Header
    #: Bounded away from 0: a clock that ran slower than this would be stopped.
    speed: Annotated[float, msgspec.Meta(ge=1e-3, le=1e6)] = 1.0
    period: Annotated[float, msgspec.Meta(ge=1e-3, le=60.0)] = 0.1
    paused: bool = False


class Track(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One tracked person: the paper's polar observation plus Cartesian state."""

    id: Count
    rho: NonNegative
    phi: Finite
    rho_dot: Finite
    phi_dot: Finite
    x: Finite
    y: Finite
    vx: Finite
    vy: Finite
    confidence: Unit
    age: NonNegative
    is_target: bool = False


class Tracks(Message):
    """Every confirmed track at one instant, in the robot frame."""

    header: Header
    tracks: list[Track] = []
    target_id: Count | None = None


class PolicyStatus(Message):
    """What the policy service runs, how fast, and what went wrong."""

    header: Header
    active: Name
    active_artifact: Name = ""
    shadow: Name = ""
    shadow_artifact: Name = ""
    shadow_divergence: NonNegative | None = None
    ticks: Count = 0
    latency_p50_ms: NonNegative = 0.0
    latency_p99_ms: NonNegative = 0.0
    overruns: Count = 0
    errors: Count = 0
    last_swap: Text = ""
    last_error: Text = ""


class SafetyStatus(Message):
    """The limiter's state, why it limited, and its counters."""

    header: Header
    state: Literal["idle", "ok", "limiting", "stopping", "stopped", "estop"]
    source: Name = ""
    reasons: list[Name] = []
    estop_latched: bool = False
    nearest_person: NonNegative | None = None
    counters: dict[Name, Count] = {}


class EStop(Message):
    """Engage (or, where the sender is allowed, reset) the safety latch."""

    header: Header
    engage: bool = True
    reason: Text = ""
    origin: Name = ""


Scalar = Text | int | Finite | bool


class TrialEvent(Message):
    """Something that happened in a trial: a swap, a start, an annotation."""

    header: Header
    kind: Name
    message: Text = ""
    data: dict[Name, Scalar] = {}


class Feedback(Message):
    """The remote visitor's button: pressed on bad behaviour, then released."""

    header: Header
    pressed: bool
    visitor: Name = ""
    note: Text = ""


class PolicyInput(Message):
    """The image a painting policy (DBSoC, CONV) acted on at one tick, for a person to see.

    The ternary image of services/policy/painting.py (0 nobody, 1 a person, 2 the
    target), `size` × `size` pixels over the robot-frame extent given, row 0 at
    `x_max` (ahead) and column 0 at `y_max` (left), packed four pixels a byte, the
    first pixel in the two lowest bits, row-major, and base64-encoded: 1 KiB of
    bytes for the 64 px default, so a console can draw it at a few hertz.
    """

    header: Header
    policy: Name
    size: Annotated[int, msgspec.Meta(ge=1, le=512)]
    x_min: Finite
    x_max: Finite
    y_min: Finite
    y_max: Finite
    #: base64 of ceil(size² / 4) bytes; 512 px at most.
    pixels: Annotated[str, msgspec.Meta(max_length=87384)]
    artifact: Name = ""


class Pose(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    x: Finite
    y: Finite
    theta: Finite = 0.0


class PersonTruth(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A simulated person as it really is, in the world frame."""

    id: Count
    x: Finite
    y: Finite
    theta: Finite = 0.0
    vx: Finite = 0.0
    vy: Finite = 0.0
    group: Count | None = None
    role: Literal["target", "member", "bystander", "confederate", "walker"] = "member"


class SimTruth(Message):
    """Ground truth of the simulated world, for the expert and evaluation only."""

    header: Header
    task: Name
    robot: Pose
    episode: Count = 0
    robot_v: Finite = 0.0
    robot_omega: Finite = 0.0
    people: list[PersonTruth] = []
    target_id: Count | None = None
    goal: Pose | None = None
    wizard_action: Name = ""
    collision: bool = False
    #: The room (walls at 0 and width/depth) and its static clutter, so a
    #: recording can be drawn and replayed without the scenario's config.
    width: NonNegative = 10.0
    depth: NonNegative = 10.0
    clutter: list[Pose] = []


#: Every wire type by its schema name, the name carried in the Zenoh encoding
#: and in MCAP schema records.
MESSAGE_TYPES: dict[str, type[Message]] = {
    t.schema_name: t
    for t in (
        Detections,
        Odometry,
        Twist,
        TargetSelection,
        Tracks,
        PolicyStatus,
        PolicyInput,
        SafetyStatus,
        EStop,
        TrialEvent,
        Feedback,
        SimTruth,
        Clock,
    )
}
