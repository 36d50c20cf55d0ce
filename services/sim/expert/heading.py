"""A clear heading: the direction nearest the wanted one whose straight path over a short
horizon keeps clear of every keep-out disc.

The follow pilot steers by it instead of by planned arcs round each disc. A plan made
from one pose goes stale a step later, and a robot switching between "go round",
"slide off" and "back off" modes can cycle beside one furniture leg for seconds while
the pair walks away. Choosing the heading afresh every step has no modes to cycle
between; a small cost for switching sides keeps it from dithering.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Candidate headings are this far apart.
STEP = math.radians(5.0)
#: Going round on the other side than last time costs as much as this much more turn.
SIDE_SWITCH_COST = math.radians(20.0)
#: Closer than the hard clearance, only headings at least this far past square to the
#: disc's centre lead out: exactly square, the brake (which checks the body's sweep ahead
#: from the actual pose) may still see the disc ahead, and hold the robot where it is.
ESCAPE_ANGLE = math.radians(15.0)
#: Passing closer than the soft clearance (but no closer than the hard one) costs as much.
SOFT_COST = math.radians(30.0)


# The candidates, as offsets from the wanted heading: nearest first (ties: right first),
# so that the first of equal cost is the smallest turn.
_STEPS = np.arange(-int((math.pi - 1e-9) // STEP), int((math.pi - 1e-9) // STEP) + 1)
_STEPS = _STEPS[np.argsort(np.abs(_STEPS), kind="stable")]
_OFFSETS = _STEPS * STEP
_SIDES = np.sign(_STEPS).astype(int)


@dataclass(frozen=True)
class Keepout:
    """A disc to keep out of: `soft` is the clearance kept when there is room; a robot
    already within it (braked there, pushed) may pass at `hard`, never closer."""

    x: float
    y: float
    soft: float
    hard: float


def clear_heading(
    here: tuple[float, float],
    wanted: float,
    keepouts: Sequence[Keepout],
    horizon: float,
    side: int = 0,
    soft_cost: float = SOFT_COST,
    switch_cost: float = SIDE_SWITCH_COST,
) -> tuple[float, int] | None:
    """(heading, side) nearest `wanted` whose segment of length `horizon` from `here`
    respects every keep-out; side is +1 left of `wanted`, -1 right, 0 straight on.
    `side` is the side chosen last time (switching costs `switch_cost`); passing
    inside a soft clearance costs `soft_cost`. None when every heading is blocked."""
    # Only what the path could reach matters; mostly nothing is (and numpy is not needed).
    keepouts = [k for k in keepouts if math.dist((k.x, k.y), here) < horizon + k.soft]
    if not keepouts:
        return wanted, 0
    headings = wanted + _OFFSETS
    ux, uy = np.cos(headings)[:, None], np.sin(headings)[:, None]  # (H, 1)
    cx = np.array([k.x for k in keepouts]) - here[0]  # (K,)
    cy = np.array([k.y for k in keepouts]) - here[1]
    soft = np.array([k.soft for k in keepouts])
    hard = np.array([k.hard for k in keepouts])
    d0 = np.hypot(cx, cy)
    along = ux * cx + uy * cy  # (H, K)
    t = np.clip(along, 0.0, horizon)  # the closest point of the path to each centre
    closest = np.hypot(cx - t * ux, cy - t * uy)
    # Never closer than `hard`; where already closer than that, straight out.
    escape = (d0 >= hard) | (along / np.maximum(d0, 1e-9) <= -math.sin(ESCAPE_ANGLE))
    ok = np.all((closest >= np.minimum(hard, d0) - 1e-9) & escape, axis=1)
    if not ok.any():
        return None
    # Keeping `soft` (or, inside it, going no deeper) is better still.
    roomy = np.all(closest >= np.minimum(soft, d0) - 1e-9, axis=1)
    switched = (side != 0) & (_SIDES != 0) & (_SIDES != side)
    cost = np.abs(_OFFSETS) + np.where(switched, switch_cost, 0.0)
    cost += np.where(roomy, 0.0, soft_cost)
    best = int(np.argmin(np.where(ok, cost, np.inf)))
    return float(headings[best]), int(_SIDES[best])
