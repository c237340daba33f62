"""MCAP sink: `FrameResult` per frame -> an MCAP log of standard Foxglove messages.

Topics (log_time = publish_time = `Frame.time_ns`, the source's clock; header timestamps too):

    /mocapcam/skeletons   foxglove.SceneUpdate (protobuf), frame_id "camera" (OpenCV camera
                          frame, metres): entity "track" (the tracker's pose) and entities
                          "hypothesis_<k>" (k-th most probable mode, shifted (k + 1) *
                          spacing_m along x), each with one sphere per joint and a LINE_LIST of
                          bones (right limbs red, left blue); entities that disappear are deleted.
    /mocapcam/mask        foxglove.RawImage mono8 (person 255) at the background stage's scale.
    /mocapcam/contour     foxglove.ImageAnnotations: the silhouette contour (LINE_LOOP) in
                          full-frame pixels, to overlay on the camera image.
    /mocapcam/status      JSON (jsonschema): frame, presence, tracked, reinitialised,
                          solutions, probabilities, truth_error_deg.

The file is written to `<path>.part` and renamed to `path` by `close()`, so a file at
`path` is always complete; `abort()` (or an exception inside a `with` block) finishes the
partial file as a valid MCAP but leaves it at `<path>.part`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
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
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.timestamp_pb2 import Timestamp
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

from ..containers import FrameResult
from ..errors import InputError
from . import check_joints, joint_sides

TOPIC_SKELETONS = "/mocapcam/skeletons"
TOPIC_MASK = "/mocapcam/mask"
TOPIC_CONTOUR = "/mocapcam/contour"
TOPIC_STATUS = "/mocapcam/status"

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


def _stamp(t_ns: int) -> Timestamp:
    return Timestamp(seconds=int(t_ns) // 1_000_000_000, nanos=int(t_ns) % 1_000_000_000)


class McapSink:
    """Writes FrameResults to `path` as Foxglove messages (see module docstring).

    joint_names / parents: the skeleton of FrameResult joints ((J,) names and (J,) parent
    indices, -1 root); without them only joint spheres (grey) are written.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        joint_names: Sequence[str] | None = None,
        parents: Sequence[int] | np.ndarray | None = None,
        frame_id: str = "camera",
        spacing_m: float = 0.9,
        joint_radius_m: float = 0.03,
    ) -> None:
        self.path = Path(path)
        if self.path.is_dir():
            raise InputError(f"MCAP output {self.path} is a folder (expected a file path)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.part = self.path.with_name(self.path.name + ".part")
        self.frame_id = frame_id
        self.spacing_m = float(spacing_m)
        self.joint_radius_m = float(joint_radius_m)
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
        self._file = self.part.open("wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="mocapcam")
        self._ch: dict[str, int] = {}
        for topic, cls in (
            (TOPIC_SKELETONS, SceneUpdate),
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
        self._seq = 0
        self.n_written = 0
        self._done = False

    # -- messages
    def _skeleton_entity(
        self, eid: str, joints_mm: np.ndarray, offset_m: float, stamp: Timestamp, label: str
    ) -> SceneEntity:
        j = np.asarray(joints_mm, np.float64) * 1e-3 + np.array([offset_m, 0.0, 0.0])
        r = self.joint_radius_m * 2
        side = self._side if self._side is not None else np.zeros(len(j), np.int64)
        ident = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        spheres = [
            SpherePrimitive(
                pose=Pose(position=Vector3(x=x, y=y, z=z), orientation=ident),
                size=Vector3(x=r, y=r, z=r),
                color=Color(**dict(zip("rgba", _SIDE_RGBA[int(s)]))),
            )
            for (x, y, z), s in zip(j.tolist(), side.tolist())
        ]
        lines = []
        if self._child is not None and len(self._child):
            ends = np.stack([j[self._child], j[self._parent]], axis=1).reshape(-1, 3)  # (2B, 3)
            colours = [
                Color(**dict(zip("rgba", _SIDE_RGBA[int(s)])))
                for s in np.repeat(self._bone_side, 2)
            ]
            lines.append(
                LinePrimitive(
                    type=LinePrimitive.LINE_LIST,
                    pose=Pose(orientation=ident),
                    thickness=0.02,
                    points=[Point3(x=x, y=y, z=z) for x, y, z in ends.tolist()],
                    colors=colours,
                )
            )
        return SceneEntity(
            timestamp=stamp,
            frame_id=self.frame_id,
            id=eid,
            spheres=spheres,
            lines=lines,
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

    def log(self, result: FrameResult) -> None:
        """Write one frame's messages at the frame's time."""
        if self._done:
            raise InputError(f"McapSink for {self.path} is closed")
        if self._side is not None:
            check_joints(result, len(self._side))
        fr, sil = result.frame, result.silhouette
        t, stamp = int(fr.time_ns), _stamp(fr.time_ns)
        # skeletons
        entities = []
        if result.track_joints is not None and result.track is not None and result.track.tracked:
            entities.append(
                self._skeleton_entity("track", result.track_joints, 0.0, stamp, "tracker")
            )
        if result.hypotheses_joints is not None:
            probs = (
                result.probabilities
                if result.probabilities is not None
                else np.full(len(result.hypotheses_joints), np.nan)
            )
            for k, (hj, p) in enumerate(zip(result.hypotheses_joints, probs)):
                entities.append(
                    self._skeleton_entity(
                        f"hypothesis_{k}",
                        hj,
                        (k + 1) * self.spacing_m,
                        stamp,
                        f"{k}: p={float(p):.2f}",
                    )
                )
        ids = {e.id for e in entities}
        gone = sorted(self._entities - ids)
        deletions = [
            SceneEntityDeletion(timestamp=stamp, type=SceneEntityDeletion.MATCHING_ID, id=i)
            for i in gone
        ]
        self._entities = ids
        self._write(
            TOPIC_SKELETONS,
            SceneUpdate(deletions=deletions, entities=entities).SerializeToString(),
            t,
        )
        # mask and contour
        mask = np.ascontiguousarray(np.where(sil.mask > 0, 255, 0).astype(np.uint8))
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
        pts = [Point2(x=x, y=y) for x, y in np.asarray(sil.contour, np.float64).tolist()]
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
        # status
        est = result.estimate
        status = {
            "frame": int(fr.index),
            "presence": None if est is None else float(est.presence),
            "tracked": bool(result.track is not None and result.track.tracked),
            "reinitialised": bool(result.track is not None and result.track.reinitialised),
            "solutions": None if est is None else est.solutions(0.1),
            "probabilities": []
            if result.probabilities is None
            else [float(p) for p in result.probabilities],
            "truth_error_deg": None
            if result.truth_error_deg is None
            else float(result.truth_error_deg),
        }
        self._write(TOPIC_STATUS, json.dumps(status).encode(), t)
        self._seq += 1
        self.n_written += 1

    __call__ = log

    def _finish(self) -> None:
        if not self._done:
            self._done = True
            self._writer.finish()
            self._file.close()

    def close(self) -> None:
        """Finish the MCAP (summary, index) and rename `<path>.part` to `path`."""
        if self._done and not self.part.exists():
            return
        self._finish()
        os.replace(self.part, self.path)

    def abort(self) -> None:
        """Finish the partial file as a valid MCAP but leave it at `<path>.part`."""
        self._finish()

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
