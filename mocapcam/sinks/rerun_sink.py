"""Rerun sink: `FrameResult` per frame -> a Rerun recording (rerun-sdk 0.41).

Timelines: ``frame`` (sequence: `Frame.index`) and ``time`` (the source clock: a duration
from 0 for video files / cameras / image folders, a timestamp for MCAP log times, i.e.
`Frame.time_ns` > 1e17 ns).

Entity tree (static = logged once, without time)::

    /camera                      2D view (full-frame pixels, x right, y down)
    /camera/image                rr.AssetVideo (static, mp4 input) + rr.VideoFrameReference per
                                 frame; otherwise rr.EncodedImage (JPEG) per frame
    /camera/mask                 rr.SegmentationImage, class 1 = person, at the background
                                 stage's scale; a rr.Transform3D(scale=1/scale) maps it onto the
                                 image; static rr.AnnotationContext (0 background, 1 person)
    /camera/contour              rr.LineStrips2D: the silhouette's outer contour (closed)
    /skeleton                    3D view; static rr.ViewCoordinates.RDF (camera frame, mm) and
                                 rr.AnnotationContext: classes 0/1/2 = centre/right/left bones of
                                 hypotheses (grey/red/blue, paper Fig. 5), 10/11/12 the same for
                                 the tracker; keypoint ids = joint indices, labelled by joint name
    /skeleton/track              rr.Points3D of the tracker's pose (class ids 10-12); cleared when off
    /skeleton/hypotheses/<k>     rr.Points3D of the k-th most probable mode (class ids 0-2),
                                 static rr.Transform3D shifting it (k + 1) * spacing_mm along x so
                                 hypotheses stand side by side; cleared when fewer modes
    /skeleton/hypotheses/<k>/label  rr.Points3D, one labelled point above the head: "k: p=0.62"
    /series/presence             rr.Scalars: p(human) of the silhouette's descriptor
    /series/tracked              rr.Scalars: 1 when the tracker is on, else 0
    /series/solutions            rr.Scalars: number of modes with probability > 0.1 (paper Fig. 4)
    /series/probability/<k>      rr.Scalars: probability of the k-th mode
    /series/error_deg            rr.Scalars: RMS joint-angle error vs ground truth (when known)

A default blueprint (`default_blueprint`) shows the camera view and the skeletons side by
side above three time-series panels (probabilities, solutions, error).

Use `open_recording(...)` for a stream writing a file and/or feeding a viewer. The file
sink streams: data reaches the file as it is logged (the sink also flushes every
`flush_every` frames), so a Ctrl-C or a crash leaves a recording that still opens, minus at
most the last few frames; `close()` flushes and writes the file's footer.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from numpy.typing import NDArray

from ..containers import FrameResult
from ..errors import InputError
from . import check_joints, joint_sides

#: RGB colours of the body sides (paper Fig. 5: right limbs red, left blue).
CENTRE_RGB, RIGHT_RGB, LEFT_RGB = (190, 190, 190), (230, 40, 40), (40, 90, 235)
TRACK_RGB = ((255, 255, 255), (255, 120, 60), (80, 200, 255))
MASK_RGBA = (255, 200, 0, 110)
VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v")
MASK_MAX_WIDTH = 480
#: Time values above this many ns are Unix timestamps (MCAP log times), else durations.
EPOCH_THRESHOLD_NS = 10**17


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

    def annotation_context(self, joint_names: Sequence[str]) -> rr.AnnotationContext:
        kps = [rr.AnnotationInfo(id=i, label=n) for i, n in enumerate(joint_names)]
        descs = []
        for base, colours, tag in (
            (0, (CENTRE_RGB, RIGHT_RGB, LEFT_RGB), "hypothesis"),
            (10, TRACK_RGB, "track"),
        ):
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


class RerunSink:
    """Logs one `FrameResult` per `log()` call to a `rr.RecordingStream` (see module docstring).

    joint_names: (J,) names, parents: (J,) parent index (-1 root) of the skeleton whose joints
    FrameResult.hypotheses_joints (K, J, 3) and track_joints (J, 3) hold (mm, camera frame).
    video_path: the input video; when it is an mp4/mov that Rerun can play, it is logged once
    as a video asset and frames are referenced by their timestamps (cheap), else each frame
    is JPEG-encoded. frame_size: (width, height) of the camera images.
    """

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        joint_names: Sequence[str],
        parents: Sequence[int] | NDArray[np.int64],
        video_path: str | Path | None = None,
        frame_size: tuple[int, int],
        jpeg_quality: int = 80,
        spacing_mm: float = 900.0,
        flush_every: int = 30,
        send_blueprint: bool = True,
    ) -> None:
        self.rec = recording
        self.joint_names = list(joint_names)
        self.layout = _SkeletonLayout(self.joint_names, np.asarray(parents))
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.jpeg_quality = int(jpeg_quality)
        self.spacing_mm = float(spacing_mm)
        self.flush_every = max(int(flush_every), 1)
        self.n_logged = 0
        self._k_logged = 0  # hypotheses entities currently holding data
        self._k_static = 0  # hypotheses entities whose static transform is logged
        self._track_on = False
        self._mask_scale: float | None = None
        self._epoch: bool | None = None
        self.log_seconds = 0.0  # total time spent in log()
        self._video_ts: NDArray[np.int64] | None = None
        rec = self.rec
        rec.log("skeleton", rr.ViewCoordinates.RDF, static=True)
        rec.log("skeleton", self.layout.annotation_context(self.joint_names), static=True)
        rec.log(
            "camera/mask",
            rr.AnnotationContext([(0, "background", (0, 0, 0, 0)), (1, "person", MASK_RGBA)]),
            static=True,
        )
        for path, name, colour in (
            ("series/presence", "p(human)", (40, 160, 60)),
            ("series/tracked", "tracker on", (120, 120, 120)),
            ("series/solutions", "solutions (p > 0.1)", (200, 120, 0)),
            ("series/error_deg", "RMS error (deg)", (200, 0, 120)),
        ):
            rec.log(path, rr.SeriesLines(colors=[colour], names=[name]), static=True)
        if video_path is not None and Path(video_path).suffix.lower() in VIDEO_SUFFIXES:
            try:
                asset = rr.AssetVideo(path=str(video_path))
                ts = np.asarray(asset.read_frame_timestamps_nanos(), np.int64)
            except Exception:  # noqa: BLE001 - a codec Rerun cannot play: fall back to JPEG
                ts = None
            if ts is not None and ts.size:
                rec.log("camera/image", asset, static=True)
                self._video_ts = ts
        if send_blueprint:
            rec.send_blueprint(
                default_blueprint(self.frame_size), make_active=True, make_default=True
            )

    @property
    def uses_video_asset(self) -> bool:
        """True when the camera image is a video asset with per-frame references."""
        return self._video_ts is not None

    def _set_time(self, index: int, time_ns: int) -> None:
        if self._epoch is None:
            self._epoch = time_ns > EPOCH_THRESHOLD_NS
        self.rec.set_time("frame", sequence=index)
        if self._epoch:
            self.rec.set_time("time", timestamp=np.datetime64(int(time_ns), "ns"))
        else:
            self.rec.set_time("time", duration=np.timedelta64(int(time_ns), "ns"))

    def log(self, result: FrameResult) -> None:
        """Log everything about one processed frame at its frame index and time."""
        t0 = time.perf_counter()
        rec, fr, sil = self.rec, result.frame, result.silhouette
        self._set_time(fr.index, fr.time_ns)
        # camera image
        if self._video_ts is not None and fr.index < len(self._video_ts):
            rec.log(
                "camera/image", rr.VideoFrameReference(nanoseconds=int(self._video_ts[fr.index]))
            )
        else:
            ok, buf = cv2.imencode(".jpg", fr.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
            if ok:
                rec.log(
                    "camera/image", rr.EncodedImage(contents=buf.tobytes(), media_type="image/jpeg")
                )
        # silhouette: mask placed onto the image by its scale, contour in full-frame pixels
        # A full-frame mask is logged at most MASK_MAX_WIDTH wide (it is an overlay; the
        # contour carries the full-resolution outline), placed by its scale transform.
        mask, scale = sil.mask, sil.scale
        step = int(np.ceil(mask.shape[1] / MASK_MAX_WIDTH))
        if step > 1:
            mask, scale = mask[::step, ::step], sil.scale / step
        if scale > 0 and scale != self._mask_scale:
            rec.log("camera/mask", rr.Transform3D(scale=1.0 / scale))
            self._mask_scale = scale
        rec.log("camera/mask", rr.SegmentationImage((mask > 0).astype(np.uint8)))
        if len(sil.contour) >= 2:
            strip = np.concatenate([sil.contour, sil.contour[:1]], axis=0)
            rec.log("camera/contour", rr.LineStrips2D([strip], colors=[(255, 230, 0)], radii=[1.5]))
        else:
            rec.log("camera/contour", rr.Clear(recursive=False))
        # 3D skeletons
        self._log_hypotheses(result)
        if result.track_joints is not None and result.track is not None and result.track.tracked:
            pts = np.asarray(result.track_joints, np.float32)[self.layout.sel]
            rec.log(
                "skeleton/track",
                rr.Points3D(
                    pts,
                    class_ids=self.layout.cls + 10,
                    keypoint_ids=self.layout.sel,
                    radii=[22.0],
                    show_labels=False,
                ),
            )
            self._track_on = True
        elif self._track_on:
            rec.log("skeleton/track", rr.Clear(recursive=False))
            self._track_on = False
        # time series
        est = result.estimate
        if est is not None:
            rec.log("series/presence", rr.Scalars([float(est.presence)]))
            rec.log("series/solutions", rr.Scalars([float(est.solutions(0.1))]))
        rec.log(
            "series/tracked",
            rr.Scalars([1.0 if result.track is not None and result.track.tracked else 0.0]),
        )
        if result.truth_error_deg is not None and np.isfinite(result.truth_error_deg):
            rec.log("series/error_deg", rr.Scalars([float(result.truth_error_deg)]))
        self.n_logged += 1
        if self.n_logged % self.flush_every == 0:
            rec.flush(timeout_sec=0.0)  # start a flush, do not wait
        self.log_seconds += time.perf_counter() - t0

    __call__ = log

    def _log_hypotheses(self, result: FrameResult) -> None:
        rec, lay = self.rec, self.layout
        hj, probs = result.hypotheses_joints, result.probabilities
        check_joints(result, len(self.joint_names))
        k = 0 if hj is None else int(hj.shape[0])
        if probs is None and k:
            probs = (
                result.estimate.density.weights[:k]
                if result.estimate is not None
                else np.full(k, np.nan)
            )
        for i in range(k):
            base = f"skeleton/hypotheses/{i}"
            if i >= self._k_static:
                rec.log(
                    base,
                    rr.Transform3D(translation=[(i + 1) * self.spacing_mm, 0.0, 0.0]),
                    static=True,
                )
                rec.log(
                    f"series/probability/{i}",
                    rr.SeriesLines(names=[f"p(solution {i})"]),
                    static=True,
                )
                self._k_static = i + 1
            joints = np.asarray(hj[i], np.float32)
            p = float(probs[i])
            rec.log(
                base,
                rr.Points3D(
                    joints[lay.sel],
                    class_ids=lay.cls,
                    keypoint_ids=lay.sel,
                    radii=[8.0 + 20.0 * max(min(p, 1.0), 0.0)],
                    show_labels=False,
                ),
            )
            head = joints[np.argmin(joints[:, 1])] - np.array(
                [0.0, 150.0, 0.0], np.float32
            )  # y down: above
            rec.log(
                f"{base}/label",
                rr.Points3D([head], labels=[f"{i}: p={p:.2f}"], radii=[1.0], show_labels=True),
            )
            rec.log(f"series/probability/{i}", rr.Scalars([p]))
        for i in range(k, self._k_logged):
            rec.log(f"skeleton/hypotheses/{i}", rr.Clear(recursive=True))
        self._k_logged = k

    def close(self) -> None:
        """Flush everything to the sinks and finish the recording (file footer)."""
        self.rec.flush()
        self.rec.disconnect()


def default_blueprint(frame_size: tuple[int, int]) -> rrb.Blueprint:
    """Camera (image + mask + contour) and 3D skeletons on top; time series panels below."""
    w, h = frame_size
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(
                    origin="/camera",
                    name="camera + silhouette",
                    visual_bounds=rrb.VisualBounds2D(x_range=[0, w], y_range=[0, h]),
                ),
                rrb.Spatial3DView(
                    origin="/skeleton", name="3D pose: tracker (left), solutions by probability"
                ),
                column_shares=[1, 1],
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    origin="/series",
                    contents=["/series/presence", "/series/tracked", "/series/probability/**"],
                    name="presence, tracker, solution probabilities",
                ),
                rrb.TimeSeriesView(origin="/series/solutions", name="number of solutions"),
                rrb.TimeSeriesView(origin="/series/error_deg", name="error vs ground truth (deg)"),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        collapse_panels=True,
    )


def open_recording(
    app_id: str,
    out_path: str | Path | None = None,
    connect: str | bool | None = None,
    spawn: bool = False,
    serve: bool = False,
    *,
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A RecordingStream writing `out_path` and/or streaming to a viewer.

    out_path: .rrd file (parent folders are created); default `recordings/<app_id>.rrd` when
    no viewer option is given. connect: a gRPC URL (e.g. "rerun+http://127.0.0.1:9876/proxy")
    or True for the default local viewer. spawn: start a native viewer and stream to it.
    serve: serve the data over gRPC for viewers to connect to (port 9876). Options combine.
    """
    rec = rr.RecordingStream(app_id, recording_id=recording_id)
    sinks: list = []
    if out_path is None and not (connect or spawn or serve):
        out_path = Path("recordings") / f"{app_id}.rrd"
    if out_path is not None:
        p = Path(out_path)
        p.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(p)))
    if spawn:
        rec.spawn(connect=False)
    if spawn or connect:
        sinks.append(rr.GrpcSink(connect) if isinstance(connect, str) else rr.GrpcSink())
    if serve:
        sinks.append(rr.GrpcServerSink())
    rec.set_sinks(*sinks)
    return rec
