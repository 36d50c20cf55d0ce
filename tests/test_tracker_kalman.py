"""The filter bank against filterpy's own KalmanFilter, and association by GNN."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from services.perception.association import gnn
from services.perception.kalman import FilterBank, H, process_noise, transition


def _random_cov(rng: np.random.Generator, scale: float) -> np.ndarray:
    a = rng.normal(size=(2, 2)) * scale
    return a @ a.T + np.eye(2) * scale**2


def test_model_is_filterpys_constant_velocity() -> None:
    f = transition(0.1)
    assert f @ np.array([1.0, 2.0, 3.0, -4.0]) == pytest.approx([1.3, 1.6, 3.0, -4.0])
    q = process_noise(0.1, 1.5)
    expected = Q_discrete_white_noise(dim=2, dt=0.1, var=2.25, block_size=2, order_by_dim=False)
    assert np.array_equal(q, expected)
    # Per axis: [[dt^4/4, dt^3/2], [dt^3/2, dt^2]] * var, x and y independent.
    assert q[0, 0] == pytest.approx(0.1**4 / 4 * 2.25)
    assert q[0, 2] == pytest.approx(0.1**3 / 2 * 2.25)
    assert q[0, 1] == q[0, 3] == 0.0


def test_bank_matches_filterpy_predict_update_step_by_step() -> None:
    rng = np.random.default_rng(1)
    bank = FilterBank(accel_sigma=1.5)
    start = rng.normal(size=(4, 2)) * 3
    r0 = np.stack([_random_cov(rng, 0.1) for _ in range(4)])
    bank.add(start, r0, speed_sigma=0.8)
    filters = []
    for i in range(4):
        kf = KalmanFilter(dim_x=4, dim_z=2)
        kf.x = np.array([*start[i], 0.0, 0.0])
        kf.P = bank.P[i].copy()
        kf.H = H
        filters.append(kf)
    for step in range(200):
        dt = float(rng.choice([0.05, 0.1, 0.1, 0.2]))
        bank.predict(dt)
        for kf in filters:
            kf.predict(F=transition(dt), Q=process_noise(dt, 1.5))
        rows = np.sort(rng.choice(4, size=int(rng.integers(0, 5)), replace=False))
        z = rng.normal(size=(len(rows), 2)) * 3
        r = np.stack([_random_cov(rng, 0.05) for _ in rows]) if len(rows) else np.zeros((0, 2, 2))
        bank.update(rows, z, r)
        for k, i in enumerate(rows.tolist()):
            filters[i].update(z[k], R=r[k])
        for i, kf in enumerate(filters):
            assert np.allclose(bank.x[i], kf.x, rtol=1e-9, atol=1e-9), step
            assert np.allclose(bank.P[i], kf.P, rtol=1e-9, atol=1e-12), step
    # Covariances stay symmetric positive definite.
    for p in bank.P:
        assert np.allclose(p, p.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(p) > 0)


def test_mahalanobis_is_the_innovation_distance() -> None:
    rng = np.random.default_rng(2)
    bank = FilterBank(accel_sigma=1.0)
    bank.add(rng.normal(size=(3, 2)), np.stack([_random_cov(rng, 0.1) for _ in range(3)]), 0.5)
    bank.predict(0.3)
    z = rng.normal(size=(5, 2))
    r = np.stack([_random_cov(rng, 0.05) for _ in range(5)])
    d2, logdet, dist2 = bank.mahalanobis(z, r)
    for i in range(3):
        for j in range(5):
            s = bank.P[i, :2, :2] + r[j]
            y = z[j] - bank.x[i, :2]
            assert d2[i, j] == pytest.approx(y @ np.linalg.inv(s) @ y)
            assert logdet[i, j] == pytest.approx(np.log(np.linalg.det(s)))
            assert dist2[i, j] == pytest.approx(y @ y)
    # The isotropic shortcut and the subset of rows give the same numbers.
    iso = np.broadcast_to(np.eye(2) * 0.01, (5, 2, 2))
    full = bank.mahalanobis(z, np.array(iso))
    quick = bank.mahalanobis(z, np.array(iso), isotropic=0.01)
    for a, b in zip(full, quick, strict=True):
        assert np.allclose(a, np.broadcast_to(b, a.shape))
    sub = bank.mahalanobis(z, r, rows=np.array([2, 0]))
    assert np.allclose(sub[0], d2[[2, 0]])


def test_gnn_finds_the_global_optimum_not_the_greedy_one() -> None:
    # Greedy would give track 0 the detection 0 (cost 1) and leave track 1 with cost 10.
    cost = np.array([[1.0, 2.0], [1.5, 10.0]])
    rows, cols = gnn(cost, np.ones((2, 2), dtype=bool))
    assert dict(zip(rows.tolist(), cols.tolist(), strict=True)) == {0: 1, 1: 0}


def test_gnn_never_assigns_a_forbidden_pair() -> None:
    cost = np.array([[1.0, 0.5], [0.1, 3.0], [2.0, 2.0]])
    allowed = np.array([[True, False], [False, False], [False, False]])
    rows, cols = gnn(cost, allowed)
    assert rows.tolist() == [0] and cols.tolist() == [0]
    rows, cols = gnn(cost, np.zeros_like(allowed))
    assert len(rows) == len(cols) == 0


@pytest.mark.parametrize(("n", "m"), [(1, 1), (2, 3), (4, 3), (12, 9)])
def test_small_problem_loops_agree_with_the_array_versions(
    n: int, m: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    import services.perception.kalman as kalman

    rng = np.random.default_rng(n * 10 + m)
    z0 = rng.normal(size=(n, 2)) * 2
    r0 = np.stack([_random_cov(rng, 0.1) for _ in range(n)])
    z = rng.normal(size=(m, 2)) * 2
    r = np.stack([_random_cov(rng, 0.05) for _ in range(m)])
    rows = np.arange(min(n, m))
    results = []
    for small, small_update in ((0, 0), (10**6, 10**6)):  # all arrays, then all loops
        monkeypatch.setattr(kalman, "SMALL", small)
        monkeypatch.setattr(kalman, "SMALL_UPDATE", small_update)
        bank = FilterBank(accel_sigma=1.2)
        bank.add(z0, r0, 0.7)
        bank.predict(0.1)
        gated = bank.mahalanobis(z, r)
        subset = bank.mahalanobis(z, r, rows=rows[::-1].copy())
        bank.update(rows, z[: len(rows)], r[: len(rows)])
        results.append((gated, subset, bank.x.copy(), bank.P.copy()))
    (g0, s0, x0, p0), (g1, s1, x1, p1) = results
    for a, b in (*zip(g0, g1, strict=True), *zip(s0, s1, strict=True)):
        assert a.shape == b.shape and np.allclose(a, b, rtol=1e-12, atol=1e-12)
    assert np.allclose(x0, x1, rtol=1e-12, atol=1e-12)
    assert np.allclose(p0, p1, rtol=1e-12, atol=1e-12)
