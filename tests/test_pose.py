"""PoseSpace: body-joint choice, 6-D representation round trips, camera-frame joints, metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import BANDAI, CMU
from scipy.spatial.transform import Rotation

from mocapcam.errors import ModelError, ShapeError
from mocapcam.motion import Motion, list_motion_files, load_motion
from mocapcam.pose import (
    PoseSpace,
    geodesic_error_deg,
    joint_error_mm,
    rms_angle_error_deg,
    rotation_from_6d,
    rotation_to_6d,
)

#: world (Y up) -> OpenCV camera looking along world -Z from the front: x right, y down.
R_FRONT = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def bandai() -> tuple[PoseSpace, list[Motion]]:
    motions = [load_motion(f) for f in list_motion_files(BANDAI)[::3]]
    return PoseSpace.fit(motions), motions


@pytest.fixture(scope="module")
def cmu() -> tuple[PoseSpace, list[Motion]]:
    motions = [load_motion(f) for f in sorted(CMU.glob("49_*.amc"))]
    return PoseSpace.fit(motions), motions


def random_views(n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 3, 3) world->camera rotations: any azimuth, elevation -5..25 deg."""
    az = rng.uniform(-180, 180, n)
    el = rng.uniform(-5, 25, n)
    r_world = Rotation.from_euler("YX", np.stack([az, -el], 1), degrees=True).as_matrix()
    return R_FRONT @ np.transpose(r_world, (0, 2, 1))


def test_bandai_body_joints(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    space, _ = bandai
    assert space.pelvis == "Hips" and space.body_joints[0] == "Hips"
    for left_out in ("joint_Root", "Toes_L", "Toes_R", "Hand_L", "Hand_R", "Head"):
        assert left_out not in space.body_joints
    for kept in (
        "Spine",
        "Chest",
        "UpperArm_L",
        "LowerArm_R",
        "UpperLeg_L",
        "LowerLeg_R",
        "Foot_L",
    ):
        assert kept in space.body_joints
    assert space.dim == 6 * len(space.body_joints)
    assert len(space.euler_names) == 3 * len(space.body_joints)
    assert space.euler_names[:3] == ("Hips.Zrotation", "Hips.Xrotation", "Hips.Yrotation")
    assert "joint_Root" not in space.joint_names and space.joint_names[0] == "Hips"
    assert space.parents[0] == -1 and np.all(
        space.parents[1:] < np.arange(1, len(space.joint_names))
    )


def test_cmu_body_joints(cmu: tuple[PoseSpace, list[Motion]]) -> None:
    space, _ = cmu
    assert space.pelvis == "root"
    for left_out in ("lhand", "lfingers", "lthumb", "ltoes", "rtoes", "lhipjoint", "rhipjoint"):
        assert left_out not in space.body_joints
    for kept in ("lfemur", "ltibia", "lfoot", "lhumerus", "rradius", "lowerback", "thorax"):
        assert kept in space.body_joints
    assert "ltibia.Xrotation" in space.euler_names and "ltibia.Yrotation" not in space.euler_names
    assert len(space.joint_names) == 31


def test_min_std_drops_still_joints(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    _, motions = bandai
    assert len(PoseSpace.fit(motions, min_std_deg=25.0).body_joints) < len(
        PoseSpace.fit(motions).body_joints
    )


@pytest.mark.parametrize("which", ["bandai", "cmu"])
def test_euler_round_trip_real_frames(which: str, request: pytest.FixtureRequest) -> None:
    space, motions = request.getfixturevalue(which)
    rng = np.random.default_rng(0)
    m = motions[1]
    r_cw = random_views(m.n_frames, rng)
    x = space.encode(m, r_cw)
    e = space.euler(x)
    assert e.shape == (m.n_frames, len(space.euler_names))
    x2 = space.from_euler(e)
    # compare rotations, not raw angles (Euler is not unique)
    np.testing.assert_allclose(space.body_rotations(x2), space.body_rotations(x), atol=1e-9)
    # non-pelvis Euler output equals the file's channels as rotations
    rot = m.local_rotations()
    for k, name in enumerate(space.body_joints[1:], start=1):
        np.testing.assert_allclose(
            space.body_rotations(x)[:, k], rot[:, m.skeleton.index(name)], atol=1e-9
        )


def test_euler_round_trip_random_rotations(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    space, _ = bandai
    rng = np.random.default_rng(1)
    n, jb = 500, len(space.body_joints)
    rots = Rotation.random(n * jb, random_state=rng).as_matrix().reshape(n, jb, 3, 3)
    x = rotation_to_6d(rots).reshape(n, -1)
    x2 = space.from_euler(space.euler(x))
    np.testing.assert_allclose(space.body_rotations(x2), rots, atol=1e-8)


def test_euler_round_trip_random_angles_cmu(cmu: tuple[PoseSpace, list[Motion]]) -> None:
    """Random angles on each joint's own dofs (1, 2 or 3 of them) come back as the same rotation."""
    space, _ = cmu
    rng = np.random.default_rng(2)
    a = rng.uniform(-180, 180, (300, len(space.euler_names)))
    x = space.from_euler(a)
    np.testing.assert_allclose(
        space.body_rotations(space.from_euler(space.euler(x))), space.body_rotations(x), atol=1e-8
    )
    one_dof = [k for k, n in enumerate(space.euler_names) if n.startswith("ltibia.")]
    np.testing.assert_allclose(space.euler(x)[:, one_dof], a[:, one_dof], atol=1e-8)


def test_decode_noisy_vectors_gives_valid_rotations(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    space, motions = bandai
    rng = np.random.default_rng(4)
    x = space.encode(motions[0], R_FRONT)
    noisy = np.concatenate(
        [
            x + rng.normal(0, 0.5, x.shape),
            rng.normal(0, 3, (50, space.dim)),
            np.zeros((2, space.dim)),
        ]
    )
    local, pelvis = space.decode(noisy)
    assert local.shape == (len(noisy), space.skeleton.n_joints, 3, 3) and pelvis.shape == (
        len(noisy),
        3,
        3,
    )
    np.testing.assert_allclose(
        local @ np.swapaxes(local, -1, -2), np.broadcast_to(np.eye(3), local.shape), atol=1e-9
    )
    np.testing.assert_allclose(np.linalg.det(local), 1.0, atol=1e-9)
    # clean vectors decode to themselves
    np.testing.assert_allclose(
        space.body_rotations(x), rotation_from_6d(x.reshape(len(x), -1, 6)), atol=1e-12
    )
    assert np.all(np.isfinite(space.euler(noisy)))


def test_joints_camera_matches_world_fk_in_camera_axes(
    bandai: tuple[PoseSpace, list[Motion]],
) -> None:
    space, motions = bandai
    m = motions[0]
    rng = np.random.default_rng(5)
    r_cw = random_views(m.n_frames, rng)
    j = space.joints_camera(space.encode(m, r_cw))
    s = m.skeleton
    world = m.joint_positions()
    idx = [s.index(n) for n in space.joint_names]
    want = np.einsum("fab,fjb->fja", r_cw, world[:, idx] - world[:, [s.index("Hips")]])
    # Bandai's non-body joints (head, hands, toes) move nothing: every joint matches (to the
    # ~0.02 mm jitter of the file's per-frame bone-offset channels; the space uses their mean)
    np.testing.assert_allclose(j, want, atol=0.1)
    # seen from the front, the head is above (smaller y) and the feet below the pelvis
    walk = next(w for w in motions if "_walk_" in w.name)
    jf = space.joints_camera(space.encode(walk, R_FRONT))
    names = space.joint_names
    assert np.all(jf[:, names.index("Head"), 1] < -400) and np.all(
        jf[:, names.index("Foot_L"), 1] > 600
    )


def test_cmu_joints_camera_matches_fk_on_body(cmu: tuple[PoseSpace, list[Motion]]) -> None:
    space, motions = cmu
    m = motions[0]
    j = space.joints_camera(space.encode(m, R_FRONT))
    s = m.skeleton
    world = m.joint_positions()
    names = (
        "root",
        "lfemur",
        "ltibia",
        "lfoot",
        "rtibia",
        "lowerback",
        "thorax",
        "lhumerus",
        "rradius",
        "lwrist",
    )
    want = (world[:, [s.index(n) for n in names]] - world[:, [0]]) @ R_FRONT.T
    got = j[:, [space.joint_names.index(n) for n in names]]
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_pelvis_orientation_follows_the_camera(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    """The same pose seen from a camera turned 90 deg about the vertical: only the pelvis
    changes."""
    space, motions = bandai
    m = motions[0]
    turn = Rotation.from_euler("y", 90, degrees=True).as_matrix()
    a, b = space.encode(m, R_FRONT), space.encode(m, R_FRONT @ turn)
    np.testing.assert_allclose(a[:, 6:], b[:, 6:])
    assert np.all(geodesic_error_deg(space, a, b)[:, 0] == pytest.approx(90.0, abs=1e-6))
    assert np.all(geodesic_error_deg(space, a, b)[:, 1:] < 1e-5)


def test_persistence_round_trip(tmp_path: Path, cmu: tuple[PoseSpace, list[Motion]]) -> None:
    space, motions = cmu
    path = tmp_path / "m.npz"
    np.savez(path, **space.to_arrays("pose/"))
    with np.load(path, allow_pickle=False) as f:
        back = PoseSpace.from_arrays(f, "pose/")
    assert back.body_joints == space.body_joints and back.skeleton == space.skeleton
    x = space.encode(motions[0], R_FRONT)[:20]
    np.testing.assert_allclose(back.joints_camera(x), space.joints_camera(x))
    np.testing.assert_allclose(PoseSpace.from_json(space.to_json()).euler(x), space.euler(x))
    with pytest.raises(ModelError, match="lacks array 'other/pose_space'"):
        PoseSpace.from_arrays({}, "other/")


def test_shape_errors(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    space, _ = bandai
    with pytest.raises(ShapeError, match=rf"\(N, {space.dim}\)"):
        space.euler(np.zeros((3, 5)))
    with pytest.raises(ShapeError, match="R_cw"):
        space.encode_rotations(np.tile(np.eye(3), (4, 22, 1, 1)), np.eye(2))


def test_metrics() -> None:
    e = rms_angle_error_deg(
        np.array([[179.0, 10.0], [0.0, 0.0]]), np.array([[-179.0, 10.0], [3.0, 4.0]])
    )
    np.testing.assert_allclose(e, [np.sqrt(2.0), np.sqrt(12.5)])
    j = joint_error_mm(np.zeros((2, 4, 3)), np.tile([3.0, 4.0, 0.0], (2, 4, 1)))
    np.testing.assert_allclose(j, [5.0, 5.0])
    with pytest.raises(ShapeError):
        joint_error_mm(np.zeros((2, 4, 3)), np.zeros((2, 3, 3)))


# ---------------------------------------------------------------------- depth-mirror twin
def _twin_views(space: PoseSpace, motions: list[Motion], n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    walks = [m for m in motions if "walk" in m.name] or motions
    xs = []
    for i in range(n):
        m = walks[i % len(walks)]
        f = int(rng.integers(m.n_frames))
        xs.append(space.encode_rotations(m.local_rotations()[f : f + 1], random_views(1, rng)[0]))
    return np.concatenate(xs)


@pytest.mark.parametrize("which", ["bandai", "cmu"])
def test_twin_is_an_involution(which: str, request: pytest.FixtureRequest) -> None:
    space, motions = request.getfixturevalue(which)
    x = _twin_views(space, motions, 40, seed=3)
    t = space.twin(x)
    assert np.abs(t - x).max() > 0.5  # a different pose
    np.testing.assert_allclose(space.twin(t), x, atol=1e-9)
    np.testing.assert_allclose(space.twin(x[0]), t[0])
    # mirrored joint positions: camera z reflected, left and right swapped
    j, jt = space.joints_camera(x), space.joints_camera(t)
    names = list(space.joint_names)
    from mocapcam.pose import mirror_name

    sig = [names.index(mirror_name(nm, names)) for nm in names]
    np.testing.assert_allclose(jt[:, sig] * [1, 1, -1], j, atol=0.05 * 1000)


def test_twin_variances_follow_the_twin(bandai: tuple[PoseSpace, list[Motion]]) -> None:
    space, _ = bandai
    v = np.random.default_rng(0).uniform(0.01, 1.0, (3, space.dim))
    vt = space.twin_variances(v)
    assert vt.shape == v.shape and np.all(vt > 0)
    np.testing.assert_allclose(space.twin_variances(vt), v)  # signed permutation: involution


@pytest.mark.parametrize(
    ("which", "distance", "fov", "min_mean"),
    [("bandai", 4500.0, 50.0, 0.85), ("bandai", 10000.0, 22.0, 0.9), ("cmu", 10000.0, 22.0, 0.83)],
)
def test_twin_renders_to_nearly_the_same_silhouette(
    which: str, distance: float, fov: float, min_mean: float, request: pytest.FixtureRequest
) -> None:
    """Under the project's training camera (CameraConfig: 640x480, its mean field of view,
    50 deg, at its mean distance, 4.5 m) and a longer lens from 10 m (the person the same
    size in the image). A rigid mirror cannot undo perspective (a hand 30 cm in front of the
    pelvis ends 30 cm behind it, 13% nearer the camera at 4.5 m); thin limbs make IoU strict:
    the 4.5 m mean is about 0.86-0.87 on walks, 0.95 from 10 m (CMU subject 49, with its
    asymmetric bone lengths and wider motions: 0.86)."""
    from types import SimpleNamespace

    from mocapcam.bodies import load_bodies
    from mocapcam.camera import Camera
    from mocapcam.render import render_silhouette

    space, motions = request.getfixturevalue(which)
    x = _twin_views(space, motions, 40, seed=5)
    f = 0.5 * 480 / np.tan(np.radians(fov / 2))
    cam = Camera(f, f, 320.0, 240.0, 640, 480, np.eye(3), np.zeros(3))
    layout = SimpleNamespace(names=space.joint_names, parents=space.parents)
    body = next(b for b in load_bodies() if b.name == "hana")
    where = np.array([0.0, 0.0, distance])
    ious = []
    for a, b in zip(space.joints_camera(x), space.joints_camera(space.twin(x)), strict=True):
        ma = render_silhouette(a + where, layout, body, cam, world=False) > 0
        mb = render_silhouette(b + where, layout, body, cam, world=False) > 0
        ious.append(np.sum(ma & mb) / np.sum(ma | mb))
    assert np.mean(ious) >= min_mean and np.min(ious) >= min_mean - 0.15, np.round(ious, 3)


@pytest.mark.parametrize("which", ["bandai", "cmu"])
def test_heading_follows_the_walk_and_reflects_in_the_twin(
    which: str, request: pytest.FixtureRequest
) -> None:
    space, motions = request.getfixturevalue(which)
    x = _twin_views(space, motions, 30, seed=8)
    h, ht = space.heading(x), space.heading(space.twin(x))
    np.testing.assert_allclose(np.cos(ht), -np.cos(h), atol=0.02)  # facing the camera <->
    np.testing.assert_allclose(np.sin(ht), np.sin(h), atol=0.02)  # facing away
    if which == "cmu":
        return  # subject 49's clips are not walks
    # a walk seen from the front (camera looking along world -Z): heading agrees with the
    # travel direction of the pelvis in camera axes
    walk = next(m for m in motions if "walk_" in m.name)
    xs = space.encode(walk, R_FRONT)
    pel = walk.joint_positions()[:, walk.skeleton.index(space.pelvis)] @ R_FRONT.T
    step = pel[30:] - pel[:-30]
    moving = np.hypot(step[:, 0], step[:, 2]) > 300.0
    travel = np.arctan2(step[:, 0], step[:, 2])[moving]
    d = np.angle(np.exp(1j * (space.heading(xs[:-30][moving]) - travel)))
    assert moving.sum() > 20 and np.mean(np.abs(d) < np.radians(45)) > 0.9
