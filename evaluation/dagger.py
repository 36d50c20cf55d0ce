"""`telesocial dagger`: the correction loop against covariate shift (DBSoC §V).

    telesocial dagger --task follow --policy gbr@models/gbr-follow \\
        --data data/follow.mcap --rounds 3 --episodes-per-round 24 \\
        --mode intervention --out results/closed_loop/dagger-gbr-follow

Round 0 is the behaviour-cloned artifact as given. Round r ≥ 1:

1. **deploy**: the current policy drives `--episodes-per-round` closed-loop
   episodes (the Kalman tracker in the loop) of rollout seed
   `--rollout-seed + r − 1`, recorded as MCAP (`round<r>/rollouts/`);
   - `dagger` mode: the expert labels every visited state and drives each 2 s
     segment with probability β_r = β₀ · 0.5^(r−1) (β₀ = `--beta`, 0.5): the
     classic DAgger mixture, decaying so the policy visits its own states;
   - `intervention` mode: the expert takes over when the policy breaks a
     threshold (too far, target lost, facing away, too close) and hands back
     once recovered (evaluation/closed_loop.py's `Takeover`); only those
     takeover ticks carry labels, as when the paper's pilot corrected the robot;
   - `control` mode: no rollouts and no new data. The round retrains on the
     demonstrations alone with the same settings (epochs, `--max-minutes`,
     warm start), so that a gain of the other modes over it can be credited to
     the data they add rather than to the extra training. With warm start and
     the minute cap binding (as in the shipped runs), it spends the same time,
     and so about the same gradient steps, as a correcting round;
2. **aggregate**: the demonstrations (`--data`) and every round's rollouts so far;
3. **retrain** with `telesocial train`'s own code (`train_policy`, the same
   TrainConfig) into `round<r>/artifact`: from scratch, or with `--warm-start`
   on from the previous round's weights (GBR always fits anew);
4. **evaluate** it with `telesocial trial` on held-out episodes (`--eval-seed`,
   the same episodes every round). The evaluation chooses the round, so it must
   be a validation seed, and the rollouts must be training seeds
   (telesocial/seed_sets.py); the chosen round is then read on test seeds by
   `trial --headline`.

The rollouts are recordings like any other: expert labels on `pilot/cmd_vel`,
`trial/event` episodes, the seed in the metadata. `telesocial train` reads them
unchanged, and so would it a live trial where a pilot's joystick took over.

Writes `dagger.json`, `dagger.md` (per round: data added, takeovers, and the
closed-loop metrics with 95 % CIs) and `curve.png` (the learning curve).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from evaluation.closed_loop import (
    EpisodeKey,
    EpisodeResult,
    Job,
    Mixing,
    Takeover,
    default_workers,
    episode_file,
    run_jobs,
)
from evaluation.trial import HEADLINE, TrialError, bootstrap_ci, format_stats, run_trial
from services.sim.state import TASKS
from telesocial.provenance import command_line, made, markdown_block, source_revision
from telesocial.seed_sets import SeedSetError, require

MODES = ("dagger", "intervention", "control")
#: The metrics the learning curve draws, per task.
CURVE: dict[str, tuple[str, ...]] = {
    "group": ("social_score", "goal_distance_m", "facing_error_deg"),
    "follow": ("social_score", "pair_distance_m", "lost"),
    "approach": ("social_score", "goal_reached", "confederate_min_gap_m"),
}


def beta(round_: int, beta0: float = 0.5) -> float:
    """DAgger's β for round `round_` ≥ 1: β₀ halved each round."""
    return beta0 * 0.5 ** (round_ - 1)


def _training_of(result: Any) -> dict[str, Any]:
    """What a round's training spent (the control matches it): epochs, seconds, why it
    stopped, from the manifest `train_policy` wrote."""
    training = result.manifest.get("training", {})
    keys = ("epochs", "gradient_steps", "best_epoch", "seconds", "stopped")
    return {k: training.get(k) for k in keys}


def _rollout_summary(results: list[EpisodeResult], dt: float = 0.1) -> dict[str, Any]:
    labels = sum(r.labels for r in results)
    takeovers = [r.takeovers for r in results]
    mean_share, low, high = bootstrap_ci([r.metrics["expert_share"] for r in results])
    return {
        "episodes": len(results),
        "labels": labels,
        "labelled_seconds": round(labels * dt, 1),
        "takeovers_per_episode": sum(takeovers) / len(takeovers) if takeovers else 0.0,
        "expert_share": {"mean": mean_share, "ci95": [low, high]},
    }


def dagger(
    task: str,
    spec: str,
    *,
    data: list[Path],
    rounds: int,
    episodes_per_round: int,
    mode: str,
    out: Path,
    eval_episodes: int,
    eval_seed: int,
    rollout_seed: int,
    beta0: float = 0.5,
    model_dir: str = "models",
    train_seed: int = 0,
    max_minutes: float = 0.0,
    warm_start: bool = False,
    epochs: int = 30,
    batch: int = 16,
    workers: int = 1,
    max_steps: int | None = None,
    command: str = "",
    progress: bool = True,
) -> dict[str, Any]:
    from services.policy.artifact import read_manifest
    from services.policy.catalog import LoadError, parse_spec, resolve_artifact
    from services.policy.registry import load_artifact
    from services.policy.train import train_policy
    from services.policy.train_config import TrainConfig

    if mode not in MODES:
        raise TrialError(f"--mode must be one of {', '.join(MODES)}")
    if rounds < 1 or episodes_per_round < 1:
        raise TrialError("--rounds and --episodes-per-round must be at least 1")
    rollout_seeds = [rollout_seed + r for r in range(rounds)]
    if eval_seed in rollout_seeds:
        raise TrialError(f"--eval-seed {eval_seed} is a rollout seed ({rollout_seeds})")
    # The evaluation chooses rounds, so it is a validation seed; the rollouts are data,
    # so they are training seeds (telesocial/seed_sets.py). A test seed here would
    # choose on the episodes the reported table reads.
    try:
        require(eval_seed, ("validation",), "dagger's --eval-seed (it chooses the round)")
        for seed in rollout_seeds:
            require(seed, ("training",), "dagger's rollouts (they become training data)")
    except SeedSetError as exc:
        raise TrialError(str(exc)) from None
    parsed = parse_spec(spec)
    try:
        base = resolve_artifact(parsed, model_dir, task)
    except LoadError as exc:
        raise TrialError(str(exc)) from None
    if base is None:
        raise TrialError(f"{spec}: a correction loop retrains, so it needs a learned policy")
    manifest = read_manifest(base)
    missing = [p for p in data if not p.is_file()]
    if missing or not data:
        raise TrialError(
            f"--data: the demonstrations to aggregate with; missing {missing or 'all'}"
        )
    out.mkdir(parents=True, exist_ok=True)
    log = (lambda line: print(line, file=sys.stderr, flush=True)) if progress else (lambda _: None)
    revision = source_revision()
    started = time.perf_counter()

    def evaluate(round_: int, artifact: Path) -> dict[str, Any]:
        log(f"dagger round {round_}: evaluating {artifact} on seed {eval_seed}")
        doc = run_trial(
            task,
            [f"{parsed.name}@{artifact}"],
            episodes=eval_episodes,
            seed=eval_seed,
            perception="tracker",
            out=out / f"round{round_}" / "eval",
            model_dir=model_dir,
            batch=batch,
            workers=workers,
            max_steps=max_steps,
            command=command,
            progress=progress,
        )
        return next(iter(doc["drivers"].values()))

    history: list[dict[str, Any]] = [
        {
            "round": 0,
            "artifact": str(base),
            "beta": None,
            "rollouts": None,
            "eval": evaluate(0, base),
        }
    ]
    files = list(data)
    current = base

    def retrain(artifact: Path) -> Any:
        """One round's training on `files`, from `current` with warm start: the same
        settings in every mode, so the control spends what a correcting round does."""
        return train_policy(
            parsed.name,
            task,
            files,
            artifact,
            settings=TrainConfig(
                seed=train_seed, epochs=epochs, max_minutes=max_minutes, warm_start=warm_start
            ),
            config=manifest.get("config"),
            log=log,
            command=command,
            init=load_artifact(current) if warm_start else None,  # type: ignore[arg-type]
        )

    for r in range(1, rounds + 1):
        seed = rollout_seeds[r - 1]
        rollouts: dict[str, Any] | None = None
        if mode == "control":
            log(f"dagger round {r}: control, retraining on the {len(files)} demonstration files")
        else:
            rollout_dir = out / f"round{r}" / "rollouts"
            correction = Mixing(beta(r, beta0)) if mode == "dagger" else Takeover()
            job = Job(
                task,  # type: ignore[arg-type]
                f"{parsed.name}@{current}",
                tuple(EpisodeKey(seed, e) for e in range(episodes_per_round)),
                perception="tracker",
                model_dir=model_dir,
                batch=batch,
                correction=correction,
                labels="all" if mode == "dagger" else "expert",
                record_dir=str(rollout_dir),
                max_steps=max_steps,
                name=f"{parsed.name}-round{r}",
                extra={"command": command, "source_revision": revision},
            )
            log(f"dagger round {r}: {episodes_per_round} rollouts of seed {seed} ({mode})")
            results = run_jobs([job], workers=workers)

            added = [
                episode_file(rollout_dir, job.label, EpisodeKey(x.seed, x.episode))
                for x in results
                if x.labels > 0
            ]
            files += added
            rollouts = _rollout_summary(results)
            log(
                f"dagger round {r}: {rollouts['labels']} labelled ticks in {len(added)} episodes, "
                f"{rollouts['takeovers_per_episode']:.1f} takeovers an episode; retraining on "
                f"{len(files)} files"
            )
        artifact = out / f"round{r}" / "artifact"
        trained = retrain(artifact)
        current = artifact
        history.append(
            {
                "round": r,
                "artifact": str(artifact),
                "beta": beta(r, beta0) if mode == "dagger" else None,
                "rollout_seed": None if mode == "control" else seed,
                "rollouts": rollouts,
                "training": _training_of(trained),
                "eval": evaluate(r, artifact),
            }
        )
    info = {
        "task": task,
        "policy": spec,
        "mode": mode,
        "rounds": rounds,
        "episodes_per_round": episodes_per_round,
        "eval_seed": eval_seed,
        "eval_seed_set": "validation",  # required above: the evaluation chooses the round
        "eval_episodes": eval_episodes,
        "rollout_seeds": rollout_seeds,
        "beta0": beta0 if mode == "dagger" else None,
        "warm_start": warm_start,
        "max_minutes": max_minutes,
        "data": [str(p) for p in data],
        "wall_seconds": round(time.perf_counter() - started, 1),
    }
    record = made(command or command_line(), revision)
    document = record | {"dagger": info, "rounds": history}
    (out / "dagger.json").write_text(json.dumps(document, indent=1, sort_keys=True) + "\n")
    (out / "dagger.md").write_text(markdown(task, document, record))
    curve(task, history, out / "curve.png", f"{spec} ({mode})")
    return document


def markdown(task: str, document: dict[str, Any], record: dict[str, str]) -> str:
    info = document["dagger"]
    lines = [
        f"# Correction loop: {info['policy']} on {task}, {info['mode']} mode",
        "",
        markdown_block(record).rstrip(),
        "",
        (
            "Each round: no rollouts, retraining on the demonstrations alone with the "
            "same settings (the control: extra training, no new data)"
            if info["mode"] == "control"
            else f"Each round: {info['episodes_per_round']} rollouts (seeds "
            f"{info['rollout_seeds']}), then retraining on the demonstrations and every "
            "rollout so far"
        )
        + f"; evaluated on {info['eval_episodes']} held-out episodes of seed "
        f"{info['eval_seed']} (mean and 95 % bootstrap CI).",
        "",
        f"**Seed set: validation** (seed {info['eval_seed']}): this curve chooses the round; "
        "the chosen model's figures are read on test seeds (5000-8999) by `trial --headline`.",
        "",
    ]
    rounds = document["rounds"]
    lines += ["| metric | " + " | ".join(f"round {h['round']}" for h in rounds) + " |"]
    lines += ["|---" * (len(rounds) + 1) + "|"]
    lines.append(
        "| gradient steps | "
        + " | ".join(str((h.get("training") or {}).get("gradient_steps") or "—") for h in rounds)
        + " |"
    )
    lines.append(
        "| labelled ticks added | "
        + " | ".join("—" if h["rollouts"] is None else str(h["rollouts"]["labels"]) for h in rounds)
        + " |"
    )
    lines.append(
        "| takeovers / rollout | "
        + " | ".join(
            "—" if h["rollouts"] is None else f"{h['rollouts']['takeovers_per_episode']:.2f}"
            for h in rounds
        )
        + " |"
    )
    for key in HEADLINE[task]:
        lines.append(
            f"| {key} | "
            + " | ".join(format_stats(h["eval"]["metrics"][key]) for h in rounds)
            + " |"
        )
    lines += ["", "The learning curve, per round with its CIs: `curve.png`."]
    return "\n".join(lines) + "\n"


def curve(task: str, history: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = CURVE[task]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.4 * len(keys), 3.2), squeeze=False)
    xs = [h["round"] for h in history]
    for ax, key in zip(axes[0], keys, strict=True):
        means, lows, highs = [], [], []
        for h in history:
            stats = h["eval"]["metrics"][key]
            mean = math.nan if stats["mean"] is None else stats["mean"]
            ci = stats["ci95"] or [mean, mean]
            means.append(mean)
            lows.append(mean - ci[0])
            highs.append(ci[1] - mean)
        ax.errorbar(xs, means, yerr=[lows, highs], marker="o", capsize=3)
        ax.set_xticks(xs)
        ax.set_xlabel("round")
        ax.set_title(key, fontsize=9)
        ax.grid(alpha=0.3)
    fig.suptitle(f"correction loop, {task}: {title}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_dagger_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=TASKS, required=True)
    parser.add_argument("--policy", required=True, help="NAME@ARTIFACT of round 0 (the BC model)")
    parser.add_argument(
        "--data", type=Path, nargs="+", required=True, help="the demonstrations it was trained on"
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--episodes-per-round", type=int, default=24)
    parser.add_argument("--mode", choices=MODES, default="dagger")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--eval-episodes", type=int, default=24, help="held-out episodes (24)")
    parser.add_argument(
        "--eval-seed", type=int, default=100, help="validation seed that chooses the round (100)"
    )
    parser.add_argument("--rollout-seed", type=int, default=1000, help="round r uses this + r - 1")
    parser.add_argument("--beta", type=float, default=0.5, help="β of round 1 (dagger mode)")
    parser.add_argument("--model-dir", default="models")
    parser.add_argument("--train-seed", type=int, default=0)
    parser.add_argument("--max-minutes", type=float, default=0.0, help="training cap per round")
    parser.add_argument("--epochs", type=int, default=30, help="epoch cap per round (30)")
    parser.add_argument(
        "--warm-start", action="store_true", help="each round goes on from the last one's weights"
    )
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--jobs", type=int, default=default_workers())
    parser.add_argument("--max-steps", type=int, default=None, help="cut episodes at N ticks")
    parser.add_argument("--quiet", action="store_true")


def dagger_main(ns: argparse.Namespace) -> int:
    try:
        document = dagger(
            ns.task,
            ns.policy,
            data=list(ns.data),
            rounds=ns.rounds,
            episodes_per_round=ns.episodes_per_round,
            mode=ns.mode,
            out=ns.out,
            eval_episodes=ns.eval_episodes,
            eval_seed=ns.eval_seed,
            rollout_seed=ns.rollout_seed,
            beta0=ns.beta,
            model_dir=ns.model_dir,
            train_seed=ns.train_seed,
            max_minutes=ns.max_minutes,
            warm_start=ns.warm_start,
            epochs=ns.epochs,
            batch=max(1, ns.batch),
            workers=max(1, ns.jobs),
            max_steps=ns.max_steps,
            command=getattr(ns, "command_line", "") or command_line(),
            progress=not ns.quiet,
        )
    except (TrialError, ValueError) as exc:
        print(f"telesocial dagger: {exc}", file=sys.stderr)
        return 2
    for h in document["rounds"]:
        score = h["eval"]["metrics"]["social_score"]
        print(f"round {h['round']}: social score {format_stats(score)}  ({h['artifact']})")
    print(f"wrote {ns.out}/dagger.md, dagger.json, curve.png")
    return 0
