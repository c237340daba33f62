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
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray
from rerun.encodings import ImageFormat

from ..containers import FrameResult
from ..errors import InputError
from . import (
    DEFAULT_FOV_DEG,
    DEFAULT_PLACE,
    SinkBase,
    SmoothedTrack,
    check_joints,
    focal_from_fov,
    joint_sides,
    place_skeleton,
)

#: RGB colours of the body sides (paper Fig. 5: right limbs red, left blue).
CENTRE_RGB, RIGHT_RGB, LEFT_RGB = (190, 190, 190), (230, 40, 40), (40, 90, 235)
TRACK_RGB = ((255, 255, 255), (255, 120, 60), (80, 200, 255))
SMOOTH_RGB = ((120, 255, 120), (60, 200, 60), (60, 160, 200))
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
        """Classes: 0-2 tracker, 10-12 smoothed, 100k + 0-2 the k-th hypothesis."""
        kps = [rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(joint_names)]
        groups = [(0, TRACK_RGB, "track"), (SMOOTH_CLASS_BASE, SMOOTH_RGB, "smoothed")]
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


class _Rows:
    """Rows of one entity buffered for one `rr.send_columns` call (one chunk per send).

    columns: the archetype's `columns` function. partitioned: each row holds a batch of
    instances (points, strips) whose per-row counts partition the concatenated arrays;
    else one instance per row.
    """

    def __init__(self, entity: str, columns: Callable[..., Any], partitioned: bool) -> None:
        self.entity = entity
        self.columns = columns
        self.partitioned = partitioned
        self.clear()

    def clear(self) -> None:
        self.frames: list[int] = []
        self.times: list[int] = []
        self.lengths: list[int] = []
        self.data: dict[str, list[Any]] = {}

    def add(self, frame: int, time_ns: int, n: int = 1, **components: Any) -> None:
        self.frames.append(frame)
        self.times.append(time_ns)
        self.lengths.append(n)
        for k, v in components.items():
            self.data.setdefault(k, []).append(v)

    def send(self, rec: rr.RecordingStream, epoch: bool) -> None:
        if not self.frames:
            return
        t = np.asarray(self.times, np.int64)
        indexes = [
            rr.TimeColumn("frame", sequence=np.asarray(self.frames, np.int64)),
            rr.TimeColumn("time", timestamp=t.astype("datetime64[ns]"))
            if epoch
            else rr.TimeColumn("time", duration=t.astype("timedelta64[ns]")),
        ]
        if self.partitioned:
            comps = {k: _concat(v) for k, v in self.data.items()}
            cols = self.columns(**comps).partition(self.lengths)
        else:
            cols = self.columns(**{k: v for k, v in self.data.items()})
        rec.send_columns(self.entity, indexes=indexes, columns=cols)
        self.clear()


def _concat(parts: list[Any]) -> Any:
    """Rows' instance batches -> one batch: arrays concatenated, lists (strips, labels) chained."""
    if parts and isinstance(parts[0], list):
        return [x for p in parts for x in p]
    return np.concatenate(parts)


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
        flush_every: int = 30,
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
        w, h = self.frame_size
        self.focal_px = focal_from_fov(h, fov_deg)
        self.principal = (0.5 * w, 0.5 * h)
        self.n_logged = 0
        self.log_seconds = 0.0  # total time spent in log()
        self._epoch: bool | None = None
        self._mask_scale: float | None = None
        self._last_mask: NDArray[np.uint8] | None = None
        self._placement: dict[int, NDArray[np.float64]] = {}  # frame -> translation (mm)
        self._placement_last: NDArray[np.float64] | None = None
        self._done = False
        self._video_ts: NDArray[np.int64] | None = None
        self._log_static(video_path, name, properties, truth, send_blueprint)
        self._rows = self._make_rows()
        # per-point arrays of the top_k hypotheses, built once
        sel, cls, kk = self.layout.sel, self.layout.cls, self.top_k
        self._hyp_cls = (HYPOTHESIS_CLASS_BASE * np.arange(1, kk + 1)[:, None] + cls).reshape(-1)
        self._hyp_kp = np.tile(sel, kk)
        self._shift = np.outer(np.arange(1, kk + 1) * self.spacing_mm, [1.0, 0.0, 0.0])
        self._r_track = np.full(len(sel), 22.0, np.float32)
        self._r_label = np.ones(kk, np.float32)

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
        for path in ("world/track", "world/hypotheses", "world/smoothed"):  # no joint names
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

    def _make_rows(self) -> dict[str, _Rows]:
        p3 = rr.Points3D.columns
        rows = {
            "image": _Rows(
                "world/camera/image",
                rr.VideoFrameReference.columns_nanos
                if self._video_ts is not None
                else rr.EncodedImage.columns,
                partitioned=False,
            ),
            "mask": _Rows("world/camera/mask", rr.SegmentationImage.columns, False),
            "mask_scale": _Rows("world/camera/mask", rr.Transform3D.columns, False),
            "contour": _Rows("world/camera/contour", rr.LineStrips2D.columns, True),
            "track": _Rows("world/track", p3, True),
            "hypotheses": _Rows("world/hypotheses", p3, True),
            "labels": _Rows("world/hypotheses/labels", p3, True),
        }
        for name in ("presence", "tracked", "solutions", "error_deg"):
            rows[name] = _Rows(f"series/{name}", rr.Scalars.columns, False)
        for k in range(self.top_k):
            rows[f"p{k}"] = _Rows(f"series/probability/{k}", rr.Scalars.columns, False)
        return rows

    @property
    def uses_video_asset(self) -> bool:
        """True when the camera image is a video asset with per-frame references."""
        return self._video_ts is not None

    # ------------------------------------------------------------------ per frame
    def log(self, result: FrameResult) -> None:
        """Buffer everything about one processed frame; send a batch every flush_every frames."""
        if self._done:
            raise InputError("RerunSink is closed")
        t0 = time.perf_counter()
        check_joints(result, len(self.joint_names))
        fr = result.frame
        i, t = int(fr.index), int(fr.time_ns)
        if self._epoch is None:
            self._epoch = t > EPOCH_THRESHOLD_NS
        self._add_image(result, i, t)
        self._add_silhouette(result, i, t)
        self._add_skeletons(result, i, t)
        self._add_series(result, i, t)
        self.n_logged += 1
        if self.n_logged % self.flush_every == 0:
            self._send()
        self.log_seconds += time.perf_counter() - t0

    __call__ = log

    def _add_image(self, result: FrameResult, i: int, t: int) -> None:
        rows = self._rows["image"]
        if self._video_ts is not None:
            if i < len(self._video_ts):
                rows.add(i, t, nanoseconds=int(self._video_ts[i]))
            return
        ok, buf = cv2.imencode(
            ".jpg", result.frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality]
        )
        if ok:
            rows.add(i, t, blob=buf.tobytes(), media_type="image/jpeg")

    def _add_silhouette(self, result: FrameResult, i: int, t: int) -> None:
        sil = result.silhouette
        mask, scale = sil.mask, sil.scale
        h, w = mask.shape[:2]
        if w > MASK_MAX_WIDTH:  # nearest-neighbour: a 0/255 mask stays binary
            size = (MASK_MAX_WIDTH, max(round(h * MASK_MAX_WIDTH / w), 1))
            mask = cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
            scale = sil.scale * MASK_MAX_WIDTH / w
        if scale > 0 and scale != self._mask_scale:
            self._rows["mask_scale"].add(i, t, scale=[1.0 / scale] * 3)
            self._mask_scale = scale
        last = self._last_mask
        if last is None or last.shape != mask.shape or not np.array_equal(last, mask):
            # unchanged masks (an empty scene, a person standing still) are not re-logged
            fmt = ImageFormat(width=mask.shape[1], height=mask.shape[0], channel_datatype="U8")
            self._rows["mask"].add(i, t, buffer=(mask > 0).view(np.uint8).reshape(-1), format=fmt)
            self._last_mask = mask if mask is not sil.mask else mask.copy()
        contour = np.asarray(sil.contour, np.float32)
        if len(contour) >= 2:
            strip = np.concatenate([contour, contour[:1]], axis=0)
            self._rows["contour"].add(i, t, 1, strips=[strip])
        else:
            self._rows["contour"].add(i, t, 0, strips=[])

    def _add_skeletons(self, result: FrameResult, i: int, t: int) -> None:
        sel, cls, m = self.layout.sel, self.layout.cls, len(self.layout.sel)
        tracked = result.track is not None and result.track.tracked
        tj = result.track_joints if tracked else None
        hj = result.hypotheses_joints
        k = 0 if hj is None else min(int(hj.shape[0]), self.top_k)
        offset = self._place(tj if tj is not None else (hj[0] if k else None), result)
        if tj is not None:
            self._placement[i] = offset
        # tracker
        if tj is not None:
            pts = (np.asarray(tj, np.float32)[sel] + offset.astype(np.float32)).astype(np.float32)
            self._rows["track"].add(
                i, t, m, positions=pts, class_ids=cls, keypoint_ids=sel, radii=self._r_track
            )
        else:
            self._rows["track"].add(i, t, 0, **_EMPTY_POINTS)
        # hypotheses in one entity, their labels in another
        if k:
            probs = self._probabilities(result, k)
            pts = np.asarray(hj[:k], np.float32)[:, sel] + (offset + self._shift[:k])[:, None, :]
            radii = np.repeat(8.0 + 20.0 * np.clip(probs, 0.0, 1.0), m).astype(np.float32)
            self._rows["hypotheses"].add(
                i, t, k * m, positions=pts.reshape(-1, 3).astype(np.float32),
                class_ids=self._hyp_cls[: k * m], keypoint_ids=self._hyp_kp[: k * m], radii=radii,
            )  # fmt: skip
            heads = pts[np.arange(k), np.argmin(pts[:, :, 1], axis=1)]
            heads[:, 1] -= 150.0  # y down: above the head
            self._rows["labels"].add(
                i, t, k, positions=heads.astype(np.float32),
                labels=[f"{j}: p={p:.2f}" for j, p in enumerate(probs.tolist())],
                radii=self._r_label[:k],
            )  # fmt: skip
        else:
            self._rows["hypotheses"].add(i, t, 0, **_EMPTY_POINTS)
            self._rows["labels"].add(i, t, 0, **_EMPTY_LABELS)

    def _place(self, ref: NDArray | None, result: FrameResult) -> NDArray[np.float64]:
        """Translation of this frame's skeletons (place_skeleton, else the last one)."""
        off = None
        if ref is not None:
            off = place_skeleton(
                np.asarray(ref, np.float64), result.silhouette.bbox, self.focal_px, self.principal
            )
        if off is None:
            return self._placement_last if self._placement_last is not None else DEFAULT_PLACE
        self._placement_last = off
        return off

    @staticmethod
    def _probabilities(result: FrameResult, k: int) -> NDArray[np.float64]:
        if result.probabilities is not None:
            return np.asarray(result.probabilities[:k], np.float64)
        if result.estimate is not None:
            return np.asarray(result.estimate.density.weights[:k], np.float64)
        return np.full(k, np.nan)

    def _add_series(self, result: FrameResult, i: int, t: int) -> None:
        rows, est = self._rows, result.estimate
        if est is not None:
            rows["presence"].add(i, t, scalars=float(est.presence))
            rows["solutions"].add(i, t, scalars=float(est.solutions(self.solution_probability)))
        tracked = result.track is not None and result.track.tracked
        rows["tracked"].add(i, t, scalars=1.0 if tracked else 0.0)
        if result.truth_error_deg is not None and np.isfinite(result.truth_error_deg):
            rows["error_deg"].add(i, t, scalars=float(result.truth_error_deg))
        hj = result.hypotheses_joints
        k = 0 if hj is None else min(int(hj.shape[0]), self.top_k)
        for j, p in enumerate(self._probabilities(result, k)):
            rows[f"p{j}"].add(i, t, scalars=float(p))

    def _send(self) -> None:
        epoch = bool(self._epoch)
        for rows in self._rows.values():
            rows.send(self.rec, epoch)
        self.rec.flush(timeout_sec=0.0)  # hand the chunks to the sinks, do not wait

    # ------------------------------------------------------------------ end of run
    def log_smoothed(self, track: SmoothedTrack) -> None:
        """The smoothed trajectory on /world/smoothed, at the frames where the tracker was on,
        placed like the tracked pose of the same frame."""
        if self._done or track.joints is None or not len(track.frame):
            return
        sel, cls = self.layout.sel, self.layout.cls
        rows = _Rows("world/smoothed", rr.Points3D.columns, True)
        for f, t, j in zip(track.frame.tolist(), track.time_ns.tolist(), track.joints):
            off = self._placement.get(int(f))
            if off is None or not np.all(np.isfinite(j)):
                continue
            rows.add(
                int(f), int(t), len(sel), positions=(j[sel] + off).astype(np.float32),
                class_ids=cls + SMOOTH_CLASS_BASE, keypoint_ids=sel,
                radii=np.full(len(sel), 14.0, np.float32),
            )  # fmt: skip
            if len(rows.frames) >= 1000:
                rows.send(self.rec, bool(self._epoch))
        rows.send(self.rec, bool(self._epoch))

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
            from ..errors import ViewerError

            if not getattr(self.rec, "mocapcam_viewer", False):
                raise  # a file that cannot be written: the caller names it

            msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ViewerError(f"Rerun viewer: {msg}") from None


_EMPTY_POINTS = {
    "positions": np.zeros((0, 3), np.float32),
    "class_ids": np.zeros(0, np.int64),
    "keypoint_ids": np.zeros(0, np.int64),
    "radii": np.zeros(0, np.float32),
}
_EMPTY_LABELS = {
    "positions": np.zeros((0, 3), np.float32),
    "labels": [],
    "radii": np.zeros(0, np.float32),
}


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
        try:
            rec.spawn(port=port, connect=False)
        except Exception as e:  # noqa: BLE001 - the SDK reports a failed start in many ways
            raise ViewerError(f"--spawn: the Rerun viewer could not be started ({e})") from None
        deadline = time.monotonic() + SPAWN_WAIT_S
        while not _listening("127.0.0.1", port, 0.2):
            if time.monotonic() > deadline:
                raise ViewerError(
                    f"--spawn: the Rerun viewer did not start listening on port {port} "
                    f"within {SPAWN_WAIT_S:.0f} s (no display, or no `rerun` viewer installed?)"
                )
            time.sleep(0.2)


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
    if stdout and sys.stdout.isatty():
        raise UsageError("--stdout: standard output is a terminal; pipe it, e.g. `| rerun -`")
    url = (connect if isinstance(connect, str) else None) or (
        f"rerun+http://127.0.0.1:{grpc_port}/proxy" if (connect or spawn) else None
    )
    if connect and url is not None:
        _grpc_address(url)
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    rec.mocapcam_serving = None  # type: ignore[attr-defined]
    rec.mocapcam_viewer = url is not None  # type: ignore[attr-defined]
    if stdout:
        sys.stdout.flush()
        rec.stdout()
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
