from __future__ import annotations

import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.bodies import body_layout
from mocapcam.motion import load_motion, resample
from mocapcam.pose import PoseSpace
from mocapcam.retarget import retarget

CMU = BANDAI.parent / "cmu"
BONES = (("hip", "knee"), ("knee", "ankle"), ("ankle", "toe"), ("shoulder", "elbow"))


@pytest.fixture(scope="module")
def space() -> PoseSpace:
    clips = ("dataset-1_walk_normal_001", "dataset-1_run_normal_001")
    return PoseSpace.fit([load_motion(BANDAI / f"{c}.bvh") for c in clips])


def _directions(m, a: str, b: str, side: str) -> np.ndarray:
    lay = body_layout(m.skeleton.names, m.skeleton.parents)
    P = m.joint_positions()
    d = P[:, lay.limbs[side][b]] - P[:, lay.limbs[side][a]]
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_retarget_to_itself_keeps_the_pose(space: PoseSpace) -> None:
    m = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    r = retarget(m, space)
    p0, p1 = m.joint_positions(), r.joint_positions()
    pel = m.skeleton.index("Hips")
    rel0, rel1 = p0 - p0[:, pel : pel + 1], p1 - p1[:, pel : pel + 1]
    legs = [m.skeleton.index(n) for n in ("UpperLeg_L", "LowerLeg_R", "Foot_L", "Toes_R")]
    arms = [m.skeleton.index(n) for n in ("LowerArm_L", "Hand_R", "Head")]
    assert np.abs(rel1[:, legs] - rel0[:, legs]).max() < 1.0
    assert np.abs(rel1[:, arms] - rel0[:, arms]).max() < 10.0  # clavicles are approximate
    assert np.allclose(p1[:, pel], p0[:, pel], atol=1.0)


def test_cmu_bones_point_where_the_source_bones_point(space: PoseSpace) -> None:
    src = resample(load_motion(CMU / "35_01.amc"), 30.0)
    r = retarget(src, space)
    assert r.skeleton == space.skeleton and r.n_frames == src.n_frames
    for side in ("L", "R"):
        for a, b in BONES:
            cos = np.sum(_directions(src, a, b, side) * _directions(r, a, b, side), axis=1)
            assert cos.min() > 0.999, (side, a, b)
    x = space.encode(r, np.eye(3))
    assert x.shape == (src.n_frames, space.dim) and np.isfinite(x).all()
    # the walk keeps its travel, scaled to the shorter Bandai legs
    lay = body_layout(r.skeleton.names, r.skeleton.parents)
    travel = np.linalg.norm(np.diff(r.joint_positions()[[0, -1], lay.pelvis], axis=0))
    src_lay = body_layout(src.skeleton.names, src.skeleton.parents)
    src_travel = np.linalg.norm(np.diff(src.joint_positions()[[0, -1], src_lay.pelvis], axis=0))
    assert 0.8 * src_travel < travel < src_travel
