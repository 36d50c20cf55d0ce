"""Labels from the visitor's button (`trial/feedback` presses and releases).

"The visitor was instructed to press a button when he observed such an action
and keep pressing it until" it ended; the paper then extended the sparse signal
"making it less sparse while keeping its interpretation meaningful". Here:

- `held`: a tick is bad (1) while the button is down: from a press to the next
  release (a press with no release holds to the end);
- `extended`: `held`, and also every tick within half a second either side of
  each press (one second centred on it), as the issue reads the paper.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def button_spans(events: Sequence[tuple[float, bool]]) -> list[tuple[float, float]]:
    """[(press, release)] from (stamp, pressed) events; repeats ignored; a press never
    released holds for ever (release = inf)."""
    spans: list[tuple[float, float]] = []
    down: float | None = None
    for stamp, pressed in sorted(events, key=lambda e: e[0]):
        if pressed and down is None:
            down = stamp
        elif not pressed and down is not None:
            spans.append((down, stamp))
            down = None
    if down is not None:
        spans.append((down, math.inf))
    return spans


def labels(
    stamps: np.ndarray,
    events: Sequence[tuple[float, bool]],
    *,
    extend_s: float = 1.0,
    tolerance: float = 1e-6,
) -> tuple[np.ndarray, np.ndarray]:
    """(held, extended) 0/1 labels for ticks at `stamps` (ascending)."""
    stamps = np.asarray(stamps, dtype=float)
    held = np.zeros(len(stamps), dtype=np.int8)
    extended = np.zeros(len(stamps), dtype=np.int8)
    for press, release in button_spans(events):
        inside = (stamps >= press - tolerance) & (stamps < release - tolerance)
        held |= inside
        near = np.abs(stamps - press) <= extend_s / 2 + tolerance
        extended |= inside | near
    return held, extended
