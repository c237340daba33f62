"""Writers of MCAP test logs with camera images, using INDEPENDENT libraries (not mocapcam's own).

- foxglove-sdk: foxglove.CompressedImage / foxglove.RawImage, protobuf (`foxglove.open_mcap`).
- mcap-ros2-support: sensor_msgs/msg/CompressedImage and sensor_msgs/msg/Image, CDR.
- rosbags: a rosbag2 MCAP folder (metadata.yaml + .mcap) of sensor_msgs/msg/Image.
- mcap's raw Writer: JSON-encoded foxglove images (base64 `data`) and files without summary.
- damage helpers: truncate / bit-flip a copy of a file.

Every writer stores frames from `make_images` (seeded, a bright moving box on a dark
gradient), with log times T0 + i * DT_NS, so a reader's output can be compared exactly.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path

import cv2
import numpy as np

T0 = 1_700_000_000_000_000_000
DT_NS = 33_333_333

ROS2_IMAGE_MSGDEF = """std_msgs/Header header
uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""

ROS2_COMPRESSED_MSGDEF = """std_msgs/Header header
string format
uint8[] data
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""


def make_images(n: int, width: int = 64, height: int = 48, seed: int = 0) -> list[np.ndarray]:
    """n BGR uint8 images (height, width, 3): a gradient plus a box moving right, some noise."""
    rng = np.random.default_rng(seed)
    base = np.zeros((height, width, 3), np.uint8)
    base[..., 0] = np.linspace(20, 120, width, dtype=np.uint8)[None, :]
    base[..., 1] = np.linspace(10, 90, height, dtype=np.uint8)[:, None]
    base[..., 2] = 40
    out = []
    for i in range(n):
        im = base.copy()
        x = (4 + 3 * i) % max(width - 12, 1)
        im[height // 4 : height // 4 + 16, x : x + 10] = (30, 200, 250)
        im = np.clip(im.astype(np.int16) + rng.integers(-3, 4, im.shape), 0, 255).astype(np.uint8)
        out.append(im)
    return out


def _stamp(i: int) -> tuple[int, int]:
    t = T0 + i * DT_NS
    return t // 1_000_000_000, t % 1_000_000_000


def _png(im: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", im)
    assert ok
    return buf.tobytes()


def raw_payload(im: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """(data, step) of a BGR image in a raw encoding (rgb8, bgr8, mono8, rgba8, bgra8, mono16)."""
    h, w = im.shape[:2]
    if encoding == "rgb8":
        a = im[..., ::-1]
    elif encoding == "bgr8":
        a = im
    elif encoding == "rgba8":
        a = np.dstack([im[..., ::-1], np.full((h, w), 255, np.uint8)])
    elif encoding == "bgra8":
        a = np.dstack([im, np.full((h, w), 255, np.uint8)])
    elif encoding == "mono8":
        a = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
    elif encoding == "mono16":
        a = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY).astype("<u2") * 257
    else:  # an encoding readers do not know: 3 bytes per pixel
        a = im
    a = np.ascontiguousarray(a)
    return a.tobytes(), a.nbytes // h


# --------------------------------------------------------------------------- foxglove-sdk


def write_foxglove_sdk(
    path: Path,
    images: list[np.ndarray],
    *,
    kind: str = "compressed",
    topic: str = "/camera/image",
    extra_topics: tuple[str, ...] = (),
    chunk_size: int | None = None,
) -> Path:
    """foxglove.CompressedImage (PNG) or foxglove.RawImage (bgr8) in protobuf via foxglove-sdk.

    extra_topics: more image topics carrying the same frames (to test topic choice).
    """
    import foxglove
    from foxglove.channels import CompressedImageChannel, RawImageChannel
    from foxglove.mcap import MCAPWriteOptions
    from foxglove.messages import CompressedImage, RawImage, Timestamp

    ctx = foxglove.Context()
    opts = MCAPWriteOptions(chunk_size=chunk_size) if chunk_size else None
    writer = foxglove.open_mcap(str(path), allow_overwrite=True, context=ctx, writer_options=opts)
    chan_cls = CompressedImageChannel if kind == "compressed" else RawImageChannel
    chans = [chan_cls(t, context=ctx) for t in (topic, *extra_topics)]
    for i, im in enumerate(images):
        sec, nsec = _stamp(i)
        if kind == "compressed":
            msg = CompressedImage(
                timestamp=Timestamp(sec=sec, nsec=nsec), frame_id="cam", data=_png(im), format="png"
            )
        else:
            h, w = im.shape[:2]
            msg = RawImage(
                timestamp=Timestamp(sec=sec, nsec=nsec),
                frame_id="cam",
                width=w,
                height=h,
                encoding="bgr8",
                step=3 * w,
                data=im.tobytes(),
            )
        for c in chans:
            c.log(msg, log_time=T0 + i * DT_NS)
    writer.close()
    return path


# --------------------------------------------------------------------------- mcap-ros2-support


def write_ros2(
    path: Path,
    images: list[np.ndarray],
    *,
    kind: str = "raw",
    encoding: str = "rgb8",
    topic: str = "/cam",
    chunk_size: int = 1024 * 1024,
) -> Path:
    """sensor_msgs/msg/Image (raw, `encoding`) or sensor_msgs/msg/CompressedImage (jpeg), CDR."""
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        if kind == "raw":
            schema = w.register_msgdef("sensor_msgs/msg/Image", ROS2_IMAGE_MSGDEF)
        else:
            schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", ROS2_COMPRESSED_MSGDEF)
        for i, im in enumerate(images):
            sec, nsec = _stamp(i)
            header = {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "cam"}
            if kind == "raw":
                data, step = raw_payload(im, encoding)
                msg = {
                    "header": header,
                    "height": im.shape[0],
                    "width": im.shape[1],
                    "encoding": encoding,
                    "is_bigendian": 0,
                    "step": step,
                    "data": data,
                }
            else:
                _, buf = cv2.imencode(".jpg", im, [cv2.IMWRITE_JPEG_QUALITY, 95])
                msg = {"header": header, "format": "jpeg", "data": buf.tobytes()}
            w.write_message(
                topic, schema, msg, log_time=T0 + i * DT_NS, publish_time=T0 + i * DT_NS
            )
        w.finish()
    return path


# --------------------------------------------------------------------------- rosbags


def write_rosbag2(
    folder: Path,
    images: list[np.ndarray],
    *,
    topic: str = "/camera/image_raw",
    encoding: str = "bgr8",
) -> Path:
    """A rosbag2 folder (storage mcap) of sensor_msgs/msg/Image written by rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Image = ts.types["sensor_msgs/msg/Image"]
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(topic, Image.__msgtype__, typestore=ts)
        for i, im in enumerate(images):
            sec, nsec = _stamp(i)
            data, step = raw_payload(im, encoding)
            msg = Image(
                header=Header(stamp=Time(sec=sec, nanosec=nsec), frame_id="cam"),
                height=im.shape[0],
                width=im.shape[1],
                encoding=encoding,
                is_bigendian=0,
                step=step,
                data=np.frombuffer(data, np.uint8),
            )
            w.write(conn, T0 + i * DT_NS, ts.serialize_cdr(msg, Image.__msgtype__))
    return folder


# -------------------------------------------------- raw mcap Writer (JSON, no summary)

_JSON_SCHEMAS = {
    "foxglove.CompressedImage": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "object"},
            "frame_id": {"type": "string"},
            "data": {"type": "string", "contentEncoding": "base64"},
            "format": {"type": "string"},
        },
    },
    "foxglove.RawImage": {
        "type": "object",
        "properties": {
            "timestamp": {"type": "object"},
            "frame_id": {"type": "string"},
            "width": {"type": "integer"},
            "height": {"type": "integer"},
            "encoding": {"type": "string"},
            "step": {"type": "integer"},
            "data": {"type": "string", "contentEncoding": "base64"},
        },
    },
}


def write_json_foxglove(
    path: Path,
    images: list[np.ndarray],
    *,
    kind: str = "compressed",
    topic: str = "/img",
    summary: bool = True,
    chunked: bool = True,
    encoding: str = "rgb8",
    other_topic: bool = False,
) -> Path:
    """foxglove images in the JSON message encoding (jsonschema), base64 `data`, by mcap's Writer.

    summary=False writes no summary section at all (no index, no statistics, footer
    summary_start = 0), so readers must scan linearly. other_topic adds a non-image JSON topic.
    """
    from mcap.writer import IndexType, Writer

    name = "foxglove.CompressedImage" if kind == "compressed" else "foxglove.RawImage"
    opts = (
        {}
        if summary
        else {
            "index_types": IndexType.NONE,
            "repeat_channels": False,
            "repeat_schemas": False,
            "use_statistics": False,
            "use_summary_offsets": False,
        }
    )
    with path.open("wb") as f:
        w = Writer(f, use_chunking=chunked, **opts)
        w.start(profile="", library="tests/fixtures_mcap")
        sid = w.register_schema(name, "jsonschema", json.dumps(_JSON_SCHEMAS[name]).encode())
        cid = w.register_channel(topic, "json", sid)
        oid = None
        if other_topic:
            osid = w.register_schema("Counter", "jsonschema", b'{"type":"object"}')
            oid = w.register_channel("/counter", "json", osid)
        for i, im in enumerate(images):
            sec, nsec = _stamp(i)
            msg: dict = {"timestamp": {"sec": sec, "nsec": nsec}, "frame_id": "cam"}
            if kind == "compressed":
                msg.update(format="png", data=base64.b64encode(_png(im)).decode())
            else:
                data, step = raw_payload(im, encoding)
                msg.update(
                    width=im.shape[1],
                    height=im.shape[0],
                    encoding=encoding,
                    step=step,
                    data=base64.b64encode(data).decode(),
                )
            t = T0 + i * DT_NS
            w.add_message(
                cid, log_time=t, data=json.dumps(msg).encode(), publish_time=t, sequence=i
            )
            if oid is not None:
                w.add_message(oid, log_time=t, data=json.dumps({"n": i}).encode(), publish_time=t)
        w.finish()
    return path


def write_no_images(path: Path) -> Path:
    """A valid MCAP with one JSON topic and no image topic."""
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("Counter", "jsonschema", b'{"type":"object"}')
        cid = w.register_channel("/counter", "json", sid)
        for i in range(5):
            w.add_message(
                cid, log_time=T0 + i, data=json.dumps({"n": i}).encode(), publish_time=T0 + i
            )
        w.finish()
    return path


# --------------------------------------------------------------------------- damage


def truncated_copy(src: Path, dst: Path, fraction: float) -> Path:
    """The first `fraction` of src's bytes."""
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def bitflipped_copy(src: Path, dst: Path, fraction: float, n_bytes: int = 8) -> Path:
    """src with n_bytes bytes XOR-ed with 0xFF starting at `fraction` of its length."""
    data = bytearray(src.read_bytes())
    at = int(len(data) * fraction)
    for k in range(at, min(at + n_bytes, len(data))):
        data[k] ^= 0xFF
    dst.write_bytes(bytes(data))
    return dst
