"""Result sinks: Rerun recordings (`rerun_sink`) and MCAP logs with Foxglove schemas (`mcap_sink`).

Every sink implements the `Sink` protocol (supervision's `VideoSink` is the model):

    with RerunSink(...) as sink:          # or McapSink(path, ...)
        for result in pipeline.process(frames):
            sink.log(result)
        sink.log_smoothed(pipeline.smoothed())   # optional, once, at the end
    # clean exit -> close() (file complete); an exception -> abort() (what was logged stays
    # readable, nothing is marked complete)

A caller holding several sinks enters them with a `contextlib.ExitStack` and never asks
which kind it holds. Sinks write exactly to the path they are given: the temporary name,
rename-on-success and lock file of an output are the caller's (`mocapcam.atomic`).

Import the submodules directly (`from mocapcam.sinks.rerun_sink import RerunSink`); this package
itself only holds what all sinks share (the protocol, body sides, joint-array checks) and
imports neither rerun nor mcap. A new sink: a module here with a class that subclasses
`SinkBase` (or implements `Sink`), built where the run assembles its outputs.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Sequence
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..containers import FrameResult, Silhouette, SmoothedTrack
from ..errors import ShapeError

__all__ = [
    "MaskReducer",
    "Sink",
    "SinkBase",
    "SmoothedTrack",
    "check_joints",
    "joint_sides",
    "place_skeleton",
    "place_skeletons",
]

#: Vertical field of view assumed for the camera (degrees) when it is not known.
DEFAULT_FOV_DEG = 50.0
#: Where skeletons stand before any silhouette box placed one (mm, camera frame).
DEFAULT_PLACE = np.array([0.0, 0.0, 4000.0])
#: Head top above the highest joint and sole below the lowest one (mm), for placement.
HEAD_MM, SOLE_MM = 110.0, 70.0


def focal_from_fov(height_px: int, fov_deg: float = DEFAULT_FOV_DEG) -> float:
    """Focal length in pixels of a pinhole camera with vertical field of view fov_deg."""
    return float(0.5 * height_px / np.tan(np.radians(fov_deg) / 2))


def place_skeleton(
    joints: NDArray[np.float64],
    bbox: tuple[int, int, int, int],
    focal_px: float,
    principal: tuple[float, float],
) -> NDArray[np.float64] | None:
    """Translation (3,) in mm putting pelvis-relative camera-frame joints (J, 3) in front of
    the camera so that the body's projection fills the silhouette's box (x, y, w, h) px.

    Weak perspective: depth = focal * body height (joints' vertical extent plus head and
    sole, HEAD_MM / SOLE_MM) / box height; the body's centre goes through the box centre.
    A display aid for the 2D overlay (the model estimates no depth); None without a box.
    """
    off = place_skeletons(np.asarray(joints, np.float64)[None], np.asarray([bbox]), focal_px,
                          principal)[0]  # fmt: skip
    return off if np.all(np.isfinite(off)) else None


def place_skeletons(
    joints: NDArray[np.float64],
    bboxes: NDArray[np.int64],
    focal_px: float,
    principal: tuple[float, float],
) -> NDArray[np.float64]:
    """`place_skeleton` of B frames at once: joints (B, J, 3), bboxes (B, 4) -> (B, 3)
    translations, NaN rows where a frame has no box (height <= 2 px) or non-finite joints."""
    joints = np.asarray(joints, np.float64)
    box = np.asarray(bboxes, np.float64).reshape(-1, 4)
    if joints.ndim != 3 or joints.shape[1] == 0:
        return np.full((len(box), 3), np.nan)
    x, y, w, h = box.T
    ok = (h > 2) & (w > 0) & np.all(np.isfinite(joints), axis=(1, 2))
    lo, hi = joints.min(axis=1), joints.max(axis=1)
    top, bottom = lo[:, 1] - HEAD_MM, hi[:, 1] + SOLE_MM
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = focal_px * (bottom - top) / h
    cx, cy = principal
    u, v = x + 0.5 * w, y + 0.5 * h
    centre = np.stack([0.5 * (lo[:, 0] + hi[:, 0]), 0.5 * (top + bottom), joints[:, :, 2].mean(1)])
    target = np.stack([(u - cx) * depth / focal_px, (v - cy) * depth / focal_px, depth])
    out = (target - centre).T
    out[~ok] = np.nan
    return out


@runtime_checkable
class Sink(Protocol):
    """One output of a run: a context manager that logs one FrameResult per frame.

    log(result): write one frame. log_smoothed(track): write the run's smoothed trajectory
    (once, after the last frame). close(): finish the output (called by __exit__ on
    success). abort(): finish what can be finished after an error or interrupt, leaving
    whatever was written readable (called by __exit__ on an exception). Both are idempotent.
    """

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...

    def log(self, result: FrameResult) -> None: ...

    def log_smoothed(self, track: SmoothedTrack) -> None: ...

    def close(self) -> None: ...

    def abort(self) -> None: ...


class SinkBase:
    """The context-manager half of `Sink`: exit closes on success and aborts on an exception."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def log_smoothed(self, track: SmoothedTrack) -> None:
        """Default: a sink that does not show smoothed trajectories ignores them."""

    def close(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError


def joint_sides(joint_names: Sequence[str]) -> NDArray[np.int64]:
    """Side of each joint: 1 right, 2 left, 0 centre, shape (J,).

    Right: names ending in "_R"/"_r"/"Right"/".R" or starting with "r"/"R" followed by an upper-case
    letter or "_" (CMU "rfemur", "rhand"), or "right"; left likewise with "L"/"l"/"left".
    """
    out = np.zeros(len(joint_names), np.int64)
    for i, n in enumerate(joint_names):
        low = n.lower()
        for side, ch, word in ((1, "r", "right"), (2, "l", "left")):
            if (
                low.endswith(("_" + ch, "." + ch, word))
                or low.startswith((word, ch + "_"))
                or (len(n) > 1 and n[0].lower() == ch and _cmu_limb(low[1:]))
            ):
                out[i] = side
                break
    return out


def _cmu_limb(rest: str) -> bool:
    """CMU ASF limb names after their r/l prefix."""
    return rest in {
        "hipjoint",
        "femur",
        "tibia",
        "foot",
        "toes",
        "clavicle",
        "humerus",
        "radius",
        "wrist",
        "hand",
        "fingers",
        "thumb",
        "shoulder",
        "elbow",
        "knee",
        "ankle",
        "hip",
    }


def check_joints(result: FrameResult, n_joints: int) -> None:
    """ShapeError unless hypotheses_joints is (K, J, 3) and track_joints (J, 3) for J = n_joints."""
    hj, tj = result.hypotheses_joints, result.track_joints
    if hj is not None and (np.ndim(hj) != 3 or np.shape(hj)[1:] != (n_joints, 3)):
        raise ShapeError(
            f"FrameResult.hypotheses_joints must be an array of shape (_, {n_joints}, 3), "
            f"got {np.shape(hj)}"
        )
    if tj is not None and np.shape(tj) != (n_joints, 3):
        raise ShapeError(
            f"FrameResult.track_joints must be an array of shape ({n_joints}, 3), got "
            f"{np.shape(tj)}"
        )


class MaskReducer:
    """A silhouette's person mask as 0/1 uint8 at most `max_width` pixels wide, for display.

    `reducer(sil) -> (mask, scale)`: scale = mask pixels per frame pixel; the mask is a new
    array. A wider mask is sampled as cv2.resize(INTER_NEAREST) would, but only inside the
    silhouette's box, from its crop (`Silhouette.crop`): the rest of a full-frame mask is
    zero and never read, nor built (a mostly untouched 1280x720 array costs more to make
    and read than all the rest of a sink). The sampling grid is built once per frame shape."""

    def __init__(self, max_width: int) -> None:
        self.max_width = int(max_width)
        self._index: dict[tuple[int, int], tuple] = {}

    def __call__(self, sil: Silhouette) -> tuple[NDArray[np.uint8], float]:
        scale = sil.scale
        h, w = sil.shape
        crop, X0, Y0 = sil.crop
        ch, cw = crop.shape
        if w <= self.max_width:
            out = np.zeros((h, w), np.uint8)
            np.greater(crop, 0, out=out[Y0 : Y0 + ch, X0 : X0 + cw].view(bool))
            return out, scale
        rows, cols, step, rl, cl = self._index.get((h, w)) or self._sampling(h, w)
        out = np.zeros((len(rl), len(cl)), np.uint8)
        x, y, bw, bh = sil.bbox
        if sil.present and bw > 0 and bh > 0:
            # the box (in mask pixels, a pixel's margin) within the crop's rows and columns
            x0 = max(math.floor(x * scale) - 1, X0)
            y0 = max(math.floor(y * scale) - 1, Y0)
            x1 = min(math.ceil((x + bw) * scale) + 1, X0 + cw)
            y1 = min(math.ceil((y + bh) * scale) + 1, Y0 + ch)
            # (Python lists and bisect: a numpy call costs ~1-3 us, the whole reduction ~13)
            r0, r1 = bisect_left(rl, y0), bisect_left(rl, y1)
            c0, c1 = bisect_left(cl, x0), bisect_left(cl, x1)
            if r1 > r0 and c1 > c0:
                if step is not None:  # an integer size ratio: a strided view
                    part = crop[rl[r0] - Y0 : rl[r1 - 1] - Y0 + 1 : step[0],
                                cl[c0] - X0 : cl[c1 - 1] - X0 + 1 : step[1]]  # fmt: skip
                else:
                    part = crop[rows[r0:r1] - Y0][:, cols[c0:c1] - X0]
                np.greater(part, 0, out=out[r0:r1, c0:c1].view(bool))
        return out, scale * len(cl) / w

    def _sampling(self, h: int, w: int) -> tuple:
        """Source rows and columns of the reduced mask (OpenCV's nearest rule:
        floor(dst * src / dst_size)) as arrays, their steps when evenly spaced and the
        rows and columns as lists, once per shape."""
        w2 = self.max_width
        h2 = max(round(h * w2 / w), 1)
        rows = np.minimum(np.floor(np.arange(h2) * (h / h2)).astype(np.int64), h - 1)
        cols = np.minimum(np.floor(np.arange(w2) * (w / w2)).astype(np.int64), w - 1)
        dr, dc = np.diff(rows), np.diff(cols)
        even = dr.size and dc.size and np.all(dr == dr[0]) and np.all(dc == dc[0])
        step = (int(dr[0]), int(dc[0])) if even and dr[0] > 0 and dc[0] > 0 else None
        self._index[(h, w)] = index = (rows, cols, step, rows.tolist(), cols.tolist())
        return index
