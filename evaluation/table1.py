"""`telesocial table1`: the DBSoC paper's Table I from our own demonstrations.

Train and test MSE of GBR, LSTM, CONV and DBSoC on both tasks, next to the
paper's numbers, as Markdown and JSON. Every policy of a task is trained on the
same split (the seeded episode split of `telesocial train`), and every number
is the policy's offline evaluation over whole episodes, which equals what it
does step by step when it drives. The hard-coded controller is evaluated on the
same test episodes as an extra column (the paper judged it with people only).

```sh
telesocial table1 --group data/group.mcap --follow data/follow.mcap \\
    --artifacts data/artifacts --out results/table1
```

With `--reuse`, an artifact already in `--artifacts/<policy>-<task>` trained on
the same data (dataset hash) with the same seed is read instead of retrained,
so the policies can be trained beforehand, e.g. in parallel, with
`telesocial train`.

The claims checked (and reported as they come out, held or not): DBSoC has the
lowest test MSE on both tasks; GBR is the worst by a wide margin (≈ 8–9× DBSoC's
test MSE in the paper: 0.0264 / 0.0031 and 0.0323 / 0.0036).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from schemas.errors import SchemaError

if TYPE_CHECKING:  # mcap loads with the data, not with the CLI
    from schemas.mcap_io import OnError

LEARNED: tuple[str, ...] = ("gbr", "lstm", "conv", "dbsoc")
LABELS = {
    "gbr": "GBR",
    "lstm": "LSTM",
    "conv": "CONV",
    "dbsoc": "DBSoC",
    "hardcoded": "hard-coded",
}
#: Table I of the paper: task → split → policy → MSE.
PAPER: dict[str, dict[str, dict[str, float]]] = {
    "group": {
        "train": {"gbr": 0.0232, "lstm": 0.0098, "conv": 0.0087, "dbsoc": 0.0018},
        "test": {"gbr": 0.0264, "lstm": 0.0120, "conv": 0.015, "dbsoc": 0.0031},
    },
    "follow": {
        "train": {"gbr": 0.0265, "lstm": 0.00334, "conv": 0.0079, "dbsoc": 0.0030},
        "test": {"gbr": 0.0323, "lstm": 0.00450, "conv": 0.0250, "dbsoc": 0.0036},
    },
}


def artifact_dir(root: Path, policy: str, task: str) -> Path:
    return root / f"{policy}-{task}"


def _reusable(path: Path, dataset_hash: str, seed: int) -> dict[str, Any] | None:
    from services.policy.artifact import ArtifactError, read_artifact

    try:
        manifest, _ = read_artifact(path)
    except ArtifactError:
        return None
    same_data = manifest.get("dataset", {}).get("hash") == dataset_hash
    same_seed = manifest.get("split", {}).get("seed") == seed
    return manifest if same_data and same_seed else None


def run_task(
    task: str,
    data: Sequence[Path],
    *,
    policies: Sequence[str],
    artifacts: Path,
    seed: int,
    reuse: bool,
    train_overrides: dict[str, Any],
    log: Any,
    command: str = "",
    errors: OnError = "skip",
) -> dict[str, Any]:
    """Train (or reuse) every policy of one task; their metrics and training times.
    `command` (this table's command line) is what the artifacts it trains record;
    `errors`, what reading the data does with an undecodable record (skip or raise)."""
    from schemas.mcap_io import rejections_line
    from services.policy.dataset import load_dataset
    from services.policy.registry import create
    from services.policy.train import evaluate, split_of, train_policy
    from services.policy.train_config import TrainConfig
    from telesocial.config import from_dict

    dataset = load_dataset(list(data), errors=errors)
    log(f"table1 {task}: {rejections_line(dataset.rejected)}")
    settings = from_dict(TrainConfig, {"seed": seed, **train_overrides})
    out: dict[str, Any] = {"dataset": dataset.describe(), "policies": {}}
    split = None
    for name in policies:
        path = artifact_dir(artifacts, name, task)
        manifest = _reusable(path, dataset.hash, seed) if reuse else None
        if manifest is None:
            trained = train_policy(
                name, task, dataset, path, settings=settings, log=log, command=command
            )
            manifest = trained.manifest
        else:
            log(f"table1 {task}: reusing {path} ({manifest['content_hash'][:12]})")
        if split is None:
            split = split_of(manifest)
        elif split != split_of(manifest):
            raise ValueError(f"{path} was trained on another split than the other policies")
        training = manifest.get("training", {})
        out["policies"][name] = {
            "artifact": str(path),
            "content_hash": manifest["content_hash"],
            "metrics": manifest["metrics"],
            "train_seconds": training.get("seconds"),
            "epochs": training.get("epochs"),
            "best_epoch": training.get("best_epoch"),
            "stopped": training.get("stopped"),
        }
    assert split is not None
    hardcoded = create("hardcoded")
    out["policies"]["hardcoded"] = {
        "metrics": {
            part: evaluate(hardcoded, dataset.select(getattr(split, part)))
            for part in ("train", "val", "test")
        }
    }
    out["split"] = {
        "seed": split.seed,
        "episodes": {p: len(getattr(split, p)) for p in ("train", "val", "test")},
        "steps": {
            p: sum(len(e) for e in dataset.select(getattr(split, p)))
            for p in ("train", "val", "test")
        },
    }
    return out


def claims(results: dict[str, Any]) -> dict[str, Any]:
    """The paper's two claims, checked on our numbers, per task."""
    out: dict[str, Any] = {}
    for task, res in results.items():
        test = {
            p: res["policies"][p]["metrics"]["test"]["mse"] for p in LEARNED if p in res["policies"]
        }
        if not test:
            continue
        ranking = sorted(test, key=lambda p: test[p])
        entry: dict[str, Any] = {"test_ranking": ranking}
        if "dbsoc" in test:
            entry["dbsoc_lowest_test"] = ranking[0] == "dbsoc"
        if "gbr" in test and "dbsoc" in test:
            entry["gbr_over_dbsoc_test"] = test["gbr"] / test["dbsoc"]
            paper = PAPER[task]["test"]
            entry["paper_gbr_over_dbsoc_test"] = paper["gbr"] / paper["dbsoc"]
            entry["gbr_worst_test"] = ranking[-1] == "gbr"
        out[task] = entry
    return out


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def markdown(results: dict[str, Any], checked: dict[str, Any], command: str) -> str:
    cols = [p for p in (*LEARNED, "hardcoded") if any(p in r["policies"] for r in results.values())]
    lines = [
        "# Table I: train and test MSE of DBSoC and the baselines",
        "",
        "Each cell: **ours** / paper. MSE of (v, ω) in m/s and rad/s, the mean over both,",
        "each policy's offline outputs over whole held-out episodes (what it does when it",
        "drives, step by step). Hard-coded is not in the paper's Table I.",
        "",
        "| task | split | " + " | ".join(LABELS[p] for p in cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for task, res in results.items():
        for part in ("train", "test"):
            cells = []
            for p in cols:
                ours = res["policies"].get(p, {}).get("metrics", {}).get(part, {}).get("mse")
                paper = PAPER.get(task, {}).get(part, {}).get(p)
                cells.append(f"**{_cell(ours)}** / {_cell(paper)}")
            lines.append(
                f"| {task.capitalize()} | {part.capitalize()} | " + " | ".join(cells) + " |"
            )
    lines += ["", "## The paper's claims here", ""]
    for task, entry in checked.items():
        ranking = " < ".join(LABELS[p] for p in entry["test_ranking"])
        lines.append(f"- **{task}**: test MSE ranking {ranking}.")
        if "dbsoc_lowest_test" in entry:
            held = "holds" if entry["dbsoc_lowest_test"] else "does not hold"
            lines.append(f"  DBSoC lowest on test: {held}.")
        if "gbr_over_dbsoc_test" in entry:
            lines.append(
                f"  GBR / DBSoC test MSE: {entry['gbr_over_dbsoc_test']:.2f}× "
                f"(paper {entry['paper_gbr_over_dbsoc_test']:.1f}×); GBR worst: "
                f"{'yes' if entry['gbr_worst_test'] else 'no'}."
            )
    lines += ["", "## Data, split and training", ""]
    for task, res in results.items():
        d, s = res["dataset"], res["split"]
        lines.append(
            f"- **{task}**: {d['steps']} steps in {d['episodes']} episodes "
            f"(dataset {d['hash'][:12]}); split seed {s['seed']}: "
            f"{s['episodes']['train']}/{s['episodes']['val']}/{s['episodes']['test']} episodes, "
            f"{s['steps']['train']}/{s['steps']['val']}/{s['steps']['test']} steps train/val/test."
        )
        for p in LEARNED:
            info = res["policies"].get(p)
            if info is None:
                continue
            val = info["metrics"]["val"]["mse"]
            lines.append(
                f"  - {LABELS[p]}: val MSE {_cell(val)}, trained {info['train_seconds'] or 0:.0f} s"
                f" ({info['epochs']} epochs, best {info['best_epoch']}; {info['stopped']}),"
                f" artifact {info['content_hash'][:12]}"
                if info.get("epochs") is not None
                else f"  - {LABELS[p]}: val MSE {_cell(val)}, trained "
                f"{info['train_seconds'] or 0:.0f} s, artifact {info['content_hash'][:12]}"
            )
    lines += ["", "Made by:", "", "```sh", command, "```", ""]
    return "\n".join(lines)


def add_table1_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--group", type=Path, nargs="+", help="group-task .mcap file(s)")
    parser.add_argument("--follow", type=Path, nargs="+", help="follow-task .mcap file(s)")
    parser.add_argument("--out", type=Path, default=Path("results/table1"), help="output folder")
    parser.add_argument(
        "--artifacts",
        type=Path,
        default=Path("data/artifacts"),
        help="where the trained policies go (<policy>-<task>/)",
    )
    parser.add_argument(
        "--policies", default=",".join(LEARNED), help="comma-separated (gbr,lstm,conv,dbsoc)"
    )
    parser.add_argument("--seed", type=int, default=0, help="weights, batches and split")
    parser.add_argument(
        "--reuse", action="store_true", help="read artifacts already trained on the same data"
    )
    parser.add_argument("--epochs", type=int, default=None, help="epoch cap per policy (30)")
    parser.add_argument("--max-minutes", type=float, default=None, help="time cap per policy")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )


def table1_main(ns: argparse.Namespace) -> int:
    from services.policy.registry import known_policies

    tasks = {t: getattr(ns, t) for t in ("group", "follow") if getattr(ns, t)}
    if not tasks:
        print("telesocial table1: give --group and/or --follow data", file=sys.stderr)
        return 2
    policies = [p.strip() for p in ns.policies.split(",") if p.strip()]
    unknown = [p for p in policies if p not in known_policies() or p == "hardcoded"]
    if unknown:
        print(f"telesocial table1: not learned policies: {unknown}", file=sys.stderr)
        return 2
    overrides = {
        k: v for k, v in (("epochs", ns.epochs), ("max_minutes", ns.max_minutes)) if v is not None
    }

    def log(line: str) -> None:
        if not ns.quiet:
            print(line, file=sys.stderr, flush=True)

    started = time.perf_counter()
    results: dict[str, Any] = {}
    try:
        for task, data in tasks.items():
            results[task] = run_task(
                task,
                data,
                policies=policies,
                artifacts=ns.artifacts,
                seed=ns.seed,
                reuse=ns.reuse,
                train_overrides=overrides,
                log=log,
                command=getattr(ns, "command_line", ""),
                errors="raise" if ns.strict else "skip",
            )
    except (SchemaError, ValueError, OSError) as exc:
        print(f"telesocial table1: {exc}", file=sys.stderr)
        return 2
    checked = claims(results)
    command = "telesocial table1 " + " ".join(
        [f"--{t} " + " ".join(str(p) for p in d) for t, d in tasks.items()]
        + [f"--artifacts {ns.artifacts}", f"--out {ns.out}", f"--seed {ns.seed}"]
        + (["--reuse"] if ns.reuse else [])
        + ([f"--policies {ns.policies}"] if policies != list(LEARNED) else [])
        + [f"--{k.replace('_', '-')} {v}" for k, v in overrides.items()]
    )
    ns.out.mkdir(parents=True, exist_ok=True)
    report = {"paper": PAPER, "results": results, "claims": checked, "command": command}
    (ns.out / "table1.json").write_text(json.dumps(report, indent=2) + "\n")
    (ns.out / "table1.md").write_text(markdown(results, checked, command))
    for task, entry in checked.items():
        ratio = entry.get("gbr_over_dbsoc_test")
        print(
            f"table1 {task}: test ranking {' < '.join(entry['test_ranking'])}"
            + (f"; GBR/DBSoC {ratio:.2f}x" if ratio is not None else "")
        )
    elapsed = time.perf_counter() - started
    print(f"table1: wrote {ns.out / 'table1.md'} and table1.json in {elapsed:.0f} s")
    return 0
