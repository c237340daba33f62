from __future__ import annotations

import itertools

import cv2
import numpy as np
import pytest
from conftest import BANDAI, CMU
from test_bodies import BANDAI_NAMES, BANDAI_PARENTS

from mocapcam.bodies import BodyModel, body_layout, load_bodies
from mocapcam.camera import camera_from_view
from mocapcam.motion import load_motion
from mocapcam.render import (
    _capsule_outline,
    render_person,
    render_silhouette,
    render_silhouette_canvas,
    render_silhouettes_canvas,
)

LAYOUT = body_layout(BANDAI_NAMES, BANDAI_PARENTS)


def t_pose() -> np.ndarray:
    """A hand-made T-pose (Bandai joint names), facing +Z, left = +X, mm."""
    half = {
        "joint_Root": (0, 0, 0),
        "Hips": (0, 950, 0),
        "Spine": (0, 1080, 0),
        "Chest": (0, 1200, 0),
        "Neck": (0, 1420, 0),
        "Head": (0, 1500, 0),
        "Shoulder_L": (40, 1390, 0),
        "UpperArm_L": (180, 1390, 0),
        "LowerArm_L": (470, 1390, 0),
        "Hand_L": (720, 1390, 0),
        "UpperLeg_L": (90, 900, 0),
        "LowerLeg_L": (90, 500, 0),
        "Foot_L": (90, 90, 0),
        "Toes_L": (90, 60, 130),
    }
    out = []
    for n in BANDAI_NAMES:
        if n.endswith("_R"):
            x, y, z = half[n[:-2] + "_L"]
            out.append((-x, y, z))
        else:
            out.append(half[n])
    return np.array(out, dtype=float)


BODY = BodyModel(name="plain", head_radius=100.0, hair_volume=10.0, foot=45.0, hand=42.0)
#: Extremes of BODY on t_pose() implied by the primitives' definitions (see render.py):
TOP = 1500 + 0.8 * 100 + 0.12 * 100 + 0.95 * 100 + 10  # hair ellipsoid over the skull
BOTTOM = 60 - 0.55 * 30 - 0.55 * 45  # toe-tip sphere
SPAN = 2 * (720 + 0.5 * 250 + 0.95 * 42)  # hand-end spheres


def test_t_pose_height_and_width_follow_f_h_over_z() -> None:
    Z = 5000.0
    cam = camera_from_view(0.0, 0.0, Z, 50.0, 640, 480, np.array([0.0, 850.0, 0.0]))
    mask = render_silhouette(t_pose(), LAYOUT, BODY, cam)
    ys, xs = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    h_px, w_px = ys[-1] - ys[0] + 1, xs[-1] - xs[0] + 1
    assert h_px == pytest.approx(cam.fy * (TOP - BOTTOM) / Z, rel=0.03)
    assert w_px == pytest.approx(cam.fx * SPAN / Z, rel=0.03)
    # the head's top and the feet are where the camera puts them
    assert ys[0] == pytest.approx(cam.project(np.array([[0, TOP, 0]]))[0, 1], abs=3)
    # left-right symmetric pose seen from the front: the mask is its own mirror image
    flip = np.roll(mask[:, ::-1], 1, axis=1)  # mirror about column cx = 320
    inter, union = np.count_nonzero(mask & flip), np.count_nonzero(mask | flip)
    assert inter / union > 0.97
    # one blob
    n, _ = cv2.connectedComponents(mask)
    assert n == 2


def test_mask_area_is_resolution_independent() -> None:
    """Area scales with resolution (up to the rasteriser's boundary pixels, ~ +0.5 px per edge)."""
    cam = camera_from_view(30.0, 10.0, 4000.0, 50.0, 640, 480, np.array([0.0, 850.0, 0.0]))
    big = camera_from_view(30.0, 10.0, 4000.0, 50.0, 1920, 1440, np.array([0.0, 850.0, 0.0]))
    a = np.count_nonzero(render_silhouette(t_pose(), LAYOUT, BODY, cam))
    b = np.count_nonzero(render_silhouette(t_pose(), LAYOUT, BODY, big))
    assert a > 6000
    assert 1.0 <= a / (b / 9) < 1.07


def test_capsule_outline_area() -> None:
    c1, c2 = np.array([[50.0, 50.0]]), np.array([[150.0, 80.0]])
    r = np.array([20.0])
    poly = _capsule_outline(c1, r, c2, r, 64)[0].astype(np.float32)
    L = np.hypot(100, 30)
    assert cv2.contourArea(poly) == pytest.approx(2 * 20 * L + np.pi * 400, rel=0.01)
    # a circle inside the other gives the big circle
    poly = _capsule_outline(c1, np.array([30.0]), c1 + 5, np.array([5.0]), 64)[0].astype(np.float32)
    assert cv2.contourArea(poly) == pytest.approx(np.pi * 900, rel=0.01)


@pytest.fixture(scope="module")
def walk():
    return load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")


def test_the_characters_differ(walk) -> None:
    J = walk.joint_positions()[40]
    bodies = load_bodies()
    for az in (0.0, 90.0):
        cam = camera_from_view(az, 8.0, 3500.0, 50.0, 320, 400, J[1])
        masks = [render_silhouette(J, walk.skeleton, b, cam) > 0 for b in bodies]
        for i, j in itertools.combinations(range(len(bodies)), 2):
            iou = np.count_nonzero(masks[i] & masks[j]) / np.count_nonzero(masks[i] | masks[j])
            assert iou < 0.95, f"{bodies[i].name} and {bodies[j].name} look alike (IoU {iou:.3f})"


def test_render_person_matches_the_silhouette(walk) -> None:
    J = walk.joint_positions()[10]
    body = load_bodies()[1]
    cam = camera_from_view(60.0, 5.0, 3500.0, 50.0, 320, 240, J[1])
    img, mask = render_person(J, walk.skeleton, body, cam)
    assert np.array_equal(mask, render_silhouette(J, walk.skeleton, body, cam))
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    assert not img[mask == 0].any() and img[mask > 0].mean() > 20


def test_camera_frame_input_equals_world_input(walk) -> None:
    J = walk.joint_positions()[70]
    cam = camera_from_view(200.0, 15.0, 4500.0, 45.0, 320, 240, J[1])
    body = load_bodies()[2]
    a = render_silhouette(J, walk.skeleton, body, cam)
    b = render_silhouette(cam.to_camera(J), walk.skeleton, body, cam, world=False)
    assert np.array_equal(a, b)


def test_canvas_bbox_matches_full_frame(walk) -> None:
    J = walk.joint_positions()[100]
    body = load_bodies()[4]
    cam = camera_from_view(120.0, 20.0, 4000.0, 55.0, 640, 480, J[1])
    full = render_silhouette(J, walk.skeleton, body, cam)
    ys, xs = np.flatnonzero(full.any(1)), np.flatnonzero(full.any(0))
    canvas, bbox = render_silhouette_canvas(J, walk.skeleton, body, cam, (128, 96))
    assert bbox[0] == pytest.approx(xs[0], abs=1.5) and bbox[1] == pytest.approx(ys[0], abs=1.5)
    assert bbox[3] == pytest.approx(ys[-1] - ys[0] + 1, abs=2)
    cy, cx = np.flatnonzero(canvas.any(1)), np.flatnonzero(canvas.any(0))
    assert max((cy[-1] - cy[0] + 1) / 128, (cx[-1] - cx[0] + 1) / 96) == pytest.approx(
        0.94, abs=0.02
    )


def test_any_cmu_skeleton_can_be_dressed() -> None:
    m = load_motion(CMU / "35_01.amc")
    J = m.joint_positions()[50]
    body = load_bodies()[0]
    cam = camera_from_view(90.0, 5.0, 4000.0, 50.0, 320, 240, J[0])
    mask = render_silhouette(J, m.skeleton, body, cam)
    ys = np.flatnonzero(mask.any(1))
    height = (ys[-1] - ys[0]) * 4000.0 / cam.fy  # mm at the subject's distance
    assert 1450 < height < 2000
    assert cv2.connectedComponents(mask)[0] == 2


def test_batched_renderer_renders_every_frame(walk) -> None:
    """The batched canvas renderer (the training-set path; its speed is in `mocapcam bench`)."""
    P = walk.joint_positions()
    body = load_bodies()[0]
    cam = camera_from_view(45.0, 10.0, 4000.0, 50.0, 640, 480, P[0, 1])
    Xc = cam.to_camera(P)
    render_silhouettes_canvas(Xc[:5], walk.skeleton, body, cam, world=False)
    masks, _ = render_silhouettes_canvas(Xc, walk.skeleton, body, cam, world=False)
    assert masks.shape == (len(Xc), 128, 96) and masks.reshape(len(Xc), -1).any(1).all()


def test_body_primitive_phases(walk) -> None:
    from mocapcam.render import (
        _body_frames,
        _Capsules,
        _garment,
        _head_parts,
        _leg_radii,
        _limb_capsules,
        _posed_joints,
        _torso_rings,
        as_layout,
    )

    P0, layout = walk.joint_positions()[::40], as_layout(walk.skeleton)
    tall = BodyModel("t", height_scale=1.2)
    P = _posed_joints(P0[:3], layout, tall)
    pel = layout.pelvis
    assert np.allclose(P[:, pel], P0[:3, pel])  # scaled about the pelvis
    assert np.allclose(P - P[:, pel : pel + 1], 1.2 * (P0[:3] - P0[:3, pel : pel + 1]))
    f = _body_frames(P, layout)
    for a, b in ((f.up_low, f.lat_hip), (f.up_high, f.lat_sh), (f.lat_hip, f.fwd_low)):
        assert np.allclose(np.linalg.norm(a, axis=1), 1) and np.allclose(np.sum(a * b, 1), 0)
    caps = _Capsules()
    _limb_capsules(f, layout, BodyModel("x"), caps)
    assert len(caps.a) == 2 * 8  # per side: thigh, shin, 2 foot, clavicle, 2 arm, hand
    assert _leg_radii(BodyModel("x", trousers_loose=40.0))[2] == pytest.approx(
        _leg_radii(BodyModel("x"))[2] + 40.0
    )
    hulls, parts = _head_parts(f, BodyModel("x", hair_length=200.0), caps)
    assert len(hulls) == len(parts) == 3 and len(caps.a) == 17  # + the neck
    rings = _torso_rings(f, BodyModel("x"), 10)
    assert len(rings) == 5 and rings[0].shape == (3, 10, 3)
    assert _garment(f, layout, BodyModel("x"), rings[1], 10) is None
    skirt = _garment(f, layout, BodyModel("x", skirt_length=0.5), rings[1], 10)
    assert skirt.shape == (3, 20, 3)
