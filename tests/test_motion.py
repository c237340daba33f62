"""Motion readers (every shared BVH / ASF+AMC file), forward kinematics, resampling, errors."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from conftest import BANDAI, BANDAI_JOINTS, CMU
from scipy.spatial.transform import Rotation

from mocapcam.errors import InputError, MotionFormatError
from mocapcam.motion import (
    Motion,
    Skeleton,
    euler_to_matrix,
    forward_kinematics,
    list_motion_files,
    load_motion,
    matrix_to_euler,
    read_amc,
    read_asf,
    read_bvh,
    resample,
)

WALK = BANDAI / "dataset-1_walk_normal_001.bvh"


@pytest.fixture(scope="module")
def bandai() -> tuple[list[Motion], float]:
    t0 = time.perf_counter()
    motions = [load_motion(f) for f in list_motion_files(BANDAI)]
    return motions, time.perf_counter() - t0


@pytest.fixture(scope="module")
def cmu() -> dict[str, Motion]:
    return {f.stem: load_motion(f) for f in list_motion_files(CMU)}


def knee_flex_deg(m: Motion, hip: str, knee: str, ankle: str) -> np.ndarray:
    """180 - angle(thigh, shank) from FK positions, (F,) degrees."""
    s, p = m.skeleton, m.joint_positions()
    a, b, c = (p[:, s.index(n)] for n in (hip, knee, ankle))
    u, v = a - b, c - b
    cos = np.sum(u * v, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(v, axis=-1)
    return 180.0 - np.degrees(np.arccos(np.clip(cos, -1, 1)))


def rigid_bone_lengths(m: Motion) -> np.ndarray:
    """(F, B) lengths of bones whose child has no time-varying translation channels."""
    tr = m.translations()
    fixed = np.all(tr.std(axis=0) < 1e-6, axis=1)
    fixed[0] = False
    p = m.joint_positions()
    kids = np.flatnonzero(fixed)
    return np.linalg.norm(p[:, kids] - p[:, m.skeleton.parents[kids]], axis=-1)


# --- readers on every shared file -------------------------------------------------------


def test_every_bandai_bvh_loads_and_is_sane(bandai: tuple[list[Motion], float]) -> None:
    motions, _ = bandai  # load time: `mocapcam bench` prints it
    assert len(motions) == 174
    for m in motions:
        s = m.skeleton
        assert s.names == BANDAI_JOINTS, m.name
        assert s.source_format == "bvh" and s.units_mm == 10.0
        assert (
            s.parents[0] == -1
            and s.parents[s.index("Hips")] == 0
            and s.parents[s.index("Spine")] == s.index("Hips")
        )
        assert all(len(c) == 6 for c in s.channels) and s.rotation_order(1) == "ZXY"
        assert m.frame_rate == 30.0 and m.n_frames >= 10 and m.channels.shape == (m.n_frames, 132)
        assert np.all(np.isfinite(m.channels))
        # the spine is ~16 cm long in the file: offsets are in mm now
        assert np.linalg.norm(s.offsets[s.index("Spine")]) == pytest.approx(157.357, abs=0.01)


def test_every_cmu_amc_loads_with_its_asf(cmu: dict[str, Motion]) -> None:
    assert sorted(cmu) == ["35_01", "49_18", "49_19", "49_20"]
    assert cmu["35_01"].n_frames == 358
    for name, m in cmu.items():
        s = m.skeleton
        assert s.source_format == "asf" and s.n_joints == 31 and s.names[0] == "root"
        assert s.units_mm == pytest.approx(25.4 / 0.45)
        assert m.frame_rate == 120.0 and np.all(np.isfinite(m.channels))
        assert m.n_frames > (300 if name == "35_01" else 800)
        assert s.channels[s.index("ltibia")] == ("Xrotation",)
        assert s.rotation_order(s.index("lfemur")) == "ZYX"  # rx ry rz applied in turn
        assert s.channels[0] == (
            "Xposition",
            "Yposition",
            "Zposition",
            "Xrotation",
            "Yrotation",
            "Zrotation",
        )


def test_asf_skeleton_structure() -> None:
    s = read_asf(CMU / "35.asf")
    femur, tibia = s.index("lfemur"), s.index("ltibia")
    assert s.parents[tibia] == femur and s.names[s.parents[femur]] == "lhipjoint"
    assert tibia in s.children[femur]
    # the tibia starts at the femur's end: offset = femur direction * length (7.41015 / 0.45 in)
    assert np.linalg.norm(s.offsets[tibia]) == pytest.approx(7.41015 / 0.45 * 25.4, rel=1e-6)
    # leaves carry their own bone as an end site; inner joints none
    assert np.linalg.norm(s.end_offsets[s.index("head")]) > 50 and np.all(s.end_offsets[femur] == 0)
    # axis C of ltibia: "axis 0 0 20 XYZ" -> Rz(20)
    np.testing.assert_allclose(s.axis[tibia], euler_to_matrix("Z", np.array([20.0])), atol=1e-12)
    assert Skeleton.from_json(s.to_json()) == s


def test_bvh_units_and_general_position_channels() -> None:
    m = read_bvh(WALK)
    assert read_bvh(WALK, length_unit_mm=10.0).skeleton == m.skeleton
    s = m.skeleton
    # Hips' position channels carry the world trajectory (not its OFFSET): it travels > 3 m
    hips = m.joint_positions()[:, s.index("Hips")]
    assert np.linalg.norm(hips[-1] - hips[0]) > 3000
    assert 800 < hips[:, 1].mean() < 1100  # hip height ~0.9 m
    with pytest.raises(InputError, match="no joint 'Pelvis'"):
        s.index("Pelvis")


# --- forward kinematics ----------------------------------------------------------------


def test_fk_two_joint_chain_exact() -> None:
    s = Skeleton(
        ("a", "b", "c"), np.array([-1, 0, 1]), np.array([[0, 0, 0], [100.0, 0, 0], [0, 50.0, 0]]),
        (("Xposition", "Yposition", "Zposition", "Zrotation"), ("Zrotation",), ()),
        np.zeros((3, 3)), "bvh",
    )  # fmt: skip
    m = Motion(s, np.array([[1.0, 2.0, 3.0, 90.0, 90.0]]), 30.0, "t")
    pos, glob = forward_kinematics(s, m.local_rotations(), m.root_positions())
    # a at (1,2,3) rotated 90 deg about z: b = a + Rz90 (100,0,0) = (1,102,3);
    # c = b + Rz180 (0,50,0)
    np.testing.assert_allclose(pos[0], [[1, 2, 3], [1, 102, 3], [1, 52, 3]], atol=1e-9)
    np.testing.assert_allclose(glob[0, 2], euler_to_matrix("Z", np.array([180.0])), atol=1e-12)


@pytest.mark.parametrize("name", ["bandai", "35_01", "49_18", "49_19", "49_20"])
def test_fk_bone_lengths_constant(
    name: str, bandai: tuple[list[Motion], float], cmu: dict[str, Motion]
) -> None:
    motions = bandai[0][::10] if name == "bandai" else [cmu[name]]
    for m in motions:
        lengths = rigid_bone_lengths(m)
        assert lengths.shape[1] >= 20
        assert np.max(lengths.std(axis=0)) < 0.1, m.name


def test_bandai_walk_knee_flexes_0_to_72_degrees() -> None:
    m = load_motion(WALK)
    for side in "LR":
        k = knee_flex_deg(m, f"UpperLeg_{side}", f"LowerLeg_{side}", f"Foot_{side}")
        assert k.min() < 5.0 and 62.0 < k.max() < 82.0, (side, k.min(), k.max())


def test_cmu_walk_knee_flex_similar(cmu: dict[str, Motion]) -> None:
    m = cmu["35_01"]
    for side in "lr":
        k = knee_flex_deg(m, f"{side}femur", f"{side}tibia", f"{side}foot")
        assert k.min() < 20.0 and 55.0 < k.max() < 85.0, (side, k.min(), k.max())


@pytest.mark.parametrize(
    ("path", "hip", "knee", "ankle", "toe", "head", "pelvis"),
    [
        (WALK, "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "Head", "Hips"),
        (CMU / "35_01.amc", "lfemur", "ltibia", "lfoot", "ltoes", "head", "root"),
    ],
)
def test_walk_geometry_knee_bends_forward_toes_point_forward(
    path: Path, hip: str, knee: str, ankle: str, toe: str, head: str, pelvis: str
) -> None:
    """Sign conventions: with the CMU axis convention wrong, knees or feet point backwards."""
    m = load_motion(path)
    s, p = m.skeleton, m.joint_positions()
    fwd = p[-1, s.index(pelvis)] - p[0, s.index(pelvis)]
    fwd[1] = 0
    fwd /= np.linalg.norm(fwd)
    foot = p[:, s.index(toe)] - p[:, s.index(ankle)]
    foot[:, 1] = 0
    foot /= np.linalg.norm(foot, axis=1, keepdims=True)
    assert np.mean(foot @ fwd) > 0.5
    bent = knee_flex_deg(m, hip, knee, ankle) > 30
    out = p[bent, s.index(knee)] - 0.5 * (p[bent, s.index(hip)] + p[bent, s.index(ankle)])
    assert np.mean(out @ fwd > 0) > 0.9
    assert np.all(p[:, s.index(head), 1] > p[:, s.index(pelvis), 1] + 300)


@pytest.mark.parametrize(
    ("path", "hip", "knee"),
    [(WALK, "UpperLeg_L", "LowerLeg_L"), (CMU / "35_01.amc", "lfemur", "ltibia")],
)
def test_knee_is_a_hinge_perpendicular_to_the_thigh(path: Path, hip: str, knee: str) -> None:
    """The knee's rotation axis (world) is at right angles to the thigh. For CMU this pins the
    axis convention L = C M C^-1: with L = M the hinge would lean 20 deg off the femur."""
    m = load_motion(path)
    s = m.skeleton
    tr = m.translations()
    pos, glob = forward_kinematics(s, m.local_rotations(), tr[:, 0], tr)
    k, h = s.index(knee), s.index(hip)
    rotvec = Rotation.from_matrix(m.local_rotations()[:, k]).as_rotvec()
    bent = np.linalg.norm(rotvec, axis=1) > np.radians(20)
    axis_world = np.einsum("fab,fb->fa", glob[bent, h], rotvec[bent])
    thigh = pos[bent, k] - pos[bent, h]
    cos = np.sum(axis_world * thigh, 1) / (
        np.linalg.norm(axis_world, axis=1) * np.linalg.norm(thigh, axis=1)
    )
    assert bent.sum() > 20 and np.median(np.abs(cos)) < 0.05, np.median(np.abs(cos))


@pytest.mark.parametrize(
    "path", [BANDAI / "dataset-1_bow_normal_001.bvh", CMU / "35_01.amc", CMU / "49_18.amc"]
)
def test_standing_height_is_human(path: Path) -> None:
    m = load_motion(path)
    p = m.joint_positions()[0]
    s = m.skeleton
    # Bandai's chain ends at its head joint (End Site offset 0), a little below the crown;
    # CMU's head bone has its own length, ending at the crown (its end site)
    top = max(p[s.index(n), 1] for n in ("Head", "head") if n in s.names)
    if s.source_format == "asf":
        _, glob = forward_kinematics(
            s, m.local_rotations()[:1], m.root_positions()[:1], m.translations()[:1]
        )
        top = p[s.index("head"), 1] + (glob[0, s.index("head")] @ s.end_offsets[s.index("head")])[1]
    height = top - p[:, 1].min()
    assert 1400 < height < 2000, height


# --- resampling -------------------------------------------------------------------------


def test_resample_cmu_to_30fps_keeps_duration_and_fk(cmu: dict[str, Motion]) -> None:
    m = cmu["35_01"]
    r = resample(m, 30.0)
    assert r.frame_rate == 30.0 and r.n_frames == 90
    assert abs(r.duration - m.duration) < 1.0 / 30.0
    p, q = m.joint_positions(), r.joint_positions()
    np.testing.assert_allclose(q, p[::4][: r.n_frames], atol=1e-6)  # coinciding frames
    # halfway frames: slerp/lerp lands between neighbours, within a few mm of their mean
    h = resample(m, 240.0).joint_positions()[1::2][:50]
    mid = 0.5 * (p[:50] + p[1:51])
    assert np.max(np.linalg.norm(h - mid, axis=-1)) < 5.0


def test_resample_bandai_slerp_midpoints() -> None:
    m = load_motion(WALK)
    r = resample(m, 60.0)
    assert r.n_frames == 2 * m.n_frames - 1
    p, q = m.joint_positions(), r.joint_positions()
    np.testing.assert_allclose(q[::2], p, atol=1e-6)
    mid = 0.5 * (p[:-1] + p[1:])
    assert np.max(np.linalg.norm(q[1::2] - mid, axis=-1)) < 20.0
    # back to the file's Euler channels: the same rotations at coinciding frames
    np.testing.assert_allclose(r.local_rotations()[::2], m.local_rotations(), atol=1e-9)


def test_euler_matrix_round_trip_all_orders() -> None:
    rng = np.random.default_rng(3)
    for order in ("ZXY", "ZYX", "XYZ", "ZX", "X"):
        a = rng.uniform(-179, 179, (500, len(order)))
        if len(order) == 3:
            a[:, 1] = rng.uniform(-89, 89, 500)
        np.testing.assert_allclose(matrix_to_euler(order, euler_to_matrix(order, a)), a, atol=1e-9)


# --- bad input ------------------------------------------------------------------------------


def _one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_truncated_bvh(tmp_path: Path) -> None:
    text = WALK.read_text()
    bad = tmp_path / "cut.bvh"
    bad.write_text(text[: int(len(text) * 0.8)])
    with pytest.raises(MotionFormatError, match="truncated") as e:
        load_motion(bad)
    assert "cut.bvh" in _one_line(e) and "195 frames" in str(e.value)


def test_unknown_channel_name(tmp_path: Path) -> None:
    bad = tmp_path / "chan.bvh"
    bad.write_text(WALK.read_text().replace("Zrotation", "Wrotation", 3))
    with pytest.raises(MotionFormatError, match="unknown channel name 'Wrotation'") as e:
        read_bvh(bad)
    assert "chan.bvh" in _one_line(e)
    asf = tmp_path / "35.asf"
    asf.write_text((CMU / "35.asf").read_text().replace("dof rx ry rz", "dof rx ry rw", 1))
    with pytest.raises(MotionFormatError, match="unknown channel name 'rw'"):
        read_asf(asf)


def test_amc_without_asf(tmp_path: Path) -> None:
    amc = tmp_path / "35_01.amc"
    amc.write_text((CMU / "35_01.amc").read_text())
    with pytest.raises(MotionFormatError, match="has no ASF skeleton") as e:
        load_motion(amc)
    assert "35.asf" in _one_line(e)


def test_amc_bone_not_in_asf(tmp_path: Path) -> None:
    amc = tmp_path / "35_01.amc"
    amc.write_text((CMU / "35_01.amc").read_text().replace("\nlradius ", "\nlforearm "))
    with pytest.raises(MotionFormatError, match="'lforearm' is not in the ASF") as e:
        read_amc(amc, read_asf(CMU / "35.asf"))
    _one_line(e)


def test_missing_and_unknown_files(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_motion(tmp_path / "nope.bvh")
    (tmp_path / "x.fbx").write_text("")
    with pytest.raises(InputError, match="unknown motion file type"):
        load_motion(tmp_path / "x.fbx")
    (tmp_path / "b.bvh").write_text("")
    (tmp_path / "a.amc").write_text("")
    assert [f.name for f in list_motion_files(tmp_path)] == ["a.amc", "b.bvh"]
