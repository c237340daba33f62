from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from mocapcam.baselines import RidgeRegressor
from mocapcam.config import build
from mocapcam.containers import PoseEstimate
from mocapcam.errors import ConfigError, ModelError, NotFittedError, ShapeError
from mocapcam.kpca import KernelPCA, KPCAConfig
from mocapcam.mixture import (
    ConvergenceWarning,
    MixtureConfig,
    MixtureOfRegressors,
    _radius_components,
)

V = np.array([1.0, 0.5, -0.3])


def branch(phi: np.ndarray) -> np.ndarray:
    """The positive branch x+(phi) (n, 3); the negative branch is -x+."""
    return (2.0 + phi[:, 0] + 0.5 * phi[:, 1] ** 2)[:, None] * V[None, :]


def two_valued(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """phi (n, 2) uniform, x = +-x+(phi) + noise with equal probability; returns phi, x, sign."""
    rng = np.random.default_rng(seed)
    phi = rng.uniform(-1, 1, (n, 2))
    s = rng.choice([-1.0, 1.0], n)
    return phi, s[:, None] * branch(phi) + 0.05 * rng.standard_normal((n, 3)), s


@pytest.fixture(scope="module")
def fitted() -> tuple[MixtureOfRegressors, np.ndarray, np.ndarray, np.ndarray]:
    phi, x, s = two_valued(1500)
    return MixtureOfRegressors(MixtureConfig()).fit(phi, x), phi, x, s


def test_mixture_finds_both_branches_ridge_averages(fitted) -> None:
    m, phi, x, _ = fitted
    q = np.random.default_rng(9).uniform(-0.9, 0.9, (300, 2))
    truth = branch(q)
    w, means, var = m.predict_arrays(q)
    assert w.shape == (300, m.n_classes_) and means.shape == (300, m.n_classes_, 3)
    assert var.shape == (m.n_classes_, 3)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    d_pos = np.linalg.norm(means - truth[:, None], axis=2)
    d_neg = np.linalg.norm(means + truth[:, None], axis=2)
    on_pos = d_pos < d_neg
    # both branches are present among the modes, each recovered accurately ...
    best_pos = np.where(on_pos, d_pos, np.inf).min(axis=1)
    best_neg = np.where(~on_pos, d_neg, np.inf).min(axis=1)
    assert np.median(best_pos) < 0.1 and np.median(best_neg) < 0.1
    # ... with about equal probability (the true value is 0.5 for each branch)
    p_pos = (w * on_pos).sum(axis=1)
    assert abs(p_pos.mean() - 0.5) < 0.1
    # the top two modes are one per branch in most queries, each with p well above 0.1
    top2 = np.argsort(-w, axis=1)[:, :2]
    split = on_pos[np.arange(300)[:, None], top2].sum(axis=1) == 1
    assert split.mean() > 0.8
    assert np.median(np.sort(w, axis=1)[:, -2]) > 0.15
    # the single-valued regressor averages the two branches (predicts ~0, |truth| >= 1)
    ridge = RidgeRegressor().fit(phi, x).predict(q)
    assert np.abs(ridge).mean() < 0.2
    assert np.linalg.norm(ridge - truth, axis=1).mean() > 5 * np.median(
        np.minimum(best_pos, best_neg)
    )


def test_em_log_likelihood_never_decreases(fitted) -> None:
    m = fitted[0]
    h, k = m.log_likelihood_history_, m.n_classes_history_
    assert h.size == m.n_iter_ >= 3 and k.shape == h.shape
    same = np.diff(k) == 0  # monotone between dead-class removals
    assert same.sum() >= 3
    assert np.all(np.diff(h)[same] >= -1e-8 * np.abs(h).max())
    assert h[-1] > h[0]
    assert m.converged_


def test_connectivity_initialisation_separates_branches() -> None:
    phi, x, s = two_valued(1500)
    pure = MixtureOfRegressors(MixtureConfig()).initial_labels(phi, x)
    mixed = MixtureOfRegressors(MixtureConfig(init="kmeans_phi")).initial_labels(phi, x)

    def purity(labels: np.ndarray) -> float:
        frac = np.array([np.mean(s[labels == c] > 0) for c in range(labels.max() + 1)])
        return float(np.mean(np.maximum(frac, 1 - frac)))

    assert purity(pure) > 0.99  # every component lies on one branch
    assert purity(mixed) < 0.7  # k-means in phi alone mixes the branches (paper §3.1)
    assert pure.max() + 1 >= 2 * (mixed.max() + 1) - 2
    for init in ("kmeans_x", "kmeans_joint"):
        lab = MixtureOfRegressors(MixtureConfig(init=init)).initial_labels(phi, x)
        assert lab.shape == (1500,) and lab.max() + 1 <= 12


def test_dead_classes_are_removed() -> None:
    rng = np.random.default_rng(1)
    phi = np.vstack([rng.normal(0, 1, (970, 2)), rng.normal(20, 0.1, (30, 2))])
    x = phi @ np.array([[1.0, 2.0], [0.5, -1.0]]) + 0.01 * rng.standard_normal((1000, 2))
    cfg = MixtureConfig(n_clusters=2, init="kmeans_phi", min_class_weight=0.05)
    m = MixtureOfRegressors(cfg).fit(phi, x)
    assert m.init_labels_.max() + 1 == 2  # the outlying 3% got its own initial class ...
    assert m.n_classes_ == 1 and m.n_classes_history_[0] == 1  # ... which died out
    assert m.weights_.shape == (1,) and m.coef_.shape == (1, 2, 2)
    np.testing.assert_allclose(m.weights_, 1.0)


def test_non_convergence_warns() -> None:
    phi, x, _ = two_valued(300, seed=2)
    with pytest.warns(ConvergenceWarning, match="did not converge in 2 iterations"):
        m = MixtureOfRegressors(MixtureConfig(max_iter=2)).fit(phi, x)
    assert not m.converged_ and m.n_iter_ == 2


def test_presence_high_for_training_like_low_for_far(fitted) -> None:
    m, phi, _, _ = fitted
    rng = np.random.default_rng(3)
    inside = m.presence(rng.uniform(-0.9, 0.9, (200, 2)))
    far = m.presence(rng.uniform(3, 6, (200, 2)) * rng.choice([-1, 1], (200, 2)))
    assert inside.shape == (200,) and np.all((inside >= 0) & (inside <= 1))
    assert np.median(inside) > 0.95 and far.max() < 0.01
    assert np.median(m.presence(phi)) == pytest.approx(0.99, abs=0.01)  # calibration point


def test_presence_calibrated_with_negatives() -> None:
    phi, x, _ = two_valued(800, seed=4)
    rng = np.random.default_rng(5)
    neg = rng.uniform(-2.5, 2.5, (800, 2))
    neg = neg[np.abs(neg).max(axis=1) > 1.3]
    m = MixtureOfRegressors(MixtureConfig(n_clusters=6, max_iter=300)).fit(phi, x, Phi_negative=neg)
    pos_test = rng.uniform(-0.9, 0.9, (300, 2))
    assert np.mean(m.presence(pos_test) > 0.5) > 0.9
    assert np.mean(m.presence(neg) < 0.5) > 0.9


def test_predict_density_and_estimates(fitted) -> None:
    m = fitted[0]
    q = np.array([[0.2, -0.3], [0.5, 0.5]])
    dens = m.predict_density(q)
    assert len(dens) == 2 and dens[0].weights.shape == (m.n_classes_,)
    assert np.all(np.diff(dens[0].weights) <= 0)
    top = m.predict_density(q, top_k=4)
    assert top[1].means.shape == (4, 3) and top[1].weights.sum() == pytest.approx(1.0)
    w, means, _ = m.predict_arrays(q)
    i = np.argmax(w[1])
    np.testing.assert_allclose(top[1].means[0], means[1, i])
    est = m.predict(q[0], top_k=4)
    assert len(est) == 1 and isinstance(est[0], PoseEstimate)
    assert 1 <= est[0].solutions() <= 4 and 0 <= est[0].presence <= 1
    # the density puts the truth of either branch at a high log-density
    t = branch(q[:1])
    assert dens[0].log_pdf(t)[0] > dens[0].log_pdf(np.zeros((1, 3)))[0] + 5
    assert dens[0].log_pdf(-t)[0] > dens[0].log_pdf(np.zeros((1, 3)))[0] + 5


def test_round_trip_identical_predictions(fitted, tmp_path) -> None:
    m = fitted[0]
    np.savez(tmp_path / "m.npz", **m.to_arrays("mixture."))
    with np.load(tmp_path / "m.npz", allow_pickle=False) as f:
        back = MixtureOfRegressors.from_arrays(dict(f), "mixture.")
    q = np.random.default_rng(6).uniform(-1, 1, (50, 2))
    for a, b in zip(m.predict_arrays(q), back.predict_arrays(q)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(m.presence(q), back.presence(q))
    assert back.cfg == m.cfg and back.converged_ == m.converged_ and back.n_iter_ == m.n_iter_
    arrays = m.to_arrays("mixture.")
    del arrays["mixture.noise"]
    with pytest.raises(ModelError, match="mixture.noise"):
        MixtureOfRegressors.from_arrays(arrays, "mixture.")
    arrays = m.to_arrays("mixture.")
    arrays["mixture.noise"] = arrays["mixture.noise"][:, :2]
    with pytest.raises(ModelError, match="shapes disagree"):
        MixtureOfRegressors.from_arrays(arrays, "mixture.")


def test_errors(fitted) -> None:
    m = fitted[0]
    with pytest.raises(NotFittedError):
        MixtureOfRegressors().predict(np.zeros((1, 2)))
    with pytest.raises(ShapeError, match=r"Phi must be an array of shape \(_, 2\), got \(4, 3\)"):
        m.predict_arrays(np.zeros((4, 3)))
    with pytest.raises(ShapeError, match="NaN"):
        m.presence(np.array([[np.nan, 0.0]]))
    with pytest.raises(ShapeError, match="same number of rows"):
        MixtureOfRegressors().fit(np.zeros((10, 2)), np.zeros((9, 3)))


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="neighbour_threshold"):
        MixtureConfig(neighbour_threshold=-1.0)
    with pytest.raises(ConfigError, match=r"mixture\.init"):
        build(MixtureConfig, {"init": "spectral"}, "mixture")
    assert build(MixtureConfig, {"neighbour_threshold": 0.5}, "mixture").neighbour_threshold == 0.5
    assert (
        build(MixtureConfig, {"neighbour_threshold": "auto"}, "mixture").neighbour_threshold
        == "auto"
    )


def test_radius_components_match_kdtree_reference() -> None:
    rng = np.random.default_rng(7)
    X = np.vstack(
        [rng.normal(c, 0.3, (60, 3)) for c in (0.0, 3.0, 6.0)] + [rng.normal(0, 5, (20, 3))]
    )
    pairs = cKDTree(X).query_pairs(0.6, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(200, 200))
    _, ref = connected_components(g, directed=False)
    for chunk in (200 * 200, 200 * 7):  # one block, and many blocks carrying the partition
        got = _radius_components(X, 0.6, chunk_elems=chunk)
        # same partition up to relabelling
        assert len(set(zip(got, ref))) == ref.max() + 1 == got.max() + 1


def test_histogram_pipeline_two_valued() -> None:
    """Descriptors -> KPCA -> mixture: a 1-D latent seen through histograms, x = +-f(t)."""
    rng = np.random.default_rng(8)
    n = 1200
    t = rng.uniform(-1, 1, n)
    bins = np.linspace(-1.5, 1.5, 100)
    Z = np.exp(-0.5 * ((bins[None, :] - t[:, None]) / 0.3) ** 2) + 1e-3
    s = rng.choice([-1.0, 1.0], n)
    x = (s * (1.5 + t))[:, None] * np.array([1.0, -1.0]) + 0.02 * rng.standard_normal((n, 2))
    kp = KernelPCA(KPCAConfig(n_components=5, max_basis=500)).fit(Z)
    m = MixtureOfRegressors(MixtureConfig(n_clusters=6)).fit(kp.transform(Z), x)
    tq = np.linspace(-0.8, 0.8, 40)
    Zq = np.exp(-0.5 * ((bins[None, :] - tq[:, None]) / 0.3) ** 2) + 1e-3
    dens = m.predict_density(kp.transform(Zq), top_k=2)
    truth = (1.5 + tq)[:, None] * np.array([1.0, -1.0])
    err = np.array(
        [
            min(
                np.linalg.norm(d.means - tr, axis=1).min(),
                np.linalg.norm(d.means + tr, axis=1).min(),
            )
            for d, tr in zip(dens, truth)
        ]
    )
    both = np.array([np.sign(d.means[0, 0]) != np.sign(d.means[1, 0]) for d in dens])
    assert np.median(err) < 0.1 and both.mean() > 0.8


@pytest.mark.parametrize("target", ["responsibilities", "best_expert"])
def test_logistic_gate(target: str, tmp_path) -> None:
    phi, x, _ = two_valued(1000, seed=10)
    m = MixtureOfRegressors(MixtureConfig(gate="logistic", gate_target=target)).fit(phi, x)
    assert m.gate_coef_.shape == (m.n_classes_, 3)
    q = np.random.default_rng(11).uniform(-0.9, 0.9, (200, 2))
    w, means, _ = m.predict_arrays(q)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    truth = branch(q)
    on_pos = np.linalg.norm(means - truth[:, None], axis=2) < np.linalg.norm(
        means + truth[:, None], axis=2
    )
    # the two branches are equally likely given phi: the gate splits its mass about evenly
    assert abs((w * on_pos).sum(axis=1).mean() - 0.5) < 0.1
    # it differs from the generative gate, and survives a save/load round trip
    gen = MixtureOfRegressors(MixtureConfig()).fit(phi, x)
    assert gen.gate_coef_.shape == (0, 3)
    np.savez(tmp_path / "g.npz", **m.to_arrays("m."))
    with np.load(tmp_path / "g.npz", allow_pickle=False) as f:
        back = MixtureOfRegressors.from_arrays(dict(f), "m.")
    np.testing.assert_array_equal(back.gate(q), m.gate(q))
    lg = m.input_log_densities(q)
    generative = np.exp(lg - lg.max(axis=1, keepdims=True))
    generative /= generative.sum(axis=1, keepdims=True)
    assert np.abs(m.gate(q) - generative).max() > 0.05


def test_presence_with_kpca_residual_rejects_in_cloud_blobs() -> None:
    """The KPCA-residual factor of presence: ~1 on training-like descriptors, ~0 on
    two-bump histograms unlike any training one; random histograms fail both ways."""
    rng = np.random.default_rng(12)
    bins = np.linspace(-1.5, 1.5, 100)

    def bumps(c: np.ndarray) -> np.ndarray:
        return np.exp(-0.5 * ((bins[None, :, None] - c[:, None, :]) / 0.3) ** 2).sum(2) + 1e-3

    t = rng.uniform(-1, 1, (1000, 1))
    Z = bumps(t)
    x = np.column_stack([t[:, 0], t[:, 0] ** 2])
    kp = KernelPCA(KPCAConfig(n_components=5, max_basis=400)).fit(Z)
    m = MixtureOfRegressors(MixtureConfig(n_clusters=4)).fit(
        kp.transform(Z), x, residual=kp.reconstruction_error(Z)
    )
    c = rng.uniform(-1, 1, (600, 2))
    blobs = bumps(c[np.abs(c[:, 0] - c[:, 1]) > 0.8][:200])  # two well-separated bumps
    rand = rng.dirichlet(np.ones(100), 200)
    human = bumps(rng.uniform(-0.95, 0.95, (200, 1)))

    def pres(Zq: np.ndarray, with_residual: bool) -> np.ndarray:
        r = kp.reconstruction_error(Zq) if with_residual else None
        return m.presence(kp.transform(Zq), residual=r)

    assert np.median(pres(human, True)) > 0.9
    assert np.median(pres(rand, False)) < 0.05 and np.median(pres(rand, True)) < 0.05
    # the residual factor alone: ~1 for human-like descriptors, ~0 for the blobs
    factor_h = pres(human, True) / pres(human, False)
    factor_b = pres(blobs, True) / np.maximum(pres(blobs, False), 1e-300)
    assert np.median(factor_h) > 0.95 and np.median(factor_b) < 0.05
    assert np.all(pres(blobs, True) <= pres(blobs, False) + 1e-15)
    est = m.predict(kp.transform(blobs[:3]), top_k=2, residual=kp.reconstruction_error(blobs[:3]))
    np.testing.assert_allclose([e.presence for e in est], pres(blobs[:3], True))
    with pytest.raises(ShapeError, match="residual"):
        m.presence(kp.transform(human[:4]), residual=np.ones(3))


def test_stored_config_of_another_version_rejected(fitted) -> None:
    arrays = fitted[0].to_arrays("m.")
    arrays["m.config"] = np.asarray('{"n_clusters": 12, "experts": "kernel"}')
    with pytest.raises(ModelError, match="mixture state: stored config does not fit"):
        MixtureOfRegressors.from_arrays(arrays, "m.")
    arrays["m.config"] = np.asarray('{"n_clusters": 0}')
    with pytest.raises(ModelError, match="n_clusters"):
        MixtureOfRegressors.from_arrays(arrays, "m.")
