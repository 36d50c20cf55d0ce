"""The social score ranks known degradations of the expert in order, in closed loop.

A score that cannot put the expert above the expert made worse on purpose cannot be
trusted to rank policies (issue: "a social score that is checked"). Each driver runs
the same episodes (the Kalman tracker in the loop); the score is compared by its
mean over them. The formula was chosen on seed 100 (docs/SOCIAL_SCORE.md); this
test runs seed 200, which no choice looked at. The orders asserted:

- the expert above each of its degradations, on both tasks;
- within a family, more is worse: noise σ 0.1 above σ 0.3, delay 0.5 s above 1.5 s;
- a random walk below every degradation;
- on group, the hard-coded controller at least half a point below the expert (its
  goal distance is 1.6 m against the expert's 1.1).

Noise against delay is not asserted: which of σ 0.3 noise and a 0.5 s lag is
worse is a question for human raters (docs/SOCIAL_SCORE.md).
"""

from __future__ import annotations

import itertools
import statistics

import pytest

from evaluation.closed_loop import EpisodeKey, Job, run_jobs

EPISODES = 8
SEED = 200
FAMILIES = (
    ("expert", "expert:noise=0.1", "expert:noise=0.3"),
    ("expert", "expert:delay=0.5", "expert:delay=1.5"),
)


def _scores(task: str, drivers: list[str]) -> dict[str, float]:
    keys = tuple(EpisodeKey(SEED, e) for e in range(EPISODES))
    jobs = [Job(task, d, keys, perception="tracker", batch=EPISODES) for d in drivers]  # type: ignore[arg-type]
    results = run_jobs(jobs, workers=1)
    by: dict[str, list[float]] = {}
    for r in results:
        by.setdefault(r.driver, []).append(r.metrics["social_score"])
    assert all(len(v) == EPISODES for v in by.values())
    return {d: statistics.mean(v) for d, v in by.items()}


@pytest.mark.parametrize("task", ["group", "follow"])
def test_score_ranks_the_expert_its_degradations_and_a_random_walk(task: str) -> None:
    drivers = sorted({d for family in FAMILIES for d in family} | {"random"})
    if task == "group":
        drivers.append("hardcoded")
    score = _scores(task, drivers)
    shown = ", ".join(f"{d} {s:.2f}" for d, s in sorted(score.items(), key=lambda x: -x[1]))
    for family in FAMILIES:
        ordered = [score[d] for d in family]
        assert all(a > b for a, b in itertools.pairwise(ordered)), f"{task}: {family}: {shown}"
    worst = min(score[d] for family in FAMILIES for d in family)
    assert score["random"] < worst, f"{task}: random walk not last: {shown}"
    if task == "group":
        assert score["expert"] - score["hardcoded"] >= 0.5, f"group: {shown}"
