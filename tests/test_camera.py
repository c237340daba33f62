from __future__ import annotations

import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.bodies import load_bodies
from mocapcam.camera import Camera, CameraConfig, camera_from_view, look_at, sample_camera
from mocapcam.errors import ConfigError, ShapeError
from mocapcam.motion import load_motion
from mocapcam.render import render_silhouette


def test_look_at_axes_are_opencv() -> None:
    R = look_at(np.array([0.0, 1000.0, 5000.0]), np.array([0.0, 1000.0, 0.0]))
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[2], [0, 0, -1])  # forward: towards the target
    assert np.allclose(R[1], [0, -1, 0])  # image y down = world down
    assert np.allclose(R[0], [1, 0, 0])  # looking along -Z, world +X is image right


def test_project_known_points() -> None:
    cam = camera_from_view(0.0, 0.0, 4000.0, 50.0, 640, 480, np.array([0.0, 900.0, 0.0]))
    f = 240 / np.tan(np.radians(25))
    assert np.isclose(cam.fy, f)
    uv = cam.project(np.array([[0.0, 900.0, 0.0], [0.0, 1900.0, 0.0], [-500.0, 900.0, 0.0]]))
    assert np.allclose(uv[0], [320, 240])
    assert np.allclose(uv[1], [320, 240 - f * 1000 / 4000])  # up in the world = up in the image
    assert np.allclose(uv[2], [320 - f * 500 / 4000, 240])
    assert np.allclose(cam.centre, [0, 900, 4000])
    assert np.allclose(cam.to_camera(cam.centre), 0)


def test_camera_validation_and_round_trip() -> None:
    with pytest.raises(ShapeError, match="R_cw"):
        Camera(500, 500, 320, 240, 640, 480, np.eye(3) * 2, np.zeros(3))
    with pytest.raises(ShapeError, match="t"):
        Camera(500, 500, 320, 240, 640, 480, np.eye(3), np.zeros(2))
    cam = camera_from_view(33.0, 12.0, 4000.0, 45.0, 320, 240, np.array([100.0, 900.0, -50.0]))
    back = Camera.from_arrays(cam.to_arrays("cam_"), "cam_")
    assert (
        np.allclose(back.K, cam.K)
        and np.allclose(back.R_cw, cam.R_cw)
        and np.allclose(back.t, cam.t)
    )


@pytest.mark.parametrize(
    "key, kwargs",
    [
        ("distance_max", {"distance_min": 5000.0, "distance_max": 4000.0}),
        ("fov_min", {"fov_min": 2.0}),
        ("fov_max", {"fov_min": 50.0, "fov_max": 45.0}),
        ("margin", {"margin": 0.5}),
    ],
)
def test_camera_config_bad_values(key: str, kwargs: dict) -> None:
    with pytest.raises(ConfigError, match=key):
        CameraConfig(**kwargs)


def test_sampled_views_cover_the_ranges_and_are_seeded() -> None:
    cfg = CameraConfig()
    target = np.array([0.0, 900.0, 0.0])
    cams = [sample_camera(np.random.default_rng(s), cfg, target, 1750.0) for s in range(300)]
    az, el, d = [], [], []
    for c in cams:
        v = c.centre - target
        az.append(np.degrees(np.arctan2(v[0], v[2])) % 360)
        el.append(np.degrees(np.arcsin(v[1] / np.linalg.norm(v))))
        d.append(np.linalg.norm(v))
    assert min(az) < 20 and max(az) > 340 and np.histogram(az, bins=4, range=(0, 360))[0].min() > 40
    assert -5.01 <= min(el) and max(el) <= 25.01
    assert 3000 <= min(d) and max(d) < 6000 * 1.1**4
    fov = [np.degrees(2 * np.arctan(c.height / 2 / c.fy)) for c in cams]
    assert 40 - 1e-6 <= min(fov) and max(fov) <= 60 + 1e-6
    a = sample_camera(np.random.default_rng(7), cfg, target, 1750.0)
    b = sample_camera(np.random.default_rng(7), cfg, target, 1750.0)
    assert np.array_equal(a.R_cw, b.R_cw) and np.array_equal(a.t, b.t) and a.fy == b.fy


def test_whole_body_in_view_over_sampled_cameras() -> None:
    m = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    pos = m.joint_positions()
    bodies = load_bodies()
    rng = np.random.default_rng(0)
    cfg = CameraConfig(width=320, height=240)
    for i in range(60):
        f = int(rng.integers(len(pos)))
        body = bodies[i % len(bodies)]
        cam = sample_camera(rng, cfg, pos[f, 1], 1750.0 * body.height_scale)
        mask = render_silhouette(pos[f], m.skeleton, body, cam)
        assert mask.any()
        border = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
        assert not border.any(), f"view {i}: the body touches the image border"
        assert np.ptp(np.flatnonzero(mask.any(1))) > 0.2 * cfg.height  # and is not tiny
