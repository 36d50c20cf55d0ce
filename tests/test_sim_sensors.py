"""services/sim/sensors.py: detector statistics, limits, occlusion, clutter, odometry drift."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from schemas.codec import encode
from schemas.messages import Detections, Header
from services.sim.sensors import (
    LaserConfig,
    LaserDetector,
    OdometryConfig,
    OdometrySensor,
    RgbdConfig,
    RgbdDetector,
    SensorConfig,
    SensorSuite,
    scene_of,
)
from services.sim.state import Person, RobotState, WorldState, to_robot_frame
from telesocial.config import ConfigError, from_dict, with_overrides
from tests.helpers import LOADED

#: A robot away from the walls, turned so that robot and world frames differ.
ROBOT = (5.0, 5.0, 0.6)
QUIET_LASER = LaserConfig(miss_prob=0.0, clutter_prob=0.0, fp_rate=0.0)
QUIET_RGBD = RgbdConfig(miss_prob=0.0, fp_rate=0.0)


def place(rho: float, phi: float, robot: tuple[float, float, float] = ROBOT) -> tuple[float, float]:
    """The world point at range rho, bearing phi from the robot."""
    x, y, theta = robot
    return x + rho * math.cos(theta + phi), y + rho * math.sin(theta + phi)


def world(
    people: list[tuple[float, float]] = (),  # type: ignore[assignment]
    clutter: list[tuple[float, float]] = (),  # type: ignore[assignment]
    robot: tuple[float, float, float] = ROBOT,
) -> WorldState:
    return WorldState(
        t=0.0,
        robot=RobotState(*robot),
        people=[Person(id=i, x=x, y=y) for i, (x, y) in enumerate(people)],
        clutter=list(clutter),
    )


def xy(detections: list) -> np.ndarray:
    return np.array([(d.x, d.y) for d in detections]).reshape(-1, 2)


def frames(detector: LaserDetector | RgbdDetector, state: WorldState, n: int) -> list[list]:
    return [detector.detect(state) for _ in range(n)]


# -- laser --------------------------------------------------------------------


def test_laser_noise_is_unbiased_with_the_configured_sigma() -> None:
    state = world([place(3.0, 0.8)])
    truth = to_robot_frame(state.robot, *place(3.0, 0.8))
    laser = LaserDetector(QUIET_LASER, seed=1)
    points = np.concatenate([xy(f) for f in frames(laser, state, 3000)])
    assert len(points) == 3000  # no misses, no false positives
    n = len(points)
    assert np.allclose(points.mean(axis=0), truth, atol=4 * 0.05 / math.sqrt(n))
    assert np.allclose(points.std(axis=0), 0.05, rtol=0.08)


def test_laser_miss_rate_and_confidences() -> None:
    state = world([place(2.0, 0.0), place(4.0, 2.0)])
    laser = LaserDetector(LaserConfig(miss_prob=0.2, clutter_prob=0.0, fp_rate=0.0), seed=2)
    detections = [d for f in frames(laser, state, 2000) for d in f]
    rate = 1 - len(detections) / 4000
    assert abs(rate - 0.2) < 4 * math.sqrt(0.2 * 0.8 / 4000)
    confidence = np.array([d.confidence for d in detections])
    assert confidence.min() >= 0.0 and confidence.max() <= 1.0
    assert abs(confidence.mean() - 0.75) < 0.02


def test_laser_range_limit() -> None:
    # Diagonal of a big room so that 8.5 m fits inside it.
    robot = (1.0, 1.0, 0.0)
    state = world([place(7.8, 0.3, robot), place(8.3, 0.9, robot)], robot=robot)
    state.width = state.depth = 12.0
    laser = LaserDetector(LaserConfig(miss_prob=0.0, clutter_prob=0.0, fp_rate=0.0, sigma=0.0))
    for f in frames(laser, state, 50):
        assert len(f) == 1
        assert math.hypot(f[0].x, f[0].y) == pytest.approx(7.8)
    # With noise and false positives nothing ever lands beyond the range.
    noisy = LaserDetector(LaserConfig(fp_rate=2.0, sigma=0.3), seed=3)
    points = np.concatenate([xy(f) for f in frames(noisy, state, 500)])
    assert np.hypot(points[:, 0], points[:, 1]).max() <= 8.0


def test_a_person_exactly_behind_another_is_hidden() -> None:
    near, far, aside = place(2.0, 0.1), place(4.0, 0.1), place(4.0, 0.1 + 0.25)
    state = world([near, far, aside])
    scene = scene_of(state)
    assert scene.people_covered[0] == 0.0
    assert scene.people_covered[1] == 1.0
    # Bearing 0.25 rad off: the near disc (half-width asin(0.25/2) = 0.125) misses
    # the far one (half-width 0.063) entirely.
    assert scene.people_covered[2] == 0.0
    truth = np.array([to_robot_frame(state.robot, *q) for q in (near, far, aside)])
    for detector in (LaserDetector(QUIET_LASER), RgbdDetector(QUIET_RGBD)):
        for f in frames(detector, state, 200):
            points = xy(f)
            nearest = np.linalg.norm(points[:, None] - truth[None], axis=2).argmin(axis=1)
            assert sorted(nearest.tolist()) == [0, 2]


def test_partial_occlusion_fraction_is_exact() -> None:
    # Two equal discs seen at the same range, overlapping by half a width in angle.
    state = world([place(3.0, 0.0), place(3.01, math.asin(0.25 / 3.01))])
    covered = scene_of(state).people_covered
    # Disc 1's half-width h ~ asin(0.25/3.01); it is offset by h from disc 0, which has
    # half-width ~h: disc 0 covers [-h, h] of disc 1's [0, 2h] relative extent: 1/2.
    assert covered[1] == pytest.approx(0.5, abs=0.01)
    assert covered[0] == 0.0  # nobody is nearer than disc 0


def test_clutter_false_positives_near_clutter_points_at_the_rate() -> None:
    clutter = [place(1.5, a) for a in (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)]
    state = world(clutter=clutter)
    local = np.array([to_robot_frame(state.robot, *c) for c in clutter])
    laser = LaserDetector(LaserConfig(fp_rate=0.0), seed=4)
    n = 3000
    detections = np.concatenate([xy(f) for f in frames(laser, state, n)])
    distance = np.linalg.norm(detections[:, None, :] - local[None], axis=2)
    nearest = distance.min(axis=1)
    assert nearest.max() < 0.02 * 6  # within 6 sigma of a leg
    per_leg = np.bincount(distance.argmin(axis=1), minlength=6) / n
    assert np.all(np.abs(per_leg - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n))
    assert abs(np.mean([d.confidence for f in frames(laser, state, 500) for d in f]) - 0.55) < 0.03


def test_clutter_behind_a_person_is_hidden() -> None:
    state = world(people=[place(1.5, 0.0)], clutter=[place(3.0, 0.0), place(3.0, 1.5)])
    assert scene_of(state).clutter_hidden == [True, False]
    laser = LaserDetector(LaserConfig(clutter_prob=1.0, fp_rate=0.0, miss_prob=0.0))
    for f in frames(laser, state, 50):
        assert len(f) == 2  # the person and the visible leg


def test_random_false_positives_rate_inside_room_and_range() -> None:
    robot = (0.5, 0.5, 2.0)  # a corner: most of the 8 m disc is outside the room
    state = world(robot=robot)
    laser = LaserDetector(LaserConfig(fp_rate=0.5), seed=5)
    n = 4000
    counts = [len(f) for f in frames(laser, state, n)]
    assert abs(np.mean(counts) - 0.5) < 4 * math.sqrt(0.5 / n)
    points = np.concatenate([xy(f) for f in frames(laser, state, 500)])
    c, s = math.cos(robot[2]), math.sin(robot[2])
    wx = robot[0] + c * points[:, 0] - s * points[:, 1]
    wy = robot[1] + s * points[:, 0] + c * points[:, 1]
    assert wx.min() >= 0 and wx.max() <= 10 and wy.min() >= 0 and wy.max() <= 10
    assert np.hypot(points[:, 0], points[:, 1]).max() <= 8.0


# -- RGB-D --------------------------------------------------------------------


def test_rgbd_noise_grows_with_depth_along_the_ray() -> None:
    phi = math.radians(15)
    state = world([place(3.0, phi)])
    rgbd = RgbdDetector(QUIET_RGBD, seed=6)
    points = np.concatenate([xy(f) for f in frames(rgbd, state, 3000)])
    assert len(points) == 3000
    radial = points @ np.array([math.cos(phi), math.sin(phi)])
    lateral = points @ np.array([-math.sin(phi), math.cos(phi)])
    assert radial.mean() == pytest.approx(3.0, abs=0.01)
    assert radial.std() == pytest.approx(0.02 + 0.006 * 9, rel=0.08)
    assert lateral.std() == pytest.approx(0.02, rel=0.08)
    near = RgbdDetector(QUIET_RGBD, seed=6)
    close = np.concatenate([xy(f) for f in frames(near, world([place(1.0, phi)]), 1000)])
    assert (close @ np.array([math.cos(phi), math.sin(phi)])).std() < radial.std() / 2


def test_rgbd_field_of_view_and_range() -> None:
    half = math.radians(29)
    inside = [place(2.0, 0.9 * half), place(1.0, -0.8 * half), place(4.3, 0.0)]
    outside = [place(2.0, 1.2 * half), place(0.4, 0.0), place(4.8, 0.1), place(2.0, math.pi)]
    rgbd = RgbdDetector(RgbdConfig(miss_prob=0.0, fp_rate=0.0, sigma_base=0.0, sigma_quad=0.0))
    # One person at a time: someone at 0.4 m would hide a wide cone behind them.
    for person in inside:
        assert len(rgbd.detect(world([person]))) == 1
    for person in outside:
        assert rgbd.detect(world([person])) == []
    # With heavy noise and many false positives, still nothing outside the wedge.
    rng = np.random.default_rng(7)
    noisy = RgbdDetector(RgbdConfig(fp_rate=3.0, sigma_base=0.2, sigma_quad=0.05), seed=8)
    total = 0
    for _ in range(300):
        people = [place(rng.uniform(0.3, 6), rng.uniform(-1, 1)) for _ in range(8)]
        points = xy(noisy.detect(world(people)))
        total += len(points)
        if len(points):
            r = np.hypot(points[:, 0], points[:, 1])
            assert r.min() >= 0.5 and r.max() <= 4.5
            assert np.abs(np.arctan2(points[:, 1], points[:, 0])).max() <= half + 1e-12
    assert total > 300


def test_rgbd_sees_no_clutter_and_few_false_positives() -> None:
    state = world(clutter=[place(1.5, 0.0), place(2.0, 0.1)])
    rgbd = RgbdDetector(seed=9)
    n = 5000
    count = sum(len(f) for f in frames(rgbd, state, n))
    assert count / n == pytest.approx(0.02, abs=4 * math.sqrt(0.02 / n))


# -- odometry -----------------------------------------------------------------


def drive(
    sensor: OdometrySensor, commands: list[tuple[float, float]], dt: float = 0.1
) -> tuple[list[tuple[float, ...]], list[tuple[float, float, float]]]:
    """Integrate a unicycle from ROBOT; odometry readings and truth poses."""
    x, y, theta = ROBOT
    state = world(robot=ROBOT)
    sensor.reset(state)
    readings, poses = [], []
    for v, w in commands:
        x += v * dt * math.cos(theta + w * dt / 2)
        y += v * dt * math.sin(theta + w * dt / 2)
        theta += w * dt
        state.robot = RobotState(x, y, theta, v, w)
        readings.append(sensor.update(state, dt))
        poses.append((x, y, theta))
    return readings, poses


def in_start_frame(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y = to_robot_frame(RobotState(*ROBOT), pose[0], pose[1])
    return x, y, math.remainder(pose[2] - ROBOT[2], 2 * math.pi)


ZERO_ODOM = OdometryConfig(
    scale_sigma=0.0,
    rotation_scale_sigma=0.0,
    heading_bias_sigma=0.0,
    distance_noise=0.0,
    rotation_noise=0.0,
    rotation_noise_per_distance=0.0,
)


def test_odometry_without_noise_is_the_truth_in_the_start_frame() -> None:
    commands = [(0.5, 0.3)] * 40 + [(-0.3, -0.5)] * 30 + [(0.0, 1.0)] * 10 + [(0.4, 0.0)] * 20
    readings, poses = drive(OdometrySensor(ZERO_ODOM, seed=1), commands)
    for (ox, oy, ot, v, w), pose, (cv, cw) in zip(readings, poses, commands, strict=True):
        tx, ty, tt = in_start_frame(pose)
        assert (ox, oy) == pytest.approx((tx, ty), abs=1e-9)
        assert math.remainder(ot - tt, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
        assert w == pytest.approx(cw, abs=1e-9)
        # The chord of an arc is a hair shorter than the arc.
        assert v == pytest.approx(cv, rel=1e-3)


def test_odometry_drift_grows_with_distance_and_not_at_rest() -> None:
    errors: dict[int, list[float]] = {50: [], 200: []}
    for seed in range(40):
        readings, poses = drive(OdometrySensor(seed=seed), [(0.5, 0.1)] * 200)
        for k in errors:
            ox, oy, _, _, _ = readings[k - 1]
            tx, ty, _ = in_start_frame(poses[k - 1])
            errors[k].append(math.hypot(ox - tx, oy - ty))
    rms = {k: math.sqrt(np.mean(np.square(e))) for k, e in errors.items()}
    assert rms[50] > 0.0
    assert rms[200] > 2 * rms[50]  # 4x the distance; systematic parts grow faster than sqrt
    readings, _ = drive(OdometrySensor(seed=3), [(0.0, 0.0)] * 50)
    assert all(r == (0.0, 0.0, 0.0, 0.0, 0.0) for r in readings)


def test_odometry_update_before_reset_starts_at_the_current_pose() -> None:
    sensor = OdometrySensor(seed=0)
    assert sensor.update(world(), 0.1)[:3] == (0.0, 0.0, 0.0)


# -- determinism, config, suite, speed ------------------------------------------


def busy_world() -> WorldState:
    rng = np.random.default_rng(11)
    people = [(float(rng.uniform(1, 9)), float(rng.uniform(1, 9))) for _ in range(10)]
    clutter = [(float(rng.uniform(0, 10)), float(rng.uniform(0, 10))) for _ in range(6)]
    return world(people, clutter)


def run_suite(seed: int, steps: int = 30) -> list:
    suite = SensorSuite(seed=seed)
    state = busy_world()
    suite.reset(state)
    out = []
    for k in range(steps):
        state.robot = RobotState(5.0 + 0.05 * k, 5.0, 0.6 + 0.02 * k)
        out.append((suite.detect(state), suite.odometry(state, 0.1)))
    return out


def test_same_seed_same_readings_and_reseed_restarts() -> None:
    assert run_suite(5) == run_suite(5)
    assert run_suite(5) != run_suite(6)
    suite = SensorSuite(seed=5)
    state = busy_world()
    first = [suite.detect(state) for _ in range(5)]
    suite.reseed(5)
    assert [suite.detect(state) for _ in range(5)] == first
    # Streams are independent: a different RGB-D config leaves the laser as it was.
    other = SensorSuite(SensorConfig(rgbd=RgbdConfig(fp_rate=1.0)), seed=5)
    assert [other.detect(state)[0] for _ in range(5)] == [f[0] for f in first]


def test_detections_make_valid_messages() -> None:
    laser, rgbd = SensorSuite(seed=1).detect(busy_world())
    for sensor, found in (("laser", laser), ("rgbd", rgbd)):
        encode(Detections(header=Header(stamp=1.0), sensor=sensor, detections=found))


def test_bad_config_raises_config_error() -> None:
    with pytest.raises(ConfigError, match="sigma"):
        LaserConfig(sigma=-0.1)
    with pytest.raises(ConfigError, match="miss_prob"):
        RgbdConfig(miss_prob=1.5)
    with pytest.raises(ConfigError, match="range_max"):
        RgbdConfig(range_min=3.0, range_max=2.0)
    with pytest.raises(ConfigError, match="distance_noise"):
        OdometryConfig(distance_noise=-1.0)
    with pytest.raises(ConfigError, match=r"laser\.range"):
        from_dict(SensorConfig, {"laser": {"range": 3.0}})
    with pytest.raises(ConfigError, match=r"laser\.sigma"):
        from_dict(SensorConfig, {"laser": {"sigma": "big"}})
    with pytest.raises(ConfigError, match="fov_deg"):
        with_overrides(SensorConfig(), {"rgbd": {"fov_deg": 0.0}})
    tuned = with_overrides(SensorConfig(), {"laser": {"fp_rate": 0.5}})
    assert tuned.laser.fp_rate == 0.5 and tuned.rgbd == RgbdConfig()


def test_both_detectors_are_fast() -> None:
    """The budget is 0.25 ms for both detectors; assert 4x that, times what a loaded
    machine needs (bench/lockstep_speed.py measures the sensors' share of a tick)."""
    suite = SensorSuite(seed=0)
    state = busy_world()
    for _ in range(200):
        suite.detect(state)
    n = 2000
    start = time.perf_counter()
    for _ in range(n):
        suite.detect(state)
    per_call = (time.perf_counter() - start) / n
    assert per_call < 1e-3 * LOADED
