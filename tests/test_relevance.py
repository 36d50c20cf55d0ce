"""The feature-relevance study: features, labels, stumps and visitors on known answers."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from evaluation.relevance.analysis import evaluate, load_trajectories, stump_importance
from evaluation.relevance.features import FeatureConfig, raw_features, trailing_mean
from evaluation.relevance.labels import labels
from evaluation.relevance.protocol import collect, plan
from schemas.messages import Header, PersonTruth, Pose, SimTruth
from services.sim.visitor import PERSONALITIES, SimulatedVisitor, VisitorConfig

EXACT = FeatureConfig(sigma_s=0.0)


def test_features_of_a_straight_approach() -> None:
    """Robot at 0.5 m/s along x towards a person at x = 5 who faces it."""
    t = np.arange(40) * 0.1
    robot = np.stack([0.5 * t, np.zeros_like(t), np.zeros_like(t)], axis=1)
    people = np.tile([[5.0, 0.0, math.pi]], (40, 1, 1))
    f = raw_features(robot, people, EXACT)
    np.testing.assert_allclose(f[:, 0], 5.0 - 0.5 * t)  # f1 distance
    np.testing.assert_allclose(f[:, 1], -0.5)  # f2 closing at 0.5 m/s
    np.testing.assert_allclose(f[:, 2], math.pi)  # f3 facing each other's way
    np.testing.assert_allclose(f[:, 3], 0.0, atol=1e-12)  # f4 straight ahead
    np.testing.assert_allclose(f[:, 4], 0.5)  # f5
    np.testing.assert_allclose(f[:, 5], 0.0)  # f6
    # The default Gaussian smoothing keeps a straight line straight away from the ends.
    smooth = raw_features(robot, people)
    np.testing.assert_allclose(smooth[10:-10, 1], -0.5, atol=1e-9)  # 4σ of 2 ticks in


def test_features_turning_and_the_closest_person_switching() -> None:
    t = np.arange(30) * 0.1
    robot = np.stack([np.zeros_like(t), np.zeros_like(t), 0.3 * t], axis=1)
    # Person 0 walks away along +x from 1 m; person 1 stands at (0, 2): closest from 2 m on.
    people = np.stack(
        [
            np.stack([1.0 + 0.5 * t, np.zeros_like(t), np.zeros_like(t)], axis=1),
            np.tile([0.0, 2.0, 0.0], (30, 1)),
        ],
        axis=1,
    )
    f = raw_features(robot, people, EXACT)
    np.testing.assert_allclose(f[1:-1, 5], 0.3)  # f6
    before, after = f[5], f[25]  # person 0 at 1.25 m, then person 1 at 2 m (0 is at 2.25)
    assert before[0] == pytest.approx(1.25) and before[1] == pytest.approx(0.5)
    assert after[0] == pytest.approx(2.0) and after[1] == pytest.approx(0.0, abs=1e-9)
    # f4 for person 1 at bearing 90° while the robot has turned 0.3 t rad.
    assert after[3] == pytest.approx(abs(math.pi / 2 - 0.3 * t[25]))


def test_trailing_moving_average() -> None:
    x = np.array([0.0, 0.0, 10.0, 10.0, 10.0, 10.0])
    np.testing.assert_allclose(trailing_mean(x, 2), [0, 0, 5, 10, 10, 10])
    np.testing.assert_allclose(trailing_mean(x, 10), np.cumsum(x) / np.arange(1, 7))


def test_labels_held_and_extended() -> None:
    stamps = np.round(np.arange(31) * 0.1, 3)
    held, extended = labels(stamps, [(1.0, True), (2.0, False), (2.8, True)])
    assert [round(s, 1) for s in stamps[held == 1]] == [
        *(round(1.0 + 0.1 * i, 1) for i in range(10)),
        2.8,
        2.9,
        3.0,
    ]  # the unreleased press holds to the end
    assert extended[5] == 1 and extended[4] == 0  # 0.5 s before the press, not 0.4
    assert extended[15] == 1 and extended[21] == 0  # held, then nothing after the release
    assert (extended >= held).all()
    held2, _ = labels(stamps, [(1.0, True), (1.2, True), (2.0, False), (2.5, False)])
    assert held2.sum() == 10  # a second press while down, and a stray release, change nothing


def test_stump_importance_finds_the_feature_that_decides() -> None:
    from sklearn.ensemble import AdaBoostClassifier
    from sklearn.tree import DecisionTreeClassifier

    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 3))
    y = (x[:, 1] > 0.3).astype(int)
    model = AdaBoostClassifier(estimator=DecisionTreeClassifier(max_depth=1), n_estimators=30)
    model.fit(x, y)
    importance = stump_importance(model, ["a", "b", "c"])
    assert max(importance, key=importance.get) == "b" and importance["b"] > 0.9
    assert sum(importance.values()) == pytest.approx(1.0)


def _truth(t: float, gap_m: float, v: float = 0.2) -> SimTruth:
    """The robot at the origin, a confederate `gap_m` from its body (0.55 m of radii)."""
    return SimTruth(
        header=Header(stamp=t),
        task="approach",
        robot=Pose(x=0.0, y=0.0, theta=0.0),
        robot_v=v,
        people=[
            PersonTruth(id=1, x=10.0, y=0.0, role="target"),
            PersonTruth(id=2, x=0.0, y=0.55 + gap_m, role="confederate"),
        ],
        target_id=1,
    )


def _presses(visitor: SimulatedVisitor, gaps: list[float]) -> list[tuple[float, bool]]:
    out = []
    for i, g in enumerate(gaps):
        for m in visitor.observe(_truth(round(i * 0.1, 3), g)):
            out.append((round(m.header.stamp, 3), m.pressed))
    return out


def test_visitor_delay_hold_release_and_misses() -> None:
    # Too close (gap 0.2 m) from 1.0 s to 3.9 s; comfortable before and after.
    gaps = [2.0] * 10 + [0.2] * 30 + [2.0] * 20
    base = dict(rules=("too_close",), comfort_gap=0.45, false_per_min=0.0, miss=0.0)
    exact = VisitorConfig(delay_s=(0.5, 0.5), release_lag_s=(0.3, 0.3), **base)
    assert _presses(SimulatedVisitor(exact), gaps) == [(1.5, True), (4.3, False)]
    never = VisitorConfig(**{**base, "miss": 1.0})
    assert _presses(SimulatedVisitor(never), gaps) == []
    # Delays drawn in their range, over many stretches.
    ranged = VisitorConfig(delay_s=(0.3, 1.0), **base)
    delays = []
    for seed in range(30):
        first = _presses(SimulatedVisitor(ranged, seed=seed), gaps)[0][0]
        delays.append(first - 1.0)
    assert 0.3 - 1e-9 <= min(delays) and max(delays) <= 1.0 + 0.1 and np.std(delays) > 0.1
    # Presses on good behaviour at about the configured rate (12 a minute over 10 minutes).
    chatty = VisitorConfig(**{**base, "false_per_min": 12.0, "false_hold_s": (0.2, 0.2)})
    n = sum(p for _, p in _presses(SimulatedVisitor(chatty, seed=1), [2.0] * 6000))
    assert 80 <= n <= 160
    with pytest.raises(ValueError):
        VisitorConfig(rules=("rude",))


def test_protocol_plan_covers_configurations_and_layouts() -> None:
    executions = plan(4)
    assert len(executions) == 48
    for s in range(1, 5):
        mine = [e for e in executions if e.session == s]
        assert sorted((e.configuration, e.layout) for e in mine) == sorted(
            [(c, lay) for c in (1, 2, 3) for lay in ("near", "far")] * 2
        )
        assert len({e.visitor for e in mine}) == 1
    assert len({e.visitor for e in executions}) == 4


@pytest.fixture(scope="module")
def known(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("known")
    collect(1, out, visitors=("known-distance",))
    return out


def test_a_known_rule_ranks_its_feature_first(known: Path) -> None:
    """The known-distance visitor presses on closeness alone: f1 must lead, and the
    trajectories carry their tags."""
    trajectories = load_trajectories(sorted(known.rglob("*.mcap")))
    assert len(trajectories) == 24
    assert {t.tags["type"] for t in trajectories} == {"go", "return"}
    assert {t.tags["configuration"] for t in trajectories} == {1, 2, 3}
    result = evaluate(trajectories, "F1*", mode="trajectories")
    importance = result["summary"]["importance"]
    assert max(importance, key=importance.get) == "f1", importance
    assert result["summary"]["balanced_accuracy"]["mean"] > 0.8


def test_a_random_visitor_gives_chance(tmp_path: Path) -> None:
    collect(1, tmp_path, visitors=("random",), seed=3)
    trajectories = load_trajectories(sorted(tmp_path.rglob("*.mcap")))
    scores = [
        evaluate(trajectories, "F1*", mode="trajectories", splits=4, seed=s)["summary"][
            "balanced_accuracy"
        ]["mean"]
        for s in range(2)
    ]
    assert all(abs(s - 0.5) <= 0.05 for s in scores), scores


def test_analyze_cli_writes_tables(known: Path, tmp_path: Path, capsys) -> None:
    from telesocial.cli import main

    args = ["relevance", "analyze", "--data", str(known), "--out", str(tmp_path)]
    assert main([*args, "--splits", "2", "--stumps", "10"]) == 0
    text = (tmp_path / "tables.md").read_text()
    assert "> command:" in text and "## The paper's claims, here" in text
    assert "| F2* |" in text
    assert (
        main(["relevance", "analyze", "--data", str(tmp_path / "none"), "--out", str(tmp_path)])
        == 2
    )
    assert "no MCAP recordings" in capsys.readouterr().err
    assert set(PERSONALITIES) >= {"strict", "relaxed", "proxemic", "kinetic", "random"}
