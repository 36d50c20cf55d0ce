"""Closed-loop DBSoC episodes per second: the sequential runner vs batched and parallel.

    .venv/bin/python bench/closed_loop_speed.py [--task group] [--episodes 16]

Side by side in one run, on the same episodes (the Kalman tracker in the loop,
full-length episodes, torch one thread per process, imports and the policy load
warmed up before any runner is timed):
- sequential: one episode after another, `policy.act` per tick (batch 1, one process);
- batched: 16 episodes stepped together, one forward pass per tick, one process;
- batched + parallel: the same over both cores (`trial`'s default).
The metrics of all three are compared too. Per step the batched forward pass
equals `act` to float rounding (1e-5, tests/test_closed_loop.py); over a whole
60 s episode a last-bit difference can grow (a tracker association or a limiter
threshold goes the other way), so an episode's metrics can differ while their
means over episodes agree. The deterministic drivers (expert, hard-coded, GBR)
give the same metrics exactly.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from evaluation.closed_loop import EpisodeKey, Job, run_jobs

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="group", choices=("group", "follow"))
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=200)
    parser.add_argument("--batch", type=int, default=16)
    args = parser.parse_args()
    driver = f"dbsoc@{ROOT}/models/dbsoc-{args.task}"
    keys = tuple(EpisodeKey(args.seed, e) for e in range(args.episodes))
    runs = {
        "sequential": dict(batch=1, workers=1),
        "batched": dict(batch=args.batch, workers=1),
        "batched + 2 processes": dict(batch=args.batch, workers=2),
    }
    results = {}
    # One tick first, untimed: torch, scipy (the tracker's filterpy) and the policy load
    # once per process, ~2.5 s that would otherwise be charged to whichever runner came
    # first (sequential) and flatter the others' ratios.
    run_jobs([Job(args.task, driver, keys[:1], batch=1, max_steps=1)])
    print(f"{args.episodes} closed-loop DBSoC episodes of {args.task}, seed {args.seed}")
    base = None
    for name, cfg in runs.items():
        started = time.perf_counter()
        out = run_jobs(
            [Job(args.task, driver, keys, batch=cfg["batch"])],  # type: ignore[arg-type]
            workers=cfg["workers"],
        )
        wall = time.perf_counter() - started
        rate = len(out) / wall
        base = base or rate
        results[name] = out
        steps = sum(r.metrics["steps"] for r in out)
        print(
            f"  {name:<22} {wall:7.1f} s  {rate:6.2f} episodes/s  {steps / wall:7.0f} ticks/s  "
            f"x{rate / base:.2f}"
        )
    first = results["sequential"]
    for name, out in results.items():
        means = {
            k: sum(r.metrics[k] for r in out) / len(out)
            for k in ("social_score", "goal_distance_m", "pair_distance_m", "min_gap_m")
            if k in out[0].metrics and not math.isnan(out[0].metrics[k])
        }
        shown = ", ".join(f"{k} {v:.3f}" for k, v in means.items())
        print(f"  {name:<22} means over the episodes: {shown}")
    for name, out in results.items():
        worst = 0.0
        for a, b in zip(first, out, strict=True):
            for key, x in a.metrics.items():
                y = b.metrics[key]
                if not (math.isnan(x) and math.isnan(y)):
                    worst = max(worst, abs(x - y) / max(1.0, abs(x)))
        print(f"  {name:<22} largest relative metric difference to sequential: {worst:.2e}")


if __name__ == "__main__":
    main()
