"""`telesocial tune`: a policy's training recipe searched with optuna, on validation only.

Each trial fits the policy on the training episodes of the seeded split, under a
fixed time budget (`--minutes-per-trial`, the same for every trial), and is scored
by its best validation MSE, the number early stopping keeps. The test episodes of
the split are never loaded: the recipe found here is then trained and read on test
once, by `telesocial train` / `table1` (`--train-config` and `--config` take the
two files this writes). The first trial of a new study is the shipped recipe
(`shipped_params`: the config defaults), marked in the table, so every search
says what it gained over that recipe under the same budget.

What is searched (optuna's TPE sampler, seeded):

- dbsoc: lr, lr schedule, patience, output standardisation, weight decay, dropout,
  image size (64, 128 px) and extent (±3, ±4, ±6 m), burn-in (history) and loss
  steps per sequence;
- lstm: the same, without the image; conv: the same, without dropout and sequences;
- gbr: learning rate, depth, subsample, history steps T (the baseline is tuned as
  fairly as the method).

```sh
telesocial tune --policy dbsoc --task group --data data/tracker/group.mcap \\
    --trials 16 --minutes-per-trial 5 --out results/table1/diagnosis/tune-dbsoc-group
```

It writes `trials.json` (every trial: parameters, validation MSE, seconds, why it
stopped), `best-train-config.yaml` and `best-policy-config.yaml`, and `README.md`
with the table. `--storage sqlite:///PATH` keeps the study, so that a search
interrupted or extended goes on where it was (`--study NAME`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from telesocial.config import ConfigError

POLICIES: tuple[str, ...] = ("dbsoc", "lstm", "conv", "gbr")
EXTENTS: tuple[float, ...] = (3.0, 4.0, 6.0)
#: The best recipe's two files, as `telesocial train --train-config` and `--config` take them.
TRAIN_FILE, POLICY_FILE = "best-train-config.yaml", "best-policy-config.yaml"


def suggest(trial: Any, policy: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """(TrainConfig overrides, policy config) for one trial of `policy`."""
    if policy == "gbr":
        config = {
            "learning_rate": trial.suggest_float("learning_rate", 0.02, 0.3, log=True),
            "max_depth": trial.suggest_int("max_depth", 2, 6),
            "subsample": trial.suggest_categorical("subsample", [0.5, 0.8, 1.0]),
            "steps": trial.suggest_categorical("steps", [2, 5, 10]),
        }
        return {}, config
    train: dict[str, Any] = {
        "lr": trial.suggest_float("lr", 1e-4, 3e-3, log=True),
        "lr_schedule": trial.suggest_categorical("lr_schedule", ["constant", "cosine", "plateau"]),
        "patience": trial.suggest_categorical("patience", [3, 5, 8]),
        "standardise_outputs": trial.suggest_categorical("standardise_outputs", [False, True]),
        "weight_decay": trial.suggest_categorical("weight_decay", [0.0, 1e-5, 1e-4, 1e-3, 1e-2]),
    }
    config: dict[str, Any] = {}
    if policy in ("dbsoc", "conv"):
        extent = trial.suggest_categorical("extent", list(EXTENTS))
        config["image"] = {
            "size": trial.suggest_categorical("size", [64, 128]),
            "x_min": -extent,
            "x_max": extent,
            "y_min": -extent,
            "y_max": extent,
        }
    if policy in ("dbsoc", "lstm"):
        config["dropout"] = trial.suggest_float("dropout", 0.0, 0.5, step=0.1)
        config["history"] = trial.suggest_categorical("history", [10, 20, 40])
        train["seq_len"] = trial.suggest_categorical("seq_len", [20, 40, 80])
    return train, config


def shipped_params(policy: str) -> dict[str, Any]:
    """The shipped recipe (TrainConfig's and the policy config's defaults) as this
    search's parameters: enqueued as the first trial, so the search scores the recipe
    it must beat under the same budget as every other."""
    from services.policy.registry import create
    from services.policy.train_config import TrainConfig

    config = create(policy).config  # type: ignore[attr-defined]
    if policy == "gbr":
        return {
            "learning_rate": config.learning_rate,
            "max_depth": config.max_depth,
            "subsample": config.subsample,
            "steps": config.steps,
        }
    train = TrainConfig()
    params: dict[str, Any] = {
        "lr": train.lr,
        "lr_schedule": train.lr_schedule,
        "patience": train.patience,
        "standardise_outputs": train.standardise_outputs,
        "weight_decay": train.weight_decay,
    }
    if policy in ("dbsoc", "conv"):
        params["extent"] = config.image.x_max
        params["size"] = config.image.size
    if policy in ("dbsoc", "lstm"):
        params["dropout"] = config.dropout
        params["history"] = config.history
        params["seq_len"] = train.seq_len
    return params


def open_study(
    seed: int, storage: str | None, study_name: str | None, first: dict[str, Any], mark: str
) -> Any:
    """A minimising study with optuna's TPE sampler seeded by `seed`, kept in `storage`
    (resumed from it if it is there). A new one starts from the parameters `first`, the
    trial to beat, flagged by the user attribute `mark` (for the table)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(
        direction="minimize",
        sampler=optuna.samplers.TPESampler(seed=seed),
        storage=storage,
        study_name=study_name,
        load_if_exists=storage is not None,
    )
    if not study.trials:  # a new study (not one resumed from --storage) starts from it
        study.enqueue_trial(first, user_attrs={mark: True})
    return study


def trials_table(
    trials: list[dict[str, Any]],
    value: tuple[str, str],
    mark: str,
    tail: tuple[tuple[str, str], ...],
) -> list[str]:
    """A Markdown table of `trials`, best (lowest `value` = (key, header)) first: one
    column per parameter, the trial flagged `mark` labelled so, then the `tail` columns
    ((key, header) each)."""
    key, header = value
    names = sorted({k for t in trials for k in t["params"]})
    heads = ["trial", header, *names, *(h for _, h in tail)]
    lines = ["| " + " | ".join(heads) + " |", "|---" * len(heads) + "|"]
    for t in sorted(trials, key=lambda t: t[key]):
        number = f"{t['number']} ({mark})" if t.get(mark) else str(t["number"])
        cells = [number, f"{t[key]:.5f}", *(_cell(t["params"].get(n, "")) for n in names)]
        cells += [str(t.get(k, "")) for k, _ in tail]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def run_study(
    policy: str,
    task: str,
    data: list[Path],
    *,
    trials: int,
    minutes_per_trial: float,
    seed: int = 0,
    storage: str | None = None,
    study_name: str | None = None,
    log: Any = print,
) -> dict[str, Any]:
    """The search: every trial's parameters and validation MSE, and the best recipe."""
    import optuna

    from services.policy.dataset import load_dataset, make_split
    from services.policy.registry import create
    from services.policy.train import check_task
    from services.policy.train_config import TrainConfig
    from telesocial.config import from_dict, to_dict

    if policy not in POLICIES:
        raise ValueError(f"cannot tune {policy!r} (one of {', '.join(POLICIES)})")
    if trials < 1 or not minutes_per_trial > 0:
        raise ValueError("need --trials >= 1 and --minutes-per-trial > 0")
    dataset = load_dataset(data)
    check_task(dataset, task)
    base = TrainConfig(seed=seed, max_minutes=minutes_per_trial)
    split = make_split(base.split, dataset.keys, seed=seed)
    # Only training and validation episodes: the test part is not even selected.
    train_eps = split.episodes(dataset, "train")
    val_eps = split.episodes(dataset, "val")
    log(
        f"tune {policy}/{task}: {len(train_eps)} training and {len(val_eps)} validation "
        f"episodes (seed {seed}); {trials} trials of {minutes_per_trial:g} min"
    )

    def objective(trial: Any) -> float:
        import torch

        overrides, config = suggest(trial, policy)
        settings = from_dict(TrainConfig, {**to_dict(base), **overrides})
        torch.set_num_threads(settings.threads)
        model = create(policy, **config)
        started = time.perf_counter()
        fit = model.fit(train_eps, val_eps, settings, lambda _line: None)  # type: ignore[attr-defined]
        value = float(fit["best_val_mse"])
        trial.set_user_attr("seconds", round(time.perf_counter() - started, 1))
        trial.set_user_attr("stopped", fit.get("stopped", ""))
        trial.set_user_attr("best_epoch", fit.get("best_epoch"))
        trial.set_user_attr("train_config", overrides)
        trial.set_user_attr("policy_config", config)
        log(
            f"tune {policy}/{task}: trial {trial.number} val MSE {value:.5f} "
            f"in {time.perf_counter() - started:.0f} s: {trial.params}"
        )
        return value

    study = open_study(seed, storage, study_name, shipped_params(policy), "shipped")
    study.optimize(objective, n_trials=trials)
    done = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = study.best_trial
    return {
        "policy": policy,
        "task": task,
        "seed": seed,
        "dataset": dataset.hash,
        "minutes_per_trial": minutes_per_trial,
        "trials": [
            {
                "number": t.number,
                "val_mse": t.value,
                "params": t.params,
                "shipped": bool(t.user_attrs.get("shipped")),
                **{k: t.user_attrs.get(k) for k in ("seconds", "stopped", "best_epoch")},
            }
            for t in done
        ],
        "best": {
            "number": best.number,
            "val_mse": best.value,
            "params": best.params,
            "train_config": best.user_attrs["train_config"],
            "policy_config": best.user_attrs["policy_config"],
        },
    }


def markdown(result: dict[str, Any], record: dict[str, str]) -> str:
    from telesocial.provenance import markdown_block

    lines = [
        f"# Recipe search: {result['policy']} on {result['task']} (validation only)",
        "",
        markdown_block(record),
        "",
        f"{len(result['trials'])} trials of {result['minutes_per_trial']:g} min each, split "
        f"seed {result['seed']}; the test episodes were not read. Best: trial "
        f"{result['best']['number']}, validation MSE {result['best']['val_mse']:.5f}: "
        f"`{TRAIN_FILE}` and `{POLICY_FILE}` hold it (`train --train-config`, `--config`).",
        "",
        *trials_table(
            result["trials"],
            ("val_mse", "val MSE"),
            "shipped",
            (("seconds", "s"), ("stopped", "stopped")),
        ),
    ]
    return "\n".join(lines) + "\n"


def config_yaml(config: dict[str, Any], record: dict[str, str], trial: int) -> str:
    """A best-recipe file as `train --train-config` / `--config` read it: YAML, with how it
    was made in comments (a config file takes no keys but its own)."""
    import yaml

    head = [f"# the best recipe of `telesocial tune`, trial {trial} (validation only)"]
    head += [f"# {key}: {record[key]}" for key in ("command", "revision", "date") if key in record]
    return "\n".join(head) + "\n" + yaml.safe_dump(config, sort_keys=True)


def _cell(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def tune_main(ns: argparse.Namespace) -> int:
    from telesocial.provenance import made

    def log(line: str) -> None:
        if not ns.quiet:
            print(line, file=sys.stderr, flush=True)

    record = made(getattr(ns, "command_line", "") or "telesocial tune")  # the revision that runs
    try:
        result = run_study(
            ns.policy,
            ns.task,
            ns.data,
            trials=ns.trials,
            minutes_per_trial=ns.minutes_per_trial,
            seed=ns.seed,
            storage=ns.storage,
            study_name=ns.study,
            log=log,
        )
    except (ConfigError, ValueError, OSError) as exc:
        print(f"telesocial tune: {exc}", file=sys.stderr)
        return 2
    ns.out.mkdir(parents=True, exist_ok=True)
    (ns.out / "trials.json").write_text(json.dumps({**record, **result}, indent=1) + "\n")
    best = result["best"]
    for name, part in ((TRAIN_FILE, "train_config"), (POLICY_FILE, "policy_config")):
        (ns.out / name).write_text(config_yaml(best[part], record, best["number"]))
    (ns.out / "README.md").write_text(markdown(result, record))
    print(
        f"tune {ns.policy}/{ns.task}: best validation MSE {best['val_mse']:.5f} "
        f"(trial {best['number']} of {len(result['trials'])}): {best['params']}; wrote {ns.out}"
    )
    return 0


def add_tune_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", choices=POLICIES, required=True)
    parser.add_argument("--task", choices=("group", "follow", "approach"), required=True)
    parser.add_argument("--data", type=Path, nargs="+", required=True)
    parser.add_argument("--trials", type=int, default=16)
    parser.add_argument(
        "--minutes-per-trial", type=float, default=5.0, help="each fit's wall-time budget"
    )
    parser.add_argument("--seed", type=int, default=0, help="the split and the sampler")
    parser.add_argument("--storage", default=None, help="optuna storage URL (sqlite:///x.db)")
    parser.add_argument("--study", default=None, help="the study's name in --storage")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--quiet", action="store_true")
