"""`telesocial tune-controller`: the hard-coded controller's gains, chosen in closed loop
on validation episodes, so that the baseline is compared at its best and not at gains
nobody tuned (at the paper's, it lags ~2.4 m behind walkers on the follow task).

```sh
telesocial tune-controller --task follow --trials 20 --episodes 24 --seed 100 \\
    --out results/closed_loop/tune-hardcoded-follow --artifact models/hardcoded-tuned-follow
```

What is searched (optuna's TPE sampler, seeded by `--seed`), in HardcodedConfig
(services/policy/hardcoded.py):

    distance   1.0-1.8 m       the social distance kept to the closest person
    k_rho      0.3-4.0 /s      distance gain (log scale)
    k_phi      0.5-3.0 /s      heading gain
    the rest   fixed           bearing 0 (face them); v and ω limits the robot's

Each trial drives `--episodes` closed-loop episodes, (seed, 0 … N−1) of `--seed`,
the same for every trial (evaluation/closed_loop.py), and is scored by the
objective, minimised, over the episodes' social metrics
(evaluation/social_metrics.py):

    group    mean goal_distance_m                       how far from the goal pose
    follow   mean lost + 0.05 × mean pair_distance_m    the share of time the pair is
                                                        lost is the headline; the
                                                        distance (~1.5 m, so ~0.08)
                                                        breaks ties between equal ones

NaN metrics (an episode with nothing to measure) are left out of the means. The
seed must be a validation seed (telesocial/seed_sets.py): gains chosen on test
episodes would make the reported table a fit, and on training ones, a choice on the
episodes the learned policies were fitted to. The first trial of a new study is
the paper's defaults (enqueued as `evaluation/tune.py` enqueues the shipped
recipe), marked in the table, so the search says what it gained over them on the
same episodes.

Writes `--out`/trials.json (every trial: parameters, objective, metric means,
seconds) and `--out`/README.md (the table, best first), and, with `--artifact DIR`,
the best config as a config-only artifact (services/policy/config_artifact.py)
that records the search: command, revision, seed, episodes, the best's and the
paper's objectives. `hardcoded@DIR` then runs it in `trial` and the policy service.
`--storage sqlite:///PATH` keeps the study, so a search goes on where it stopped
(`--study NAME`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from evaluation.closed_loop import EpisodeKey, EpisodeResult, Job, default_workers, run_jobs
from evaluation.tune import open_study, trials_table
from telesocial.config import ConfigError
from telesocial.seed_sets import SeedSetError, describe, require

TASKS: tuple[str, ...] = ("group", "follow")
#: The search space: (low, high, log scale) per searched HardcodedConfig field.
SPACE: dict[str, tuple[float, float, bool]] = {
    "distance": (1.0, 1.8, False),
    "k_rho": (0.3, 4.0, True),
    "k_phi": (0.5, 3.0, False),
}
#: Weight of the pair distance beside the lost share in the follow objective.
FOLLOW_DISTANCE_WEIGHT = 0.05
#: The metrics each task's objective reads (and the table shows).
METRICS: dict[str, tuple[str, ...]] = {
    "group": ("goal_distance_m",),
    "follow": ("lost", "pair_distance_m"),
}
PURPOSE = "tune-controller (choosing the controller's gains)"


def paper_params() -> dict[str, float]:
    """The paper's gains (HardcodedConfig's defaults) as this search's parameters."""
    from services.policy.hardcoded import HardcodedConfig

    config = HardcodedConfig()
    return {name: getattr(config, name) for name in SPACE}


def suggest(trial: Any) -> dict[str, float]:
    """One trial's HardcodedConfig overrides."""
    return {
        name: trial.suggest_float(name, lo, hi, log=log) for name, (lo, hi, log) in SPACE.items()
    }


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    return sum(finite) / len(finite) if finite else math.nan


def metric_means(task: str, results: Sequence[EpisodeResult]) -> dict[str, float]:
    """The mean over episodes of each metric the task's objective reads (NaN left out)."""
    return {key: _mean([r.metrics[key] for r in results]) for key in METRICS[task]}


def objective_value(task: str, means: dict[str, float]) -> float:
    """The module docstring's objective from `metric_means`; inf where it is undefined
    (no episode measured it), so that such a trial ranks last instead of failing."""
    if task == "group":
        value = means["goal_distance_m"]
    else:
        value = means["lost"] + FOLLOW_DISTANCE_WEIGHT * means["pair_distance_m"]
    return math.inf if math.isnan(value) else value


def run_search(
    task: str,
    *,
    trials: int,
    episodes: int,
    seed: int = 100,
    perception: str = "tracker",
    workers: int = 1,
    max_steps: int | None = None,
    storage: str | None = None,
    study_name: str | None = None,
    command: str = "",
    revision: str = "",
    log: Callable[[str], None] = print,
    max_minutes: float = 0.0,
) -> dict[str, Any]:
    """The search: every trial's parameters, objective and metric means, and the best.
    `max_minutes` > 0 starts no trial after that much wall time (optuna's timeout): a
    search on a loaded machine ends on time with the trials it finished."""
    from services.policy.config_artifact import write_config_artifact
    from services.policy.registry import create

    if task not in TASKS:
        raise ValueError(f"cannot tune the controller on {task!r} (one of {', '.join(TASKS)})")
    if trials < 1 or episodes < 1:
        raise ValueError("need --trials >= 1 and --episodes >= 1")
    require(seed, ("validation",), PURPOSE)
    keys = tuple(EpisodeKey(seed, e) for e in range(episodes))
    log(
        f"tune-controller {task}: {trials} trials of {episodes} episodes ({describe(seed)}), "
        f"{perception} perception, {workers} worker(s)"
    )
    started = time.perf_counter()

    with tempfile.TemporaryDirectory(prefix="tune-controller-") as scratch:

        def objective(trial: Any) -> float:
            params = suggest(trial)
            # Each trial's config as a config-only artifact: a worker process loads the
            # driver from its spec, the same path `hardcoded@DIR` takes everywhere.
            path = Path(scratch) / f"trial-{trial.number}"
            write_config_artifact(
                path, create("hardcoded", **params), task=task, command=command, revision=revision
            )
            t0 = time.perf_counter()
            job = Job(
                task,  # type: ignore[arg-type]
                f"hardcoded@{path}",
                keys,
                perception=perception,
                max_steps=max_steps,
                name="hardcoded",
            )
            results = run_jobs([job], workers=workers)
            means = metric_means(task, results)
            value = objective_value(task, means)
            seconds = time.perf_counter() - t0
            trial.set_user_attr("metrics", means)
            trial.set_user_attr("seconds", round(seconds, 1))
            shown = ", ".join(f"{k} {v:.3f}" for k, v in means.items())
            cells = " ".join(f"{k}={v:.3g}" for k, v in params.items())
            paper = " (paper's)" if trial.user_attrs.get("paper") else ""
            log(
                f"tune-controller {task}: trial {trial.number}{paper} objective {value:.4f} "
                f"({shown}) in {seconds:.0f} s: {cells}"
            )
            return value

        study = open_study(seed, storage, study_name, paper_params(), "paper")
        study.optimize(objective, n_trials=trials, timeout=max_minutes * 60 or None)

    return summarise(study, task, seed=seed, episodes=episodes, perception=perception) | {
        "max_steps": max_steps,
        "wall_seconds": round(time.perf_counter() - started, 1),
    }


def summarise(
    study: Any, task: str, *, seed: int, episodes: int, perception: str
) -> dict[str, Any]:
    """The study's completed trials as JSON data, with the best and the paper's."""
    import optuna

    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    rows = [
        {
            "number": t.number,
            "objective": t.value,
            "params": t.params,
            "paper": bool(t.user_attrs.get("paper")),
            "metrics": t.user_attrs.get("metrics", {}),
            "seconds": t.user_attrs.get("seconds"),
        }
        for t in done
    ]
    best = min(rows, key=lambda r: (r["objective"], r["number"]))
    paper = next((r for r in rows if r["paper"]), None)
    return {
        "task": task,
        "seed": seed,
        "episodes": episodes,
        "perception": perception,
        "objective": objective_text(task),
        "trials": rows,
        "best": best,
        "paper": paper,
    }


def objective_text(task: str) -> str:
    if task == "group":
        return "mean goal_distance_m"
    return f"mean lost + {FOLLOW_DISTANCE_WEIGHT} x mean pair_distance_m"


def markdown(result: dict[str, Any], record: dict[str, str], artifact: Path | None) -> str:
    from telesocial.provenance import markdown_block

    best, paper = result["best"], result["paper"]
    gain = (
        f"; the paper's gains (trial {paper['number']}) score {paper['objective']:.4f}"
        if paper
        else ""
    )
    where = f" `{artifact}` holds it (`hardcoded@{artifact}`)." if artifact else ""
    metrics = METRICS[result["task"]]
    tail = tuple((f"metrics.{m}", m) for m in metrics) + (("seconds", "s"),)
    rows = [
        {**t, **{f"metrics.{m}": _fmt(t["metrics"].get(m)) for m in metrics}}
        for t in result["trials"]
    ]
    lines = [
        f"# Hard-coded controller's gains: {result['task']} (validation only)",
        "",
        markdown_block(record).rstrip(),
        "",
        f"{len(result['trials'])} trials, each {result['episodes']} closed-loop episodes of "
        f"{describe(result['seed'])}, {result['perception']} perception"
        + (f", cut at {result['max_steps']} steps" if result.get("max_steps") else "")
        + f". Objective (minimised): {result['objective']}. Best: trial {best['number']}, "
        f"{best['objective']:.4f}{gain}.{where}",
        "",
        *trials_table(rows, ("objective", "objective"), "paper", tail),
    ]
    return "\n".join(lines) + "\n"


def _fmt(value: float | None) -> str:
    return "—" if value is None or math.isnan(value) else f"{value:.3f}"


def write_best(
    artifact: Path, result: dict[str, Any], record: dict[str, str], revision: str, out: Path
) -> str:
    """The best trial's config as a config-only artifact recording the search."""
    from services.policy.config_artifact import write_config_artifact
    from services.policy.registry import create

    best, paper = result["best"], result["paper"]
    tuning = {
        "tool": "telesocial tune-controller",
        "results": str(out),
        "date": record["date"],
        "seed": result["seed"],
        "seed_set": "validation",
        "episodes": result["episodes"],
        "perception": result["perception"],
        "max_steps": result.get("max_steps"),
        "trials": len(result["trials"]),
        "objective": result["objective"],
        "best": {k: best[k] for k in ("number", "objective", "params", "metrics")},
        "paper": None
        if paper is None
        else {k: paper[k] for k in ("number", "objective", "metrics")},
    }
    return write_config_artifact(
        artifact,
        create("hardcoded", **best["params"]),
        task=result["task"],
        command=record["command"],
        revision=revision,
        extra={"tuning": tuning},
    )


def tune_controller_main(ns: argparse.Namespace) -> int:
    from telesocial.provenance import made, source_revision

    def log(line: str) -> None:
        if not ns.quiet:
            print(line, file=sys.stderr, flush=True)

    # The revision that runs is the one at the start (a tree may move during the search).
    revision = source_revision()
    record = made(getattr(ns, "command_line", "") or "telesocial tune-controller")
    try:
        result = run_search(
            ns.task,
            trials=ns.trials,
            episodes=ns.episodes,
            seed=ns.seed,
            perception=ns.perception,
            workers=max(1, ns.jobs),
            max_steps=ns.max_steps,
            storage=ns.storage,
            study_name=ns.study,
            command=record["command"],
            revision=revision,
            log=log,
            max_minutes=max(0.0, getattr(ns, "max_minutes", 0.0)),
        )
    except (SeedSetError, ConfigError, ValueError, OSError) as exc:
        print(f"telesocial tune-controller: {exc}", file=sys.stderr)
        return 2
    ns.out.mkdir(parents=True, exist_ok=True)
    (ns.out / "trials.json").write_text(json.dumps({**record, **result}, indent=1) + "\n")
    (ns.out / "README.md").write_text(markdown(result, record, ns.artifact))
    best, paper = result["best"], result["paper"]
    wrote = f"{ns.out}/trials.json, README.md"
    if ns.artifact is not None:
        digest = write_best(ns.artifact, result, record, revision, ns.out)
        wrote += f", {ns.artifact} ({digest[:12]})"
    versus = f" vs the paper's {paper['objective']:.4f}" if paper else ""
    print(
        f"tune-controller {ns.task}: best objective {best['objective']:.4f}{versus} "
        f"(trial {best['number']} of {len(result['trials'])}, {result['wall_seconds']:.0f} s): "
        f"{best['params']}; wrote {wrote}"
    )
    return 0


def add_tune_controller_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASKS, required=True)
    parser.add_argument("--trials", type=int, default=20, help="optuna trials (20)")
    parser.add_argument(
        "--max-minutes",
        type=float,
        default=0.0,
        help="start no trial after this long (0: no cap); the finished trials are kept",
    )
    parser.add_argument("--episodes", type=int, default=24, help="episodes per trial (24)")
    parser.add_argument(
        "--seed", type=int, default=100, help="a validation seed: the episodes and the sampler"
    )
    parser.add_argument(
        "--perception", choices=("tracker", "ground_truth"), default="tracker", help="(tracker)"
    )
    parser.add_argument(
        "--jobs", type=int, default=default_workers(), help="processes (both cores: 2)"
    )
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes at N ticks")
    parser.add_argument("--storage", default=None, help="optuna storage URL (sqlite:///x.db)")
    parser.add_argument("--study", default=None, help="the study's name in --storage")
    parser.add_argument("--out", type=Path, required=True, help="directory for the results")
    parser.add_argument(
        "--artifact", type=Path, default=None, help="write the best config here (config-only)"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
