"""Front/back of a runner (issue 10.2's failure mode: the running clips were the ones over 5%
flips): a Bandai run seen by a level camera, its silhouette boxes projected from the
mocap's own joints (so the box carries the run's flight phases and bob), the per-frame
mixture holding the truth and its depth-mirror twin with the pelvis's horizontal axis hedged
as the model's modes hedge it."""

from __future__ import annotations

import numpy as np
import pytest

from mocapcam.containers import PoseDensity, PoseEstimate, Silhouette
from mocapcam.tracker import CondensationTracker, TrackerConfig

F_PX, W, H = 386.0, 640, 360  # the direction suites' camera: 50 degrees vertical, 640x360
CAMERA_Y = 1200.0  # camera height above the floor (mm)


@pytest.fixture(scope="module")
def model():
    from mocapcam.model import PoseModel

    return PoseModel.load()


def _run(space, stem: str, towards: bool, depth0: float, frames: int, seed: int = 0):
    """The Bandai run `stem` turned to travel straight towards (or away from) the
    camera from depth0 mm: truth x (T, P), per frame a PoseEstimate (truth and twin, the
    twin the likelier at 0.6; both with the pelvis's second 6-D column scaled by 0.4, as the
    model's top modes hold it at a norm of 0.3-0.5) and the silhouette box of the projected
    joints (head top 100 mm above the head joint, soles 40 mm below the lowest joint)."""
    from conftest import BANDAI

    from mocapcam.motion import load_motion

    run = load_motion(BANDAI / f"{stem}.bvh")
    pos = run.joint_positions()  # (T, J, 3) world mm, Y up
    pel = pos[:, run.skeleton.index(space.pelvis)]
    d = pel[frames - 1] - pel[0]
    yaw = np.arctan2(d[0], d[2])  # travel azimuth about world Y
    c, s = np.cos(yaw), np.sin(yaw)
    ry = np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]])  # travel onto world +Z
    # world -> camera: x right, y down; +Z travel goes to -z (towards) or +z (away)
    r_cw = np.diag([1.0, -1.0, -1.0 if towards else 1.0]) @ ry
    if not towards:
        r_cw = np.diag([-1.0, 1.0, 1.0]) @ r_cw  # keep it a rotation (det +1)
    x = space.encode(run, r_cw)[:frames]
    origin = np.array([pel[0, 0], 0.0, pel[0, 2]])
    cam = (pos[:frames] - origin) @ r_cw.T + np.array([0.0, CAMERA_Y, depth0])
    head = run.skeleton.index("Head")
    rng = np.random.default_rng(seed)
    estimates, silhouettes = [], []
    for t in range(frames):
        means = np.stack([x[t], space.twin(x[t])]) + rng.normal(0, 0.03, (2, space.dim))
        means[:, 3:6] *= 0.4  # the hedged horizontal axis of the pelvis
        dens = PoseDensity(np.array([0.6, 0.4]), means[::-1], np.full((2, space.dim), 0.03**2))
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(2)))
        u = W / 2 + F_PX * cam[t, :, 0] / cam[t, :, 2]
        top = H / 2 + F_PX * (cam[t, head, 1] - 100.0) / cam[t, head, 2]
        bottom = np.max(H / 2 + F_PX * (cam[t, :, 1] + 40.0) / cam[t, :, 2])
        x0, x1 = int(np.floor(u.min())), int(np.ceil(u.max()))
        y0, y1 = int(np.floor(top)), min(int(np.ceil(bottom)), H)
        bbox = (x0, y0, x1 - x0, y1 - y0)
        silhouettes.append(
            Silhouette(np.zeros((H, W), np.uint8), 1.0, np.zeros((0, 2), np.float32), bbox, True)
        )
    return x, estimates, silhouettes


def _flipped(space, x, x_true) -> np.ndarray:
    d = np.angle(np.exp(1j * (space.heading(x) - space.heading(x_true))))
    return np.abs(d) > np.pi / 2


def _track(model, estimates, silhouettes, seed: int = 0):
    space = model.pose_space
    tracker = CondensationTracker(model.dynamics, TrackerConfig(), seed=seed, space=space)
    states = [tracker.update(e, s) for e, s in zip(estimates, silhouettes, strict=True)]
    return tracker, np.stack([s.pose for s in states])


def test_a_run_towards_the_camera_is_tracked_with_the_right_heading(model):
    """A runner approaching from 8 m (2.6 m/s): the silhouette cannot tell facing the camera
    from facing away (the twin is the likelier mode every frame); the boxes growing with
    the run's bob in them can, within the first third of a second."""
    space = model.pose_space
    x, estimates, silhouettes = _run(space, "dataset-1_run_active_001", True, 8000.0, 60)
    top = np.stack([e.density.means[0] for e in estimates])
    assert _flipped(space, top, x).mean() > 0.9  # the top mode is the twin
    tracker, pose = _track(model, estimates, silhouettes)
    assert np.isfinite(pose[2:, 0]).all() and tracker.switches == 1
    assert _flipped(space, pose[10:], x[10:]).mean() <= 0.05
    # the fixed-lag (live) and smoothed outputs: right from the start
    assert _flipped(space, tracker.lagged()[2:], x[2:]).mean() <= 0.05
    assert _flipped(space, tracker.smooth()[2:], x[2:]).mean() <= 0.05
