"""Motion-capture data: BVH and CMU ASF/AMC readers, resampling and forward kinematics.

Everything is converted on load to one in-memory form:

* `Skeleton` — joint names, parents (topological order, -1 for the root), rest offsets
  in mm (in the parent's frame), the file's channel names per joint, end-site offsets,
  and (ASF only) the per-bone `axis` rotation C.
* `Motion` — the file's channels per frame, (F, C), rotations in degrees as in the file,
  positions converted to mm, plus the frame rate.

Local rotations (parent <- child) follow each format's convention:

* BVH: ``L = R_a(c1) R_b(c2) R_c(c3)`` for rotation channels listed ``a, b, c`` (so
  ``Zrotation Xrotation Yrotation`` gives ``Rz Rx Ry``, intrinsic Z-X-Y).
* ASF/AMC (CMU, as in the database's own viewer): every bone has an axis frame
  ``C = Rz(az) Ry(ay) Rx(ax)`` given in world coordinates at rest and its AMC angles give
  ``M = Rz(rz) Ry(ry) Rx(rx)`` about those axes (the listed dof order is the order of
  application). With rest frames aligned to the world, the local rotation is
  ``L = C M C^-1`` and the child joint sits at the parent's end, offset by the parent
  bone's ``direction * length``. Joint positions then follow the usual chain
  ``p_child = p_parent + G_parent t_child``, ``G_child = G_parent L_child``.

Lengths are millimetres: BVH units are guessed from the skeleton's size (Bandai uses
centimetres) unless given; ASF lengths are in inches divided by ``:units length``
(``mm = value / length * 25.4``).
"""

from __future__ import annotations

import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .errors import InputError, MotionFormatError, ShapeError

_AXES = {"X": 0, "Y": 1, "Z": 2}
_ROT_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_POS_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ASF_DOF = {
    "rx": "Xrotation", "ry": "Yrotation", "rz": "Zrotation",
    "tx": "Xposition", "ty": "Yposition", "tz": "Zposition",
}  # fmt: skip


def euler_to_matrix(order: str, angles_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """R = R_order[0] R_order[1] ... for angles (..., len(order)) in degrees -> (..., 3, 3).

    Intrinsic rotations in `order` (the BVH channel convention; scipy's upper-case
    sequences); `order` may have 0-3 axes.
    """
    a = np.asarray(angles_deg, dtype=np.float64)
    lead = a.shape[:-1]
    if not order:
        return np.broadcast_to(np.eye(3), lead + (3, 3)).copy()
    flat = a.reshape(-1, len(order))
    from scipy.spatial.transform import Rotation  # here: ~50 ms to import, not used by `run`

    return Rotation.from_euler(order.upper(), flat, degrees=True).as_matrix().reshape(lead + (3, 3))


def _complete_order(order: str) -> tuple[str, list[int]]:
    """A 3-axis order containing `order` and the positions of its axes in it.

    A missing axis goes in the middle (two given axes) or last (one), where the Tait-Bryan
    decomposition keeps it at exactly zero for rotations about the given axes only, so
    their angles come back over the full +-180 degree range.
    """
    missing = [a for a in "XYZ" if a not in order]
    if len(order) == 2:
        return order[0] + missing[0] + order[1], [0, 2]
    if len(order) == 1:
        return order + "".join(missing), [0]
    return order, [0, 1, 2]


def matrix_to_euler(order: str, rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """Inverse of `euler_to_matrix`: (..., 3, 3) -> (..., len(order)) degrees.

    For fewer than three axes the rotation is decomposed with the missing axes added and
    their angles dropped (exact when the rotation really is about the given axes only).
    """
    rot = np.asarray(rot, dtype=np.float64)
    lead = rot.shape[:-2]
    if not order:
        return np.zeros(lead + (0,))
    full, keep = _complete_order(order)
    flat = rot.reshape(-1, 3, 3)
    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gimbal lock: scipy picks one of the solutions
        ang = Rotation.from_matrix(flat).as_euler(full, degrees=True)
    return ang[:, keep].reshape(lead + (len(order),))


def project_to_rotation(m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Nearest rotation matrices (SVD, det +1) to (..., 3, 3) matrices."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy.

    names: (J,) joint names. parents: int64 (J,), -1 for the root, parents[j] < j.
    offsets: (J, 3) mm, rest offset of each joint from its parent in the parent's frame.
    channels: per joint, the file's channel names ("Xposition", "Zrotation", ...), in the
    order the file stores their values. end_offsets: (J, 3) mm end-site offset of leaf
    joints (zero otherwise). source_format: "bvh" or "asf".
    axis: (J, 3, 3) ASF bone axis rotations C (identity for BVH); None means identity.
    units_mm: mm per length unit of the source file (the offsets here are already mm).
    angle_unit: "deg" or "rad", the source file's angle unit (channels here are degrees).
    """

    names: tuple[str, ...]
    parents: NDArray[np.int64]
    offsets: NDArray[np.float64]
    channels: tuple[tuple[str, ...], ...]
    end_offsets: NDArray[np.float64]
    source_format: str
    axis: NDArray[np.float64] | None = None
    units_mm: float = 1.0
    angle_unit: str = "deg"
    _children: tuple[tuple[int, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        j = len(self.names)
        parents = np.asarray(self.parents, dtype=np.int64)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", np.asarray(self.offsets, dtype=np.float64))
        object.__setattr__(self, "end_offsets", np.asarray(self.end_offsets, dtype=np.float64))
        axis = (
            np.broadcast_to(np.eye(3), (j, 3, 3)).copy()
            if self.axis is None
            else np.asarray(self.axis, float)
        )
        object.__setattr__(self, "axis", axis)
        if (
            parents.shape != (j,)
            or self.offsets.shape != (j, 3)
            or self.end_offsets.shape != (j, 3)
        ):
            raise ShapeError(
                f"Skeleton: {j} names need parents ({j},), offsets ({j}, 3), "
                f"end_offsets ({j}, 3); got "
                f"{parents.shape}, {self.offsets.shape}, {self.end_offsets.shape}"
            )
        if axis.shape != (j, 3, 3) or len(self.channels) != j:
            raise ShapeError(f"Skeleton: axis must be ({j}, 3, 3) and channels have {j} entries")
        if (
            j == 0
            or parents[0] != -1
            or np.any(parents[1:] < 0)
            or np.any(parents[1:] >= np.arange(1, j))
        ):
            raise ShapeError(
                "Skeleton.parents must be topologically ordered: -1 for joint 0, parents[j] < j"
            )
        if self.source_format not in ("bvh", "asf"):
            raise ShapeError(
                f"Skeleton.source_format must be 'bvh' or 'asf', got {self.source_format!r}"
            )
        known = set(_ROT_CHANNELS + _POS_CHANNELS)
        for name, chans in zip(self.names, self.channels):
            bad = [c for c in chans if c not in known]
            if bad:
                raise MotionFormatError(f"joint {name}: unknown channel name {bad[0]!r}")
        kids: list[list[int]] = [[] for _ in range(j)]
        for c in range(1, j):
            kids[parents[c]].append(c)
        object.__setattr__(self, "_children", tuple(tuple(k) for k in kids))

    # -- structure -------------------------------------------------------------------
    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def children(self) -> tuple[tuple[int, ...], ...]:
        """Children indices of every joint."""
        return self._children

    def index(self, name: str) -> int:
        """Index of joint `name`; InputError if there is none."""
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(
                f"skeleton has no joint {name!r} (joints: {', '.join(self.names)})"
            ) from None

    def channel_slices(self) -> list[slice]:
        """Per joint, its columns in Motion.channels."""
        out, start = [], 0
        for c in self.channels:
            out.append(slice(start, start + len(c)))
            start += len(c)
        return out

    def rotation_channels(self, j: int) -> tuple[str, ...]:
        """The joint's rotation channel names in file order."""
        return tuple(c for c in self.channels[j] if c.endswith("rotation"))

    def rotation_order(self, j: int) -> str:
        """Axes of the joint's rotation as a matrix product, e.g. "ZXY" means Rz Rx Ry.

        BVH: the channel order. ASF: the listed dofs are applied in order about fixed axes,
        so the product is their reverse (CMU "rx ry rz" -> "ZYX").
        """
        axes = "".join(c[0] for c in self.rotation_channels(j))
        return axes[::-1] if self.source_format == "asf" else axes

    def ancestors(self, j: int) -> list[int]:
        """Joints above j, nearest first."""
        out = []
        p = int(self.parents[j])
        while p >= 0:
            out.append(p)
            p = int(self.parents[p])
        return out

    def is_descendant(self, j: int, of: int) -> bool:
        return j == of or of in self.ancestors(j)

    # -- persistence -----------------------------------------------------------------
    def to_json(self) -> str:
        """The skeleton as a JSON string (travels inside dataset and model npz files)."""
        return json.dumps(
            {
                "names": list(self.names),
                "parents": self.parents.tolist(),
                "offsets": self.offsets.tolist(),
                "channels": [list(c) for c in self.channels],
                "end_offsets": self.end_offsets.tolist(),
                "source_format": self.source_format,
                "axis": self.axis.tolist(),  # type: ignore[union-attr]
                "units_mm": self.units_mm,
                "angle_unit": self.angle_unit,
            }
        )

    @classmethod
    def from_json(cls, s: str) -> Skeleton:
        try:
            d = json.loads(s)
            return cls(
                names=tuple(d["names"]),
                parents=np.asarray(d["parents"], dtype=np.int64),
                offsets=np.asarray(d["offsets"], dtype=np.float64),
                channels=tuple(tuple(c) for c in d["channels"]),
                end_offsets=np.asarray(d["end_offsets"], dtype=np.float64),
                source_format=d["source_format"],
                axis=np.asarray(d["axis"], dtype=np.float64),
                units_mm=float(d.get("units_mm", 1.0)),
                angle_unit=str(d.get("angle_unit", "deg")),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"skeleton JSON is not valid ({type(e).__name__}: {e})") from None

    def __repr__(self) -> str:
        return (
            f"Skeleton({self.n_joints} joints, {self.n_channels} channels, "
            f"{self.source_format}, root {self.names[0]!r})"
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Skeleton) and self.to_json() == other.to_json()

    __hash__ = None  # type: ignore[assignment]

    # -- rotations ---------------------------------------------------------------------
    def local_rotations_from_channels(self, channels: NDArray[np.float64]) -> NDArray[np.float64]:
        """Channels (F, C) -> local rotations (F, J, 3, 3), parent <- child (see module doc)."""
        channels = np.asarray(channels, dtype=np.float64)
        if channels.ndim != 2 or channels.shape[1] != self.n_channels:
            raise ShapeError(f"channels must be (F, {self.n_channels}), got {channels.shape}")
        f = channels.shape[0]
        out = np.empty((f, self.n_joints, 3, 3))
        for j, sl in enumerate(self.channel_slices()):
            names = self.channels[j]
            cols = [sl.start + k for k, c in enumerate(names) if c.endswith("rotation")]
            order = "".join(names[k - sl.start][0] for k in cols)
            vals = channels[:, cols]
            if self.source_format == "asf":
                order, vals = order[::-1], vals[:, ::-1]
                m = euler_to_matrix(order, vals)
                c = self.axis[j]  # type: ignore[index]
                out[:, j] = c @ m @ c.T
            else:
                out[:, j] = euler_to_matrix(order, vals)
        return out

    def channels_from_local_rotations(
        self, local_rot: NDArray[np.float64], translations: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Inverse of `local_rotations_from_channels`: (F, J, 3, 3) -> (F, C) degrees / mm.

        translations: (F, J, 3) mm for the position channels (offsets if None). Each angle
        channel is unwrapped over frames so sequences stay continuous.
        """
        local_rot = np.asarray(local_rot, dtype=np.float64)
        f = local_rot.shape[0]
        if translations is None:
            translations = np.broadcast_to(self.offsets, (f, self.n_joints, 3))
        out = np.zeros((f, self.n_channels))
        for j, sl in enumerate(self.channel_slices()):
            names = self.channels[j]
            rot_cols = [k for k, c in enumerate(names) if c.endswith("rotation")]
            order = "".join(names[k][0] for k in rot_cols)
            if rot_cols:
                r = local_rot[:, j]
                if self.source_format == "asf":
                    c = self.axis[j]  # type: ignore[index]
                    ang = matrix_to_euler(order[::-1], c.T @ r @ c)[:, ::-1]
                else:
                    ang = matrix_to_euler(order, r)
                if f > 1:
                    ang = np.unwrap(ang, period=360.0, axis=0)
                out[:, [sl.start + k for k in rot_cols]] = ang
            for k, c in enumerate(names):
                if c.endswith("position"):
                    out[:, sl.start + k] = translations[:, j, _AXES[c[0]]]
        return out

    def translations_from_channels(self, channels: NDArray[np.float64]) -> NDArray[np.float64]:
        """(F, C) -> (F, J, 3) mm: each joint's translation from its parent (offset unless
        the joint has position channels, which then replace the offset axis by axis)."""
        f = channels.shape[0]
        out = np.broadcast_to(self.offsets, (f, self.n_joints, 3)).copy()
        for j, sl in enumerate(self.channel_slices()):
            for k, c in enumerate(self.channels[j]):
                if c.endswith("position"):
                    out[:, j, _AXES[c[0]]] = channels[:, sl.start + k]
        return out


@dataclass(frozen=True, eq=False)
class Motion:
    """One mocap clip.

    skeleton: its Skeleton. channels: float64 (F, C) as in the file, rotations in degrees,
    positions in mm. frame_rate: frames per second. name: the clip name (file stem).
    """

    skeleton: Skeleton
    channels: NDArray[np.float64]
    frame_rate: float
    name: str

    def __post_init__(self) -> None:
        ch = np.asarray(self.channels, dtype=np.float64)
        object.__setattr__(self, "channels", ch)
        if ch.ndim != 2 or ch.shape[1] != self.skeleton.n_channels:
            raise ShapeError(
                f"Motion.channels must be (F, {self.skeleton.n_channels}), got {ch.shape}"
            )
        if not self.frame_rate > 0:
            raise ShapeError(f"Motion.frame_rate must be > 0, got {self.frame_rate}")

    def __repr__(self) -> str:
        return (
            f"Motion({self.name!r}, {self.n_frames} frames at {self.frame_rate:g} fps, "
            f"{self.skeleton.n_joints} joints, {self.skeleton.source_format})"
        )

    @property
    def n_frames(self) -> int:
        return int(self.channels.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.n_frames - 1) / self.frame_rate

    def local_rotations(self) -> NDArray[np.float64]:
        """(F, J, 3, 3) float64 local rotations, parent <- child."""
        return self.skeleton.local_rotations_from_channels(self.channels)

    def translations(self) -> NDArray[np.float64]:
        """(F, J, 3) mm translation of every joint from its parent, in the parent's frame."""
        return self.skeleton.translations_from_channels(self.channels)

    def root_positions(self) -> NDArray[np.float64]:
        """(F, 3) mm world position of the root joint."""
        return self.translations()[:, 0]

    def joint_positions(self) -> NDArray[np.float64]:
        """(F, J, 3) world joint positions in mm by forward kinematics."""
        tr = self.translations()
        return forward_kinematics(self.skeleton, self.local_rotations(), tr[:, 0], tr)[0]

    def slice(self, start: int, stop: int | None = None, step: int = 1) -> Motion:
        """Frames [start:stop:step] (frame rate divided by step)."""
        return Motion(
            self.skeleton, self.channels[start:stop:step], self.frame_rate / step, self.name
        )


def forward_kinematics(
    skeleton: Skeleton,
    local_rot: NDArray[np.float64],
    root_pos: NDArray[np.float64],
    translations: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Forward kinematics, vectorised over frames.

    local_rot: (F, J, 3, 3) parent <- child. root_pos: (F, 3) mm. translations: optional
    (F, J, 3) or (J, 3) per-joint translations from the parent (default: skeleton offsets);
    the root's is replaced by root_pos.
    Returns positions (F, J, 3) mm and global rotations (F, J, 3, 3) (world <- joint):
    G_j = G_parent L_j, p_j = p_parent + G_parent t_j.
    """
    local_rot = np.asarray(local_rot, dtype=np.float64)
    j_n = skeleton.n_joints
    if local_rot.ndim != 4 or local_rot.shape[1:] != (j_n, 3, 3):
        raise ShapeError(f"local_rot must be (F, {j_n}, 3, 3), got {local_rot.shape}")
    f = local_rot.shape[0]
    root_pos = np.broadcast_to(np.asarray(root_pos, dtype=np.float64), (f, 3))
    if translations is None:
        translations = skeleton.offsets
    translations = np.broadcast_to(np.asarray(translations, dtype=np.float64), (f, j_n, 3))
    pos = np.empty((f, j_n, 3))
    glob = np.empty((f, j_n, 3, 3))
    pos[:, 0] = root_pos
    glob[:, 0] = local_rot[:, 0]
    for j in range(1, j_n):
        p = skeleton.parents[j]
        glob[:, j] = glob[:, p] @ local_rot[:, j]
        pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", glob[:, p], translations[:, j])
    return pos, glob


# ---------------------------------------------------------------------------------------
# BVH
# ---------------------------------------------------------------------------------------

_UNIT_CANDIDATES_MM = (1.0, 10.0, 25.4, 1000.0)


def _guess_unit_mm(parents: NDArray[np.int64], offsets: NDArray[np.float64]) -> float:
    """Pick mm per file unit so the skeleton's longest leaf-to-leaf bone path is ~1.6 m.

    offsets: (J, 3) per-joint translations in file units (zero for free-moving joints).
    """
    j = len(parents)
    length = np.linalg.norm(offsets, axis=1)
    length[0] = 0.0
    # depth-wise path length from the root, then the tree diameter via the two longest branches
    best = np.zeros(j)  # longest downward path from each joint
    diameter = 0.0
    for c in range(j - 1, 0, -1):
        p = parents[c]
        cand = best[c] + length[c]
        diameter = max(diameter, best[p] + cand)
        best[p] = max(best[p], cand)
    if diameter <= 0:
        return 1.0
    return float(min(_UNIT_CANDIDATES_MM, key=lambda u: abs(np.log(diameter * u / 1600.0))))


def read_bvh(path: str | Path, length_unit_mm: float | None = None) -> Motion:
    """Read a BVH file.

    length_unit_mm: mm per file length unit; None guesses it from the skeleton's size
    (Bandai: centimetres -> 10). A joint with position channels translates by them instead
    of its OFFSET. Raises MotionFormatError for a malformed or truncated file.
    """
    p = Path(path)
    try:
        text = p.read_text(errors="replace")
    except OSError as e:
        raise InputError(f"{p}: cannot read BVH file ({e.strerror})") from None
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise MotionFormatError(f"{p}: no MOTION section")
    tokens = head.split()
    if not tokens or tokens[0] != "HIERARCHY":
        raise MotionFormatError(f"{p}: does not start with HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_offsets: dict[int, list[float]] = {}
    stack: list[int] = []  # joint indices; -2 marks an End Site block
    pending_end = False
    i = 1
    known = set(_ROT_CHANNELS + _POS_CHANNELS)
    try:
        while i < len(tokens):
            t = tokens[i]
            if t in ("ROOT", "JOINT"):
                names.append(tokens[i + 1])
                parents.append(_last_joint(stack) if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append(())
                i += 2
            elif t == "End":
                pending_end = True
                i += 2
            elif t == "{":
                stack.append(-2 if pending_end else len(names) - 1)
                pending_end = False
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                v = [float(x) for x in tokens[i + 1 : i + 4]]
                if stack[-1] == -2:
                    end_offsets[_last_joint(stack)] = v
                else:
                    offsets[stack[-1]] = v
                i += 4
            elif t == "CHANNELS":
                if not stack or stack[-1] < 0:
                    raise MotionFormatError(f"{p}: CHANNELS outside a joint (in an End Site?)")
                n = int(tokens[i + 1])
                ch = tuple(tokens[i + 2 : i + 2 + n])
                if len(ch) != n:
                    raise IndexError("CHANNELS list cut short")
                if len(set(ch)) != len(ch):
                    raise MotionFormatError(
                        f"{p}: joint {names[stack[-1]]}: a channel is listed twice ({' '.join(ch)})"
                    )
                bad = [c for c in ch if c not in known]
                if bad:
                    raise MotionFormatError(
                        f"{p}: joint {names[stack[-1]]}: unknown channel name {bad[0]!r} "
                        f"(expected X/Y/Z position/rotation)"
                    )
                channels[stack[-1]] = ch
                i += 2 + n
            else:
                raise MotionFormatError(f"{p}: unexpected token {t!r} in HIERARCHY")
    except (IndexError, ValueError, StopIteration) as e:
        raise MotionFormatError(f"{p}: malformed HIERARCHY ({e})") from None
    if stack:
        raise MotionFormatError(f"{p}: HIERARCHY has unbalanced braces")
    if not names:
        raise MotionFormatError(f"{p}: HIERARCHY has no joints")
    par = np.asarray(parents, dtype=np.int64)
    off = np.asarray(offsets, dtype=np.float64)
    end = np.zeros_like(off)
    for j, v in end_offsets.items():
        end[j] = v
    m = re.match(r"\s*Frames:\s*(\d+)\s*Frame Time:\s*([0-9.eE+-]+)", motion)
    if not m:
        raise MotionFormatError(f"{p}: MOTION section lacks 'Frames:' / 'Frame Time:'")
    n_frames, frame_time = int(m.group(1)), float(m.group(2))
    if not (math.isfinite(frame_time) and frame_time > 0):
        raise MotionFormatError(f"{p}: Frame Time must be a finite number > 0, got {frame_time}")
    try:
        values = np.array(motion[m.end() :].split(), dtype=np.float64)
    except ValueError as e:
        raise MotionFormatError(f"{p}: non-numeric value in MOTION data ({e})") from None
    c = sum(len(ch) for ch in channels)
    if values.size < n_frames * c:
        raise MotionFormatError(
            f"{p}: truncated: {values.size} values for {n_frames} frames x {c} channels "
            f"(expected {n_frames * c}, {values.size // max(c, 1)} complete frames)"
        )
    if values.size > n_frames * c:
        raise MotionFormatError(
            f"{p}: {values.size} values, more than {n_frames} frames x {c} channels"
        )
    data = values.reshape(n_frames, c)
    if length_unit_mm is None:
        raw = Skeleton(tuple(names), par, off, tuple(channels), end, "bvh")
        tr = raw.translations_from_channels(data)
        moving = np.any(tr.std(axis=0) > 1e-6 * (1.0 + np.abs(tr).mean(axis=0)), axis=1)
        unit = _guess_unit_mm(par, np.where(moving[:, None], 0.0, tr.mean(axis=0)))
    else:
        unit = float(length_unit_mm)
    skel = Skeleton(
        tuple(names), par, off * unit, tuple(channels), end * unit, "bvh", units_mm=unit
    )
    pos_cols = [
        k for k, name in enumerate(ch for cs in channels for ch in cs) if name.endswith("position")
    ]
    data[:, pos_cols] *= unit
    rate = 1.0 / frame_time
    if abs(rate - round(rate)) < 1e-3:
        rate = float(round(rate))
    return Motion(skel, data, rate, p.stem)


def _last_joint(stack: list[int]) -> int:
    return next(s for s in reversed(stack) if s >= 0)


# ---------------------------------------------------------------------------------------
# ASF / AMC
# ---------------------------------------------------------------------------------------


def _finite(tok: str, p: Path, what: str) -> float:
    v = float(tok)
    if not math.isfinite(v):
        raise MotionFormatError(f"{p}: {what} must be a finite number, got {tok!r}")
    return v


def _vec3(toks: list[str], p: Path, what: str) -> NDArray[np.float64]:
    """The three finite numbers after a keyword (`toks[1:4]`)."""
    if len(toks) < 4:
        raise MotionFormatError(f"{p}: {what} needs 3 numbers, got {' '.join(toks[1:])!r}")
    return np.array([_finite(v, p, what) for v in toks[1:4]])


def _axis_order(tok: str, p: Path, what: str) -> str:
    order = tok.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise MotionFormatError(f"{p}: {what} order must be a permutation of XYZ, got {tok!r}")
    return order


def read_asf(path: str | Path) -> Skeleton:
    """Read a CMU ASF skeleton (lengths -> mm, angles of `axis` in the file's unit)."""
    p = Path(path)
    try:
        lines = p.read_text(errors="replace").splitlines()
    except OSError as e:
        raise InputError(f"{p}: cannot read ASF file ({e.strerror})") from None
    length_scale, deg = 1.0, True
    root_order: list[str] = []
    root_axis_order = "XYZ"
    root_pos = np.zeros(3)
    root_orient = np.zeros(3)
    bones: dict[str, dict] = {}
    hierarchy: list[tuple[str, list[str]]] = []
    section = ""
    cur: dict | None = None
    try:
        for raw in lines:
            line = raw.split("#", 1)[0].strip()
            if not line:
                continue
            if line.startswith(":"):
                parts = line.split()
                section = parts[0][1:].lower()
                continue
            toks = line.split()
            key = toks[0].lower()
            if section == "units":
                if key == "length":
                    length_scale = float(toks[1])
                    if not (math.isfinite(length_scale) and length_scale > 0):
                        raise MotionFormatError(f"{p}: :units length must be > 0, got {toks[1]}")
                elif key == "angle":
                    deg = toks[1].lower().startswith("deg")
            elif section == "root":
                if key == "order":
                    root_order = [t.lower() for t in toks[1:]]
                elif key == "axis":
                    root_axis_order = _axis_order(toks[1], p, "root axis")
                elif key == "position":
                    root_pos = _vec3(toks, p, "root position")
                elif key == "orientation":
                    root_orient = _vec3(toks, p, "root orientation")
            elif section == "bonedata":
                if key == "begin":
                    cur = {
                        "dof": [],
                        "axis": np.zeros(3),
                        "axis_order": "XYZ",
                        "direction": np.zeros(3),
                        "length": 0.0,
                    }
                elif key == "end":
                    if cur is None or "name" not in cur:
                        raise MotionFormatError(f"{p}: bone without a name in :bonedata")
                    bones[cur["name"]] = cur
                    cur = None
                elif cur is not None:
                    if key == "name":
                        cur["name"] = toks[1]
                    elif key == "direction":
                        cur["direction"] = _vec3(toks, p, "bone direction")
                    elif key == "length":
                        cur["length"] = _finite(toks[1], p, "bone length")
                    elif key == "axis":
                        cur["axis"] = _vec3(toks, p, "bone axis")
                        order = toks[4] if len(toks) > 4 else "XYZ"
                        cur["axis_order"] = _axis_order(order, p, "bone axis")
                    elif key == "dof":
                        cur["dof"] = [t.lower() for t in toks[1:]]
            elif section == "hierarchy":
                if key in ("begin", "end"):
                    continue
                hierarchy.append((toks[0], toks[1:]))
    except (IndexError, ValueError) as e:
        raise MotionFormatError(f"{p}: malformed ASF ({e})") from None
    if not hierarchy:
        raise MotionFormatError(f"{p}: no :hierarchy section")
    to_mm = 25.4 / length_scale

    def ang(v: NDArray[np.float64]) -> NDArray[np.float64]:
        return v if deg else np.rad2deg(v)

    def dof_channels(dofs: list[str], where: str) -> tuple[str, ...]:
        out = []
        for d in dofs:
            if d not in _ASF_DOF:
                raise MotionFormatError(
                    f"{p}: {where}: unknown channel name {d!r} (expected rx ry rz tx ty tz)"
                )
            out.append(_ASF_DOF[d])
        if len(set(out)) != len(out):
            raise MotionFormatError(f"{p}: {where}: a channel is listed twice ({' '.join(dofs)})")
        return tuple(out)

    kids: dict[str, list[str]] = {}
    for parent, cs in hierarchy:
        kids.setdefault(parent, []).extend(cs)
    names: list[str] = []
    parents: list[int] = []
    order = [("root", -1)]
    while order:  # depth-first in listing order
        name, par = order.pop()
        if name != "root" and name not in bones:
            raise MotionFormatError(f"{p}: :hierarchy names bone {name!r} that :bonedata lacks")
        if name in names:
            raise MotionFormatError(f"{p}: bone {name!r} appears twice in :hierarchy")
        names.append(name)
        parents.append(par)
        idx = len(names) - 1
        order.extend((c, idx) for c in reversed(kids.get(name, [])))
    j = len(names)
    offsets = np.zeros((j, 3))
    end = np.zeros((j, 3))
    axis = np.zeros((j, 3, 3))
    chans: list[tuple[str, ...]] = []
    vec = {n: bones[n]["direction"] * bones[n]["length"] * to_mm for n in names if n != "root"}
    for k, n in enumerate(names):
        if n == "root":
            offsets[k] = root_pos * to_mm
            axis[k] = euler_to_matrix(
                root_axis_order[::-1], ang(root_orient)[[_AXES[a] for a in root_axis_order[::-1]]]
            )
            chans.append(dof_channels(root_order, "root order"))
            continue
        b = bones[n]
        par = names[parents[k]]
        offsets[k] = 0.0 if par == "root" else vec[par]
        ao = b["axis_order"]
        axis[k] = euler_to_matrix(ao[::-1], ang(b["axis"])[[_AXES[a] for a in ao[::-1]]])
        chans.append(dof_channels(b["dof"], f"bone {n} dof"))
        if not kids.get(n):
            end[k] = vec[n]
    return Skeleton(
        tuple(names), np.asarray(parents, np.int64), offsets, tuple(chans), end, "asf", axis,
        units_mm=to_mm, angle_unit="deg" if deg else "rad",
    )  # fmt: skip


def read_amc(path: str | Path, skeleton: Skeleton, frame_rate: float = 120.0) -> Motion:
    """Read a CMU AMC motion for `skeleton` (from read_asf). CMU captures at 120 Hz.

    Values are in the ASF's units (skeleton.units_mm, skeleton.angle_unit); positions are
    converted to mm and angles to degrees. Raises MotionFormatError for an AMC bone not in
    the ASF or a wrong number of values.
    """
    p = Path(path)
    if skeleton.source_format != "asf":
        raise InputError(f"{p}: AMC needs an ASF skeleton, got a {skeleton.source_format} one")
    try:
        text = p.read_text(errors="replace")
    except OSError as e:
        raise InputError(f"{p}: cannot read AMC file ({e.strerror})") from None
    to_mm, radians = skeleton.units_mm, skeleton.angle_unit == "rad"
    lines = [ln.strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith(("#", ":"))]
    frame_starts = [k for k, ln in enumerate(lines) if ln.isdigit()]
    if not frame_starts:
        raise MotionFormatError(f"{p}: no frames")
    lines = lines[frame_starts[0] :]
    names: list[str] = []
    vals: list[str] = []
    counts: list[int] = []
    for ln in lines:
        if ln.isdigit():
            continue
        name, _, rest = ln.partition(" ")
        names.append(name)
        vals.append(rest)
        counts.append(len(rest.split()))
    n_frames = len(frame_starts)
    per_frame = frame_starts[1] - frame_starts[0] - 1 if n_frames > 1 else len(names)
    if per_frame <= 0 or len(names) != n_frames * per_frame:
        raise MotionFormatError(
            f"{p}: frames do not all list the same {per_frame} bones "
            f"({len(names)} bone lines for {n_frames} frames)"
        )
    grid = np.asarray(names).reshape(n_frames, per_frame)
    if np.any(grid != grid[0]):
        f_bad = int(np.argmax(np.any(grid != grid[0], axis=1)))
        raise MotionFormatError(f"{p}: frame {f_bad + 1} lists different bones from frame 1")
    first = [str(n) for n in grid[0]]
    for n in first:
        if n not in skeleton.names:
            raise MotionFormatError(f"{p}: AMC bone {n!r} is not in the ASF skeleton")
    cnt = np.asarray(counts).reshape(n_frames, per_frame)
    slices = skeleton.channel_slices()
    for k, n in enumerate(first):
        want = len(skeleton.channels[skeleton.index(n)])
        if np.any(cnt[:, k] != want):
            f_bad = int(np.argmax(cnt[:, k] != want))
            raise MotionFormatError(
                f"{p}: frame {f_bad + 1}: bone {n} has {cnt[f_bad, k]} values, "
                f"expected {want} (ASF dof)"
            )
    try:
        flat = np.array(" ".join(vals).split(), dtype=np.float64).reshape(n_frames, -1)
    except ValueError as e:
        raise MotionFormatError(f"{p}: non-numeric AMC value ({e})") from None
    cols = np.concatenate(
        [np.arange(slices[skeleton.index(n)].start, slices[skeleton.index(n)].stop) for n in first]
    )
    data = np.zeros((n_frames, skeleton.n_channels))
    data[:, cols] = flat
    all_ch = [c for cs in skeleton.channels for c in cs]
    pos = np.array([c.endswith("position") for c in all_ch])
    data[:, pos] *= to_mm
    if radians:
        data[:, ~pos] = np.rad2deg(data[:, ~pos])
    return Motion(skeleton, data, float(frame_rate), p.stem)


def _asf_for(amc: Path) -> Path:
    stem = amc.stem.split("_", 1)[0]
    return amc.with_name(stem + ".asf")


def load_motion(path: str | Path, length_unit_mm: float | None = None) -> Motion:
    """Load a .bvh, or a .amc with its ASF (35_01.amc -> 35.asf in the same folder)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: motion file not found")
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        return read_bvh(p, length_unit_mm)
    if suffix == ".amc":
        asf = _asf_for(p)
        if not asf.is_file():
            raise MotionFormatError(f"AMC file {p} has no ASF skeleton (expected {asf})")
        return read_amc(p, read_asf(asf))
    raise InputError(f"{p}: unknown motion file type {p.suffix!r} (expected .bvh or .amc)")


def list_motion_files(folder: str | Path) -> list[Path]:
    """All .bvh and .amc files in `folder` (not recursive), sorted."""
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: motion folder not found")
    return sorted(f for f in d.iterdir() if f.is_file() and f.suffix.lower() in (".bvh", ".amc"))


# ---------------------------------------------------------------------------------------
# Resampling
# ---------------------------------------------------------------------------------------


def resample(motion: Motion, fps: float) -> Motion:
    """Resample to `fps`: rotations by slerp, positions linearly, back to the file's channels.

    Output frames are at t = 0, 1/fps, ... <= duration.
    """
    if not fps > 0:
        raise ShapeError(f"resample: fps must be > 0, got {fps}")
    if abs(fps - motion.frame_rate) < 1e-9 or motion.n_frames < 2:
        return Motion(motion.skeleton, motion.channels.copy(), float(fps), motion.name)
    n_out = int(np.floor(motion.duration * fps + 1e-6)) + 1
    t = np.arange(n_out) * (motion.frame_rate / fps)  # in source frames
    t = np.minimum(t, motion.n_frames - 1)
    i0 = np.clip(np.floor(t).astype(int), 0, motion.n_frames - 2)
    a = (t - i0)[:, None]
    rot = motion.local_rotations()
    f, j = rot.shape[:2]
    keys = np.arange(f)
    from scipy.spatial.transform import Rotation, Slerp

    rot_out = np.stack(
        [Slerp(keys, Rotation.from_matrix(rot[:, k]))(t).as_matrix() for k in range(j)], axis=1
    )
    tr = motion.translations()
    tr_out = tr[i0] * (1 - a[:, :, None]) + tr[i0 + 1] * a[:, :, None]
    ch = motion.skeleton.channels_from_local_rotations(rot_out, tr_out)
    return Motion(motion.skeleton, ch, float(fps), motion.name)
