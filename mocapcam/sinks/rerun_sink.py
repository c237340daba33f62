"""Rerun sink: `FrameResult` per frame -> a Rerun recording (rerun-sdk 0.41).

Timelines: ``frame`` (sequence: `Frame.index`) and ``time`` (the source clock: a duration
from 0 for video files / cameras / image folders, a timestamp for MCAP log times, i.e.
`Frame.time_ns` > 1e17 ns).

Entity tree (static = logged once, without time)::

    /world                       3D space: the camera frame (mm, RDF: x right, y down, z
                                 forward); static rr.AnnotationContext: classes 0/1/2 =
                                 centre/right/left bones of the tracker (white/orange/cyan),
                                 100k + 0/1/2 the same for the k-th hypothesis (grey/red/blue,
                                 paper Fig. 5); keypoint ids = joint indices, labelled by name
    /world/camera                static rr.Pinhole (focal length from `fov_deg`, the frame's
                                 size): its 2D space is the image, so the 3D skeleton of
                                 /world/track is drawn over the video as well as in 3D
    /world/camera/image          rr.AssetVideo (static, mp4 input) + rr.VideoFrameReference per
                                 frame; otherwise rr.EncodedImage (JPEG) per frame
    /world/camera/mask           rr.SegmentationImage, class 1 = person, at most MASK_MAX_WIDTH
                                 pixels wide (re-logged only when it changes); a
                                 rr.Transform3D(scale) maps it onto the image
    /world/camera/contour        rr.LineStrips2D: the silhouette's outer contour (closed)
    /world/track                 rr.Points3D of the tracker's pose (class ids 0-2), placed in
                                 front of the camera by weak perspective from the silhouette's
                                 box (`place_skeleton`); empty when the tracker is off
    /world/hypotheses            rr.Points3D of the top-K modes in one entity (class ids
                                 100k + side), the k-th shifted (k + 1) * spacing_mm along x
                                 so that they stand beside the tracked pose; radius by p
    /world/hypotheses/labels     rr.Points3D, one labelled point above each head: "k: p=0.62"
    /world/lagged                rr.Points3D: the fixed-lag smoother's pose (classes 20-22),
                                 logged with the frame `[tracker] fixed_lag` frames later at
                                 the time of the frame it belongs to: a live viewer sees the
                                 front/back-consistent pose about 1 s late beside the causal one
    /world/smoothed              rr.Points3D: the smoothed trajectory, logged once at the end
                                 (`log_smoothed`) over the frames where the tracker was on
    /series/presence             rr.Scalars: p(human) of the silhouette's descriptor
    /series/tracked              rr.Scalars: 1 when the tracker is on, else 0
    /series/solutions            rr.Scalars: number of modes with p > solution_probability
    /series/probability/<k>      rr.Scalars: probability of the k-th mode
    /series/error_deg            rr.Scalars: RMS joint-angle error vs ground truth (when known)

Logging is batched: each frame's data is buffered and sent per entity with
`rr.send_columns` every `flush_every` frames (one chunk per entity and batch instead of a
`rr.log` call per entity and frame), which keeps the sink's cost per frame and the number
of chunks (whose index the file footer holds in memory) small. A viewer therefore sees
data in steps of `flush_every` frames. The file streams: a Ctrl-C or a crash leaves a
recording that still opens, minus at most the last batch; `close()` sends the last batch
and writes the file's footer.

A default blueprint (`default_blueprint`) shows the camera view and the skeletons side by
side above the time-series panels (the ground-truth panel only when there is a truth).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray
from rerun.encodings import ImageFormat

from ..containers import FrameResult, LaggedPose
from ..errors import InputError, first_line
from . import (
    DEFAULT_FOV_DEG,
    DEFAULT_PLACE,
    MaskReducer,
    SinkBase,
    SmoothedTrack,
    check_joints,
    focal_from_fov,
    joint_sides,
    place_skeletons,
)

#: RGB colours of the body sides (paper Fig. 5: right limbs red, left blue).
CENTRE_RGB, RIGHT_RGB, LEFT_RGB = (190, 190, 190), (230, 40, 40), (40, 90, 235)
TRACK_RGB = ((255, 255, 255), (255, 120, 60), (80, 200, 255))
SMOOTH_RGB = ((120, 255, 120), (60, 200, 60), (60, 160, 200))
LAG_RGB = ((255, 230, 90), (255, 180, 40), (190, 230, 90))
MASK_RGBA = (255, 200, 0, 110)
#: Distinct colours of the series that share the probabilities panel.
PRESENCE_RGB, TRACKED_RGB = (40, 160, 60), (120, 120, 120)
PROBABILITY_RGB = (
    (230, 40, 40),
    (40, 90, 235),
    (240, 160, 0),
    (160, 60, 200),
    (0, 180, 190),
    (200, 100, 60),
    (220, 60, 150),
    (100, 100, 30),
)
VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v")
#: A mask is logged at most this many pixels wide (an overlay; the contour is full-size).
MASK_MAX_WIDTH = 320
#: Time values above this many ns are Unix timestamps (MCAP log times), else durations.
EPOCH_THRESHOLD_NS = 10**17
#: Class id of the k-th hypothesis' centre bones (right = +1, left = +2).
HYPOTHESIS_CLASS_BASE = 100
#: Classes of the smoothed trajectory.
SMOOTH_CLASS_BASE = 10
#: Classes of the fixed-lag smoother's poses.
LAG_CLASS_BASE = 20


class _SkeletonLayout:
    """Point selection so that each bone is drawn once, coloured by its child joint's side.

    Points = all joints (class = own side) + for each bone whose parent is on another side a
    copy of the parent in the child's class; keypoint connections are then per class.
    """

    def __init__(self, joint_names: Sequence[str], parents: NDArray[np.int64]) -> None:
        parents = np.asarray(parents, np.int64)
        j = len(joint_names)
        if parents.shape != (j,) or np.any(parents >= j) or np.any(parents < -1):
            raise InputError(
                f"parents must be (J,) = ({j},) ints in [-1, J), got shape {parents.shape}"
            )
        side = joint_sides(joint_names)
        self.side = side
        sel, cls = list(range(j)), list(side)
        for c in range(j):
            p = parents[c]
            if p >= 0 and side[p] != side[c]:
                sel.append(int(p))
                cls.append(int(side[c]))
        self.sel = np.asarray(sel, np.int64)  # (M,) joint index of each point
        self.cls = np.asarray(cls, np.int64)  # (M,) side class of each point
        self.bones = {
            s: [(int(c), int(parents[c])) for c in range(j) if parents[c] >= 0 and side[c] == s]
            for s in (0, 1, 2)
        }

    def annotation_context(self, joint_names: Sequence[str], top_k: int) -> rr.AnnotationContext:
        """Classes: 0-2 tracker, 10-12 smoothed, 20-22 fixed-lag, 100k + 0-2 the k-th
        hypothesis."""
        kps = [rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(joint_names)]
        groups = [(0, TRACK_RGB, "track"), (SMOOTH_CLASS_BASE, SMOOTH_RGB, "smoothed")]
        groups.append((LAG_CLASS_BASE, LAG_RGB, "fixed-lag"))
        groups += [
            (HYPOTHESIS_CLASS_BASE * (k + 1), (CENTRE_RGB, RIGHT_RGB, LEFT_RGB), f"solution {k}")
            for k in range(top_k)
        ]
        descs = []
        for base, colours, tag in groups:
            for s, name in enumerate(("centre", "right", "left")):
                descs.append(
                    rr.ClassDescription(
                        info=rr.AnnotationInfo(
                            id=base + s, label=f"{tag} {name}", color=colours[s]
                        ),
                        keypoint_annotations=kps,
                        keypoint_connections=self.bones[s],
                    )
                )
        return rr.AnnotationContext(descs)


def _send_columns(
    rec: rr.RecordingStream,
    entity: str,
    frames: NDArray[np.int64],
    times: NDArray[np.int64],
    epoch: bool,
    columns: Any,
) -> None:
    """One `rr.send_columns` call (one chunk): rows at `frames` (the ``frame`` sequence)
    and `times` (ns: timestamps when epoch, else durations). Nothing for no rows."""
    if not len(frames):
        return
    t = np.asarray(times, np.int64)
    indexes = [
        rr.TimeColumn("frame", sequence=np.asarray(frames, np.int64)),
        rr.TimeColumn("time", timestamp=t.astype("datetime64[ns]"))
        if epoch
        else rr.TimeColumn("time", duration=t.astype("timedelta64[ns]")),
    ]
    rec.send_columns(entity, indexes=indexes, columns=columns)


class _Block:
    """What `RerunSink.log` keeps of each frame until the next send: plain numbers and
    references to the result's small arrays (the mask already reduced). `RerunSink._send`
    turns a block into columns with a few array operations per entity."""

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.frame: list[int] = []
        self.time: list[int] = []
        self.jpeg: list[tuple[int, bytes]] = []  # (row, JPEG) without a video asset
        self.mask: list[tuple[int, NDArray[np.uint8]]] = []  # (row, 0/1 mask) when changed
        self.mask_scale: list[tuple[int, float]] = []  # (row, scale) when changed
        self.contour: list[NDArray[np.float32] | None] = []
        self.track: list[NDArray[np.float64] | None] = []  # (J, 3) when tracked
        self.hyp: list[NDArray[np.float64] | None] = []  # (k, J, 3)
        self.probs: list[NDArray[np.float64] | None] = []  # (k,)
        self.bbox: list[tuple[int, int, int, int]] = []
        self.presence: list[float] = []  # NaN without an estimate
        self.solutions: list[float] = []
        self.tracked: list[float] = []
        self.error: list[float] = []  # NaN when unknown
        self.lagged: list[LaggedPose] = []  # fixed-lag poses of earlier frames, with joints

    def __len__(self) -> int:
        return len(self.frame)

    def truncate(self, n: int, n_lagged: int) -> None:
        """Back to its first n frames (and n_lagged fixed-lag poses): what a `log` that
        did not finish (an exception, Ctrl-C between two appends) had added goes, so that
        every per-frame list has one entry per frame when the block is sent."""
        for rows in (self.frame, self.time, self.contour, self.track, self.hyp, self.probs):
            del rows[n:]
        for rows in (self.bbox, self.presence, self.solutions, self.tracked, self.error):
            del rows[n:]
        for tagged in (self.jpeg, self.mask, self.mask_scale):
            while tagged and tagged[-1][0] >= n:
                tagged.pop()
        del self.lagged[n_lagged:]


def config_hash(cfg: Any) -> str:
    """12 hex digits identifying a run configuration (a dataclass tree, e.g. `Config`)."""
    import dataclasses

    data = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else cfg
    text = json.dumps(data, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


class RerunSink(SinkBase):
    """Logs one `FrameResult` per `log()` call to a `rr.RecordingStream` (see module docstring).

    joint_names: (J,) names, parents: (J,) parent index (-1 root) of the skeleton whose joints
    FrameResult.hypotheses_joints (K, J, 3) and track_joints (J, 3) hold (mm, camera frame).
    video_path: the input video; when it is an mp4/mov that Rerun can play, it is logged once
    as a video asset and frames are referenced by their timestamps (cheap), else each frame
    is JPEG-encoded. frame_size: (width, height) of the camera images.
    solution_probability: modes above it count as solutions (`[run] solution_probability`).
    top_k: most hypotheses per frame. truth: a ground truth is given (its error panel
    shows). name / properties: the recording's name and its properties (source, model,
    config hash...), shown in the viewer's recording panel.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        joint_names: Sequence[str],
        parents: Sequence[int] | NDArray[np.int64],
        video_path: str | Path | None = None,
        frame_size: tuple[int, int],
        solution_probability: float = 0.1,
        top_k: int = 4,
        truth: bool = False,
        name: str | None = None,
        properties: Mapping[str, str] | None = None,
        fov_deg: float = DEFAULT_FOV_DEG,
        jpeg_quality: int = 80,
        spacing_mm: float = 900.0,
        flush_every: int = 120,
        flush_seconds: float | None = None,
        send_blueprint: bool = True,
    ) -> None:
        self.rec = recording
        self.joint_names = list(joint_names)
        self.layout = _SkeletonLayout(self.joint_names, np.asarray(parents))
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.solution_probability = float(solution_probability)
        self.top_k = max(int(top_k), 1)
        self.jpeg_quality = int(jpeg_quality)
        self.spacing_mm = float(spacing_mm)
        self.flush_every = max(int(flush_every), 1)
        self.flush_seconds = None if flush_seconds is None else float(flush_seconds)
        self._last_send = time.monotonic()
        w, h = self.frame_size
        self.focal_px = focal_from_fov(h, fov_deg)
        self.principal = (0.5 * w, 0.5 * h)
        self.n_logged = 0
        self.log_seconds = 0.0  # total time spent in log()
        self._epoch: bool | None = None
        self._mask_scale: float | None = None
        self._last_mask: NDArray[np.uint8] | None = None
        # translation (mm) of the tracked frames' skeletons, per block, frames ascending
        # (for log_smoothed and the fixed-lag poses)
        self._placed: list[tuple[NDArray[np.int64], NDArray[np.float64]]] = []
        self._placement_last: NDArray[np.float64] = DEFAULT_PLACE
        self._done = False
        self._video_ts: NDArray[np.int64] | None = None
        self._log_static(video_path, name, properties, truth, send_blueprint)
        self._block = _Block()
        self._reduce_mask = MaskReducer(MASK_MAX_WIDTH)
        # per-point arrays of the top_k hypotheses, built once
        cls, kk = self.layout.cls, self.top_k
        self._hyp_cls = HYPOTHESIS_CLASS_BASE * np.arange(1, kk + 1)[:, None] + cls  # (K, M)
        self._shift = np.outer(np.arange(1, kk + 1) * self.spacing_mm, [1.0, 0.0, 0.0])

    # ------------------------------------------------------------------ set-up
    def _log_static(
        self,
        video_path: str | Path | None,
        name: str | None,
        properties: Mapping[str, str] | None,
        truth: bool,
        send_blueprint: bool,
    ) -> None:
        rec, (w, h) = self.rec, self.frame_size
        if name:
            rec.send_recording_name(name)
        if properties:
            keys = [str(k) for k in properties]
            rec.send_property(
                "mocapcam",
                rr.AnyValues(**{k: str(properties[k]) for k in keys}),
            )
        rec.log("world", rr.ViewCoordinates.RDF, static=True)
        rec.log("world", self.layout.annotation_context(self.joint_names, self.top_k), static=True)
        rec.log(
            "world/camera",
            rr.Pinhole(
                focal_length=float(self.focal_px),
                width=w,
                height=h,
                camera_xyz=rr.ViewCoordinates.RDF,
                image_plane_distance=1000.0,
            ),
            static=True,
        )
        rec.log(
            "world/camera/mask",
            rr.AnnotationContext([(0, "background", (0, 0, 0, 0)), (1, "person", MASK_RGBA)]),
            static=True,
        )
        rec.log("world/hypotheses/labels", rr.Points3D.from_fields(show_labels=True), static=True)
        for path in ("world/track", "world/hypotheses", "world/lagged", "world/smoothed"):
            rec.log(path, rr.Points3D.from_fields(show_labels=False), static=True)
        series = [
            ("series/presence", "p(human)", PRESENCE_RGB),
            ("series/tracked", "tracker on", TRACKED_RGB),
            ("series/solutions", f"solutions (p > {self.solution_probability:g})", (200, 120, 0)),
            ("series/error_deg", "RMS error (deg)", (200, 0, 120)),
        ]
        series += [
            (f"series/probability/{k}", f"p(solution {k})", PROBABILITY_RGB[k % 8])
            for k in range(self.top_k)
        ]
        for path, label, colour in series:
            rec.log(path, rr.SeriesLines(colors=[colour], names=[label]), static=True)
        if video_path is not None and Path(video_path).suffix.lower() in VIDEO_SUFFIXES:
            try:
                asset = rr.AssetVideo(path=str(video_path))
                ts = np.asarray(asset.read_frame_timestamps_nanos(), np.int64)
            except Exception:  # noqa: BLE001 - a codec Rerun cannot play: fall back to JPEG
                ts = None
            if ts is not None and ts.size:
                rec.log("world/camera/image", asset, static=True)
                self._video_ts = ts
        if send_blueprint:
            rec.send_blueprint(
                default_blueprint(self.frame_size, truth=truth),
                make_active=True,
                make_default=True,
            )

    @property
    def uses_video_asset(self) -> bool:
        """True when the camera image is a video asset with per-frame references."""
        return self._video_ts is not None

    # ------------------------------------------------------------------ per frame
    def log(self, result: FrameResult) -> None:
        """Keep what one processed frame shows (`_Block`); send the block as columns every
        `flush_every` frames (or `flush_seconds`, for a viewer)."""
        if self._done:
            raise InputError("RerunSink is closed")
        t0 = time.perf_counter()
        check_joints(result, len(self.joint_names))
        fr, b = result.frame, self._block
        t = int(fr.time_ns)
        if self._epoch is None:
            self._epoch = t > EPOCH_THRESHOLD_NS
        n0, nl0, last, scale = len(b), len(b.lagged), self._last_mask, self._mask_scale
        try:
            b.frame.append(int(fr.index))
            b.time.append(t)
            if self._video_ts is None:
                self._add_jpeg(result)
            self._add_silhouette(result)
            self._add_poses(result)
        except BaseException:  # Ctrl-C too: the frame goes whole, `abort` sends the rest
            b.truncate(n0, nl0)
            self._last_mask, self._mask_scale = last, scale
            raise
        self.n_logged += 1
        if len(b) >= self.flush_every or (
            self.flush_seconds is not None
            and time.monotonic() - self._last_send >= self.flush_seconds
        ):
            self._send()
        self.log_seconds += time.perf_counter() - t0

    __call__ = log

    def _add_jpeg(self, result: FrameResult) -> None:
        ok, buf = cv2.imencode(
            ".jpg", result.frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        )
        if ok:
            self._block.jpeg.append((len(self._block) - 1, buf.tobytes()))

    def _add_silhouette(self, result: FrameResult) -> None:
        sil, b = result.silhouette, self._block
        row = len(b) - 1
        mask, scale = self._reduce_mask(sil)
        if scale > 0 and scale != self._mask_scale:
            b.mask_scale.append((row, scale))
            self._mask_scale = scale
        last = self._last_mask
        if last is None or last.shape != mask.shape or not np.array_equal(last, mask):
            # unchanged masks (an empty scene, a person standing still) are not re-logged
            b.mask.append((row, mask))
            self._last_mask = mask
        contour = sil.contour
        b.contour.append(contour if len(contour) >= 2 else None)
        b.bbox.append(sil.bbox)

    def _add_poses(self, result: FrameResult) -> None:
        b, est = self._block, result.estimate
        tracked = result.track is not None and result.track.tracked
        b.track.append(result.track_joints if tracked else None)
        b.tracked.append(1.0 if tracked else 0.0)
        hj = result.hypotheses_joints
        k = 0 if hj is None else min(int(hj.shape[0]), self.top_k)
        b.hyp.append(hj[:k] if k else None)
        b.probs.append(self._probabilities(result, k) if k else None)
        if est is not None:
            b.presence.append(float(est.presence))
            b.solutions.append(float(est.solutions(self.solution_probability)))
        else:
            b.presence.append(np.nan)
            b.solutions.append(np.nan)
        err = result.truth_error_deg
        b.error.append(float(err) if err is not None else np.nan)
        lag = result.lagged
        if lag is not None and lag.joints is not None and np.all(np.isfinite(lag.joints)):
            b.lagged.append(lag)

    @staticmethod
    def _probabilities(result: FrameResult, k: int) -> NDArray[np.float64]:
        if result.probabilities is not None:
            return np.asarray(result.probabilities[:k], np.float64)
        if result.estimate is not None:
            return np.asarray(result.estimate.density.weights[:k], np.float64)
        return np.full(k, np.nan)

    # ------------------------------------------------------------------ per block
    def _send(self) -> None:
        """The block as one chunk per entity (`rr.send_columns`), then hand them on."""
        b = self._block
        if len(b):
            frames = np.asarray(b.frame, np.int64)
            times = np.asarray(b.time, np.int64)
            self._send_images(b, frames, times)
            self._send_silhouettes(b, frames, times)
            self._send_skeletons(b, frames, times)
            self._send_series(b, frames, times)
            b.clear()
            self.rec.flush(timeout_sec=0.0)  # hand the chunks to the sinks, do not wait
        self._last_send = time.monotonic()

    def _columns(self, entity: str, frames: NDArray, times: NDArray, columns: Any) -> None:
        _send_columns(self.rec, entity, frames, times, bool(self._epoch), columns)

    def _send_images(self, b: _Block, frames: NDArray, times: NDArray) -> None:
        if self._video_ts is not None:
            ok = (frames >= 0) & (frames < len(self._video_ts))
            cols = rr.VideoFrameReference.columns_nanos(self._video_ts[frames[ok]])
            self._columns("world/camera/image", frames[ok], times[ok], cols)
        elif b.jpeg:
            rows = np.asarray([r for r, _ in b.jpeg])
            cols = rr.EncodedImage.columns(
                blob=[j for _, j in b.jpeg], media_type=["image/jpeg"] * len(rows)
            )
            self._columns("world/camera/image", frames[rows], times[rows], cols)

    def _send_silhouettes(self, b: _Block, frames: NDArray, times: NDArray) -> None:
        if b.mask_scale:
            rows = np.asarray([r for r, _ in b.mask_scale])
            cols = rr.Transform3D.columns(scale=[[1.0 / s] * 3 for _, s in b.mask_scale])
            self._columns("world/camera/mask", frames[rows], times[rows], cols)
        if b.mask:
            rows = np.asarray([r for r, _ in b.mask])
            fmts = [
                ImageFormat(width=m.shape[1], height=m.shape[0], channel_datatype="U8")
                for _, m in b.mask
            ]
            cols = rr.SegmentationImage.columns(buffer=[m.reshape(-1) for _, m in b.mask],
                                                format=fmts)  # fmt: skip
            self._columns("world/camera/mask", frames[rows], times[rows], cols)
        strips = [np.concatenate([c, c[:1]]) for c in b.contour if c is not None]
        lengths = [int(c is not None) for c in b.contour]
        cols = rr.LineStrips2D.columns(strips=strips).partition(lengths)
        self._columns("world/camera/contour", frames, times, cols)

    def _placements(self, b: _Block) -> NDArray[np.float64]:
        """(B, 3) translation of each frame's skeletons: `place_skeletons` of the tracked
        pose (else the top mode) in the silhouette's box; a frame without one keeps the
        last placement."""
        n, j = len(b), len(self.joint_names)
        ref = np.full((n, j, 3), np.nan)
        for r, (tj, hj) in enumerate(zip(b.track, b.hyp, strict=True)):
            if tj is not None:
                ref[r] = tj
            elif hj is not None:
                ref[r] = hj[0]
        off = place_skeletons(ref, np.asarray(b.bbox), self.focal_px, self.principal)
        ok = np.all(np.isfinite(off), axis=1)
        last = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
        out = np.where((last >= 0)[:, None], off[np.maximum(last, 0)], self._placement_last)
        self._placement_last = out[-1].copy()
        return out

    def _send_skeletons(self, b: _Block, frames: NDArray, times: NDArray) -> None:
        sel, cls, m, kk = self.layout.sel, self.layout.cls, len(self.layout.sel), self.top_k
        n, j = len(b), len(self.joint_names)
        off = self._placements(b)
        # the tracker: M points per tracked frame
        on = np.asarray([tj is not None for tj in b.track])
        if on.any():
            tj = np.stack([x for x in b.track if x is not None])
            self._placed.append((frames[on], off[on]))
            pts = (tj[:, sel] + off[on][:, None, :]).astype(np.float32).reshape(-1, 3)
        else:
            pts = np.zeros((0, 3), np.float32)
        self._send_lagged(b)
        nt = int(on.sum())
        cols = rr.Points3D.columns(
            positions=pts, class_ids=np.tile(cls, nt), keypoint_ids=np.tile(sel, nt),
            radii=np.full(nt * m, 22.0, np.float32),
        ).partition(np.where(on, m, 0))  # fmt: skip
        self._columns("world/track", frames, times, cols)
        # the k modes of each frame in one entity, shifted beside the tracked pose
        ks = np.asarray([0 if h is None else len(h) for h in b.hyp])
        valid = np.arange(kk)[None, :] < ks[:, None]  # (B, K)
        hyp = np.full((n, kk, j, 3), np.nan)
        probs = np.full((n, kk), np.nan)
        for r, (h, p) in enumerate(zip(b.hyp, b.probs, strict=True)):
            if h is not None:
                hyp[r, : len(h)] = h
                probs[r, : len(p)] = p  # type: ignore[arg-type]
        pts = hyp[:, :, sel] + (off[:, None, :] + self._shift[None])[:, :, None, :]
        pts, p, kidx = pts[valid], probs[valid], np.nonzero(valid)[1]  # (V, M, 3), (V,)
        radii = np.repeat(8.0 + 20.0 * np.clip(p, 0.0, 1.0), m).astype(np.float32)
        cols = rr.Points3D.columns(
            positions=pts.reshape(-1, 3).astype(np.float32),
            class_ids=self._hyp_cls[kidx].reshape(-1), keypoint_ids=np.tile(sel, len(kidx)),
            radii=radii,
        ).partition(ks * m)  # fmt: skip
        self._columns("world/hypotheses", frames, times, cols)
        # one label above each mode's head (y down)
        heads = pts[np.arange(len(pts)), np.argmin(pts[:, :, 1], axis=1)] if len(pts) else pts
        heads = heads.reshape(-1, 3) - [0.0, 150.0, 0.0]
        cols = rr.Points3D.columns(
            positions=heads.astype(np.float32),
            labels=[f"{k}: p={x:.2f}" for k, x in zip(kidx.tolist(), p.tolist(), strict=True)],
            radii=np.ones(len(kidx), np.float32),
        ).partition(ks)  # fmt: skip
        self._columns("world/hypotheses/labels", frames, times, cols)

    def _placed_at(self, frames: NDArray[np.int64]) -> NDArray[np.float64]:
        """(F, 3) the translations the tracked skeletons of these frames were placed with
        (`_placed`, searched from the latest block back: a fixed-lag pose is a few blocks
        late at most); the latest placement for a frame not found."""
        out = np.tile(self._placement_last, (len(frames), 1))
        todo = np.ones(len(frames), bool)
        for pf, po in reversed(self._placed):
            if not todo.any():
                break
            at = np.clip(np.searchsorted(pf, frames), 0, len(pf) - 1)
            hit = todo & (pf[at] == frames)
            out[hit] = po[at[hit]]
            todo &= ~hit
        return out

    def _send_lagged(self, b: _Block) -> None:
        """The block's fixed-lag poses at their own frames' indices, placed where those
        frames' tracked skeletons were (the lagged frames are tracked ones)."""
        if not b.lagged:
            return
        sel, cls, m = self.layout.sel, self.layout.cls, len(self.layout.sel)
        n = len(b.lagged)
        lf = np.asarray([x.frame for x in b.lagged], np.int64)
        lt = np.asarray([x.time_ns for x in b.lagged], np.int64)
        lo = self._placed_at(lf)
        pts = np.stack([x.joints[sel] for x in b.lagged]) + lo[:, None, :]  # type: ignore[index]
        cols = rr.Points3D.columns(
            positions=pts.reshape(-1, 3).astype(np.float32),
            class_ids=np.tile(cls + LAG_CLASS_BASE, n), keypoint_ids=np.tile(sel, n),
            radii=np.full(n * m, 16.0, np.float32),
        ).partition(np.full(n, m))  # fmt: skip
        self._columns("world/lagged", lf, lt, cols)

    def _send_series(self, b: _Block, frames: NDArray, times: NDArray) -> None:
        def scalars(entity: str, values: list[float] | NDArray) -> None:
            v = np.asarray(values, np.float64)
            ok = np.isfinite(v)
            if ok.any():
                self._columns(entity, frames[ok], times[ok], rr.Scalars.columns(scalars=v[ok]))

        has = np.isfinite(np.asarray(b.presence))
        scalars("series/presence", b.presence)
        scalars("series/tracked", b.tracked)
        s = np.asarray(b.solutions)
        s[~has] = np.nan
        scalars("series/solutions", s)
        scalars("series/error_deg", b.error)
        for k in range(self.top_k):
            v = np.asarray([p[k] if p is not None and len(p) > k else np.nan for p in b.probs])
            rows = np.asarray([p is not None and len(p) > k for p in b.probs])
            if rows.any():
                self._columns(f"series/probability/{k}", frames[rows], times[rows],
                              rr.Scalars.columns(scalars=v[rows]))  # fmt: skip

    # ------------------------------------------------------------------ end of run
    def log_smoothed(self, track: SmoothedTrack) -> None:
        """The smoothed trajectory on /world/smoothed, at the frames where the tracker was on,
        placed like the tracked pose of the same frame."""
        if self._done or track.joints is None or not len(track.frame):
            return
        self._send()  # the last block's placements
        if not self._placed:
            return
        placed_f = np.concatenate([f for f, _ in self._placed])
        placed_o = np.concatenate([o for _, o in self._placed])
        order = np.argsort(placed_f, kind="stable")
        placed_f, placed_o = placed_f[order], placed_o[order]
        f = np.asarray(track.frame, np.int64)
        at = np.clip(np.searchsorted(placed_f, f), 0, len(placed_f) - 1)
        ok = (placed_f[at] == f) & np.all(np.isfinite(track.joints), axis=(1, 2))
        sel, cls, m = self.layout.sel, self.layout.cls, len(self.layout.sel)
        idx = np.nonzero(ok)[0]
        for lo in range(0, len(idx), 1000):
            r = idx[lo : lo + 1000]
            pts = track.joints[r][:, sel] + placed_o[at[r]][:, None, :]
            cols = rr.Points3D.columns(
                positions=pts.reshape(-1, 3).astype(np.float32),
                class_ids=np.tile(cls + SMOOTH_CLASS_BASE, len(r)),
                keypoint_ids=np.tile(sel, len(r)), radii=np.full(len(r) * m, 14.0, np.float32),
            ).partition(np.full(len(r), m))  # fmt: skip
            self._columns("world/smoothed", f[r], np.asarray(track.time_ns, np.int64)[r], cols)

    def close(self) -> None:
        """Send the last batch, flush everything to the sinks, finish the recording (footer).

        When the recording is served (`open_recording(serve=True)`), keep serving it until
        Ctrl-C (or SIGTERM) first, so that a web viewer can still open it."""
        if self._done:
            return
        try:
            self._send()
            self.rec.flush()
            self._serve_until_interrupted()
        except RuntimeError:
            if not getattr(self.rec, "mocapcam_stdout", False):
                raise
            # `--stdout` could not be written to the end (its reader closed the pipe, e.g.
            # `| head`, or a redirected file's disk is full): Rerun's writer thread ended;
            # _finish says so in one line
        finally:
            self._finish()

    def abort(self) -> None:
        """After an error: keep what was logged (the file stays a valid recording)."""
        if self._done:
            return
        try:
            self._send()
        finally:
            self._finish()

    def _serve_until_interrupted(self) -> None:
        import sys

        url = getattr(self.rec, "mocapcam_serving", None)
        if not url:
            return
        print(f"mocapcam: all frames sent; still serving {url} until Ctrl-C", file=sys.stderr)
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass

    def _finish(self) -> None:
        self._done = True
        try:
            self.rec.flush()
            self.rec.disconnect()
        except RuntimeError as e:  # a viewer that went away: one line, not a traceback
            from ..errors import OutputError, ViewerError

            if getattr(self.rec, "mocapcam_stdout", False):
                raise OutputError(
                    "standard output: the Rerun stream could not be written to the end "
                    "(the reader closed the pipe, or the disk is full)"
                ) from None
            if not getattr(self.rec, "mocapcam_viewer", False):
                raise  # a file that cannot be written: the caller names it

            raise ViewerError(f"Rerun viewer: {first_line(e)}") from None


def default_blueprint(frame_size: tuple[int, int], *, truth: bool = False) -> rrb.Blueprint:
    """Camera (image + mask + contour + tracked skeleton) and 3D skeletons on top; time
    series panels below (the ground-truth error only with a truth). The camera column's
    share follows the frame's aspect ratio, so a portrait video gets no wide margins."""
    w, h = frame_size
    aspect = w / h if h > 0 else 16 / 9
    camera_share = float(np.clip(aspect / (16 / 9), 0.25, 1.5))
    panels = [
        rrb.TimeSeriesView(
            origin="/series",
            contents=["/series/presence", "/series/tracked", "/series/probability/**"],
            name="presence, tracker, solution probabilities",
        ),
        rrb.TimeSeriesView(origin="/series/solutions", name="number of solutions"),
    ]
    if truth:
        panels.append(
            rrb.TimeSeriesView(origin="/series/error_deg", name="error vs ground truth (deg)")
        )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(
                    origin="/world/camera",
                    contents=["$origin/**", "/world/track"],
                    name="camera + silhouette + tracked pose",
                    visual_bounds=rrb.VisualBounds2D(x_range=[0, w], y_range=[0, h]),
                ),
                rrb.Spatial3DView(
                    origin="/world",
                    contents=["$origin/**", "- /world/camera/mask", "- /world/camera/contour"],
                    name="3D pose: tracker, solutions by probability (beside it)",
                ),
                column_shares=[camera_share, 1.0],
            ),
            rrb.Horizontal(*panels),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        collapse_panels=True,
    )


#: Default ports: Rerun's gRPC (SDK -> viewer) and its web viewer.
GRPC_PORT, WEB_PORT = 9876, 9090
#: Seconds to wait for a spawned viewer to listen.
SPAWN_WAIT_S = 10.0
#: Seconds a spawned viewer must stay alive once it listens (a window it cannot open).
SPAWN_GRACE_S = 1.5


def _listening(host: str, port: int, timeout: float = 1.0) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _grpc_address(url: str) -> tuple[str, int]:
    """("127.0.0.1", 9876) of "rerun+http://127.0.0.1:9876/proxy"; ViewerError if it is not one."""
    from urllib.parse import urlsplit

    from ..errors import ViewerError

    u = urlsplit(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname:
        raise ViewerError(
            f"--connect {url}: not a Rerun viewer URL (expected rerun+http://HOST:PORT/proxy)"
        )
    return u.hostname, u.port or GRPC_PORT


def _check_connect(url: str) -> None:
    """ViewerError at once (not after a 15 s gRPC time-out) when nobody listens at url."""
    from ..errors import ViewerError

    host, port = _grpc_address(url)
    if not _listening(host, port):
        raise ViewerError(
            f"--connect {url}: no Rerun viewer is listening there (start one with `rerun`, "
            "or use --spawn, --serve or --out FILE.rrd)"
        )


def _spawn_viewer(rec: rr.RecordingStream, port: int) -> None:
    """Start a native viewer; ViewerError at once when there is no display or it never listens."""
    import os
    import sys

    from ..errors import ViewerError

    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise ViewerError(
            "--spawn: no display (neither DISPLAY nor WAYLAND_DISPLAY is set); use --serve to "
            "view in a browser, or --out FILE.rrd and open it later"
        )
    if not _listening("127.0.0.1", port, 0.2):
        _launch_viewer(port)


def _viewer_command() -> list[str]:
    """The `rerun` viewer of this Python environment (else the one on PATH)."""
    import shutil
    import sys

    beside = Path(sys.executable).with_name("rerun")
    if beside.is_file():
        return [str(beside)]
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def _launch_viewer(port: int) -> None:
    """`rerun --port PORT` as a detached child whose output goes to a temporary file, not to
    our terminal: when it exits before listening (a display that cannot be opened), its
    first error line is in the ViewerError, and nothing else is printed."""
    import subprocess
    import tempfile

    from ..errors import ViewerError

    cmd = [*_viewer_command(), "--port", str(port), "--memory-limit", "75%"]
    # the child keeps its own descriptor of the (unlinked) file: never our terminal
    with tempfile.TemporaryFile() as out:
        try:
            proc = subprocess.Popen(
                cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out, start_new_session=True
            )
        except OSError as e:
            raise ViewerError(f"--spawn: the Rerun viewer could not be started ({e})") from None
        deadline = time.monotonic() + SPAWN_WAIT_S
        grace = None  # the viewer listens before it opens its window: it may still fail
        while grace is None or time.monotonic() < grace:
            code = proc.poll()
            if grace is None and _listening("127.0.0.1", port, 0.2):
                grace = time.monotonic() + SPAWN_GRACE_S
                continue
            if code is not None:
                out.seek(0)
                why = _first_error_line(out.read().decode(errors="replace"))
                raise ViewerError(
                    f"--spawn: the Rerun viewer exited ({why}); use --serve to view in a "
                    "browser, or --out FILE.rrd"
                )
            if grace is None and time.monotonic() > deadline:
                proc.terminate()
                raise ViewerError(
                    f"--spawn: the Rerun viewer did not start listening on port {port} within "
                    f"{SPAWN_WAIT_S:.0f} s; use --serve to view in a browser, or --out FILE.rrd"
                )
            time.sleep(0.2)


def _first_error_line(text: str) -> str:
    """The most telling line of a viewer's output (the last part of an 'Error: ...' line)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln for ln in lines if "error" in ln.lower()] or lines
    if not errs:
        return "no output"
    line = errs[0]
    if ": " in line and "winit" in line.lower():
        line = line.rsplit(": ", 1)[-1]  # 'Error: winit ... mod.rs:788: Failed to open ...'
    return line[:200]


def _serve(bind: str, grpc_port: int, web_port: int, memory_limit: str) -> tuple[Any, str]:
    """A gRPC server sink on bind:grpc_port and the web viewer on web_port; (sink, URL)."""
    from urllib.parse import quote

    from ..errors import ViewerError

    for port in (grpc_port, web_port):
        if _listening("127.0.0.1" if bind in ("0.0.0.0", "::") else bind, port, 0.2):
            raise ViewerError(f"--serve: port {port} is already in use on {bind}")
    try:
        server = rr.GrpcServerSink(bind_ip=bind, port=grpc_port, server_memory_limit=memory_limit)
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        grpc_url = f"rerun+http://{host}:{grpc_port}/proxy"
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
    except Exception as e:  # noqa: BLE001 - a port taken meanwhile, a bad address
        raise ViewerError(f"--serve on {bind}: {e}") from None
    return server, f"http://{host}:{web_port}/?url={quote(grpc_url, safe='')}"


def _check_stdout() -> None:
    """`--stdout` needs an open standard output that is not a terminal (one line each).

    A standard output closed when the process started (`... --stdout >&-`) is None in
    Python, and its descriptor 1 may since have been given to a file some library opened:
    the stream must not go there."""
    import sys

    from ..errors import OutputError, UsageError

    if sys.stdout is None:
        raise OutputError("standard output: is closed (nothing to write the stream to)")
    if sys.stdout.isatty():
        raise UsageError("--stdout: standard output is a terminal; pipe it, e.g. `| rerun -`")


def _to_stdout(rec: rr.RecordingStream) -> None:
    """The RRD stream to standard output.

    Through a file sink on the process's own descriptor (/dev/fd/1) where the system has
    one: `rec.stdout()` hangs for ever when its first write fails (stdout redirected to a
    full disk or /dev/full: rerun-sdk 0.41's writer thread dies, the call waits for it),
    while the file sink reports the failed write at once (a RuntimeError, turned into one
    line here). The bytes are the same RRD stream (`rerun rrd verify` passes, through a
    pipe too)."""
    from ..errors import OutputError

    fd_path = Path("/dev/fd/1")
    if not fd_path.exists():  # no /dev/fd (Windows): Rerun's own stdout sink
        rec.stdout()
        return
    try:
        rec.set_sinks(rr.FileSink(str(fd_path)))
    except RuntimeError as e:
        # "Failed to encode LogMsg: Failed to write: No space left on device (os error 28)"
        reason = first_line(e).rsplit(": ", 1)[-1]
        raise OutputError(f"standard output: cannot be written ({reason})") from None


def open_recording(
    app_id: str,
    out_path: str | Path | None = None,
    connect: str | bool | None = None,
    spawn: bool = False,
    serve: bool = False,
    *,
    bind: str = "127.0.0.1",
    stdout: bool = False,
    recording_id: str | None = None,
    grpc_port: int = GRPC_PORT,
    web_port: int = WEB_PORT,
    server_memory_limit: str = "25%",
) -> rr.RecordingStream:
    """A RecordingStream writing `out_path` and/or streaming to viewers.

    out_path: .rrd file (parent folders are created); default `recordings/<app_id>.rrd` when
    no viewer option is given. connect: a gRPC URL (e.g. "rerun+http://127.0.0.1:9876/proxy")
    or True for the default local viewer; refused at once (ViewerError) when nobody listens.
    spawn: start a native viewer and stream to it (ViewerError without a display).
    serve: host the data over gRPC and serve the web viewer (bound to `bind`, localhost by
    default: pass "0.0.0.0" to open it to the network); the URL to open is printed on
    stderr, and `RerunSink.close()` keeps serving until Ctrl-C (`rec.mocapcam_serving`).
    stdout: the RRD stream to standard output, for `mocapcam run ... --stdout | rerun -`
    (as Rerun's script helpers; alone). Options otherwise combine.
    """
    import sys

    from ..errors import UsageError

    if stdout and (out_path is not None or connect or spawn or serve):
        raise UsageError("--stdout cannot be combined with --out, --connect, --spawn or --serve")
    if stdout:
        _check_stdout()
    url = (connect if isinstance(connect, str) else None) or (
        f"rerun+http://127.0.0.1:{grpc_port}/proxy" if (connect or spawn) else None
    )
    if connect and url is not None:
        _grpc_address(url)
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    rec.mocapcam_serving = None  # type: ignore[attr-defined]
    rec.mocapcam_viewer = url is not None  # type: ignore[attr-defined]
    rec.mocapcam_stdout = stdout  # type: ignore[attr-defined]
    if stdout:
        if sys.stdout is not None:
            sys.stdout.flush()
        _to_stdout(rec)
        return rec
    sinks: list = []
    if out_path is None and not (connect or spawn or serve):
        out_path = Path("recordings") / f"{app_id}.rrd"
    if out_path is not None:
        p = Path(out_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(p)))
    if spawn:
        _spawn_viewer(rec, grpc_port)
    elif connect and url is not None:
        _check_connect(url)
    if url is not None:
        sinks.append(rr.GrpcSink(url))
    if serve:
        server, web_url = _serve(
            bind, grpc_port + (1 if spawn else 0), web_port, server_memory_limit
        )
        sinks.append(server)
        rec.mocapcam_serving = web_url  # type: ignore[attr-defined]
        print(f"mocapcam: Rerun web viewer at {web_url} (Ctrl-C to stop)", file=sys.stderr)
    rec.set_sinks(*sinks)
    return rec
