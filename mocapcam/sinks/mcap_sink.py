"""MCAP sink: `FrameResult` per frame -> an MCAP log of standard Foxglove messages.

Topics (log_time = publish_time = `Frame.time_ns`, the source's clock; header timestamps too):

    /mocapcam/image        foxglove.CompressedImage (JPEG), frame_id "camera": the camera
                           image, at most `image_max_width` pixels wide, so that an Image
                           panel shows it with the contour and labels overlaid.
    /mocapcam/calibration  foxglove.CameraCalibration of that image (pinhole, focal length
                           from the assumed field of view, no distortion).
    /tf                    foxglove.FrameTransform "world" -> "camera": a Z-up world (x
                           forward, y left, z up) at the camera centre, the camera's OpenCV
                           axes (x right, y down, z forward) rotated into it.
    /mocapcam/skeletons    foxglove.SceneUpdate, frame_id "camera" (metres): entity "track"
                           (the tracker's pose) and entities "hypothesis_<k>" (k-th most
                           probable mode, shifted (k + 1) * spacing_m along x), placed in
                           front of the camera like the Rerun sink (`place_skeleton`), each
                           with one sphere per joint, a LINE_LIST of bones (right limbs red,
                           left blue) and a text "k: p=0.62" above the head; entities that
                           disappear are deleted.
    /mocapcam/lagged       foxglove.SceneUpdate: entity "lagged", the fixed-lag smoother's
                           pose of the frame `[tracker] fixed_lag` frames back, written with
                           the later frame at the time of the frame it belongs to (so its
                           log times run `fixed_lag` frames behind the other topics').
    /mocapcam/smoothed     foxglove.SceneUpdate: the smoothed trajectory, written at the end
                           (`log_smoothed`), one message per tracked frame at its time.
    /mocapcam/mask         foxglove.RawImage mono8 (person 255), at most `image_max_width` pixels
                           wide (nearest-neighbour samples of the stage's mask).
    /mocapcam/contour      foxglove.ImageAnnotations: the silhouette contour (LINE_LOOP) in
                           /mocapcam/image's pixels, to overlay on the camera image.
    /mocapcam/status       JSON (jsonschema): frame, presence, tracked, reinitialised,
                           solutions, probabilities, truth_error_deg.

The sink writes exactly the path it is given (the caller adds the temporary name and the
rename); `close()` writes the summary and index; `abort()` (or an exception inside a
`with` block) finishes the file as a valid MCAP of the frames written so far.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.Point2_pb2 import Point2
from foxglove_schemas_protobuf.Point3_pb2 import Point3
from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneEntityDeletion_pb2 import SceneEntityDeletion
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema
from numpy.typing import NDArray

from ..containers import FrameResult
from ..errors import InputError
from . import (
    DEFAULT_FOV_DEG,
    DEFAULT_PLACE,
    MaskReducer,
    SinkBase,
    SmoothedTrack,
    check_joints,
    focal_from_fov,
    joint_sides,
    place_skeleton,
)

TOPIC_IMAGE = "/mocapcam/image"
TOPIC_CALIBRATION = "/mocapcam/calibration"
TOPIC_TF = "/tf"
TOPIC_SMOOTHED = "/mocapcam/smoothed"
TOPIC_LAGGED = "/mocapcam/lagged"
TOPIC_SKELETONS = "/mocapcam/skeletons"
TOPIC_MASK = "/mocapcam/mask"
TOPIC_CONTOUR = "/mocapcam/contour"
TOPIC_STATUS = "/mocapcam/status"

#: Rotation of the camera's OpenCV axes into the Z-up world (x forward, y left, z up):
#: world = R @ camera, i.e. x_w = z_c, y_w = -x_c, z_w = -y_c; as a quaternion (x, y, z, w).
CAMERA_IN_WORLD_XYZW = (-0.5, 0.5, -0.5, 0.5)
_SMOOTH_RGBA = {0: (0.5, 1.0, 0.5, 1.0), 1: (0.25, 0.8, 0.25, 1.0), 2: (0.25, 0.65, 0.8, 1.0)}
_LAG_RGBA = {0: (1.0, 0.9, 0.35, 1.0), 1: (1.0, 0.7, 0.15, 1.0), 2: (0.75, 0.9, 0.35, 1.0)}
_SIDE_RGBA = {0: (0.75, 0.75, 0.75, 1.0), 1: (0.9, 0.16, 0.16, 1.0), 2: (0.16, 0.35, 0.92, 1.0)}
_STATUS_SCHEMA = {
    "type": "object",
    "properties": {
        "frame": {"type": "integer"},
        "presence": {"type": ["number", "null"]},
        "tracked": {"type": "boolean"},
        "reinitialised": {"type": "boolean"},
        "solutions": {"type": ["integer", "null"]},
        "probabilities": {"type": "array", "items": {"type": "number"}},
        "truth_error_deg": {"type": ["number", "null"]},
    },
}


#: Largest distance (image pixels) of the drawn contour from the silhouette's contour.
CONTOUR_TOLERANCE_PX = 0.75


def display_contour(xy: NDArray[np.float32]) -> NDArray[np.float64]:
    """A closed contour (N, 2) with the points a drawing does not need dropped: the
    Douglas-Peucker polygon (cv2.approxPolyDP) within CONTOUR_TOLERANCE_PX of it. A
    full-resolution contour has a point per boundary pixel (about 1,500 for a person 600
    pixels tall), each a protobuf message here; the polygon has about a tenth of them."""
    if len(xy) < 3:
        return np.asarray(xy, np.float64).reshape(-1, 2)
    poly = cv2.approxPolyDP(np.ascontiguousarray(xy, np.float32), CONTOUR_TOLERANCE_PX, True)
    return poly.reshape(-1, 2).astype(np.float64)


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=int(t_ns) // 1_000_000_000, nanos=int(t_ns) % 1_000_000_000)


class McapSink(SinkBase):
    """Writes FrameResults to `path` as Foxglove messages (see module docstring).

    joint_names / parents: the skeleton of FrameResult joints ((J,) names and (J,) parent
    indices, -1 root); without them only joint spheres (grey) are written.
    frame_size: (width, height) of the source images (needed for the calibration and the
    placement; taken from the first frame when None). solution_probability: modes above it
    count as solutions (`[run] solution_probability`). image: write the camera image topic.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        joint_names: Sequence[str] | None = None,
        parents: Sequence[int] | np.ndarray | None = None,
        frame_size: tuple[int, int] | None = None,
        solution_probability: float = 0.1,
        image: bool = True,
        image_max_width: int = 640,
        jpeg_quality: int = 75,
        fov_deg: float = DEFAULT_FOV_DEG,
        frame_id: str = "camera",
        spacing_m: float = 0.9,
        joint_radius_m: float = 0.03,
    ) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise InputError(f"MCAP output {self.path} is a folder (expected a file path)")
        self.frame_id = frame_id
        self.solution_probability = float(solution_probability)
        self.spacing_m = float(spacing_m)
        self.joint_radius_m = float(joint_radius_m)
        self.with_image = bool(image)
        self.image_max_width = int(image_max_width)
        self._reduce_mask = MaskReducer(self.image_max_width)
        self.jpeg_quality = int(jpeg_quality)
        self.fov_deg = float(fov_deg)
        self._size: tuple[int, int] | None = None
        self._img_scale = 1.0
        if frame_size is not None:
            self._set_size(frame_size)
        if joint_names is not None and parents is not None:
            par = np.asarray(parents, np.int64)
            if par.shape != (len(joint_names),):
                raise InputError(f"parents must have shape ({len(joint_names)},), got {par.shape}")
            side = joint_sides(joint_names)
            self._child = np.flatnonzero(par >= 0)
            self._parent = par[self._child]
            self._bone_side = side[self._child]
            self._side = side
        else:
            self._child = self._parent = self._bone_side = self._side = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="mocapcam")
        self._ch: dict[str, int] = {}
        for topic, cls in (
            (TOPIC_IMAGE, CompressedImage),
            (TOPIC_CALIBRATION, CameraCalibration),
            (TOPIC_TF, FrameTransform),
            (TOPIC_SKELETONS, SceneUpdate),
            (TOPIC_SMOOTHED, SceneUpdate),
            (TOPIC_LAGGED, SceneUpdate),
            (TOPIC_MASK, RawImage),
            (TOPIC_CONTOUR, ImageAnnotations),
        ):
            sid = register_schema(self._writer, cls)
            self._ch[topic] = self._writer.register_channel(
                topic=topic, message_encoding="protobuf", schema_id=sid
            )
        sid = self._writer.register_schema(
            "mocapcam.Status", "jsonschema", json.dumps(_STATUS_SCHEMA).encode()
        )
        self._ch[TOPIC_STATUS] = self._writer.register_channel(
            topic=TOPIC_STATUS, message_encoding="json", schema_id=sid
        )
        self._entities: set[str] = set()
        self._placement: dict[int, np.ndarray] = {}  # frame -> translation (mm)
        self._placement_last: np.ndarray | None = None
        self._seq = 0
        self.n_written = 0
        self._done = False

    def _set_size(self, frame_size: tuple[int, int]) -> None:
        w, h = int(frame_size[0]), int(frame_size[1])
        self._size = (w, h)
        self._img_scale = min(1.0, self.image_max_width / w) if w > 0 else 1.0
        self._focal_px = focal_from_fov(h, self.fov_deg)

    # -- messages
    def _skeleton_entity(
        self,
        eid: str,
        joints_mm: np.ndarray,
        offset_mm: np.ndarray,
        stamp: Timestamp,
        label: str,
        rgba: dict[int, tuple[float, float, float, float]] = _SIDE_RGBA,
    ) -> SceneEntity:
        j = (np.asarray(joints_mm, np.float64) + offset_mm) * 1e-3
        r = self.joint_radius_m * 2
        side = self._side if self._side is not None else np.zeros(len(j), np.int64)
        ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        colour = {s: Color(**dict(zip("rgba", c))) for s, c in rgba.items()}
        spheres = [
            SpherePrimitive(
                pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=ident),
                size=Vector3(x=r, y=r, z=r),
                color=colour[int(s)],
            )
            for (x, y, z), s in zip(j.tolist(), side.tolist())
        ]
        lines = []
        if self._child is not None and len(self._child):
            ends = np.stack([j[self._child], j[self._parent]], axis=1).reshape(-1, 3)  # (2B, 3)
            lines.append(
                LinePrimitive(
                    type=LinePrimitive.LINE_LIST,
                    pose=Pose(orientation=ident),
                    thickness=0.02,
                    points=[Point3(x=x, y=y, z=z) for x, y, z in ends.tolist()],
                    colors=[colour[int(s)] for s in np.repeat(self._bone_side, 2)],
                )
            )
        hx, hy, hz = j[int(np.argmin(j[:, 1]))].tolist()  # y down: the highest joint
        text = TextPrimitive(
            pose=Pose(position=Vector3(x=hx, y=hy - 0.2, z=hz), orientation=ident),
            billboard=True,
            font_size=14.0,
            scale_invariant=True,
            color=Color(r=1.0, g=1.0, b=1.0, a=1.0),
            text=label,
        )
        return SceneEntity(
            timestamp=stamp,
            frame_id=self.frame_id,
            id=eid,
            spheres=spheres,
            lines=lines,
            texts=[text],
            metadata=[KeyValuePair(key="label", value=label)],
        )

    def _write(self, topic: str, data: bytes, t_ns: int) -> None:
        self._writer.add_message(
            channel_id=self._ch[topic],
            log_time=int(t_ns),
            publish_time=int(t_ns),
            data=data,
            sequence=self._seq,
        )

    def _place(self, ref: np.ndarray | None, bbox: tuple[int, int, int, int]) -> np.ndarray:
        off = None
        if ref is not None and self._size is not None:
            w, h = self._size
            off = place_skeleton(np.asarray(ref, np.float64), bbox, self._focal_px, (w / 2, h / 2))
        if off is None:
            return self._placement_last if self._placement_last is not None else DEFAULT_PLACE
        self._placement_last = off
        return off

    def log(self, result: FrameResult) -> None:
        """Write one frame's messages at the frame's time."""
        if self._done:
            raise InputError(f"McapSink for {self.path} is closed")
        if self._side is not None:
            check_joints(result, len(self._side))
        fr = result.frame
        if self._size is None:
            self._set_size(fr.size)
        t, stamp = int(fr.time_ns), _stamp(fr.time_ns)
        if self.with_image:
            self._write_camera(result, t, stamp)
        self._write_skeletons(result, t, stamp)
        self._write_lagged(result)
        self._write_silhouette(result, t, stamp)
        self._write_status(result, t)
        self._seq += 1
        self.n_written += 1

    __call__ = log

    def _write_camera(self, result: FrameResult, t: int, stamp: Timestamp) -> None:
        """JPEG image, its calibration and the world -> camera transform."""
        fr, s = result.frame, self._img_scale
        if s < 1.0:
            W, H = fr.size
            size = (round(W * s), round(H * s))
            # the decoder's planes resized (PyAV), else the BGR frame
            img = fr.small(size, "area")
            if img is None:
                img = cv2.resize(fr.image, size, interpolation=cv2.INTER_AREA)
        else:
            img = fr.image
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if ok:
            msg = CompressedImage(
                timestamp=stamp, frame_id=self.frame_id, data=buf.tobytes(), format="jpeg"
            )
            self._write(TOPIC_IMAGE, msg.SerializeToString(), t)
        h, w = img.shape[:2]
        f, cx, cy = self._focal_px * s, w / 2, h / 2
        cal = CameraCalibration(
            timestamp=stamp,
            frame_id=self.frame_id,
            width=w,
            height=h,
            distortion_model="plumb_bob",
            D=[0.0] * 5,
            K=[f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
            R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            P=[f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
        )
        self._write(TOPIC_CALIBRATION, cal.SerializeToString(), t)
        qx, qy, qz, qw = CAMERA_IN_WORLD_XYZW
        tf = FrameTransform(
            timestamp=stamp,
            parent_frame_id="world",
            child_frame_id=self.frame_id,
            translation=Vector3(x=0.0, y=0.0, z=0.0),
            rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
        )
        self._write(TOPIC_TF, tf.SerializeToString(), t)

    def _write_skeletons(self, result: FrameResult, t: int, stamp: Timestamp) -> None:
        tracked = result.track is not None and result.track.tracked
        tj = result.track_joints if tracked else None
        hj = result.hypotheses_joints
        ref = tj if tj is not None else (hj[0] if hj is not None and len(hj) else None)
        off = self._place(ref, result.silhouette.bbox)
        entities = []
        if tj is not None:
            self._placement[int(result.frame.index)] = off
            entities.append(self._skeleton_entity("track", tj, off, stamp, "tracker"))
        if hj is not None:
            probs = (
                result.probabilities
                if result.probabilities is not None
                else np.full(len(hj), np.nan)
            )
            for k, (h, p) in enumerate(zip(hj, probs)):
                shift = off + np.array([(k + 1) * self.spacing_m * 1e3, 0.0, 0.0])
                entities.append(
                    self._skeleton_entity(f"hypothesis_{k}", h, shift, stamp, f"{k}: p={p:.2f}")
                )
        ids = {e.id for e in entities}
        deletions = [
            SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.MATCHING_ID, id=i)
            for i in sorted(self._entities - ids)
        ]
        self._entities = ids
        self._write(
            TOPIC_SKELETONS,
            SceneUpdate(deletions=deletions, entities=entities).SerializeToString(),
            t,
        )

    def _write_lagged(self, result: FrameResult) -> None:
        """The fixed-lag pose that came with this frame, at its own frame's time and place."""
        lag = result.lagged
        if lag is None or lag.joints is None or not np.all(np.isfinite(lag.joints)):
            return
        off = self._placement.get(int(lag.frame))
        if off is None:
            return
        t = int(lag.time_ns)
        e = self._skeleton_entity("lagged", lag.joints, off, _stamp(t), "fixed-lag", _LAG_RGBA)
        self._write(TOPIC_LAGGED, SceneUpdate(entities=[e]).SerializeToString(), t)

    def _write_silhouette(self, result: FrameResult, t: int, stamp: Timestamp) -> None:
        sil = result.silhouette
        # person 255, else 0, at most image_max_width wide (a full-resolution mask through
        # zstd was most of this sink's cost and of the file)
        mask, _ = self._reduce_mask(sil)
        mask *= 255
        img = RawImage(
            timestamp=stamp,
            frame_id=self.frame_id,
            width=mask.shape[1],
            height=mask.shape[0],
            encoding="mono8",
            step=mask.shape[1],
            data=mask.tobytes(),
        )
        self._write(TOPIC_MASK, img.SerializeToString(), t)
        xy = display_contour(
            np.asarray(sil.contour, np.float32) * (self._img_scale if self.with_image else 1.0)
        )
        pts = [Point2(x=x, y=y) for x, y in xy.tolist()]
        ann = ImageAnnotations(
            points=[
                PointsAnnotation(
                    timestamp=stamp,
                    type=PointsAnnotation.LINE_LOOP,
                    points=pts,
                    thickness=2.0,
                    outline_color=Color(r=1.0, g=0.9, b=0.0, a=1.0),
                )
            ]
            if pts
            else []
        )
        self._write(TOPIC_CONTOUR, ann.SerializeToString(), t)

    def _write_status(self, result: FrameResult, t: int) -> None:
        est = result.estimate
        status = {
            "frame": int(result.frame.index),
            "presence": None if est is None else float(est.presence),
            "tracked": bool(result.track is not None and result.track.tracked),
            "reinitialised": bool(result.track is not None and result.track.reinitialised),
            "solutions": None if est is None else est.solutions(self.solution_probability),
            "probabilities": []
            if result.probabilities is None
            else [float(p) for p in result.probabilities],
            "truth_error_deg": None
            if result.truth_error_deg is None
            else float(result.truth_error_deg),
        }
        self._write(TOPIC_STATUS, json.dumps(status).encode(), t)

    # -- end of run
    def log_smoothed(self, track: SmoothedTrack) -> None:
        """One SceneUpdate on /mocapcam/smoothed per tracked frame, at that frame's time."""
        if self._done or track.joints is None:
            return
        for f, t, j in zip(track.frame.tolist(), track.time_ns.tolist(), track.joints):
            off = self._placement.get(int(f))
            if off is None or not np.all(np.isfinite(j)):
                continue
            stamp = _stamp(t)
            e = self._skeleton_entity("smoothed", j, off, stamp, "smoothed", _SMOOTH_RGBA)
            self._write(TOPIC_SMOOTHED, SceneUpdate(entities=[e]).SerializeToString(), t)

    def _finish(self) -> None:
        if not self._done:
            self._done = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def close(self) -> None:
        """Finish the MCAP (summary, index)."""
        self._finish()

    def abort(self) -> None:
        """Finish the file as a valid MCAP of the frames written so far."""
        self._finish()
