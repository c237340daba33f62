"""Tests of mocapcam.numerics: distances, nearest neighbours, k-means, log-sum-exp, diagonal
Gaussians, against direct formulas and scipy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp as scipy_logsumexp
from scipy.stats import multivariate_normal

from mocapcam.errors import ShapeError
from mocapcam.motion import euler_to_matrix
from mocapcam.numerics import ProjectedKnn, diag_gauss_logpdf, kmeans, knn, logsumexp, sqdist


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_sqdist_matches_direct_differences(dtype) -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(7, 5)).astype(dtype), rng.normal(size=(4, 5)).astype(dtype)
    direct = np.sum((a[:, None].astype(float) - b[None].astype(float)) ** 2, axis=2)
    np.testing.assert_allclose(sqdist(a, b), direct, rtol=1e-5, atol=1e-5)
    assert np.all(sqdist(a, a) >= 0)


def test_knn_sorted_nearest_first_and_exclusion() -> None:
    rng = np.random.default_rng(1)
    S, Q = rng.normal(size=(50, 3)), rng.normal(size=(6, 3))
    d, idx = knn(Q, S, 5, chunk_elems=100)  # several chunks
    full = np.sqrt(np.sum((Q[:, None] - S[None]) ** 2, axis=2))
    np.testing.assert_array_equal(idx, np.argsort(full, axis=1)[:, :5])
    np.testing.assert_allclose(d, np.sort(full, axis=1)[:, :5], atol=1e-12)
    excl = np.zeros((6, 50), bool)
    excl[:, idx[:, 0]] = True
    _, idx2 = knn(Q, S, 5, exclude=excl)
    assert not np.isin(idx2, idx[:, 0]).any()
    excl[:] = True
    excl[:, :2] = False  # only 2 candidates: the rest parked at distance 10
    d3, _ = knn(Q, S, 5, exclude=excl)
    assert np.all(d3[:, 2:] == 10.0)


@pytest.mark.parametrize("dims", [1, 4, 12])
def test_projected_knn_is_the_brute_force_answer(dims: int) -> None:
    # histogram-like rows (square-rooted, unit norm) with low-dimensional structure, as the
    # refined model's memory; queries near and far from the rows
    rng = np.random.default_rng(2)
    base = rng.random((8, 30))
    S = np.sqrt(rng.dirichlet(np.ones(8), 3000) @ base + 0.01 * rng.random((3000, 30)))
    S /= np.linalg.norm(S, axis=1, keepdims=True)
    Q = np.vstack([S[:5] + 0.01 * rng.normal(size=(5, 30)), np.sqrt(rng.random((5, 30)))])
    index = ProjectedKnn(S, dims=dims)
    d_ref, i_ref = knn(Q.astype(np.float32), S.astype(np.float32), 40)
    for q in range(len(Q)):  # one query at a time: the pruned path
        d, i = index.query(Q[q : q + 1], 40)
        # the same neighbours; the order of two at equal distance (to float32 rounding)
        # may differ
        assert set(i[0]) == set(i_ref[q])
        np.testing.assert_allclose(d[0], d_ref[q], atol=1e-5)
    d, i = index.query(Q, 40)  # above `batch` rows: the brute-force path
    assert d.shape == (10, 40)
    with pytest.raises(ShapeError, match="ProjectedKnn"):
        ProjectedKnn(np.zeros((0, 3)))


def test_kmeans_recovers_clusters_and_is_deterministic() -> None:
    rng = np.random.default_rng(0)
    true = rng.normal(0, 10, (5, 3))
    x = np.concatenate([t + rng.normal(0, 0.1, (200, 3)) for t in true])
    for kw in ({}, {"float32": True}, {"n_init": 3}):
        c, lab = kmeans(x, 5, np.random.default_rng(3), **kw)
        d = np.sqrt(((c[:, None] - true[None]) ** 2).sum(-1)).min(axis=1)
        assert np.all(d < 0.1)
        assert len(np.unique(lab)) == 5
        c2, lab2 = kmeans(x, 5, np.random.default_rng(3), **kw)
        np.testing.assert_array_equal(c, c2)
        np.testing.assert_array_equal(lab, lab2)
    with pytest.raises(ShapeError, match="n >= k"):
        kmeans(x[:3], 5, np.random.default_rng(0))


def test_kmeans_with_fewer_distinct_points_than_k() -> None:
    # two distinct points, k = 3: duplicate seeds, an empty cluster re-seeded, k centres back
    x = np.array([[0.0, 0.0]] * 10 + [[5.0, 0.0]] * 10)
    c, lab = kmeans(x, 3, np.random.default_rng(0))
    assert c.shape == (3, 2) and np.all(np.isfinite(c))
    assert set(np.unique(lab)) <= {0, 1, 2} and len(np.unique(lab)) == 2


def test_logsumexp_matches_scipys() -> None:
    # a lean copy of scipy's (see numerics.logsumexp): equal to rounding, -inf rows included
    a = np.random.default_rng(2).normal(size=(40, 6)) * 30
    a[0] = -np.inf
    for axis in (0, 1, None):
        np.testing.assert_allclose(
            logsumexp(a, axis=axis), scipy_logsumexp(a, axis=axis), rtol=1e-14, atol=0
        )
    assert logsumexp(a, axis=1, keepdims=True).shape == (40, 1)


def test_diag_gauss_logpdf_matches_scipy() -> None:
    rng = np.random.default_rng(3)
    x, mu = rng.normal(size=(9, 4)), rng.normal(size=(3, 4))
    var, w = rng.uniform(0.1, 2.0, (3, 4)), np.array([0.2, 0.5, 0.3])
    ref = np.stack(
        [multivariate_normal(mu[k], np.diag(var[k])).logpdf(x) for k in range(3)], axis=1
    )
    np.testing.assert_allclose(diag_gauss_logpdf(x, mu, var), ref, rtol=1e-10)
    np.testing.assert_allclose(diag_gauss_logpdf(x, mu, var, w), ref + np.log(w), rtol=1e-10)


def test_euler_to_matrix_is_the_product_of_axis_rotations() -> None:
    def axis(ax: str, deg: float) -> np.ndarray:
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        i = "XYZ".index(ax)
        j, k = (i + 1) % 3, (i + 2) % 3
        m = np.eye(3)
        m[j, j] = m[k, k] = c
        m[j, k], m[k, j] = -s, s
        return m

    a = np.array([30.0, -70.0, 120.0])
    for order in ("ZXY", "XYZ", "YZX"):
        want = axis(order[0], a[0]) @ axis(order[1], a[1]) @ axis(order[2], a[2])
        np.testing.assert_allclose(euler_to_matrix(order, a), want, atol=1e-15)
    np.testing.assert_array_equal(euler_to_matrix("", np.zeros((2, 0))), np.stack([np.eye(3)] * 2))
    assert euler_to_matrix("ZX", np.zeros((4, 5, 2))).shape == (4, 5, 3, 3)
