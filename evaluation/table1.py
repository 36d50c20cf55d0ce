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

`--seeds 0,1,2` trains (or reuses) every policy once per seed, in
`--artifacts/s<seed>/<policy>-<task>`, and reports each cell as the mean, the
standard deviation and the range over seeds, with every seed's numbers too. The
seed draws the initial weights, the batch order and the episode split, so the
spread holds both the training's and the test set's variation: a claim such as
"GBR below DBSoC" is made only when it holds on every seed. Each seed's test
outputs also give Fig. 5's |ω| > 0.5 shares (the paper: GBR "does not use large
angular velocities") for the demonstrations and every policy.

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
from services.policy.train_config import SPLIT_UNITS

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


def parse_seeds(text: str) -> list[int]:
    """'0,1,2', '0-2' or a mix: the seeds in order, each once."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        low, _, high = part.partition("-")
        try:
            lo, hi = int(low), int(high or low)
        except ValueError:
            raise ValueError(f"bad seeds {text!r}: want e.g. 0,1,2 or 0-2") from None
        if lo < 0 or hi < lo:
            raise ValueError(f"bad seeds {text!r}: want e.g. 0,1,2 or 0-2")
        seeds += [s for s in range(lo, hi + 1) if s not in seeds]
    if not seeds:
        raise ValueError(f"bad seeds {text!r}: want e.g. 0,1,2 or 0-2")
    return seeds


def artifact_dir(root: Path, policy: str, task: str) -> Path:
    return root / f"{policy}-{task}"


def _reusable(
    path: Path, dataset_hash: str, seed: int, unit: str = "episodes"
) -> dict[str, Any] | None:
    from services.policy.artifact import ArtifactError, read_artifact

    try:
        manifest, _ = read_artifact(path)
    except ArtifactError:
        return None
    split = manifest.get("split", {})
    same_data = manifest.get("dataset", {}).get("hash") == dataset_hash
    same_split = split.get("seed") == seed and split.get("unit", "episodes") == unit
    return manifest if same_data and same_split else None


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
        unit = settings.split
        manifest = _reusable(path, dataset.hash, seed, unit) if reuse else None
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
            part: evaluate(hardcoded, split.episodes(dataset, part))
            for part in ("train", "val", "test")
        }
    }
    out["large_omega_share"] = large_omega_shares(
        split.episodes(dataset, "test"), {n: artifact_dir(artifacts, n, task) for n in policies}
    )
    out["split"] = {
        "unit": split.unit,
        "seed": split.seed,
        "episodes": {p: len(getattr(split, p)) for p in ("train", "val", "test")},
        "steps": {p: split.steps(dataset, p) for p in ("train", "val", "test")},
    }
    return out


#: |ω| above this counts as a large turn rate (Fig. 5; plot_outputs uses the same).
LARGE_OMEGA = 0.5


def large_omega_shares(episodes: Sequence[Any], paths: dict[str, Path]) -> dict[str, float]:
    """The share of test steps with |ω| > LARGE_OMEGA: demonstrated, and per policy."""
    import numpy as np

    from services.policy.registry import load_artifact

    demonstrated = np.concatenate([e.labelled for e in episodes]).astype(np.float64)
    shares = {"demonstrated": float((np.abs(demonstrated[:, 1]) > LARGE_OMEGA).mean())}
    for name, path in paths.items():
        policy = load_artifact(path)
        out = np.concatenate([policy.predict(e.tracks)[e.samples] for e in episodes])
        shares[name] = float((np.abs(out[:, 1]) > LARGE_OMEGA).mean())
    return shares


def spread(values: Sequence[float]) -> dict[str, float]:
    """Mean, sample standard deviation (0 for one value), min and max."""
    import statistics

    return {
        "n": len(values),
        "mean": statistics.fmean(values),
        "sd": statistics.stdev(values) if len(values) > 1 else 0.0,
        "min": min(values),
        "max": max(values),
    }


def summarise(runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """One task's runs (seed -> run_task's result) as spreads per policy and split."""
    first = next(iter(runs.values()))
    mse = {
        name: {
            part: spread([r["policies"][name]["metrics"][part]["mse"] for r in runs.values()])
            for part in ("train", "val", "test")
        }
        for name in first["policies"]
    }
    shares = {
        name: spread([r["large_omega_share"][name] for r in runs.values()])
        for name in first["large_omega_share"]
    }
    return {"mse": mse, "large_omega_share": shares}


def claims(results: dict[str, Any]) -> dict[str, Any]:
    """The paper's two claims, checked on our numbers, per task: on every seed's run,
    and whether they hold on all of them (the statement the data can carry)."""
    out: dict[str, Any] = {}
    for task, res in results.items():
        per_seed: dict[str, Any] = {}
        for seed, run in res["seeds"].items():
            test = {
                p: run["policies"][p]["metrics"]["test"]["mse"]
                for p in LEARNED
                if p in run["policies"]
            }
            if not test:
                continue
            ranking = sorted(test, key=lambda p: test[p])
            entry: dict[str, Any] = {"test_ranking": ranking}
            if "dbsoc" in test:
                entry["dbsoc_lowest_test"] = ranking[0] == "dbsoc"
            if "gbr" in test and "dbsoc" in test:
                entry["gbr_over_dbsoc_test"] = test["gbr"] / test["dbsoc"]
                entry["gbr_worst_test"] = ranking[-1] == "gbr"
            per_seed[seed] = entry
        if not per_seed:
            continue
        runs = list(per_seed.values())
        task_claims: dict[str, Any] = {"seeds": per_seed, "n_seeds": len(runs)}
        mean_test = {p: v["test"]["mean"] for p, v in res["summary"]["mse"].items() if p in LEARNED}
        task_claims["mean_test_ranking"] = sorted(mean_test, key=lambda p: mean_test[p])
        if all("dbsoc_lowest_test" in r for r in runs):
            task_claims["dbsoc_lowest_test_seeds"] = sum(r["dbsoc_lowest_test"] for r in runs)
        if all("gbr_over_dbsoc_test" in r for r in runs):
            ratios = [r["gbr_over_dbsoc_test"] for r in runs]
            task_claims["gbr_over_dbsoc_test"] = spread(ratios)
            paper = PAPER[task]["test"]
            task_claims["paper_gbr_over_dbsoc_test"] = paper["gbr"] / paper["dbsoc"]
            task_claims["gbr_worst_test_seeds"] = sum(r["gbr_worst_test"] for r in runs)
            task_claims["gbr_below_dbsoc_seeds"] = sum(x < 1.0 for x in ratios)
        out[task] = task_claims
    return out


def _cell(value: float | None) -> str:
    return "—" if value is None else f"{value:.4f}"


def _spread_cell(stats: dict[str, float] | None, digits: int = 4) -> str:
    if stats is None:
        return "—"
    if stats["n"] == 1:
        return f"{stats['mean']:.{digits}f}"
    return (
        f"{stats['mean']:.{digits}f} ± {stats['sd']:.{digits}f} "
        f"({stats['min']:.{digits}f}–{stats['max']:.{digits}f})"
    )


def _held(count: int, n: int) -> str:
    return (
        "holds on every seed"
        if count == n
        else ("holds on no seed" if count == 0 else f"holds on {count} of {n} seeds")
    )


def markdown(results: dict[str, Any], checked: dict[str, Any], record: dict[str, str]) -> str:
    from telesocial.provenance import markdown_block

    cols = [
        p
        for p in (*LEARNED, "hardcoded")
        if any(p in r["summary"]["mse"] for r in results.values())
    ]
    seeds = sorted({s for r in results.values() for s in r["seeds"]}, key=int)
    lines = [
        "# Table I: train and test MSE of DBSoC and the baselines",
        "",
        markdown_block(record),
        f"Seeds {', '.join(seeds)}. Each cell: **ours**, the mean ± standard deviation"
        " (min–max) over seeds, / the paper's. MSE of (v, ω) in m/s and rad/s, the mean",
        "over both, each policy's offline outputs over whole held-out episodes (what it",
        "does when it drives, step by step). The seed draws the weights, the batches and",
        "the episode split. Hard-coded is not in the paper's Table I.",
        "",
        "| task | split | " + " | ".join(LABELS[p] for p in cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for task, res in results.items():
        for part in ("train", "test"):
            cells = []
            for p in cols:
                ours = res["summary"]["mse"].get(p, {}).get(part)
                paper = PAPER.get(task, {}).get(part, {}).get(p)
                cells.append(f"**{_spread_cell(ours)}** / {_cell(paper)}")
            lines.append(
                f"| {task.capitalize()} | {part.capitalize()} | " + " | ".join(cells) + " |"
            )
    lines += ["", "Test MSE by seed:", "", "| task | seed | " + " | ".join(LABELS[p] for p in cols)]
    lines[-1] += " |"
    lines.append("|---|---|" + "---|" * len(cols))
    for task, res in results.items():
        for seed, run in res["seeds"].items():
            cells = [
                _cell(run["policies"].get(p, {}).get("metrics", {}).get("test", {}).get("mse"))
                for p in cols
            ]
            lines.append(f"| {task} | {seed} | " + " | ".join(cells) + " |")
    lines += ["", "## The paper's claims here", ""]
    for task, entry in checked.items():
        n = entry["n_seeds"]
        ranking = " < ".join(LABELS[p] for p in entry["mean_test_ranking"])
        lines.append(f"- **{task}**: test MSE ranking of the means {ranking}.")
        per_seed = "; ".join(
            f"seed {seed}: " + " < ".join(LABELS[p] for p in e["test_ranking"])
            for seed, e in entry["seeds"].items()
        )
        lines.append(f"  By seed: {per_seed}.")
        if "dbsoc_lowest_test_seeds" in entry:
            lines.append(f"  DBSoC lowest on test: {_held(entry['dbsoc_lowest_test_seeds'], n)}.")
        if "gbr_over_dbsoc_test" in entry:
            ratio = entry["gbr_over_dbsoc_test"]
            lines.append(
                f"  GBR / DBSoC test MSE: {_spread_cell(ratio, 2)}× "
                f"(paper {entry['paper_gbr_over_dbsoc_test']:.1f}×); "
                f"GBR below DBSoC: {_held(entry['gbr_below_dbsoc_seeds'], n)}; "
                f"GBR worst: {_held(entry['gbr_worst_test_seeds'], n)}."
            )
    lines += [
        "",
        f"## Fig. 5: share of test outputs with |ω| > {LARGE_OMEGA} rad/s",
        "",
        "| task | demonstrated | " + " | ".join(LABELS[p] for p in cols if p in LEARNED) + " |",
        "|---|---|" + "---|" * len([p for p in cols if p in LEARNED]),
    ]
    for task, res in results.items():
        shares = res["summary"]["large_omega_share"]
        cells = [_spread_cell(shares.get(p), 3) for p in ("demonstrated", *LEARNED) if p in shares]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += ["", "## Data, split and training", ""]
    for task, res in results.items():
        for seed, run in res["seeds"].items():
            d, s = run["dataset"], run["split"]
            lines.append(
                f"- **{task}, seed {seed}**: {d['steps']} steps in {d['episodes']} episodes "
                f"(dataset {d['hash'][:12]}); split "
                f"{s['episodes']['train']}/{s['episodes']['val']}/{s['episodes']['test']} "
                f"episodes, {s['steps']['train']}/{s['steps']['val']}/{s['steps']['test']} "
                "steps train/val/test."
            )
            for p in LEARNED:
                info = run["policies"].get(p)
                if info is None:
                    continue
                val = info["metrics"]["val"]["mse"]
                epochs = (
                    f" ({info['epochs']} epochs, best {info['best_epoch']}; {info['stopped']})"
                    if info.get("epochs") is not None
                    else ""
                )
                lines.append(
                    f"  - {LABELS[p]}: val MSE {_cell(val)}, trained "
                    f"{info['train_seconds'] or 0:.0f} s{epochs}, artifact "
                    f"{info['content_hash'][:12]}"
                )
    lines.append("")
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
        "--seeds",
        default=None,
        help="several seeds, e.g. 0,1,2 or 0-2: artifacts in --artifacts/s<seed>/ (--seed: one)",
    )
    parser.add_argument(
        "--reuse", action="store_true", help="read artifacts already trained on the same data"
    )
    parser.add_argument("--epochs", type=int, default=None, help="epoch cap per policy (30)")
    parser.add_argument("--max-minutes", type=float, default=None, help="time cap per policy")
    parser.add_argument(
        "--split",
        choices=SPLIT_UNITS,
        default="episodes",
        help="hold out whole episodes (ours) or samples at random (the paper's reading)",
    )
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
    overrides: dict[str, Any] = {
        k: v for k, v in (("epochs", ns.epochs), ("max_minutes", ns.max_minutes)) if v is not None
    }
    if ns.split != "episodes":
        overrides["split"] = ns.split

    def log(line: str) -> None:
        if not ns.quiet:
            print(line, file=sys.stderr, flush=True)

    try:
        seeds = parse_seeds(ns.seeds) if ns.seeds else [ns.seed]
    except ValueError as exc:
        print(f"telesocial table1: {exc}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    results: dict[str, Any] = {}
    try:
        for task, data in tasks.items():
            runs: dict[str, Any] = {}
            for seed in seeds:
                runs[str(seed)] = run_task(
                    task,
                    data,
                    policies=policies,
                    artifacts=ns.artifacts / f"s{seed}" if ns.seeds else ns.artifacts,
                    seed=seed,
                    reuse=ns.reuse,
                    train_overrides=overrides,
                    log=log,
                    command=getattr(ns, "command_line", ""),
                    errors="raise" if ns.strict else "skip",
                )
            results[task] = {"seeds": runs, "summary": summarise(runs)}
    except (SchemaError, ValueError, OSError) as exc:
        print(f"telesocial table1: {exc}", file=sys.stderr)
        return 2
    checked = claims(results)
    command = "telesocial table1 " + " ".join(
        [f"--{t} " + " ".join(str(p) for p in d) for t, d in tasks.items()]
        + [f"--artifacts {ns.artifacts}", f"--out {ns.out}"]
        + ([f"--seeds {ns.seeds}"] if ns.seeds else [f"--seed {ns.seed}"])
        + (["--reuse"] if ns.reuse else [])
        + ([f"--policies {ns.policies}"] if policies != list(LEARNED) else [])
        + [f"--{k.replace('_', '-')} {v}" for k, v in overrides.items()]
    )
    from telesocial.provenance import made

    record = made(command)
    ns.out.mkdir(parents=True, exist_ok=True)
    report = {**record, "paper": PAPER, "results": results, "claims": checked}
    (ns.out / "table1.json").write_text(json.dumps(report, indent=2) + "\n")
    (ns.out / "table1.md").write_text(markdown(results, checked, record))
    for task, entry in checked.items():
        ratio = entry.get("gbr_over_dbsoc_test")
        print(
            f"table1 {task}: test ranking of the means {' < '.join(entry['mean_test_ranking'])}"
            + (
                f"; GBR/DBSoC {ratio['mean']:.2f}x ({ratio['min']:.2f}-{ratio['max']:.2f})"
                if ratio is not None
                else ""
            )
        )
    elapsed = time.perf_counter() - started
    print(f"table1: wrote {ns.out / 'table1.md'} and table1.json in {elapsed:.0f} s")
    return 0
