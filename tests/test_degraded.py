"""The known-bad drivers: parsing, and what each does to the expert's command."""

from __future__ import annotations

import numpy as np
import pytest

from evaluation.degraded import Degradation, DegradedPilot, is_expert_driven, parse_degraded
from services.policy.base import LIMITS


def test_specs_parse_and_bad_ones_say_why() -> None:
    assert parse_degraded("expert") is None and parse_degraded("dbsoc@models/x") is None
    assert parse_degraded("expert:noise=0.3") == Degradation(noise=0.3)
    assert parse_degraded("expert:noise=0.1,delay=0.5") == Degradation(noise=0.1, delay_s=0.5)
    assert parse_degraded("random") == Degradation(random_walk=True)
    assert is_expert_driven("expert:delay=0.5") and is_expert_driven("random")
    assert not is_expert_driven("hardcoded")
    with pytest.raises(ValueError, match="options are noise"):
        parse_degraded("expert:speed=2")
    with pytest.raises(ValueError, match="not a number"):
        parse_degraded("expert:noise=lots")
    with pytest.raises(ValueError, match="noise must be"):
        parse_degraded("expert:noise=-1")


def test_delay_replays_the_command_of_that_long_ago() -> None:
    pilot = DegradedPilot(Degradation(delay_s=0.5), dt=0.1, seed=1, episode=0)
    out = [pilot.command(0.1 * k, 0.0) for k in range(10)]
    assert out[:5] == [(0.0, 0.0)] * 5  # nothing has come down the link yet
    assert [round(v, 6) for v, _ in out[5:]] == [0.0, 0.1, 0.2, 0.3, 0.4]


def test_noise_has_the_asked_spread_and_the_same_draws_per_episode() -> None:
    a = DegradedPilot(Degradation(noise=0.3), dt=0.1, seed=3, episode=2)
    b = DegradedPilot(Degradation(noise=0.3), dt=0.1, seed=3, episode=2)
    xa = np.array([a.command(0.5, 0.0) for _ in range(4000)])
    xb = np.array([b.command(0.5, 0.0) for _ in range(4000)])
    assert np.array_equal(xa, xb)
    assert abs(xa[:, 0].std() - 0.3) < 0.02 and abs(xa[:, 0].mean() - 0.5) < 0.02


def test_random_walk_ignores_the_expert_and_stays_in_the_envelope() -> None:
    walk = DegradedPilot(Degradation(random_walk=True), dt=0.1, seed=0, episode=0)
    out = np.array([walk.command(1.0, 1.0) for _ in range(3000)])
    assert out[:, 0].min() >= LIMITS.v_min and out[:, 0].max() <= LIMITS.v_max
    assert np.abs(out[:, 1]).max() <= LIMITS.omega_max
    assert abs(out[:, 0].mean() - 1.0) > 0.2  # it does not follow the expert's (1, 1)
