"""The robustness grid's files: grid.json, README.md with the tables, a heat map per metric.

Each heat map has a panel per (tracker, task): rows are bystanders × false
positives, columns misses × laser noise, a cell's colour its value (green is
good whichever way the metric runs). With an earlier grid (`before`), README.md
sets the tracker's figures of both side by side, cell by cell.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from evaluation.robustness_cells import (
    BYSTANDERS,
    FP_FACTORS,
    METRICS,
    MISS_FACTORS,
    NOISE_FACTORS,
    TRACKERS,
)
from evaluation.tracking_eval import _dumps
from telesocial.provenance import markdown_block

#: The issue's stress cell (bystanders 4-5, x2 false positives, x2 misses) and its bars.
STRESS = {"bystanders": [4, 5], "fp": 2, "miss": 2, "noise": 1}
STRESS_BARS = (("target_accuracy", 0.95), ("IDF1", 0.80))
#: The default sensors (with the default bystanders 0-3 split over the first two rows).
DEFAULTS = ({"bystanders": [0, 1], "fp": 1, "miss": 1, "noise": 1},
            {"bystanders": [2, 3], "fp": 1, "miss": 1, "noise": 1})  # fmt: skip


def _matches(cell: dict[str, Any], want: dict[str, Any]) -> bool:
    return all(list(cell[k]) == v if k == "bystanders" else cell[k] == v for k, v in want.items())


def _fmt(value: Any, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return fmt.format(int(value) if fmt == "{:d}" else value)


def _label(cell: dict[str, Any]) -> str:
    lo, hi = cell["bystanders"]
    return f"{cell['task']} · {lo}-{hi} · fp×{cell['fp']} · miss×{cell['miss']} · σ×{cell['noise']}"


def key_cells(grid: dict[str, Any], before: dict[str, Any] | None) -> list[str]:
    """The stress and default cells of each task, before (if given) and now."""
    header = "| cell | tracker | " + " | ".join(m for m, _, _ in METRICS) + " |"
    lines = [header, "|---|---|" + "---:|" * len(METRICS)]
    old = {c["key"]: c for c in before["cells"]} if before else {}
    for want in (STRESS, *DEFAULTS):
        for cell in grid["cells"]:
            if not _matches(cell["cell"], want):
                continue
            rows = [("naive", cell["scores"]["naive"])]
            if cell["key"] in old:
                rows.append((f"tracker before ({before['revision'][:7]})",  # type: ignore[index]
                             old[cell["key"]]["scores"]["tracker"]))  # fmt: skip
            rows.append(("tracker", cell["scores"]["tracker"]))
            for name, scores in rows:
                values = " | ".join(_fmt(scores.get(m), f) for m, f, _ in METRICS)
                lines.append(f"| {_label(cell['cell'])} | {name} | {values} |")
    return lines


def full_table(grid: dict[str, Any], before: dict[str, Any] | None) -> list[str]:
    """Every cell: the tracker's metrics (and before's, if given), then naive's."""
    old = {c["key"]: c for c in before["cells"]} if before else {}
    cols = []
    for m, _, _ in METRICS:
        if old:
            cols.append(f"{m} before")
        cols.append(m)
    cols += [f"naive {m}" for m, _, _ in METRICS]
    lines = ["| cell | " + " | ".join(cols) + " |", "|---|" + "---:|" * len(cols)]
    for cell in grid["cells"]:
        ours, naive = cell["scores"]["tracker"], cell["scores"]["naive"]
        prev = old.get(cell["key"], {}).get("scores", {}).get("tracker", {})
        values = []
        for m, f, _ in METRICS:
            if old:
                values.append(_fmt(prev.get(m), f))
            values.append(_fmt(ours.get(m), f))
        values += [_fmt(naive.get(m), f) for m, f, _ in METRICS]
        lines.append(f"| {_label(cell['cell'])} | " + " | ".join(values) + " |")
    return lines


def heat_maps(grid: dict[str, Any], out: Path) -> list[str]:
    """One PNG per metric; returns the file names."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = sorted({c["cell"]["task"] for c in grid["cells"]}, key=["group", "follow"].index)
    rows = [(b, fp) for b in BYSTANDERS for fp in FP_FACTORS]
    cols = [(miss, noise) for miss in MISS_FACTORS for noise in NOISE_FACTORS]
    by_key = {
        (c["cell"]["task"], tuple(c["cell"]["bystanders"]), c["cell"]["fp"], c["cell"]["miss"],
         c["cell"]["noise"]): c["scores"]
        for c in grid["cells"]
    }  # fmt: skip
    names = []
    for metric, fmt, higher in METRICS:
        fig, axes = plt.subplots(
            len(TRACKERS), len(tasks), figsize=(5.2 * len(tasks), 8.6), squeeze=False
        )
        values = {
            (name, task): np.array(
                [
                    [
                        float(by_key.get((task, b, fp, m, s), {}).get(name, {}).get(metric, np.nan))
                        for m, s in cols
                    ]
                    for b, fp in rows
                ]
            )
            for name in TRACKERS
            for task in tasks
        }
        finite = np.concatenate([v[np.isfinite(v)] for v in values.values()] + [np.zeros(0)])
        lo, hi = (float(finite.min()), float(finite.max())) if len(finite) else (0.0, 1.0)
        cmap = "RdYlGn" if higher else "RdYlGn_r"
        for i, name in enumerate(TRACKERS):
            for j, task in enumerate(tasks):
                ax = axes[i][j]
                grid_values = values[(name, task)]
                image = ax.imshow(grid_values, cmap=cmap, vmin=lo, vmax=hi if hi > lo else lo + 1)
                for (r, c), v in np.ndenumerate(grid_values):
                    if math.isfinite(v):
                        text = fmt.format(int(v)) if fmt == "{:d}" else fmt.format(v)
                        ax.text(c, r, text, ha="center", va="center", fontsize=6.5)
                ax.set_xticks(range(len(cols)), [f"m×{m}\nσ×{s}" for m, s in cols], fontsize=7)
                ax.set_yticks(
                    range(len(rows)), [f"b{b[0]}-{b[1]} fp×{fp}" for b, fp in rows], fontsize=7
                )
                ax.set_title(f"{name} · {task}", fontsize=9)
        fig.colorbar(image, ax=axes, shrink=0.6, label=metric)
        fig.suptitle(f"{metric} over the robustness grid (revision {grid['revision'][:7]})")
        path = out / f"{metric}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        names.append(path.name)
    return names


def write_report(grid: dict[str, Any], out: Path, before: dict[str, Any] | None = None) -> None:
    """grid.json, the heat maps and README.md under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid.json").write_text(_dumps(grid, indent=2) + "\n")
    images = heat_maps(grid, out)
    steps = sum(c["steps"] for c in grid["cells"])
    lines = [
        "# Tracking robustness grid",
        "",
        markdown_block(grid),
        f"{len(grid['cells'])} cells × {grid['episodes']} episodes"
        f" of {grid['episode_seconds']:g} s,"
        f" seed {grid['seed']} (tuning seed {grid['tuning_seed']} never enters the grid);"
        f" {steps} steps. Knobs and scoring: evaluation/robustness.py.",
        "",
        "## Key cells",
        "",
        *key_cells(grid, before),
        "",
        "## Heat maps",
        "",
        *[f"- `{name}`" for name in images],
        "",
        "## Every cell",
        "",
        *full_table(grid, before),
        "",
    ]
    (out / "README.md").write_text("\n".join(lines))


def load(path: Path) -> dict[str, Any]:
    return dict(json.loads(path.read_text()))
