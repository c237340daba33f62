"""Other frame rates: the dynamics at the stream's rate, a 60 fps walk tracked."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from mocapcam.dynamics import Dynamics, ResampleWarning
from mocapcam.errors import ModelError
from mocapcam.tracker import CondensationTracker, TrackerConfig


@pytest.fixture(scope="module")
def ar1() -> Dynamics:
    """An AR(1) fitted on a smooth 6-D process at 30 fps (slow oscillations + noise)."""
    rng = np.random.default_rng(3)
    t = np.arange(3000)[:, None] / 30.0
    k = np.arange(6)
    x = np.sin(2 * np.pi * (0.4 + 0.1 * k) * t + k) + rng.normal(0, 0.05, (3000, 6))
    return Dynamics.fit([x], order=1, fps=30.0)


def test_power_resampling_is_the_same_process_at_60_fps(ar1: Dynamics) -> None:
    """Two 60 fps steps are one learned step: A_60^2 = A, the same process mean, and
    Q_60 + A_60 Q_60 A_60^T = Q (up to the low-rank-plus-diagonal fit of Q_60, with
    exact marginal variances)."""
    d = ar1.at_fps(60.0, method="power")
    a, a2 = ar1.coefs_[0], d.coefs_[0]
    assert d.fps == 60.0 and d.order == 1
    assert np.allclose(a2 @ a2, a, atol=1e-10)
    x = ar1.pose_mean_[None] + np.linspace(-1, 1, 6)[None]
    two = d.mean(d.mean(x[:, None])[:, None])
    assert np.allclose(two, ar1.mean(x[:, None]), atol=1e-10)
    q, q2 = ar1.noise_cov, d.noise_cov
    composed = q2 + a2 @ q2 @ a2.T
    assert np.allclose(np.diag(composed), np.diag(q), rtol=0.05)
    # the noise per 60 fps step: about half the learned step's variance (a smooth process)
    assert 0.4 < np.mean(d.noise_var / ar1.noise_var) < 0.6
    # the default (a simulated, interpolated trajectory refitted) has less noise
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResampleWarning)  # not warned about above 30 fps
        sim = ar1.at_fps(60.0)
    assert np.mean(sim.noise_var) < 0.8 * np.mean(d.noise_var)


def test_at_60_fps_the_power_resampling_matches_dynamics_fitted_on_60_fps_data() -> None:
    """A damped random walk (0.5 s time constant) recorded at 600 Hz, sampled at 30 and
    at 60 fps: the 30 fps fit resampled to 60 fps has the 60 fps fit's coefficients and
    noise; the simulated-and-interpolated path's noise is far too small (smoothed)."""
    from test_dynamics import _ar1_walk

    rng = np.random.default_rng(0)
    d30 = Dynamics.fit([_ar1_walk(30.0, 600.0, rng)], order=1, fps=30.0)
    d60 = Dynamics.fit([_ar1_walk(60.0, 600.0, rng)], order=1, fps=60.0)
    r = d30.at_fps(60.0, method="power")
    np.testing.assert_allclose(np.diag(r.coefs_[0]), np.diag(d60.coefs_[0]), atol=0.01)
    np.testing.assert_allclose(r.noise_var, d60.noise_var, rtol=0.1)
    sim = d30.at_fps(60.0, n_frames=30000)
    assert np.mean(sim.noise_var) < 0.7 * np.mean(d60.noise_var)


def test_power_resampling_at_25_fps_composes_five_steps_into_six(ar1: Dynamics) -> None:
    d = ar1.at_fps(25.0, method="power")
    a, a25 = ar1.coefs_[0], d.coefs_[0]
    assert np.allclose(np.linalg.matrix_power(a25, 5), np.linalg.matrix_power(a, 6), atol=1e-9)
    mu = np.linalg.solve(np.eye(6) - a, ar1.offset_)
    assert np.allclose(np.linalg.solve(np.eye(6) - a25, d.offset_), mu, atol=1e-8)
    assert d.at_fps(25.0) is d and ar1.at_fps(30.0) is ar1


def test_power_resampling_needs_an_order_1_matrix_with_a_real_power() -> None:
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.1, (800, 3)), axis=0) * 0.1
    d2 = Dynamics.fit([x], order=2, fps=30.0)
    with pytest.raises(ModelError, match="order-2"):
        d2.at_fps(60.0, method="power")
    assert d2.at_fps(60.0).fps == 60.0  # simulated
    neg = Dynamics(-0.5 * np.eye(3)[None], np.zeros(3), np.zeros((3, 0)), np.ones(3), 30.0)
    with pytest.raises(ModelError, match="exact"):
        neg.at_fps(60.0, method="power")
    assert neg.at_fps(60.0).fps == 60.0
    ar = Dynamics(0.5 * np.eye(3)[None], np.zeros(3), np.zeros((3, 0)), np.ones(3), 30.0)
    with pytest.warns(ResampleWarning, match="under a tenth"):
        ar.at_fps(2.0, method="power")


# ------------------------------------------------------------------ a 60 fps walk
def test_walk_towards_the_camera_at_60_fps_is_tracked_with_the_right_heading() -> None:
    """A Bandai walk resampled to 60 fps (slerp) approaching a level camera from 9 m to
    4 m, per frame a mixture of the truth and its depth-mirror twin (the twin likelier):
    with the model's dynamics at 60 fps the tracker (once its travel window is full), the
    fixed-lag and the smoothed outputs keep the right heading, the tracker switches on
    once."""
    from conftest import BANDAI

    from mocapcam.api import model_at_fps
    from mocapcam.containers import PoseDensity, PoseEstimate, Silhouette
    from mocapcam.model import PoseModel
    from mocapcam.motion import load_motion, resample

    model = PoseModel.load()
    space = model.pose_space
    walk = resample(load_motion(BANDAI / "dataset-1_walk_normal_001.bvh"), 60.0)
    pel = walk.joint_positions()[:, walk.skeleton.index(space.pelvis)]
    d = pel[-1] - pel[0]
    yaw = np.arctan2(d[0], d[2])
    c, s = np.cos(yaw), np.sin(yaw)
    r_cw = np.diag([1.0, -1.0, -1.0]) @ np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])
    frames = 240  # 4 s
    x = space.encode(walk, r_cw)[:frames]
    rng = np.random.default_rng(0)
    f, depth = 386.0, np.linspace(9000.0, 4000.0, frames)
    lateral = 300.0 * np.sin(np.linspace(0, 1, frames))
    with warnings.catch_warnings():
        warnings.simplefilter("error", ResampleWarning)  # 60 fps is not warned about
        dyn = model_at_fps(model, 60.0).dynamics  # as `mocapcam run` resamples them
    tracker = CondensationTracker(dyn, TrackerConfig(), seed=0, space=space)
    states, top = [], []
    for t in range(frames):
        means = np.stack([space.twin(x[t]), x[t]]) + rng.normal(0, 0.03, (2, space.dim))
        dens = PoseDensity(np.array([0.6, 0.4]), means, np.full((2, space.dim), 0.03**2))
        top.append(means[0])  # the likelier mode: the twin
        h = f * 1700.0 / depth[t] * (1 + rng.normal(0, 0.01))
        u = 320.0 + f * lateral[t] / depth[t]
        bbox = (round(u - 0.15 * h), round(300.0 - h), round(0.3 * h), round(h))
        sil = Silhouette(
            np.zeros((360, 640), np.uint8), 1.0, np.zeros((0, 2), np.float32), bbox, True
        )
        states.append(tracker.update(PoseEstimate(dens, 0.95, np.zeros(2)), sil))
    assert tracker.cfg.travel_window == 43 and tracker.switches == 1  # 0.7 s at 60 fps
    assert np.array([st.tracked for st in states])[2:].all()

    def flipped(poses: np.ndarray, start: int = 2) -> float:
        e = np.angle(np.exp(1j * (space.heading(poses) - space.heading(x))))
        return float(np.mean(np.abs(e[start:]) > np.pi / 2))

    settled = 60  # once the travel direction is known (its window is 43 frames)
    assert flipped(np.stack(top), settled) > 0.9
    assert flipped(np.stack([st.pose for st in states]), settled) <= 0.05
    assert flipped(tracker.smooth()) <= 0.05  # the smoother: from the start
    assert flipped(tracker.lagged()) <= 0.05  # the fixed-lag output too
