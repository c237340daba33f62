from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from mocapcam.config import build
from mocapcam.dynamics import Dynamics, DynamicsConfig
from mocapcam.errors import ConfigError, ModelError, ShapeError


def _simulate(coefs, c, noise_chol, n_seq=4, t=600, seed=0):
    rng = np.random.default_rng(seed)
    k, p, _ = coefs.shape
    seqs = []
    for _ in range(n_seq):
        x = np.zeros((t + 100, p))
        for i in range(k, t + 100):
            x[i] = (
                sum(coefs[j] @ x[i - 1 - j] for j in range(k))
                + c
                + noise_chol @ rng.standard_normal(p)
            )
        seqs.append(x[100:])
    return seqs


def _random_stable(rng, p, radius):
    q, _ = np.linalg.qr(rng.standard_normal((p, p)))
    return q @ np.diag(rng.uniform(0.3, radius, p)) @ q.T


def test_recovers_ar1_coefficients_offset_and_noise():
    rng = np.random.default_rng(1)
    p = 6
    a = _random_stable(rng, p, 0.9)
    c = rng.normal(0, 0.2, p)
    chol = np.linalg.cholesky(
        np.diag(rng.uniform(0.01, 0.04, p)) + 0.01 * np.outer(np.ones(p), np.ones(p))
    )
    seqs = _simulate(a[None], c, chol)
    dyn = Dynamics.fit(seqs, order=1, fps=30.0, cfg=DynamicsConfig(ridge=1e-6, rank=1))
    np.testing.assert_allclose(dyn.coefs_[0], a, atol=0.06)
    np.testing.assert_allclose(dyn.offset_, c, atol=0.06)
    np.testing.assert_allclose(dyn.noise_cov, chol @ chol.T, atol=0.006)
    assert dyn.spectral_radius() < 1


def test_recovers_ar2_and_beats_ar1_on_held_out():
    # damped oscillators: x_t = 2 r cos(w) x_{t-1} - r^2 x_{t-2} + noise (per dimension)
    p = 4
    r, w = 0.97, np.linspace(0.1, 0.4, p)
    coefs = np.stack([np.diag(2 * r * np.cos(w)), np.diag(np.full(p, -(r**2)))])
    seqs = _simulate(coefs, np.zeros(p), 0.05 * np.eye(p), n_seq=5, seed=2)
    dyn2 = Dynamics.fit(seqs[:4], order=2, cfg=DynamicsConfig(ridge=1e-6))
    np.testing.assert_allclose(dyn2.coefs_, coefs, atol=0.05)
    dyn1 = Dynamics.fit(seqs[:4], order=1, cfg=DynamicsConfig(ridge=1e-6))
    e1, e2 = dyn1.one_step_rmse(seqs[4:]), dyn2.one_step_rmse(seqs[4:])
    assert e2 < 0.8 * e1
    assert e2 == pytest.approx(0.05, rel=0.15)


def test_damping_bounds_spectral_radius():
    # a random walk (radius 1) and an explosive sequence are damped to max_radius
    rng = np.random.default_rng(3)
    walk = np.cumsum(rng.normal(0, 1, (500, 5)), axis=0)
    grow = np.outer(1.02 ** np.arange(200), np.ones(3)) + rng.normal(0, 0.01, (200, 3))
    for seqs in ([walk], [grow]):
        for order in (1, 2):
            dyn = Dynamics.fit(seqs, order=order, cfg=DynamicsConfig(max_radius=0.98, ridge=0.0))
            assert dyn.spectral_radius() <= 0.98 + 1e-9


def test_log_transition_matches_scipy():
    rng = np.random.default_rng(4)
    seqs = [np.cumsum(rng.normal(0, 0.1, (300, 5)), axis=0) @ rng.normal(size=(5, 5))]
    dyn = Dynamics.fit(seqs, order=2, cfg=DynamicsConfig(rank=2))
    prev = dyn.init_states(rng.normal(size=(3, 5)), rng)
    nxt = rng.normal(size=(4, 5))
    got = dyn.log_transition(prev, nxt, scale=1.5)
    mu = dyn.mean(prev)
    want = np.array(
        [
            [multivariate_normal(mu[i], 2.25 * dyn.noise_cov).logpdf(nxt[j]) for j in range(4)]
            for i in range(3)
        ]
    )
    np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8)


def test_predict_shapes_noise_and_seed():
    rng = np.random.default_rng(5)
    seqs = [np.cumsum(rng.normal(0, 0.1, (400, 8)), axis=0)]
    for order in (1, 2):
        dyn = Dynamics.fit(seqs, order=order, cfg=DynamicsConfig(rank=3, noise_scale=2.0))
        st = dyn.init_states(np.zeros((20000, 8)))
        a = dyn.predict(st, np.random.default_rng(7))
        b = dyn.predict(st, np.random.default_rng(7))
        assert a.shape == (20000, order, 8)
        np.testing.assert_array_equal(a, b)
        if order == 2:
            np.testing.assert_array_equal(a[:, 1], st[:, 0])
        # empirical noise covariance matches Q (noise_scale already included)
        emp = np.cov((a[:, 0] - dyn.mean(st)).T)
        np.testing.assert_allclose(emp, dyn.noise_cov, atol=0.05 * np.max(np.diag(dyn.noise_cov)))
    base = Dynamics.fit(seqs, order=1, cfg=DynamicsConfig(rank=3))
    scaled = Dynamics.fit(seqs, order=1, cfg=DynamicsConfig(rank=3, noise_scale=2.0))
    np.testing.assert_allclose(scaled.noise_cov, 4.0 * base.noise_cov)


def test_arrays_roundtrip(tmp_path):
    rng = np.random.default_rng(6)
    dyn = Dynamics.fit([np.cumsum(rng.normal(0, 0.1, (200, 4)), axis=0)], order=2, fps=25.0)
    path = tmp_path / "d.npz"
    np.savez(path, **dyn.to_arrays("dyn/"))
    with np.load(path, allow_pickle=False) as z:
        back = Dynamics.from_arrays(dict(z), "dyn/")
    assert back.fps == 25.0 and back.order == 2 and back.cfg == dyn.cfg
    for name in [
        "coefs_",
        "offset_",
        "noise_factor_",
        "noise_diag_",
        "velocity_var_",
        "pose_mean_",
        "pose_var_",
    ]:
        np.testing.assert_array_equal(getattr(back, name), getattr(dyn, name))
    st = dyn.init_states(np.ones((3, 4)))
    np.testing.assert_array_equal(
        back.predict(st, np.random.default_rng(0)), dyn.predict(st, np.random.default_rng(0))
    )
    arrays = dyn.to_arrays("dyn/")
    del arrays["dyn/coefs"]
    with pytest.raises(ModelError, match="dyn/coefs"):
        Dynamics.from_arrays(arrays, "dyn/")


@pytest.mark.parametrize(
    "mapping, match",
    [
        ({"order": 3}, "order"),
        ({"noise_scale": 0.0}, "noise_scale"),
        ({"max_radius": 1.5}, "max_radius"),
        ({"rank": -1}, "rank"),
        ({"bogus": 1}, "unknown key"),
    ],
)
def test_config_validation(mapping, match):
    with pytest.raises(ConfigError, match=match):
        build(DynamicsConfig, mapping, "dynamics")


@pytest.mark.parametrize(
    "seqs, match",
    [
        ([], "at least one"),
        ([np.zeros((5, 3)), np.zeros((5, 4))], r"sequences\[1\]"),
        ([np.zeros((1, 3))], "more than order"),
        ([np.full((5, 3), np.nan)], "non-finite"),
    ],
)
def test_fit_errors(seqs, match):
    with pytest.raises(ShapeError, match=match):
        Dynamics.fit(seqs, order=1)


def test_predict_shape_error():
    dyn = Dynamics.fit([np.random.default_rng(0).normal(size=(50, 3))], order=2)
    with pytest.raises(ShapeError, match=r"\(N, 2, 3\)"):
        dyn.predict(np.zeros((4, 3)), np.random.default_rng(0))


def test_noise_var_is_cached_diagonal_of_q():
    rng = np.random.default_rng(2)
    seqs = [np.cumsum(rng.normal(0, 0.05, (300, 6)), axis=0) for _ in range(3)]
    dyn = Dynamics.fit(seqs, order=1, cfg=DynamicsConfig(rank=2))
    np.testing.assert_allclose(dyn.noise_var, np.diag(dyn.noise_cov), rtol=1e-12)
    assert dyn.noise_var is dyn.noise_var  # computed once
    with pytest.raises(ValueError):
        dyn.noise_var[0] = 1.0  # read-only: callers cannot corrupt the cache


# ------------------------------------------------------------------ another frame rate
def _ar1_walk(fps: float, seconds: float, rng: np.random.Generator) -> np.ndarray:
    """A damped random walk sampled at fps: x(t) with a 0.5 s time constant, (T, 4)."""
    dt = 1.0 / 600.0
    n = int(seconds / dt)
    a = np.exp(-dt / 0.5)
    x = np.zeros((n, 4))
    e = rng.normal(0, np.sqrt(dt), (n, 4))
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    return x[:: round(600 / fps)]


def test_at_fps_matches_dynamics_fitted_at_that_rate() -> None:
    from mocapcam.dynamics import Dynamics

    rng = np.random.default_rng(0)
    walk30 = _ar1_walk(30.0, 600.0, rng)
    walk20 = _ar1_walk(20.0, 600.0, rng)
    d30 = Dynamics.fit([walk30], order=1, fps=30.0)
    d20 = Dynamics.fit([walk20], order=1, fps=20.0)
    r = d30.at_fps(20.0, n_frames=30000)
    assert r.fps == 20.0 and d30.at_fps(30.0) is d30
    np.testing.assert_allclose(np.diag(r.coefs_[0]), np.diag(d20.coefs_[0]), atol=0.02)
    np.testing.assert_allclose(r.noise_var, d20.noise_var, rtol=0.15)
    assert np.diag(r.coefs_[0]).mean() < np.diag(d30.coefs_[0]).mean()  # longer steps


def test_at_fps_warns_when_it_cannot() -> None:
    from mocapcam.dynamics import Dynamics, ResampleWarning
    from mocapcam.errors import ConfigError

    d = Dynamics.fit([_ar1_walk(30.0, 60.0, np.random.default_rng(1))], order=2, fps=30.0)
    with warnings.catch_warnings():  # above the learned rate: tracked as well (rates suite)
        warnings.simplefilter("error", ResampleWarning)
        assert d.at_fps(60.0, n_frames=2000).fps == 60.0
    with pytest.warns(ResampleWarning, match="under a tenth"):
        d.at_fps(2.0, n_frames=2000)
    with pytest.raises(ConfigError, match="fps"):
        d.at_fps(float("nan"))
    assert d.at_fps(25.0, n_frames=2000).order == 2
