from __future__ import annotations

import numpy as np
import pytest

from mocapcam.baselines import KernelRidge, KernelRidgeConfig
from mocapcam.config import build
from mocapcam.containers import PoseDensity
from mocapcam.errors import ConfigError, ModelError, NotFittedError, ShapeError
from mocapcam.kpca import KernelPCA, KPCAConfig
from mocapcam.refine import (
    RefineConfig,
    RefinedMixture,
    _ece,
    geometric_median,
    gram_geometric_median,
    neighbour_modes,
    sample_gram,
)

V = np.array([1.0, 0.5, -0.3])
GRID = np.stack(np.meshgrid(np.linspace(-1.2, 1.2, 6), np.linspace(-1.2, 1.2, 6)), -1).reshape(
    -1, 2
)
#: small and fast; a stronger ridge than the default, since the 300-function basis would
#: otherwise fit the random branch signs of the toy problems
SMALL = RefineConfig(max_basis=300, n_folds=3, max_calibration=600, n_neighbors=30, alpha=1e-2)
#: the same with the top mode at its own mean (no hedging toward the geometric median, no
#: fallback toward the regression)
MODES = RefineConfig(
    max_basis=300,
    n_folds=3,
    max_calibration=600,
    n_neighbors=30,
    alpha=1e-2,
    median_step=0.0,
    fallback="off",
)


def histograms(t: np.ndarray, rng: np.random.Generator, noise: float = 0.02) -> np.ndarray:
    """Descriptor-like histograms (n, 36) of a latent t (n, 2): soft votes into a 6x6 grid."""
    z = np.exp(-np.sum((t[:, None, :] - GRID[None]) ** 2, axis=2) / (2 * 0.35**2))
    z = z + noise * rng.random(z.shape)
    return z / z.sum(axis=1, keepdims=True)


def branch(t: np.ndarray) -> np.ndarray:
    """Positive branch x+(t) (n, 3); the negative branch is -x+."""
    return (1.5 + t[:, 0] + 0.5 * t[:, 1] ** 2)[:, None] * V[None, :]


def two_valued(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 2))
    s = rng.choice([-1.0, 1.0], n)
    return histograms(t, rng), s[:, None] * branch(t) + 0.05 * rng.standard_normal((n, 3)), t


@pytest.fixture(scope="module")
def fitted() -> tuple[RefinedMixture, np.ndarray, np.ndarray]:
    Z, X, _ = two_valued(1500, 0)
    return RefinedMixture(SMALL).fit(Z, X), Z, X


def test_two_valued_mapping_gives_both_modes_with_half_probability(fitted) -> None:
    _, Z, X = fitted
    m = RefinedMixture(MODES).fit(Z, X)
    Zq, _, tq = two_valued(300, 1)
    truth = branch(tq)
    w, means, var = m.predict_arrays(Zq)
    K = m.n_classes_
    assert w.shape == (300, K) and means.shape == (300, K, 3) and var.shape == (K, 3)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    top2 = np.argsort(-w, axis=1)[:, :2]
    H = np.take_along_axis(means, top2[:, :, None], axis=1)  # (300, 2, 3)
    d_pos = np.linalg.norm(H - truth[:, None], axis=2)
    d_neg = np.linalg.norm(H + truth[:, None], axis=2)
    # the two most probable modes are the two branches, one each ...
    assert np.mean(d_pos.min(axis=1) < 0.3) > 0.9 and np.mean(d_neg.min(axis=1) < 0.3) > 0.9
    # ... with about equal probability (truth: 0.5 each)
    p2 = np.take_along_axis(w, top2, axis=1)
    assert 0.35 < np.median(p2[:, 1] / p2.sum(axis=1)) <= 0.5
    assert np.median(p2.sum(axis=1)) > 0.8
    # a single kernel regressor averages the branches (its answer is near 0)
    kr = KernelRidge(KernelRidgeConfig(max_basis=300)).fit(Z, X)
    assert np.median(np.linalg.norm(kr.predict(Zq), axis=1)) < 0.5 * np.median(
        np.linalg.norm(truth, axis=1)
    )
    # the default hedges its top mode toward the geometric median, but it stays nearer its
    # own branch than the other one, and the second mode is still the other branch
    w, means, _ = fitted[0].predict_arrays(Zq)
    top2 = np.argsort(-w, axis=1)[:, :2]
    H = np.take_along_axis(means, top2[:, :, None], axis=1)
    own = np.minimum(
        np.linalg.norm(H[:, 0] - truth, axis=1), np.linalg.norm(H[:, 0] + truth, axis=1)
    )
    other = np.maximum(
        np.linalg.norm(H[:, 0] - truth, axis=1), np.linalg.norm(H[:, 0] + truth, axis=1)
    )
    assert np.mean(own < other) > 0.9
    d2 = np.minimum(
        np.linalg.norm(H[:, 1] - truth, axis=1), np.linalg.norm(H[:, 1] + truth, axis=1)
    )
    assert np.median(d2) < 0.3


def test_probabilities_are_calibrated_on_held_out_data(fitted) -> None:
    m, _, _ = fitted
    Zq, Xq, _ = two_valued(400, 2)
    w, means, _ = m.predict_arrays(Zq)
    best = np.argmin(np.linalg.norm(means - Xq[:, None], axis=2), axis=1)
    assert _ece(w, best) < 0.12


def test_beats_plain_mixture_where_generative_gate_is_poor() -> None:
    """Two branches whose probability changes with the input: branch + holds 90% of the
    points on the outer stripes |t0| > 0.5 and 10% in the middle. The paper's gate can only
    express this through the input-space Gaussians of its classes, and picks the likely
    branch less often than the neighbour modes, whose top probability is about 0.9."""
    from mocapcam.mixture import MixtureConfig, MixtureOfRegressors

    def problem(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng(seed)
        t = rng.uniform(-1, 1, (n, 2))
        major = np.where(np.abs(t[:, 0]) > 0.5, 1.0, -1.0)
        s = np.where(rng.random(n) < 0.9, major, -major)
        x = s[:, None] * branch(t) + 0.05 * rng.standard_normal((n, 3))
        return histograms(t, rng), x, major[:, None] * branch(t)

    Z, X, _ = problem(2000, 3)
    Zq, _, likely = problem(400, 4)
    rows = np.arange(400)
    ours = RefinedMixture(SMALL).fit(Z, X)
    w, means, _ = ours.predict_arrays(Zq)
    top = means[rows, np.argmax(w, axis=1)]
    hit_ours = np.mean(np.linalg.norm(top - likely, axis=1) < 0.5)
    kpca = KernelPCA(KPCAConfig(n_components=10, max_basis=500)).fit(Z)
    mix = MixtureOfRegressors(MixtureConfig()).fit(kpca.transform(Z), X)
    wm, mm, _ = mix.predict_arrays(kpca.transform(Zq))
    hit_mix = np.mean(np.linalg.norm(mm[rows, np.argmax(wm, axis=1)] - likely, axis=1) < 0.5)
    assert hit_ours > 0.93 and hit_ours > hit_mix + 0.04
    assert 0.75 < np.median(w.max(axis=1)) < 0.98


def test_round_trip_and_density(fitted, tmp_path) -> None:
    m, Z, _ = fitted
    arrays = m.to_arrays("refine.")
    np.savez(tmp_path / "m.npz", **arrays)
    with np.load(tmp_path / "m.npz", allow_pickle=False) as f:
        m2 = RefinedMixture.from_arrays({k: f[k] for k in f.files}, "refine.")
    q = Z[:50]
    for a, b in zip(m.predict_arrays(q), m2.predict_arrays(q)):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(m.presence(q), m2.presence(q), atol=1e-6)
    dens = m2.predict_density(q, top_k=2)
    assert len(dens) == 50 and all(isinstance(d, PoseDensity) for d in dens)
    assert all(d.weights.shape == (2,) and np.all(np.diff(d.weights) <= 0) for d in dens)
    np.testing.assert_allclose([d.weights.sum() for d in dens], 1.0)
    # missing array / inconsistent shapes are clear errors
    with pytest.raises(ModelError, match="refine.memory"):
        RefinedMixture.from_arrays(
            {k: v for k, v in arrays.items() if k != "refine.memory"}, "refine."
        )
    bad = dict(arrays)
    bad["refine.residuals"] = arrays["refine.residuals"][:, :2]
    with pytest.raises(ModelError, match="disagree"):
        RefinedMixture.from_arrays(bad, "refine.")


def test_presence_is_a_function_of_its_argument(fitted) -> None:
    """presence(Z) depends on Z only: the same as estimate(Z)'s, whatever ran before."""
    m, Z, _ = fitted
    a, b = Z[:30], Z[30:60]
    p_a = m.presence(a)
    m.estimate(b)  # another query in between must not leak into presence(a)
    np.testing.assert_array_equal(m.presence(a), p_a)
    np.testing.assert_allclose(m.estimate(a).presence, p_a, rtol=1e-12)
    with pytest.raises(TypeError):
        m.presence(a, residual=np.zeros(30))  # no ignored arguments


def test_presence_high_on_humans_low_on_other_blobs(fitted) -> None:
    m, _, _ = fitted
    Zq, _, _ = two_valued(200, 5)
    p_in = m.presence(Zq)
    rng = np.random.default_rng(6)
    junk = rng.dirichlet(np.full(Zq.shape[1], 0.3), 200)  # histograms unlike any training one
    p_out = m.presence(junk)
    assert p_in.shape == (200,) and np.all((p_in >= 0) & (p_in <= 1))
    assert np.median(p_in) > 0.9 and np.median(p_out) < 0.1


def test_errors() -> None:
    m = RefinedMixture(SMALL)
    with pytest.raises(NotFittedError):
        m.predict_arrays(np.ones((1, 36)))
    Z, X, _ = two_valued(100, 7)
    with pytest.raises(ShapeError, match="X must"):
        m.fit(Z, X[:50])
    with pytest.raises(ShapeError, match="non-negative"):
        m.fit(-Z, X)
    with pytest.raises(ConfigError, match="n_modes"):
        build(RefineConfig, {"n_modes": 0}, "refine")
    with pytest.raises(ConfigError, match="unknown key"):
        build(RefineConfig, {"neighbours": 3}, "refine")


def test_wrong_width_rejected(fitted) -> None:
    m, _, _ = fitted
    with pytest.raises(ShapeError, match=r"\(_, 36\)"):
        m.predict_arrays(np.ones((2, 35)))


def test_presence_calibrated_against_negatives() -> None:
    Z, X, _ = two_valued(800, 8)
    rng = np.random.default_rng(9)
    neg = rng.dirichlet(np.full(Z.shape[1], 0.3), 300)
    m = RefinedMixture(SMALL).fit(Z, X, Z_negative=neg)
    Zq, _, _ = two_valued(200, 10)
    assert np.mean(m.presence(Zq) > 0.5) > 0.95
    assert np.mean(m.presence(rng.dirichlet(np.full(Z.shape[1], 0.3), 200)) < 0.5) > 0.95


def test_cross_validated_correction() -> None:
    from mocapcam.refine import CORRECTION_GRID

    Z, X, _ = two_valued(600, 11)
    auto = RefinedMixture(SMALL).fit(Z, X)
    assert auto.correction_ in CORRECTION_GRID
    assert auto.correction_scores_.shape == (len(CORRECTION_GRID),)
    assert auto.correction_scores_[CORRECTION_GRID.index(auto.correction_)] == min(
        auto.correction_scores_
    )
    fixed = RefinedMixture(build(RefineConfig, {**SMALL.__dict__, "correction": 0.25})).fit(Z, X)
    assert fixed.correction_ == 0.25
    with pytest.raises(ConfigError, match="correction"):
        build(RefineConfig, {"correction": "sometimes"})


def test_presence_rejects_fragments_near_the_human_manifold() -> None:
    """Negatives that share the humans' bins (parts of their histograms, renormalised) are
    not separable by the nearest-neighbour distance alone; the kernel classifier is."""
    Z, X, _ = two_valued(1200, 12)
    rng = np.random.default_rng(13)

    def fragments(Zs: np.ndarray) -> np.ndarray:
        keep = rng.random(Zs.shape) < 0.35
        f = np.where(keep, Zs, 1e-4)
        return f / f.sum(axis=1, keepdims=True)

    m = RefinedMixture(SMALL).fit(Z, X, Z_negative=fragments(Z[:500]))
    assert m.presence_coef_[1] != 0.0  # the kernel score is used
    Zq, _, _ = two_valued(300, 14)
    assert np.mean(m.presence(Zq) > 0.5) > 0.9
    assert np.mean(m.presence(fragments(Zq)) < 0.5) > 0.9


def _direct_modes(samples, w, radius, n_modes, iters=2, legs=None):
    """neighbour_modes written in pose space (the definition), one query at a time; with
    leg orders legs (k,), a mode's samples are those of its order and the dead zone (0)."""
    k, P = samples.shape
    legs = np.zeros(k, int) if legs is None else legs
    alive = np.ones(k, bool)
    means, mass = np.zeros((n_modes, P)), np.zeros(n_modes)
    for q in range(n_modes):
        if not alive.any():
            break
        D2 = np.sum((samples[:, None] - samples[None]) ** 2, axis=2)
        G = np.exp(-0.5 * D2 / radius**2)
        dens = np.where(alive, G @ (w * alive), -1.0)
        seed = int(np.argmax(dens))
        g = G[seed] * w * alive
        order = legs[seed] or (1 if g[legs > 0].sum() >= g[legs < 0].sum() else -1)
        own = alive & ((legs == 0) | (legs == order))
        g = G[seed] * w * own
        mu = g @ samples / g.sum()
        for _ in range(iters):
            gg = np.exp(-0.5 * np.sum((samples - mu) ** 2, axis=1) / radius**2) * w * own
            mu = gg @ samples / gg.sum()
        member = (np.sum((samples - mu) ** 2, axis=1) < 4 * radius**2) & own
        member[seed] = True
        means[q], mass[q] = mu, w[member].sum()
        alive &= ~member
    return means, mass


def test_gram_space_modes_and_median_match_the_pose_space_definition() -> None:
    rng = np.random.default_rng(3)
    # two or three clusters of 40 samples in 12-D, far from the origin (as r(z) + res)
    centres = rng.normal(0, 1.0, (3, 12))
    samples = 5.0 + centres[rng.integers(0, 3, (6, 40))] + 0.2 * rng.normal(size=(6, 40, 12))
    w = rng.uniform(0.1, 1.0, (6, 40))
    means, mass, found = neighbour_modes(samples, w, 0.5, 4)
    for m in range(6):
        ref_means, ref_mass = _direct_modes(samples[m], w[m], 0.5, 4)
        np.testing.assert_allclose(mass[m], ref_mass, rtol=1e-9)
        np.testing.assert_array_equal(found[m], ref_mass > 0)  # a 4th mode may find nothing
        np.testing.assert_allclose(means[m], ref_means, atol=1e-9)
    gm = geometric_median(samples, w, means[:, 0])
    start = np.full((6, 40), 1.0 / 40)
    a = gram_geometric_median(sample_gram(samples), w, start, iters=50)
    ref = geometric_median(samples, w, samples.mean(axis=1), iters=50)
    np.testing.assert_allclose(np.einsum("mk,mkp->mp", a, samples), ref, atol=1e-8)
    assert gm.shape == (6, 12)


def noisy_neighbours(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A smooth unimodal mapping plus a large per-row offset that the descriptor does not
    show: a neighbour's offset says nothing about the query's (as the neighbour modes of a
    motion the training set does not hold)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 2))
    X = branch(t) + 0.6 * rng.standard_normal((n, 3))
    return histograms(t, rng), X, branch(t)


def test_point_answer_falls_back_to_the_regression_where_neighbours_do_not_pay() -> None:
    """Issue 10.6: where the neighbour modes lose to r(z) on held-out rows, the fitted
    fallback keeps the point answer at the regression (never worse than it, beyond noise);
    fallback "off" keeps the mode as found, which is worse here. The density (estimate, what
    the tracker weighs) is the same either way: the modes as found."""
    from dataclasses import replace

    from mocapcam.refine import FALLBACK_OFF

    Z, X, _ = noisy_neighbours(1500, 3)
    Zq, _, clean = noisy_neighbours(400, 4)
    auto = RefinedMixture(replace(SMALL, fallback="auto")).fit(Z, X)
    off = RefinedMixture(replace(SMALL, fallback="off")).fit(Z, X)
    assert RefineConfig().fallback == "off"  # the default
    assert off.fallback_.tolist() == list(FALLBACK_OFF)
    assert auto.fallback_.tolist() != list(FALLBACK_OFF)
    r = auto.regress(Zq)
    e_r = np.linalg.norm(r - clean, axis=1).mean()
    e_auto = np.linalg.norm(auto.point_estimate(Zq) - clean, axis=1).mean()
    e_off = np.linalg.norm(off.point_estimate(Zq) - clean, axis=1).mean()
    assert e_auto < e_off
    assert e_auto < 1.05 * e_r
    # "off": the point answer is the top mode; the densities are identical
    ba, bo = auto.estimate(Zq), off.estimate(Zq)
    np.testing.assert_array_equal(off.point_estimate(Zq), bo.means[:, 0])
    np.testing.assert_array_equal(ba.means, bo.means)
    np.testing.assert_array_equal(ba.weights, bo.weights)
    np.testing.assert_array_equal(ba.variances, bo.variances)
    assert np.linalg.norm(auto.point_estimate(Zq) - ba.means[:, 0], axis=1).mean() > 0.1 * e_r


def test_no_fallback_where_the_modes_pay(fitted) -> None:
    """The two-valued mapping: the (hedged) top mode is as good as the regression's average
    of the branches on held-out rows, so it stays a mode (no clear gain, no fallback)."""
    from dataclasses import replace

    from mocapcam.refine import FALLBACK_OFF

    _, Z, X = fitted
    auto = RefinedMixture(replace(SMALL, fallback="auto")).fit(Z, X)
    assert auto.fallback_.tolist() == list(FALLBACK_OFF)


def test_model_saved_before_the_fallback_loads_without_it(fitted) -> None:
    m, Z, _ = fitted
    arrays = {k: v for k, v in m.to_arrays("refine.").items() if k != "refine.fallback"}
    old = RefinedMixture.from_arrays(arrays, "refine.")
    from mocapcam.refine import FALLBACK_OFF

    assert old.fallback_.tolist() == list(FALLBACK_OFF)
    assert old.estimate(Z[:5]).means.shape == m.estimate(Z[:5]).means.shape


def _opposite_orders(M: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per query, 40 samples in 6-D: two groups of opposite leg order (stride coordinate 0
    at +1 or -1: left or right foot ahead) closer than two mode radii (2), so a mean-shift
    over both merges them; a few feet-together samples (order 0) near the middle."""
    rng = np.random.default_rng(seed)
    legs = rng.choice(np.array([-1, 1], np.int8), (M, 40), p=[0.4, 0.6])
    legs[:, :3] = 0
    samples = 0.1 * rng.normal(size=(M, 40, 6))
    samples[..., 0] += legs
    samples += 5.0
    return samples, rng.uniform(0.5, 1.0, (M, 40)), legs


def test_opposite_leg_orders_give_two_modes_with_the_full_stride() -> None:
    """Issue 10.2/10.6: neighbours of both leg orders averaged put the feet together; with
    leg orders each order is its own mode, at its full stride, with its own mass."""
    samples, w, legs = _opposite_orders(8, 20)
    mixed, mass0, _ = neighbour_modes(samples, w, 2.0, 4)
    assert np.all(np.abs(mixed[:, 0, 0] - 5.0) < 0.6)  # one mode, the strides averaged
    assert np.all(mass0[:, 0] > 0.95 * w.sum(axis=1))
    means, mass, found = neighbour_modes(samples, w, 2.0, 4, legs=legs)
    top2 = means[:, :2, 0] - 5.0  # the stride coordinate of the two heaviest modes
    assert np.all(np.abs(top2) > 0.8) and np.all(np.abs(top2) < 1.1)  # (the dead zone: 0)
    assert np.all(np.sign(top2[:, 0]) == -np.sign(top2[:, 1]))
    for m in range(8):
        order = np.sign(top2[m]).astype(int)
        for q in range(2):
            share = w[m, legs[m] == order[q]].sum()
            assert share - 1e-9 <= mass[m, q] <= share + w[m, legs[m] == 0].sum() + 1e-9
        ref_means, ref_mass = _direct_modes(samples[m], w[m], 2.0, 4, legs=legs[m])
        np.testing.assert_allclose(mass[m], ref_mass, rtol=1e-9)
        np.testing.assert_allclose(means[m][found[m]], ref_means[found[m]], atol=1e-9)


def _leg_data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A pose (n, 3) = x(t) + s 0.35 V with an order s = +-1 (feet ahead) that the
    descriptor of t does not show: the two orders are closer than two mode radii."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 2))
    s = rng.choice([-1.0, 1.0], n)
    X = branch(t) + 0.35 * s[:, None] * V + 0.03 * rng.standard_normal((n, 3))
    return histograms(t, rng), X, s * 0.35 * np.linalg.norm(V), branch(t)


def test_fitted_leg_orders_keep_the_stride_in_the_density() -> None:
    from dataclasses import replace

    Z, X, offsets, _ = _leg_data(1500, 21)
    Zq, _, _, base = _leg_data(300, 22)
    assert RefineConfig().legs == "off"  # the default (see RefineConfig)
    cfg = replace(SMALL, mode_radius=4.0, median_step=0.0, legs="split")  # the orders merge
    legs = RefinedMixture(cfg).fit(Z, X, leg_offsets=offsets)
    none = RefinedMixture(cfg).fit(Z, X)
    assert legs.has_leg_orders and not none.has_leg_orders
    u = V / np.linalg.norm(V)
    full = 0.35 * np.linalg.norm(V)
    b, b0 = legs.estimate(Zq), none.estimate(Zq)
    along = np.abs((b.means[:, :2] - base[:, None]) @ u)  # the two top modes' "stride"
    assert np.all(np.median(along, axis=0) > 0.8 * full)
    assert np.median(np.abs((b0.means[:, 0] - base) @ u)) < 0.3 * full  # averaged
    assert np.mean(b.weights[:, 1] > 0.2) > 0.8  # the other order: a mode of its own
    # the point answer moves toward all samples' median, the density's top mode toward its
    # order's; the compiled modes equal the NumPy formulation, with and without leg orders
    for m in (legs, none):
        m.cfg = replace(m.cfg, median_step=2.0)
        fast, ref = m.estimate(Zq), m.estimate_numpy(Zq)
        np.testing.assert_allclose(fast.means, ref.means, rtol=0, atol=1e-9)
        np.testing.assert_allclose(fast.weights, ref.weights, rtol=0, atol=1e-12)
        S = m._features(Zq)
        r = m._kernel_outputs(S)[0]
        d, idx = m._nearest(S, m.cfg.n_neighbors)
        point = m._modes(m.correction_ * r, m._res[idx], d, r, m._legs_at(idx))[3]
        np.testing.assert_allclose(m.point_estimate(Zq), point, rtol=0, atol=1e-9)
    assert np.abs(legs.point_estimate(Zq) - legs.estimate(Zq).means[:, 0]).max() > 0.05
    np.testing.assert_array_equal(none.point_estimate(Zq), none.estimate(Zq).means[:, 0])
    # legs = "off" on the same fit: no leg orders
    off = RefinedMixture.from_arrays(legs.to_arrays("r."), "r.")
    off.cfg = replace(off.cfg, legs="off")
    off._prepare()
    assert not off.has_leg_orders
    zeroed = RefinedMixture.from_arrays(legs.to_arrays("r."), "r.")
    zeroed.leg_offsets_ = np.zeros_like(zeroed.leg_offsets_)
    zeroed._prepare()
    np.testing.assert_array_equal(off.estimate(Zq).means, zeroed.estimate(Zq).means)
    # saved and loaded: the same answers; a model saved before leg orders has none
    back = RefinedMixture.from_arrays(legs.to_arrays("r."), "r.")
    np.testing.assert_allclose(back.estimate(Zq).means, legs.estimate(Zq).means, atol=1e-4)
    old = {k: v for k, v in legs.to_arrays("r.").items() if k != "r.leg_offsets"}
    assert not RefinedMixture.from_arrays(old, "r.").has_leg_orders
    with pytest.raises(ShapeError, match="leg_offsets"):
        RefinedMixture(cfg).fit(Z, X, leg_offsets=offsets[:-1])


def test_leg_labels_dead_zone() -> None:
    from mocapcam.refine import leg_labels

    lab = leg_labels(np.array([-300.0, -10.0, 0.0, 5.0, 200.0, 250.0]), 0.1)
    assert lab.tolist() == [-1, 0, 0, 0, 1, 1]
    assert leg_labels(np.zeros(4), 0.1).tolist() == [0, 0, 0, 0]
    with pytest.raises(ConfigError):
        RefineConfig(legs="both")


def test_leg_offsets_sign_is_the_trackers_leg_order() -> None:
    from mocapcam.model import PoseModel
    from mocapcam.refine import leg_offsets
    from mocapcam.tracker import leg_order

    model = PoseModel.load()
    reg = model.regressor
    rows = np.arange(0, len(reg.memory_), 50)  # across the training clips
    X = reg.residuals_[rows].astype(np.float64) + reg.correction_ * reg.regress_rows(
        reg.memory_[rows].astype(np.float64)
    )
    off = leg_offsets(model.pose_space, X)
    assert np.all(np.abs(off) < 1500) and np.quantile(np.abs(off), 0.5) > 30  # mm
    np.testing.assert_array_equal(off > 0, leg_order(model.pose_space, X))
    if reg.has_leg_orders:  # the bundled model's stored offsets are these poses'
        np.testing.assert_allclose(reg.leg_offsets_[rows], off, atol=1.0)


def test_training_with_split_legs_gives_the_model_its_leg_orders(small_dataset, small_config):
    """`[refine] legs = "split"`: train_from_dataset fits the memory rows' leg orders (else
    the split would find none and behave as "off")."""
    from mocapcam.train import train_from_dataset

    model = train_from_dataset(
        small_dataset, small_config.with_section("refine", legs="split"), seed=0, progress=False
    )
    reg = model.regressor
    assert reg.leg_offsets_ is not None and len(reg.leg_offsets_) == len(reg.memory_)
    assert (reg.leg_offsets_ > 0).any() and (reg.leg_offsets_ < 0).any()  # both orders
