"""Every message type that travels on telesocial's Zenoh topics.

Frames and units (docs/DESIGN.md): robot frame x forward, y left; angles in radians,
counter-clockwise, 0 = straight ahead; metres, seconds, m/s, rad/s.

Structs are strict: unknown fields are an error, numbers that must be finite are
declared `Finite` (a bound of 1e12 rejects NaN and ±inf, and no physical
quantity of a room-scale robot comes near it). Construction in Python does not
validate; `schemas.codec.encode` does, so a bad value never reaches the wire.

Every array, mapping, string and integer is bounded too (the `MAX_*` constants
below; docs/DESIGN.md, "Message bounds", says why each value): a forged message
with a million tracks is refused by the decoder, naming the field and the bound,
and `schemas.codec` refuses, before parsing, any payload longer than a message
at those bounds can be.
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar, Literal

import msgspec

#: A float that must be finite. The bound is what rejects NaN (every comparison
#: with NaN is false) and ±inf, on decode and on validated encode.
Finite = Annotated[float, msgspec.Meta(ge=-1e12, le=1e12)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=1e12)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
#: Integers stay within int64, which any JSON client can hold; the bound also keeps
#: a counter from carrying megabytes of digits.
INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
Count = Annotated[int, msgspec.Meta(ge=0, le=INT64_MAX)]
Int = Annotated[int, msgspec.Meta(ge=INT64_MIN, le=INT64_MAX)]

# -- bounds (characters, items, entries): docs/DESIGN.md "Message bounds" -------------
#: A name, key, label or hash: the longest we make is a 64-hex-digit artifact hash or
#: a `<host>:<pid>` instance; 256 leaves room for long host names and paths.
MAX_NAME = 256
#: Free text (an error, a note, a swap message): the policy service cuts its own
#: messages at 4000 characters; a few paragraphs is all a person writes in a trial.
MAX_TEXT = 4096
#: People detections in one sensor frame: a crowded room holds ~30 people in a
#: sensor's range, the simulated laser adds <= 6 furniture legs and ~0.2 false
#: positives a frame, the tracker's benchmarks go to 100 people.
MAX_DETECTIONS = 256
#: Confirmed tracks at one instant: at most about one per detection.
MAX_TRACKS = 256
#: Numbers in an appearance descriptor: services/sim/appearance.py makes 8 by
#: default, 64 at most (AppearanceConfig.dims).
MAX_DESCRIPTOR = 64
#: Simulated people: the scenarios place a group of <= 5 and <= 3 bystanders;
#: the same room bound as detections, so a crowd study fits.
MAX_PEOPLE = 256
#: Static clutter in the simulated room: 0-6 furniture legs by default.
MAX_CLUTTER = 64
#: Limits one command went through / reasons one status gives: the limiter has
#: about a dozen, each named once a tick.
MAX_REASONS = 32
#: Counters of the safety limiter: ~30 names (sources, rejections, one per limit).
MAX_COUNTERS = 128
#: Fields of a trial event's `data`: a trajectory tag has 6, the recorder's drop
#: report 3 plus one per key that dropped.
MAX_EVENT_DATA = 64
#: PolicyInput's image: base64 of ceil(size^2 / 4) bytes at its largest size, 512 px
#: (PaintConfig allows 8-512; the default is 64 px, 1,368 characters).
MAX_IMAGE_SIZE = 512
MAX_PIXELS = 4 * math.ceil(math.ceil(MAX_IMAGE_SIZE**2 / 4) / 3)

#: Bounded strings keep a malformed message from carrying megabytes of text.
Name = Annotated[str, msgspec.Meta(max_length=MAX_NAME)]
Text = Annotated[str, msgspec.Meta(max_length=MAX_TEXT)]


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
    list[Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]],
    msgspec.Meta(max_length=MAX_DESCRIPTOR),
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
    detections: Annotated[list[Detection], msgspec.Meta(max_length=MAX_DETECTIONS)] = []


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
    limits: Annotated[list[Name], msgspec.Meta(max_length=MAX_REASONS)] = []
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
    tracks: Annotated[list[Track], msgspec.Meta(max_length=MAX_TRACKS)] = []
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
    reasons: Annotated[list[Name], msgspec.Meta(max_length=MAX_REASONS)] = []
    estop_latched: bool = False
    nearest_person: NonNegative | None = None
    counters: Annotated[dict[Name, Count], msgspec.Meta(max_length=MAX_COUNTERS)] = {}


class EStop(Message):
    """Engage (or, where the sender is allowed, reset) the safety latch."""

    header: Header
    engage: bool = True
    reason: Text = ""
    origin: Name = ""


Scalar = Text | Int | Finite | bool


class TrialEvent(Message):
    """Something that happened in a trial: a swap, a start, an annotation."""

    header: Header
    kind: Name
    message: Text = ""
    data: Annotated[dict[Name, Scalar], msgspec.Meta(max_length=MAX_EVENT_DATA)] = {}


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
    size: Annotated[int, msgspec.Meta(ge=1, le=MAX_IMAGE_SIZE)]
    x_min: Finite
    x_max: Finite
    y_min: Finite
    y_max: Finite
    #: base64 of ceil(size² / 4) bytes; 512 px at most.
    pixels: Annotated[str, msgspec.Meta(max_length=MAX_PIXELS)]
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
    people: Annotated[list[PersonTruth], msgspec.Meta(max_length=MAX_PEOPLE)] = []
    target_id: Count | None = None
    goal: Pose | None = None
    wizard_action: Name = ""
    collision: bool = False
    #: The room (walls at 0 and width/depth) and its static clutter, so a
    #: recording can be drawn and replayed without the scenario's config.
    width: NonNegative = 10.0
    depth: NonNegative = 10.0
    clutter: Annotated[list[Pose], msgspec.Meta(max_length=MAX_CLUTTER)] = []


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
