"""The robustness grid: the tracker and its naive baseline over harder rooms than the default.

`telesocial robustness` runs every cell of

    task (group, follow) × bystanders crossing (0-1, 2-3, 4-5)
    × laser false positives (×1, ×2, ×3) × misses (×1, ×2, ×3) × laser noise (×1, ×2)

for `--episodes` episodes each (108 cells), with the tracker in the loop and
the naive baseline fed the very same sensor frames, odometry and pilot
selections at every tick; both are scored against the truth as `telesocial
eval-tracking` scores them (evaluation/tracking_eval.score: MOTA, IDF1, ID
switches, target accuracy), plus target switches per minute
(evaluation/target_switches.py). Cells run in parallel on every core
(`--jobs`), with a progress bar on stderr.

What the knobs scale (services/sim/sensors.py's defaults × the factor):

- false positives: the laser's random false positives (`laser.fp_rate`) and
  furniture legs taken for people (`laser.clutter_prob`, capped at 1): the legs
  are most of the laser's false positives (results/tracking/acceptance.md), so
  scaling `fp_rate` alone would hardly be a stress;
- misses: both detectors' `miss_prob` (laser 0.05, RGB-D 0.1);
- laser noise: `laser.sigma` (0.05 m). The tracker keeps its own defaults: a
  user who moves to a noisier room does not retune it.

Seeds: the grid runs episodes 0..N-1 of seed GRID_SEED in every cell (common
random numbers: cells differ by their conditions, not by luck). Tuning is done
on TUNING_SEED only, never on the grid's seed.

Results go to `--out` (results/tracking/robustness/ by default): grid.json
(every cell's scores), README.md (the provenance block, the tables and the
heat maps' names), one heat-map PNG per metric (evaluation/robustness_plots.py).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from evaluation.robustness_cells import (
    EPISODE_SECONDS,
    GRID_SEED,
    TASKS,
    TRACKERS,
    TUNING_SEED,
    Cell,
    cells,
    config_for,
)

# -- one cell ---------------------------------------------------------------


class _Both:
    """Lockstep perception: the tracker drives, the naive baseline sees the same inputs."""

    def __init__(self) -> None:
        from services.perception.naive import NaiveTracker
        from services.perception.tracker import Tracker

        self.tracker, self.naive = Tracker(), NaiveTracker()
        self.last_naive: Any = None

    def reset(self) -> None:
        self.tracker.reset()
        self.naive.reset()

    def perceive(self, inputs: Any) -> Any:
        from services.perception.common import pose_of

        pose, scans = pose_of(inputs.odom), (inputs.laser, inputs.rgbd)
        self.last_naive = self.naive.step(inputs.stamp, pose, scans, inputs.selection)
        return self.tracker.step(inputs.stamp, pose, scans, inputs.selection)


def run_cell(cell: Cell, episodes: int, seed: int, seconds: float) -> dict[str, Any]:
    """Run one cell's episodes in lockstep; both trackers' scores, as plain data."""
    from evaluation.lockstep import LockstepRunner
    from evaluation.target_switches import count_switches
    from evaluation.tracking_eval import score

    config = config_for(cell, seconds)
    started = time.perf_counter()
    both = _Both()
    runner = LockstepRunner(cell.task, seed=seed, config=config, perception=both)  # type: ignore[arg-type]
    truths: list[Any] = []
    outputs: dict[str, list[Any]] = {name: [] for name in TRACKERS}
    switches = dict.fromkeys(TRACKERS, 0)
    # How often the pilot's own choice changed: switches a perfect tracker makes too.
    chosen = 0
    for episode in range(episodes):
        if episode:
            runner.sim.new_episode()
        runner.start_episode()
        first = len(truths)
        while not runner.sim.done:
            sensed = runner.sense()
            truths.append(sensed.obs.truth)
            outputs["tracker"].append(sensed.tracks)
            outputs["naive"].append(both.last_naive)
            runner.actuate(sensed, sensed.pilot)
        for name in TRACKERS:
            switches[name] += len(count_switches(outputs[name][first:]))
        targets = [t.target_id for t in truths[first:] if t.target_id is not None]
        chosen += sum(a != b for a, b in itertools.pairwise(targets))
    minutes = len(truths) * config.world.dt / 60.0
    scores = {}
    for name in TRACKERS:
        metrics = score(name, truths, outputs[name], config.sensors).metrics
        metrics["target_switches"] = switches[name]
        metrics["target_switches_per_min"] = round(switches[name] / minutes, 4)
        scores[name] = metrics
    return {
        "cell": asdict(cell),
        "key": cell.key,
        "episodes": episodes,
        "steps": len(truths),
        "seconds": round(time.perf_counter() - started, 2),
        "true_target_changes_per_min": round(chosen / minutes, 4),
        "scores": scores,
    }


def _run(args: tuple[Cell, int, int, float]) -> dict[str, Any]:
    return run_cell(*args)


# -- the grid ---------------------------------------------------------------


def run_grid(
    todo: Sequence[Cell],
    episodes: int,
    seed: int,
    seconds: float,
    jobs: int,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Every cell's result, in `todo`'s order, over `jobs` processes."""
    from concurrent.futures import ProcessPoolExecutor, as_completed

    started = time.perf_counter()
    results: dict[str, dict[str, Any]] = {}

    def show(result: dict[str, Any]) -> None:
        results[result["key"]] = result
        if not progress:
            return
        done, total = len(results), len(todo)
        elapsed = time.perf_counter() - started
        eta = elapsed / done * (total - done)
        bar = "#" * round(30 * done / total)
        print(
            f"\rrobustness: [{bar:<30}] {done}/{total} cells, {elapsed:.0f} s, ~{eta:.0f} s left",
            end="" if done < total else "\n",
            file=sys.stderr,
            flush=True,
        )

    args = [(cell, episodes, seed, seconds) for cell in todo]
    if jobs <= 1:
        for a in args:
            show(_run(a))
    else:
        with ProcessPoolExecutor(jobs) as pool:
            # Heavier cells (more people) first, so no straggler is left at the end.
            order = sorted(args, key=lambda a: -a[0].bystanders[0])
            for future in as_completed([pool.submit(_run, a) for a in order]):
                show(future.result())
    return [results[cell.key] for cell in todo]


def add_robustness_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=10, help="episodes per cell")
    parser.add_argument("--seed", type=int, default=GRID_SEED)
    parser.add_argument("--seconds", type=float, default=EPISODE_SECONDS, help="episode length")
    parser.add_argument("--tasks", default=",".join(TASKS))
    parser.add_argument("--jobs", type=int, default=0, help="processes (default: every core)")
    parser.add_argument("--out", type=Path, default=Path("results/tracking/robustness"))
    parser.add_argument(
        "--before",
        type=Path,
        help="an earlier grid.json to set side by side with this one in README.md",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def robustness_main(ns: argparse.Namespace) -> int:
    import json
    import os

    from evaluation.robustness_report import write_report
    from telesocial.provenance import made

    if ns.episodes < 1 or not math.isfinite(ns.seconds) or ns.seconds <= 0:
        print("telesocial robustness: --episodes and --seconds must be positive", file=sys.stderr)
        return 2
    tasks = [t for t in str(ns.tasks).split(",") if t]
    if not tasks or set(tasks) - set(TASKS):
        print(f"telesocial robustness: --tasks must be some of {TASKS}", file=sys.stderr)
        return 2
    if ns.seed == TUNING_SEED:
        print(f"telesocial robustness: seed {TUNING_SEED} is the tuning seed", file=sys.stderr)
    jobs = ns.jobs or os.cpu_count() or 1
    command = getattr(ns, "command_line", None) or "telesocial robustness"
    record = made(command)
    results = run_grid(cells(tasks), ns.episodes, ns.seed, ns.seconds, jobs, not ns.quiet)
    grid = {
        **record,
        "seed": ns.seed,
        "tuning_seed": TUNING_SEED,
        "episodes": ns.episodes,
        "episode_seconds": ns.seconds,
        "cells": results,
    }
    before = json.loads(ns.before.read_text()) if ns.before else None
    write_report(grid, ns.out, before)
    print(f"robustness: {len(results)} cells; results in {ns.out}/README.md")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    from telesocial.provenance import command_line

    parser = argparse.ArgumentParser(description="The robustness grid (see the docstring)")
    add_robustness_args(parser)
    ns = parser.parse_args(argv)
    ns.command_line = command_line(argv, "python -m evaluation.robustness")
    return robustness_main(ns)


if __name__ == "__main__":
    sys.exit(main())
