"""`telesocial train`: fit a policy on MCAP demonstrations and write its artifact.

```sh
telesocial train --policy dbsoc --task group --data data/group.mcap --out artifacts/dbsoc-group
```

Seeded (weights, batch order and the split all follow `--seed`); progress and
losses per epoch on stderr; early stopping on the validation episodes; the
artifact (artifact.py) records the policy, its config, input normalisation,
the dataset's hash and files, the split's episode keys, the training history
and the train / validation / test MSE, each computed by the policy's offline
evaluation (`predict`, the same function `act` serves step by step).
"""

from __future__ import annotations

import argparse
import datetime as dt
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import SchemaError
from schemas.mcap_io import OnError, rejections_line
from services.policy.base import LearnedPolicy, Log, Policy
from services.policy.dataset import Dataset, Episode, Split, load_dataset, make_split
from services.policy.train_config import SPLIT_UNITS, TrainConfig
from telesocial.config import ConfigError, from_dict, load_file, to_dict

TASKS = ("group", "follow", "approach")


def stderr_log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def package_versions() -> dict[str, str]:
    out = {}
    for package in ("telesocial", "torch", "numpy", "scikit-learn", "opencv-python-headless"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            pass
    return out


def evaluate(policy: Policy, episodes: Sequence[Episode]) -> dict[str, Any]:
    """MSE of the policy's offline outputs against the pilot's, over whole episodes
    (each served from its start), on each episode's samples (`Episode.samples`)."""
    if not episodes:
        return {"mse": None, "mse_v": None, "mse_omega": None, "steps": 0, "episodes": 0}
    # A masked episode (a split by windows) runs whole and is scored on its samples.
    pred = np.concatenate([policy.predict(e.tracks)[e.samples] for e in episodes])
    true = np.concatenate([e.labelled for e in episodes]).astype(np.float64)
    err = (pred - true) ** 2
    return {
        "mse": float(err.mean()),
        "mse_v": float(err[:, 0].mean()),
        "mse_omega": float(err[:, 1].mean()),
        "steps": len(true),
        "episodes": len(episodes),
    }


@dataclass
class TrainResult:
    policy: LearnedPolicy
    manifest: dict[str, Any]
    out: Path | None

    @property
    def metrics(self) -> dict[str, Any]:
        return self.manifest["metrics"]

    @property
    def rejected(self) -> Counter[str]:
        """Undecodable records skipped while reading the dataset, per topic."""
        total: Counter[str] = Counter()
        for info in self.manifest["dataset"]["files"]:
            total.update(info.get("rejected", {}))
        return total


def check_task(dataset: Dataset, task: str) -> None:
    """A file that says which task it holds must hold `task`."""
    wrong = [f"{f.name} ({f.task})" for f in dataset.files if f.task and f.task != task]
    if wrong:
        raise ValueError(f"--task {task}, but these files hold another task: {', '.join(wrong)}")


def check_seed_sets(dataset: Dataset) -> None:
    """No file of the test seed set is trained on: those episodes are read once, for the
    reported table (telesocial/seed_sets.py). A file without a seed is taken as given."""
    from telesocial.seed_sets import seed_set

    test = [
        f"{f.name} (seed {f.seed})"
        for f in dataset.files
        if f.seed.isdigit() and seed_set(int(f.seed)) == "test"
    ]
    if test:
        raise ValueError(
            f"these files are of test seeds (5000-8999), which no model may be trained on: "
            f"{', '.join(test)}"
        )


def train_policy(
    name: str,
    task: str,
    data: Sequence[str | Path] | Dataset,
    out: str | Path | None,
    *,
    settings: TrainConfig | None = None,
    config: dict[str, Any] | None = None,
    log: Log = stderr_log,
    command: str = "",
    errors: OnError = "skip",
    init: LearnedPolicy | None = None,
) -> TrainResult:
    """Fit policy `name` on `data` (paths, or a loaded Dataset) and write `out` if given.

    `command` is the command line recorded in the manifest as the artifact's origin, with
    the source revision at the start (`git describe --dirty`). `errors` is what reading
    `data` does with an undecodable record: skip and count it, or raise (`--strict`).
    `init`: a loaded policy of `name` to go on from (with `settings.warm_start`, its
    weights; otherwise only its config), e.g. the previous round of a correction loop.
    """
    import torch

    from services.policy.artifact import write_artifact
    from services.policy.registry import create
    from telesocial.provenance import source_revision

    # The code that trains is the code as it is now: a tree edited during a long fit must
    # not be what the manifest names.
    revision = source_revision()
    settings = settings or TrainConfig()
    torch.set_num_threads(settings.threads)
    if init is not None and init.name != name:
        raise ValueError(f"init is a {init.name!r} policy, not {name!r}")
    policy = init if init is not None else create(name, **(config or {}))
    if not isinstance(policy, LearnedPolicy):
        raise ValueError(f"policy {name!r} is not trained (it needs no artifact)")
    t0 = time.perf_counter()
    dataset = data if isinstance(data, Dataset) else load_dataset(list(data), errors=errors)
    check_task(dataset, task)
    check_seed_sets(dataset)
    split = make_split(
        settings.split,
        dataset.keys,
        test_fraction=settings.test_fraction,
        val_fraction=settings.val_fraction,
        seed=settings.seed,
    )
    if not split.val:
        raise ValueError(
            f"{len(dataset.episodes)} episodes leave none for validation (early stopping): "
            "need at least 3, or a larger val_fraction"
        )
    train, val, test = (split.episodes(dataset, part) for part in ("train", "val", "test"))
    counts = "/".join(str(sum(int(e.samples.sum()) for e in part)) for part in (train, val, test))
    log(
        f"train {name}/{task}: {dataset.steps} steps in {len(dataset.episodes)} episodes; "
        f"split by {split.unit}: {len(train)}/{len(val)}/{len(test)} episodes "
        f"({counts} samples) "
        f"train/val/test, seed {settings.seed}; loaded in {time.perf_counter() - t0:.1f} s; "
        f"{rejections_line(dataset.rejected)}"
    )
    warm = settings.warm_start and init is not None and policy.warm_starts
    if settings.warm_start and not warm:
        log(f"train {name}: no warm start ({'no init' if init is None else 'fits anew'})")
        settings = replace(settings, warm_start=False)
    fit = policy.fit(train, val, settings, log)
    fit.pop("sklearn_models", None)
    t1 = time.perf_counter()
    metrics = {"train": evaluate(policy, train), "val": evaluate(policy, val)}
    metrics["test"] = evaluate(policy, test)
    eval_seconds = time.perf_counter() - t1
    arrays, normalisation = policy.export()
    manifest: dict[str, Any] = {
        "policy": name,
        "task": task,
        "config": policy.config_dict(),
        "normalisation": normalisation,
        "dataset": dataset.describe(),
        "split": split.as_dict(),
        "metrics": metrics,
        "training": {
            "settings": to_dict(settings),
            **fit,
            "eval_seconds": round(eval_seconds, 2),
            "threads": settings.threads,
            "init_artifact": None if init is None else init.artifact,
        },
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "command": command,
        "source_revision": revision,
        "versions": package_versions(),
    }
    out_path = Path(out) if out is not None else None
    if out_path is not None:
        policy.artifact = write_artifact(out_path, manifest, arrays)
        manifest = {**manifest, "content_hash": policy.artifact}
    policy.task = task
    policy.reset()
    m = metrics
    log(
        f"train {name}/{task}: MSE train {m['train']['mse']:.5f}, val {m['val']['mse'] or 0:.5f}, "
        f"test {m['test']['mse']:.5f}; fit {fit.get('seconds', 0):.0f} s"
        + (f"; wrote {out_path} ({policy.artifact[:12]})" if out_path else "")
    )
    return TrainResult(policy, manifest, out_path)


def split_of(manifest: dict[str, Any]) -> Split:
    return Split.from_dict(manifest["split"])


# --- CLI


def add_train_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--policy", required=True, help="dbsoc, lstm, conv or gbr")
    parser.add_argument("--task", choices=TASKS, required=True)
    parser.add_argument(
        "--data", type=Path, nargs="+", required=True, help="demonstration .mcap file(s)"
    )
    parser.add_argument("--out", type=Path, required=True, help="artifact directory to write")
    parser.add_argument("--config", type=Path, help="policy config overrides, JSON or YAML")
    parser.add_argument(
        "--train-config", type=Path, help="TrainConfig overrides (JSON or YAML); flags win"
    )
    parser.add_argument("--seed", type=int, default=None, help="weights, batches, split (0)")
    parser.add_argument("--epochs", type=int, default=None, help="epoch cap (30)")
    parser.add_argument("--patience", type=int, default=None, help="early-stopping patience (5)")
    parser.add_argument("--lr", type=float, default=None, help="Adam learning rate (1e-3)")
    parser.add_argument("--max-minutes", type=float, default=None, help="wall-time cap (none)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (1)")
    parser.add_argument(
        "--mode", choices=("tbptt", "windowed"), default=None, help="recurrent training (tbptt)"
    )
    parser.add_argument(
        "--split",
        choices=SPLIT_UNITS,
        default=None,
        help="hold out whole episodes (episodes, the default) or samples at random (windows)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    parser.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )


def settings_from_args(ns: argparse.Namespace) -> TrainConfig:
    base = load_file(TrainConfig, ns.train_config) if ns.train_config else TrainConfig()
    flags = {
        "seed": ns.seed,
        "epochs": ns.epochs,
        "patience": ns.patience,
        "lr": ns.lr,
        "max_minutes": ns.max_minutes,
        "threads": ns.threads,
        "mode": ns.mode,
        "split": getattr(ns, "split", None),
    }
    merged = {**to_dict(base), **{k: v for k, v in flags.items() if v is not None}}
    return from_dict(TrainConfig, merged)


def policy_config_from_file(path: Path | None) -> dict[str, Any]:
    if path is None:
        return {}
    import json

    text = path.read_text()
    if str(path).endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text) or {}
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise ConfigError("", f"{path}: expected a mapping")
    return data


def train_main(ns: argparse.Namespace) -> int:
    from services.policy.registry import UnknownPolicyError

    try:
        settings = settings_from_args(ns)
        config = policy_config_from_file(ns.config)
        result = train_policy(
            ns.policy,
            ns.task,
            ns.data,
            ns.out,
            settings=settings,
            config=config,
            log=(lambda _line: None) if ns.quiet else stderr_log,
            command=getattr(ns, "command_line", ""),
            errors="raise" if getattr(ns, "strict", False) else "skip",
        )
    except (UnknownPolicyError, ConfigError, SchemaError, ValueError, OSError) as exc:
        print(f"telesocial train: {exc}", file=sys.stderr)
        return 2
    m = result.metrics
    print(
        f"train {ns.policy}/{ns.task}: wrote {result.out} — test MSE {m['test']['mse']:.5f} "
        f"(train {m['train']['mse']:.5f}, val {m['val']['mse'] or float('nan'):.5f}), "
        f"{result.manifest['training'].get('seconds', 0):.0f} s, "
        f"content hash {result.policy.artifact[:12]}; "
        f"{rejections_line(result.rejected)}"
    )
    return 0
