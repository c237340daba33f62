"""Retarget a motion from one skeleton to another (e.g. CMU ASF/AMC -> the Bandai BVH one).

Used for the cross-corpus test set (set D, docs/DATASET.md): motions from a corpus the
model was never trained on, expressed on the training skeleton, so that their pose vectors
live in the training `PoseSpace` and their 3D joints are the training skeleton's.

Both skeletons are read as body landmarks by `bodies.body_layout` (pelvis, spine, neck,
head, per side hip / knee / ankle / toe, clavicle / shoulder / elbow / wrist). Each target
joint that has a landmark below it is turned so that its bone points where the source's
bone points (direction retargeting, the target keeps its own bone lengths):

1. `target_points`: the source's landmark positions per frame for every mapped target
   joint (intermediate spine joints at the same arc-length fraction of the spine);
2. `solve_globals`: joints in skeleton order. The pelvis and the shoulder-carrying spine
   joint take a two-vector frame (up along the spine, lateral from right to left hip /
   shoulder); any other mapped joint starts at its parent's frame times its mean local
   rotation (the pose space's `rest_rot`) and is swung by the smallest rotation that points
   its bone at the source's (so twist follows the parent, as in the mean pose); unmapped
   joints (hands, toes, head) keep their mean local rotation;
3. `retarget`: local rotations -> the target skeleton's channels; the pelvis trajectory
   scaled by the ratio of leg lengths (target / source) so strides fit the new legs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .bodies import BodyLayout, body_layout
from .errors import InputError
from .motion import Motion, Skeleton, forward_kinematics
from .pose import PoseSpace

__all__ = ["JointTargets", "retarget", "target_points"]


@dataclass(frozen=True)
class JointTargets:
    """Source landmark positions for target joints.

    points: {target joint index: (F, 3) world mm}. pelvis, chest: target joint indices of
    the pelvis and of the spine joint carrying the shoulders; up/lateral pairs name the
    target joints whose points span the two-vector frames.
    """

    points: dict[int, NDArray[np.float64]]
    pelvis: int
    chest: int
    pelvis_up: int
    hips: tuple[int, int]
    chest_up: int
    shoulders: tuple[int, int]


def _layout(sk: Skeleton) -> BodyLayout:
    return body_layout(sk.names, sk.parents)


def _spine_fractions(pos: NDArray[np.float64], spine: tuple[int, ...]) -> NDArray[np.float64]:
    """Arc-length fraction (len(spine),) of each spine joint along the pelvis->neck path."""
    p = pos[..., list(spine), :]
    seg = np.linalg.norm(np.diff(p, axis=-2), axis=-1)
    while seg.ndim > 1:
        seg = seg.mean(axis=0)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s / max(s[-1], 1e-9)


def _along(pts: NDArray[np.float64], frac: float) -> NDArray[np.float64]:
    """(F, 3) points at arc-length fraction `frac` along polylines pts (F, V, 3)."""
    seg = np.linalg.norm(np.diff(pts, axis=1), axis=2)
    s = np.concatenate([np.zeros((len(pts), 1)), np.cumsum(seg, 1)], 1)
    target = frac * s[:, -1:]
    t = np.clip((target - s[:, :-1]) / np.maximum(seg, 1e-9), 0.0, 1.0)
    return pts[:, 0] + np.einsum("fv,fvi->fi", t, np.diff(pts, axis=1))


def target_points(
    source: Motion, target: Skeleton, target_rest_pos: NDArray[np.float64]
) -> JointTargets:
    """Where each mapped joint of `target` is in the source motion (phase 1).

    target_rest_pos: (J, 3) the target skeleton's joint positions in its mean pose (for the
    arc-length fractions of its spine joints).
    """
    ls, lt = _layout(source.skeleton), _layout(target)
    P = source.joint_positions()  # (F, Js, 3)
    pts: dict[int, NDArray[np.float64]] = {}
    src_spine = P[:, list(ls.spine)]
    for j, f in zip(lt.spine, _spine_fractions(target_rest_pos, lt.spine)):
        pts[j] = _along(src_spine, float(f))
    pts[lt.pelvis] = P[:, ls.pelvis]
    pts[lt.neck] = P[:, ls.neck]
    pts[lt.head] = P[:, ls.head]
    for side in ("L", "R"):
        s, t = ls.limbs[side], lt.limbs[side]
        for key in ("hip", "knee", "ankle", "toe", "clavicle", "shoulder", "elbow", "wrist"):
            if t[key] >= 0 and s[key] >= 0:
                pts[t[key]] = P[:, s[key]]
    chest = _common_ancestor(target, lt.limbs["L"]["shoulder"], lt.limbs["R"]["shoulder"])
    up = [j for j in lt.spine if target.parents[j] == lt.pelvis] or [lt.spine[-1]]
    chest_up = next((j for j in lt.spine if target.parents[j] == chest), lt.neck)
    return JointTargets(
        pts,
        lt.pelvis,
        chest,
        up[0],
        (lt.limbs["L"]["hip"], lt.limbs["R"]["hip"]),
        chest_up,
        (lt.limbs["L"]["shoulder"], lt.limbs["R"]["shoulder"]),
    )


def _common_ancestor(sk: Skeleton, a: int, b: int) -> int:
    anc = set(sk.ancestors(a)) | {a}
    j = b
    while j >= 0 and j not in anc:
        j = int(sk.parents[j])
    if j < 0:
        raise InputError(f"skeleton: joints {sk.names[a]} and {sk.names[b]} share no ancestor")
    return j


def _frame(up: NDArray[np.float64], lat: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 3, 3) orthonormal frames with columns (up, lateral orthogonalised, up x lat)."""
    u = up / np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-9)
    lat = lat - u * np.sum(lat * u, -1, keepdims=True)
    v = lat / np.maximum(np.linalg.norm(lat, axis=-1, keepdims=True), 1e-9)
    return np.stack([u, v, np.cross(u, v)], -1)


def _swing(u: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """(F, 3, 3) smallest rotations taking directions u (F, 3) to w (F, 3) (Rodrigues)."""
    u = u / np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    w = w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-9)
    axis = np.cross(u, w)
    s = np.linalg.norm(axis, axis=1)
    c = np.sum(u * w, axis=1)
    # antiparallel: any axis perpendicular to u
    perp = np.cross(u, np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]))
    axis = np.where((s < 1e-9)[:, None], perp, axis)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    ang = np.arctan2(s, c)
    K = np.zeros((len(u), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= np.transpose(K, (0, 2, 1))
    sa, ca = np.sin(ang)[:, None, None], np.cos(ang)[:, None, None]
    return np.eye(3) + sa * K + (1 - ca) * (K @ K)


def _mapped_child(sk: Skeleton, j: int, mapped: dict[int, NDArray]) -> int:
    """The first descendant of j (depth first, nearest) that has a target point, or -1."""
    stack = list(sk.children[j])
    while stack:
        c = stack.pop(0)
        if c in mapped:
            return c
        stack.extend(sk.children[c])
    return -1


def solve_globals(
    space: PoseSpace, tg: JointTargets, rest_glob: NDArray[np.float64], rest_pos: NDArray
) -> NDArray[np.float64]:
    """Global rotations (F, J, 3, 3) of the target skeleton pointing its bones at `tg` (phase 2).

    rest_glob, rest_pos: (J, 3, 3), (J, 3) the mean pose's global rotations and positions.
    """
    sk = space.skeleton
    P = tg.points
    F = len(P[tg.pelvis])
    J = sk.n_joints
    G = np.empty((F, J, 3, 3))
    above = set(sk.ancestors(tg.pelvis))

    def local_vec(j: int, d: int) -> NDArray[np.float64]:  # rest vector j -> d in j's frame
        return rest_glob[j].T @ (rest_pos[d] - rest_pos[j])

    def two_vector(j: int, up: int, pair: tuple[int, int]) -> NDArray[np.float64]:
        rest = _frame(local_vec(j, up), local_vec(j, pair[0]) - local_vec(j, pair[1]))
        now = _frame(P[up] - P[j], P[pair[0]] - P[pair[1]])
        return now @ rest.T

    for j in range(J):
        par = int(sk.parents[j])
        if j in above:
            G[:, j] = np.eye(3)
            continue
        if j == tg.pelvis:
            G[:, j] = two_vector(j, tg.pelvis_up, tg.hips)
            continue
        if j == tg.chest and j in P:
            G[:, j] = two_vector(j, tg.chest_up, tg.shoulders)
            continue
        cand = G[:, par] @ space.rest_rot[j]
        c = _mapped_child(sk, j, P) if j in P else -1
        if c < 0:
            G[:, j] = cand
            continue
        u = cand @ local_vec(j, c)
        G[:, j] = _swing(u, P[c] - P[j]) @ cand
    return G


def _leg_length(pos: NDArray[np.float64], layout: BodyLayout) -> float:
    out = []
    for side in ("L", "R"):
        s = layout.limbs[side]
        a, b, c = pos[..., s["hip"], :], pos[..., s["knee"], :], pos[..., s["ankle"], :]
        out.append(np.mean(np.linalg.norm(b - a, axis=-1) + np.linalg.norm(c - b, axis=-1)))
    return float(np.mean(out))


def retarget(source: Motion, space: PoseSpace, name: str | None = None) -> Motion:
    """`source` (any skeleton body_layout reads) as a motion of `space.skeleton` (phase 3).

    The result has the target skeleton's bone lengths (space.translations) and the source's
    frame rate; its pelvis trajectory is the source's scaled by target / source leg length.
    """
    sk = space.skeleton
    tr = np.asarray(space.translations, float)
    rest_pos, rest_glob = forward_kinematics(sk, space.rest_rot[None], tr[0][None], tr[None])
    rest_pos, rest_glob = rest_pos[0], rest_glob[0]
    tg = target_points(source, sk, rest_pos)
    G = solve_globals(space, tg, rest_glob, rest_pos)
    local = G.copy()
    for j in range(1, sk.n_joints):
        local[:, j] = np.transpose(G[:, sk.parents[j]], (0, 2, 1)) @ G[:, j]
    F = len(G)
    trans = np.broadcast_to(tr, (F,) + tr.shape).copy()
    ratio = _leg_length(rest_pos, _layout(sk)) / _leg_length(
        source.joint_positions(), _layout(source.skeleton)
    )
    pel_world = tg.points[tg.pelvis] * ratio
    above = sk.ancestors(tg.pelvis)  # identity rotations: offsets simply add up
    trans[:, tg.pelvis] = pel_world - sum((tr[a] for a in above), np.zeros(3))
    channels = sk.channels_from_local_rotations(local, trans)
    return Motion(sk, channels, source.frame_rate, name or source.name)
