"""Frame sources: video files, cameras, image folders and MCAP logs -> `Frame` iterators.

Every source is an iterable of `mocapcam.containers.Frame` (index, time_ns, BGR uint8 image
of shape (H, W, 3)) and streams: memory stays bounded whatever the input's length.

- `VideoSource(path)`: any file OpenCV's FFmpeg backend reads. Time from the decoder's
  presentation time (CAP_PROP_POS_MSEC), or index / fps when the container gives none.
- `CameraSource(index)`: a live camera; time is monotonic time since opening.
- `ImageFolderSource(folder)`: the folder's image files in sorted name order, at `fps`.
- `McapSource(path, topic=None)`: camera images from an MCAP file or a rosbag2 MCAP folder:
  foxglove.CompressedImage / foxglove.RawImage (protobuf or JSON encoding) and ROS 2
  sensor_msgs/msg/CompressedImage / sensor_msgs/msg/Image (CDR). The clock is each
  message's log time.

Robustness policy (all sources):
- a missing or unreadable input raises `InputError` (one line) when the source is made;
- a frame that cannot be decoded in the middle of a stream is skipped and counted in
  `skipped` (frame indices keep counting, so `Frame.index` is the position in the source);
- a frame whose size differs from the first frame's raises `InputError`;
- a truncated or corrupt MCAP file: every frame read before the damage is yielded first,
  then `InputError("corrupt MCAP file PATH: ... after N frames")` is raised, so a caller
  that streams results keeps what was processed and still exits with a clear error.
"""

from __future__ import annotations

import base64
import binascii
import json
import logging
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Self

import cv2
import numpy as np
from numpy.typing import NDArray

from .containers import Frame
from .errors import InputError, first_line

#: File name suffixes ImageFolderSource picks up (case-insensitive).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")

#: Consecutive undecodable frames after which a video is considered finished.
MAX_CONSECUTIVE_BAD = 25


class _SizeGuard:
    """Raises InputError when a stream's frame size changes (shape (H, W) of the first frame)."""

    def __init__(self, what: str) -> None:
        self.what = what
        self.size: tuple[int, int] | None = None

    def check(self, image: NDArray[np.uint8] | tuple[int, int], index: int) -> None:
        """image: the frame, or its (H, W)."""
        h, w = image[:2] if isinstance(image, tuple) else image.shape[:2]
        if self.size is None:
            self.size = (w, h)
        elif self.size != (w, h):
            raise InputError(
                f"{self.what}: frame {index} is {w}x{h}, but the stream started at "
                f"{self.size[0]}x{self.size[1]} (frames must not change size mid-stream)"
            )


# --------------------------------------------------------------------------- video / camera


#: What `VideoSource` decodes with: "auto" = PyAV when it opens the file, else OpenCV.
VIDEO_DECODERS = ("auto", "pyav", "opencv")

#: `VideoSource(deblock=...)`: on which frames the H.264 / HEVC decoder runs its in-loop
#: deblocking filter (FFmpeg's skip_loop_filter: "all" = every frame, the standard decode;
#: "ref" = only the frames others refer to; "none" = no frame).
DEBLOCK_MODES = {"all": "default", "ref": "noref", "none": "all"}

#: cv2 interpolation flags by `BackgroundConfig.resize_interpolation` name.
_CV2_INTERP = {"area": cv2.INTER_AREA, "linear": cv2.INTER_LINEAR, "nearest": cv2.INTER_NEAREST}


def _import_av() -> Any:
    """PyAV, with FFmpeg's log level of its own libraries set as OpenCV's FFmpeg backend
    reads it (OPENCV_FFMPEG_LOGLEVEL, which `mocapcam --verbose` sets; else quiet): a damaged
    frame is counted in `skipped`, not printed."""
    import av

    global _AV_LEVEL
    try:
        level = int(os.environ.get("OPENCV_FFMPEG_LOGLEVEL", "-8"))
    except ValueError:
        level = -8
    if level != _AV_LEVEL:
        av.logging.set_libav_level(level)
        # PyAV hands libav's lines to Python's logging only when its own level is set:
        # shown (as "FFmpeg <component>: ...") at AV_LOG_WARNING (24) and up, else dropped
        av.logging.set_level(av.logging.WARNING if level >= 24 else None)
        log = logging.getLogger("libav")
        if level >= 24 and not log.handlers:
            h = logging.StreamHandler()
            h.setFormatter(logging.Formatter("FFmpeg %(name)s: %(message)s"))
            log.addHandler(h)
            log.propagate = False
        _AV_LEVEL = level
    return av


_AV_LEVEL: int | None = None


def _plane_rows(pl: Any) -> NDArray[np.uint8]:
    """A PyAV plane's buffer as (height, line_size) uint8 rows (a view: its rows padded
    past the plane's width)."""
    return np.frombuffer(pl, np.uint8, count=pl.height * pl.line_size).reshape(
        pl.height, pl.line_size
    )


def _resize(plane: NDArray[np.uint8], size: tuple[int, int], interpolation: str):
    """A plane resized to size (w, h): cv2.resize, or for "linear" the background stage's
    `linear_resize` (the same bytes; an exact even reduction, e.g. the 720p luma and
    chroma to 320 x 180, ~3x faster than OpenCV's generic path)."""
    if interpolation == "linear":
        global _linear_resize
        if _linear_resize is None:  # (the background stage's module: numba, imported late)
            from .background import linear_resize

            _linear_resize = linear_resize
        return _linear_resize(plane, size)
    return cv2.resize(plane, size, interpolation=_CV2_INTERP[interpolation])


_linear_resize: Any = None


class _AvPicture:
    """One PyAV frame as a `containers.Picture`: BGR on demand (swscale, the same
    conversion as OpenCV's FFmpeg backend: equal bytes on the shared clip) and, for 8-bit
    planar YUV (what H.264 cameras and encoders write), the processing-scale frame from the
    planes: each plane resized by OpenCV to the target size (luma and chroma, so the
    chroma keeps the resolution it has in the resized BGR frame), then the stream's own
    YUV -> BGR conversion as one affine map (`_AvStream.matrix`, cv2.transform) on the
    small frame only: ~0.2 ms at 720p -> 320 wide against 0.5 ms for the full conversion +
    0.17 ms for the resize, and the resized BGR frame to rounding. The luma at both scales
    is the refinement's guide (`guide`)."""

    __slots__ = ("_frame", "_small_luma", "_stream", "shape")

    def __init__(self, frame: Any, stream: _AvStream) -> None:
        self._frame = frame
        self._stream = stream
        self.shape = (int(frame.height), int(frame.width))
        self._small_luma: tuple[tuple[int, int], str, NDArray[np.uint8]] | None = None

    def bgr(self) -> NDArray[np.uint8]:
        return self._frame.to_ndarray(format="bgr24")

    def _planes(self) -> list[NDArray[np.uint8]]:
        """The Y, U, V planes as (height, width) views of the frame's buffers."""
        return [_plane_rows(pl)[:, : pl.width] for pl in self._frame.planes]

    def _luma_at(self, Y: NDArray[np.uint8], size: tuple[int, int], interpolation: str):
        hit = self._small_luma
        if hit is not None and hit[0] == size and hit[1] == interpolation:
            return hit[2]
        y = _resize(Y, size, interpolation)
        self._small_luma = (size, interpolation, y)
        return y

    def small(self, size: tuple[int, int], interpolation: str) -> NDArray[np.uint8] | None:
        if not self._stream.planar:
            return None
        Y, U, V = self._planes()
        y = self._luma_at(Y, size, interpolation)
        u = _resize(U, size, interpolation)
        v = _resize(V, size, interpolation)
        return cv2.transform(cv2.merge((y, u, v)), self._stream.matrix(self._frame))

    def guide(
        self, size: tuple[int, int], interpolation: str
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]] | None:
        if not self._stream.planar:
            return None
        pl = self._frame.planes[0]
        rows = _plane_rows(pl)
        small = self._luma_at(rows[:, : pl.width], size, interpolation)
        return rows, small, self._stream.lut(self._frame)


#: cv2.rotate code that turns a stored picture upright, by its display rotation (degrees
#: counterclockwise, FFmpeg's / PyAV's `VideoFrame.rotation`: np.rot90(picture, k = r / 90)).
_ROTATE_CODES = {
    90: cv2.ROTATE_90_COUNTERCLOCKWISE,
    180: cv2.ROTATE_180,
    270: cv2.ROTATE_90_CLOCKWISE,
}


def display_rotation(degrees: float | None) -> int:
    """A display matrix's rotation (degrees counterclockwise, any sign) as 0, 90, 180 or
    270: the nearest quarter turn (phones and cameras write quarter turns only)."""
    if degrees is None or not np.isfinite(degrees):
        return 0
    return round(float(degrees) / 90.0) % 4 * 90


class _RotatedPicture:
    """A picture stored sideways or upside down (a phone's portrait video: the sensor's
    landscape frames plus a display matrix that tells players to turn them) as the
    viewer sees it, upright: the stages get the turned frame, at full size and at the
    processing scale. The stored picture's own paths do the work at its orientation
    (planes resized, the small frame converted), then only their results are turned:
    the small frame (a 320 x 180 copy) and, for the guide, the full-res luma plane (one
    uint8 copy, ~0.1 ms at 720p); the BGR frame on demand."""

    __slots__ = ("_code", "_inner", "_odd", "shape")

    def __init__(self, inner: _AvPicture, rotation: int) -> None:
        self._inner = inner
        self._code = _ROTATE_CODES[rotation]
        self._odd = rotation in (90, 270)
        h, w = inner.shape
        self.shape = (w, h) if self._odd else (h, w)

    def _stored(self, size: tuple[int, int]) -> tuple[int, int]:
        return (size[1], size[0]) if self._odd else size

    def bgr(self) -> NDArray[np.uint8]:
        return cv2.rotate(self._inner.bgr(), self._code)

    def small(self, size: tuple[int, int], interpolation: str) -> NDArray[np.uint8] | None:
        out = self._inner.small(self._stored(size), interpolation)
        return None if out is None else cv2.rotate(out, self._code)

    def guide(
        self, size: tuple[int, int], interpolation: str
    ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], NDArray[np.uint8]] | None:
        g = self._inner.guide(self._stored(size), interpolation)
        if g is None:
            return None
        rows, small, lut = g
        w = self._inner.shape[1]
        return cv2.rotate(rows[:, :w], self._code), cv2.rotate(small, self._code), lut


def _picture(frame: Any, shared: _AvStream, rotation: int) -> _AvPicture | _RotatedPicture:
    """The frame as a `containers.Picture`, turned upright when it is stored turned."""
    pic = _AvPicture(frame, shared)
    return _RotatedPicture(pic, rotation) if rotation else pic


#: 8-bit planar YUV formats whose planes `_AvPicture.small` resizes (others: `bgr()`).
_PLANAR_YUV = ("yuv420p", "yuvj420p", "yuv422p", "yuvj422p", "yuv444p", "yuvj444p")


class _AvStream:
    """What the pictures of one PyAV stream share: whether the plane paths apply (8-bit
    planar YUV) and the stream's conversion, measured once from swscale itself on a
    synthetic picture with the frame's format and colour tags (BT.601 / BT.709, limited
    or full range: whatever `bgr()` applies)."""

    def __init__(self) -> None:
        self.planar = False
        self._key: tuple[Any, ...] | None = None
        self._matrix: NDArray[np.float32] | None = None
        self._lut: NDArray[np.uint8] | None = None

    def check(self, frame: Any) -> None:
        key = (frame.format.name, int(frame.colorspace), int(frame.color_range))
        if key != self._key:
            self._key = key
            self.planar = key[0] in _PLANAR_YUV
            self._matrix = self._lut = None

    @staticmethod
    def _shapes(frame: Any) -> list[tuple[int, int]]:
        """(height, width) of each plane of a 64 x 64 picture of the frame's format."""
        g = _import_av().VideoFrame(64, 64, frame.format.name)
        return [(int(pl.height), int(pl.width)) for pl in g.planes]

    def _convert(self, frame: Any, planes: list[NDArray[np.uint8]]) -> NDArray[np.uint8]:
        """BGR of a synthetic picture of the frame's format and tags, 64 x 64, with the
        given plane contents."""
        g = _import_av().VideoFrame(64, 64, frame.format.name)
        for pl, src in zip(g.planes, planes, strict=True):
            _plane_rows(pl)[:, : pl.width] = src
        g.colorspace, g.color_range = frame.colorspace, frame.color_range
        return g.to_ndarray(format="bgr24")

    def matrix(self, frame: Any) -> NDArray[np.float32]:
        """(3, 4) float32: B, G, R = M @ (Y, U, V, 1), the least-squares fit of the stream's
        conversion over a seeded random synthetic picture (pixels that clip left out;
        residual <= 1.4 levels, the conversion's own rounding)."""
        if self._matrix is None:
            rng = np.random.default_rng(0)
            shapes = self._shapes(frame)
            planes = [rng.integers(16, 236, shp, dtype=np.uint8) for shp in shapes]
            bgr = self._convert(frame, planes).reshape(-1, 3).astype(np.float64)
            full = [cv2.resize(p, (64, 64), interpolation=cv2.INTER_NEAREST) for p in planes]
            A = np.stack([p.reshape(-1).astype(np.float64) for p in full] + [np.ones(64 * 64)], 1)
            ok = ((bgr > 0) & (bgr < 255)).all(axis=1)
            m = np.linalg.lstsq(A[ok], bgr[ok], rcond=None)[0].T
            self._matrix = np.ascontiguousarray(m, np.float32)
        return self._matrix

    def lut(self, frame: Any) -> NDArray[np.uint8]:
        """(256,) uint8: luma -> the grey (cv2.COLOR_BGR2GRAY) of the BGR pixel that luma
        with neutral chroma converts to (the refinement's guide at both scales)."""
        if self._lut is None:
            shapes = self._shapes(frame)
            y = np.arange(64 * 64, dtype=np.int64).reshape(64, 64) % 256
            planes = [y.astype(np.uint8)] + [np.full(shp, 128, np.uint8) for shp in shapes[1:]]
            grey = cv2.cvtColor(self._convert(frame, planes), cv2.COLOR_BGR2GRAY)
            self._lut = np.ascontiguousarray(grey.reshape(-1)[:256])
        return self._lut


class VideoSource:
    """Frames of a video file, decoded by PyAV (FFmpeg's libraries without OpenCV's
    per-frame BGR conversion: `Frame.image` is converted on first access, the background
    stage reads the processing-scale frame and the luma plane instead) or, when PyAV
    cannot open the file or `decoder="opencv"`, by OpenCV (cv2.VideoCapture, FFmpeg
    backend).

    Attributes: fps (float), frame_count (int, as the container states it; may be 0),
    size ((width, height)), decoder ("pyav" or "opencv"), skipped (frames that could not
    be decoded, counted while iterating), yielded (frames delivered by the last
    iteration), truncated (the last iteration ended by itself before the frame count the
    container announces: a cut or damaged file; `shortfall()` says it in words).
    `max_frames` stops after that many frames. Iterating twice re-opens the file.
    Time: the frame's presentation time from the stream's start, or index / fps when the
    container gives none.

    rotation: the display rotation the file stores (0, 90, 180 or 270 degrees
    counterclockwise: a phone's portrait video is coded as the sensor's landscape frames
    plus a display matrix that turns them). Frames and `size` are as a player shows them,
    upright (PyAV: `_RotatedPicture`; OpenCV turns them itself), so the person stands in
    the picture the stages get; a video asset in a Rerun recording would be shown as
    stored, so the Rerun sink logs such a video's frames as images instead.

    deblock (PyAV; `DEBLOCK_MODES`): on which frames the H.264 / HEVC decoder runs its
    in-loop deblocking filter. "ref" (default): only on the frames other frames are
    predicted from, so the error of skipping it never propagates (a non-reference frame
    differs from the standard decode by ~0.005 levels of luma on average, max 16; the
    other frames are equal); 720p decode 1.20 -> 1.09 ms CPU per frame, 480p 0.66 ->
    0.59; the condition suite's masks (`mocapcam eval-background`, held-out too) within
    0.005 IoU of the standard decode's, the shared clip tracked on as many frames (318
    of 401). "all": the standard decode, byte-equal to OpenCV's. "none": no frame
    (-0.31 ms at 720p, but the error propagates from frame to frame until the next
    keyframe: mean |dY| 0.7-2.2 levels, masks' min IoU down to 0.31 on the low-bitrate
    clip): not for the background stage.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        max_frames: int | None = None,
        decoder: str = "auto",
        deblock: str = "ref",
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"video file not found: {self.path}")
        if max_frames is not None and max_frames < 0:
            raise InputError(f"max_frames must be >= 0, got {max_frames}")
        if decoder not in VIDEO_DECODERS:
            raise InputError(
                f"unknown video decoder {decoder!r} (expected one of {', '.join(VIDEO_DECODERS)})"
            )
        if deblock not in DEBLOCK_MODES:
            raise InputError(
                f"unknown deblock mode {deblock!r} (expected one of {', '.join(DEBLOCK_MODES)})"
            )
        self.deblock = deblock
        self.max_frames = max_frames
        self.skipped = 0
        self.yielded = 0
        self.truncated = False
        probed = self._probe_av() if decoder in ("auto", "pyav") else None
        if probed is None and decoder == "pyav":
            raise InputError(f"not a readable video: {self.path}")
        if probed is not None:
            self.decoder = "pyav"
            self.fps, self.frame_count, self.size, self.rotation = probed
            return
        self.decoder = "opencv"
        cap = self._open()
        ok, first = cap.read()
        if not ok or first is None or first.ndim != 3:
            cap.release()
            raise InputError(f"not a readable video: {self.path}")
        self.fps = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        self.frame_count = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        self.size = (int(first.shape[1]), int(first.shape[0]))  # turned upright by OpenCV
        self.rotation = display_rotation(-cap.get(cv2.CAP_PROP_ORIENTATION_META))
        cap.release()

    def shortfall(self) -> str | None:
        """ "video X: 160 of the 401 frames its container announces (truncated or damaged)",
        or None when the last iteration read every announced frame (or was stopped early)."""
        if not self.truncated:
            return None
        return (
            f"video {self.path}: {self.yielded} of the {self.frame_count} frames its container "
            "announces could be read (the file is truncated or damaged)"
        )

    # -- PyAV
    def _open_av(self) -> tuple[Any, Any]:
        av = _import_av()
        container = av.open(str(self.path))
        try:
            stream = container.streams.video[0]
        except IndexError:
            container.close()
            raise
        if self.deblock != "all":
            stream.codec_context.options = {"skip_loop_filter": DEBLOCK_MODES[self.deblock]}
        return container, stream

    def _probe_av(self) -> tuple[float, int, tuple[int, int], int] | None:
        """(fps, frame count, size as displayed, display rotation) when PyAV opens the file
        and decodes a first frame, else None (OpenCV tries then). Frame count as OpenCV
        states it: the container's count, else duration x fps."""
        try:
            av = _import_av()
        except ImportError:
            return None
        try:
            container, stream = self._open_av()
        except (av.FFmpegError, IndexError, OSError):
            return None
        try:
            first = next(self._av_frames(container, stream, [0]), None)
            if first is None:
                return None
            rate = stream.guessed_rate or stream.average_rate
            fps = float(rate) if rate else 30.0
            count = int(stream.frames or 0)
            if count <= 0:
                dur = container.duration  # microseconds
                if stream.duration and stream.time_base:
                    count = round(float(stream.duration * stream.time_base) * fps)
                elif dur:
                    count = round(dur / 1e6 * fps)
            rotation = display_rotation(getattr(first, "rotation", 0))
            size = (int(first.width), int(first.height))
            return fps, max(count, 0), size[::-1] if rotation in (90, 270) else size, rotation
        except (av.FFmpegError, OSError):
            return None
        finally:
            container.close()

    @staticmethod
    def _av_frames(container: Any, stream: Any, bad: list[int]) -> Iterator[Any]:
        """The decoded frames of `stream`; a packet that does not decode adds 1 to bad[0]
        (reset to 0 by the next frame that does); damage in the container ends the stream."""
        av = _import_av()

        packets = container.demux(stream)
        while True:
            try:
                packet = next(packets)
            except StopIteration:
                return
            except (av.FFmpegError, OSError):
                break  # a damaged container: the frames the decoder still holds, then the end
            try:
                frames = packet.decode()
            except av.FFmpegError:
                bad[0] += 1
                if bad[0] >= MAX_CONSECUTIVE_BAD:
                    return
                continue
            yield from frames
        try:
            yield from stream.codec_context.decode(None)
        except av.FFmpegError:
            return

    def _iter_av(self) -> Iterator[Frame]:
        container, stream = self._open_av()
        shared = _AvStream()
        guard = _SizeGuard(f"video {self.path}")
        base = stream.start_time or 0
        tb = float(stream.time_base) if stream.time_base else 0.0
        index, last_ns, bad = 0, -1, [0]
        try:
            if self.max_frames == 0:
                return
            for f in self._av_frames(container, stream, bad):
                # failed packets before this frame were corrupt frames (trailing ones: the end)
                self.skipped += bad[0]
                index += bad[0]
                bad[0] = 0
                h, w = int(f.height), int(f.width)
                guard.check((h, w), index)
                shared.check(f)
                pts = f.pts
                t_ns = round((pts - base) * tb * 1e9) if pts is not None and tb else -1
                if t_ns <= last_ns:  # no usable presentation time: index / fps
                    t_ns = max(round(index / self.fps * 1e9), last_ns + 1)
                last_ns = t_ns
                self.yielded += 1
                yield Frame(index=index, time_ns=t_ns, picture=_picture(f, shared, self.rotation))
                index += 1
                if self.max_frames is not None and self.yielded >= self.max_frames:
                    return  # stopped at max_frames
            self.truncated = bool(self.frame_count) and self.yielded + self.skipped < (
                self.frame_count
            )
        finally:
            container.close()

    # -- OpenCV
    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not cap.isOpened():
            cap.release()
            raise InputError(f"not a readable video: {self.path}")
        return cap

    def __iter__(self) -> Iterator[Frame]:
        self.skipped = self.yielded = 0
        self.truncated = False
        if self.decoder == "pyav":
            return self._iter_av()
        return self._iter_cv2()

    def _iter_cv2(self) -> Iterator[Frame]:
        cap = self._open()
        guard = _SizeGuard(f"video {self.path}")
        index, bad, last_ns = 0, 0, -1
        try:
            while self.max_frames is None or self.yielded < self.max_frames:
                ok, image = cap.read()
                if not ok or image is None:
                    # A failed read before the end is a corrupt frame; it only counts as
                    # skipped once a later frame decodes (trailing failures are the end).
                    bad += 1
                    index += 1
                    if bad >= MAX_CONSECUTIVE_BAD or (
                        self.frame_count and index >= self.frame_count
                    ):
                        break
                    continue
                self.skipped += bad
                bad = 0
                guard.check(image, index)
                t_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t_ns = round(t_ms * 1e6) if t_ms > 0 or index == 0 else -1
                if t_ns <= last_ns:  # no usable presentation time: index / fps
                    t_ns = max(round(index / self.fps * 1e9), last_ns + 1)
                last_ns = t_ns
                self.yielded += 1
                yield Frame(index=index, time_ns=t_ns, image=image)
                index += 1
            else:
                return  # stopped at max_frames
            self.truncated = bool(self.frame_count) and self.yielded + self.skipped < (
                self.frame_count
            )
        finally:
            cap.release()

    def sample_frames(self, n: int, span_s: float = 20.0) -> list[NDArray[np.uint8]]:
        """Up to `n` BGR frames spread evenly over the first `span_s` seconds of the file
        (all of it when shorter; `max_frames` respected), for a background estimated before
        the run (`BackgroundSubtractor.prime`): the images of `iter_sample_frames`."""
        return [f.image for f in self.iter_sample_frames(n, span_s)]

    def _sample_indices(self, n: int, span_s: float) -> list[int]:
        span = round(span_s * self.fps)
        total = self.frame_count or span
        if self.max_frames is not None:
            total = min(total, self.max_frames)
        total = min(total, span)
        if n <= 0 or total <= 0:
            return []
        return sorted(set(np.linspace(0, total - 1, min(n, total)).round().astype(int).tolist()))

    def iter_sample_frames(self, n: int, span_s: float = 20.0) -> Iterator[Frame]:
        """`sample_frames` as a generator of `Frame`s: a consumer that reduces each frame as
        it comes (the background's priming takes it at its processing scale, from the YUV
        planes with PyAV) never holds n full-size frames (40 at 720p = 110 MB). Decodes the
        span once, sequentially (cheaper than seeking n times in H.264, which decodes from
        the previous keyframe each time). With PyAV the frames nothing refers to are not
        decoded unless wanted (FFmpeg's skip_frame "NONREF", set per packet: 274 of the
        shared clip's 401 frames are decoded, 0.56 -> 0.35 s CPU against OpenCV's grab of
        every frame): the same frames as a full decode."""
        want = self._sample_indices(n, span_s)
        if not want:
            return
        if self.decoder == "pyav":
            yield from self._av_samples(want)
            return
        wanted, last = set(want), want[-1]
        cap = self._open()
        try:
            for i in range(last + 1):
                if not cap.grab():  # grab: decoded, but not converted to BGR
                    break
                if i in wanted:
                    ok, image = cap.retrieve()
                    if ok and image is not None and image.shape[:2] == self.size[::-1]:
                        yield Frame(index=i, time_ns=round(i / self.fps * 1e9), image=image)
        finally:
            cap.release()

    def _av_samples(self, want: list[int]) -> Iterator[Frame]:
        """The frames at the indices `want` (sorted), decoding of the others only what the
        wanted ones need: each packet's position comes from its presentation time before
        it is decoded, and a packet that is not wanted is decoded with FFmpeg's skip_frame
        "NONREF" (a frame nothing refers to is not decoded at all; the reference frames
        are, fully, so every wanted frame is the one a full decode gives)."""
        av = _import_av()
        container, stream = self._open_av()
        ctx = stream.codec_context
        shared = _AvStream()
        base = stream.start_time or 0
        tb = float(stream.time_base) if stream.time_base else 0.0
        w, h = self.size
        size = (w, h) if self.rotation in (90, 270) else (h, w)  # (height, width) as stored
        wanted, last, found, count = set(want), want[-1], 0, 0

        def position(pts: int | None, fallback: int) -> int:
            return round((pts - base) * tb * self.fps) if pts is not None and tb else fallback

        try:
            for packet in container.demux(stream):
                if packet.size and packet.pts is not None and tb:
                    ctx.skip_frame = "DEFAULT" if position(packet.pts, 0) in wanted else "NONREF"
                else:  # no position known (or the flush at the end): decode it
                    ctx.skip_frame = "DEFAULT"
                try:
                    decoded = packet.decode()
                except av.FFmpegError:
                    continue  # a damaged frame: not a sample
                for f in decoded:
                    i = position(f.pts, count)
                    count += 1
                    if i in wanted and (int(f.height), int(f.width)) == size:
                        shared.check(f)
                        t_ns = round(i / self.fps * 1e9)
                        yield Frame(
                            index=i, time_ns=t_ns, picture=_picture(f, shared, self.rotation)
                        )
                        found += 1
                    if found == len(wanted) or i > last:
                        return
        except (av.FFmpegError, OSError):
            return  # a damaged container: the samples before the damage
        finally:
            container.close()


class CameraSource:
    """Frames of a live camera (cv2.VideoCapture(index)); time_ns is monotonic time since opening.

    Iterates until the camera stops delivering frames or `max_frames` is reached.
    """

    def __init__(self, index: int = 0, *, max_frames: int | None = None) -> None:
        self.index = int(index)
        self.max_frames = max_frames
        self.skipped = 0
        self._cap = cv2.VideoCapture(self.index)
        if not self._cap.isOpened():
            self._cap.release()
            raise InputError(f"camera {self.index} cannot be opened (no such device or it is busy)")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 30.0
        self.size = (
            int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        self.frame_count = 0

    def __iter__(self) -> Iterator[Frame]:
        guard = _SizeGuard(f"camera {self.index}")
        t0 = time.monotonic_ns()
        index, bad = 0, 0
        try:
            while self.max_frames is None or index - self.skipped < self.max_frames:
                ok, image = self._cap.read()
                if not ok or image is None:
                    bad += 1
                    if bad >= MAX_CONSECUTIVE_BAD:
                        break
                    self.skipped += 1
                    index += 1
                    continue
                bad = 0
                guard.check(image, index)
                yield Frame(index=index, time_ns=time.monotonic_ns() - t0, image=image)
                index += 1
        finally:
            self._cap.release()


class ImageFolderSource:
    """The image files of a folder (suffixes in IMAGE_SUFFIXES) in sorted name order.

    time_ns = index / fps. Unreadable image files are skipped and counted in `skipped`.
    """

    def __init__(
        self, folder: str | Path, *, fps: float = 30.0, max_frames: int | None = None
    ) -> None:
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise InputError(f"image folder not found: {self.folder}")
        if fps <= 0:
            raise InputError(f"fps must be > 0, got {fps}")
        self.files = sorted(
            p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()
        )
        if not self.files:
            raise InputError(
                f"no image files ({', '.join(IMAGE_SUFFIXES)}) in folder {self.folder}"
            )
        self.fps = float(fps)
        self.max_frames = max_frames
        self.frame_count = len(self.files)
        self.skipped = 0
        first = cv2.imread(str(self.files[0]), cv2.IMREAD_COLOR)
        self.size = (int(first.shape[1]), int(first.shape[0])) if first is not None else (0, 0)

    def __iter__(self) -> Iterator[Frame]:
        guard = _SizeGuard(f"image folder {self.folder}")
        self.skipped = 0
        n = 0
        for index, p in enumerate(self.files):
            if self.max_frames is not None and n >= self.max_frames:
                break
            image = cv2.imread(str(p), cv2.IMREAD_COLOR)
            if image is None:
                self.skipped += 1
                continue
            guard.check(image, index)
            yield Frame(index=index, time_ns=round(index / self.fps * 1e9), image=image)
            n += 1


# --------------------------------------------------------------------------- image decoding

#: Raw encodings -> (bytes per channel, channels, numpy dtype char).
_RAW_LAYOUTS: dict[str, tuple[int, int]] = {
    "rgb8": (1, 3),
    "bgr8": (1, 3),
    "rgba8": (1, 4),
    "bgra8": (1, 4),
    "mono8": (1, 1),
    "8uc1": (1, 1),
    "8uc3": (1, 3),
    "8uc4": (1, 4),
    "mono16": (2, 1),
    "16uc1": (2, 1),
    "32fc1": (4, 1),
    "uyvy": (1, 2),
    "yuv422": (1, 2),
    "yuyv": (1, 2),
    "yuv422_yuy2": (1, 2),
    "bayer_rggb8": (1, 1),
    "bayer_bggr8": (1, 1),
    "bayer_gbrg8": (1, 1),
    "bayer_grbg8": (1, 1),
}
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerRGGB2BGR,
    "bayer_bggr8": cv2.COLOR_BayerBGGR2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGBRG2BGR,
    "bayer_grbg8": cv2.COLOR_BayerGRBG2BGR,
}


class _BadFrame(Exception):
    """One message's image could not be decoded (skipped and counted)."""


def decode_raw_image(
    data: bytes,
    width: int,
    height: int,
    encoding: str,
    step: int,
    *,
    big_endian: bool = False,
    topic: str = "?",
) -> NDArray[np.uint8]:
    """Raw pixel buffer -> BGR uint8 (height, width, 3).

    16-bit images keep their high byte (as cv_bridge), float images are scaled by their
    maximum. An unknown encoding raises InputError; a buffer too short for height x step
    raises _BadFrame.
    """
    enc = encoding.lower()
    if enc not in _RAW_LAYOUTS:
        raise InputError(
            f"unknown image encoding {encoding!r} on topic {topic} (expected one of "
            f"{', '.join(_RAW_LAYOUTS)})"
        )
    bpc, ch = _RAW_LAYOUTS[enc]
    row = width * bpc * ch
    step = step or row
    if width <= 0 or height <= 0 or step < row or len(data) < step * (height - 1) + row:
        raise _BadFrame(
            f"{width}x{height} {encoding} image with step {step} needs more than {len(data)} bytes"
        )
    buf = np.frombuffer(data, np.uint8, count=min(len(data), step * height))
    if len(buf) < step * height:  # last row may be unpadded
        buf = np.concatenate([buf, np.zeros(step * height - len(buf), np.uint8)])
    px = buf.reshape(height, step)[:, :row]
    if bpc == 1:
        img = np.ascontiguousarray(px).reshape(height, width, ch)
    else:
        dt = np.dtype(np.float32 if enc == "32fc1" else np.uint16).newbyteorder(
            ">" if big_endian else "<"
        )
        vals = np.ascontiguousarray(px).view(dt).reshape(height, width)
        if enc == "32fc1":  # e.g. depth in metres: scale by the maximum for display
            v = np.nan_to_num(vals.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            top = float(v.max()) if v.size else 0.0
            img = (v * (255.0 / top) if top > 0 else v).clip(0, 255).astype(np.uint8)[..., None]
        else:  # 16-bit: the high byte, as cv_bridge's mono16 -> mono8
            img = (vals >> 8).astype(np.uint8)[..., None]
    if enc in ("rgb8",):
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if enc in ("rgba8",):
        return cv2.cvtColor(img, cv2.COLOR_RGBA2BGR)
    if enc in ("bgra8", "8uc4"):
        return cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if enc in ("uyvy", "yuv422"):
        return cv2.cvtColor(img, cv2.COLOR_YUV2BGR_UYVY)
    if enc in ("yuyv", "yuv422_yuy2"):
        return cv2.cvtColor(img, cv2.COLOR_YUV2BGR_YUY2)
    if enc in _BAYER:
        return cv2.cvtColor(img[..., 0], _BAYER[enc])
    if ch == 1:
        return cv2.cvtColor(img[..., 0], cv2.COLOR_GRAY2BGR)
    return img  # bgr8, 8uc3


def decode_compressed_image(data: bytes) -> NDArray[np.uint8]:
    """JPEG / PNG / WebP bytes -> BGR uint8 (H, W, 3); undecodable bytes raise _BadFrame."""
    buf = np.frombuffer(data, np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise _BadFrame("compressed image data cannot be decoded")
    return img


# --------------------------------------------------------------------------- MCAP

#: Schema names of camera images -> kind ("compressed" or "raw").
IMAGE_SCHEMAS = {
    "foxglove.CompressedImage": "compressed",
    "foxglove.RawImage": "raw",
    "sensor_msgs/msg/CompressedImage": "compressed",
    "sensor_msgs/msg/Image": "raw",
}


@dataclass(frozen=True)
class ImageTopic:
    """One image topic of an MCAP log: topic, schema name, message encoding, kind."""

    topic: str
    schema: str
    encoding: str
    kind: str


def _field(msg: Any, name: str, default: Any = None) -> Any:
    if isinstance(msg, dict):
        return msg.get(name, default)
    return getattr(msg, name, default)


def _natural_key(p: Path) -> list[int | str]:
    """Sort key that puts bag_2 before bag_10 (numbers compared as numbers)."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]


def rosbag2_files(folder: Path) -> list[Path]:
    """The MCAP files a rosbag2 folder's metadata.yaml lists, in its order ([] if none).

    rosbag2 writes `rosbag2_bagfile_information.relative_file_paths` (block or flow style);
    files listed but missing are skipped. A metadata.yaml that is not YAML raises InputError.
    """
    import yaml

    meta = folder / "metadata.yaml"
    if not meta.is_file():
        return []
    try:
        doc = yaml.safe_load(meta.read_text(errors="replace"))
    except yaml.YAMLError as e:
        raise InputError(f"rosbag2 metadata {meta} is not valid YAML: {first_line(e)}") from None
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    paths = info.get("relative_file_paths") if isinstance(info, dict) else None
    if not isinstance(paths, list):
        return []
    files = [folder / str(p) for p in paths if isinstance(p, str)]
    return [f for f in files if f.suffix == ".mcap" and f.is_file()]


def _mcap_files(path: Path) -> list[Path]:
    """An .mcap file, or a rosbag2 folder (metadata.yaml + *.mcap) -> its MCAP files in order."""
    if path.is_file():
        return [path]
    if path.is_dir():
        files = rosbag2_files(path) or sorted(path.glob("*.mcap"), key=_natural_key)
        if not files:
            raise InputError(f"no .mcap files in folder {path} (expected a rosbag2 MCAP folder)")
        return files
    raise InputError(f"MCAP file not found: {path}")


class McapSource:
    """Camera frames from an MCAP file or a rosbag2 MCAP folder.

    topic: the image topic; None picks the only image topic (InputError when there are none
    or several, listing them). Reads indexed files chunk by chunk in log-time order, and
    files without a summary or chunk index by a linear scan in file order; either way the
    file is streamed, never loaded whole. Attributes: topic, topics (all ImageTopic found),
    skipped (undecodable images), frame_count (messages on the topic when the summary says,
    else 0), fps (estimated from the summary's time span, else 30), size ((w, h) once known).
    """

    def __init__(
        self, path: str | Path, topic: str | None = None, *, max_frames: int | None = None
    ) -> None:
        self.path = Path(path)
        self.files = _mcap_files(self.path)
        self.max_frames = max_frames
        self.skipped = 0
        self.size: tuple[int, int] | None = None
        counts: dict[str, int] = {}
        span: list[int] = []
        topics: dict[str, ImageTopic] = {}
        for f in self.files:
            found, c, s = self._scan_channels(f)
            for t in found:
                topics.setdefault(t.topic, t)
            for k, v in c.items():
                counts[k] = counts.get(k, 0) + v
            span += s
        self.topics = sorted(topics.values(), key=lambda t: t.topic)
        if not self.topics:
            raise InputError(
                f"no image topic in {self.path} (expected messages of schema "
                f"{', '.join(IMAGE_SCHEMAS)})"
            )
        if topic is None:
            if len(self.topics) > 1:
                names = ", ".join(t.topic for t in self.topics)
                raise InputError(
                    f"several image topics in {self.path}: {names}; choose one with --topic"
                )
            topic = self.topics[0].topic
        if topic not in topics:
            names = ", ".join(t.topic for t in self.topics)
            raise InputError(f"no image topic {topic!r} in {self.path} (image topics: {names})")
        self.topic = topic
        self.image_topic = topics[topic]
        self.frame_count = counts.get(topic, 0)
        self.fps = 30.0
        if self.frame_count > 1 and len(span) >= 2 and max(span) > min(span):
            self.fps = (self.frame_count - 1) / ((max(span) - min(span)) * 1e-9)

    # -- discovery
    def _scan_channels(self, f: Path) -> tuple[list[ImageTopic], dict[str, int], list[int]]:
        """Image topics of one file: from its summary when readable, else a linear scan."""
        from mcap.reader import SeekingReader
        from mcap.stream_reader import StreamReader

        try:
            with f.open("rb") as fh:
                reader = SeekingReader(fh)
                summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - any damage means: no usable summary
            summary = None
        if summary is not None and summary.channels:
            chans = [(c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()]
            counts: dict[str, int] = {}
            span: list[int] = []
            if summary.statistics is not None:
                for cid, n in summary.statistics.channel_message_counts.items():
                    c = summary.channels.get(cid)
                    if c is not None:
                        counts[c.topic] = counts.get(c.topic, 0) + n
                span = [summary.statistics.message_start_time, summary.statistics.message_end_time]
            return self._image_topics(chans), counts, span
        schemas: dict[int, Any] = {}
        chans = []
        try:
            with f.open("rb") as fh:
                for rec in StreamReader(fh, record_size_limit=1 << 31).records:
                    name = type(rec).__name__
                    if name == "Schema":
                        schemas[rec.id] = rec
                    elif name == "Channel":
                        chans.append((rec, schemas.get(rec.schema_id)))
        except Exception as e:  # noqa: BLE001
            if not chans:
                raise InputError(f"corrupt MCAP file {f}: {_describe(e)}") from None
        return self._image_topics(chans), {}, []

    @staticmethod
    def _image_topics(chans: list[tuple[Any, Any]]) -> list[ImageTopic]:
        out = []
        for c, s in chans:
            if s is not None and s.name in IMAGE_SCHEMAS:
                out.append(ImageTopic(c.topic, s.name, c.message_encoding, IMAGE_SCHEMAS[s.name]))
        return out

    # -- reading
    def _iter_file(self, f: Path) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) on self.topic, streamed from the open file."""
        from mcap.reader import NonSeekingReader, SeekingReader

        with f.open("rb") as fh:
            try:
                reader = SeekingReader(fh, validate_crcs=True)
                summary = reader.get_summary()
            except Exception:  # noqa: BLE001
                summary = None
            if summary is not None and summary.chunk_indexes:
                yield from reader.iter_messages(topics=[self.topic], log_time_order=True)
            else:
                fh.seek(0)
                yield from NonSeekingReader(fh, validate_crcs=True).iter_messages(
                    topics=[self.topic], log_time_order=False
                )

    def _decoder(self, schema: Any, channel: Any, factories: list[Any]) -> Any:
        enc = channel.message_encoding
        if enc == "json":
            return lambda data: json.loads(data)
        for fac in factories:
            dec = fac.decoder_for(enc, schema)
            if dec is not None:
                return dec
        raise InputError(
            f"cannot decode topic {self.topic}: message encoding {enc!r} with schema "
            f"{getattr(schema, 'name', None)!r} (expected protobuf, cdr or json)"
        )

    def _image(self, msg: Any) -> NDArray[np.uint8]:
        kind = self.image_topic.kind
        data = _field(msg, "data", b"")
        if isinstance(data, str):  # JSON encoding: base64
            try:
                data = base64.b64decode(data, validate=False)
            except (binascii.Error, ValueError) as e:
                raise _BadFrame(f"bad base64 image data ({e})") from None
        elif isinstance(data, (list, np.ndarray)):
            data = np.asarray(data, np.uint8).tobytes()
        else:
            data = bytes(data)
        if kind == "compressed":
            return decode_compressed_image(data)
        return decode_raw_image(
            data,
            int(_field(msg, "width", 0)),
            int(_field(msg, "height", 0)),
            str(_field(msg, "encoding", "")),
            int(_field(msg, "step", 0)),
            big_endian=bool(_field(msg, "is_bigendian", False)),
            topic=self.topic,
        )

    def __iter__(self) -> Iterator[Frame]:
        from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
        from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

        guard = _SizeGuard(f"topic {self.topic} of {self.path}")
        self.skipped = 0
        index = n = 0
        for f in self.files:
            factories = [ProtobufDecoders(), Ros2Decoders()]
            decoders: dict[int, Any] = {}
            it = self._iter_file(f)
            while True:
                if self.max_frames is not None and n >= self.max_frames:
                    it.close()
                    return
                try:
                    item = next(it)
                except StopIteration:
                    break
                except InputError:
                    raise
                except Exception as e:  # noqa: BLE001 - damage of any kind in the file
                    raise InputError(
                        f"corrupt MCAP file {f}: {_describe(e)} after {n} frames"
                    ) from None
                schema, channel, message = item
                dec = decoders.get(channel.id)
                if dec is None:
                    try:
                        dec = decoders[channel.id] = self._decoder(schema, channel, factories)
                    except InputError:
                        raise
                    except Exception as e:  # noqa: BLE001 - a damaged schema record
                        raise InputError(
                            f"corrupt MCAP file {f}: {_describe(e)} in schema of {self.topic}"
                        ) from None
                try:
                    image = self._image(dec(message.data))
                except InputError:
                    raise
                except (_BadFrame, Exception):  # noqa: BLE001 - one bad message: skip, count
                    self.skipped += 1
                    index += 1
                    continue
                guard.check(image, index)
                if self.size is None:
                    self.size = (int(image.shape[1]), int(image.shape[0]))
                yield Frame(index=index, time_ns=int(message.log_time), image=image)
                index += 1
                n += 1


def _describe(e: BaseException) -> str:
    if type(e).__name__ in ("EndOfFile", "EOFError"):
        return "the file ends early (truncated)"
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


# --------------------------------------------------------------------------- factory

SOURCE_KINDS = ("video", "camera", "images", "mcap")


def open_source(
    kind: str,
    path_or_index: str | Path | int | None,
    topic: str | None = None,
    *,
    max_frames: int | None = None,
    fps: float | None = None,
) -> VideoSource | CameraSource | ImageFolderSource | McapSource:
    """Make a source: kind "video" (path), "camera" (index, default 0), "images" (folder),
    "mcap" (path).

    fps: the frame rate of an image folder (default 30) or, for the other kinds, instead of
    the one the container states (MCAP without log times, a video with a wrong header)."""
    src = _open_source(kind, path_or_index, topic, max_frames=max_frames, fps=fps)
    if fps is not None:
        src.fps = float(fps)
    return src


def _open_source(
    kind: str,
    path_or_index: str | Path | int | None,
    topic: str | None,
    *,
    max_frames: int | None,
    fps: float | None,
) -> VideoSource | CameraSource | ImageFolderSource | McapSource:
    if kind == "video":
        if path_or_index is None:
            raise InputError("video: a file path is required")
        return VideoSource(path_or_index, max_frames=max_frames)  # type: ignore[arg-type]
    if kind == "camera":
        try:
            idx = int(path_or_index) if path_or_index is not None else 0  # type: ignore[arg-type]
        except ValueError:
            raise InputError(f"camera: index must be an integer, got {path_or_index!r}") from None
        return CameraSource(idx, max_frames=max_frames)
    if kind in ("images", "folder"):
        if path_or_index is None:
            raise InputError("images: a folder path is required")
        return ImageFolderSource(path_or_index, fps=fps or 30.0, max_frames=max_frames)  # type: ignore[arg-type]
    if kind == "mcap":
        if path_or_index is None:
            raise InputError("mcap: a file or rosbag2 folder path is required")
        return McapSource(path_or_index, topic, max_frames=max_frames)  # type: ignore[arg-type]
    raise InputError(f"unknown source kind {kind!r} (expected one of {', '.join(SOURCE_KINDS)})")


# ------------------------------------------------------------------------ decode thread
class _Raised:
    """An exception of the decode thread, re-raised where the consumer reached it."""

    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


_END = object()


class Prefetched:
    """Frames of `frames` read ahead by a thread beside the processing (`depth` at most),
    started when it is made: decoding (PyAV and OpenCV release the GIL) overlaps with the
    pipeline (and with the background priming) on a second core, so the wall time per
    frame tends to max(decode, processing) instead of their sum. The reader refills in
    bursts: once the buffer is full it waits until the consumer has taken it down to
    half, so the two threads hand over the GIL about twice per `depth / 2` frames instead
    of twice per frame (on one core each hand-over is a thread switch; a queue.Queue per
    frame cost ~0.2 s CPU per 400 frames). A frame is handed over as soon as it is
    decoded (no latency for live sources). An error of the source is raised in the
    consumer after the frames before it. `close()` (or leaving its `with` block) stops
    the thread."""

    def __init__(self, frames: Any, depth: int = 8) -> None:
        import collections
        import threading

        self._depth = max(int(depth), 1)
        self._low = self._depth // 2
        self._buf: collections.deque = collections.deque()
        self._cond = threading.Condition(threading.Lock())
        self._stop = False
        self._done = False
        self._reader_waits = self._consumer_waits = False
        self._thread = threading.Thread(
            target=self._read, args=(frames,), name="mocapcam-decode", daemon=True
        )
        self._thread.start()

    def _put(self, item: object) -> bool:
        with self._cond:
            if self._stop:
                return False
            self._buf.append(item)
            if self._consumer_waits:
                self._cond.notify()
            if len(self._buf) >= self._depth:
                self._reader_waits = True
                while not self._stop and len(self._buf) > self._low:
                    self._cond.wait()
                self._reader_waits = False
            return not self._stop

    def _read(self, frames: Any) -> None:
        try:
            for f in frames:
                if not self._put(f):
                    return
            self._put(_END)
        except BaseException as e:  # noqa: BLE001 - handed to the consumer
            self._put(_Raised(e))

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        if self._done:
            raise StopIteration
        with self._cond:
            while not self._buf:
                self._consumer_waits = True
                self._cond.wait()
                self._consumer_waits = False
            item = self._buf.popleft()
            if self._reader_waits and len(self._buf) <= self._low:
                self._cond.notify()
        if item is _END:
            self._done = True
            raise StopIteration
        if isinstance(item, _Raised):
            self._done = True
            raise item.exc
        return item

    def close(self) -> None:
        self._done = True
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
