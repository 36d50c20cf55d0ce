"""The expert-quality evaluation over many seeds, in parallel, with one summary.

    .venv/bin/python -m evaluation.expert_sweep --task follow --seeds 0-127 \
        [--episodes 50] [--jobs N] [--json OUT.json] [--set KEY=VALUE ...]

One seed's 50 episodes (`evaluation.expert_quality --seed S`) pass or fail on a few
rare events: a follow episode out of sensor range for more than 2 s happens in well
under 1% of episodes. A rate needs many seeds; this runs them on every core, prints a
line per seed as it finishes, and ends with the pooled figures: how many seeds pass
each check, the episodes that broke a per-episode limit, and the range of every
per-seed figure. The per-seed reports are the same as expert_quality's (`--json`
keeps them all). Exit status 0 only if every seed passes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from evaluation.expert_quality import (
    FOLLOW_MAX_OUT_OF_RANGE,
    add_pilot_overrides,
    evaluate,
    parse_overrides,
)
from services.sim.expert import PilotConfig
from services.sim.state import TASKS, Task
from telesocial.config import from_dict, with_overrides

#: Per-seed summary figures that are counts: pooled as sums, not as ranges.
COUNTS = ("episodes", "steps", "collisions", "furniture_contacts", "episodes_out_over_2s")


def parse_seeds(text: str) -> list[int]:
    """'0-127', '3', or a comma-separated mix of both ('0-3,8,10-11'), in order given."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        low, dash, high = part.partition("-")
        try:
            if dash:
                first, last = int(low), int(high)
                if last < first:
                    raise ValueError
                seeds.extend(range(first, last + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"bad seed range {part!r}: use N, N-M (M >= N) or a list") from None
    return seeds


def _one_seed(args: tuple[Sequence[Task], int, int, PilotConfig]) -> dict[str, Any]:
    tasks, episodes, seed, config = args
    # Which process made it: the sweep's parallelism is a fact the report shows.
    return {**evaluate(tasks, episodes, seed, config, progress=False), "worker_pid": os.getpid()}


def pool(tasks: Sequence[Task], reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Pooled figures per task over per-seed reports (from `evaluate`)."""
    out: dict[str, Any] = {"seeds": len(reports)}
    for task in tasks:
        summaries = [r[task]["summary"] for r in reports]
        checks: dict[str, int] = {}
        for s in summaries:
            for name, ok in s["checks"].items():
                checks[name] = checks.get(name, 0) + int(ok)
        figures: dict[str, Any] = {}
        for key, value in summaries[0].items():
            if key in ("checks", "pass") or not isinstance(value, int | float):
                continue
            values = [s[key] for s in summaries]
            figures[key] = sum(values) if key in COUNTS else [min(values), max(values)]
        entry: dict[str, Any] = {
            "seeds_passing": sum(int(s["pass"]) for s in summaries),
            "checks_passing": checks,
            "figures": figures,
        }
        if task == "follow":
            entry["episodes_out_over_2s"] = [
                {"seed": r["seed"], "episode": e["episode"], "s": e["longest_out_of_range_s"]}
                for r in reports
                for e in r["follow"]["episodes"]
                if e["longest_out_of_range_s"] > FOLLOW_MAX_OUT_OF_RANGE
            ]
        out[task] = entry
    return out


def _seed_line(task: Task, report: dict[str, Any]) -> str:
    s = report[task]["summary"]
    failed = [name for name, ok in s["checks"].items() if not ok]
    extra = f" out>2s {s['episodes_out_over_2s']}" if task == "follow" else ""
    verdict = "PASS" if s["pass"] else "FAIL: " + ", ".join(failed)
    return f"[seed {report['seed']} {task}] collisions {s['collisions']}{extra} {verdict}"


def text(tasks: Sequence[Task], pooled: dict[str, Any], episodes: int) -> str:
    """The pooled figures as lines a person reads."""
    n = pooled["seeds"]
    lines = []
    for task in tasks:
        p = pooled[task]
        lines.append(f"{task}: {p['seeds_passing']} of {n} seeds pass every check")
        for name, count in p["checks_passing"].items():
            lines.append(f"  {name}: {count} of {n} seeds")
        for key, value in p["figures"].items():
            shown = value if key in COUNTS else f"{value[0]:g} to {value[1]:g} (per seed)"
            lines.append(f"  {key}: {shown}")
        if task == "follow":
            bad = p["episodes_out_over_2s"]
            total = n * episodes
            line = f"  episodes out of range > 2 s: {len(bad)} of {total}"
            line += f" ({100 * len(bad) / max(1, total):.2f}%)"
            if bad:
                line += ": " + " ".join(f"{b['seed']}:{b['episode']} ({b['s']} s)" for b in bad)
            lines.append(line)
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--task", choices=[*TASKS, "all"], default="follow", help="which task's expert (follow)"
    )
    parser.add_argument("--seeds", default="0-63", help="N-M, N, or a list of both (0-63)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes per seed (50)")
    parser.add_argument(
        "--jobs", type=int, default=os.cpu_count() or 1, help="processes (every core)"
    )
    parser.add_argument("--json", type=Path, help="write the pooled and per-seed reports here")
    add_pilot_overrides(parser)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as err:
        parser.error(str(err))
    if args.episodes < 1 or args.jobs < 1:
        parser.error("--episodes and --jobs must be at least 1")
    config = with_overrides(from_dict(PilotConfig, {}), parse_overrides(args.set))
    tasks: list[Task] = list(TASKS) if args.task == "all" else [args.task]
    started = time.perf_counter()
    reports: list[dict[str, Any]] = []
    jobs = [(tasks, args.episodes, seed, config) for seed in seeds]
    with ProcessPoolExecutor(max_workers=min(args.jobs, len(seeds))) as executor:
        for done, report in enumerate(executor.map(_one_seed, jobs), start=1):
            reports.append(report)
            for task in tasks:
                print(f"({done}/{len(seeds)}) {_seed_line(task, report)}", file=sys.stderr)
    pooled = pool(tasks, reports)
    wall = round(time.perf_counter() - started, 1)
    passed = all(pooled[t]["seeds_passing"] == len(seeds) for t in tasks)
    print(text(tasks, pooled, args.episodes))
    verdict = "PASS" if passed else "FAIL"
    print(f"\n{verdict}: {len(seeds)} seeds x {args.episodes} episodes ({wall} s)")
    if not passed and "follow" in tasks:
        # The strict check fails a whole seed for one episode: say what is known.
        print(
            "  (known: the follow expert leaves sensor range for more than 2 s in about 1 "
            "episode in 800 (16 of 12800 over seeds 0-255 at 88c580d, "
            "results/sim/follow_out_of_range.md); a FAIL from that alone is the known rate, "
            "a higher count is news)"
        )
    if args.json:
        from telesocial.provenance import command_line, made

        record = made(command_line(argv, "python -m evaluation.expert_sweep"))
        body = {**record, "seeds": seeds, "episodes": args.episodes, "pooled": pooled}
        body["reports"] = reports
        args.json.write_text(json.dumps(body, indent=2, default=str))
    return 0 if passed else 1


if __name__ == "__main__":
    sys.exit(main())
