"""`telesocial collect`: demonstration datasets from the lockstep runner, as MCAP.

Default sizes are the DBSoC paper's: 27,311 steps of group interaction and
43,512 of following (10 Hz, about two hours of data in all).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from evaluation.perception import PERCEPTIONS
from services.sim.state import TASKS, Task
from telesocial.config import ConfigError, load_file, to_dict, with_overrides

if TYPE_CHECKING:  # the simulation imports numpy and more: only when collecting
    from evaluation.lockstep import RunSummary
    from services.sim.stepper import SimConfig

#: Steps per task in the paper's datasets.
PAPER_STEPS: dict[str, int] = {"group": 27_311, "follow": 43_512, "approach": 6_000}


def add_collect_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASKS, required=True)
    parser.add_argument(
        "--steps", type=int, default=None, help="ticks to record (default: the paper's size)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True, help="output .mcap file")
    parser.add_argument("--config", type=Path, help="SimConfig overrides, JSON or YAML")
    parser.add_argument(
        "--wizard-rate",
        type=float,
        default=None,
        help="Wizard-of-Oz bad actions per minute (default: the pilot config's)",
    )
    parser.add_argument(
        "--perception",
        choices=PERCEPTIONS,
        default="ground_truth",
        help="what makes perception/tracks: truth, the Kalman tracker, or its naive baseline",
    )
    parser.add_argument("--robot", default="robot", help="key prefix of the channels")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def sim_config(path: Path | None, wizard_rate: float | None) -> SimConfig:
    from services.sim.stepper import SimConfig

    config = load_file(SimConfig, path) if path else SimConfig()
    if wizard_rate is not None:
        config = with_overrides(config, {"pilot": {"wizard_rate": wizard_rate}})
    return config


def collect(
    task: Task,
    steps: int,
    seed: int,
    out: Path,
    *,
    config: SimConfig | None = None,
    robot: str = "robot",
    progress: bool = True,
    perception: str = "ground_truth",
    command: str = "",
) -> RunSummary:
    """Record `steps` ticks of `task` to `out`; returns the run's summary.

    `perception` names the module that makes perception/tracks (evaluation/perception.PERCEPTIONS);
    `command` is the command line to record as the file's origin (with the source revision).
    """
    from evaluation.lockstep import LockstepRunner, make_perception
    from schemas.mcap_io import McapWriter
    from services.sim.stepper import SimConfig
    from telesocial.provenance import source_revision

    config = config or SimConfig()
    out.parent.mkdir(parents=True, exist_ok=True)
    metadata = {
        "task": task,
        "seed": str(seed),
        "steps": str(steps),
        "driver": "pilot",
        "perception": perception,
        "sim_config": json.dumps(to_dict(config), sort_keys=True),
        "command": command,
        "source_revision": source_revision(),
    }

    def report(summary: RunSummary) -> None:
        pct = 100.0 * summary.steps / steps
        print(
            f"collect {task}: {summary.steps}/{steps} steps ({pct:.0f}%), "
            f"{summary.episodes} episodes, {summary.speedup:.0f}x real time",
            file=sys.stderr,
            flush=True,
        )

    with McapWriter(out, robot=robot, metadata=metadata) as writer:
        runner = LockstepRunner(
            task, seed=seed, config=config, perception=make_perception(perception), writer=writer
        )
        summary = runner.run(steps, progress=report if progress else None)
        writer.add_metadata(
            "telesocial.collect.summary", {k: str(v) for k, v in summary.as_dict().items()}
        )
    return summary


def collect_main(ns: argparse.Namespace) -> int:
    try:
        config = sim_config(ns.config, ns.wizard_rate)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"telesocial collect: {exc}", file=sys.stderr)
        return 2
    steps = ns.steps if ns.steps is not None else PAPER_STEPS[ns.task]
    if steps <= 0:
        print("telesocial collect: --steps must be > 0", file=sys.stderr)
        return 2
    summary = collect(
        ns.task,
        steps,
        ns.seed,
        ns.out,
        config=config,
        robot=ns.robot,
        progress=not ns.quiet,
        perception=getattr(ns, "perception", "ground_truth"),
        command=getattr(ns, "command_line", ""),
    )
    info = summary.as_dict()
    print(
        f"collect {ns.task}: wrote {ns.out} — {info['steps']} steps, {info['episodes']} episodes, "
        f"{info['sim_seconds']} s simulated in {info['wall_seconds']} s "
        f"({info['speedup']}x real time), {info['collisions']} collision steps, "
        f"{sum(summary.messages.values())} messages"
    )
    return 0
