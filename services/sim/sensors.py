"""Sensor models of the simulated robot: laser and RGB-D people detectors, wheel odometry.

Every model reads a `WorldState` (the truth, world frame) and answers in the
robot frame (x forward, y left) or, for odometry, in the odom frame. They run at
the world's step (10 Hz) and know nothing of Zenoh.

Each model owns a `numpy.random.Generator` seeded from the seed it was given
(`reseed(seed)` starts the stream again), so the same seed and the same states
give the same readings. `SensorSuite` derives one independent stream per model
from its seed, so changing, e.g., the RGB-D model does not shift the laser's
noise.

Both detectors share one geometric pass over the scene (`scene_of`): people
and clutter in the robot frame, their ranges, and how much of each is hidden
behind nearer people. A person is a disc (`Person.radius`); its covered fraction
is the part of its angular extent, seen from the robot centre, that the union
of the nearer people's angular extents covers (exact interval union). A clutter
point is hidden when it lies strictly inside a nearer person's extent. Walls
occlude nothing inside the room (the robot is always inside), and furniture
legs are too thin to hide anyone. Both sensors sit at the robot centre.

Defaults, and why (every one is a config field; `laser.` = LaserConfig, etc.):

    parameter                         default      why
    laser.range_min, range_max        0.1, 8.0 m   leg detectors on a 2D scan are reliable
                                                   to ~8 m; nothing is nearer than the body
    laser.sigma                       0.05 m       leg-pair centroid error, per axis
    laser.miss_prob                   0.05         legs merged or crossed in the scan
    laser.occlusion_fraction          0.7          a person >= 70 % hidden behind nearer
                                                   people leaves too few points for a leg pair
    laser.clutter_prob                0.3          per visible furniture leg and frame:
                                                   table and chair legs look like legs
    laser.clutter_sigma               0.02 m       a static leg's detection jitters little
    laser.fp_rate                     0.2 /frame   Poisson, uniform in range inside the room
    laser.confidence_person           0.75         mean scores: false positives score lower...
    laser.confidence_clutter          0.55
    laser.confidence_random           0.4
    laser.confidence_sigma            0.12         ...but overlap, so a threshold cannot
                                                   sort them out
    rgbd.fov_deg                      58°          Kinect / Xtion class camera, centred ahead
    rgbd.range_min, range_max         0.5, 4.5 m   the depth camera's working range
    rgbd.sigma_base                   0.02 m       lateral σ, and the radial σ up close
    rgbd.sigma_quad                   0.006 /m     radial (depth) σ_r = base + quad·d²:
                                                   4.6 cm at 2 m, 14 cm at 4.5 m
    rgbd.miss_prob                    0.1          image detectors miss more than leg ones
    rgbd.occlusion_fraction           0.7          as the laser
    rgbd.fp_rate                      0.02 /frame  uniform in the FOV wedge inside the room;
                                                   no clutter FPs: legs are not people to
                                                   a camera
    rgbd.confidence_person, _random   0.9, 0.5     the camera is surer of what it sees
    rgbd.confidence_sigma             0.05
    odom.scale_sigma                  0.01         per-reset distance scale error (wheel
                                                   radius calibration ~1 %)
    odom.rotation_scale_sigma         0.02         per-reset rotation scale error (effective
                                                   wheelbase ~2 %)
    odom.heading_bias_sigma           0.005 rad/m  per-reset curvature bias (unequal wheels):
                                                   heading drifts even driving straight
    odom.distance_noise               0.01 m/√m    random walk, variance ∝ distance, so the
                                                   drift does not depend on the step size
    odom.rotation_noise               0.02 rad/√rad  random walk, variance ∝ rotation
    odom.rotation_noise_per_distance  0.01 rad/√m  heading random walk from driving (slip)

Detections of one frame are shuffled: a real detector's order means nothing, and
true detections first would be a cue no real sensor gives. Noisy detections that
land outside a sensor's range (or the RGB-D FOV) are dropped, so a sensor never
reports outside its limits.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from schemas.messages import Detection
from services.sim.appearance import AppearanceConfig, AppearanceModel
from services.sim.state import WorldState, wrap_angle
from telesocial.config import ConfigError

log = logging.getLogger(__name__)

Seed = int | np.random.SeedSequence | None

#: Extra candidates drawn per wanted random false positive (rejection sampling).
_FP_OVERSAMPLE = 3


def _check(name: str, value: float, low: float, high: float = math.inf) -> None:
    # Finite too: from_dict refuses NaN and inf, and direct construction must as well.
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(name, f"must be a finite number in [{low}, {high}], got {value!r}")


def _check_range(lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    _check(lo_name, lo, 0.0)
    if not (math.isfinite(hi) and hi > lo):
        raise ConfigError(hi_name, f"must be > {lo_name} ({lo}), got {hi!r}")


@dataclass(frozen=True)
class LaserConfig:
    range_min: float = 0.1
    range_max: float = 8.0
    sigma: float = 0.05
    miss_prob: float = 0.05
    occlusion_fraction: float = 0.7
    clutter_prob: float = 0.3
    clutter_sigma: float = 0.02
    fp_rate: float = 0.2
    confidence_person: float = 0.75
    confidence_clutter: float = 0.55
    confidence_random: float = 0.4
    confidence_sigma: float = 0.12

    def __post_init__(self) -> None:
        _check_range("range_min", self.range_min, "range_max", self.range_max)
        for name in ("sigma", "clutter_sigma", "fp_rate", "confidence_sigma"):
            _check(name, getattr(self, name), 0.0)
        for name in (
            "miss_prob",
            "occlusion_fraction",
            "clutter_prob",
            "confidence_person",
            "confidence_clutter",
            "confidence_random",
        ):
            _check(name, getattr(self, name), 0.0, 1.0)


@dataclass(frozen=True)
class RgbdConfig:
    fov_deg: float = 58.0
    range_min: float = 0.5
    range_max: float = 4.5
    sigma_base: float = 0.02
    sigma_quad: float = 0.006
    miss_prob: float = 0.1
    occlusion_fraction: float = 0.7
    fp_rate: float = 0.02
    confidence_person: float = 0.9
    confidence_random: float = 0.5
    confidence_sigma: float = 0.05

    def __post_init__(self) -> None:
        _check("fov_deg", self.fov_deg, 1e-6, 360.0)
        _check_range("range_min", self.range_min, "range_max", self.range_max)
        for name in ("sigma_base", "sigma_quad", "fp_rate", "confidence_sigma"):
            _check(name, getattr(self, name), 0.0)
        for name in ("miss_prob", "occlusion_fraction", "confidence_person", "confidence_random"):
            _check(name, getattr(self, name), 0.0, 1.0)


@dataclass(frozen=True)
class OdometryConfig:
    scale_sigma: float = 0.01
    rotation_scale_sigma: float = 0.02
    heading_bias_sigma: float = 0.005
    distance_noise: float = 0.01
    rotation_noise: float = 0.02
    rotation_noise_per_distance: float = 0.01

    def __post_init__(self) -> None:
        for name in (
            "scale_sigma",
            "rotation_scale_sigma",
            "heading_bias_sigma",
            "distance_noise",
            "rotation_noise",
            "rotation_noise_per_distance",
        ):
            _check(name, getattr(self, name), 0.0)


@dataclass(frozen=True)
class SensorConfig:
    laser: LaserConfig = field(default_factory=LaserConfig)
    rgbd: RgbdConfig = field(default_factory=RgbdConfig)
    odom: OdometryConfig = field(default_factory=OdometryConfig)
    #: The RGB-D detector's appearance descriptors (services/sim/appearance.py).
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)


# -- shared geometry ------------------------------------------------------


@dataclass(frozen=True)
class Scene:
    """People and clutter as the robot sees them (robot frame), with occlusion.

    Plain lists, in `state.people` / `state.clutter` order: at room scale (a
    dozen points) Python floats beat numpy's per-call overhead, and only the
    pairwise occlusion screen, which grows as n², is vectorised.
    `people_covered` is the fraction of each person's angular extent hidden
    behind nearer people (exact interval union, 0..1); `clutter_hidden` says a
    clutter point lies behind a nearer person.
    """

    people_x: list[float]
    people_y: list[float]
    people_dist: list[float]
    people_covered: list[float]
    clutter_x: list[float]
    clutter_y: list[float]
    clutter_dist: list[float]
    clutter_hidden: list[bool]
    #: Robot pose in the world and the room size, to place random false positives.
    robot: tuple[float, float, float]
    room: tuple[float, float]


def scene_of(state: WorldState) -> Scene:
    """One geometric pass over a state, shared by every detector of a frame."""
    robot = state.robot
    rx, ry = robot.x, robot.y
    c, s = math.cos(robot.theta), math.sin(robot.theta)
    n = len(state.people)
    # Rows of (x, y, dist, half-width); clutter points are targets of zero width.
    rows: list[tuple[float, float, float, float]] = []
    for p in state.people:
        dx, dy = p.x - rx, p.y - ry
        x, y = c * dx + s * dy, -s * dx + c * dy
        d = math.hypot(x, y)
        # Inside a person's disc (a collision) they fill half the view.
        rows.append((x, y, d, math.asin(p.radius / d) if d > p.radius else math.pi / 2))
    for px, py in state.clutter:
        dx, dy = px - rx, py - ry
        x, y = c * dx + s * dy, -s * dx + c * dy
        rows.append((x, y, math.hypot(x, y), 0.0))
    covered = _coverage(rows, n) if n and len(rows) > 1 else [0.0] * len(rows)
    xs = [r[0] for r in rows]
    ys = [r[1] for r in rows]
    ds = [r[2] for r in rows]
    return Scene(
        people_x=xs[:n],
        people_y=ys[:n],
        people_dist=ds[:n],
        people_covered=covered[:n],
        clutter_x=xs[n:],
        clutter_y=ys[n:],
        clutter_dist=ds[n:],
        clutter_hidden=[f > 0.0 for f in covered[n:]],
        robot=(rx, ry, robot.theta),
        room=(state.width, state.depth),
    )


def _coverage(rows: list[tuple[float, float, float, float]], n: int) -> list[float]:
    """Fraction of each row's angular extent behind nearer people (the first n rows).

    numpy screens all (target, occluder) pairs for angular overlap at once; the
    few pairs that overlap get an exact interval union in Python.
    """
    a = np.array(rows)
    d = np.maximum(a[:, 2], 1e-9)
    unit = a[:, :2] / d[:, None]
    half = a[:, 3]
    cos_between = unit @ unit[:n].T  # (targets, occluders)
    # Half-widths are <= pi/2, so their sum stays in [0, pi] where cos is monotonic.
    reach = np.cos(half[:, None] + half[:n])
    targets, occluders = np.nonzero((cos_between > reach) & (d[:n] < d[:, None]))
    covered = [0.0] * len(rows)
    spans: dict[int, list[tuple[float, float]]] = {}
    for i, j in zip(targets.tolist(), occluders.tolist(), strict=True):
        xi, yi, _, hi = rows[i]
        xj, yj, _, hj = rows[j]
        rel = math.atan2(xi * yj - yi * xj, xi * xj + yi * yj)  # bearing of j seen from i's
        lo, hi_ = max(rel - hj, -hi), min(rel + hj, hi)
        if hi == 0.0:  # a point: hidden when strictly inside the occluder's extent
            if abs(rel) < hj:
                spans[i] = [(0.0, 1.0)]
        elif hi_ > lo:
            spans.setdefault(i, []).append((lo, hi_))
    for i, intervals in spans.items():
        width = 2 * rows[i][3]
        if width == 0.0:
            covered[i] = 1.0
            continue
        total, end = 0.0, -math.inf
        for lo, hi_ in sorted(intervals):
            if hi_ > end:
                total += hi_ - max(lo, end)
                end = hi_
        covered[i] = min(total / width, 1.0)
    return covered


def _random_points(
    rng: np.random.Generator,
    count: int,
    scene: Scene,
    r_min: float,
    r_max: float,
    half_fov: float,
) -> list[tuple[float, float]]:
    """`count` points uniform (by area) in an annular wedge of the robot frame,
    inside the room; fewer if the wedge barely meets the room."""
    x, y, theta = scene.robot
    width, depth = scene.room
    c, s = math.cos(theta), math.sin(theta)
    kept: list[tuple[float, float]] = []
    for _ in range(8):  # almost always one round; bounded if the robot is outside the room
        for u, w in rng.random((_FP_OVERSAMPLE * count + 2, 2)).tolist():
            r = math.sqrt(r_min**2 + u * (r_max**2 - r_min**2))
            a = (2 * w - 1) * half_fov
            lx, ly = r * math.cos(a), r * math.sin(a)
            wx, wy = x + c * lx - s * ly, y + s * lx + c * ly
            if 0.0 <= wx <= width and 0.0 <= wy <= depth:
                kept.append((lx, ly))
                if len(kept) == count:
                    return kept
    return kept


def _finish(
    rng: np.random.Generator,
    points: list[tuple[float, float, float]],
    looks: list[list[float]] | None = None,
) -> list[Detection]:
    """Detections in a random order, confidences clipped to [0, 1]; `looks`: a
    descriptor per point (the RGB-D detector's), else none."""
    order = rng.permutation(len(points)).tolist() if len(points) > 1 else list(range(len(points)))
    return [
        Detection(
            x=points[k][0],
            y=points[k][1],
            confidence=min(max(points[k][2], 0.0), 1.0),
            appearance=None if looks is None else looks[k],
        )
        for k in order
    ]


# -- laser ------------------------------------------------------------------


class LaserDetector:
    """A 360° leg-detector-style people detector on a 2D laser scan."""

    def __init__(self, config: LaserConfig | None = None, seed: Seed = 0) -> None:
        self.config = config or LaserConfig()
        self.rng = np.random.default_rng(seed)

    def reseed(self, seed: Seed) -> None:
        self.rng = np.random.default_rng(seed)

    def detect(self, state: WorldState, scene: Scene | None = None) -> list[Detection]:
        """People (and false positives) of one scan, in the robot frame."""
        cfg, rng = self.config, self.rng
        scene = scene or scene_of(state)
        n = len(scene.people_dist)
        lo, hi = cfg.range_min, cfg.range_max
        draw = rng.random(n + len(scene.clutter_dist)).tolist()
        # (x, y, sigma, mean confidence) of each true or clutter detection.
        found = [
            (scene.people_x[i], scene.people_y[i], cfg.sigma, cfg.confidence_person)
            for i, d in enumerate(scene.people_dist)
            if lo <= d <= hi
            and scene.people_covered[i] < cfg.occlusion_fraction
            and draw[i] >= cfg.miss_prob
        ]
        found += [
            (scene.clutter_x[k], scene.clutter_y[k], cfg.clutter_sigma, cfg.confidence_clutter)
            for k, d in enumerate(scene.clutter_dist)
            if lo <= d <= hi and not scene.clutter_hidden[k] and draw[n + k] < cfg.clutter_prob
        ]
        count = int(rng.poisson(cfg.fp_rate))
        spurious = _random_points(rng, count, scene, lo, hi, math.pi) if count else []
        z = rng.standard_normal(3 * len(found) + len(spurious)).tolist()
        points = []
        for k, (x, y, sigma, conf) in enumerate(found):
            x, y = x + sigma * z[3 * k], y + sigma * z[3 * k + 1]
            if lo <= math.hypot(x, y) <= hi:
                points.append((x, y, conf + cfg.confidence_sigma * z[3 * k + 2]))
        base = 3 * len(found)
        points += [
            (x, y, cfg.confidence_random + cfg.confidence_sigma * z[base + k])
            for k, (x, y) in enumerate(spurious)
        ]
        return _finish(rng, points)


# -- RGB-D ------------------------------------------------------------------


class RgbdDetector:
    """An RGB-D camera's people detector: narrow FOV ahead, short range, depth noise ∝ d²."""

    def __init__(self, config: RgbdConfig | None = None, seed: Seed = 0) -> None:
        self.config = config or RgbdConfig()
        self.rng = np.random.default_rng(seed)
        self.half_fov = math.radians(self.config.fov_deg) / 2
        self._cos_half_fov = math.cos(self.half_fov)

    def reseed(self, seed: Seed) -> None:
        self.rng = np.random.default_rng(seed)

    def sigma(self, depth: float) -> tuple[float, float]:
        """(radial σ, lateral σ) at a depth: depth error grows with d², bearing error does not."""
        cfg = self.config
        return cfg.sigma_base + cfg.sigma_quad * depth * depth, cfg.sigma_base

    def in_view(self, x: float, y: float) -> bool:
        """A robot-frame point in the FOV wedge and depth range."""
        d = math.hypot(x, y)
        cfg = self.config
        # |bearing| <= half FOV  <=>  cos(bearing) = x / d >= cos(half FOV), for FOV <= 360°.
        return cfg.range_min <= d <= cfg.range_max and x >= self._cos_half_fov * d

    def detect(
        self,
        state: WorldState,
        scene: Scene | None = None,
        appearance: AppearanceModel | None = None,
    ) -> list[Detection]:
        """People in the camera's view (and rare false positives), in the robot frame;
        with `appearance`, each with a descriptor of how they look."""
        cfg, rng = self.config, self.rng
        scene = scene or scene_of(state)
        lo, hi, cos_fov = cfg.range_min, cfg.range_max, self._cos_half_fov
        draw = rng.random(len(scene.people_dist)).tolist()
        seen = [
            i
            for i, d in enumerate(scene.people_dist)
            if lo <= d <= hi
            and scene.people_x[i] >= cos_fov * d
            and scene.people_covered[i] < cfg.occlusion_fraction
            and draw[i] >= cfg.miss_prob
        ]
        count = int(rng.poisson(cfg.fp_rate))
        spurious = _random_points(rng, count, scene, lo, hi, self.half_fov) if count else []
        z = rng.standard_normal(3 * len(seen) + len(spurious)).tolist()
        points = []
        looks: list[list[float]] = []
        for k, i in enumerate(seen):
            x, y, d = scene.people_x[i], scene.people_y[i], scene.people_dist[i]
            person = state.people[i]
            ux, uy = x / d, y / d
            radial, lateral = self.sigma(d)
            # Noise along the ray (depth) and across it (bearing), back to x, y.
            dr, dt = radial * z[3 * k], lateral * z[3 * k + 1]
            x, y = x + ux * dr - uy * dt, y + uy * dr + ux * dt
            if self.in_view(x, y):
                points.append((x, y, cfg.confidence_person + cfg.confidence_sigma * z[3 * k + 2]))
                if appearance is not None:
                    covered = scene.people_covered[i]
                    looks.append(appearance.observe(person.id, person.x, person.y, d, covered))
        base = 3 * len(seen)
        for k, (x, y) in enumerate(spurious):
            if self.in_view(x, y):
                points.append((x, y, cfg.confidence_random + cfg.confidence_sigma * z[base + k]))
                if appearance is not None:
                    looks.append(appearance.spurious())
        return _finish(rng, points, looks if appearance is not None else None)


# -- odometry ---------------------------------------------------------------


class OdometrySensor:
    """Wheel odometry: integrates noisy increments of the true motion in the odom frame.

    The odom frame is the robot's pose at `reset`. Each update takes the true
    motion since the last one (chord length and rotation, in the previous robot
    frame) and corrupts it with per-reset systematic errors (distance and
    rotation scale, a curvature bias) and random-walk noise whose variance is
    proportional to the distance and rotation travelled (so the drift does not
    depend on the step size). Standing still adds no error.
    """

    def __init__(self, config: OdometryConfig | None = None, seed: Seed = 0) -> None:
        self.config = config or OdometryConfig()
        self.rng = np.random.default_rng(seed)
        self._last: tuple[float, float, float] | None = None
        self.pose = (0.0, 0.0, 0.0)
        self._scale = (1.0, 1.0, 0.0)

    def reseed(self, seed: Seed) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, state: WorldState) -> None:
        """Start a new odom frame at the robot's current pose; draw new calibration errors."""
        cfg = self.config
        r = state.robot
        self._last = (r.x, r.y, r.theta)
        self.pose = (0.0, 0.0, 0.0)
        draw = self.rng.normal(0.0, 1.0, 3)
        self._scale = (
            1.0 + cfg.scale_sigma * float(draw[0]),
            1.0 + cfg.rotation_scale_sigma * float(draw[1]),
            cfg.heading_bias_sigma * float(draw[2]),
        )

    def update(self, state: WorldState, dt: float) -> tuple[float, float, float, float, float]:
        """(x, y, theta, v, omega) in the odom frame after the motion since the last call."""
        if self._last is None:
            log.debug("odometry updated before reset: resetting at the current pose")
            self.reset(state)
        assert self._last is not None
        cfg = self.config
        r = state.robot
        lx, ly, lt = self._last
        self._last = (r.x, r.y, r.theta)
        c, s = math.cos(lt), math.sin(lt)
        dx = c * (r.x - lx) + s * (r.y - ly)
        dy = -s * (r.x - lx) + c * (r.y - ly)
        turn = wrap_angle(r.theta - lt)
        chord = math.hypot(dx, dy)
        if chord > 0.0 and dx < 0.0:  # driving backwards: a negative chord, direction flipped
            chord, direction = -chord, math.atan2(-dy, -dx)
        else:
            direction = math.atan2(dy, dx) if chord > 0.0 else turn / 2
        scale, rot_scale, bias = self._scale
        noise = self.rng.normal(0.0, 1.0, 2)
        dist = abs(chord)
        chord_m = scale * chord + cfg.distance_noise * math.sqrt(dist) * float(noise[0])
        turn_sigma = math.sqrt(
            cfg.rotation_noise**2 * abs(turn) + cfg.rotation_noise_per_distance**2 * dist
        )
        turn_m = rot_scale * turn + bias * chord + turn_sigma * float(noise[1])
        # The chord turns with the measured rotation (half of it, as on an arc).
        direction_m = direction + (turn_m - turn) / 2
        ox, oy, ot = self.pose
        ox += chord_m * math.cos(ot + direction_m)
        oy += chord_m * math.sin(ot + direction_m)
        ot = wrap_angle(ot + turn_m)
        self.pose = (ox, oy, ot)
        if dt > 0:
            return ox, oy, ot, chord_m / dt, turn_m / dt
        return ox, oy, ot, 0.0, 0.0


# -- the suite --------------------------------------------------------------


class SensorSuite:
    """Laser, RGB-D and odometry of one robot, with one independent random stream each."""

    def __init__(self, config: SensorConfig | None = None, seed: Seed = 0) -> None:
        self.config = config or SensorConfig()
        laser, rgbd, odom, looks = self._streams(seed)
        self.laser = LaserDetector(self.config.laser, laser)
        self.rgbd = RgbdDetector(self.config.rgbd, rgbd)
        self.odom = OdometrySensor(self.config.odom, odom)
        self.appearance = AppearanceModel(self.config.appearance, looks)

    @staticmethod
    def _streams(seed: Seed) -> list[np.random.SeedSequence]:
        # Explicit spawn keys, not SeedSequence.spawn(): spawning mutates the parent,
        # so the same SeedSequence passed twice would give different streams.
        base = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        return [
            np.random.SeedSequence(base.entropy, spawn_key=(*base.spawn_key, i)) for i in range(4)
        ]

    def reseed(self, seed: Seed) -> None:
        laser, rgbd, odom, looks = self._streams(seed)
        self.laser.reseed(laser)
        self.rgbd.reseed(rgbd)
        self.odom.reseed(odom)
        self.appearance.reseed(looks)

    def reset(self, state: WorldState) -> None:
        """A new episode: the odom frame starts at the robot's pose; new clothes and lights."""
        self.odom.reset(state)
        self.appearance.reset(state)

    def detect(self, state: WorldState) -> tuple[list[Detection], list[Detection]]:
        """(laser, rgbd) detections of one frame, sharing one pass over the scene."""
        scene = scene_of(state)
        looks = self.appearance if self.config.appearance.enabled else None
        return self.laser.detect(state, scene), self.rgbd.detect(state, scene, looks)

    def odometry(self, state: WorldState, dt: float) -> tuple[float, float, float, float, float]:
        return self.odom.update(state, dt)
