"""The pose vector: what the regressors learn and what mocapcam outputs.

A `PoseSpace` is fitted once to the training motions of one skeleton. It chooses the
*body joints* — the pelvis plus every joint below it whose rotation actually moves in the
data and moves something visible (fingers, toes, hands and end joints are left out, as
are joints whose rotation never changes) — and fixes every other joint at its mean
rotation.

Learning representation (x, shape (N, P), P = 6 * n_body_joints)
    * pelvis: its GLOBAL orientation expressed in the camera frame,
      ``R_cam = R_cw @ R_world_pelvis`` (joints above the pelvis, e.g. Bandai's
      ``joint_Root``, are folded into it). The camera frame is OpenCV's: x right, y down,
      z forward. This is the "body orientation relative to the camera" that a silhouette
      can reveal (paper §4: the pose includes the overall body rotation).
    * every other body joint: its local rotation (parent <- child).
    * each rotation as the continuous 6-D representation of Zhou et al. (CVPR 2019):
      the first two columns of its rotation matrix.

Why not Euler angles (the paper's own choice)? Paper §5 reports that the Euler-angle
representation of its training data suffers "gimbal lock" singularities and had to be
patched by re-ordering component rotations, assuming full 360-degree turns happen about
one axis only, which "would prevent smooth tracking" in unusual cases; the authors
propose quaternions or 3D joint positions instead. Euler angles also wrap at +-180 deg,
so a body turning round jumps by 360 deg in the regression target and in the tracker's
dynamics. Quaternions remove gimbal lock but keep a sign ambiguity (q and -q), a
discontinuity for any regressor. The 6-D representation is continuous, has neither
problem, and a linear regressor's output (any vector in R^6) maps back to a valid
rotation by Gram-Schmidt. Output is converted back to the skeleton's own Euler channels
(degrees, ``Joint.Zrotation`` names) with `PoseSpace.euler`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from . import kernels
from .errors import InputError, ModelError, ShapeError
from .motion import Motion, Skeleton, euler_to_matrix, matrix_to_euler, project_to_rotation

#: Joints never used as body joints (fingers, toes, hands), matched case-insensitively.
DEFAULT_EXCLUDE = r"(toe|finger|thumb|hand|index\d|middle\d|ring\d|pinky|little)"

FORMAT_VERSION = 1


def rotation_to_6d(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 3, 3) rotations -> (..., 6): first column then second column (Zhou et al. 2019)."""
    rot = np.asarray(rot, dtype=np.float64)
    return np.concatenate([rot[..., :, 0], rot[..., :, 1]], axis=-1)


def rotation_from_6d(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """(..., 6) -> (..., 3, 3) by Gram-Schmidt (Zhou et al. 2019, eq. 16); any input gives
    a valid rotation (degenerate columns fall back to the coordinate axes).

    Written out per component (no np.cross / np.linalg.norm): this runs on every particle
    and hypothesis per frame, where those helpers' per-call overhead was most of the cost."""
    v = np.asarray(v, dtype=np.float64)
    out = np.empty(v.shape[:-1] + (3, 3))
    x1, y1, z1 = v[..., 0], v[..., 1], v[..., 2]
    n1 = np.sqrt(x1 * x1 + y1 * y1 + z1 * z1)
    degenerate = not bool(np.all(n1 > 1e-12))
    if degenerate:
        ok1 = n1 > 1e-12
        inv = np.where(ok1, 1.0 / np.maximum(n1, 1e-12), 0.0)
        x1, y1, z1 = np.where(ok1, x1 * inv, 1.0), y1 * inv, z1 * inv
    else:
        inv = 1.0 / n1
        x1, y1, z1 = x1 * inv, y1 * inv, z1 * inv
    x2, y2, z2 = v[..., 3], v[..., 4], v[..., 5]
    d = x1 * x2 + y1 * y2 + z1 * z2
    x2, y2, z2 = x2 - d * x1, y2 - d * y1, z2 - d * z1
    n2 = np.sqrt(x2 * x2 + y2 * y2 + z2 * z2)
    if degenerate or not bool(np.all(n2 > 1e-12)):
        # fallback second axis: any unit vector orthogonal to b1 (b1 x e_x, or b1 x e_y)
        use_x = np.abs(x1) < 0.9
        ax, ay, az = np.where(use_x, 0.0, -z1), np.where(use_x, z1, 0.0), np.where(use_x, -y1, x1)
        na = np.sqrt(ax * ax + ay * ay + az * az)
        ok2 = n2 > 1e-12
        inv2 = 1.0 / np.maximum(n2, 1e-12)
        x2 = np.where(ok2, x2 * inv2, ax / na)
        y2 = np.where(ok2, y2 * inv2, ay / na)
        z2 = np.where(ok2, z2 * inv2, az / na)
    else:
        inv2 = 1.0 / n2
        x2, y2, z2 = x2 * inv2, y2 * inv2, z2 * inv2
    out[..., 0, 0], out[..., 1, 0], out[..., 2, 0] = x1, y1, z1
    out[..., 0, 1], out[..., 1, 1], out[..., 2, 1] = x2, y2, z2
    out[..., 0, 2] = y1 * z2 - z1 * y2
    out[..., 1, 2] = z1 * x2 - x1 * z2
    out[..., 2, 2] = x1 * y2 - y1 * x2
    return out


def rotation_angle_deg(ra: NDArray[np.float64], rb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Geodesic angle between rotations (..., 3, 3) -> (...) degrees."""
    tr = np.einsum("...ij,...ij->...", ra, rb)  # trace(ra^T rb)
    return np.degrees(np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0)))


#: Left/right naming patterns (regex, replacement pairs), tried in order.
_SIDE_PATTERNS = (
    (r"_L$", "_R"),
    (r"_R$", "_L"),
    (r"_l$", "_r"),
    (r"_r$", "_l"),
    (r"Left", "Right"),
    (r"Right", "Left"),
    (r"left", "right"),
    (r"right", "left"),
    (r"^L(?=[A-Z_])", "R"),
    (r"^R(?=[A-Z_])", "L"),
    (r"^l", "r"),
    (r"^r", "l"),
)


def mirror_name(name: str, names: Sequence[str]) -> str:
    """The left/right counterpart of joint `name` among `names` ("UpperLeg_L" <->
    "UpperLeg_R", CMU "lfemur" <-> "rfemur", "LeftArm" <-> "RightArm"); `name` itself for
    a joint on the midline (no counterpart found)."""
    return _mirror_match(name, names)[0]


def _mirror_match(name: str, names: Sequence[str]) -> tuple[str, int]:
    """(counterpart, side): side +1 for a left joint, -1 for a right one, 0 on the midline."""
    for i, (pat, rep) in enumerate(_SIDE_PATTERNS):
        other = re.sub(pat, rep, name, count=1)
        if other != name and other in names:
            return other, 1 if i % 2 == 0 else -1
    return name, 0


def _snap_signed_permutation(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The signed permutation matrix nearest to q (3, 3) when q is within 25 degrees of one
    (rig axis conventions are axis-aligned), else q itself."""
    snap = np.zeros((3, 3))
    cols = np.argmax(np.abs(q), axis=1)
    snap[np.arange(3), cols] = np.sign(q[np.arange(3), cols])
    if len(set(cols.tolist())) == 3 and np.all(np.abs(q[np.arange(3), cols]) > np.cos(0.44)):
        return snap
    return q


def _default_pelvis(skeleton: Skeleton) -> int:
    """Walk down from the root while joints have a single child; the first branching joint."""
    j = 0
    while len(skeleton.children[j]) == 1:
        j = skeleton.children[j][0]
    return j


@dataclass(frozen=True, eq=False)
class PoseSpace:
    """The pose vector of one skeleton (see module docstring).

    skeleton: the Skeleton. pelvis: name of the pelvis joint. body_joints: names of the
    body joints, pelvis first, then skeleton order. rest_rot: (J, 3, 3) mean local rotation
    of every joint over the training data (used for non-body joints). translations: (J, 3)
    mm mean translation of every joint from its parent (offsets, or position channels).
    """

    skeleton: Skeleton
    pelvis: str
    body_joints: tuple[str, ...]
    rest_rot: NDArray[np.float64]
    translations: NDArray[np.float64]
    _body_idx: NDArray[np.int64] = field(init=False, repr=False)
    _joint_idx: NDArray[np.int64] = field(init=False, repr=False)
    _parents: NDArray[np.int64] = field(init=False, repr=False)
    _above: tuple[int, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        s = self.skeleton
        j = s.n_joints
        rest = np.asarray(self.rest_rot, dtype=np.float64)
        tr = np.asarray(self.translations, dtype=np.float64)
        if rest.shape != (j, 3, 3) or tr.shape != (j, 3):
            raise ShapeError(
                f"PoseSpace: rest_rot must be ({j}, 3, 3) and translations ({j}, 3), "
                f"got {rest.shape}, {tr.shape}"
            )
        object.__setattr__(self, "rest_rot", rest)
        object.__setattr__(self, "translations", tr)
        p = s.index(self.pelvis)
        body = np.array([s.index(n) for n in self.body_joints], dtype=np.int64)
        if len(body) == 0 or body[0] != p:
            raise ShapeError(
                f"PoseSpace.body_joints must start with the pelvis {self.pelvis!r}, "
                f"got {self.body_joints}"
            )
        joints = np.array([k for k in range(j) if s.is_descendant(k, p)], dtype=np.int64)
        bad = [s.names[b] for b in body if b not in joints]
        if bad:
            raise ShapeError(
                f"PoseSpace: body joint {bad[0]!r} is not below the pelvis {self.pelvis!r}"
            )
        pos = {int(k): n for n, k in enumerate(joints)}
        parents = np.array(
            [-1 if k == p else pos[int(s.parents[k])] for k in joints], dtype=np.int64
        )
        object.__setattr__(self, "_body_idx", body)
        object.__setattr__(self, "_joint_idx", joints)
        object.__setattr__(self, "_parents", parents)
        object.__setattr__(self, "_above", tuple(reversed(s.ancestors(p))))

    # -- fitting ------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        motions: Sequence[Motion],
        min_std_deg: float = 1.0,
        pelvis: str | None = None,
        exclude: str = DEFAULT_EXCLUDE,
    ) -> PoseSpace:
        """Choose the body joints from training motions of one skeleton.

        The motions must share joint names and hierarchy (e.g. several CMU subjects); the
        first motion's skeleton (bone lengths) is kept.

        A joint below the pelvis is a body joint when its name does not match `exclude`,
        its rotation moves something (it has a child or end site at a non-zero offset) and
        its RMS geodesic deviation from its mean rotation exceeds `min_std_deg`.
        pelvis: joint name; default the first branching joint from the root (Bandai
        "Hips", CMU "root").
        """
        if not motions:
            raise InputError("PoseSpace.fit: no motions given")
        s = motions[0].skeleton
        for m in motions[1:]:
            if m.skeleton.names != s.names or not np.array_equal(m.skeleton.parents, s.parents):
                raise InputError(
                    f"PoseSpace.fit: motion {m.name} has another skeleton than {motions[0].name}"
                )
        rot = np.concatenate([m.local_rotations() for m in motions], axis=0)  # (F, J, 3, 3)
        tr = np.concatenate([m.translations() for m in motions], axis=0)
        mean = project_to_rotation(rot.mean(axis=0))
        dev = np.sqrt(np.mean(rotation_angle_deg(rot, mean[None]) ** 2, axis=0))  # (J,)
        p = s.index(pelvis) if pelvis is not None else _default_pelvis(s)
        pat = re.compile(exclude, re.IGNORECASE)
        mean_tr = tr.mean(axis=0)
        body = [p]
        for k in range(s.n_joints):
            if k == p or not s.is_descendant(k, p) or pat.search(s.names[k]):
                continue
            moves_something = np.linalg.norm(s.end_offsets[k]) > 1e-6 or any(
                np.linalg.norm(mean_tr[c]) > 1e-6 for c in s.children[k]
            )
            if moves_something and dev[k] > min_std_deg and s.rotation_channels(k):
                body.append(k)
        return cls(s, s.names[p], tuple(s.names[k] for k in body), mean, mean_tr)

    # -- sizes and names ------------------------------------------------------------------
    @property
    def dim(self) -> int:
        """P, the length of the learning vector."""
        return 6 * len(self._body_idx)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joints of `joints_camera`: the pelvis and every joint below it, skeleton order."""
        return tuple(self.skeleton.names[k] for k in self._joint_idx)

    @property
    def parents(self) -> NDArray[np.int64]:
        """(J',) parent of each of `joint_names` as an index into it, -1 for the pelvis."""
        return self._parents.copy()

    @property
    def euler_names(self) -> tuple[str, ...]:
        """Names of `euler` columns: "Joint.Zrotation" per body joint, in channel order."""
        s = self.skeleton
        return tuple(
            f"{s.names[k]}.{c}" for k in self._body_idx for c in s.rotation_channels(int(k))
        )

    # -- encode / decode ----------------------------------------------------------------
    def _check_x(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ShapeError(f"pose vectors must be of shape (N, {self.dim}), got {x.shape}")
        return x

    def encode_rotations(
        self, local_rot: NDArray[np.float64], R_cw: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Local rotations (N, J, 3, 3) + world->camera rotation (N, 3, 3) or (3, 3) -> x (N, P)."""
        local_rot = np.asarray(local_rot, dtype=np.float64)
        s = self.skeleton
        if local_rot.ndim != 4 or local_rot.shape[1:] != (s.n_joints, 3, 3):
            raise ShapeError(f"local_rot must be (N, {s.n_joints}, 3, 3), got {local_rot.shape}")
        n = local_rot.shape[0]
        r_cw = np.asarray(R_cw, dtype=np.float64)
        if r_cw.shape not in ((3, 3), (n, 3, 3)):
            raise ShapeError(f"R_cw must be (3, 3) or ({n}, 3, 3), got {r_cw.shape}")
        p = int(self._body_idx[0])
        g = np.broadcast_to(np.eye(3), (n, 3, 3))
        for a in self._above:
            g = g @ local_rot[:, a]
        rots = local_rot[:, self._body_idx].copy()
        rots[:, 0] = r_cw @ (g @ local_rot[:, p])
        return rotation_to_6d(rots).reshape(n, self.dim)

    def encode(self, motion: Motion, R_cw: NDArray[np.float64]) -> NDArray[np.float64]:
        """All frames of `motion` seen by a camera with world->camera rotation R_cw -> (F, P)."""
        if motion.skeleton.names != self.skeleton.names:
            raise InputError(f"motion {motion.name} has another skeleton than this pose space")
        return self.encode_rotations(motion.local_rotations(), R_cw)

    def body_rotations(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """x (N, P) -> (N, Jb, 3, 3): pelvis camera-frame orientation, then local rotations."""
        x = self._check_x(x)
        return rotation_from_6d(x.reshape(x.shape[0], -1, 6))

    def decode(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """x (N, P) -> (local_rot (N, J, 3, 3), pelvis_cam (N, 3, 3)).

        local_rot covers the full skeleton: body joints from x, others at their mean
        rotation, joints above the pelvis at identity and the pelvis at its camera-frame
        orientation — so forward kinematics with it gives the pose in camera axes.
        """
        rb = self.body_rotations(x)
        n = rb.shape[0]
        local = np.broadcast_to(self.rest_rot, (n,) + self.rest_rot.shape).copy()
        local[:, list(self._above)] = np.eye(3)
        local[:, self._body_idx] = rb
        return local, rb[:, 0].copy()

    def euler(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """x (N, P) -> (N, A) degrees, each body joint's rotation channels in file order
        (pelvis: its camera-frame orientation); columns named by `euler_names`."""
        rb = self.body_rotations(x)
        s = self.skeleton
        out = []
        for n, k in enumerate(self._body_idx):
            r = rb[:, n]
            order = "".join(c[0] for c in s.rotation_channels(int(k)))
            if s.source_format == "asf":
                c = s.axis[k]  # type: ignore[index]
                out.append(matrix_to_euler(order[::-1], c.T @ r @ c)[:, ::-1])
            else:
                out.append(matrix_to_euler(order, r))
        return np.concatenate(out, axis=1)

    def from_euler(self, angles: NDArray[np.float64]) -> NDArray[np.float64]:
        """Inverse of `euler`: (N, A) degrees -> x (N, P)."""
        angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
        s = self.skeleton
        if angles.ndim != 2 or angles.shape[1] != len(self.euler_names):
            raise ShapeError(f"angles must be (N, {len(self.euler_names)}), got {angles.shape}")
        rots, col = [], 0
        for k in self._body_idx:
            order = "".join(c[0] for c in s.rotation_channels(int(k)))
            a = angles[:, col : col + len(order)]
            col += len(order)
            if s.source_format == "asf":
                c = s.axis[k]  # type: ignore[index]
                rots.append(c @ euler_to_matrix(order[::-1], a[:, ::-1]) @ c.T)
            else:
                rots.append(euler_to_matrix(order, a))
        return rotation_to_6d(np.stack(rots, axis=1)).reshape(angles.shape[0], self.dim)

    def joints_camera(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """x (N, P) -> (N, J', 3) mm: `joint_names` in camera axes relative to the pelvis
        (forward kinematics from the camera-frame pelvis orientation), in one compiled loop
        (kernels.joints_fk; `joints_camera_numpy` is the NumPy formulation)."""
        x = kernels.arg(self._check_x(x), np.float64)
        parents, trans, rest, body_slot = self._fk_arrays()
        return kernels.joints_fk(x, body_slot, parents, trans, rest)

    def _fk_arrays(
        self,
    ) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """The kernel's plan (cached): parents (J',) in joint_names, offsets (J', 3), rest
        rotations (J', 3, 3), each body joint's slot (Jb,)."""
        cached = self.__dict__.get("_fk_arrays_cache")
        if cached is not None:
            return cached
        _, local_rest, body_slot = self._fk_plan()
        idx, par = self._joint_idx, self._parents
        if np.any(np.asarray(par[1:]) >= np.arange(1, len(idx))) or body_slot[0] != 0:
            raise ModelError("pose space joints must list each parent before its children")
        trans = np.ascontiguousarray(self.translations[idx], dtype=np.float64)
        trans[0] = 0.0
        arrays = (
            np.ascontiguousarray(par, dtype=np.int64),
            trans,
            np.ascontiguousarray(local_rest, dtype=np.float64),
            np.ascontiguousarray(body_slot, dtype=np.int64),
        )
        object.__setattr__(self, "_fk_arrays_cache", arrays)
        return arrays

    def joints_camera_numpy(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """`joints_camera` by NumPy array operations, one batched step per level of the joint
        tree (all joints at the same depth below the pelvis at once): the reference
        formulation of the kernel."""
        rb = self.body_rotations(x)
        n = rb.shape[0]
        levels, local_rest, body_slot = self._fk_plan()
        nj = len(self._joint_idx)
        local = np.empty((n, nj, 3, 3))
        local[:] = local_rest
        local[:, body_slot] = rb
        glob = np.empty((n, nj, 3, 3))
        pos = np.zeros((n, nj, 3))
        glob[:, 0] = rb[:, 0]
        for ms, ps, tr in levels:
            gp = glob[:, ps]
            glob[:, ms] = gp @ local[:, ms]
            pos[:, ms] = pos[:, ps] + (gp @ tr)[..., 0]
        return pos

    def _fk_plan(
        self,
    ) -> tuple[
        list[tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float64]]],
        NDArray[np.float64],
        NDArray[np.int64],
    ]:
        """Cached forward-kinematics plan over `joint_names`: per tree level (joints m,
        their parents, translations (m, 3, 1)); the local rotations of non-body joints
        (J', 3, 3; mean rotations) and each body joint's slot in joint_names."""
        cached = self.__dict__.get("_fk_cache")
        if cached is not None:
            return cached
        idx, par = self._joint_idx, self._parents
        depth = np.zeros(len(idx), np.int64)
        for m in range(1, len(idx)):
            depth[m] = depth[par[m]] + 1
        levels = []
        for d in range(1, int(depth.max(initial=0)) + 1):
            ms = np.flatnonzero(depth == d)
            levels.append((ms, par[ms], self.translations[idx[ms]][:, :, None].copy()))
        local_rest = self.rest_rot[idx].copy()
        slot = {int(k): m for m, k in enumerate(idx)}
        body_slot = np.array([slot[int(k)] for k in self._body_idx], np.int64)
        plan = (levels, local_rest, body_slot)
        object.__setattr__(self, "_fk_cache", plan)
        return plan

    # -- the depth-mirror twin ---------------------------------------------------------------
    def _mirror(self) -> tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64]]:
        """Cached pieces of :meth:`twin`: perm (Jb,), A (Jb, 3, 3), B (Jb, 3, 3) such that
        the twin's body rotation perm[n] is A[n] @ R[n] @ B[n].

        Derivation: let M = diag(1, 1, -1) (the reflection through a plane parallel to the
        image plane) and sigma the left/right relabelling. Each joint j has a fixed improper
        matrix E_j = G_sigma(j)^T N G_j, from the global frames G of the mean pose (assumed
        left/right symmetric) and the body's sagittal reflection N. Then the reflected
        pose with swapped labels has global frames G'_sigma(j) = M G_j E_j^T (a rotation:
        both factors improper) and joint positions p'_sigma(j) = M p_j; locally
        L'_sigma(j) = E_parent(j) L_j E_j^T and, for the pelvis (camera frame),
        R'_pelvis = M R_pelvis E_pelvis^T. E is snapped to the nearest signed permutation.
        """
        cached = self.__dict__.get("_mirror_cache")
        if cached is not None:
            return cached
        s, idx = self.skeleton, self._joint_idx
        names = [s.names[k] for k in idx]
        pos = {int(k): n for n, k in enumerate(idx)}
        sig = np.array([names.index(mirror_name(n, names)) for n in names])
        pairs = [m for m in range(len(idx)) if _mirror_match(names[m], names)[1] > 0]
        if not pairs:
            raise ModelError("PoseSpace.twin: the skeleton has no left/right joint names")
        # the symmetric reference pose: the rig's zero pose (CMU) or the data's mean (Bandai)
        best = None
        for local in (np.broadcast_to(np.eye(3), self.rest_rot.shape), self.rest_rot):
            glob, pts = self._rest_frames(local)
            lat = np.sum([pts[m] - pts[sig[m]] for m in pairs], axis=0)
            lat /= np.linalg.norm(lat)
            refl = np.eye(3) - 2.0 * np.outer(lat, lat)
            asym = float(np.abs(pts @ refl - pts[sig]).max())
            if best is None or asym < best[0]:
                best = (asym, glob, refl, pts, lat)
        _, glob, refl, pts, lat = best
        e = np.stack(
            [_snap_signed_permutation(glob[sig[m]].T @ refl @ glob[m]) for m in range(len(idx))]
        )
        # the body's forward axis in the pelvis frame: left x up (up: towards the farthest
        # midline joint, the head; left: the axis the pelvis mirror flips, so that the
        # twin's forward axis is exactly the reflected one)
        _, evecs = np.linalg.eigh(0.5 * (e[0] + e[0].T))
        lat = evecs[:, 0] * np.sign(evecs[:, 0] @ lat)
        mid = [m for m in range(len(idx)) if sig[m] == m]
        top = pts[mid[int(np.argmax(np.linalg.norm(pts[mid], axis=1)))]]
        up = top - (top @ lat) * lat
        forward = np.cross(lat, up / np.linalg.norm(up))
        body = [pos[int(k)] for k in self._body_idx]
        perm = np.array([body.index(sig[m]) if sig[m] in body else -1 for m in body])
        if np.any(perm < 0):
            bad = names[body[int(np.flatnonzero(perm < 0)[0])]]
            raise ModelError(f"PoseSpace.twin: body joint {bad!r} has no body-joint mirror")
        a = np.stack([np.diag([1.0, 1.0, -1.0])] + [e[self._parents[m]] for m in body[1:]])
        b = np.transpose(e[body], (0, 2, 1))
        object.__setattr__(self, "_mirror_cache", (perm, a, b))
        object.__setattr__(self, "_forward_axis", forward)
        return perm, a, b

    def _rest_frames(
        self, local: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Global frames (J', 3, 3) and positions (J', 3) of `joint_names` in the pelvis frame
        for local rotations (J, 3, 3) of the whole skeleton."""
        idx = self._joint_idx
        glob = np.empty((len(idx), 3, 3))
        pts = np.zeros((len(idx), 3))
        glob[0] = np.eye(3)
        for m in range(1, len(idx)):
            pm = self._parents[m]
            glob[m] = glob[pm] @ local[idx[m]]
            pts[m] = pts[pm] + glob[pm] @ self.translations[idx[m]]
        return glob, pts

    def twin(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The depth-mirror twin of pose vectors x (N, P) or (P,) -> same shape.

        The 3D pose reflected through a plane parallel to the image plane (camera z -> -z,
        about the pelvis) with left and right swapped, so that it is a valid pose of the
        same skeleton: under (near-)orthographic viewing it casts the same silhouette, with
        the heading reflected through the image plane (facing the camera <-> facing away).
        twin(twin(x)) == x for valid rotations. See :meth:`_mirror`. When every factor of
        the map is a signed permutation (axis-aligned rigs: Bandai, CMU) the twin is a
        gather with signs from the Gram-Schmidt rotations (precomputed, one indexing call).
        """
        single = np.asarray(x).ndim == 1
        xx = self._check_x(x)
        gather = self._twin_gather()
        if gather is not None:  # one compiled loop (kernels.twin_gather)
            v = kernels.twin_gather(kernels.arg(xx, np.float64), *gather)
            return v[0] if single else v
        return self.twin_numpy(x)

    def twin_numpy(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """`twin` by NumPy array operations: the reference formulation of the kernel (and
        the general path when a factor is not a signed permutation)."""
        single = np.asarray(x).ndim == 1
        xx = self._check_x(x)
        rot = self.body_rotations(xx)  # (N, Jb, 3, 3)
        gather = self._twin_gather()
        if gather is not None:
            src, sign = gather
            v = rot.reshape(xx.shape[0], -1)[:, src]
            v *= sign
        else:
            perm, a, b = self._mirror()
            out = np.empty_like(rot)
            out[:, perm] = a[None] @ rot @ b[None]
            v = rotation_to_6d(out).reshape(xx.shape[0], self.dim)
        return v[0] if single else v

    def _twin_gather(self) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
        """Cached (src (P,), sign (P,)) with twin(x)[:, p] = sign[p] * R9[:, src[p]], R9 the
        body rotations (N, Jb * 9) flattened; None when a factor is not a signed permutation.
        Column c of A R B is s_b A R[:, k] (k: the row of B's nonzero in column c), row r of
        A y is s_a y[l] (l: the column of A's nonzero in row r)."""
        cached = self.__dict__.get("_twin_gather_cache", False)
        if cached is not False:
            return cached
        perm, a, b = self._mirror()

        def signed_perm(m: NDArray[np.float64]) -> bool:
            r = np.round(m)
            return bool(np.allclose(m, r) and np.all(np.abs(r).sum(0) == 1))

        result = None
        if all(signed_perm(m) for m in a) and all(signed_perm(m) for m in b):
            src = np.zeros(self.dim, np.int64)
            sign = np.zeros(self.dim)
            for n in range(len(perm)):
                la = np.argmax(np.abs(a[n]), axis=1)
                for c in range(2):
                    kb = int(np.argmax(np.abs(b[n][:, c])))
                    for r in range(3):
                        dst = 6 * perm[n] + 3 * c + r
                        src[dst] = 9 * n + 3 * la[r] + kb
                        sign[dst] = np.sign(a[n][r, la[r]]) * np.sign(b[n][kb, c])
            result = (src, sign)
        object.__setattr__(self, "_twin_gather_cache", result)
        return result

    def heading(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """The body's heading in the camera frame, x (N, P) -> (N,) radians: the azimuth
        atan2(f_x, f_z) of the pelvis's forward axis f (left x up) on the camera's x-z plane
        (the ground plane of a level camera): 0 = facing away from the camera (walking
        into the picture), +-pi = facing it, +pi/2 = facing image right. The twin's heading
        is pi - heading."""
        xx = self._check_x(x)
        self._mirror()
        return kernels.heading(
            kernels.arg(xx, np.float64), kernels.arg(self._forward_axis, np.float64)
        )

    def heading_numpy(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """`heading` by NumPy array operations: the reference formulation of the kernel."""
        xx = self._check_x(x)
        self._mirror()
        r = rotation_from_6d(xx[:, :6])
        f = self._forward_axis
        return np.arctan2(r[:, 0] @ f, r[:, 2] @ f)

    def twin_variances(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Diagonal variances (N, P) of pose vectors -> those of their twins (same shape):
        the entries follow the signed permutations of :meth:`twin`; an entry taken from a
        rotation's third column (not stored in 6-D) gets its joint's mean variance."""
        vv = self._check_x(v)
        src, from_mean = self._twin_variance_map()
        out = vv[:, src]
        if from_mean.any():
            block_mean = vv.reshape(vv.shape[0], -1, 6).mean(axis=2)  # (N, Jb)
            out[:, from_mean] = block_mean[:, src[from_mean] // 6]
        return out

    def _twin_variance_map(self) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Cached gather (P,) for twin_variances and the entries (P,) that take a joint's
        mean instead (their source column is the third one)."""
        cached = self.__dict__.get("_twin_var_cache")
        if cached is not None:
            return cached
        perm, a, b = self._mirror()
        src = np.zeros(self.dim, np.int64)
        from_mean = np.zeros(self.dim, bool)
        for j in range(len(perm)):
            ra, cb = np.argmax(np.abs(a[j]), axis=1), np.argmax(np.abs(b[j]), axis=0)
            for c in range(2):
                dst = 6 * perm[j] + 3 * c + np.arange(3)
                if cb[c] < 2:
                    src[dst] = 6 * j + 3 * cb[c] + ra
                else:
                    src[dst], from_mean[dst] = 6 * j, True
        object.__setattr__(self, "_twin_var_cache", (src, from_mean))
        return src, from_mean

    # -- persistence ----------------------------------------------------------------------
    def to_json(self) -> str:
        return json.dumps(
            {
                "format_version": FORMAT_VERSION,
                "skeleton": json.loads(self.skeleton.to_json()),
                "pelvis": self.pelvis,
                "body_joints": list(self.body_joints),
                "rest_rot": self.rest_rot.tolist(),
                "translations": self.translations.tolist(),
            }
        )

    @classmethod
    def from_json(cls, s: str) -> PoseSpace:
        try:
            d = json.loads(s)
            if d.get("format_version") != FORMAT_VERSION:
                raise ModelError(
                    f"pose space format version {d.get('format_version')}, "
                    f"expected {FORMAT_VERSION}"
                )
            return cls(
                Skeleton.from_json(json.dumps(d["skeleton"])),
                d["pelvis"],
                tuple(d["body_joints"]),
                np.asarray(d["rest_rot"], dtype=np.float64),
                np.asarray(d["translations"], dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ModelError(f"pose space JSON is not valid ({type(e).__name__}: {e})") from None

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        """{prefix + "pose_space": unicode array holding the JSON}."""
        return {f"{prefix}pose_space": np.array(self.to_json())}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str) -> PoseSpace:
        key = f"{prefix}pose_space"
        if key not in arrays:
            raise ModelError(f"model file lacks array {key!r}")
        return cls.from_json(str(np.asarray(arrays[key])[()]))


# ---------------------------------------------------------------------------------------
# Error metrics
# ---------------------------------------------------------------------------------------


def rms_angle_error_deg(
    euler_pred: NDArray[np.float64], euler_true: NDArray[np.float64]
) -> NDArray[np.float64]:
    """RMS over angles of the wrapped differences (in [-180, 180)) per frame: (N, A) -> (N,)."""
    a, b = np.atleast_2d(euler_pred), np.atleast_2d(euler_true)
    if a.shape != b.shape:
        raise ShapeError(f"euler_pred {a.shape} and euler_true {b.shape} must have the same shape")
    d = (a - b + 180.0) % 360.0 - 180.0
    return np.sqrt(np.mean(d * d, axis=1))


def geodesic_error_deg(
    space: PoseSpace, x_pred: NDArray[np.float64], x_true: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Per body joint rotation angle between predicted and true poses: (N, P) x2 -> (N, Jb)
    degrees."""
    return rotation_angle_deg(space.body_rotations(x_pred), space.body_rotations(x_true))


def joint_error_mm(j_pred: NDArray[np.float64], j_true: NDArray[np.float64]) -> NDArray[np.float64]:
    """Mean per-joint Euclidean distance: (N, J, 3) x2 -> (N,) mm."""
    a, b = np.asarray(j_pred, dtype=np.float64), np.asarray(j_true, dtype=np.float64)
    if a.shape != b.shape or a.ndim != 3 or a.shape[-1] != 3:
        raise ShapeError(f"j_pred {a.shape} and j_true {b.shape} must both be (N, J, 3)")
    return np.linalg.norm(a - b, axis=-1).mean(axis=1)
