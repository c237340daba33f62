"""The compiled per-frame kernels (mocapcam.kernels) against the NumPy formulations they
replace, on real inputs: the shared walking clip's silhouettes through the bundled model."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import VIDEO

from mocapcam import descriptor as D
from mocapcam import kernels
from mocapcam import tracker as T
from mocapcam.config import load_config
from mocapcam.containers import PoseDensity
from mocapcam.dynamics import Dynamics
from mocapcam.errors import ShapeError
from mocapcam.kpca import bhattacharyya_kernel
from mocapcam.model import PoseModel
from mocapcam.numerics import knn
from mocapcam.pose import PoseSpace
from mocapcam.tracker import CondensationTracker

pytestmark = pytest.mark.skipif(not VIDEO.is_file(), reason="shared clip not available")


@pytest.fixture(scope="module")
def model() -> PoseModel:
    return PoseModel.load()


@pytest.fixture(scope="module")
def clip(model):
    """The pipeline's per-frame results on the first 90 frames of the shared clip (primed
    background, bundled model, tracker with joints)."""
    from mocapcam.pipeline import Pipeline
    from mocapcam.sources import open_source

    pipe = Pipeline(model, load_config(None), seed=0, joints=True)
    pipe.prime(open_source("video", str(VIDEO), max_frames=90))
    results = list(pipe.process(open_source("video", str(VIDEO), max_frames=90)))
    assert sum(r.silhouette.present for r in results) > 40
    return results


@pytest.fixture(scope="module")
def contours(clip):
    return [r.silhouette.contour for r in clip if r.silhouette.present]


# ---------------------------------------------------------------------- descriptor
def test_sample_contour_equals_np_interp(contours):
    for c in contours:
        assert np.array_equal(D.sample_contour(c, 200), D.sample_contour_numpy(c, 200))
    odd = contours[0][::7]  # another length, fewer points than samples
    assert np.array_equal(D.sample_contour(odd, 301), D.sample_contour_numpy(odd, 301))
    with pytest.raises(ShapeError, match="zero length"):
        D.sample_contour(np.ones((20, 2), np.float32), 50)


@pytest.mark.parametrize("n", [200, 201])
def test_shape_contexts_equal_numpy(contours, n):
    for c in contours[::3]:
        p = D.sample_contour(c, n)
        assert np.array_equal(D.shape_contexts(p), D.shape_contexts_numpy(p))
    with pytest.raises(ShapeError, match="zero spread"):
        D.shape_contexts(np.ones((30, 2)))


def test_vote_equals_numpy_to_float32_rounding(model, contours):
    d = model.descriptor
    worst = 0.0
    for c in contours:
        ctx = d.contexts(c)
        fast, ref = d._vote(ctx), d._vote_numpy(ctx)
        assert fast.sum() == pytest.approx(1.0, abs=1e-6)  # float32 weights
        worst = max(worst, float(np.abs(fast - ref).max()))
    assert worst < 1e-6  # float32 distances summed in another order: ~1e-8 seen
    # hard quantisation (one neighbour) is exact
    hard = D.ShapeContextDescriptor(D.DescriptorConfig(soft_neighbours=1))
    hard._set(d.centres_, d.sigma_)
    ctx = d.contexts(contours[0])
    assert np.array_equal(hard._vote(ctx), hard._vote_numpy(ctx))


def test_describe_contour_is_the_three_steps_bit_for_bit(model, contours):
    """transform_contour's one compiled call (kernels.describe_contour) equals sampling,
    contexts and votes as three calls, for float32 and float64 contours; the errors stay."""
    d = model.descriptor
    for c in contours:
        for cc in (c, np.asarray(c, np.float64)):
            assert np.array_equal(d.transform_contour(cc), d._vote(d.contexts(cc)))
    bad = np.array(contours[0], np.float32)
    bad[7, 1] = np.nan
    with pytest.raises(ShapeError, match="non-finite"):
        d.transform_contour(bad)
    with pytest.raises(ShapeError, match="zero length"):
        d.transform_contour(np.ones((40, 2), np.float32))


# ---------------------------------------------------------------------- model
@pytest.fixture(scope="module")
def descriptors(model, contours):
    return np.stack([model.descriptor.transform_contour(c) for c in contours])


def test_projected_knn_equals_numpy_to_float32_rounding(model, descriptors):
    reg = model.regressor
    index = reg._index
    S = reg._features(descriptors).astype(np.float32)
    for q in S:
        d0, i0 = index._one_numpy(q, 40)
        d1, i1 = index._one(q, 40)
        assert np.allclose(d1, d0, rtol=0, atol=1e-5)
        # rows may differ only where two distances tie to float32 rounding
        full = np.sqrt(np.maximum(index.s2 - 2.0 * (index.S @ q) + q @ q, 0.0))
        for a, b in zip(i0, i1, strict=True):
            assert a == b or abs(full[a] - full[b]) < 1e-5
        # the int16 projections' search is the float32 one's (the same candidates' distances)
        d4, i4 = kernels.projected_knn(
            q, index.mu, index.axes, index.ext_t, index.ext2, index.S, index.s2, 40
        )
        assert np.array_equal(i1, i4) and np.array_equal(d1, d4)
    assert 0 < index.ext_delta < 1e-3
    # the frame path's int8 projections (ProjectedKnn.ext8): the same neighbours
    for q in S[::3]:
        d5, i5 = kernels.projected_knn_q(
            q, index.mu, index.axes, *index.ext8, index.S, index.s2, 40
        )
        d1, i1 = index._one(q, 40)
        assert np.array_equal(i1, i5) and np.array_equal(d1, d5)
    assert index.ext_delta < index.ext8[3] < 0.05
    # the kernel against the brute-force search
    d2, _ = index.query(S[:1], 40)
    d3, _ = knn(S[:1], index.S, 40, index.s2)
    assert np.allclose(d2, d3, rtol=0, atol=1e-5)


def test_estimate_equals_numpy(model, descriptors):
    reg = model.regressor
    # a batch: the modes and the tail kernels against the NumPy formulation
    fast, ref = reg.estimate(descriptors), reg.estimate_numpy(descriptors)
    assert np.allclose(fast.means, ref.means, rtol=0, atol=1e-9)
    assert np.allclose(fast.weights, ref.weights, rtol=0, atol=1e-12)
    assert np.allclose(fast.presence, ref.presence, rtol=0, atol=1e-12)
    assert np.array_equal(fast.variances, ref.variances)
    # one row (a frame): also the kernel row, 16-bit fixed-point operands summed in float32
    # (r(z) and the presence score move by ~1e-3; the weights come from the distances)
    for z in descriptors[::4]:
        one, ref = reg.estimate(z[None]), reg.estimate_numpy(z[None])
        assert np.allclose(one.means, ref.means, rtol=0, atol=3e-3)
        assert np.allclose(one.weights, ref.weights, rtol=0, atol=1e-4)
        assert np.allclose(one.presence, ref.presence, rtol=0, atol=3e-3)


def test_one_row_estimate_is_the_batch_one_bit_for_bit(model, descriptors):
    """A frame's descriptor through kernels.refined_one (PoseModel.estimate_descriptors'
    one-row path) gives exactly what the general path (estimate_batch, estimates) gives."""
    reg = model.regressor
    for z in descriptors:
        fast = model.estimate_descriptors(z[None])[0]
        ref = model.estimate_batch(z[None]).estimates()[0]
        assert np.array_equal(fast.density.weights, ref.density.weights)
        assert np.array_equal(fast.density.means, ref.density.means)
        assert np.array_equal(fast.density.variances, ref.density.variances)
        assert fast.presence == ref.presence
    assert reg.estimate_one(descriptors[0]) is not None  # the fast path ran
    bad = descriptors[0].copy()
    bad[5] = np.inf
    assert reg.estimate_one(bad) is None
    with pytest.raises(ShapeError, match="finite non-negative"):
        model.estimate_descriptors(bad[None])
    bad[5] = -0.5
    with pytest.raises(ShapeError, match="finite non-negative"):
        model.estimate_descriptors(bad[None])


def test_fixed_point_kernel_row_against_float64(model, descriptors):
    """The one-row kernel row (kernels.refined_head_q, 16-bit fixed-point operands summed in
    float32) within 3e-3 of the float64 formulation (the per-dimension pose noise is ~0.13);
    its operands dequantise to within half a step of the float32 ones."""
    reg = model.regressor
    S = reg._features(descriptors)
    coef = np.column_stack([reg.dual_coef_, reg.presence_dual_])
    exact = bhattacharyya_kernel(S, reg.basis_, reg.cfg.degree) @ coef
    one = np.stack([np.append(*[a[0] for a in reg._head_one(z)[1:]]) for z in descriptors])
    one[:, :-1] -= reg.x_mean_
    assert 1e-6 < np.abs(one - exact).max() < 3e-3
    basis_q, bscale, coef_q, cscale = reg._head16
    assert basis_q.dtype == np.uint16 and coef_q.dtype == np.int16
    back = basis_q.astype(np.float64) * bscale.astype(np.float64)
    assert np.all(np.abs(back - reg._basis32_t) <= 0.5001 * bscale)
    assert np.all(np.abs(coef_q * cscale - reg._coef32) <= 0.5001 * cscale)
    bad = descriptors[0].copy()
    bad[3] = np.nan
    with pytest.raises(ShapeError, match="NaN or inf"):
        reg.estimate(bad[None])
    bad[3] = -1.0
    with pytest.raises(ShapeError, match="non-negative"):
        reg.estimate(bad)


# ---------------------------------------------------------------------- joints
def test_joints_equal_numpy(model, clip):
    space = model.pose_space
    poses = [r.estimate.density.means for r in clip if r.estimate is not None]
    poses += [r.track.pose[None] for r in clip if r.track is not None and r.track.tracked]
    x = np.concatenate(poses)
    assert len(x) > 100
    assert np.allclose(space.joints_camera(x), space.joints_camera_numpy(x), rtol=0, atol=1e-9)
    # degenerate 6-D rotations take the same fallbacks (zero columns, parallel columns)
    odd = x[:3].copy()
    odd[0, :6] = 0.0
    odd[1, 6:9] = odd[1, 9:12]
    odd[2, 12:18] = [1.0, 0.0, 0.0, 2.0, 0.0, 0.0]
    assert np.allclose(space.joints_camera(odd), space.joints_camera_numpy(odd), rtol=0, atol=1e-9)


# ---------------------------------------------------------------------- tracker
def test_twin_and_heading_equal_numpy(model, clip):
    space = model.pose_space
    x = np.concatenate([r.estimate.density.means for r in clip if r.estimate is not None])
    assert np.array_equal(space.twin(x), space.twin_numpy(x))
    assert np.array_equal(space.twin(x[0]), space.twin_numpy(x[0]))
    assert np.allclose(space.heading(x), space.heading_numpy(x), rtol=0, atol=1e-12)


def _observations(model, clip):
    """The tracker's observation mixtures (the model's modes and their twins) on the clip."""
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    return [tracker._observation(r.estimate.density) for r in clip if r.estimate is not None]


def test_component_log_likelihoods_equal_numpy(model, clip):
    rng = np.random.default_rng(0)
    for dens in _observations(model, clip)[::5]:
        x = dens.sample(200, rng)
        fast = T.component_log_likelihoods(dens, x)
        # the direct sum in float64 (what the kernel computes, in another order)
        v = dens.variances[None]
        direct = np.log(dens.weights) - 0.5 * np.sum(
            np.log(2 * np.pi * v) + (x[:, None] - dens.means[None]) ** 2 / v, axis=2
        )
        assert np.allclose(fast, direct, rtol=1e-12, atol=1e-9)
        # the matrix-product expansion loses ~1e-6 to cancellation (variances down to 1e-9)
        ref = T.component_log_likelihoods_numpy(dens, x)
        assert np.allclose(fast, ref, rtol=0, atol=1e-5)


def test_front_back_equals_numpy():
    rng = np.random.default_rng(3)
    branch = np.concatenate([rng.normal(0, 4, 190), [0.0, 50.0, -50.0, 1e-9, 0, 0, 0, 0, 0, 0]])
    h = rng.uniform(-np.pi, np.pi, 200)
    d_obs = rng.normal(0, 2, 200)
    for heading in (h, np.zeros(0)):
        fast = kernels.front_back(branch, heading, d_obs, 0.7, 1.3, 0.02, 1.0)
        ref = T.front_back_numpy(branch, heading, d_obs, 0.7, 1.3, 0.02, 1.0)
        for a, b in zip(fast, ref, strict=True):
            assert np.allclose(a, b, rtol=1e-13, atol=1e-13)


def test_travel_fit_equals_numpy(clip):
    g = np.stack([T.ground_position(r.silhouette, 50.0) for r in clip])
    assert np.isfinite(g[:, 0]).sum() > 40
    windows = [g[t : t + 15] for t in range(len(g) - 15)] + [g[:4], np.full((15, 2), np.nan)]
    for w in windows:
        fast, ref = T._travel_fit(w, 30.0, 0.25), T._travel_fit_numpy(w, 30.0, 0.25)
        assert fast == pytest.approx(ref, rel=1e-9, abs=1e-12)


def test_fresh_correction_equals_numpy(model, clip):
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    rng = np.random.default_rng(5)
    for dens in _observations(model, clip)[::6]:
        prior = model.dynamics.mean(dens.sample(150, rng)[:, None])
        x = dens.sample(10, rng)
        log_q = T.component_log_likelihoods(dens, x).max(axis=1)
        for counts in (None, rng.integers(1, 4, 150)):
            fast = tracker._fresh_correction(prior, x, log_q, counts)
            ref = tracker._fresh_correction_numpy(prior, x, log_q, counts)
            assert np.allclose(fast, ref, rtol=1e-10, atol=1e-9)


def test_particle_modes_equal_numpy(model, clip):
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    rng = np.random.default_rng(6)
    for dens in _observations(model, clip)[::6]:
        x = dens.sample(200, rng)
        comp = T.component_log_likelihoods(dens, x)
        w = rng.dirichlet(np.ones(200))
        w[:20] = 0.0  # particles of no weight
        fast, ref = tracker._modes(x, w, comp), tracker._modes_numpy(x, w, comp)
        assert np.allclose(fast[0], ref[0], rtol=0, atol=1e-12)
        assert np.allclose(fast[1], ref[1], rtol=0, atol=1e-14)
        assert np.array_equal(fast[2], ref[2])


def test_log_transition_equals_numpy(model, clip):
    dyn = model.dynamics
    x = np.concatenate([r.estimate.density.means for r in clip if r.estimate is not None])
    for mu, nxt, scale in ((x[:150], x[150:160], 1.0), (x[:32], x[32:96], 3.0)):
        mu = dyn.mean(mu[:, None])
        fast = dyn.log_transition_from_mean(mu, nxt, scale)
        ref = dyn.log_transition_from_mean_numpy(mu, nxt, scale)
        assert np.allclose(fast, ref, rtol=1e-12, atol=1e-7)


def test_log_expected_density_equals_numpy(model, clip):
    for dens in _observations(model, clip)[::3]:
        fast, ref = T.log_expected_density(dens), T.log_expected_density_numpy(dens)
        assert fast == pytest.approx(ref, rel=1e-12, abs=1e-9)


def test_optimal_proposal_same_draws_same_states(model, clip):
    dyn = model.dynamics
    rng = np.random.default_rng(1)
    for i, dens in enumerate(_observations(model, clip)[::5]):
        prior = dens.sample(120, rng) + rng.normal(0, 0.05, (120, dyn.dim))
        parents = np.sort(rng.integers(0, 120, 200)) if i % 2 else None
        seed = int(rng.integers(1 << 30))
        a = T.optimal_proposal(prior, dyn.noise_var, dens, np.random.default_rng(seed), parents)
        b = T.optimal_proposal_numpy(
            prior, dyn.noise_var, dens, np.random.default_rng(seed), parents
        )
        assert np.allclose(a[0], b[0], rtol=0, atol=1e-9)
        assert np.allclose(a[1], b[1], rtol=1e-10, atol=1e-8)


def test_optimal_step_equals_numpy(model, clip):
    """The fused proposal step (draws, fresh rows, component terms, log p) against the
    NumPy formulations replayed on the same draws."""
    dyn = model.dynamics
    rng = np.random.default_rng(2)
    q = np.array(dyn.noise_var)
    for i, dens in enumerate(_observations(model, clip)[::5]):
        prior = dens.sample(120, rng) + rng.normal(0, 0.05, (120, dyn.dim))
        rows = np.sort(rng.integers(0, 120, 200)) if i % 2 else np.arange(120)
        u, e = rng.random(rows.size), rng.standard_normal((rows.size, dyn.dim))
        where = rng.choice(rows.size, 10, replace=False)
        fresh = dens.sample(10, rng)
        args = (prior, q, dens.means, dens.variances, dens.weights, rows, u, e, where, fresh)
        fast, ref = kernels.optimal_step(*args), T.optimal_step_numpy(*args)
        assert np.array_equal(fast[0][where], fresh)
        assert np.allclose(fast[0], ref[0], rtol=0, atol=1e-9)
        for a, b in zip(fast[1:], ref[1:], strict=True):  # comp, lpdf, lobs
            assert np.allclose(a, b, rtol=0, atol=1e-5)  # the expansion's cancellation
        comp, lpdf = T._mixture_terms(dens, fast[0])
        assert np.array_equal(comp, fast[1]) and np.array_equal(lpdf, fast[2])
        assert np.allclose(lpdf, T.logsumexp(comp, axis=1), rtol=1e-14, atol=1e-12)


def test_fresh_draws_are_density_sample_draws(model, clip):
    """kernels.mixture_draws after the tracker's own draws = PoseDensity.sample from the
    same seed (the same random stream: the components as Generator.choice picks them)."""
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    for i, dens in enumerate(_observations(model, clip)[::4]):
        for n in (0, 1, 10, 200):
            tracker.rng = np.random.default_rng(i)
            a = tracker._fresh(dens, n)
            after_a = tracker.rng.random()
            tracker.rng = np.random.default_rng(i)
            b = tracker._fresh_numpy(dens, n)
            assert np.array_equal(a, b) and tracker.rng.random() == after_a
    one = PoseDensity(np.ones(1), dens.means[:1], dens.variances[:1])
    tracker.rng = np.random.default_rng(9)
    a = tracker._fresh(one, 5)
    tracker.rng = np.random.default_rng(9)
    assert np.array_equal(a, tracker._fresh_numpy(one, 5))


def test_resampling_kernels_equal_numpy(model, clip):
    """The systematic indices, the distinct rows, the weights and the mean likelihood of
    the compiled steps against resampling.systematic_resample and the NumPy formulations."""
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    rng = np.random.default_rng(4)
    for dens in _observations(model, clip)[::4]:
        x = dens.sample(200, rng)
        comp = T.component_log_likelihoods(dens, x)
        lobs = T.logsumexp(comp, axis=1)
        corr = np.where(rng.random(200) < 0.05, rng.normal(0, 3, 200), 0.0)
        front = rng.normal(0, 1, 200)
        for f in (front, np.zeros(0)):
            w = kernels.particle_weights(lobs, corr, f, 0.8)
            ref = T._normalise(0.8 * lobs + corr + (f if f.size else 0.0))
            assert np.allclose(w, ref, rtol=1e-12, atol=1e-300)
        assert kernels.mean_log(lobs) == pytest.approx(T._mean_log(lobs), rel=1e-13)
        for n in (200, 32, 1):
            seed = int(rng.integers(1 << 30))
            tracker.rng = np.random.default_rng(seed)
            a = tracker._systematic(w, n)
            tracker.rng = np.random.default_rng(seed)
            assert np.array_equal(a, tracker._systematic_numpy(w, n))
        states = x[:, None, :]
        idx = tracker._systematic(w, 200)
        d, par = kernels.distinct_rows(states, idx)
        assert np.array_equal(d[par], states[idx]) and len(d) == len(np.unique(idx))
    bad = w.copy()
    bad[3] = np.nan
    with pytest.raises(ShapeError, match="finite"):
        tracker._systematic(bad, 10)
    with pytest.raises(ShapeError, match="positive sum"):
        tracker._systematic(np.zeros(5), 10)


def test_turn_and_smoother_steps_equal_numpy(model, clip, monkeypatch):
    """The heading jump's turn, the smoother's candidates and its max-product step against
    their NumPy formulations, on the tracker's own records of the clip. The max-product
    step predicts with the dynamics' float32 means (`Dynamics.mean_f32`, error <= 3.4e-7
    per coordinate): with float64 means in both it equals NumPy to 1e-8; as it runs, its
    scores are within 1e-7 of NumPy's, relative, and each chosen predecessor's score is
    the best within that."""
    cfg = load_config(None).tracker
    tracker = CondensationTracker(model.dynamics, cfg, seed=0, space=model.pose_space)
    for r in clip:
        tracker.update(r.estimate, r.silhouette)
    recs = [rec for rec in tracker.history if rec.states is not None and rec.heading is not None]
    assert len(recs) > 30
    rng = np.random.default_rng(8)
    prev = None
    for rec in recs:
        st = rec.states.astype(np.float64)
        theta = float(rng.uniform(-np.pi, np.pi))
        fast, ref = tracker._turn(st, theta), tracker._turn_numpy(st, theta)
        assert np.allclose(fast, ref, rtol=0, atol=1e-12)
        assert np.allclose(model.pose_space.heading(fast[:, 0]), theta, atol=1e-9)
        conf = float(rng.uniform(0, 1))
        cand, em = tracker._candidates(rec, theta, conf)
        cand0, em0 = tracker._candidates_numpy(rec, theta, conf)
        assert np.array_equal(cand, cand0)
        assert np.allclose(em, em0, rtol=1e-14, atol=1e-12)
        if prev is not None:
            delta = rng.normal(0, 50, prev.shape[0])
            for p, c in ((prev, cand), (prev[:-1], cand)):  # twin-mirrored, plain
                b, db = tracker._max_product_numpy(p, c, delta[: len(p)], em)
                a32, da32 = tracker._max_product(p, c, delta[: len(p)], em)
                assert np.allclose(da32, db, rtol=1e-7, atol=0)
                score = delta[: len(p), None] + tracker._smooth_transition(
                    p, c, tracker.cfg.smooth_noise_scale
                )
                chosen = score[a32, np.arange(len(c))]
                assert np.all(chosen >= score.max(axis=0) - 1e-7 * np.abs(score.max(axis=0)))
                with monkeypatch.context() as m:
                    m.setattr(tracker.dynamics, "mean_f32", tracker.dynamics.mean)
                    a, da = tracker._max_product(p, c, delta[: len(p)], em)
                assert np.array_equal(a, b)
                assert np.allclose(da, db, rtol=1e-12, atol=1e-8)
        prev = cand
    # the smoothed pose of a candidate (a particle or its twin; the particle or its mode)
    import dataclasses

    for output in ("mode", "particle"):
        tracker.cfg = dataclasses.replace(cfg, smooth_output=output)
        for rec in recs[::3]:
            for j in (0, 5, 31, 32, 40, 63):
                a, b = tracker._smoothed_pose(rec, j), tracker._smoothed_pose_numpy(rec, j)
                assert np.allclose(a, b, rtol=0, atol=1e-15)


def test_front_back_and_record_equal_numpy(model, clip, monkeypatch):
    """The fused front/back step (headings, beliefs, swaps to twins in place) and the
    history subset against their NumPy formulations, on every proposal of the clip."""
    import copy

    cfg = load_config(None).tracker
    tracker = CondensationTracker(model.dynamics, cfg, seed=0, space=model.pose_space)
    fast_fb, fast_rec = tracker._front_back, tracker._record
    seen = {"frames": 0, "swaps": 0}

    def front_back(prop):
        ref = copy.deepcopy(prop)
        before = prop.states.copy()
        out = fast_fb(prop)
        expect = tracker._front_back_numpy(ref)
        assert np.allclose(out, expect, rtol=1e-13, atol=1e-12)
        assert np.allclose(prop.branch, ref.branch, rtol=1e-13, atol=1e-12)
        assert np.array_equal(prop.states, ref.states)
        assert np.array_equal(prop.comp, ref.comp) and np.array_equal(prop.lpdf, ref.lpdf)
        if ref.heading is None:
            assert prop.heading is None
        else:
            assert np.allclose(prop.heading, ref.heading, rtol=0, atol=1e-12)
        seen["frames"] += 1
        seen["swaps"] += int(np.any(prop.states != before))
        return out

    def record(prop, w, pose, ground, ahead=None):
        state = tracker.rng.bit_generator.state
        rec = fast_rec(prop, w, pose, ground, ahead)
        tracker.rng.bit_generator.state = state
        sub = T.systematic_resample(w, tracker.rng, n=cfg.history_particles)
        assert np.array_equal(rec.states, prop.states[sub].astype(np.float32))
        assert np.array_equal(rec.emission, prop.lpdf[sub].astype(np.float32))
        labels = np.argmax(prop.comp[sub], axis=1)
        if ahead is not None:  # split_legs: a component's particles per leg order
            labels = 2 * labels + ahead[sub]
        assert np.array_equal(rec.labels, labels.astype(np.int16))
        assert np.array_equal(rec.emission_twin, rec.emission)  # twin_weight 0.5
        return rec

    monkeypatch.setattr(tracker, "_front_back", front_back)
    monkeypatch.setattr(tracker, "_record", record)
    for r in clip:
        tracker.update(r.estimate, r.silhouette)
    assert seen["frames"] > 30 and seen["swaps"] > 3


def test_observation_and_means_equal_numpy(model, clip):
    """The twinned observation mixture (kernels.twin_mixture) against PoseSpace.twin and
    twin_variances; Dynamics.mean into a buffer gives the same values as without."""
    tracker = CondensationTracker(model.dynamics, space=model.pose_space)
    for r in clip:
        if r.estimate is not None:
            a = tracker._observation(r.estimate.density)
            b = tracker._observation_numpy(r.estimate.density)
            assert np.array_equal(a.weights, b.weights)
            assert np.array_equal(a.means, b.means)
            assert np.allclose(a.variances, b.variances, rtol=1e-15, atol=0)
    dyn = model.dynamics
    x = np.concatenate([r.estimate.density.means for r in clip if r.estimate is not None])
    buf = np.full((len(x) + 5, dyn.dim), np.nan)
    out = dyn.mean(x[:, None], out=buf[: len(x)])
    assert out.base is buf and np.array_equal(out, dyn.mean(x[:, None]))


def test_log_pose_prior_equals_numpy(model, clip):
    dyn = model.dynamics
    x = np.concatenate([r.estimate.density.means for r in clip if r.estimate is not None])
    fast = dyn.log_pose_prior(x)
    v = dyn.pose_var_
    direct = -0.5 * np.sum(np.log(2 * np.pi * v) + (x - dyn.pose_mean_) ** 2 / v, axis=1)
    assert np.allclose(fast, direct, rtol=1e-12, atol=1e-9)
    # the matrix-product expansion loses ~1e-7 to cancellation (small pose variances)
    assert np.allclose(fast, dyn.log_pose_prior_numpy(x), rtol=0, atol=1e-5)
    assert dyn.log_pose_prior(x[0]).shape == (1,)


def test_tracker_same_seed_same_track_as_numpy(model, clip, monkeypatch):
    """The whole tracker on the clip's estimates: the kernels and the NumPy formulations
    give the same track from the same seed."""
    cfg = load_config(None).tracker

    def run():
        tr = CondensationTracker(model.dynamics, cfg, seed=0, space=model.pose_space)
        states = [tr.update(r.estimate, r.silhouette) for r in clip]
        return np.stack([s.pose for s in states]), tr.smooth()

    fast, fast_smooth = run()
    monkeypatch.setattr(T, "optimal_proposal", T.optimal_proposal_numpy)
    monkeypatch.setattr(T, "component_log_likelihoods", T.component_log_likelihoods_numpy)
    monkeypatch.setattr(T, "log_expected_density", T.log_expected_density_numpy)
    monkeypatch.setattr(PoseSpace, "twin", PoseSpace.twin_numpy)
    monkeypatch.setattr(PoseSpace, "heading", PoseSpace.heading_numpy)
    monkeypatch.setattr(kernels, "front_back", T.front_back_numpy)
    monkeypatch.setattr(T, "_travel_fit", T._travel_fit_numpy)
    monkeypatch.setattr(CondensationTracker, "_modes", CondensationTracker._modes_numpy)
    monkeypatch.setattr(
        CondensationTracker, "_fresh_correction", CondensationTracker._fresh_correction_numpy
    )
    monkeypatch.setattr(
        Dynamics, "log_transition_from_mean", Dynamics.log_transition_from_mean_numpy
    )
    monkeypatch.setattr(Dynamics, "log_pose_prior", Dynamics.log_pose_prior_numpy)
    # the fused steps: proposal, fresh draws, weights, resampling, distinct rows
    monkeypatch.setattr(kernels, "optimal_step", T.optimal_step_numpy)

    def mixture_terms(dens, x):
        comp = T.component_log_likelihoods_numpy(dens, x)
        return comp, T.logsumexp(comp, axis=1)

    def distinct_rows(states, idx):
        rows, parents = np.unique(idx, return_inverse=True)
        return states[rows], parents

    def record_subset(states, lpdf, comp, sub):
        lab = np.argmax(comp[sub], axis=1).astype(np.int16)
        return states[sub].astype(np.float32), lpdf[sub].astype(np.float32), lab

    monkeypatch.setattr(T, "_mixture_terms", mixture_terms)
    monkeypatch.setattr(CondensationTracker, "_fresh", CondensationTracker._fresh_numpy)
    monkeypatch.setattr(CondensationTracker, "_systematic", CondensationTracker._systematic_numpy)
    monkeypatch.setattr(kernels, "mean_log", T._mean_log)
    monkeypatch.setattr(
        kernels,
        "particle_weights",
        lambda lobs, corr, f, p: T._normalise(p * lobs + corr + (f if f.size else 0.0)),
    )
    monkeypatch.setattr(kernels, "distinct_rows", distinct_rows)
    monkeypatch.setattr(CondensationTracker, "_turn", CondensationTracker._turn_numpy)
    monkeypatch.setattr(CondensationTracker, "_candidates", CondensationTracker._candidates_numpy)
    monkeypatch.setattr(CondensationTracker, "_max_product", CondensationTracker._max_product_numpy)
    monkeypatch.setattr(CondensationTracker, "_front_back", CondensationTracker._front_back_numpy)
    monkeypatch.setattr(kernels, "record_subset", record_subset)
    monkeypatch.setattr(CondensationTracker, "_observation", CondensationTracker._observation_numpy)
    monkeypatch.setattr(
        CondensationTracker, "_smoothed_pose", CondensationTracker._smoothed_pose_numpy
    )
    ref, ref_smooth = run()
    tracked = np.isfinite(ref[:, 0])
    assert tracked.sum() > 40
    assert np.array_equal(np.isfinite(fast[:, 0]), tracked)
    assert np.allclose(fast[tracked], ref[tracked], rtol=0, atol=1e-6)
    assert np.allclose(fast_smooth[tracked], ref_smooth[tracked], rtol=0, atol=1e-5)


# ---------------------------------------------------------------------- inputs
def test_read_only_inputs(model, clip, descriptors):
    """The kernels' signatures take writeable C arrays: read-only inputs (memory maps,
    frozen buffers) are copied by the wrappers, not refused."""

    def frozen(a):
        a = np.array(a)
        a.setflags(write=False)
        return a

    contour = frozen(np.asarray(clip[10].silhouette.contour, np.float64))
    assert np.array_equal(
        model.descriptor.transform_contour(contour),
        model.descriptor.transform_contour(contour.copy()),
    )
    z = frozen(descriptors[0])
    a, b = model.estimate_descriptors(z[None])[0], model.estimate_descriptors(z.copy()[None])[0]
    assert np.array_equal(a.density.means, b.density.means)
    x = frozen(np.concatenate([r.estimate.density.means for r in clip if r.estimate is not None]))
    space = model.pose_space
    assert np.array_equal(space.joints_camera(x), space.joints_camera(x.copy()))
    assert np.array_equal(space.twin(x), space.twin(x.copy()))
    assert np.array_equal(space.heading(x), space.heading(x.copy()))
    q = frozen(model.regressor._features(descriptors[:1]).astype(np.float32))
    assert np.array_equal(
        model.regressor._index.query(q, 40)[1], model.regressor._index.query(q.copy(), 40)[1]
    )


def test_arg_passes_ready_arrays_through_and_copies_the_rest():
    """kernels.arg: the same object when it already is a writeable C array of the dtype,
    else a writeable C copy of the values (read-only, a strided view, another dtype)."""
    a = np.arange(12.0).reshape(3, 4)
    assert kernels.arg(a, np.float64) is a
    frozen = a.copy()
    frozen.flags.writeable = False
    for bad in (frozen, a[:, ::2], a.astype(np.float32), a.tolist()):
        out = kernels.arg(bad, np.float64)
        assert out is not bad and out.dtype == np.float64
        assert out.flags.c_contiguous and out.flags.writeable
        np.testing.assert_array_equal(out, np.asarray(bad, np.float64))
