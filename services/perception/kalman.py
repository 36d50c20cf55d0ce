"""A bank of constant-velocity Kalman filters, one per person, run as arrays.

The model is filterpy's: state (x, y, vx, vy), transition F(dt) of constant
velocity, process noise `Q_discrete_white_noise` (piecewise-constant white
acceleration of variance accel_sigma²), position measurements H = [I 0]. The
filters are run as batched numpy arrays rather than one filterpy
`KalmanFilter` object per track: the arithmetic is the same (the tests check
it against filterpy's own predict/update to 1e-12), but one predict of 20
tracks costs one matrix product instead of 20 Python calls, which is what keeps
a frame under a millisecond.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_discrete_white_noise

#: H = [I 0]: the detectors measure position only.
H = np.hstack([np.eye(2), np.zeros((2, 2))])
#: Pairs (filters x detections) up to which `mahalanobis`, and filters up to which
#: `update`, run one at a time in plain Python rather than as arrays (see below).
SMALL = 12
SMALL_UPDATE = 6
#: Signs of a 2x2 matrix's cofactors: its inverse is the swapped matrix times these / det.
_COFACTOR_SIGNS = np.array([[1.0, -1.0], [-1.0, 1.0]])


def transition(dt: float) -> np.ndarray:
    """F(dt) of the constant-velocity model, state order (x, y, vx, vy)."""
    f = np.eye(4)
    f[0, 2] = f[1, 3] = dt
    return f


def process_noise(dt: float, accel_sigma: float) -> np.ndarray:
    """Q(dt): filterpy's discrete white-noise acceleration, per axis, state order (x, y, vx, vy)."""
    return Q_discrete_white_noise(
        dim=2, dt=dt, var=accel_sigma * accel_sigma, block_size=2, order_by_dim=False
    )


class FilterBank:
    """n filters: states `x` (n, 4) and covariances `P` (n, 4, 4), in one frame (odom)."""

    def __init__(self, accel_sigma: float) -> None:
        self.accel_sigma = accel_sigma
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))
        self._cache: dict[float, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.x)

    def clear(self) -> None:
        self.x = np.zeros((0, 4))
        self.P = np.zeros((0, 4, 4))

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """F(dt), (F ⊗ F)ᵀ and Q(dt) flattened; frames come at a fixed rate, so few dts."""
        model = self._cache.get(dt)
        if model is None:
            if len(self._cache) > 64:
                self._cache.clear()
            f = transition(dt)
            model = (f, np.kron(f, f).T, process_noise(dt, self.accel_sigma).reshape(16))
            self._cache[dt] = model
        return model

    def predict(self, dt: float) -> None:
        """Every filter forward by dt seconds."""
        if dt <= 0.0 or not len(self.x):
            return
        f, ff, q = self._model(dt)
        self.x = self.x @ f.T
        # P' = F P Fᵀ + Q for all filters in one product: a row-major flattened P maps
        # by F ⊗ F (vec(F P Fᵀ) = (F ⊗ F) vec(P)), one (n, 16) x (16, 16) matmul.
        self.P = (self.P.reshape(-1, 16) @ ff + q).reshape(-1, 4, 4)

    def add(self, z: np.ndarray, r: np.ndarray, speed_sigma: float) -> None:
        """New filters at positions z (k, 2) with position covariances r (k, 2, 2), at rest."""
        k = len(z)
        if not k:
            return
        x = np.zeros((k, 4))
        x[:, :2] = z
        p = np.zeros((k, 4, 4))
        p[:, :2, :2] = r
        p[:, 2, 2] = p[:, 3, 3] = speed_sigma * speed_sigma
        self.x = np.concatenate([self.x, x])
        self.P = np.concatenate([self.P, p])

    def keep(self, mask: np.ndarray) -> None:
        self.x = self.x[mask]
        self.P = self.P[mask]

    def mahalanobis(
        self,
        z: np.ndarray,
        r: np.ndarray,
        isotropic: float | None = None,
        rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Squared Mahalanobis distance, log|S| and squared Euclidean distance of every pair.

        z (m, 2) positions, r (m, 2, 2) their covariances (or, when every
        detection has σ² I, `isotropic` = σ², which saves work); each result is
        (n, m), filters (or the filters `rows`) by detections. The 2x2
        innovation covariances S = P_pos + R are inverted in closed form, all at once.
        """
        n = len(self.x) if rows is None else len(rows)
        if n * len(z) <= SMALL:
            return self._mahalanobis_small(z, r, rows)
        x, p = (self.x, self.P) if rows is None else (self.x[rows], self.P[rows])
        dx = z[None, :, 0] - x[:, None, 0]
        dy = z[None, :, 1] - x[:, None, 1]
        if isotropic is not None:
            a = p[:, 0, 0, None] + isotropic
            b = p[:, 0, 1, None]
            d = p[:, 1, 1, None] + isotropic
        else:
            a = p[:, None, 0, 0] + r[None, :, 0, 0]
            b = p[:, None, 0, 1] + r[None, :, 0, 1]
            d = p[:, None, 1, 1] + r[None, :, 1, 1]
        det = a * d - b * b
        d2 = (d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
        return d2, np.log(det), dx * dx + dy * dy

    def update(self, rows: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        """Kalman update of filters `rows` with measurements z (k, 2), covariances r (k, 2, 2).

        K = P Hᵀ S⁻¹, x += K (z - H x), P -= K H P, with H = [I 0]: P Hᵀ is the
        first two columns of P, and S = H P Hᵀ + R (2x2) is inverted in closed
        form. P - K H P = P - P Hᵀ S⁻¹ H P is symmetric by construction (the
        tests check it against filterpy and that it stays positive definite).
        """
        if not len(rows):
            return
        if len(rows) <= SMALL_UPDATE:
            self._update_small(rows, z, r)
            return
        x = self.x[rows]
        p = self.P[rows]
        s = p[:, :2, :2] + r
        det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
        # The 2x2 inverse: swap the diagonal, negate the off-diagonal, divide by det.
        s_inv = s[:, ::-1, ::-1] * (_COFACTOR_SIGNS / det[:, None, None])
        pht = p[:, :, :2]
        gain = pht @ s_inv
        self.x[rows] = x + (gain @ (z - x[:, :2])[:, :, None])[:, :, 0]
        self.P[rows] = p - gain @ pht.transpose(0, 2, 1)

    # -- the same, one pair at a time -------------------------------------------
    #
    # numpy's cost is per call, ~1-5 µs each whatever the size; a frame's camera scan
    # (a person or two against the few tracks in its view) is a handful of pairs,
    # for which these loops of float operations cost less than the array versions'
    # dozen calls. Same formulas; the tests check both ways agree.

    def _mahalanobis_small(
        self, z: np.ndarray, r: np.ndarray, rows: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        idx = range(len(self.x)) if rows is None else rows.tolist()
        x = self.x.tolist()
        p = self.P[:, :2, :2].reshape(-1, 4).tolist()
        zs = z.tolist()
        rs = r.reshape(-1, 4).tolist()
        d2_rows, logdet_rows, dist2_rows = [], [], []
        for i in idx:
            xi, yi = x[i][0], x[i][1]
            p00, p01, _, p11 = p[i]
            d2_row, logdet_row, dist2_row = [], [], []
            for (zx, zy), (r00, r01, _, r11) in zip(zs, rs, strict=True):
                dx, dy = zx - xi, zy - yi
                a, b, d = p00 + r00, p01 + r01, p11 + r11
                det = a * d - b * b
                d2_row.append((d * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det)
                logdet_row.append(math.log(det))
                dist2_row.append(dx * dx + dy * dy)
            d2_rows.append(d2_row)
            logdet_rows.append(logdet_row)
            dist2_rows.append(dist2_row)
        m = len(zs)
        shape = (len(d2_rows), m)
        return (
            np.array(d2_rows).reshape(shape),
            np.array(logdet_rows).reshape(shape),
            np.array(dist2_rows).reshape(shape),
        )

    def _update_small(self, rows: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        if not self.P.flags.c_contiguous:  # the flat view below must write through
            self.P = np.ascontiguousarray(self.P)
        flat_p = self.P.reshape(-1, 16)
        for i, (zx, zy), (r00, r01, _, r11) in zip(
            rows.tolist(), z.tolist(), r.reshape(-1, 4).tolist(), strict=True
        ):
            x = self.x[i].tolist()
            p = flat_p[i].tolist()  # row-major: p[4 k + j] is P[k, j]
            a, b, d = p[0] + r00, p[1] + r01, p[5] + r11
            det = a * d - b * b
            # K = P Hᵀ S⁻¹: row k of K from row k of P's first two columns.
            gain = [
                ((p[4 * k] * d - p[4 * k + 1] * b) / det, (p[4 * k + 1] * a - p[4 * k] * b) / det)
                for k in range(4)
            ]
            ex, ey = zx - x[0], zy - x[1]
            self.x[i] = [x[k] + g0 * ex + g1 * ey for k, (g0, g1) in enumerate(gain)]
            # P -= K H P: H P is P's first two rows.
            flat_p[i] = [
                p[4 * k + j] - g0 * p[j] - g1 * p[4 + j]
                for k, (g0, g1) in enumerate(gain)
                for j in range(4)
            ]
