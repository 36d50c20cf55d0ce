"""How each track's person looks: a running mean of the RGB-D detector's descriptors.

A camera detection may carry an appearance descriptor (Detection.appearance, a
unit vector; the laser's never do). Each track keeps the running mean of the
descriptors of the detections it was given (an exponential mean, so that it
follows a person walking from one light to another) and how many it has seen.
Two looks are compared by cosine distance, 1 - cos(angle): about 0.02-0.1 for
one person in two frames, about 1 for two people in different clothes, and as
small as for one person for two in the same clothes (then appearance cannot
tell them apart, and position has to).

A track's looks are *known* once it has `min_count` descriptors: before that a
comparison says nothing (NaN), and the tracker decides by position alone, as
it did before descriptors existed. The tracker uses it (services/perception/
tracker.py) to keep a camera detection from going to a track whose person
looks otherwise, to keep the target's identity from passing to someone who
looks otherwise, and to find a lost target by its looks.
"""

from __future__ import annotations

import numpy as np

from schemas.messages import Detections


def descriptors(scan: Detections) -> np.ndarray | None:
    """(k, D) descriptors of a scan's detections, NaN rows where one has none; None if none has.

    Rows of another length than the scan's first descriptor are malformed: NaN.
    """
    dets = scan.detections
    first = next((d.appearance for d in dets if d.appearance), None)
    if first is None:
        return None
    dims = len(first)
    out = np.full((len(dets), dims), np.nan)
    for k, d in enumerate(dets):
        if d.appearance is not None and len(d.appearance) == dims:
            out[k] = d.appearance
    norms = np.linalg.norm(out, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = out / norms
    out[~(norms[:, 0] > 1e-9)] = np.nan  # a zero vector says nothing either
    return out


class Looks:
    """Per-track appearance memory, row-aligned with the tracker's track table."""

    def __init__(self, alpha: float, min_count: int) -> None:
        self.alpha = alpha
        self.min_count = min_count
        self.dims = 0
        self.mean = np.zeros((0, 0))
        self.count = np.zeros(0)

    def clear(self) -> None:
        self.dims = 0
        self.mean = np.zeros((0, 0))
        self.count = np.zeros(0)

    def __len__(self) -> int:
        return len(self.count)

    def _fit(self, dims: int) -> bool:
        """Take the first descriptors' length; refuse another one later (False)."""
        if self.dims == dims:
            return True
        if self.dims == 0 or not self.count.any():
            self.dims = dims
            self.mean = np.zeros((len(self.count), dims))
            return True
        return False

    def grow(self, k: int) -> None:
        """`k` new tracks, not seen by a camera yet."""
        self.mean = np.concatenate([self.mean, np.zeros((k, self.mean.shape[1]))])
        self.count = np.concatenate([self.count, np.zeros(k)])

    def add(self, descs: np.ndarray) -> None:
        """New tracks started on detections with these descriptors (NaN rows: none)."""
        k = len(descs)
        self.grow(k)
        if descs.shape[1] and self._fit(descs.shape[1]):
            self.observe(np.arange(len(self.count) - k, len(self.count)), descs)

    def keep(self, mask: np.ndarray) -> None:
        self.mean = self.mean[mask]
        self.count = self.count[mask]

    def observe(self, rows: np.ndarray, descs: np.ndarray) -> bool:
        """Tracks `rows` were given detections with descriptors `descs` (NaN rows skipped).

        False (nothing learnt) if the descriptors are of another length than before.
        """
        if not len(rows) or not self._fit(descs.shape[1]):
            return not len(rows)
        have = ~np.isnan(descs[:, 0])
        rows, descs = rows[have], descs[have]
        if not len(rows):
            return True
        old = self.mean[rows]
        first = self.count[rows] == 0
        mixed = np.where(first[:, None], descs, (1 - self.alpha) * old + self.alpha * descs)
        norms = np.maximum(np.linalg.norm(mixed, axis=1, keepdims=True), 1e-12)
        self.mean[rows] = mixed / norms
        self.count[rows] += 1
        return True

    def known(self) -> np.ndarray:
        return self.count >= self.min_count

    def distance(self, rows: np.ndarray, descs: np.ndarray) -> np.ndarray:
        """(len(rows), k) cosine distances of tracks' looks to descriptors; NaN: unknown."""
        if descs.shape[1] != self.dims or not len(rows):
            return np.full((len(rows), len(descs)), np.nan)
        out = 1.0 - self.mean[rows] @ descs.T
        out[~self.known()[rows]] = np.nan
        return out

    def between(self, i: int, rows: np.ndarray) -> np.ndarray:
        """Cosine distances of track `i`'s looks to tracks `rows`'; NaN where either is unknown."""
        known = self.known()
        if not self.dims or not known[i]:
            return np.full(len(rows), np.nan)
        out = 1.0 - self.mean[rows] @ self.mean[i]
        out[~known[rows]] = np.nan
        return out

    def to_vector(self, descs: np.ndarray) -> np.ndarray:
        """Cosine distances of one look (a (D,) vector) to every track's; NaN: unknown."""
        if len(descs) != self.dims:
            return np.full(len(self.count), np.nan)
        out = 1.0 - self.mean @ descs
        out[~self.known()] = np.nan
        return out

    def take(self, dst: int, src: int) -> None:
        """Track `dst` goes on with track `src`'s filter: it keeps its own looks if known,
        else takes (or pools with) `src`'s."""
        if self.count[dst] >= self.min_count or not self.count[src]:
            return
        if not self.count[dst]:
            self.mean[dst], self.count[dst] = self.mean[src], self.count[src]
            return
        total = self.count[dst] + self.count[src]
        mixed = (self.count[dst] * self.mean[dst] + self.count[src] * self.mean[src]) / total
        self.mean[dst] = mixed / max(float(np.linalg.norm(mixed)), 1e-12)
        self.count[dst] = total

    def forget(self, row: int) -> None:
        """Track `row` turned out to be someone else: what it learnt is not theirs."""
        self.count[row] = 0
        self.mean[row] = 0.0
