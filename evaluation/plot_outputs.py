"""`telesocial plot-outputs`: the DBSoC paper's Fig. 5, output distributions on test data.

One panel per learned policy: the demonstrated (v, ω) of the held-out test
episodes (blue) overlaid with what the policy outputs on the same steps (red).
The policies are the artifacts Table I trained (`--artifacts/<policy>-<task>`);
the test episodes are the ones their manifests recorded, so nothing a policy
trained on is plotted. A JSON file next to the PNG holds per-policy numbers for
what the figure shows by eye: the spread of ω, how often |ω| is large, how much
the outputs scatter around the origin, and the test MSE.

```sh
telesocial plot-outputs --task follow --data data/follow.mcap --artifacts data/artifacts \\
    --out results/fig5/follow.png
```
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from evaluation.table1 import LABELS, LARGE_OMEGA, LEARNED, artifact_dir
from schemas.errors import SchemaError

if TYPE_CHECKING:  # mcap loads with the data, not with the CLI
    from schemas.mcap_io import OnError

# |ω| above LARGE_OMEGA counts as a large turn rate (the paper: GBR "does not use
# large angular velocities"); Table I reports the same shares over every seed.
#: Within this of (0, 0) (both |v| and |ω|) an output counts as "around the origin".
NEAR_ORIGIN = 0.05


def describe(values: np.ndarray) -> dict[str, float]:
    return {
        "v_mean": float(values[:, 0].mean()),
        "v_std": float(values[:, 0].std()),
        "omega_std": float(values[:, 1].std()),
        "large_omega_fraction": float((np.abs(values[:, 1]) > LARGE_OMEGA).mean()),
        "near_origin_fraction": float(
            ((np.abs(values[:, 0]) < NEAR_ORIGIN) & (np.abs(values[:, 1]) < NEAR_ORIGIN)).mean()
        ),
    }


def collect_outputs(
    task: str,
    data: Sequence[Path],
    artifacts: Path,
    policies: Sequence[str],
    *,
    errors: OnError = "skip",
) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """(demonstrated (N, 2), predicted per policy, info) on the test episodes.

    `errors`: skip and count undecodable records of `data` (info["rejected"]), or raise.
    """
    from services.policy.artifact import read_manifest
    from services.policy.dataset import load_dataset
    from services.policy.registry import load_artifact
    from services.policy.train import split_of

    dataset = load_dataset(list(data), errors=errors)
    test_keys: tuple[str, ...] | None = None
    predicted: dict[str, np.ndarray] = {}
    hashes: dict[str, str] = {}
    demonstrated = np.zeros((0, 2))
    for name in policies:
        path = artifact_dir(artifacts, name, task)
        manifest = read_manifest(path)
        if manifest.get("dataset", {}).get("hash") != dataset.hash:
            raise ValueError(f"{path} was trained on other data than {', '.join(map(str, data))}")
        keys = split_of(manifest).test
        if test_keys is None:
            test_keys = keys
            episodes = dataset.select(keys)
            demonstrated = np.concatenate([e.actions for e in episodes]).astype(np.float64)
        elif keys != test_keys:
            raise ValueError(f"{path} has another test split than the other policies")
        policy = load_artifact(path)
        predicted[name] = np.concatenate([policy.predict(e.tracks) for e in episodes])
        hashes[name] = policy.artifact
    info = {
        "dataset": dataset.hash,
        "test_episodes": list(test_keys or ()),
        "artifacts": hashes,
        "rejected": dict(sorted(dataset.rejected.items())),
    }
    return demonstrated, predicted, info


def plot(
    demonstrated: np.ndarray,
    predicted: dict[str, np.ndarray],
    out: Path,
    title: str,
    *,
    max_points: int = 4000,
    seed: int = 0,
) -> dict[str, bool]:
    """Draw the figure into `out`; returns whether the title fits inside it."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng(seed)
    n = len(demonstrated)
    pick = np.sort(rng.choice(n, size=min(n, max_points), replace=False)) if n else np.arange(0)
    cols = len(predicted)
    # Wide enough for the title even with one panel (it was cut on both sides).
    width = max(3.4 * cols, 0.075 * len(title) + 1.0)
    fig, axes = plt.subplots(1, cols, figsize=(width, 3.6), sharex=True, sharey=True)
    axes = np.atleast_1d(axes)
    for ax, (name, pred) in zip(axes, predicted.items(), strict=True):
        mse = float(np.mean((pred - demonstrated) ** 2)) if n else float("nan")
        ax.scatter(*demonstrated[pick].T, s=3, c="tab:blue", alpha=0.35, lw=0, label="demonstrated")
        ax.scatter(*pred[pick].T, s=3, c="tab:red", alpha=0.35, lw=0, label="predicted")
        ax.set_title(f"{LABELS.get(name, name)} (test MSE {mse:.4f})", fontsize=9)
        ax.set_xlabel("v (m/s)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("ω (rad/s)")
    axes[0].legend(loc="lower left", fontsize=7, markerscale=3)
    suptitle = fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    box = suptitle.get_window_extent(fig.canvas.get_renderer())
    plt.close(fig)
    return {"title_inside": bool(box.x0 >= 0 and box.x1 <= fig.bbox.width)}


def add_plot_outputs_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--task", choices=("group", "follow"), default="follow")
    parser.add_argument("--data", type=Path, nargs="+", required=True, help="the task's .mcap")
    parser.add_argument(
        "--artifacts", type=Path, default=Path("data/artifacts"), help="<policy>-<task>/ folders"
    )
    parser.add_argument("--policies", default=",".join(LEARNED), help="comma-separated")
    parser.add_argument("--out", type=Path, default=None, help="PNG (results/fig5/<task>.png)")
    parser.add_argument("--max-points", type=int, default=4000, help="steps drawn per panel")
    parser.add_argument(
        "--strict", action="store_true", help="fail on an undecodable record instead of skipping"
    )


def plot_outputs_main(ns: argparse.Namespace) -> int:
    from schemas.mcap_io import rejections_line
    from services.policy.artifact import ArtifactError
    from telesocial.provenance import made

    policies = [p.strip() for p in ns.policies.split(",") if p.strip()]
    out = ns.out or Path("results/fig5") / f"{ns.task}.png"
    revision = made("")  # before anything is written
    try:
        demonstrated, predicted, info = collect_outputs(
            ns.task,
            ns.data,
            ns.artifacts,
            policies,
            errors="raise" if ns.strict else "skip",
        )
    except (ArtifactError, SchemaError, ValueError, KeyError, OSError) as exc:
        print(f"telesocial plot-outputs: {exc}", file=sys.stderr)
        return 2
    steps = len(demonstrated)
    title = (
        f"{ns.task} task: demonstrated (blue) vs predicted (red) (v, ω), "
        f"{steps} test steps of {len(info['test_episodes'])} held-out episodes"
    )
    plot(demonstrated, predicted, out, title, max_points=ns.max_points)
    command = (
        f"telesocial plot-outputs --task {ns.task} --data {' '.join(map(str, ns.data))} "
        f"--artifacts {ns.artifacts} --out {out}"
        + (f" --policies {ns.policies}" if policies != list(LEARNED) else "")
    )
    stats = {
        **revision,
        "command": command,
        "task": ns.task,
        "test_steps": steps,
        "large_omega": LARGE_OMEGA,
        "near_origin": NEAR_ORIGIN,
        "demonstrated": describe(demonstrated) if steps else {},
        "predicted": {
            name: {
                **(describe(pred) if steps else {}),
                "test_mse": float(np.mean((pred - demonstrated) ** 2)) if steps else None,
            }
            for name, pred in predicted.items()
        },
        **info,
    }
    out.with_suffix(".json").write_text(json.dumps(stats, indent=2) + "\n")
    print(
        f"plot-outputs {ns.task}: wrote {out} and its .json ({steps} test steps); "
        f"{rejections_line(info['rejected'])}"
    )
    return 0
