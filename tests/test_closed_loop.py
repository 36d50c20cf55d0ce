"""Closed-loop episodes: same episodes for every driver, batched = sequential, corrections."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from evaluation.closed_loop import (
    EpisodeKey,
    EpisodeSim,
    Job,
    Mixing,
    Takeover,
    episode_file,
    run_jobs,
)
from services.sim.stepper import SimStepper

MODELS = Path(__file__).resolve().parent.parent / "models"


def test_an_episode_depends_only_on_seed_and_number() -> None:
    """Episode 2 started directly is episode 2 reached after running 0 and 1."""
    walked = SimStepper("group", seed=4)
    for _ in range(2):
        while not walked.done:
            cmd, _ = walked.pilot_act()
            walked.advance(cmd.v, cmd.omega)
        walked.new_episode()
    direct = SimStepper("group", seed=4, first_episode=2)
    assert walked.episode == direct.episode == 2
    for _ in range(80):
        a, b = walked.observe().truth, direct.observe().truth
        assert [(p.x, p.y) for p in a.people] == [(p.x, p.y) for p in b.people]
        assert (a.robot.x, a.robot.y) == (b.robot.x, b.robot.y)
        ca, _ = walked.pilot_act()
        cb, _ = direct.pilot_act()
        assert (ca.v, ca.omega) == (cb.v, cb.omega)
        walked.advance(ca.v, ca.omega)
        direct.advance(cb.v, cb.omega)
    with pytest.raises(ValueError):
        SimStepper("group", first_episode=-1)


@pytest.mark.parametrize(
    "driver, tolerance",
    [
        ("expert", 0.0),
        ("hardcoded", 0.0),
        (f"gbr@{MODELS}/gbr-group", 1e-9),
        (f"dbsoc@{MODELS}/dbsoc-group", 1e-3),
        (f"conv@{MODELS}/conv-group", 1e-3),
        (f"lstm@{MODELS}/lstm-group", 1e-3),
    ],
)
def test_batched_runner_gives_the_sequential_metrics(driver: str, tolerance: float) -> None:
    keys = tuple(EpisodeKey(11, e) for e in range(3))
    seq = run_jobs([Job("group", driver, keys, batch=1, max_steps=120)])
    bat = run_jobs([Job("group", driver, keys, batch=3, max_steps=120)])
    assert [(r.seed, r.episode) for r in seq] == [(11, 0), (11, 1), (11, 2)]
    for a, b in zip(seq, bat, strict=True):
        assert a.metrics.keys() == b.metrics.keys()
        for key, x in a.metrics.items():
            y = b.metrics[key]
            if math.isnan(x):
                assert math.isnan(y), key
            else:
                assert y == pytest.approx(x, rel=tolerance, abs=tolerance), key
    # Different episodes are different situations (the comparison above means something).
    assert seq[0].metrics["goal_distance_m"] != seq[1].metrics["goal_distance_m"]


@pytest.mark.parametrize("name", ["dbsoc", "lstm", "conv", "gbr", "hardcoded"])
def test_batch_actor_acts_as_each_policy_alone(name: str) -> None:
    """Interleaved slots, each fed its own sequence: what `act` gives per slot alone."""
    from services.policy.batch import batch_actor
    from services.policy.catalog import load_policy, parse_spec

    spec = name if name == "hardcoded" else f"{name}@{MODELS}/{name}-follow"
    sims = [
        EpisodeSim("follow", EpisodeKey(3, e), driver="x", perception="ground_truth")
        for e in range(3)
    ]
    streams = [[], [], []]
    for _ in range(40):
        for i, sim in enumerate(sims):
            streams[i].append(sim.sense().tracks)
            sim.apply(None)
    actor = batch_actor(load_policy(parse_spec(spec), MODELS), 3)
    batched = np.zeros((3, 40, 2))
    for t in range(40):
        active = [0, 2] if t < 10 else [0, 1, 2]  # slot 1 joins late, reset first
        if t == 10:
            actor.reset(1)
        out = actor.act(active, [streams[i][t - (10 if i == 1 else 0)] for i in active])
        for row, i in enumerate(active):
            batched[i, t] = out[row]
    for i in range(3):
        alone = load_policy(parse_spec(spec), MODELS)
        n = 30 if i == 1 else 40
        start = 10 if i == 1 else 0
        expected = np.array([alone.act(m) for m in streams[i][:n]])
        np.testing.assert_allclose(batched[i, start : start + n], expected, atol=1e-5)


def test_takeovers_label_only_what_the_expert_drove(tmp_path: Path) -> None:
    """Intervention mode: the expert corrects a poor policy; only its ticks are labelled,
    and `train`'s dataset reader reads the rollouts as separate labelled runs."""
    from services.policy.dataset import load_dataset

    keys = tuple(EpisodeKey(21, e) for e in range(2))
    job = Job(
        "follow",
        "hardcoded",
        keys,
        correction=Takeover(),
        labels="expert",
        record_dir=str(tmp_path),
        max_steps=300,
        batch=2,
    )
    results = run_jobs([job])
    assert sum(r.takeovers for r in results) >= 1
    for r in results:
        share = r.metrics["expert_share"]
        assert r.labels == round(share * r.metrics["steps"])
        assert 0.0 < share < 1.0 or r.labels == 0
    files = [episode_file(tmp_path, "hardcoded", k) for k in keys]
    labelled = [f for f, r in zip(files, results, strict=True) if r.labels]
    dataset = load_dataset(labelled)
    labels = sum(r.labels for r in results)
    runs = len(dataset.episodes)
    assert runs >= sum(r.takeovers for r in results if r.labels)
    # A tick next to a labelled one is within the reader's pairing window (0.1 s, one
    # tick, for live jitter): each run may gain the tick on either side of it.
    assert labels <= dataset.steps <= labels + 2 * runs
    assert all(f.seed == "21" for f in dataset.files)


def test_mixing_extremes_and_dagger_labels(tmp_path: Path) -> None:
    keys = (EpisodeKey(5, 0),)
    never = run_jobs([Job("follow", "hardcoded", keys, correction=Mixing(0.0), max_steps=60)])
    always = run_jobs([Job("follow", "hardcoded", keys, correction=Mixing(1.0), max_steps=60)])
    expert = run_jobs([Job("follow", "expert", keys, max_steps=60)])
    plain = run_jobs([Job("follow", "hardcoded", keys, max_steps=60)])
    assert never[0].metrics["expert_share"] == 0.0
    assert always[0].metrics["expert_share"] == 1.0
    # β = 1 is the expert driving; β = 0 is the policy driving.
    assert always[0].metrics["pair_distance_m"] == expert[0].metrics["pair_distance_m"]
    assert never[0].metrics["pair_distance_m"] == plain[0].metrics["pair_distance_m"]
    assert never[0].labels == 60  # dagger labels every visited state
    with pytest.raises(ValueError):
        Mixing(1.5)


def test_parallel_workers_give_the_same_results() -> None:
    keys = tuple(EpisodeKey(8, e) for e in range(4))
    one = run_jobs([Job("group", "hardcoded", keys, max_steps=50)], workers=1)
    two = run_jobs([Job("group", "hardcoded", keys, max_steps=50)], workers=2)
    assert [json.dumps(r.row(), sort_keys=True) for r in one] == [
        json.dumps(r.row(), sort_keys=True) for r in two
    ]


def test_a_workers_failure_is_raised_and_results_come_all() -> None:
    keys = tuple(EpisodeKey(8, e) for e in range(3))
    seen: list[int] = []
    out = run_jobs(
        [Job("group", "hardcoded", keys, max_steps=5)],
        workers=2,
        progress=lambda r: seen.append(r.episode),
    )
    assert sorted(seen) == [r.episode for r in out] == [0, 1, 2]
    with pytest.raises(Exception, match="no-such-policy"):
        run_jobs([Job("group", "no-such-policy", keys, max_steps=5)], workers=2)
