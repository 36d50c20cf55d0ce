"""services/sim/appearance.py: the RGB-D detector's descriptors: who looks like whom."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.sim.appearance import AppearanceConfig, AppearanceModel
from services.sim.sensors import RgbdConfig, SensorConfig, SensorSuite
from services.sim.state import Person, RobotState, WorldState
from telesocial.config import ConfigError

QUIET = RgbdConfig(miss_prob=0.0, fp_rate=0.0)


def room(people: list[tuple[float, float]]) -> WorldState:
    """People spread in front of a robot at (1, 5) facing +x, none hiding another."""
    return WorldState(
        t=0.0,
        robot=RobotState(1.0, 5.0, 0.0),
        people=[Person(id=i, x=x, y=y) for i, (x, y) in enumerate(people)],
    )


def cosine_distance(a: list[float], b: list[float]) -> float:
    return 1.0 - float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))


def test_camera_detections_carry_a_unit_descriptor_and_laser_ones_none() -> None:
    suite = SensorSuite(SensorConfig(rgbd=QUIET), seed=3)
    state = room([(3.0, 5.0), (3.5, 6.0)])
    suite.reset(state)
    laser, rgbd = suite.detect(state)
    assert laser and all(d.appearance is None for d in laser)
    assert len(rgbd) == 2
    for d in rgbd:
        assert d.appearance is not None and len(d.appearance) == 8
        assert math.isclose(np.linalg.norm(d.appearance), 1.0, abs_tol=0.01)


def test_one_person_looks_alike_from_frame_to_frame_two_people_mostly_do_not() -> None:
    """Same person, frames apart: close; different people: far, except the ones dressed alike."""
    cfg = AppearanceConfig(lights=0)
    same, other = [], []
    for seed in range(40):
        model = AppearanceModel(cfg, seed)
        model.reset(room([(3.0, 5.0), (3.0, 6.0)]))
        a1, a2 = (model.observe(0, 3.0, 5.0, 2.0, 0.0) for _ in range(2))
        b = model.observe(1, 3.0, 6.0, 2.2, 0.0)
        same.append(cosine_distance(a1, a2))
        other.append(cosine_distance(a1, b))
    assert np.median(same) < 0.1
    assert max(same) < 0.3
    assert np.median(other) > 0.5
    # similar_prob = 0.25: some pairs are dressed alike, and then look as alike as one person.
    alike = sum(d < 0.2 for d in other)
    assert 3 <= alike <= 20


def test_lights_change_how_a_person_looks_as_they_walk() -> None:
    cfg = AppearanceConfig(sigma=0.0, occlusion_sigma=0.0, lights=3, lighting=0.6)
    model = AppearanceModel(cfg, 7)
    model.reset(room([(3.0, 5.0)]))
    near_light = model._lights[0]
    lit = model.observe(0, *near_light, 2.0, 0.0)
    dark = model.observe(0, -50.0, -50.0, 2.0, 0.0)  # far from every light: the true clothes
    assert cosine_distance(dark, model.clothes[0].tolist()) < 1e-4
    assert cosine_distance(lit, dark) > 0.02


def test_noise_grows_with_depth_and_with_occlusion() -> None:
    model = AppearanceModel(AppearanceConfig(lights=0), 11)
    model.reset(room([(3.0, 5.0)]))
    true = model.clothes[0].tolist()

    def spread(depth: float, covered: float) -> float:
        return float(
            np.mean(
                [cosine_distance(model.observe(0, 3, 5, depth, covered), true) for _ in range(200)]
            )
        )

    assert spread(4.5, 0.0) > 1.5 * spread(0.5, 0.0)
    assert spread(1.0, 0.6) > 3 * spread(1.0, 0.0)


def test_descriptors_do_not_move_any_other_reading() -> None:
    """Their own random stream: with descriptors off, every position and score is the same."""
    state = room([(3.0, 5.0), (3.5, 6.0), (2.5, 4.0)])
    on = SensorSuite(SensorConfig(), seed=5)
    off = SensorSuite(SensorConfig(appearance=AppearanceConfig(enabled=False)), seed=5)
    for suite in (on, off):
        suite.reset(state)
    for _ in range(20):
        (l1, r1), (l2, r2) = on.detect(state), off.detect(state)
        assert [(d.x, d.y, d.confidence) for d in l1] == [(d.x, d.y, d.confidence) for d in l2]
        assert [(d.x, d.y, d.confidence) for d in r1] == [(d.x, d.y, d.confidence) for d in r2]
        assert all(d.appearance is None for d in r2)


def test_same_seed_same_descriptors() -> None:
    state = room([(3.0, 5.0), (3.5, 6.0)])
    runs = []
    for _ in range(2):
        suite = SensorSuite(SensorConfig(), seed=9)
        suite.reset(state)
        runs.append([[d.appearance for d in suite.detect(state)[1]] for _ in range(5)])
    assert runs[0] == runs[1]


@pytest.mark.parametrize(
    "override", [{"dims": 1}, {"sigma": -0.1}, {"similar_prob": 1.5}, {"light_radius": 0.0}]
)
def test_bad_appearance_config_is_refused(override: dict) -> None:
    with pytest.raises(ConfigError):
        AppearanceConfig(**override)
