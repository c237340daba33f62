from __future__ import annotations

import numpy as np
import pytest

from mocapcam.config import build
from mocapcam.containers import PoseDensity, PoseEstimate
from mocapcam.dynamics import Dynamics
from mocapcam.errors import ConfigError, ShapeError
from mocapcam.tracker import (
    CondensationTracker,
    TrackerConfig,
    component_log_likelihoods,
    count_mode_flips,
    log_expected_density,
    mode_flip_frames,
    stack_states,
    travel_frames,
)

P = 12
FPS = 30.0
T1, GAP, T2 = 80, 20, 80
FLIP = 1.0  # pose-vector jump counted as a mode flip (truth and decoy are ~1.1 apart)


def _path(t: np.ndarray, phase: float) -> np.ndarray:
    """A smooth known path (T, P): one sinusoid per dimension, periods 1.1-2 s."""
    k = np.arange(P)
    return (0.6 + 0.03 * k) * np.sin(2 * np.pi * (0.5 + 0.05 * k) * t[:, None] / FPS + phase + k)


@pytest.fixture(scope="module")
def dynamics() -> Dynamics:
    rng = np.random.default_rng(1)
    seqs = [
        _path(rng.uniform(0, 3000) + np.arange(300), rng.uniform(0, 2 * np.pi))
        + rng.normal(0, 0.01, (300, P))
        for _ in range(6)
    ]
    return Dynamics.fit(seqs, order=2, fps=FPS)


def _scenario(seed: int, sigma: float = 0.05):
    """Truth (T, P) with NaN rows in the gap, and one PoseEstimate (or None) per frame.

    Present frames: 2 components, the truth (probability ~U(0.4, 0.9), so the per-frame top
    mode is the decoy ~1/5 of the time) and a flipped decoy -x (jittering twice as much).
    Gap: presence ~0.03 with a random density, every third frame no silhouette at all.
    After the gap the path resumes elsewhere (a jump)."""
    rng = np.random.default_rng(seed)
    a = _path(np.arange(T1), 0.3)
    b = _path(np.arange(T2) + 500, 2.0)
    truth = np.concatenate([a, np.full((GAP, P), np.nan), b])
    estimates: list[PoseEstimate | None] = []
    for t in range(T1 + GAP + T2):
        if T1 <= t < T1 + GAP:
            if (t - T1) % 3 == 0:
                estimates.append(None)
            else:
                dens = PoseDensity(np.array([1.0]), rng.normal(0, 1, (1, P)), np.full((1, P), 0.5))
                estimates.append(PoseEstimate(dens, 0.03, np.zeros(2)))
            continue
        p_true = rng.uniform(0.4, 0.9)
        means = np.stack(
            [truth[t] + rng.normal(0, sigma, P), -truth[t] + rng.normal(0, 2 * sigma, P)]
        )
        w = np.array([p_true, 1 - p_true])
        o = np.argsort(-w)
        dens = PoseDensity(w[o], means[o], np.full((2, P), (2 * sigma) ** 2))
        estimates.append(PoseEstimate(dens, rng.uniform(0.85, 0.99), np.zeros(2)))
    return truth, estimates


def _run(dyn, estimates, seed=0, **cfg):
    tracker = CondensationTracker(dyn, TrackerConfig(**cfg), seed=seed)
    states = [tracker.update(e) for e in estimates]
    return tracker, states


def _rms(x, truth):
    return np.sqrt(np.mean((x - truth) ** 2, axis=1))


@pytest.mark.parametrize("scenario_seed", [0, 2])
def test_tracks_switches_off_in_gap_and_recovers(dynamics, scenario_seed):
    truth, estimates = _scenario(scenario_seed)
    tracker, states = _run(dynamics, estimates)
    tracked = np.array([s.tracked for s in states])
    reinit = np.array([s.reinitialised for s in states])
    pose = np.stack([s.pose for s in states])
    # on from (nearly) the first frame, off throughout the gap (its first frame has no
    # silhouette: off at once), on again within 3
    off = TrackerConfig().off_frames
    assert tracked[1:T1].all()
    assert not tracked[T1 : T1 + GAP].any()
    assert tracked[T1 + GAP + 3 :].all()
    assert reinit[T1 + GAP : T1 + GAP + 3].any()
    assert np.isnan(pose[~tracked]).all() and np.isfinite(pose[tracked]).all()
    # error small a few frames after each (re)initialisation
    err = _rms(pose, truth)
    settled = np.r_[10:T1, T1 + GAP + 10 : T1 + GAP + T2]
    assert np.median(err[settled]) < 0.15
    # better than the per-frame top mode, on error and on mode flips
    top = np.stack(
        [
            e.density.means[0] if e is not None and e.presence > 0.5 else np.full(P, np.nan)
            for e in estimates
        ]
    )
    present = np.isfinite(truth[:, 0]) & tracked
    assert np.mean(err[present]) < 0.7 * np.mean(_rms(top, truth)[present])
    assert count_mode_flips(pose, FLIP) < 0.3 * count_mode_flips(top, FLIP)
    # smoothed trajectory: NaN where off, as good as the filter, few flips
    sm = tracker.smooth()
    assert sm.shape == (len(estimates), P)
    assert np.isnan(sm[~tracked]).all() and np.isfinite(sm[tracked]).all()
    assert np.mean(_rms(sm, truth)[present]) < 1.2 * np.mean(err[present]) + 0.02
    assert count_mode_flips(sm, FLIP) <= max(count_mode_flips(pose, FLIP), 2)
    # per-frame output contract
    arrays = stack_states(states, 4)
    assert arrays["modes"].shape == (len(states), 4, P) and arrays["mode_weights"].shape == (
        len(states),
        4,
    )
    np.testing.assert_array_equal(arrays["tracked"], tracked)
    np.testing.assert_allclose(arrays["mode_weights"][tracked].sum(axis=1), 1.0)
    for t, s in enumerate(states):
        if s.tracked:
            assert s.modes.shape[1] == P and 1 <= len(s.mode_weights) <= 4
            assert s.mode_weights.sum() == pytest.approx(1.0) and np.all(
                np.diff(s.mode_weights) <= 1e-12
            )
            # coasting at the start of the gap: no observation, no likelihood
            assert np.isfinite(s.log_likelihood) or T1 <= t < T1 + off
        else:
            assert s.modes.shape == (0, P) and np.isnan(s.log_likelihood)


def test_smoother_removes_flips_of_an_ambiguous_filter(dynamics):
    """Two equally likely components, only one moving coherently (the decoy jitters): the
    filter's top mode flips now and then; Viterbi over the particle history flips less."""
    flips_f = flips_s = 0
    for seed in range(6):
        rng = np.random.default_rng(seed)
        truth = _path(np.arange(100), 1.0)
        ests = []
        for t in range(100):
            p_true = 0.5 + rng.uniform(-0.1, 0.1)
            means = np.stack(
                [truth[t] + rng.normal(0, 0.03, P), -truth[t] + rng.normal(0, 0.12, P)]
            )
            w = np.array([p_true, 1 - p_true])
            o = np.argsort(-w)
            ests.append(
                PoseEstimate(PoseDensity(w[o], means[o], np.full((2, P), 0.01)), 0.95, np.zeros(2))
            )
        # the plain Condensation proposal, whose top mode flips more than the optimal one
        tracker, _ = _run(dynamics, ests, proposal="prior")
        sm, filt = tracker.smooth(), tracker.filtered()
        flips_f += count_mode_flips(filt, FLIP)
        flips_s += count_mode_flips(sm, FLIP)
        assert np.nanmean(_rms(sm, truth)) < np.nanmean(_rms(filt, truth)) + 0.03
    assert flips_f >= 4, "scenario too easy: the filter never flips"
    assert flips_s < 0.75 * flips_f, (flips_s, flips_f)


def test_same_seed_same_output_different_seed_differs(dynamics):
    _, estimates = _scenario(0)
    estimates = estimates[:40]
    t1, s1 = _run(dynamics, estimates, seed=3)
    t2, s2 = _run(dynamics, estimates, seed=3)
    t3, s3 = _run(dynamics, estimates, seed=4)
    for a, b in zip(s1, s2):
        np.testing.assert_array_equal(a.pose, b.pose)
        np.testing.assert_array_equal(a.modes, b.modes)
        assert a.log_likelihood == b.log_likelihood or (
            np.isnan(a.log_likelihood) and np.isnan(b.log_likelihood)
        )
    np.testing.assert_array_equal(t1.particles, t2.particles)
    np.testing.assert_array_equal(t1.smooth(), t2.smooth())
    assert not np.array_equal(t1.particles, t3.particles)
    assert not np.array_equal(
        np.stack([s.pose for s in s1[5:]]), np.stack([s.pose for s in s3[5:]])
    )


def test_presence_hysteresis_ignores_single_frame_glitches(dynamics):
    truth = _path(np.arange(60), 0.0)
    rng = np.random.default_rng(0)
    presence = np.full(60, 0.95)
    presence[20] = 0.2  # one-frame dropout while tracking: stays on
    presence[40:] = 0.05
    presence[50] = 0.8  # one-frame false detection while absent: stays off
    ests = [
        PoseEstimate(
            PoseDensity(
                np.ones(1), truth[t : t + 1] + rng.normal(0, 0.02, (1, P)), np.full((1, P), 0.01)
            ),
            float(presence[t]),
            np.zeros(2),
        )
        for t in range(60)
    ]
    _, states = _run(dynamics, ests)
    tracked = np.array([s.tracked for s in states])
    off = TrackerConfig().off_frames
    assert tracked[1 : 40 + off - 1].all()
    assert not tracked[40 + off :].any()


def test_lost_track_reinitialises(dynamics):
    """The observation jumps far away while presence stays high: the particles' likelihood
    collapses and the tracker re-initialises from the density within lost_frames + 1."""
    truth = np.concatenate([_path(np.arange(30), 0.0), -_path(np.arange(30) + 500, 2.5)])
    ests = [
        PoseEstimate(
            PoseDensity(np.ones(1), truth[t : t + 1], np.full((1, P), 0.01)), 0.95, np.zeros(2)
        )
        for t in range(60)
    ]
    _, states = _run(dynamics, ests, reinit_fraction=0.0, lost_frames=2)
    reinit = np.flatnonzero([s.reinitialised for s in states])
    assert 30 in reinit or 31 in reinit
    assert np.all(reinit[reinit > 1] >= 30)
    err = _rms(np.stack([s.pose for s in states]), truth)
    assert np.all(err[33:] < 0.2)


def test_history_is_bounded(dynamics):
    truth = _path(np.arange(50), 0.0)
    ests = [
        PoseEstimate(
            PoseDensity(np.ones(1), truth[t : t + 1], np.full((1, P), 0.01)), 0.95, np.zeros(2)
        )
        for t in range(50)
    ]
    tracker, _ = _run(dynamics, ests, history_frames=10, history_particles=16)
    hist = tracker.history
    assert len(hist) == 50
    stored = [h for h in hist if h.states is not None]
    assert len(stored) == 10 and all(
        h.states.shape == (16, 2, P) and h.states.dtype == np.float32 for h in stored
    )
    sm = tracker.smooth()
    np.testing.assert_array_equal(sm[:40], tracker.filtered()[:40])
    assert np.all(_rms(sm[1:], truth[1:]) < 0.3)


def test_component_log_likelihoods_and_expected_density():
    rng = np.random.default_rng(0)
    dens = PoseDensity(np.array([0.7, 0.3]), rng.normal(size=(2, 5)), rng.uniform(0.1, 0.5, (2, 5)))
    x = rng.normal(size=(7, 5))
    comp = component_log_likelihoods(dens, x)
    np.testing.assert_allclose(np.logaddexp(comp[:, 0], comp[:, 1]), dens.log_pdf(x), rtol=1e-10)
    mc = np.log(np.mean(np.exp(dens.log_pdf(dens.sample(200000, rng)))))
    assert log_expected_density(dens) == pytest.approx(mc, abs=0.02)


def test_count_mode_flips():
    x = np.zeros((6, 3))
    x[2:] = 2.0
    x[4] = np.nan
    assert count_mode_flips(x, 1.0) == 1
    np.testing.assert_array_equal(
        mode_flip_frames(x, 1.0), [False, False, True, False, False, False]
    )
    assert count_mode_flips(x, 5.0) == 0
    with pytest.raises(ShapeError):
        count_mode_flips(np.zeros(3), 1.0)


def test_rejects_wrong_dimension(dynamics):
    tracker = CondensationTracker(dynamics)
    est = PoseEstimate(
        PoseDensity(np.ones(1), np.zeros((1, P + 1)), np.ones((1, P + 1))), 0.9, np.zeros(2)
    )
    with pytest.raises(ShapeError, match=f"P={P}"):
        tracker.update(est)


@pytest.mark.parametrize(
    "mapping, match",
    [
        ({"n_particles": 1}, "n_particles"),
        ({"presence_on": 0.3, "presence_off": 0.4}, "presence_on"),
        ({"reinit_fraction": 1.0}, "reinit_fraction"),
        ({"history_particles": 1000}, "history_particles"),
        ({"pose_from": "best"}, "pose_from"),
        ({"resampler": "fancy"}, "resampler"),
        ({"nope": 1}, "unknown key"),
    ],
)
def test_config_validation(mapping, match):
    with pytest.raises(ConfigError, match=match):
        build(TrackerConfig, mapping, "tracker")


def test_optimal_proposal_over_distinct_parents_matches_expanded():
    """Computing the predictive terms once per distinct (resampled) particle and gathering
    gives the same draws and weights as computing them for every particle."""
    from mocapcam.tracker import optimal_proposal

    rng = np.random.default_rng(3)
    dens = PoseDensity(
        np.array([0.5, 0.3, 0.2]), rng.normal(size=(3, 6)), rng.uniform(0.05, 0.3, (3, 6))
    )
    distinct = rng.normal(size=(5, 6))
    parents = np.array([0, 0, 1, 2, 2, 2, 3, 4, 4])
    q = rng.uniform(0.01, 0.1, 6)
    x1, l1 = optimal_proposal(distinct, q, dens, np.random.default_rng(9), parents)
    x2, l2 = optimal_proposal(distinct[parents], q, dens, np.random.default_rng(9))
    np.testing.assert_allclose(x1, x2, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(l1, l2, rtol=1e-12)
    # the posterior mean of a single-component draw: (m / q + mu / V) / (1 / q + 1 / V)
    one = PoseDensity(np.array([1.0]), dens.means[:1], dens.variances[:1])
    xs, _ = optimal_proposal(np.repeat(distinct[:1], 4000, 0), q, one, np.random.default_rng(1))
    s = 1 / (1 / q + 1 / one.variances[0])
    np.testing.assert_allclose(
        xs.mean(0), s * (distinct[0] / q + one.means[0] / one.variances[0]), atol=0.03
    )
    np.testing.assert_allclose(xs.var(0), s, rtol=0.1)


@pytest.mark.parametrize("resampler", ["systematic", "multinomial"])
def test_particles_are_distinct_rows_gathered(dynamics, resampler):
    """After each update, particles == distinct[parents] with distinct rows of the
    resampled states (sorted resamplers and multinomial's unsorted indices)."""
    _, estimates = _scenario(4)
    tracker = CondensationTracker(
        dynamics, TrackerConfig(n_particles=120, resampler=resampler), seed=0
    )
    seen = 0
    for e in estimates[:30]:
        tracker.update(e)
        if tracker.particles is not None:
            seen += 1
            d, par = tracker._distinct, tracker._parents
            np.testing.assert_array_equal(tracker.particles, d[par])
            assert len(np.unique(d.reshape(len(d), -1), axis=0)) == len(d) <= 120
            assert np.bincount(par).min() >= 1
    assert seen > 20


# ------------------------------------------------------------------ front/back over time
def _walk_towards_camera(space, frames: int = 150, twin_share: float = 0.6, seed: int = 0):
    """A Bandai walk seen by a level camera (f = 386 px, 640x360) that the walker
    approaches from 9 m to 4 m: truth x (T, P), and per frame a PoseEstimate whose mixture
    holds the truth and its depth-mirror twin (the twin more likely: weight twin_share),
    with the silhouette box of a 1.7 m person at that place."""
    from conftest import BANDAI

    from mocapcam.containers import Silhouette
    from mocapcam.motion import load_motion

    walk = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    pel = walk.joint_positions()[:, walk.skeleton.index(space.pelvis)]
    d = pel[-1] - pel[0]
    yaw = np.arctan2(d[0], d[2])  # travel azimuth about world Y
    c, s = np.cos(yaw), np.sin(yaw)
    # world -> camera: turn the travel onto world +Z, then a camera looking along -Z
    r_cw = np.diag([1.0, -1.0, -1.0]) @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    x = space.encode(walk, r_cw)[:frames]
    rng = np.random.default_rng(seed)
    f, depth = 386.0, np.linspace(9000.0, 4000.0, frames)
    lateral = 300.0 * np.sin(np.linspace(0, 1, frames))
    estimates, silhouettes = [], []
    for t in range(frames):
        means = np.stack([x[t], space.twin(x[t])]) + rng.normal(0, 0.03, (2, space.dim))
        w = np.array([1 - twin_share, twin_share])
        o = np.argsort(-w)
        dens = PoseDensity(w[o], means[o], np.full((2, space.dim), 0.03**2))
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(2)))
        h = f * 1700.0 / depth[t] * (1 + rng.normal(0, 0.01))
        u = 320.0 + f * lateral[t] / depth[t]
        bbox = (round(u - 0.15 * h), round(300.0 - h), round(0.3 * h), round(h))
        silhouettes.append(
            Silhouette(
                np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), bbox, True
            )
        )
    return x, estimates, silhouettes


def _flipped(space, x, x_true) -> np.ndarray:
    d = np.angle(np.exp(1j * (space.heading(x) - space.heading(x_true))))
    return np.abs(d) > np.pi / 2


def test_walk_towards_the_camera_is_tracked_with_the_right_heading():
    """The silhouette cannot tell facing the camera from facing away (the twin is even the
    more likely mode); the travel direction (the box grows: the person approaches) can."""
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    x, estimates, silhouettes = _walk_towards_camera(space)
    tracker = CondensationTracker(model.dynamics, TrackerConfig(), seed=0, space=space)
    states = [tracker.update(e, s) for e, s in zip(estimates, silhouettes, strict=True)]
    tracked = np.array([s.tracked for s in states])
    assert tracked[2:].all() and tracker.switches == 1
    pose = np.stack([s.pose for s in states])
    top = np.stack([e.density.means[0] for e in estimates])
    settled = np.arange(30, len(x))  # once the travel direction is known (15-frame window)
    assert _flipped(space, top[settled], x[settled]).mean() > 0.9  # the top mode is the twin
    assert _flipped(space, pose[settled], x[settled]).mean() <= 0.05
    smooth = tracker.smooth()
    assert _flipped(space, smooth[2:], x[2:]).mean() <= 0.05  # the smoother: from the start
    # the fixed-lag smoother (the live output, 1 s late): right from the start too
    lagged = tracker.lagged()
    assert _flipped(space, lagged[2:], x[2:]).mean() <= 0.05
    f, pose = tracker.fixed_lag()
    assert f == len(x) - 1 - tracker.cfg.fixed_lag and np.allclose(pose, lagged[f])
    # without a pose space (no twins, no travel evidence) it follows the likelier twin
    plain = CondensationTracker(model.dynamics, TrackerConfig(), seed=0)
    pose0 = np.stack([plain.update(e, s).pose for e, s in zip(estimates, silhouettes, strict=True)])
    assert _flipped(space, pose0[settled], x[settled]).mean() > 0.5


def _walk_sideways(space, frames: int = 150, wrong_deg: float = 115.0, seed: int = 0):
    """A Bandai walk across the picture (travel along camera +x, 6 m away, level camera
    f = 386 px, 640x360): truth x (T, P), and per frame a PoseEstimate whose likelier
    component is the truth with the root turned by wrong_deg about the vertical (the
    regressor's sideways failure: neither facing left nor right), the other the truth;
    the first 20 frames hold the wrong one only. Root variances broad, as the model's."""
    from conftest import BANDAI

    from mocapcam.containers import Silhouette
    from mocapcam.motion import load_motion
    from mocapcam.tracker import turn_heading

    walk = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    pel = walk.joint_positions()[:, walk.skeleton.index(space.pelvis)]
    d = pel[-1] - pel[0]
    yaw = np.arctan2(d[0], d[2]) - np.pi / 2  # travel onto world +X
    c, s = np.cos(yaw), np.sin(yaw)
    r_cw = np.diag([1.0, -1.0, -1.0]) @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    x = space.encode(walk, r_cw)[:frames]
    along = (pel[:frames] - pel[0]) @ (d / np.linalg.norm(d))  # mm travelled
    rng = np.random.default_rng(seed)
    wrong = turn_heading(x, np.full(frames, np.radians(wrong_deg)))
    var = np.full(space.dim, 0.03**2)
    var[:6] = 0.05
    f, depth = 386.0, 6000.0
    estimates, silhouettes = [], []
    for t in range(frames):
        if t < 20:
            w, means = np.ones(1), wrong[t : t + 1]
        else:
            w, means = np.array([0.6, 0.4]), np.stack([wrong[t], x[t]])
        means = means + rng.normal(0, 0.03, means.shape)
        dens = PoseDensity(w, means, np.broadcast_to(var, means.shape).copy())
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(2)))
        h = f * 1700.0 / depth * (1 + rng.normal(0, 0.01))
        u = 320.0 + f * (along[t] - 3000.0) / depth
        bbox = (round(u - 0.15 * h), round(300.0 - h), round(0.3 * h), round(h))
        silhouettes.append(
            Silhouette(
                np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), bbox, True
            )
        )
    return x, estimates, silhouettes


def test_sideways_walk_turns_to_its_travel_direction():
    """Issue 10.2, sideways: the observation's likelier mode faces 115 degrees off and the
    particles never reach the right heading by the dynamics' small steps; the heading jump
    (particles turned to face the travel direction) puts it among them, and the weights
    keep it. Without the jump the tracker stays on the wrong heading (at a 15-frame travel
    window: with the default 21 the travel evidence alone already turns 4/5 of the frames)."""
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    x, estimates, silhouettes = _walk_sideways(space)
    settled = np.arange(50, len(x))  # travel window filled, then a second
    top = np.stack([e.density.means[0] for e in estimates])
    assert _flipped(space, top[settled], x[settled]).all()  # the top mode is always wrong
    out = {}
    for jump in (0.0, TrackerConfig().heading_jump):
        tracker = CondensationTracker(
            model.dynamics, TrackerConfig(heading_jump=jump, travel_window=15), seed=0, space=space
        )
        states = [tracker.update(e, s) for e, s in zip(estimates, silhouettes, strict=True)]
        assert all(s.tracked for s in states[2:]) and tracker.switches == 1
        pose = np.stack([s.pose for s in states])
        out[jump] = (pose, tracker.lagged(), tracker.smooth())
    assert _flipped(space, out[0.0][0][settled], x[settled]).mean() > 0.5
    for y in out[TrackerConfig().heading_jump]:  # tracker, fixed-lag, smoothed
        assert _flipped(space, y[settled], x[settled]).mean() <= 0.05


def test_heading_jump_keeps_the_body_upright_under_a_tilted_camera():
    """Issue 10.2, cause 1: a heading jump turns the root about the pelvis's own up axis.
    Under a camera tilted 15 degrees down, a half turn about the camera's y axis (the old
    jump) leans the walker by up to 2 x 15 degrees; turned about its own up axis its angle
    to the world's vertical stays what it was, and it faces the travel direction."""
    from conftest import BANDAI

    from mocapcam.model import PoseModel
    from mocapcam.motion import load_motion
    from mocapcam.pose import rotation_from_6d
    from mocapcam.tracker import body_up_axis

    model = PoseModel.load()
    space = model.pose_space
    walk = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    tau = np.radians(15.0)
    c, s = np.cos(tau), np.sin(tau)
    tilt = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])
    r_cw = tilt @ np.diag([1.0, -1.0, -1.0])  # world y up; the camera looks 15 deg down
    x = space.encode(walk, r_cw)[:200:5]
    vertical = r_cw @ np.array([0.0, 1.0, 0.0])
    up = body_up_axis(space)
    assert abs(up @ space._forward_axis) < 1e-9 and np.isclose(np.linalg.norm(up), 1.0)

    def lean_deg(y: np.ndarray) -> np.ndarray:  # the pelvis's up axis from the vertical
        return np.degrees(np.arccos(np.abs(rotation_from_6d(y[:, :6]) @ up @ vertical)))

    assert lean_deg(x).max() < 15.0  # the walker is upright
    states = np.repeat(x[:, None], model.dynamics.order, axis=1)
    theta = float(np.angle(np.exp(1j * (space.heading(x[:1])[0] + np.pi))))  # a half turn
    turned = {}
    for axis, cfg in (("default", TrackerConfig()), ("camera", TrackerConfig(jump_turn="camera"))):
        tracker = CondensationTracker(model.dynamics, cfg, seed=0, space=space)
        turned[axis] = tracker._turn(states, theta)[:, 0]
        np.testing.assert_allclose(
            np.angle(np.exp(1j * (space.heading(turned[axis]) - theta))), 0.0, atol=1e-9
        )
        assert np.allclose(tracker._turn_numpy(states, theta)[:, 0], turned[axis], atol=1e-12)
    np.testing.assert_allclose(lean_deg(turned["default"]), lean_deg(x), atol=1e-6)
    # the old turn: leaned by about 2 tau
    assert np.mean(lean_deg(turned["camera"]) - lean_deg(x)) > 20.0


def test_a_camera_at_head_height_reads_front_back_from_the_width(dynamics):
    """A bottom-cut walker under a camera near the head's height (fitted c = 1.14 body
    heights, a camera tilted 15 degrees down from 3.3 m): the head top's row barely moves
    with depth and the gait's bob reads as walking towards; the box widths, walking away,
    decide instead (head_row_min). Without it the head row's trend wins."""
    h = np.linspace(100.0, 200.0, 40)
    y_b = 76.0 + 1.14 * h  # whole boxes: feet row = horizon row + c h
    sums = np.array([len(h), h.sum(), y_b.sum(), (h * h).sum(), (h * y_b).sum()])
    t = np.arange(21)
    head_row = 1.6 - 0.01 * t + 0.03 * np.sin(2 * np.pi * t / 16)  # bob, no real trend
    width = 1.1 + 0.035 * t  # receding
    out = {}
    for lo in (TrackerConfig().head_row_min, 0.0):
        tracker = CondensationTracker(dynamics, TrackerConfig(head_row_min=lo), seed=0)
        tracker._horizon_sums = sums.copy()
        assert np.isclose(tracker._horizon()[1], 1.14)
        tracker._depth.extend(head_row)
        tracker._width_depth.extend(width)
        out[lo] = tracker._depth_travel()
    assert out[TrackerConfig().head_row_min][0] == 0.0  # away
    assert out[TrackerConfig().head_row_min][1] > 0.5
    assert out[0.0][0] == np.pi  # the head row's bob: towards


def test_on_off_does_not_flicker_on_presence_dips(dynamics):
    """A clean walk whose presence drops to 0.12 on a fifth of the frames (issue 10.5):
    one switch on, none off."""
    rng = np.random.default_rng(3)
    truth = _path(np.arange(200), 0.0)
    presence = np.where(rng.random(200) < 0.2, 0.12, 0.9)
    ests = [
        PoseEstimate(
            PoseDensity(
                np.ones(1), truth[t : t + 1] + rng.normal(0, 0.02, (1, P)), np.full((1, P), 0.01)
            ),
            float(presence[t]),
            np.zeros(2),
        )
        for t in range(200)
    ]
    tracker, states = _run(dynamics, ests)
    assert tracker.switches == 1 and all(s.tracked for s in states[3:])


def test_branch_belief_waits_for_late_travel_evidence():
    """No usable box for the first 60 frames (no travel direction yet): each particle keeps
    both branches in its belief, so once the evidence arrives the causal tracker is on the
    right branch within a second, whatever it showed before."""
    from mocapcam.containers import Silhouette
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    x, estimates, silhouettes = _walk_towards_camera(space)
    blind = Silhouette(
        np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), (0, 0, 10, 10), True
    )  # touches the border: no ground position
    silhouettes = [blind] * 60 + silhouettes[60:]
    tracker = CondensationTracker(model.dynamics, TrackerConfig(), seed=0, space=space)
    pose = np.stack([tracker.update(e, s).pose for e, s in zip(estimates, silhouettes)])
    late = np.arange(60 + 15 + 30, len(x))  # travel window filled, then a second
    assert _flipped(space, pose[late], x[late]).mean() <= 0.05
    assert _flipped(space, tracker.smooth()[late], x[late]).mean() <= 0.05


def _entering_at_the_side(silhouettes, shift: float = 150.0):
    """The boxes moved `shift` pixels left and cut by the left image border (a walker
    coming into the picture at the side); None while nothing is in the picture."""
    from mocapcam.containers import Silhouette

    out = []
    for s in silhouettes:
        x, y, w, h = s.bbox
        x = round(x - shift)
        if x + w <= 3:
            out.append(None)
            continue
        w, x = (w + x, 0) if x < 0 else (w, x)
        out.append(Silhouette(s.mask, s.scale, s.contour, (x, y, w, h), True))
    return out


def test_a_walker_coming_in_at_the_side_is_placed_on_the_ground_at_once():
    """Issue 10.2: the box of a person coming in at the side is cut by the border but keeps
    the person's height, so it places the person (its centre cut_width / 2 heights inside
    the inner edge): the travel direction is known while the walker comes in, and the
    heading is right once the whole body is in the picture, not travel_window / 2 frames
    and the heading jump later (cut_width = 0: cut boxes place nobody)."""
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    x, estimates, silhouettes = _walk_sideways(space, frames=170)
    # from frame 20 on: the likelier mode faces 115 degrees off, the other is right
    x, estimates = x[20:], estimates[20:]
    silhouettes = _entering_at_the_side(silhouettes[20:], shift=200.0)
    first = next(i for i, s in enumerate(silhouettes) if s is not None)
    inside = next(i for i, s in enumerate(silhouettes) if s is not None and s.bbox[0] > 1)
    assert first >= 3 and inside - first >= 10  # ten frames of cut boxes
    after = np.arange(inside, inside + 7)
    for seed in (0, 1):
        flips, confs = {}, {}
        for cut_width in (TrackerConfig().cut_width, 0.0):
            cfg = TrackerConfig(cut_width=cut_width)
            tracker = CondensationTracker(model.dynamics, cfg, seed=seed, space=space)
            pose = []
            for t, (e, s) in enumerate(zip(estimates, silhouettes, strict=True)):
                pose.append(tracker.update(e, s).pose)
                if t == inside:
                    theta, confs[cut_width] = tracker._travel_steady()
                    if confs[cut_width] > 0:  # travel along camera +x: heading +90 degrees
                        assert abs(np.degrees(theta) - 90.0) < 25.0
            flips[cut_width] = _flipped(space, np.stack(pose)[after], x[after]).mean()
        assert confs[TrackerConfig().cut_width] > 0.5 and confs[0.0] == 0.0
        assert flips[TrackerConfig().cut_width] <= 0.15 and flips[0.0] >= 0.8


def test_boxes_that_are_not_the_persons_height_place_nobody():
    """A box whose height drops by more than height_drop (the mask lost the feet) and a
    box cut at the side whose height grows (a body coming into the picture: a hand, then
    a shoulder) place nobody on the ground; steady boxes do, cut at the side too."""
    from mocapcam.containers import Silhouette
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    tracker = CondensationTracker(model.dynamics, TrackerConfig(), space=model.pose_space)

    def place(x, w, h):
        box = (x, 300 - h, w, h)
        sil = Silhouette(
            np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), box, True
        )
        return bool(np.isfinite(tracker._observe_ground(sil)).all())

    assert [place(300, 40, h) for h in (120, 121, 100, 119, 122)] == [True, True, False, True, True]
    tracker.reset()
    heights = (60, 80, 105, 118, 120, 121, 120, 122)
    assert [place(0, 20 + 5 * k, h) for k, h in enumerate(heights)] == [False] * 6 + [True] * 2
    assert place(600, 40, 120)  # x + w = 640: cut at the right border, steady height
    assert not place(0, 640, 120)  # both borders


def test_mode_output_keeps_the_stride_of_particles_with_both_leg_orders():
    """Particles of one mode holding both leg orders (60% a wide stride with one foot
    ahead, 40% half a gait cycle later, the other foot ahead): their plain mean puts the
    feet together; the split_legs mean keeps the heavier order's stride (issue 10)."""
    from conftest import BANDAI

    from mocapcam.model import PoseModel
    from mocapcam.motion import load_motion
    from mocapcam.tracker import _foot_joints, leg_order, leg_order_mean

    space = PoseModel.load().pose_space
    x = space.encode(load_motion(BANDAI / "dataset-1_walk_normal_001.bvh"), np.eye(3))
    fl, fr = _foot_joints(space)
    j = space.joints_camera(x)
    stride = np.linalg.norm(j[:, fl] - j[:, fr], axis=-1)
    order = leg_order(space, x)
    a = int(np.argmax(stride[:60]))  # a wide stride
    later = np.flatnonzero((np.arange(len(x)) > a) & (order != order[a]))
    b = int(later[np.argmax(stride[later[:40]])])  # the next wide stride, other foot ahead
    assert stride[a] > 500 and stride[b] > 500
    rng = np.random.default_rng(0)
    particles = np.concatenate([np.repeat(x[a : a + 1], 60, 0), np.repeat(x[b : b + 1], 40, 0)])
    particles += rng.normal(0, 0.01, particles.shape)
    w = rng.uniform(0.5, 1.5, len(particles))
    w /= w.sum()
    assert order[a] != order[b]
    assert (leg_order(space, particles) == np.where(np.arange(100) < 60, order[a], order[b])).all()

    def stride_of(y):
        jj = space.joints_camera(y[None])[0]
        return np.linalg.norm(jj[fl] - jj[fr])

    assert stride_of(w @ particles) < 0.6 * stride[a]  # the plain mean: feet together
    assert (
        abs(stride_of(leg_order_mean(particles, w, leg_order(space, particles))) - stride[a])
        < 0.05 * stride[a]
    )
    # in the tracker: a tight observation at the wide stride gives particles of one leg
    # order, and the split mean is the plain top mode (with split_legs on or off)
    model = PoseModel.load()
    dens = PoseDensity(np.ones(1), x[a : a + 1], np.full((1, space.dim), 0.01**2))
    for split in (False, True):
        tr = CondensationTracker(
            model.dynamics, TrackerConfig(split_legs=split), seed=0, space=space
        )
        st = tr.update(PoseEstimate(dens, 0.95, np.zeros(1)))
        assert st.tracked and np.allclose(st.pose, st.modes[0])
        assert abs(stride_of(st.pose) - stride[a]) < 0.1 * stride[a]
    # leg_switch: the causal output keeps its last leg order until the other one holds
    # more than leg_switch (0.7) of the mode's weight; a fresh start takes the heavier
    from types import SimpleNamespace

    ahead = leg_order(space, particles)
    prop = SimpleNamespace(states=particles[:, None], comp=np.zeros((100, 1)), fresh=False)
    comp0 = np.zeros(1, np.intp)
    even = np.full(100, 0.01)  # order a holds 0.6
    tilted = np.where(np.arange(100) < 60, 0.8 / 60, 0.2 / 40)  # order a holds 0.8

    def output_order(weights, last, fresh=False):
        tr._leg_side, prop.fresh = last, fresh
        pose = tr._pose(prop, weights, particles[:1], comp0, dens, ahead)
        assert tr._leg_side == leg_order(space, pose[None])[0]
        return tr._leg_side

    assert output_order(even, order[b]) == order[b]  # 0.6 < 0.7: kept
    assert output_order(even, order[a]) == order[a]
    assert output_order(tilted, order[b]) == order[a]  # 0.8 > 0.7: switched
    assert output_order(even, order[b], fresh=True) == order[a]  # fresh: the heavier
    assert output_order(even, None) == order[a]
    with pytest.raises(ConfigError):
        TrackerConfig(leg_switch=1.0)


def _walk_in_depth(space, depth, away: bool, horizon: float = 60.0, height: float = 0.9):
    """A Bandai walk straight away from (or towards) a camera tilted down (horizon row
    `horizon` of 640x360, f = 386 px; camera `height` body heights up) at depths `depth`
    (mm, T): truth x (T, P), per frame a PoseEstimate with the truth and its depth-mirror
    twin (the twin likelier, 0.6) and the box of a 1.7 m person there (feet row horizon +
    height * h), cut by the bottom border where the feet are below it."""
    from conftest import BANDAI

    from mocapcam.containers import Silhouette
    from mocapcam.motion import load_motion

    walk = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    pel = walk.joint_positions()[:, walk.skeleton.index(space.pelvis)]
    d = pel[-1] - pel[0]
    yaw = np.arctan2(d[0], d[2]) + (np.pi if away else 0.0)
    c, s = np.cos(yaw), np.sin(yaw)
    r_cw = np.diag([1.0, -1.0, -1.0]) @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    x = space.encode(walk, r_cw)[: len(depth)]
    rng = np.random.default_rng(0)
    estimates, silhouettes = [], []
    for t in range(len(depth)):
        means = np.stack([x[t], space.twin(x[t])]) + rng.normal(0, 0.03, (2, space.dim))
        dens = PoseDensity(np.array([0.6, 0.4]), means[::-1], np.full((2, space.dim), 0.03**2))
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(2)))
        h = 386.0 * 1700.0 / depth[t] * (1 + rng.normal(0, 0.01))
        top = horizon + (height - 1.0) * h
        bottom = min(horizon + height * h, 360.0)
        bbox = (round(320 - 0.15 * h), round(top), round(0.3 * h), round(bottom - top))
        silhouettes.append(
            Silhouette(
                np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), bbox, True
            )
        )
    return x, estimates, silhouettes


def _track_and_probe(tracker, estimates, silhouettes, at, probe):
    """Run the tracker over the frames: the tracked poses (T, P; NaN where off) and
    probe(tracker) just after frame `at`."""
    pose = np.full((len(estimates), tracker.dynamics.dim), np.nan)
    seen = None
    for t, (e, s) in enumerate(zip(estimates, silhouettes, strict=True)):
        st = tracker.update(e, s)
        if st.tracked:
            pose[t] = st.pose
        if t == at:
            seen = probe(tracker)
    return pose, seen


def test_a_pass_that_starts_with_the_feet_cut_off_gets_its_front_back_from_the_head_row():
    """Issue 10.2: a walker leaving from near the camera has the feet out of the picture
    (no ground position, no travel direction: front/back a coin flip, the twin likelier
    here); the head top closing in on the horizon (learnt from the whole boxes of an
    earlier pass on a camera tilted down, 1.25 body heights up: far enough from the head's
    height for the head row, head_row_min) says away, so the twin loses within the cut
    frames; without the cue (depth_cue 0) the restart keeps whichever branch it drew."""
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    _, e1, s1 = _walk_in_depth(space, np.linspace(9000.0, 4000.0, 90), False, height=1.25)
    x2, e2, s2 = _walk_in_depth(space, np.linspace(1300.0, 3500.0, 90), True, height=1.25)
    assert all(s.bbox[1] + s.bbox[3] < 358 for s in s1)  # pass 1: whole boxes
    cut = [i for i, s in enumerate(s2) if s.bbox[1] + s.bbox[3] >= 358]
    assert cut == list(range(len(cut))) and len(cut) >= 20  # pass 2 starts cut
    gap = 10  # nobody in the picture between the passes
    estimates, silhouettes = [*e1, *[None] * gap, *e2], [*s1, *[None] * gap, *s2]
    start = len(e1) + gap
    late_cut = start + np.arange(10, len(cut))  # depth trend window half full
    for seed in (0, 7):  # of seeds 0-7, the two whose restart picks the twin without the cue
        flips, cues = {}, {}
        for depth_cue in (TrackerConfig().depth_cue, 0.0):
            cfg = TrackerConfig(depth_cue=depth_cue)
            tracker = CondensationTracker(model.dynamics, cfg, seed=seed, space=space)
            pose, cues[depth_cue] = _track_and_probe(
                tracker,
                estimates,
                silhouettes,
                late_cut[-1],
                lambda tr: (*tr._front_back_travel(), tr._travel_steady()),
            )
            truth = x2[late_cut - start]
            flips[depth_cue] = _flipped(space, pose[late_cut], truth).mean()
        theta, conf, steady = cues[TrackerConfig().depth_cue]
        assert steady[1] == 0.0 and theta == 0.0 and conf > 0.3  # the depth trend: away
        assert cues[0.0][1] == 0.0
        assert flips[TrackerConfig().depth_cue] <= 0.1 and flips[0.0] >= 0.9


def test_a_first_pass_with_the_feet_cut_off_gets_its_front_back_from_the_box_width():
    """Issue 10.2: a stream whose first pass starts with the walker near the camera, feet
    out of the picture, has no whole box yet, hence no horizon and no head-row cue; the
    box width shrinking says away (width_cue), so the late cut frames are right; without
    it (width_cue 0) the restart keeps the twin it drew (seed 5: of seeds 0-7 the one
    whose restart picks the twin without a cue)."""
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    space = model.pose_space
    x, estimates, silhouettes = _walk_in_depth(space, np.linspace(1300.0, 3500.0, 90), away=True)
    cut = [i for i, s in enumerate(silhouettes) if s.bbox[1] + s.bbox[3] >= 358]
    assert cut == list(range(len(cut))) and len(cut) >= 20  # the stream starts cut
    late_cut = np.arange(10, len(cut))  # the width trend's window half full
    flips, cues = {}, {}
    for width_cue in (TrackerConfig().width_cue, 0.0):
        cfg = TrackerConfig(width_cue=width_cue)
        tracker = CondensationTracker(model.dynamics, cfg, seed=5, space=space)
        pose, (horizon, cues[width_cue]) = _track_and_probe(
            tracker,
            estimates,
            silhouettes,
            late_cut[-1],
            lambda tr: (tr._horizon(), tr._front_back_travel()),
        )
        assert horizon is None  # no whole box seen by then: no head-row cue
        flips[width_cue] = _flipped(space, pose[late_cut], x[late_cut]).mean()
    theta, conf = cues[TrackerConfig().width_cue]
    assert theta == 0.0 and conf > 0.3  # the width trend: away
    assert cues[0.0][1] == 0.0
    assert flips[TrackerConfig().width_cue] == 0.0 and flips[0.0] == 1.0


def test_bottom_cut_width_depth():
    """bottom_cut_width_depth: z = BODY_ASPECT f / w for a box cut by the bottom border
    only (no horizon needed), NaN for other boxes."""
    from mocapcam.containers import Silhouette
    from mocapcam.tracker import BODY_ASPECT, bottom_cut_width_depth

    def sil(box):
        return Silhouette(
            np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), box, True
        )

    f = 180.0 / np.tan(np.radians(25.0))
    assert np.isclose(bottom_cut_width_depth(sil((300, 40, 100, 320)), 50.0), BODY_ASPECT * f / 100)
    assert np.isclose(bottom_cut_width_depth(sil((300, 150, 50, 210)), 50.0), BODY_ASPECT * f / 50)
    assert np.isnan(bottom_cut_width_depth(sil((300, 40, 100, 200)), 50.0))  # whole box
    assert np.isnan(bottom_cut_width_depth(sil((0, 40, 100, 320)), 50.0))  # side cut
    assert np.isnan(bottom_cut_width_depth(sil((300, 0, 100, 360)), 50.0))  # top cut too
    assert np.isnan(bottom_cut_width_depth(None, 50.0))


def test_bottom_cut_depth_from_the_head_row_and_the_horizon():
    """bottom_cut_depth: z = f |1 - c| / |y - y_h| for a box cut by the bottom border only,
    NaN for other boxes and without a horizon; _horizon fits y_h and c from whole boxes."""
    from mocapcam.containers import Silhouette
    from mocapcam.model import PoseModel
    from mocapcam.tracker import bottom_cut_depth

    def sil(box):
        return Silhouette(
            np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), box, True
        )

    f = 180.0 / np.tan(np.radians(25.0))
    assert np.isclose(bottom_cut_depth(sil((300, 40, 100, 320)), 50.0, (100.0, 0.8)), f * 0.2 / 60)
    assert np.isclose(bottom_cut_depth(sil((300, 150, 60, 210)), 50.0, (100.0, 1.3)), f * 0.3 / 50)
    assert np.isnan(bottom_cut_depth(sil((300, 40, 100, 200)), 50.0, (100.0, 0.8)))  # whole box
    assert np.isnan(bottom_cut_depth(sil((0, 40, 100, 320)), 50.0, (100.0, 0.8)))  # side cut
    assert np.isnan(bottom_cut_depth(sil((300, 40, 100, 320)), 50.0, None))
    assert np.isnan(bottom_cut_depth(sil((300, 95, 100, 265)), 50.0, (100.0, 0.8)))  # at y_h
    model = PoseModel.load()
    tracker = CondensationTracker(model.dynamics, TrackerConfig(), space=model.pose_space)
    for h in np.linspace(60, 160, 40):
        tracker._observe_ground(sil((300, round(70 - 0.3 * h), 40, round(h))))
    y_h, c = tracker._horizon()
    assert abs(y_h - 70) < 1.5 and abs(c - 0.7) < 0.02


def test_the_travel_window_spans_the_same_time_at_other_frame_rates(dynamics):
    """travel_window is frames at 30 frames/s: a 60 fps stream averages its foot points over
    the same 0.7 s (not over 0.35 s, where the gait's bob swings the direction), and the
    fixed lag stays at least half the window."""
    assert travel_frames(21, 30.0) == 21
    assert travel_frames(21, 60.0) == 43  # 42 frames, made odd (centred on its frame)
    assert travel_frames(21, 25.0) == 19
    assert travel_frames(3, 5.0) == 3
    cfg = TrackerConfig(travel_window=21, fixed_lag=10)
    assert CondensationTracker(dynamics, cfg).cfg is cfg  # 30 fps: as configured
    rng = np.random.default_rng(2)
    seqs = [
        _path(np.arange(300) + 100.0 * i, 0.5 * i) + rng.normal(0, 0.01, (300, P)) for i in range(4)
    ]
    trk = CondensationTracker(Dynamics.fit(seqs, order=2, fps=60.0), cfg)
    assert trk.cfg.travel_window == 43 and trk.cfg.fixed_lag == 21
    assert trk._ground.maxlen == 43 and trk._depth.maxlen == 43
    no_lag = CondensationTracker(Dynamics.fit(seqs, order=2, fps=60.0), TrackerConfig(fixed_lag=0))
    assert no_lag.cfg.fixed_lag == 0  # 0 keeps meaning "no fixed-lag output"
