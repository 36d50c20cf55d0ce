"""The gradient boosting baseline (§IV): K = 4 people × T = 5 steps × 6 features = 120
inputs, two outputs (v and ω, one boosted ensemble each).

Trained with scikit-learn's `GradientBoostingRegressor` (squared error, depth-3
trees: the off-the-shelf method the paper names); the number of trees kept is
chosen on the validation episodes (`staged_predict`), the same early stopping
the neural policies get. The inputs are the last T steps' `people_features`,
oldest first, empty history before an episode's first step (features.py).

Saved format, no pickle: the trees are flattened into numeric arrays in the
artifact's weights.npz, and this module evaluates them itself (so serving does
not even need scikit-learn):

| array | shape | meaning |
|---|---|---|
| `feature` | (nodes,) int32 | input tested at each node (0 at leaves) |
| `threshold` | (nodes,) float64 | go left when input <= threshold (+inf at leaves) |
| `left`, `right` | (nodes,) int32 | children, as global node indices; a leaf points at itself |
| `value` | (nodes,) float64 | leaf output, already multiplied by the learning rate |
| `roots` | (trees,) int32 | each tree's root node |
| `tree_output` | (trees,) int32 | 0: the tree adds to v, 1: to ω |
| `base` | (2,) float64 | the initial prediction (the training mean) |

Evaluation walks every tree at once: `depth` rounds of one comparison per tree,
leaves looping on themselves. As in scikit-learn, inputs are compared as
float32 against float64 thresholds, so predictions agree with it (tested).

| field | default | why |
|---|---|---|
| `k`, `steps` | 4, 5 | the paper's K and T (T = 20 degraded GBR, it says) |
| `n_estimators` | 300 | a cap; validation picks how many to keep |
| `learning_rate` | 0.1 | scikit-learn's default |
| `max_depth` | 3 | scikit-learn's default |
| `subsample` | 1.0 | plain (not stochastic) boosting, as scikit-learn's default |
| `early_stopping` | true | keep the tree count best on validation; false keeps every tree |

The paper's "off-the-shelf" GBR is scikit-learn's defaults with no early stopping:
`{"n_estimators": 100, "early_stopping": false}` (evaluation/configs/gbr-defaults.json).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas.messages import Tracks
from services.policy.artifact import ArtifactError
from services.policy.base import LearnedPolicy, Log, clip_command, clip_commands
from services.policy.features import N_PERSON, episode_features, people_features, stack_history
from services.policy.registry import register
from services.policy.train_config import TrainConfig
from services.policy.training import mse
from telesocial.config import ConfigError

ARRAYS = ("feature", "threshold", "left", "right", "value", "roots", "tree_output", "base")


@dataclass(frozen=True)
class GBRConfig:
    k: int = 4
    steps: int = 5
    n_estimators: int = 300
    learning_rate: float = 0.1
    max_depth: int = 3
    subsample: float = 1.0
    early_stopping: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.k <= 64:
            raise ConfigError("k", f"must be in [1, 64], got {self.k!r}")
        if not 1 <= self.steps <= 100:
            raise ConfigError("steps", f"must be in [1, 100], got {self.steps!r}")
        if not 1 <= self.n_estimators <= 100_000:
            raise ConfigError("n_estimators", f"must be in [1, 100000], got {self.n_estimators!r}")
        if not 0 < self.learning_rate <= 1:
            raise ConfigError("learning_rate", f"must be in (0, 1], got {self.learning_rate!r}")
        if not 1 <= self.max_depth <= 32:
            raise ConfigError("max_depth", f"must be in [1, 32], got {self.max_depth!r}")
        if not 0 < self.subsample <= 1:
            raise ConfigError("subsample", f"must be in (0, 1], got {self.subsample!r}")

    @property
    def inputs(self) -> int:
        return self.k * self.steps * N_PERSON


@dataclass(frozen=True)
class PackedTrees:
    """Every tree of both outputs, flattened (the table in the module docstring)."""

    feature: np.ndarray
    threshold: np.ndarray
    left: np.ndarray
    right: np.ndarray
    value: np.ndarray
    roots: np.ndarray
    tree_output: np.ndarray
    base: np.ndarray
    depth: int

    @classmethod
    def empty(cls) -> PackedTrees:
        # One leaf worth 0 per output: an untrained GBR says (0, 0).
        return cls(
            feature=np.zeros(2, np.int32),
            threshold=np.full(2, np.inf),
            left=np.arange(2, dtype=np.int32),
            right=np.arange(2, dtype=np.int32),
            value=np.zeros(2),
            roots=np.arange(2, dtype=np.int32),
            tree_output=np.arange(2, dtype=np.int32),
            base=np.zeros(2),
            depth=0,
        )

    @classmethod
    def from_sklearn(cls, models: Sequence[Any], keep: Sequence[int]) -> PackedTrees:
        """The first `keep[o]` trees of fitted GradientBoostingRegressor `models[o]`."""
        parts: dict[str, list[np.ndarray]] = {k: [] for k in ARRAYS[:-1]}
        offset = 0
        base = []
        for o, (model, n) in enumerate(zip(models, keep, strict=True)):
            base.append(float(model.init_.predict(np.zeros((1, model.n_features_in_)))[0]))
            scale = model.learning_rate
            for stage in model.estimators_[:n]:
                tree = stage[0].tree_
                count = tree.node_count
                leaf = tree.children_left < 0
                local = np.arange(count)
                parts["feature"].append(np.where(leaf, 0, tree.feature).astype(np.int32))
                parts["threshold"].append(np.where(leaf, np.inf, tree.threshold))
                left = np.where(leaf, local, tree.children_left) + offset
                right = np.where(leaf, local, tree.children_right) + offset
                parts["left"].append(left.astype(np.int32))
                parts["right"].append(right.astype(np.int32))
                parts["value"].append(tree.value[:, 0, 0] * scale)
                parts["roots"].append(np.array([offset], np.int32))
                parts["tree_output"].append(np.array([o], np.int32))
                offset += count
        arrays = {k: np.concatenate(v) for k, v in parts.items()}
        return cls.from_arrays({**arrays, "base": np.array(base)})

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> PackedTrees:
        """Check the arrays' shapes, kinds and structure; ArtifactError if they are off."""
        missing = [k for k in ARRAYS if k not in arrays]
        if missing:
            raise ArtifactError(f"gbr weights lack {missing}")
        a = {k: np.asarray(arrays[k]) for k in ARRAYS}
        nodes = a["feature"].shape
        if a["feature"].ndim != 1 or any(a[k].shape != nodes for k in ARRAYS[1:5]):
            raise ArtifactError("gbr node arrays must be 1-D and of one length")
        trees = a["roots"].shape
        if a["roots"].ndim != 1 or a["tree_output"].shape != trees or a["base"].shape != (2,):
            raise ArtifactError("gbr roots/tree_output must match, base must be (2,)")
        n = nodes[0]
        for k in ("left", "right", "roots"):
            if a[k].size and (a[k].min() < 0 or a[k].max() >= n):
                raise ArtifactError(f"gbr {k} points outside the {n} nodes")
        if a["tree_output"].size and not np.isin(a["tree_output"], (0, 1)).all():
            raise ArtifactError("gbr tree_output must be 0 or 1")
        if not (np.isfinite(a["value"]).all() and np.isfinite(a["base"]).all()):
            raise ArtifactError("gbr values must be finite")
        # Depth: walk from the roots until every path sits on a (self-looping) leaf.
        left, right = a["left"].astype(np.int64), a["right"].astype(np.int64)
        frontier = np.unique(a["roots"].astype(np.int64))
        depth = 0
        while True:
            inner = frontier[(left[frontier] != frontier) | (right[frontier] != frontier)]
            if inner.size == 0:
                break
            depth += 1
            if depth > 64:
                raise ArtifactError("gbr trees deeper than 64 or cyclic")
            frontier = np.unique(np.concatenate([left[inner], right[inner]]))
        return cls(
            feature=a["feature"].astype(np.int64),
            threshold=a["threshold"].astype(np.float64),
            left=left,
            right=right,
            value=a["value"].astype(np.float64),
            roots=a["roots"].astype(np.int64),
            tree_output=a["tree_output"].astype(np.int64),
            base=a["base"].astype(np.float64),
            depth=depth,
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "feature": self.feature.astype(np.int32),
            "threshold": self.threshold,
            "left": self.left.astype(np.int32),
            "right": self.right.astype(np.int32),
            "value": self.value,
            "roots": self.roots.astype(np.int32),
            "tree_output": self.tree_output.astype(np.int32),
            "base": self.base,
        }

    def max_feature(self) -> int:
        return int(self.feature.max()) if self.feature.size else 0

    def predict(self, x: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(N, inputs) → (N, 2) float64."""
        x = np.asarray(x, dtype=np.float32)  # scikit-learn compares float32 inputs too
        out = np.empty((len(x), 2))
        to_v = self.tree_output == 0
        for b in range(0, len(x), chunk):
            xb = x[b : b + chunk]
            idx = np.broadcast_to(self.roots, (len(xb), len(self.roots)))
            for _ in range(self.depth):
                go_left = np.take_along_axis(xb, self.feature[idx], axis=1) <= self.threshold[idx]
                idx = np.where(go_left, self.left[idx], self.right[idx])
            leaves = self.value[idx]  # (n, trees)
            out[b : b + len(xb), 0] = self.base[0] + leaves[:, to_v].sum(1)
            out[b : b + len(xb), 1] = self.base[1] + leaves[:, ~to_v].sum(1)
        return out


@register("gbr")
class GBRPolicy(LearnedPolicy):
    Config = GBRConfig
    config: GBRConfig
    warm_starts = False  # boosted trees are fitted anew on the aggregated data

    def __init__(self, config: GBRConfig | None = None) -> None:
        super().__init__(config)
        self.trees = PackedTrees.empty()
        self._history = np.zeros((self.config.steps, self.config.k * N_PERSON), np.float32)

    def reset(self) -> None:
        self._history.fill(0.0)

    def act(self, tracks: Tracks) -> tuple[float, float]:
        self._history[:-1] = self._history[1:]
        self._history[-1] = people_features(tracks, self.config.k)
        v, omega = self.trees.predict(self._history.reshape(1, -1))[0]
        return clip_command(v, omega)

    def encode(self, messages: Sequence[Tracks]) -> np.ndarray:
        """(T, 120) inputs of a sequence from a fresh reset."""
        return stack_history(episode_features(messages, self.config.k), self.config.steps)

    def predict(self, messages: Sequence[Tracks]) -> np.ndarray:
        return clip_commands(self.trees.predict(self.encode(messages)))

    def fit(
        self, train: Sequence[Any], val: Sequence[Any], settings: TrainConfig, log: Log
    ) -> dict[str, Any]:
        from sklearn.ensemble import GradientBoostingRegressor

        c = self.config
        # A row's inputs are its last T steps, whichever part they are samples of.
        x = np.concatenate([self.encode(e.tracks)[e.samples] for e in train])
        y = np.concatenate([e.labelled for e in train]).astype(np.float64)
        vx = np.concatenate([self.encode(e.tracks)[e.samples] for e in val]) if val else x[:0]
        vy = np.concatenate([e.labelled for e in val]).astype(np.float64) if val else y[:0]
        models, keep, info = [], [], {}
        started = time.perf_counter()
        cap = settings.max_minutes * 60 if settings.max_minutes else None
        for o, output in enumerate(("v", "omega")):
            t0 = time.perf_counter()
            # The cap is shared: each output may use up to its half of what is left.
            until = None if cap is None else started + cap * (o + 1) / 2
            capped = [False]
            model = GradientBoostingRegressor(
                loss="squared_error",
                n_estimators=c.n_estimators,
                learning_rate=c.learning_rate,
                max_depth=c.max_depth,
                subsample=c.subsample,
                random_state=settings.seed,
            )

            def monitor(
                i: int,
                _model: Any,
                _locals: Any,
                output: str = output,
                until: float | None = until,
                capped: list[bool] = capped,
            ) -> bool:
                if (i + 1) % 50 == 0:
                    log(f"train gbr: {output}: {i + 1}/{c.n_estimators} trees")
                if until is not None and time.perf_counter() >= until:
                    capped[0] = True
                    return True  # sklearn keeps the trees fitted so far
                return False

            model.fit(x, y[:, o], monitor=monitor)
            fitted = int(model.n_estimators_)
            if capped[0]:
                log(
                    f"train gbr: {output}: stopped at {fitted}/{c.n_estimators} trees: "
                    f"the time cap of {settings.max_minutes:g} min (--max-minutes)"
                )
            if len(vx):
                curve = [float(np.mean((p - vy[:, o]) ** 2)) for p in model.staged_predict(vx)]
                best = int(np.argmin(curve)) + 1 if c.early_stopping else fitted
            else:
                curve, best = [], fitted
            models.append(model)
            keep.append(best)
            info[output] = {
                "trees_fitted": fitted,
                "time_capped": capped[0],
                "trees_kept": best,
                "val_mse": curve[best - 1] if curve else None,
                "seconds": round(time.perf_counter() - t0, 2),
            }
            log(
                f"train gbr: {output}: kept {best}/{fitted} trees "
                f"(val MSE {info[output]['val_mse']}), {time.perf_counter() - t0:.0f} s"
            )
        self.trees = PackedTrees.from_sklearn(models, keep)
        self.reset()
        val_mse = mse(self.predict_rows(vx), vy) if len(vx) else None
        return {
            "outputs": info,
            "best_val_mse": val_mse,
            "seconds": round(time.perf_counter() - started, 2),
            "sklearn_models": models,  # for the golden test; train.py drops it
        }

    def predict_rows(self, x: np.ndarray) -> np.ndarray:
        return clip_commands(self.trees.predict(x))

    def export(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return self.trees.arrays(), {}

    def restore(self, arrays: dict[str, np.ndarray], normalisation: dict[str, Any]) -> None:
        trees = PackedTrees.from_arrays(arrays)
        if trees.max_feature() >= self.config.inputs:
            raise ArtifactError(
                f"gbr trees test input {trees.max_feature()}, the config has {self.config.inputs}"
            )
        self.trees = trees
        self.reset()
