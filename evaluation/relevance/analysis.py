"""AdaBoost with decision stumps over f1-f6: which features tell the visitor's "not social".

Reads recordings (the protocol's, or a live one), cuts them into go and return
trajectories, computes the features (features.py) and the labels (labels.py),
and learns the labels with scikit-learn's `AdaBoostClassifier` over
`DecisionTreeClassifier(max_depth=1)` (SAMME, 100 stumps), as the paper did.

Evaluations, as the paper's §4 (its Tables 1-4) — each over 4 random 80/20
splits, mean and spread:
- `all`: every trajectory and configuration, F1 and F1*;
- `go` / `return` with confederate configuration 1: F1, F1*, F2, F3, F2*, F3*.

Two ways to split. `samples`: the paper's, 80 % of all samples to train, 20 %
to test, at random; neighbouring ticks of one trajectory (almost identical
after a 1-second moving average) then land on both sides, which flatters the
score. `trajectories`: whole trajectories held out, the honest one.

The confusion matrices are in the paper's percent layout: columns are the
detected label, rows the true label, each column summing to 100 % (of the
samples detected as that label, the share that truly was). "No-Social" is a
bad label (the button held). Also reported: balanced accuracy (the mean of the
two recalls; 0.5 is chance whatever the imbalance) and feature importance (each
stump's weight α summed per feature it splits on, normalised).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from evaluation.relevance.features import (
    FEATURE_SETS,
    FEATURES,
    FeatureConfig,
    poses_of,
    trajectory_features,
)
from evaluation.relevance.labels import labels as make_labels
from schemas.mcap_io import read_by_topic
from schemas.messages import Feedback, SimTruth, TrialEvent
from services.sim.truth_view import REACH_DISTANCE, target_of


@dataclass
class Trajectory:
    """One leg (go or return) of one execution, tick by tick."""

    key: str
    tags: dict[str, Any]
    stamps: np.ndarray
    features: np.ndarray  # (T, 6) f1-f6
    held: np.ndarray  # (T,) 1 while the button was down
    extended: np.ndarray  # (T,) held, and one second centred on each press
    wizard: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def label(self, kind: str) -> np.ndarray:
        return self.extended if kind == "extended" else self.held


def _legs(truths: list[tuple[float, SimTruth]], events: list[tuple[float, TrialEvent]]):
    """[(start, end, tags)] from `trajectory` events, or, in a recording without them
    (a live trial), go until the robot first comes within 1.5 m of the target."""
    tagged = [(t, e.data) for t, e in events if e.kind == "trajectory"]
    end = truths[-1][0] + 1.0
    if tagged:
        starts = [t for t, _ in tagged] + [end]
        return [(starts[i], starts[i + 1], dict(d)) for i, (_, d) in enumerate(tagged)]
    switch = end
    for t, truth in truths:
        target = target_of(truth)
        if (
            target is not None
            and math.hypot(target.x - truth.robot.x, target.y - truth.robot.y) <= REACH_DISTANCE
        ):
            switch = t
            break
    legs = [(truths[0][0], switch, {"type": "go"})]
    if switch < end:
        legs.append((switch, end, {"type": "return"}))
    return legs


def load_trajectories(
    paths: Sequence[Path], config: FeatureConfig | None = None, min_ticks: int = 10
) -> list[Trajectory]:
    """Every go and return trajectory of `paths` (undecodable records skipped)."""
    config = config or FeatureConfig()
    out: list[Trajectory] = []
    for path in paths:
        data = read_by_topic(path, ["sim/truth", "trial/feedback", "trial/event"])
        truths = [
            (r.log_time, r.message)
            for r in data.get("sim/truth", [])
            if isinstance(r.message, SimTruth)
        ]
        if not truths:
            continue
        presses = [
            (r.log_time, r.message.pressed)
            for r in data.get("trial/feedback", [])
            if isinstance(r.message, Feedback)
        ]
        events = [
            (r.log_time, r.message)
            for r in data.get("trial/event", [])
            if isinstance(r.message, TrialEvent)
        ]
        times = np.array([t for t, _ in truths])
        for start, end, tags in _legs(truths, events):
            index = np.nonzero((times >= start - 1e-9) & (times < end - 1e-9))[0]
            leg = [truths[i][1] for i in index]
            if len(leg) < min_ticks or not leg[0].people:
                continue
            robot, people = poses_of(leg)
            held, extended = make_labels(times[index], presses)
            out.append(
                Trajectory(
                    key=f"{path.parent.name}/{path.name}#{tags.get('type', '?')}",
                    tags={"file": str(path), **tags},
                    stamps=times[index],
                    features=trajectory_features(robot, people, config),
                    held=held,
                    extended=extended,
                    wizard=np.array([bool(t.wizard_action) for t in leg]),
                )
            )
    return out


def select(
    trajectories: Sequence[Trajectory], kind: str | None = None, configuration: int | None = None
):
    return [
        t
        for t in trajectories
        if (kind is None or t.tags.get("type") == kind)
        and (configuration is None or t.tags.get("configuration") == configuration)
    ]


def _adaboost(seed: int, n_estimators: int = 100) -> Any:
    from sklearn.ensemble import AdaBoostClassifier
    from sklearn.tree import DecisionTreeClassifier

    return AdaBoostClassifier(
        estimator=DecisionTreeClassifier(max_depth=1), n_estimators=n_estimators, random_state=seed
    )


def stump_importance(model: Any, names: Sequence[str]) -> dict[str, float]:
    """Per feature: the α of every stump splitting on it, summed and normalised to 1."""
    weights = dict.fromkeys(names, 0.0)
    for stump, alpha in zip(model.estimators_, model.estimator_weights_, strict=False):
        feature = int(stump.tree_.feature[0])
        if feature >= 0:
            weights[names[feature]] += float(alpha)
    total = sum(weights.values())
    return {k: (v / total if total > 0 else 0.0) for k, v in weights.items()}


def paper_confusion(truth: np.ndarray, detected: np.ndarray) -> dict[str, dict[str, float]]:
    """{detected: {true: share}} with 1 = bad ("No-Social"): each detected column sums to 1
    (nan where nothing was detected as that label)."""
    out: dict[str, dict[str, float]] = {}
    for d, dname in ((1, "No-Social"), (0, "Social")):
        cols = truth[detected == d]
        n = len(cols)
        out[dname] = {
            "No-Social": float((cols == 1).mean()) if n else math.nan,
            "Social": float((cols == 0).mean()) if n else math.nan,
        }
    return out


def balanced_accuracy(truth: np.ndarray, detected: np.ndarray) -> float:
    recalls = [float((detected[truth == c] == c).mean()) for c in (0, 1) if (truth == c).any()]
    return float(np.mean(recalls)) if recalls else math.nan


def _splits(trajectories: Sequence[Trajectory], mode: str, n: int, seed: int, test: float = 0.2):
    """[(train mask, test mask)] over the concatenated samples of `trajectories`."""
    lengths = [len(t.stamps) for t in trajectories]
    owner = np.repeat(np.arange(len(trajectories)), lengths)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        if mode == "samples":
            is_test = rng.random(len(owner)) < test
        elif mode == "trajectories":
            k = max(1, round(test * len(trajectories)))
            held = rng.choice(len(trajectories), size=k, replace=False)
            is_test = np.isin(owner, held)
        else:
            raise ValueError(f"unknown split mode {mode!r}")
        out.append((~is_test, is_test))
    return out


def evaluate(
    trajectories: Sequence[Trajectory],
    feature_set: str,
    *,
    mode: str = "samples",
    label: str = "extended",
    splits: int = 4,
    seed: int = 0,
    stumps: int = 100,
) -> dict[str, Any]:
    """AdaBoost over `feature_set` on `splits` random 80/20 splits: mean and spread."""
    names = FEATURE_SETS[feature_set]
    columns = [FEATURES.index(f) for f in names]
    if not trajectories:
        return {"feature_set": feature_set, "mode": mode, "samples": 0, "splits": []}
    x = np.concatenate([t.features[:, columns] for t in trajectories])
    y = np.concatenate([t.label(label) for t in trajectories]).astype(int)
    runs = []
    for i, (train, test) in enumerate(_splits(trajectories, mode, splits, seed)):
        if len(np.unique(y[train])) < 2 or not test.any():
            continue
        model = _adaboost(seed + i, stumps).fit(x[train], y[train])
        detected = model.predict(x[test])
        runs.append(
            {
                "confusion": paper_confusion(y[test], detected),
                "balanced_accuracy": balanced_accuracy(y[test], detected),
                "importance": stump_importance(model, names),
                "test_samples": int(test.sum()),
            }
        )
    return {
        "feature_set": feature_set,
        "mode": mode,
        "label": label,
        "samples": len(y),
        "bad_share": float(y.mean()),
        "trajectories": len(trajectories),
        "splits": runs,
        "summary": summarise(runs, names),
    }


def _mean_sd(values: Sequence[float]) -> dict[str, float]:
    v = np.array([x for x in values if not math.isnan(x)], dtype=float)
    if len(v) == 0:
        return {"mean": math.nan, "sd": math.nan}
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0}


def summarise(runs: Sequence[dict[str, Any]], names: Sequence[str]) -> dict[str, Any]:
    if not runs:
        return {}
    confusion = {
        d: {t: _mean_sd([r["confusion"][d][t] for r in runs]) for t in ("No-Social", "Social")}
        for d in ("No-Social", "Social")
    }
    return {
        "confusion": confusion,
        "balanced_accuracy": _mean_sd([r["balanced_accuracy"] for r in runs]),
        "importance": {f: _mean_sd([r["importance"][f] for r in runs])["mean"] for f in names},
    }


@dataclass(frozen=True)
class Evaluation:
    """One block of the paper's tables: which trajectories, which feature sets."""

    name: str
    kind: str | None
    configuration: int | None
    feature_sets: tuple[str, ...]


#: The paper's Tables 1-4 (Table 1: all; Tables 2-4: go and return, configuration 1).
EVALUATIONS: tuple[Evaluation, ...] = (
    Evaluation("all", None, None, ("F1", "F1*")),
    Evaluation("go", "go", 1, ("F1", "F1*", "F2", "F3", "F2*", "F3*")),
    Evaluation("return", "return", 1, ("F1", "F1*", "F2", "F3", "F2*", "F3*")),
)

#: The paper's numbers, percent, as {evaluation: {set: (NS|NS, S|NS, NS|S, S|S)}}: the
#: detected No-Social column (true No-Social, true Social), then the detected Social one.
PAPER: dict[str, dict[str, tuple[int, int, int, int]]] = {
    "all": {"F1": (46, 54, 81, 19), "F1*": (59, 41, 85, 15)},
    "go": {
        "F1": (93, 7, 10, 90),
        "F1*": (93, 7, 3, 97),
        "F2": (84, 16, 6, 94),
        "F3": (76, 24, 21, 79),
        "F2*": (99, 1, 3, 97),
        "F3*": (93, 7, 11, 89),
    },
    "return": {
        "F1": (67, 33, 13, 87),
        "F1*": (94, 6, 7, 93),
        "F2": (90, 10, 38, 62),
        "F3": (67, 33, 20, 80),
        "F2*": (88, 12, 12, 88),
        "F3*": (87, 13, 10, 90),
    },
}


def run_all(
    trajectories: Sequence[Trajectory], *, splits: int = 4, seed: int = 0, stumps: int = 100
) -> dict[str, Any]:
    """Every evaluation × feature set × split mode × label kind."""
    out: dict[str, Any] = {}
    for ev in EVALUATIONS:
        chosen = select(trajectories, ev.kind, ev.configuration)
        out[ev.name] = {
            mode: {
                label: {
                    fs: evaluate(
                        chosen, fs, mode=mode, label=label, splits=splits, seed=seed, stumps=stumps
                    )
                    for fs in ev.feature_sets
                }
                for label in ("extended", "held")
            }
            for mode in ("samples", "trajectories")
        }
    return out


def agreement(trajectories: Sequence[Trajectory], window_s: float = 2.0) -> dict[str, Any]:
    """How the button agrees with the wizard's marks: tick precision and recall of the held
    labels, and per wizard action whether a press began within it (or `window_s` after),
    with the delay from the action's start."""
    tp = fp = fn = 0
    detected = actions = 0
    delays: list[float] = []
    for t in trajectories:
        held, wiz = t.held.astype(bool), t.wizard
        tp += int((held & wiz).sum())
        fp += int((held & ~wiz).sum())
        fn += int((~held & wiz).sum())
        onsets = np.nonzero(np.diff(np.concatenate([[0], held.astype(int)])) == 1)[0]
        starts = np.nonzero(np.diff(np.concatenate([[0], wiz.astype(int)])) == 1)[0]
        ends = np.nonzero(np.diff(np.concatenate([wiz.astype(int), [0]])) == -1)[0]
        for s, e in zip(starts, ends, strict=True):
            actions += 1
            lo, hi = t.stamps[s], t.stamps[e] + window_s
            hits = [t.stamps[o] for o in onsets if lo <= t.stamps[o] <= hi]
            if hits:
                detected += 1
                delays.append(hits[0] - lo)
    return {
        "tick_precision": tp / (tp + fp) if tp + fp else math.nan,
        "tick_recall": tp / (tp + fn) if tp + fn else math.nan,
        "wizard_actions": actions,
        "actions_detected": detected,
        "action_recall": detected / actions if actions else math.nan,
        "delay_s": {
            "median": float(np.median(delays)) if delays else math.nan,
            "p10": float(np.percentile(delays, 10)) if delays else math.nan,
            "p90": float(np.percentile(delays, 90)) if delays else math.nan,
        },
    }
