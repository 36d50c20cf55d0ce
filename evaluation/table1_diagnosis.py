"""`telesocial table1-diagnosis`: the factors behind Table I, one table each, from artifacts.

Reads trained artifacts laid out as `<artifacts>/<setting>/s<seed>/<policy>-<task>/`
(one setting a factor's level: `episodes`, `windows`, `gbr-defaults`, ...) and the
error floors of `telesocial floor` (`<floors>/floor-<task>.json`), and writes, per
setting and task, every policy's test MSE over seeds (mean ± sd), the GBR/DBSoC
ratio seed by seed, the floor on the same test episodes beside them, and each
run's training time. Nothing is trained here: the numbers are the manifests'.

`--test-data TASK=FILE` also scores every artifact of that task on a held-out
collection of another run seed, which no artifact trained, stopped or was chosen
on: the one test set that is the same for every setting (a data-size curve needs
it, and it shows what a split by windows promises against what new episodes give).

```sh
telesocial table1-diagnosis --artifacts data/diag --floors results/table1/diagnosis \\
    --test-data group=data/heldout/group-test.mcap --out results/table1/diagnosis/tables.json
```

`--keep PREVIOUS.json` carries over every run of an earlier tables.json whose
(setting, task, policy, seed) has no artifact now, marked `"carried": true`: a
study whose artifacts were trained on other machines, or deleted after their
numbers were read, is extended with new seeds without training the old ones
again. A carried run is the earlier read's numbers, not a new measurement; the
held-out collection must be the same file (`collect` is deterministic, and the
command that made it is in the diagnosis).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

POLICIES: tuple[str, ...] = ("gbr", "lstm", "conv", "dbsoc")


def _spread(values: list[float]) -> dict[str, float] | None:
    from evaluation.table1 import spread

    return spread(values) if values else None


def read_runs(
    root: Path, heldout: dict[str, Any] | None = None
) -> dict[str, dict[str, dict[str, dict[int, dict[str, Any]]]]]:
    """setting → task → policy → seed → the manifest's metrics, split and training;
    with `heldout` (task → a loaded Dataset), each artifact's MSE on it too."""
    from services.policy.artifact import ArtifactError, read_artifact
    from services.policy.registry import load_artifact
    from services.policy.train import evaluate

    out: dict[str, Any] = {}
    for manifest_path in sorted(root.glob("*/s*/*/manifest.json")):
        run_dir = manifest_path.parent
        setting, seed_dir = run_dir.parent.parent.name, run_dir.parent.name
        try:
            manifest, _ = read_artifact(run_dir)
        except ArtifactError as exc:
            print(f"table1-diagnosis: skipping {run_dir}: {exc}", file=sys.stderr)
            continue
        seed = int(seed_dir[1:])
        training = manifest.get("training", {})
        entry = {
            "test": manifest["metrics"]["test"]["mse"],
            "train": manifest["metrics"]["train"]["mse"],
            "val": manifest["metrics"]["val"]["mse"],
            "seconds": training.get("seconds"),
            "best_epoch": training.get("best_epoch"),
            "stopped": training.get("stopped", ""),
            "split": manifest["split"],
            "file": manifest["dataset"]["files"][0]["name"],
            "revision": manifest.get("source_revision", ""),
        }
        task = manifest["task"]
        if heldout and task in heldout:
            dataset = heldout[task]
            if dataset.hash == manifest["dataset"]["hash"]:
                raise ValueError(f"{run_dir} was trained on the held-out data")
            entry["heldout"] = evaluate(load_artifact(run_dir), dataset.episodes)["mse"]
        out.setdefault(setting, {}).setdefault(task, {}).setdefault(manifest["policy"], {})[
            seed
        ] = entry
    return out


def floor_of(floors: dict[str, Any], task: str, run: dict[str, Any]) -> dict[str, float] | None:
    """The floor on the run's own test samples: its test episodes (a split by episodes);
    all episodes for a split by windows, whose test samples are spread over all of them."""
    from evaluation.error_floor import floor_over

    result = floors.get(task)
    if result is None or result["file"] != run["file"]:
        return None  # no floor measured for the data this run was trained on
    split = run["split"]
    keys = None if split.get("unit", "episodes") == "windows" else list(split["test"])
    return floor_over(result, keys)


def tabulate(runs: dict[str, Any], floors: dict[str, Any]) -> dict[str, Any]:
    """Per setting and task: spreads over seeds, the GBR/DBSoC ratio per seed, floors."""
    tables: dict[str, Any] = {}
    for setting, tasks in runs.items():
        for task, policies in tasks.items():
            cell: dict[str, Any] = {"policies": {}, "ratio": {}, "floor": {}}
            for policy, seeds in policies.items():
                cell["policies"][policy] = {
                    "test": _spread([r["test"] for r in seeds.values()]),
                    "heldout": _spread([r["heldout"] for r in seeds.values() if "heldout" in r]),
                    "train": _spread([r["train"] for r in seeds.values()]),
                    "seconds": _spread([r["seconds"] or 0.0 for r in seeds.values()]),
                    "seeds": {s: r["test"] for s, r in sorted(seeds.items())},
                    "stopped": sorted({r["stopped"] for r in seeds.values()}),
                }
            gbr, dbsoc = policies.get("gbr", {}), policies.get("dbsoc", {})
            common = sorted(set(gbr) & set(dbsoc))
            ratios = {s: gbr[s]["test"] / dbsoc[s]["test"] for s in common}
            cell["ratio"] = {"seeds": ratios, "spread": _spread(list(ratios.values()))}
            held = {
                s: gbr[s]["heldout"] / dbsoc[s]["heldout"]
                for s in common
                if "heldout" in gbr[s] and "heldout" in dbsoc[s]
            }
            cell["heldout_ratio"] = {"seeds": held, "spread": _spread(list(held.values()))}
            any_runs = next(iter(policies.values()))
            per_seed = {s: floor_of(floors, task, r) for s, r in sorted(any_runs.items())}
            if per_seed and all(v is not None for v in per_seed.values()):
                names = next(iter(per_seed.values())).keys()  # type: ignore[union-attr]
                cell["floor"] = {
                    n: _spread([v[n] for v in per_seed.values()])  # type: ignore[index]
                    for n in names
                }
            tables.setdefault(setting, {})[task] = cell
    return tables


def _fmt(stats: dict[str, float] | None, digits: int = 4) -> str:
    if stats is None:
        return "—"
    if stats["n"] == 1:
        return f"{stats['mean']:.{digits}f}"
    return f"{stats['mean']:.{digits}f} ± {stats['sd']:.{digits}f}"


def markdown(tables: dict[str, Any]) -> str:
    """One table per setting: test MSE of each policy, the ratio, the floors."""
    lines: list[str] = []
    for setting, tasks in tables.items():
        lines += [f"### {setting}", ""]
        lines.append(
            "| task | GBR | LSTM | CONV | DBSoC | GBR/DBSoC by seed | floor: noise / oracle / "
            "seen / tracks | DBSoC / oracle | DBSoC min per run |"
        )
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for task, cell in tasks.items():
            p = cell["policies"]
            ratio = cell["ratio"]
            by_seed = ", ".join(f"{v:.2f}" for v in ratio["seeds"].values()) or "—"
            floor = cell["floor"]
            floors = (
                " / ".join(_fmt(floor.get(n)) for n in ("noise", "oracle", "seen", "tracks"))
                if floor
                else "—"
            )
            over = "—"
            if floor and "dbsoc" in p and floor.get("oracle"):
                over = f"{p['dbsoc']['test']['mean'] / floor['oracle']['mean']:.0f}x"
            minutes = "—"
            if "dbsoc" in p and p["dbsoc"]["seconds"]:
                s = p["dbsoc"]["seconds"]
                minutes = f"{s['min'] / 60:.1f}–{s['max'] / 60:.1f}"
            lines.append(
                f"| {task} | "
                + " | ".join(_fmt(p[n]["test"]) if n in p else "—" for n in POLICIES)
                + f" | {by_seed} ({_fmt(ratio['spread'], 2)}) | {floors} | {over} | {minutes} |"
            )
            held = cell.get("heldout_ratio", {})
            if any(p[n]["heldout"] for n in p):
                by_seed = ", ".join(f"{v:.2f}" for v in held["seeds"].values()) or "—"
                lines.append(
                    f"| {task}, held-out seed | "
                    + " | ".join(_fmt(p[n]["heldout"]) if n in p else "—" for n in POLICIES)
                    + f" | {by_seed} ({_fmt(held['spread'], 2)}) | | | |"
                )
        lines.append("")
    return "\n".join(lines)


def carry_over(runs: dict[str, Any], previous: dict[str, Any]) -> int:
    """Add to `runs` the runs of `previous` (an earlier tables.json's "runs") that it
    lacks, marked carried; returns how many were added."""
    added = 0
    for setting, tasks in previous.items():
        for task, policies in tasks.items():
            for policy, seeds in policies.items():
                for seed_text, entry in seeds.items():
                    mine = runs.setdefault(setting, {}).setdefault(task, {}).setdefault(policy, {})
                    seed = int(seed_text)
                    if seed not in mine:
                        mine[seed] = {**entry, "carried": True}
                        added += 1
    return added


def diagnosis_main(ns: argparse.Namespace) -> int:
    from services.policy.dataset import load_dataset
    from telesocial.provenance import made

    heldout = {}
    for item in ns.test_data:
        task, sep, path = item.partition("=")
        if not sep or not path:
            print(f"table1-diagnosis: --test-data wants TASK=FILE, got {item!r}", file=sys.stderr)
            return 2
        heldout[task] = load_dataset([Path(path)])
    try:
        runs = read_runs(ns.artifacts, heldout)
    except ValueError as exc:
        print(f"table1-diagnosis: {exc}", file=sys.stderr)
        return 2
    if getattr(ns, "keep", None) is not None:
        try:
            previous = json.loads(ns.keep.read_text())["runs"]
        except (OSError, ValueError, KeyError) as exc:
            print(f"table1-diagnosis: --keep {ns.keep}: {exc}", file=sys.stderr)
            return 2
        added = carry_over(runs, previous)
        print(f"table1-diagnosis: {added} runs carried over from {ns.keep}", file=sys.stderr)
    if not runs:
        print(f"table1-diagnosis: no artifacts under {ns.artifacts}/*/s*/", file=sys.stderr)
        return 2
    floors: dict[str, Any] = {}
    for path in sorted(ns.floors.glob("floor-*.json")):
        data = json.loads(path.read_text())
        floors[data["task"]] = data
    tables = tabulate(runs, floors)
    record = made(getattr(ns, "command_line", "") or "telesocial table1-diagnosis")
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    ns.out.write_text(json.dumps({**record, "tables": tables, "runs": runs}, indent=1) + "\n")
    from telesocial.provenance import markdown_block

    text = markdown(tables)
    header = f"# Table I's factors, from the artifacts\n\n{markdown_block(record)}\n"
    ns.out.with_suffix(".md").write_text(header + text)
    print(text)
    return 0


def add_diagnosis_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--artifacts", type=Path, required=True, help="<setting>/s<seed>/ dirs")
    parser.add_argument("--floors", type=Path, required=True, help="folder of floor-<task>.json")
    parser.add_argument("--out", type=Path, required=True, help="JSON to write (and .md beside)")
    parser.add_argument(
        "--test-data",
        action="append",
        default=[],
        metavar="TASK=FILE",
        help="a held-out collection (another run seed) every artifact of TASK is scored on",
    )
    parser.add_argument(
        "--keep",
        type=Path,
        default=None,
        metavar="PREVIOUS.json",
        help="carry over the runs of an earlier tables.json that have no artifact now",
    )
