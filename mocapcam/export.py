"""Exports of a tracked stream: BVH (an animation of the training skeleton), CSV and TRC
(3D joints) and, when ezc3d is installed, C3D.

Input: the per-frame output of `mocapcam run --poses-out` (or the same arrays in memory),
read into a `PoseTrack`. The phases, one function each:

1. `camera_from_fov`: the camera model. A video has no calibration, so the intrinsics are
   a pinhole with the principal point at the image centre and an assumed vertical field
   of view (`fov_deg`, default 50 degrees: the middle of the training cameras' 40-60).
2. `estimate_trajectory`: the pelvis in camera coordinates, per tracked frame, from the
   silhouette and the tracked pose. Depth: the pose's 3D joints span `extent` mm
   vertically (plus `head_margin_mm` for the head above its joint and the soles below the
   ankles), the silhouette spans `h` pixels, so ``Z = fy * extent / h`` (weak
   perspective; frames whose silhouette touches the image border give no depth). Then
   the silhouette's bottom row (the foot point) is the lowest point of the pose and its
   box centre the middle of the pose, which places the pelvis in X and Y at that depth.
   Depth, X and Y are median-filtered over the tracked frames. The foot points in 3D lie
   on the ground: a plane fitted to them (least squares, ``y = a + b z + c x`` in camera
   coordinates; the tilt terms only where the person moved over >= 0.5 m in depth / width)
   gives the up direction (so the camera's pitch) and the ground height.
3. `world_frame`: a right-handed Y-up world (what BVH, Blender and OpenSim expect): Y = up
   from the ground plane, X = the camera's x (image right) along the ground, Z = X x Y
   (towards the camera); origin on the ground below the pelvis at the first tracked frame.
4. `world_pose`: per frame, the skeleton's local rotations with the pelvis's world
   orientation, the root (pelvis) position and the world joints. Gaps where the tracker
   is off are filled (`gaps="fill"`: rotations slerped, the root interpolated linearly
   between the tracked frames on either side; the frames are marked `filled`) or left
   empty (`gaps="split"`: one BVH take per tracked stretch).
5. Writers: `write_bvh`, `write_csv`, `write_trc`, `write_c3d`, each atomic (temporary
   name beside the target, renamed when complete).

The absolute scale of the trajectory assumes the tracked person is as tall as the
training skeleton and the field of view is right; its shape (direction, speed ratio,
stops) does not depend on either.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .atomic import write_atomically
from .errors import InputError, ShapeError
from .motion import matrix_to_euler
from .pose import PoseSpace

GAP_MODES = ("fill", "split")
_TRC_HEADER = (
    "DataRate", "CameraRate", "NumFrames", "NumMarkers", "Units", "OrigDataRate",
    "OrigDataStartFrame", "OrigNumFrames",
)  # fmt: skip
BVH_UNITS_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


# -------------------------------------------------------------------------- the input
@dataclass(frozen=True)
class PoseTrack:
    """Per-frame output of one stream, what the exports read (N frames, P pose dims).

    frame (N,) source frame indices; time (N,) seconds; tracked (N,) bool; presence (N,);
    probability (N,) of the tracker's top mode (0 when off); smoothed (N, P) pose vectors,
    NaN where the tracker was off; bbox (N, 4) silhouette box (x, y, w, h) in full-frame
    pixels, zeros without a silhouette; foot (N, 2) the silhouette's lowest point (u, v)
    px; image_size (w, h); fps the source's frame rate; space the PoseSpace (skeleton).
    """

    frame: NDArray[np.int64]
    time: NDArray[np.float64]
    tracked: NDArray[np.bool_]
    presence: NDArray[np.float64]
    probability: NDArray[np.float64]
    smoothed: NDArray[np.float64]
    bbox: NDArray[np.float64]
    foot: NDArray[np.float64]
    image_size: tuple[int, int]
    fps: float
    space: PoseSpace

    def __post_init__(self) -> None:
        n = len(self.frame)
        want = {
            "time": (n,),
            "tracked": (n,),
            "presence": (n,),
            "probability": (n,),
            "smoothed": (n, self.space.dim),
            "bbox": (n, 4),
            "foot": (n, 2),
        }
        for name, shape in want.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ShapeError(f"PoseTrack.{name} must be of shape {shape}, got {got}")
        if not self.fps > 0:
            raise ShapeError(f"PoseTrack.fps must be > 0, got {self.fps}")

    @property
    def n_frames(self) -> int:
        return len(self.frame)

    @classmethod
    def from_arrays(
        cls,
        arrays: Mapping[str, NDArray[Any]],
        space: PoseSpace | None = None,
        fps: float | None = None,
        what: str = "poses",
    ) -> PoseTrack:
        """From the `--poses-out` arrays. space / fps override the file's (a file written
        before they were stored needs them)."""
        need = ("frame", "time", "tracked", "presence", "probabilities", "smoothed")
        missing = [k for k in need if k not in arrays]
        if missing:
            raise InputError(f"{what} lacks {', '.join(missing)}: not a `run --poses-out` file")
        if space is None:
            if "pose_space" not in arrays:
                raise InputError(
                    f"{what} holds no skeleton (pose_space): give the model it was made with"
                )
            space = PoseSpace.from_arrays(arrays, "")
        for k in ("bbox", "foot", "image_size"):
            if k not in arrays:
                raise InputError(
                    f"{what} lacks {k!r} (silhouette boxes and foot points): re-run "
                    f"`mocapcam run ... --poses-out` with this version"
                )
        time = np.asarray(arrays["time"], np.float64)
        if fps is None:
            fps = float(arrays["fps"]) if "fps" in arrays else _fps_from_times(time, what)
        w, h = (int(v) for v in np.asarray(arrays["image_size"]).ravel()[:2])
        probs = np.asarray(arrays["probabilities"], np.float64)
        tracked = np.asarray(arrays["tracked"], bool)
        return cls(
            frame=np.asarray(arrays["frame"], np.int64),
            time=time,
            tracked=tracked,
            presence=np.asarray(arrays["presence"], np.float64),
            probability=np.where(tracked, probs[:, 0] if probs.ndim == 2 else 0.0, 0.0),
            smoothed=np.asarray(arrays["smoothed"], np.float64),
            bbox=np.asarray(arrays["bbox"], np.float64),
            foot=np.asarray(arrays["foot"], np.float64),
            image_size=(w, h),
            fps=float(fps),
            space=space,
        )

    @classmethod
    def load(
        cls, path: str | Path, space: PoseSpace | None = None, fps: float | None = None
    ) -> PoseTrack:
        from .model import load_npz

        return cls.from_arrays(load_npz(path, "poses file"), space, fps, what=str(path))


def _fps_from_times(time: NDArray[np.float64], what: str) -> float:
    dt = np.diff(time)
    dt = dt[dt > 0]
    if len(dt) == 0:
        raise InputError(f"{what}: no frame rate stored and no frame times to infer it: give --fps")
    return float(1.0 / np.median(dt))


def frame_geometry(silhouette: Any) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The silhouette's box (x, y, w, h) and foot point (u, v) in full-frame pixels, as
    stored per frame in the poses npz (zeros without a silhouette). The foot point is the
    mean u of the contour points within 2 px of its lowest row, at that row."""
    bbox = np.zeros(4, np.float32)
    foot = np.zeros(2, np.float32)
    if silhouette is None or not silhouette.present or len(silhouette.contour) == 0:
        return bbox, foot
    c = np.asarray(silhouette.contour, np.float32)
    bbox[:] = silhouette.bbox
    v = float(c[:, 1].max())
    foot[:] = (float(c[c[:, 1] >= v - 2.0, 0].mean()), v)
    return bbox, foot


# -------------------------------------------------------------------- camera and ground
@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics (pixels) of the source; OpenCV axes (x right, y down, z forward)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


def camera_from_fov(image_size: tuple[int, int], fov_deg: float = 50.0) -> CameraModel:
    """Square pixels, principal point at the centre, vertical field of view `fov_deg`."""
    if not 5.0 <= fov_deg <= 150.0:
        raise ShapeError(f"fov_deg must be in [5, 150], got {fov_deg}")
    w, h = image_size
    f = 0.5 * h / np.tan(np.radians(fov_deg) / 2.0)
    return CameraModel(f, f, w / 2.0, h / 2.0, int(w), int(h))


@dataclass(frozen=True)
class Trajectory:
    """The person's pelvis in camera coordinates and the ground plane.

    pelvis_cam (N, 3) mm, NaN where unknown (tracker off); foot_cam (N, 3) mm ground
    contact points; up_cam (3,) unit up direction in camera axes; ground_height_mm: the
    camera's height above the ground plane; R_wc (3, 3) camera -> Y-up world; origin_cam
    (3,) the world origin in camera coordinates. tilt_estimated: the ground's tilt came
    from the foot points' spread in depth (else the camera is taken as level: a walk
    across the image at one depth shows no pitch).
    """

    pelvis_cam: NDArray[np.float64]
    foot_cam: NDArray[np.float64]
    up_cam: NDArray[np.float64]
    ground_height_mm: float
    R_wc: NDArray[np.float64]
    origin_cam: NDArray[np.float64]
    tilt_estimated: bool

    @property
    def pitch_deg(self) -> float:
        """Camera pitch below the horizon implied by the ground plane (positive = down)."""
        return float(np.degrees(np.arcsin(np.clip(-self.up_cam[2], -1.0, 1.0))))

    def to_world(self, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """Camera-frame points (..., 3) mm -> Y-up world (..., 3) mm."""
        return (np.asarray(points_cam) - self.origin_cam) @ self.R_wc.T


def _pose_extent(joints_cam: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """Per frame: (x_mid, y_min, y_max) of pelvis-relative camera-frame joints (N, J, 3)."""
    x = joints_cam[..., 0]
    y = joints_cam[..., 1]
    return 0.5 * (x.min(axis=1) + x.max(axis=1)), y.min(axis=1), y.max(axis=1)


def _smooth_valid(values: NDArray[np.float64], ok: NDArray[np.bool_], window: int) -> np.ndarray:
    """Median filter over the valid entries only (in order), NaN elsewhere."""
    out = np.full_like(values, np.nan)
    if ok.any():
        from scipy.ndimage import median_filter  # here: ~80 ms to import, for exports only

        out[ok] = median_filter(values[ok], size=max(1, min(window, int(ok.sum()))), mode="nearest")
    return out


def _fill_nan(values: NDArray[np.float64], within: NDArray[np.bool_]) -> np.ndarray:
    """Linear interpolation of NaN entries of a 1-D series at the `within` frames."""
    out = values.copy()
    ok = np.isfinite(values)
    if ok.any():
        idx = np.arange(len(values))
        fill = within & ~ok
        out[fill] = np.interp(idx[fill], idx[ok], values[ok])
    return out


def estimate_trajectory(
    track: PoseTrack,
    camera: CameraModel,
    *,
    head_margin_mm: float = 150.0,
    window: int = 9,
) -> Trajectory:
    """Pelvis positions and the ground plane from the silhouettes (see the module docstring)."""
    n = track.n_frames
    valid = np.all(np.isfinite(track.smoothed), axis=1) & (track.bbox[:, 3] > 1)
    pelvis = np.full((n, 3), np.nan)
    foot = np.full((n, 3), np.nan)
    if not valid.any():
        up = np.array([0.0, -1.0, 0.0])
        return Trajectory(pelvis, foot, up, 0.0, _rotation_world_from_up(up), np.zeros(3), False)
    joints = np.full((n, len(track.space.joint_names), 3), np.nan)
    joints[valid] = track.space.joints_camera(track.smoothed[valid])
    x_mid, y_min, y_max = _pose_extent(joints)
    x, y, w, h = track.bbox.T
    inside = (x > 1) & (y > 1) & (x + w < camera.width - 1) & (y + h < camera.height - 1)
    depth = camera.fy * (y_max - y_min + head_margin_mm) / np.maximum(h, 1.0)
    depth_ok = valid & inside
    if not depth_ok.any():  # always cut by the border: use every frame
        depth_ok = valid
    z = _fill_nan(_smooth_valid(depth, depth_ok, window), valid)
    u_mid, v_foot = x + 0.5 * w, track.foot[:, 1]
    px = (u_mid - camera.cx) * z / camera.fx - x_mid
    # the foot point is the lowest joint plus half the head margin (soles, shoes)
    py = (v_foot - camera.cy) * z / camera.fy - y_max - 0.3 * head_margin_mm
    pelvis[valid] = np.stack(
        [
            _smooth_valid(px, valid, window)[valid],
            _smooth_valid(py, valid, window)[valid],
            z[valid],
        ],
        axis=1,
    )
    foot[valid] = np.stack(
        [(track.foot[valid, 0] - camera.cx) * z[valid] / camera.fx,
         (v_foot[valid] - camera.cy) * z[valid] / camera.fy, z[valid]], axis=1,
    )  # fmt: skip
    up, height, tilted = _fit_ground(foot[valid])
    R_wc = _rotation_world_from_up(up)
    first = pelvis[np.flatnonzero(valid)[0]]
    origin = first - up * (first @ up + height)  # the ground point below the first pelvis
    return Trajectory(pelvis, foot, up, height, R_wc, origin, tilted)


def _fit_ground(foot: NDArray[np.float64]) -> tuple[NDArray[np.float64], float, bool]:
    """Plane y = a + b z + c x through camera-frame ground points (F, 3) -> (up, camera
    height above it, tilt estimated). b / c only where the points spread >= 0.5 m."""
    z_spread = np.ptp(foot[:, 2]) >= 500.0 if len(foot) else False
    x_spread = np.ptp(foot[:, 0]) >= 500.0 if len(foot) else False
    cols = [np.ones(len(foot))]
    if z_spread:
        cols.append(foot[:, 2])
    if x_spread:
        cols.append(foot[:, 0])
    coef, *_ = np.linalg.lstsq(np.stack(cols, 1), foot[:, 1], rcond=None)
    a = float(coef[0])
    b = float(coef[1]) if z_spread else 0.0
    c = float(coef[-1]) if x_spread else 0.0
    # the plane y - c x - b z - a = 0 has normal (-c, 1, -b); up is towards the camera's -y
    n = np.array([c, -1.0, b])
    norm = np.linalg.norm(n)
    up = n / norm
    height = a / norm  # distance of the camera centre (origin) from the plane
    return up, float(height), bool(z_spread)


def _rotation_world_from_up(up: NDArray[np.float64]) -> NDArray[np.float64]:
    """Camera -> world rotation: world Y = up, X = camera x on the ground, Z = X x Y."""
    xw = np.array([1.0, 0.0, 0.0]) - up * up[0]
    xw /= np.linalg.norm(xw)
    zw = np.cross(xw, up)
    return np.stack([xw, up, zw])  # rows: world axes in camera coordinates


# ------------------------------------------------------------------------ world pose
@dataclass(frozen=True)
class WorldPose:
    """The stream's poses in the Y-up world, over all N frames.

    names (J,) exported joints (the pelvis and every joint below it); parents (J,) into
    names, -1 for the pelvis; offsets (J, 3) mm; local (N, J, 3, 3) local rotations, the
    pelvis's being its world orientation; root (N, 3) mm pelvis position; joints (N, J, 3)
    mm. Rows are NaN where there is no pose. filled (N,) rows interpolated over a gap.
    """

    names: tuple[str, ...]
    parents: NDArray[np.int64]
    offsets: NDArray[np.float64]
    end_offsets: NDArray[np.float64]
    rotation_orders: tuple[str, ...]
    local: NDArray[np.float64]
    root: NDArray[np.float64]
    joints: NDArray[np.float64]
    filled: NDArray[np.bool_]

    @property
    def valid(self) -> NDArray[np.bool_]:
        return np.all(np.isfinite(self.root), axis=1)

    def takes(self, min_frames: int = 1) -> list[tuple[int, int]]:
        """[start, stop) frame ranges of the consecutive valid stretches of >= min_frames."""
        v = np.concatenate([[False], self.valid, [False]]).astype(np.int8)
        d = np.diff(v)
        runs = zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist())
        return [(a, b) for a, b in runs if b - a >= min_frames]


def _skeleton_parts(space: PoseSpace) -> dict[str, Any]:
    s = space.skeleton
    idx = [s.index(n) for n in space.joint_names]
    offsets = space.translations[idx].copy()
    offsets[0] = 0.0
    ends = np.zeros((len(idx), 3))
    kids = {int(p) for p in space.parents if p >= 0}
    for m, k in enumerate(idx):
        if m in kids:
            continue
        e = s.end_offsets[k]
        if np.linalg.norm(e) < 1e-6:  # no end site in the file: continue the last bone
            t = offsets[m]
            e = t / max(np.linalg.norm(t), 1e-9) * max(0.5 * np.linalg.norm(t), 80.0)
        ends[m] = e
    orders = []
    for k in idx:
        o = "".join(c[0] for c in s.rotation_channels(k))
        orders.append(o if len(o) == 3 and s.source_format == "bvh" else "ZXY")
    return {"idx": idx, "offsets": offsets, "ends": ends, "orders": tuple(orders)}


def world_pose(track: PoseTrack, traj: Trajectory, gaps: str = "fill") -> WorldPose:
    """Rotations, root and joints in the world frame; gaps filled or left NaN (see module)."""
    if gaps not in GAP_MODES:
        raise ShapeError(f"gaps must be one of {GAP_MODES}, got {gaps!r}")
    space = track.space
    parts = _skeleton_parts(space)
    idx = parts["idx"]
    n, jn = track.n_frames, len(idx)
    ok = np.all(np.isfinite(track.smoothed), axis=1) & np.all(np.isfinite(traj.pelvis_cam), axis=1)
    local = np.full((n, jn, 3, 3), np.nan)
    root = np.full((n, 3), np.nan)
    if ok.any():
        loc, pelvis_cam_rot = space.decode(track.smoothed[ok])
        local[ok] = loc[:, idx]
        local[ok, 0] = traj.R_wc @ pelvis_cam_rot
        root[ok] = traj.to_world(traj.pelvis_cam[ok])
    filled = np.zeros(n, bool)
    if gaps == "fill" and ok.sum() >= 2:
        filled = _fill_gaps(local, root, ok)
    joints = _forward(local, root, parts["offsets"], space.parents)
    return WorldPose(
        tuple(space.joint_names), space.parents, parts["offsets"], parts["ends"],
        parts["orders"], local, root, joints, filled,
    )  # fmt: skip


def _fill_gaps(local: np.ndarray, root: np.ndarray, ok: NDArray[np.bool_]) -> np.ndarray:
    """Slerp rotations / interpolate the root over interior gaps, in place; -> filled mask."""
    have = np.flatnonzero(ok)
    gap = np.zeros(len(ok), bool)
    gap[have[0] : have[-1] + 1] = True
    gap &= ~ok
    if not gap.any():
        return gap
    q = np.flatnonzero(gap)
    from scipy.spatial.transform import Rotation, Slerp

    for j in range(local.shape[1]):
        slerp = Slerp(have.astype(float), Rotation.from_matrix(local[have, j]))
        local[q, j] = slerp(q.astype(float)).as_matrix()
    for a in range(3):
        root[q, a] = np.interp(q, have, root[have, a])
    return gap


def _forward(local: np.ndarray, root: np.ndarray, offsets: np.ndarray, parents: np.ndarray):
    """World joints (N, J, 3) from local rotations (N, J, 3, 3) and the root (N, 3)."""
    n, jn = local.shape[:2]
    pos = np.full((n, jn, 3), np.nan)
    glob = np.empty_like(local)
    pos[:, 0] = root
    glob[:, 0] = local[:, 0]
    for m in range(1, jn):
        p = parents[m]
        glob[:, m] = glob[:, p] @ local[:, m]
        pos[:, m] = pos[:, p] + glob[:, p] @ offsets[m]
    return pos


# --------------------------------------------------------------------------- writers
def _atomic_write(path: str | Path, write: Callable[[Path], None], label: str) -> Path:
    """write(partial) under the output's lock, renamed onto `path` on success
    (`mocapcam.atomic.write_atomically`: an OSError becomes one OutputError line)."""
    return write_atomically(path, write, label)


def _fmt(v: float) -> str:
    """Shortest fixed-point text of v (6 decimals, no "-0"); empty for NaN."""
    return f"{v + 0.0:.6f}".rstrip("0").rstrip(".") if np.isfinite(v) else ""


def bvh_text(pose: WorldPose, start: int, stop: int, fps: float, units: str = "cm") -> str:
    """BVH of frames [start, stop): ROOT = the pelvis with position + rotation channels,
    every other joint 3 rotation channels in its skeleton's order, lengths in `units`."""
    if units not in BVH_UNITS_MM:
        raise ShapeError(f"BVH units must be one of {tuple(BVH_UNITS_MM)}, got {units!r}")
    scale = 1.0 / BVH_UNITS_MM[units]
    kids: list[list[int]] = [[] for _ in pose.names]
    for m, p in enumerate(pose.parents):
        if p >= 0:
            kids[int(p)].append(m)
    lines = ["HIERARCHY"]

    def rot_channels(m: int) -> str:
        return " ".join(f"{a}rotation" for a in pose.rotation_orders[m])

    def emit(m: int, depth: int) -> None:
        pad = "  " * depth
        o = pose.offsets[m] * scale
        head = "ROOT" if m == 0 else "JOINT"
        lines.append(f"{pad}{head} {pose.names[m]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {_fmt(o[0])} {_fmt(o[1])} {_fmt(o[2])}")
        pos = "Xposition Yposition Zposition " if m == 0 else ""
        lines.append(f"{pad}  CHANNELS {6 if m == 0 else 3} {pos}{rot_channels(m)}")
        for c in kids[m]:
            emit(c, depth + 1)
        if not kids[m]:
            e = pose.end_offsets[m] * scale
            lines.extend([f"{pad}  End Site", f"{pad}  {{"])
            lines.append(f"{pad}    OFFSET {_fmt(e[0])} {_fmt(e[1])} {_fmt(e[2])}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    order = [m for m in _depth_first(kids)]
    frames = _bvh_channels(pose, start, stop, order) * np.concatenate(
        [[scale] * 3, np.ones(3 * len(order))]
    )
    lines += ["MOTION", f"Frames: {stop - start}", f"Frame Time: {1.0 / fps:.8f}"]
    lines += [" ".join(f"{v:.4f}" for v in row) for row in frames]
    return "\n".join(lines) + "\n"


def _depth_first(kids: list[list[int]]) -> list[int]:
    out, stack = [], [0]
    while stack:
        m = stack.pop()
        out.append(m)
        stack.extend(reversed(kids[m]))
    return out


def _bvh_channels(pose: WorldPose, start: int, stop: int, order: list[int]) -> np.ndarray:
    """(F, 3 + 3 J) root position (mm) then each joint's Euler angles (degrees, unwrapped)."""
    cols = [pose.root[start:stop]]
    for m in order:
        ang = matrix_to_euler(pose.rotation_orders[m], pose.local[start:stop, m])
        if stop - start > 1:
            ang = np.unwrap(ang, period=360.0, axis=0)
        cols.append(ang)
    return np.concatenate(cols, axis=1)


def write_bvh(
    path: str | Path, pose: WorldPose, fps: float, *, units: str = "cm", min_take_frames: int = 1
) -> list[tuple[Path, int, int]]:
    """One BVH per take: with gaps filled there is one take (`path`); with gaps split,
    `stem-take01.bvh`, ... (takes shorter than `min_take_frames` are left out)
    -> [(path, first frame, stop frame)]."""
    path = Path(path)
    takes = pose.takes(min_take_frames)
    if not takes:
        raise InputError(f"{path}: nothing to export: the tracker was never on")
    out = []
    for k, (a, b) in enumerate(takes):
        p = path if len(takes) == 1 else path.with_name(f"{path.stem}-take{k + 1:02d}{path.suffix}")
        text = bvh_text(pose, a, b, fps, units)
        _atomic_write(p, lambda t, s=text: t.write_text(s), "--bvh-out")
        out.append((p, a, b))
    return out


def _table(track: PoseTrack, pose: WorldPose) -> tuple[list[str], np.ndarray]:
    head = ["frame", "time", "tracked", "filled", "presence", "probability"]
    for name in pose.names:
        head += [f"{name}.x", f"{name}.y", f"{name}.z"]
    cols = np.column_stack(
        [track.frame, track.time, track.tracked, pose.filled, track.presence, track.probability,
         pose.joints.reshape(track.n_frames, -1)]
    )  # fmt: skip
    return head, cols


def write_csv(path: str | Path, track: PoseTrack, pose: WorldPose) -> Path:
    """One row per frame: frame, time (s), tracked, filled, presence, probability, then
    `Joint.x/.y/.z` world mm (Y up) per joint; empty cells where there is no pose."""
    head, cols = _table(track, pose)

    def write(t: Path) -> None:
        with open(t, "w", newline="") as f:
            f.write(",".join(head) + "\n")
            for row in cols:
                ints = [str(int(row[0]))] + [_fmt(row[1])] + [str(int(v)) for v in row[2:4]]
                f.write(",".join(ints + [_fmt(v) for v in row[4:]]) + "\n")

    return _atomic_write(path, write, "--csv-out")


def write_trc(path: str | Path, track: PoseTrack, pose: WorldPose) -> Path:
    """OpenSim's TRC marker file: one marker per joint, mm, Y up, tab-separated; markers
    are empty where there is no pose (OpenSim reads them as missing)."""
    path = Path(path)
    n, jn = track.n_frames, len(pose.names)
    rate = f"{track.fps:.6g}"
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "\t".join(_TRC_HEADER),
        f"{rate}\t{rate}\t{n}\t{jn}\tmm\t{rate}\t1\t{n}",
        "Frame#\tTime\t" + "\t".join(f"{name}\t\t" for name in pose.names),
        "\t\t" + "\t".join(f"X{k + 1}\tY{k + 1}\tZ{k + 1}" for k in range(jn)),
        "",
    ]
    t0 = track.time[0] if n else 0.0
    for i in range(n):
        xyz = "\t".join(_fmt(v) for v in pose.joints[i].ravel())
        lines.append(f"{i + 1}\t{track.time[i] - t0:.6f}\t{xyz}")
    text = "\n".join(lines) + "\n"
    return _atomic_write(path, lambda t: t.write_text(text), "--trc-out")


def write_c3d(path: str | Path, track: PoseTrack, pose: WorldPose) -> Path:
    """C3D through ezc3d (optional dependency): one point per joint, mm; no-pose frames
    are NaN points (C3D's 'invalid' residual)."""
    try:
        import ezc3d
    except ImportError:
        raise InputError("C3D export needs ezc3d: pip install ezc3d") from None
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(track.fps)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(pose.names)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(pose.names), track.n_frames))
    pts[:3] = np.transpose(pose.joints, (2, 1, 0))
    c["data"]["points"] = pts
    return _atomic_write(path, lambda t: c.write(str(t)), "--c3d-out")


# -------------------------------------------------------------------------- readers
def read_trc(path: str | Path) -> tuple[list[str], NDArray[np.float64], NDArray[np.float64]]:
    """A TRC file -> (marker names, times (N,), markers (N, M, 3) mm; NaN where empty)."""
    lines = Path(path).read_text().splitlines()
    if len(lines) < 6 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{path}: not a TRC file")
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = [ln.split("\t") for ln in lines[5:] if ln.strip()]
    times = np.array([float(r[1]) for r in rows])
    vals = np.array(
        [[float(v) if v else np.nan for v in (r[2:] + [""] * (3 * len(names)))[: 3 * len(names)]]
         for r in rows]
    )  # fmt: skip
    return names, times, vals.reshape(len(rows), len(names), 3)


# ------------------------------------------------------------------------ one call
@dataclass(frozen=True)
class ExportOptions:
    """gaps: "fill" or "split" (see module). fov_deg: assumed vertical field of view.
    units: BVH length unit ("mm", "cm", "m"). head_margin_mm: silhouette height beyond
    the joints' span (head above its joint, soles). window: median filter, frames.
    min_take_frames: with gaps split, shorter tracked stretches get no BVH take (they
    stay in the CSV / TRC)."""

    gaps: str = "fill"
    fov_deg: float = 50.0
    units: str = "cm"
    head_margin_mm: float = 150.0
    window: int = 9
    min_take_frames: int = 5

    def __post_init__(self) -> None:
        if self.gaps not in GAP_MODES:
            raise ShapeError(f"gaps must be one of {GAP_MODES}, got {self.gaps!r}")
        if self.units not in BVH_UNITS_MM:
            raise ShapeError(f"units must be one of {tuple(BVH_UNITS_MM)}, got {self.units!r}")
        camera_from_fov((2, 2), self.fov_deg)  # range check


def export_track(
    track: PoseTrack,
    *,
    bvh: str | Path | None = None,
    csv: str | Path | None = None,
    trc: str | Path | None = None,
    c3d: str | Path | None = None,
    options: ExportOptions | None = None,
) -> dict[str, Any]:
    """Write the requested exports -> a summary (paths, takes, filled frames, ground)."""
    opt = options or ExportOptions()
    traj = estimate_trajectory(
        track,
        camera_from_fov(track.image_size, opt.fov_deg),
        head_margin_mm=opt.head_margin_mm,
        window=opt.window,
    )
    pose = world_pose(track, traj, opt.gaps)
    out: dict[str, Any] = {
        "frames": track.n_frames,
        "tracked": int(track.tracked.sum()),
        "filled": int(pose.filled.sum()),
        "takes": pose.takes(opt.min_take_frames),
        "camera_height_mm": round(traj.ground_height_mm, 1),
        "pitch_deg": round(traj.pitch_deg, 2),
        "tilt_estimated": traj.tilt_estimated,
        "files": [],
    }
    if bvh is not None:
        out["files"] += [
            str(p)
            for p, _, _ in write_bvh(
                bvh, pose, track.fps, units=opt.units, min_take_frames=opt.min_take_frames
            )
        ]
    for path, writer in ((csv, write_csv), (trc, write_trc), (c3d, write_c3d)):
        if path is not None:
            out["files"].append(str(writer(path, track, pose)))
    return out


def summary_line(summary: Mapping[str, Any]) -> str:
    """One line for the terminal."""
    takes = summary["takes"]
    return (
        f"exported {summary['tracked']}/{summary['frames']} tracked frames "
        f"({summary['filled']} filled, {len(takes)} take{'s' * (len(takes) != 1)}); "
        f"ground {summary['camera_height_mm'] / 1000:.2f} m below the camera, pitch "
        f"{summary['pitch_deg']:.1f} deg{'' if summary['tilt_estimated'] else ' (level assumed)'}"
        f": {', '.join(summary['files'])}"
    )
