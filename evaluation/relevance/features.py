"""Features f1-f6 of the feature-relevance paper (§3), from one trajectory's poses.

The paper computed them from motion-capture poses: smoothed (a Gaussian filter,
"required because we are also interested in some features that are obtained by
differentiating previous ones"), then averaged over a 1-second moving window,
each "with respect to the closest person". Here, from the simulator's truth at
10 Hz, in that order:

1. every pose series (robot x, y, θ; each person's x, y, θ; angles unwrapped)
   is smoothed with a Gaussian of σ = `sigma_s` (0.2 s);
2. velocities are derivatives of the smoothed series (central differences);
3. per tick, the closest person is the one at the smallest centre distance, and
   - f1 distance to them (m),
   - f2 relative velocity: the rate of change of that distance (m/s; negative
     while the two close in), from the smoothed poses of both,
   - f3 relative orientation: |θ_person − θ_robot| wrapped to [0, π] (0: both
     face the same way; π: they face each other's way),
   - f4 angle: |bearing of the person in the robot frame| in [0, π] (0: the
     robot looks straight at them),
   - f5 the robot's linear velocity (m/s, along its heading),
   - f6 the robot's angular velocity (rad/s);
4. each is averaged over the trailing 1-second window (what has been seen up
   to that tick), shorter at the trajectory's start.

The paper does not define f2-f4 beyond their names (its Fig. 6 is not in the
text); the readings above are ours and documented as such.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from schemas.messages import SimTruth

FEATURES: tuple[str, ...] = ("f1", "f2", "f3", "f4", "f5", "f6")
DESCRIPTIONS: dict[str, str] = {
    "f1": "distance to the closest person",
    "f2": "relative velocity to the closest person",
    "f3": "relative orientation to the closest person",
    "f4": "angle to the closest person",
    "f5": "robot's linear velocity",
    "f6": "robot's angular velocity",
}
#: The paper's feature sets (§4).
FEATURE_SETS: dict[str, tuple[str, ...]] = {
    "F1": ("f1", "f2", "f3", "f4"),
    "F2": ("f1", "f2", "f3"),
    "F3": ("f1", "f2", "f4"),
    "F1*": ("f1", "f2", "f3", "f4", "f5", "f6"),
    "F2*": ("f1", "f2", "f3", "f5", "f6"),
    "F3*": ("f1", "f2", "f4", "f5", "f6"),
}


@dataclass(frozen=True)
class FeatureConfig:
    dt: float = 0.1
    sigma_s: float = 0.2
    window_s: float = 1.0


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    return gaussian_filter1d(x, sigma, axis=0, mode="nearest") if sigma > 0 else x


def _wrap_abs(a: np.ndarray) -> np.ndarray:
    return np.abs(np.remainder(a + np.pi, 2 * np.pi) - np.pi)


def trailing_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Mean over the last `n` samples (fewer at the start), along axis 0."""
    c = np.cumsum(np.concatenate([np.zeros((1, *x.shape[1:])), x]), axis=0)
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(0, idx - n)
    counts = (idx - lo).reshape(-1, *([1] * (x.ndim - 1)))
    return (c[idx] - c[lo]) / counts


def raw_features(
    robot: np.ndarray, people: np.ndarray, config: FeatureConfig = FeatureConfig()
) -> np.ndarray:
    """(T, 6) per-tick f1-f6 before the moving average.

    `robot` is (T, 3) x, y, θ; `people` (T, P, 3) x, y, θ of the same P people
    every tick (a trajectory's cast does not change).
    """
    if len(robot) == 0:
        return np.zeros((0, 6))
    if people.shape[1] == 0:
        raise ValueError("features need at least one person besides the robot")
    sigma = config.sigma_s / config.dt
    r = robot.astype(float).copy()
    p = people.astype(float).copy()
    r[:, 2] = np.unwrap(r[:, 2])
    p[:, :, 2] = np.unwrap(p[:, :, 2], axis=0)
    r = _smooth(r, sigma)
    p = _smooth(p, sigma)
    t = len(r)
    grad = (lambda a: np.gradient(a, config.dt, axis=0)) if t > 1 else (lambda a: a * 0.0)
    dx = p[:, :, 0] - r[:, None, 0]
    dy = p[:, :, 1] - r[:, None, 1]
    distance = np.hypot(dx, dy)  # (T, P)
    closing = grad(distance)
    closest = distance.argmin(axis=1)
    rows = np.arange(t)
    v_robot = grad(r[:, :2])
    heading = np.stack([np.cos(r[:, 2]), np.sin(r[:, 2])], axis=1)
    f1 = distance[rows, closest]
    f2 = closing[rows, closest]
    f3 = _wrap_abs(p[rows, closest, 2] - r[:, 2])
    f4 = _wrap_abs(np.arctan2(dy[rows, closest], dx[rows, closest]) - r[:, 2])
    f5 = (v_robot * heading).sum(axis=1)
    f6 = grad(r[:, 2])
    return np.stack([f1, f2, f3, f4, f5, f6], axis=1)


def trajectory_features(
    robot: np.ndarray, people: np.ndarray, config: FeatureConfig = FeatureConfig()
) -> np.ndarray:
    """(T, 6) f1-f6 as the paper uses them: smoothed, then the 1-second moving average."""
    window = max(1, round(config.window_s / config.dt))
    return trailing_mean(raw_features(robot, people, config), window)


def poses_of(truths: Sequence[SimTruth]) -> tuple[np.ndarray, np.ndarray]:
    """(robot (T, 3), people (T, P, 3)) from truths, people in the first truth's id order
    (a person missing from a later truth keeps its last pose)."""
    if not truths:
        return np.zeros((0, 3)), np.zeros((0, 0, 3))
    ids = [p.id for p in truths[0].people]
    robot = np.array([(t.robot.x, t.robot.y, t.robot.theta) for t in truths], dtype=float)
    people = np.zeros((len(truths), len(ids), 3))
    last = {p.id: (p.x, p.y, p.theta) for p in truths[0].people}
    for i, truth in enumerate(truths):
        last.update({p.id: (p.x, p.y, p.theta) for p in truth.people})
        people[i] = [last[j] for j in ids]
    return robot, people
