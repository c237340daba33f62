from __future__ import annotations

import numpy as np
import pytest

from mocapcam.baselines import KernelRidge, KernelRidgeConfig, NearestNeighbour, RidgeRegressor
from mocapcam.errors import ConfigError, ModelError, NotFittedError, ShapeError


def data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Histograms Z (n, 100) of a 2-D latent t, smooth poses X (n, 4) = g(t)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 2))
    C = np.random.default_rng(99).standard_normal((2, 100)) * 1.5
    Z = np.exp(2 * np.sin(t @ C))
    Z /= Z.sum(axis=1, keepdims=True)
    X = np.column_stack([np.sin(2 * t[:, 0]), t[:, 1] ** 2, t[:, 0] * t[:, 1], np.cos(t[:, 1])])
    return Z, X, t


def test_nearest_neighbour_matches_brute_force() -> None:
    Z, X, _ = data(300)
    Zq, _, _ = data(40, seed=1)
    nn = NearestNeighbour(n_neighbors=4, chunk_elems=300 * 7).fit(Z, X)  # several chunks
    poses, dist, idx = nn.kneighbors(Zq)
    assert poses.shape == (40, 4, 4) and dist.shape == (40, 4) and idx.shape == (40, 4)
    hell = np.sqrt(((np.sqrt(Zq)[:, None, :] - np.sqrt(Z)[None, :, :]) ** 2).sum(axis=2))
    ref = np.argsort(hell, axis=1)[:, :4]
    np.testing.assert_array_equal(idx, ref)
    np.testing.assert_allclose(dist, np.take_along_axis(hell, ref, axis=1), atol=1e-7)
    np.testing.assert_array_equal(poses, X[ref])
    assert np.all(np.diff(dist, axis=1) >= 0)
    # a training descriptor finds itself at distance 0 (scale does not matter)
    np.testing.assert_array_equal(nn.predict(3.0 * Z[:5]), X[:5])


def test_ridge_recovers_linear_map_and_averages_two_branches() -> None:
    rng = np.random.default_rng(2)
    phi = rng.standard_normal((500, 3))
    W = rng.standard_normal((2, 3))
    X = phi @ W.T + 1.5
    r = RidgeRegressor(alpha=1e-6).fit(phi, X)
    np.testing.assert_allclose(r.coef_, W, atol=1e-6)
    np.testing.assert_allclose(r.intercept_, 1.5, atol=1e-6)
    # x = +-(2 + phi0): the single-valued fit lands between the branches
    s = rng.choice([-1.0, 1.0], 500)
    Xb = (s * (2.0 + phi[:, 0]))[:, None]
    pred = RidgeRegressor().fit(phi, Xb).predict(phi)
    assert np.abs(pred).mean() < 0.3 and np.abs(np.abs(Xb) - np.abs(pred)).mean() > 1.5


def test_kernel_ridge_fits_nonlinear_map() -> None:
    Z, X, _ = data(800)
    Zt, Xt, _ = data(200, seed=3)
    kr = KernelRidge(KernelRidgeConfig(max_basis=300)).fit(Z, X)
    pred = kr.predict(Zt)
    assert pred.shape == (200, 4)
    base = np.mean((Xt - X.mean(axis=0)) ** 2)
    assert np.mean((pred - Xt) ** 2) < 0.1 * base
    # more regularisation shrinks towards the mean
    heavy = KernelRidge(KernelRidgeConfig(max_basis=300, alpha=1e3)).fit(Z, X).predict(Zt)
    assert np.abs(heavy - X.mean(axis=0)).mean() < np.abs(pred - X.mean(axis=0)).mean()


def test_kernel_ridge_round_trip(tmp_path) -> None:
    Z, X, _ = data(200)
    kr = KernelRidge(KernelRidgeConfig(max_basis=50)).fit(Z, X)
    np.savez(tmp_path / "kr.npz", **kr.to_arrays("kr."))
    with np.load(tmp_path / "kr.npz", allow_pickle=False) as f:
        back = KernelRidge.from_arrays(dict(f), "kr.")
    np.testing.assert_array_equal(back.predict(Z[:20]), kr.predict(Z[:20]))
    with pytest.raises(ModelError, match="kr.basis"):
        KernelRidge.from_arrays({}, "kr.")


def test_errors() -> None:
    Z, X, _ = data(50)
    with pytest.raises(NotFittedError):
        NearestNeighbour().predict(Z)
    with pytest.raises(NotFittedError):
        RidgeRegressor().predict(np.zeros((1, 3)))
    with pytest.raises(NotFittedError):
        KernelRidge().predict(Z)
    with pytest.raises(ShapeError, match=r"X must be an array of shape \(50, P\)"):
        NearestNeighbour().fit(Z, X[:10])
    nn = NearestNeighbour().fit(Z, X)
    with pytest.raises(ShapeError, match=r"Z \(1, 100\) must be non-negative"):
        nn.predict(-Z[:1])
    with pytest.raises(ShapeError, match=r"shape \(_, 100\), got \(2, 50\)"):
        nn.predict(Z[:2, :50])
    with pytest.raises(ShapeError, match=r"Phi must be an array of shape \(_, 3\)"):
        RidgeRegressor().fit(np.zeros((5, 3)), np.zeros((5, 1))).predict(np.zeros((2, 4)))
    with pytest.raises(ConfigError, match="alpha"):
        KernelRidgeConfig(alpha=0)
