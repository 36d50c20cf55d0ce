"""Data association: global nearest neighbour among gated pairs.

Global nearest neighbour picks the one-to-one assignment of detections to
tracks with the least total cost (scipy's `linear_sum_assignment`, the
Hungarian method); pairs outside the gate cannot be assigned. The tracker's
cost of a pair is its negative log-likelihood up to a constant, d² + ln|S|
(Mahalanobis distance plus the log-determinant of the innovation covariance):
the Mahalanobis distance alone would let a vague track (large S) win every
detection near it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

#: The cost of a forbidden pair: more than any sum of allowed costs.
FORBIDDEN = 1e9


def gnn(cost: np.ndarray, allowed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The least-cost one-to-one assignment among allowed pairs: (rows, cols) matched.

    `cost` and `allowed` are (n, m). Forbidden pairs cost FORBIDDEN, so the
    solver uses one only where no allowed pair is left for that row or column,
    and those are dropped from the answer.
    """
    if not allowed.size:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    rows, cols = linear_sum_assignment(np.where(allowed, cost, FORBIDDEN))
    ok = allowed[rows, cols]
    return rows[ok], cols[ok]
