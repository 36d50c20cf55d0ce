"""`telesocial trial`: every driver on the same closed-loop episodes, judged by social metrics.

    telesocial trial --task follow --policies expert,hardcoded,dbsoc@models/dbsoc-follow \\
        --episodes 50 --seed 100 --perception tracker --out results/closed_loop/follow

Episodes are (seed, 0 … N−1) of `--seed`: the same people, noise and pilot for
every driver (evaluation/closed_loop.py). A learned policy's manifest names the
collections it was trained on; a trial seed among theirs would judge it on
episodes it learned from, so it is refused (`--allow-training-seeds` runs it and
flags every row of that policy).

Every seed belongs to one of three sets (telesocial/seed_sets.py): training,
validation (every choice) and test (the reported table, read once). The summary
says which. A seed of the training set is refused like a policy's own training
seed. `--headline` refuses anything but a test seed, and every read of a test
seed is appended to the ledger (`--ledger`, default
results/test-seed-reads.jsonl); a seed read before for the same task is named
in the summary with its earlier reads, so a second look shows in the result.

Writes to `--out`:
- `episodes.jsonl`: one line per (driver, episode) with every metric
  (evaluation/social_metrics.py);
- `summary.json` / `summary.md`: per driver, the mean and a 95 % bootstrap
  confidence interval of each metric (2000 resamples of episodes, seeded);
- `boxplots.png`: one box per driver for the main metrics (the shape of the
  DBSoC paper's Fig. 6);
- with `--record`, `episodes/<driver>-s<seed>-e<episode>.mcap`: every
  episode as a recording `render` and `train` read.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.closed_loop import (
    EpisodeKey,
    EpisodeResult,
    Job,
    default_workers,
    run_jobs,
)
from evaluation.degraded import is_expert_driven, parse_degraded
from services.sim.state import TASKS
from telesocial.errors import TelesocialError
from telesocial.provenance import command_line, made, markdown_block, source_revision
from telesocial.seed_sets import DEFAULT_LEDGER, SeedSetError, TestLedger, seed_set

#: The metrics every task's summary table shows after its own.
_COMMON = (
    "target_in_camera",
    "min_gap_m",
    "intimate_s",
    "collisions",
    "alpha_mean",
    "interventions",
)
#: The metrics a summary table shows first, per task (every metric is in the JSON).
HEADLINE: dict[str, tuple[str, ...]] = {
    "group": (
        "social_score",
        "goal_distance_m",
        "goal_distance_settled_m",
        "rho_error_m",
        "facing_error_deg",
        "settle_time_s",
        *_COMMON,
    ),
    "follow": (
        "social_score",
        "pair_distance_m",
        "pair_distance_std_m",
        "in_band",
        "lost",
        "lateral_offset_m",
        *_COMMON,
    ),
    "approach": (
        "social_score",
        "goal_reached",
        "passed_between",
        "confederate_min_gap_m",
        *_COMMON,
    ),
}
BOXES: dict[str, tuple[str, ...]] = {
    "group": ("social_score", "goal_distance_m", "facing_error_deg", "min_gap_m"),
    "follow": ("social_score", "pair_distance_m", "lost", "min_gap_m"),
    "approach": ("social_score", "confederate_min_gap_m", "min_gap_m", "alpha_mean"),
}


class TrialError(TelesocialError, ValueError):
    """A trial that cannot run as asked (the message says why)."""


def bootstrap_ci(
    values: Sequence[float], *, resamples: int = 2000, level: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """(mean, low, high): the mean and its percentile bootstrap interval; nan if empty."""
    x = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    if len(x) == 0:
        return math.nan, math.nan, math.nan
    if len(x) == 1:
        return float(x[0]), float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    tail = (1.0 - level) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return float(x.mean()), float(low), float(high)


_SEED_FLAG = re.compile(r"--seed[= ](\d+)")


def training_seeds(manifest: dict[str, Any]) -> set[int]:
    """The run seeds of the episodes an artifact was trained on (from its dataset's
    commands: `collect --seed S`, default 0; `dagger ... --seed S`)."""
    seeds: set[int] = set()
    for entry in manifest.get("dataset", {}).get("files", []):
        command = str(entry.get("command", ""))
        found = _SEED_FLAG.findall(command)
        if found:
            seeds.update(int(s) for s in found)
        elif "collect" in command:
            seeds.add(0)  # collect's default seed
        recorded = str(entry.get("seed", ""))
        if recorded.isdigit():  # the file's own metadata: a rollout or a collection
            seeds.add(int(recorded))
    return seeds


def driver_labels(specs: Sequence[str]) -> list[str]:
    """Short names for the table: the policy name, or the whole spec where names repeat."""
    names = [s.partition("@")[0] for s in specs]
    return [n if names.count(n) == 1 else s for n, s in zip(names, specs, strict=True)]


def check_seeds(
    specs: Sequence[str], seed: int, model_dir: str, task: str, allow: bool
) -> dict[str, list[int]]:
    """{spec: its training seeds} for every learned spec trained on `seed`;
    TrialError unless `allow`."""
    from services.policy.artifact import read_manifest
    from services.policy.catalog import LoadError, parse_spec, resolve_artifact

    clashes: dict[str, list[int]] = {}
    for spec in specs:
        if is_expert_driven(spec):
            continue
        try:
            path = resolve_artifact(parse_spec(spec), model_dir, task)
        except LoadError as exc:
            raise TrialError(str(exc)) from None
        if path is None:
            continue
        seeds = training_seeds(read_manifest(path))
        if seed in seeds:
            clashes[spec] = sorted(seeds)
    if clashes and not allow:
        lines = "; ".join(f"{s} was trained on seeds {v}" for s, v in clashes.items())
        raise TrialError(
            f"--seed {seed} was used for training ({lines}): judge on held-out episodes "
            f"(another --seed), or pass --allow-training-seeds to run it flagged"
        )
    return clashes


def summarise(
    task: str, results: Sequence[EpisodeResult], flagged: dict[str, list[int]]
) -> dict[str, Any]:
    """Per driver: n, mean and 95 % CI of every metric."""
    drivers: dict[str, list[EpisodeResult]] = {}
    for r in results:
        drivers.setdefault(r.driver, []).append(r)
    out: dict[str, Any] = {}
    for driver, rows in drivers.items():
        metrics: dict[str, Any] = {}
        for key in rows[0].metrics:
            mean, low, high = bootstrap_ci([r.metrics[key] for r in rows])
            metrics[key] = {
                "mean": None if math.isnan(mean) else mean,
                "ci95": None if math.isnan(low) else [low, high],
            }
        out[driver] = {
            "episodes": len(rows),
            "training_seed": driver in flagged,
            "metrics": metrics,
        }
    return out


def format_stats(stats: dict[str, Any]) -> str:
    mean, ci = stats["mean"], stats["ci95"]
    if mean is None:
        return "—"
    digits = 2 if abs(mean) >= 10 else 3
    if ci is None or ci[0] == ci[1]:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]"


def markdown(
    task: str, summary: dict[str, Any], record: dict[str, str], info: dict[str, Any]
) -> str:
    lines = [f"# Closed-loop trial: {task}", "", markdown_block(record).rstrip(), ""]
    lines += [
        f"{info['episodes']} episodes per driver (seed {info['seed']}, episodes 0-"
        f"{info['episodes'] - 1}), perception `{info['perception']}`; mean and 95 % "
        "bootstrap CI over episodes. `social_score` is a formula over the metrics "
        "(evaluation/social_metrics.py), not a human rating.",
        "",
        seed_set_line(info),
        "",
    ]
    drivers = list(summary)
    head = "| metric | " + " | ".join(drivers) + " |"
    lines += [head, "|---" * (len(drivers) + 1) + "|"]
    for key in HEADLINE[task]:
        if not all(key in summary[d]["metrics"] for d in drivers):
            continue
        cells = [format_stats(summary[d]["metrics"][key]) for d in drivers]
        lines.append(f"| {key} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Every metric of every episode: `episodes.jsonl`; one box per driver: `boxplots.png`.",
    ]
    flagged = [d for d in drivers if summary[d]["training_seed"]]
    if flagged:
        lines += [
            "",
            f"**Training seed**: {', '.join(flagged)} were trained on seed {info['seed']}.",
        ]
    return "\n".join(lines) + "\n"


def seed_set_line(info: dict[str, Any]) -> str:
    """What the seed's set makes of this table (telesocial/seed_sets.py)."""
    which = info.get("seed_set", seed_set(info["seed"]))
    if which == "test":
        earlier = info.get("earlier_test_reads", [])
        if not earlier:
            return f"**Seed set: test**, read for the first time for {info['task']}."
        dates = ", ".join(f"{r['when']} ({r['tool']}, {r['out']})" for r in earlier)
        return (
            f"**Seed set: test, read {len(earlier)} time(s) before** for {info['task']}: "
            f"{dates}. A table chosen after an earlier read of these episodes is not a "
            "test result."
        )
    if which == "validation":
        return (
            "**Seed set: validation.** Choices (rounds, models, gains) are made on these "
            "episodes, so this is not a headline result: run test seeds (5000-8999) for one."
        )
    return "**Seed set: training.** These episodes are of the set demonstrations come from."


def boxplots(task: str, results: Sequence[EpisodeResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drivers = list(dict.fromkeys(r.driver for r in results))
    keys = BOXES[task]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], keys, strict=True):
        data = [
            [r.metrics[key] for r in results if r.driver == d and not math.isnan(r.metrics[key])]
            for d in drivers
        ]
        ax.boxplot(data, tick_labels=drivers, showmeans=True)
        ax.set_title(key, fontsize=9)
        ax.tick_params(axis="x", labelrotation=45, labelsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(f"closed loop, {task}: one box per driver over episodes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_trial(
    task: str,
    specs: Sequence[str],
    *,
    episodes: int,
    seed: int,
    perception: str,
    out: Path,
    record: bool = False,
    model_dir: str = "models",
    batch: int = 16,
    workers: int = 1,
    max_steps: int | None = None,
    allow_training_seeds: bool = False,
    command: str = "",
    progress: bool = True,
    headline: bool = False,
    ledger: Path | None = DEFAULT_LEDGER,
) -> dict[str, Any]:
    """Run the trial and write its files; returns the summary JSON's content."""
    if task not in TASKS:
        raise TrialError(f"unknown task {task!r}; known: {', '.join(TASKS)}")
    if episodes < 1:
        raise TrialError("--episodes must be at least 1")
    if len(set(specs)) != len(specs) or not specs:
        raise TrialError(f"--policies must name each driver once: {list(specs)}")
    try:
        which = seed_set(seed)
    except SeedSetError as exc:
        raise TrialError(str(exc)) from None
    if headline and which != "test":
        raise TrialError(
            f"--headline takes a test seed (5000-8999); {seed} is a {which} seed, where "
            "choices are made"
        )
    for spec in specs:
        try:
            parse_degraded(spec)
        except ValueError as exc:
            raise TrialError(str(exc)) from None
    flagged = check_seeds(specs, seed, model_dir, task, allow_training_seeds)
    if which == "training" and not allow_training_seeds:
        raise TrialError(
            f"--seed {seed} is in the training set (0-99, 1000-1999), which demonstrations "
            "and correction rollouts come from: judge on a validation or test seed, or pass "
            "--allow-training-seeds to run it flagged"
        )
    labels = driver_labels(specs)
    out.mkdir(parents=True, exist_ok=True)
    keys = tuple(EpisodeKey(seed, e) for e in range(episodes))
    revision = source_revision()
    jobs = [
        Job(
            task,  # type: ignore[arg-type]
            spec,
            keys,
            perception=perception,
            model_dir=model_dir,
            batch=batch,
            record_dir=str(out / "episodes") if record else None,
            max_steps=max_steps,
            name=label,
            extra={"command": command, "source_revision": revision},
        )
        for spec, label in zip(specs, labels, strict=True)
    ]
    total = episodes * len(specs)
    started = time.perf_counter()
    done = 0

    def show(result: EpisodeResult) -> None:
        nonlocal done
        done += 1
        if progress:
            rate = done / max(1e-9, time.perf_counter() - started)
            bar = "#" * round(30 * done / total)
            print(
                f"\rtrial {task}: [{bar:<30}] {done}/{total} episodes, {rate:.2f}/s "
                f"(last: {result.driver} e{result.episode} score "
                f"{result.metrics['social_score']:.1f})",
                end="",
                file=sys.stderr,
                flush=True,
            )

    results = run_jobs(jobs, workers=workers, progress=show)
    if progress:
        print(file=sys.stderr)
    wall = time.perf_counter() - started
    flagged_labels = {lab: flagged[s] for s, lab in zip(specs, labels, strict=True) if s in flagged}
    with open(out / "episodes.jsonl", "w") as f:
        for r in results:
            row = r.row() | {"training_seed": r.driver in flagged_labels}
            f.write(json.dumps(row, sort_keys=True) + "\n")
    summary = summarise(task, results, flagged_labels)
    info = {
        "task": task,
        "seed": seed,
        "episodes": episodes,
        "perception": perception,
        "drivers": dict(zip(labels, specs, strict=True)),
        "wall_seconds": round(wall, 1),
        "episodes_per_second": round(len(results) / wall, 3) if wall > 0 else None,
        "max_steps": max_steps,
        "seed_set": which,
        "headline": headline,
    }
    if which == "test" and ledger is not None:
        _, earlier = TestLedger(ledger).record(
            seed, tool="trial", task=task, what=list(specs), revision=revision, out=str(out)
        )
        info["earlier_test_reads"] = [r.as_dict() for r in earlier]
    record_ = made(command or command_line(), revision)
    document = record_ | {"trial": info, "drivers": summary}
    (out / "summary.json").write_text(json.dumps(document, indent=1, sort_keys=True) + "\n")
    (out / "summary.md").write_text(markdown(task, summary, record_, info))
    boxplots(task, results, out / "boxplots.png")
    return document


def add_trial_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASKS, required=True)
    parser.add_argument(
        "--policies",
        required=True,
        help="comma-separated drivers: expert, hardcoded, NAME or NAME@ARTIFACT (e.g. "
        "dbsoc@models/dbsoc-group)",
    )
    parser.add_argument("--episodes", type=int, default=12, help="episodes per driver (12)")
    parser.add_argument(
        "--seed",
        type=int,
        default=100,
        help="run seed of the episodes (100, a validation seed; test seeds are 5000-8999)",
    )
    parser.add_argument(
        "--perception", choices=("tracker", "ground_truth"), default="tracker", help="(tracker)"
    )
    parser.add_argument("--out", type=Path, required=True, help="directory for the results")
    parser.add_argument("--record", action="store_true", help="write every episode as MCAP")
    parser.add_argument("--model-dir", default="models", help="where NAME artifacts are found")
    parser.add_argument("--batch", type=int, default=16, help="episodes stepped together (16)")
    parser.add_argument(
        "--jobs", type=int, default=default_workers(), help="processes (both cores: 2)"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes at N ticks")
    parser.add_argument(
        "--allow-training-seeds",
        action="store_true",
        help="run a seed a policy was trained on, flagged",
    )
    parser.add_argument(
        "--headline",
        action="store_true",
        help="the reported table: refused unless --seed is a test seed (5000-8999)",
    )
    parser.add_argument(
        "--ledger",
        type=Path,
        default=DEFAULT_LEDGER,
        help=f"where reads of test seeds are kept ({DEFAULT_LEDGER})",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def trial_main(ns: argparse.Namespace) -> int:
    specs = [s.strip() for s in ns.policies.split(",") if s.strip()]
    try:
        document = run_trial(
            ns.task,
            specs,
            episodes=ns.episodes,
            seed=ns.seed,
            perception=ns.perception,
            out=ns.out,
            record=ns.record,
            model_dir=ns.model_dir,
            batch=max(1, ns.batch),
            workers=max(1, ns.jobs),
            max_steps=ns.max_steps,
            allow_training_seeds=ns.allow_training_seeds,
            command=getattr(ns, "command_line", "") or command_line(),
            progress=not ns.quiet,
            headline=ns.headline,
            ledger=ns.ledger,
        )
    except TrialError as exc:
        print(f"telesocial trial: {exc}", file=sys.stderr)
        return 2
    info = document["trial"]
    print(
        f"trial {ns.task}: {info['episodes']} episodes x {len(specs)} drivers in "
        f"{info['wall_seconds']} s ({info['episodes_per_second']} episodes/s); "
        f"wrote {ns.out}/summary.md, summary.json, episodes.jsonl, boxplots.png"
    )
    print(f"  {seed_set_line(info)}")
    for driver, data in document["drivers"].items():
        score = data["metrics"]["social_score"]
        flag = " (TRAINING SEED)" if data["training_seed"] else ""
        print(f"  {driver:<12} social score {format_stats(score)}{flag}")
    return 0
