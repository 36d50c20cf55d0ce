"""Re-score trial episodes with the current `social_score`, beside the score they carry.

Every other metric of an episode is stored in `episodes.jsonl`; the score is a
formula over them (evaluation/social_metrics.py), so a change of formula needs no
re-run, only this:

    python -m evaluation.rescore results/social_score/design-group/episodes.jsonl ...

prints, per task and driver (best first), the score the file carries, the
current score with its 95 % bootstrap CI, and the task's main metric. Files of
one task are pooled (a trial split over several runs of the same seed).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

from evaluation.social_metrics import social_score
from evaluation.trial import bootstrap_ci

MAIN_METRIC = {"group": "goal_distance_settled_m", "follow": "lost", "approach": "goal_reached"}


def read_rows(paths: list[Path]) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """{task: {driver: [episode rows]}}; a line that does not parse is an error naming it."""
    out: dict[str, dict[str, list[dict[str, Any]]]] = defaultdict(lambda: defaultdict(list))
    for path in paths:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            if not line.strip():
                continue
            try:
                row = json.loads(line)
                out[row["task"]][row["driver"]].append(row)
            except (ValueError, KeyError) as exc:
                raise ValueError(f"{path}:{number}: not an episode row ({exc})") from None
    return out


def rescored(task: str, row: dict[str, Any]) -> float:
    metrics = {k: (math.nan if v is None else v) for k, v in row.items()}
    return social_score(task, metrics)


def table(task: str, drivers: dict[str, list[dict[str, Any]]]) -> list[str]:
    key = MAIN_METRIC.get(task, "social_score")
    n = sorted({len(rows) for rows in drivers.values()})
    lines = [
        f"{task}: {'/'.join(map(str, n))} episodes per driver",
        "",
        f"| driver | score carried | score now [95 % CI] | {key} |",
        "|---|---|---|---|",
    ]
    scored = {d: [rescored(task, r) for r in rows] for d, rows in drivers.items()}
    for driver in sorted(scored, key=lambda d: -statistics.mean(scored[d])):
        rows = drivers[driver]
        mean, low, high = bootstrap_ci(scored[driver])
        carried = statistics.mean(r["social_score"] for r in rows)
        main = [r[key] for r in rows if r.get(key) is not None]
        shown = f"{statistics.mean(main):.3f}" if main else "—"
        lines.append(f"| {driver} | {carried:.2f} | {mean:.2f} [{low:.2f}, {high:.2f}] | {shown} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluation.rescore", description=__doc__)
    parser.add_argument("files", nargs="+", type=Path, help="trial episodes.jsonl files")
    ns = parser.parse_args(argv)
    try:
        tasks = read_rows(ns.files)
    except (OSError, ValueError) as exc:
        print(f"rescore: {exc}", file=sys.stderr)
        return 2
    for task, drivers in tasks.items():
        print("\n".join(table(task, drivers)) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
