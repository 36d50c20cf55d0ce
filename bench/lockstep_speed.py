"""Lockstep speed: how many times faster than real time the simulated robot runs on one core.

Measured side by side in one run, per task:
- core: world + sensors + expert pilot (the issue's figure; target ≥ 100x);
- full: the whole lockstep runner (plus ground-truth perception and MCAP writing
  to memory), i.e. what `telesocial collect` costs.
Run: .venv/bin/python bench/lockstep_speed.py [--steps N]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import time

from evaluation.lockstep import LockstepRunner
from schemas.mcap_io import McapWriter
from services.sim.state import TASKS
from services.sim.stepper import SimStepper


def core_speed(task: str, steps: int, seed: int) -> tuple[float, float]:
    """World + sensors + expert, no messages kept: (x real time, µs per step)."""
    sim = SimStepper(task, seed=seed)  # type: ignore[arg-type]
    started = time.perf_counter()
    for _ in range(steps):
        sim.observe()
        twist, _ = sim.pilot_act()
        sim.advance(twist.v, twist.omega)
        if sim.done:
            sim.new_episode()
    wall = time.perf_counter() - started
    return steps * sim.world.config.dt / wall, wall / steps * 1e6


def full_speed(task: str, steps: int, seed: int) -> tuple[float, float]:
    with McapWriter(io.BytesIO()) as writer:
        runner = LockstepRunner(task, seed=seed, writer=writer)  # type: ignore[arg-type]
        summary = runner.run(steps)
    return summary.speedup, summary.wall_seconds / steps * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seed", type=int, default=0)
    ns = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    results = {}
    print(f"{'task':<10}{'core x':>10}{'core µs':>10}{'full x':>10}{'full µs':>10}")
    for task in TASKS:
        core_x, core_us = core_speed(task, ns.steps, ns.seed)
        full_x, full_us = full_speed(task, ns.steps, ns.seed)
        results[task] = {"core_x": core_x, "core_us": core_us, "full_x": full_x, "full_us": full_us}
        print(f"{task:<10}{core_x:>10.0f}{core_us:>10.0f}{full_x:>10.0f}{full_us:>10.0f}")
    print(json.dumps({"steps": ns.steps, **results}))


if __name__ == "__main__":
    main()
