"""Videos stored turned (a phone's portrait video: landscape frames plus a display matrix
that turns them): the frames reach the stages upright, as a player shows them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import VIDEO as CLIP

from mocapcam.sources import VideoSource, display_rotation


def _encode(path: Path, frames: list[np.ndarray], rotation: int, fps: int = 30) -> None:
    """frames (upright, BGR) stored turned by -rotation, with a display matrix of
    `rotation` degrees (counterclockwise) that turns them back: what a phone writes."""
    av = pytest.importorskip("av")
    k = rotation // 90
    stored = [np.ascontiguousarray(np.rot90(f, -k)) for f in frames]
    h, w = stored[0].shape[:2]
    with av.open(str(path), "w") as out:
        st = out.add_stream("libx264", rate=fps)
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"crf": "12", "preset": "ultrafast"}
        st.set_display_rotation(rotation)
        for img in stored:
            for pkt in st.encode(av.VideoFrame.from_ndarray(img, format="bgr24")):
                out.mux(pkt)
        for pkt in st.encode(None):
            out.mux(pkt)


def _pattern(i: int) -> np.ndarray:
    """An asymmetric 96 x 64 test picture (a bright block at the top left that moves)."""
    img = np.full((64, 96, 3), 40, np.uint8)
    img[4:20, 6 + i : 30 + i] = (230, 200, 60)
    img[40:60, 70:90] = (20, 120, 250)
    return img


def test_display_rotation_rounds_to_quarter_turns():
    assert [display_rotation(d) for d in (0, 90, -90, 180, -180, 270, 89.6, None)] == [
        0, 90, 270, 180, 180, 270, 90, 0,
    ]  # fmt: skip
    assert display_rotation(float("nan")) == 0


@pytest.mark.parametrize("rotation", [90, 180, 270])
def test_turned_video_frames_are_upright(tmp_path, rotation):
    frames = [_pattern(i) for i in range(6)]
    path = tmp_path / f"turned{rotation}.mp4"
    _encode(path, frames, rotation)
    for decoder in ("pyav", "opencv"):
        src = VideoSource(path, decoder=decoder)
        assert src.rotation == rotation, decoder
        assert src.size == (96, 64), decoder  # (width, height) as displayed
        got = list(src)
        assert len(got) == len(frames)
        for f, want in zip(got, frames, strict=True):
            assert f.shape == (64, 96)
            err = np.abs(f.image.astype(int) - want).mean()
            assert err < 4.0, (decoder, err)  # upright (a turned one errs by ~60)
    # the processing-scale paths agree with the upright frame
    f = next(iter(VideoSource(path)))
    small = f.small((48, 32), "area")
    assert small is not None and small.shape == (32, 48, 3)
    ref = cv2.resize(f.image, (48, 32), interpolation=cv2.INTER_AREA)
    assert np.abs(small.astype(int) - ref).mean() < 2.0
    rows, luma, lut = f.guide((48, 32), "area")
    assert rows.shape[0] == 64 and rows.shape[1] >= 96 and luma.shape == (32, 48)
    grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
    assert np.abs(lut[rows[:, :96]].astype(int) - grey).mean() < 2.0
    samples = list(VideoSource(path).iter_sample_frames(3))
    assert [s.shape for s in samples] == [(64, 96)] * 3


def test_upright_video_has_no_rotation():
    src = VideoSource(CLIP, max_frames=1)
    assert src.rotation == 0 and src.size == (1280, 720)


@pytest.mark.skipif(not CLIP.is_file(), reason="../shared data missing")
def test_portrait_phone_video_is_tracked_like_the_upright_one(tmp_path):
    """The shared clip's first 120 frames at 640 x 360, once upright and once stored turned
    (+90 display rotation, as a phone writes a portrait video): the same silhouettes, and
    the person tracked on as many frames. Before display matrices were read, the turned
    file showed a lying person: tracked on 0 of the shared clip's 401 frames."""
    from mocapcam.api import track

    cap = cv2.VideoCapture(str(CLIP))
    frames = []
    while len(frames) < 120:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA))
    cap.release()
    upright, turned = tmp_path / "upright.mp4", tmp_path / "turned.mp4"
    _encode(upright, frames, 0)
    _encode(turned, frames, 90)
    a, b = track(upright), track(turned)
    ta, tb = a.tracked, b.tracked
    assert ta.sum() >= 60  # the person is tracked on most of these frames
    assert abs(int(ta.sum()) - int(tb.sum())) <= 6
    ba, bb = (np.asarray(t.arrays["bbox"], float) for t in (a, b))
    both = (ba[:, 2] > 0) & (bb[:, 2] > 0)
    assert both.sum() >= 60
    assert np.median(np.abs(ba[both] - bb[both])) <= 4.0  # px: the same boxes, upright


@pytest.mark.parametrize("rotation", [0, 90])
def test_recording_of_a_turned_video_logs_upright_frames(tmp_path, rotation):
    """A Rerun video asset would be played as stored (sideways): a turned video's frames
    are logged as images, an upright one keeps the asset and its frame references."""
    from test_rerun_sink import entity_rows

    from mocapcam.cli import main

    path, out = tmp_path / "clip.mp4", tmp_path / "clip.rrd"
    _encode(path, [_pattern(i) for i in range(4)], rotation)
    assert main(["run", "video", str(path), "--out", str(out), "--max-frames", "4", "-q"]) == 0
    rows, _, _ = entity_rows(out)
    assert rows["/world/camera/image"] == 4
    from rerun.chunk import RrdReader

    names: set[str] = set()
    for chunk in RrdReader(out).stream():
        if chunk.entity_path == "/world/camera/image":
            names.update(chunk.to_record_batch().schema.names)
    asset = any("AssetVideo" in n for n in names)
    images = any("EncodedImage" in n for n in names)
    assert (asset, images) == ((True, False) if rotation == 0 else (False, True)), names
