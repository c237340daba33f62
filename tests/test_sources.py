"""Video, camera and image-folder sources: frames, clocks, bad input
(MCAP: test_mcap_sources.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import VIDEO
from fixtures_mcap import make_images

from mocapcam.errors import InputError
from mocapcam.sources import CameraSource, ImageFolderSource, VideoSource, open_source


def _mjpeg_avi(path: Path, n: int = 20, corrupt: tuple[int, ...] = ()) -> Path:
    """An MJPEG AVI written by OpenCV; frames in `corrupt` have their JPEG bytes zeroed."""
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (160, 120))
    for im in make_images(n, 160, 120):
        w.write(im)
    w.release()
    data = bytearray(path.read_bytes())
    arr = np.frombuffer(bytes(data), np.uint8)
    soi = np.flatnonzero((arr[:-1] == 0xFF) & (arr[1:] == 0xD8))
    eoi = np.flatnonzero((arr[:-1] == 0xFF) & (arr[1:] == 0xD9))
    assert len(soi) == n
    for k in corrupt:
        a = int(soi[k])
        b = int(eoi[eoi > a][0]) + 2
        data[a:b] = bytes(b - a)
    path.write_bytes(bytes(data))
    return path


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_video_source_real_clip() -> None:
    src = VideoSource(VIDEO, max_frames=12)
    assert src.size == (1280, 720) and src.frame_count == 401 and src.fps == pytest.approx(30.0)
    frames = list(src)
    assert len(frames) == 12 and src.skipped == 0
    assert [f.index for f in frames] == list(range(12))
    assert frames[0].image.shape == (720, 1280, 3) and frames[0].image.dtype == np.uint8
    dt = np.diff([f.time_ns for f in frames])
    assert np.allclose(dt, 1e9 / 30, atol=2e6)  # presentation time, 30 fps
    assert len(list(src)) == 12  # iterating again re-opens


def test_video_source_mjpeg_and_corrupt_frames(tmp_path: Path) -> None:
    good = VideoSource(_mjpeg_avi(tmp_path / "ok.avi"))
    assert good.size == (160, 120) and len(list(good)) == 20 and good.skipped == 0
    bad = VideoSource(_mjpeg_avi(tmp_path / "bad.avi", corrupt=(5, 12)))
    frames = list(bad)
    assert bad.skipped == 2
    assert [f.index for f in frames] == [i for i in range(20) if i not in (5, 12)]
    assert all(np.diff([f.time_ns for f in frames]) > 0)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "missing.mp4", "video file not found"),
        (
            lambda d: (d / "text.mp4").write_text("not a video") and d / "text.mp4",
            "not a readable video",
        ),
        (
            lambda d: (d / "cut.mp4").write_bytes(VIDEO.read_bytes()[:200_000]) and d / "cut.mp4",
            "not a readable video",
        ),
    ],
    ids=["missing", "text", "truncated-mp4"],
)
def test_video_source_bad_input(tmp_path: Path, make, message: str) -> None:
    with pytest.raises(InputError, match=message) as e:
        VideoSource(make(tmp_path))
    assert "\n" not in str(e.value)


def test_image_folder_source(tmp_path: Path) -> None:
    ims = make_images(5, 40, 30)
    for i, im in enumerate(ims):
        cv2.imwrite(str(tmp_path / f"f{i:03d}.png"), im)
    (tmp_path / "notes.txt").write_text("ignored")
    (tmp_path / "f002b.png").write_bytes(b"broken png")  # sorts between f002 and f003
    src = ImageFolderSource(tmp_path, fps=10)
    frames = list(src)
    assert len(frames) == 5 and src.skipped == 1
    assert np.array_equal(frames[4].image, ims[4])
    assert frames[1].time_ns == 100_000_000


def test_image_folder_size_change_is_an_error(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), make_images(1, 40, 30)[0])
    cv2.imwrite(str(tmp_path / "b.png"), make_images(1, 50, 30)[0])
    with pytest.raises(InputError, match=r"frame 1 is 50x30, but the stream started at 40x30"):
        list(ImageFolderSource(tmp_path))


def test_image_folder_bad_input(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="image folder not found"):
        ImageFolderSource(tmp_path / "nope")
    with pytest.raises(InputError, match="no image files"):
        ImageFolderSource(tmp_path)


def test_camera_missing_device() -> None:
    with pytest.raises(InputError, match="camera 97 cannot be opened"):
        CameraSource(97)


def test_open_source_factory(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a.png"), make_images(1)[0])
    assert isinstance(open_source("images", tmp_path), ImageFolderSource)
    assert isinstance(open_source("video", _mjpeg_avi(tmp_path / "v.avi")), VideoSource)
    with pytest.raises(InputError, match="MCAP file not found"):
        open_source("mcap", tmp_path / "x.mcap")
    with pytest.raises(InputError, match="unknown source kind 'dvd'"):
        open_source("dvd", "x")
    with pytest.raises(InputError, match="index must be an integer"):
        open_source("camera", "front")


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_truncated_video_says_what_it_yielded(tmp_path: Path) -> None:
    """An mp4 cut after its index (moov first, as `-movflags +faststart` writes it): the
    container announces every frame, decoding stops early, and the source says so."""
    import subprocess

    import imageio_ffmpeg

    full = tmp_path / "faststart.mp4"
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-i", str(VIDEO)]
    subprocess.run([*cmd, "-c", "copy", "-movflags", "+faststart", str(full)], check=True)
    cut = tmp_path / "cut.mp4"
    data = full.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 5])
    src = VideoSource(cut)
    n = len(list(src))
    assert src.frame_count == 401 and 0 < n < 401 and src.yielded == n
    assert src.truncated and src.shortfall() == (
        f"video {cut}: {n} of the 401 frames its container announces could be read "
        "(the file is truncated or damaged)"
    )
    whole = VideoSource(full, max_frames=10)
    assert len(list(whole)) == 10 and not whole.truncated and whole.shortfall() is None


# ------------------------------------------------------------------ decode thread
def test_prefetched_keeps_order_and_raises_where_the_source_failed() -> None:
    from mocapcam.sources import Prefetched

    def frames():
        yield from range(7)
        raise InputError("damaged after 7 frames")

    got = []
    with Prefetched(frames(), depth=2) as pre, pytest.raises(InputError, match="after 7"):
        for x in pre:
            got.append(x)  # noqa: PERF402 - the frames before the error are kept
    assert got == list(range(7))


def test_prefetched_stops_its_thread_when_the_consumer_stops() -> None:
    import threading

    from mocapcam.sources import Prefetched

    read = []

    def endless():
        i = 0
        while True:
            read.append(i)
            yield i
            i += 1

    with Prefetched(endless(), depth=3) as pre:
        assert [next(pre) for _ in range(5)] == list(range(5))
    assert not any(t.name == "mocapcam-decode" and t.is_alive() for t in threading.enumerate())
    assert len(read) <= 5 + 3 + 1  # read ahead by at most `depth` (+ the one being put)


def test_run_with_and_without_the_decode_thread_gives_the_same_results() -> None:
    import dataclasses

    from mocapcam.commands import DEMO_VIDEO
    from mocapcam.config import load_config, replace
    from mocapcam.run import run_stream

    cfg = load_config(None)
    out = []
    for on in (True, False):
        c = dataclasses.replace(cfg, run=replace(cfg.run, "run", decode_thread=on))
        s = run_stream("video", DEMO_VIDEO, model=None, cfg=c, seed=0, max_frames=40,
                       keep_results=True)  # fmt: skip
        assert s.frames == 40
        out.append(s.results)
    for a, b in zip(*out, strict=True):
        assert a.frame.index == b.frame.index and np.array_equal(a.frame.image, b.frame.image)
        assert (a.track is None) == (b.track is None)
        if a.track is not None:
            assert a.track.tracked == b.track.tracked
            np.testing.assert_array_equal(a.track.pose, b.track.pose)


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_iter_sample_frames_is_sample_frames_one_at_a_time() -> None:
    src = VideoSource(VIDEO, max_frames=90)
    listed = src.sample_frames(7)
    lazy = src.iter_sample_frames(7)
    assert not isinstance(lazy, list)
    got = list(lazy)
    assert len(got) == len(listed) == 7
    assert all(np.array_equal(a.image, b) for a, b in zip(got, listed, strict=True))


# ------------------------------------------------------------------ PyAV decoder
@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_pyav_frames_equal_opencv_frames() -> None:
    """PyAV (the default) and OpenCV give the same frames: indices, presentation times and
    BGR bytes (the same swscale conversion, with the standard decode's deblocking of every
    frame), the image converted only when read."""
    av_src = VideoSource(VIDEO, max_frames=30, deblock="all")
    cv_src = VideoSource(VIDEO, max_frames=30, decoder="opencv")
    assert av_src.decoder == "pyav" and cv_src.decoder == "opencv"
    for k in ("fps", "frame_count", "size"):
        assert getattr(av_src, k) == getattr(cv_src, k)
    a, b = list(av_src), list(cv_src)
    assert len(a) == len(b) == 30 and av_src.yielded == 30 and not av_src.truncated
    assert [f.index for f in a] == [f.index for f in b]
    assert [f.time_ns for f in a] == [f.time_ns for f in b]
    assert a[3]._image is None and a[3].shape == (720, 1280) and a[3].size == (1280, 720)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.image, y.image)
    assert a[3].image is a[3].image  # converted once, kept


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_pyav_small_frame_and_luma_guide_match_the_bgr_path() -> None:
    """Frame.small (planes resized, the stream's conversion fitted from swscale on the
    small frame) is the resized BGR frame to rounding; Frame.guide gives the luma at both
    scales and a table to the grey of its BGR pixel."""
    frames = list(VideoSource(VIDEO, max_frames=5))
    for f in frames:
        for interp, flag in (("linear", cv2.INTER_LINEAR), ("area", cv2.INTER_AREA)):
            for size in ((320, 180), (321, 181)):
                ref = cv2.resize(f.image, size, interpolation=flag).astype(int)
                small = f.small(size, interp)
                assert small.shape == (size[1], size[0], 3) and small.dtype == np.uint8
                d = np.abs(small.astype(int) - ref)
                assert d.mean() < 0.7 and d.max() <= 6, (interp, size, d.mean(), d.max())
        rows, sg, lut = f.guide((320, 180), "linear")
        assert rows.flags.c_contiguous and rows.shape[0] == 720 and rows.shape[1] >= 1280
        assert lut.shape == (256,) and lut.dtype == np.uint8 and lut[16] == 0 and lut[235] == 255
        assert np.all(np.diff(lut.astype(int)) >= 0)
        assert np.array_equal(sg, cv2.resize(rows[:, :1280], (320, 180)))
        grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY).astype(int)
        g = np.abs(lut[rows[:, :1280]].astype(int) - grey)
        assert g.mean() < 1.5  # the clip's colours are muted: chroma adds little to grey


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_deblock_modes() -> None:
    """deblock="ref" (the default) skips the in-loop filter only on the frames nothing
    refers to: those differ from the standard decode by a little (nothing propagates),
    the others are equal; "none" drifts further (every frame's error is carried on)."""
    n = 60
    ref, full, none = (
        [f._picture._planes()[0].astype(int) for f in VideoSource(VIDEO, max_frames=n, deblock=d)]
        for d in ("ref", "all", "none")
    )
    diff_ref = np.array([np.abs(a - b).mean() for a, b in zip(ref, full, strict=True)])
    diff_none = np.array([np.abs(a - b).mean() for a, b in zip(none, full, strict=True)])
    assert len(diff_ref) == n
    assert (diff_ref == 0).sum() >= n // 3 and (diff_ref > 0).any()
    assert diff_ref.max() < 0.1 and diff_none.mean() > 5 * diff_ref.mean()
    with pytest.raises(InputError, match="unknown deblock mode 'some'"):
        VideoSource(VIDEO, deblock="some")


def test_frames_of_an_array_have_no_decoder_paths() -> None:
    from mocapcam.containers import Frame
    from mocapcam.errors import ShapeError

    f = Frame(0, 0, np.zeros((20, 30, 3), np.uint8))
    assert f.shape == (20, 30) and f.small((16, 10), "area") is None
    assert f.guide((16, 10), "area") is None
    with pytest.raises(ShapeError, match="an image or a picture"):
        Frame(0, 0)
    with pytest.raises(AttributeError, match="read-only"):
        f.index = 3  # type: ignore[misc]


def test_opencv_decoder_and_unknown_decoder(tmp_path: Path) -> None:
    avi = _mjpeg_avi(tmp_path / "ok.avi")
    src = VideoSource(avi, decoder="opencv")
    assert src.decoder == "opencv" and len(list(src)) == 20
    with pytest.raises(InputError, match="unknown video decoder 'vlc'"):
        VideoSource(avi, decoder="vlc")
    (tmp_path / "t.mp4").write_text("not a video")
    with pytest.raises(InputError, match="not a readable video"):
        VideoSource(tmp_path / "t.mp4", decoder="pyav")


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_priming_samples_skip_the_frames_nothing_needs() -> None:
    """PyAV's priming samples are the frames at the wanted positions, equal to a full
    decode's (and, deblocking every frame, to OpenCV's), although the frames nothing
    refers to and nobody wants are not decoded; the samples are not converted to BGR until
    asked."""
    cv_src = VideoSource(VIDEO, decoder="opencv")
    for deblock in ("ref", "all"):
        av_src = VideoSource(VIDEO, deblock=deblock)
        want = av_src._sample_indices(40, 20.0)
        got = list(av_src.iter_sample_frames(40))
        assert [f.index for f in got] == want and len(want) == 40
        assert all(f._image is None for f in got) and got[0].shape == (720, 1280)
        full = {f.index: f for f in VideoSource(VIDEO, max_frames=want[-1] + 1, deblock=deblock)}
        for a in got:
            assert np.array_equal(a.image, full[a.index].image)
    cv_got = list(cv_src.iter_sample_frames(40))
    assert [f.index for f in cv_got] == want
    for a, b in zip(got, cv_got, strict=True):
        assert np.array_equal(a.image, b.image)
    short = VideoSource(VIDEO, max_frames=30)
    assert [f.index for f in short.iter_sample_frames(7)] == short._sample_indices(7, 20.0)


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
@pytest.mark.parametrize(
    ("name", "args", "planar"),
    [
        ("yuv444p-odd", ["-c:v", "libx264", "-pix_fmt", "yuv444p", "-vf", "scale=853:479"], True),
        ("yuv422p", ["-c:v", "libx264", "-pix_fmt", "yuv422p"], True),
        ("full-range", ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-color_range", "pc"], True),
        (
            "bt601",
            ["-c:v", "libx264", "-pix_fmt", "yuv420p", "-vf", "scale=854:480"]
            + ["-colorspace", "smpte170m", "-color_primaries", "smpte170m"],
            True,
        ),
        ("mjpeg", ["-c:v", "mjpeg", "-q:v", "3"], True),
        ("10-bit", ["-c:v", "libx264", "-pix_fmt", "yuv420p10le"], False),
    ],
)
def test_plane_paths_follow_each_format_and_colour_space(
    tmp_path: Path, name: str, args: list[str], planar: bool
) -> None:
    """Frame.small and Frame.guide follow the stream's own conversion (fitted from it) for
    other 8-bit YUV layouts, ranges and colour spaces, odd sizes too; a format without a
    plane path (10-bit) falls back to the BGR frame."""
    import subprocess

    import imageio_ffmpeg

    out = tmp_path / f"{name}.{'avi' if name == 'mjpeg' else 'mp4'}"
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-i", str(VIDEO)]
    subprocess.run([*cmd, "-frames:v", "6", *args, str(out)], check=True)
    f = list(VideoSource(out))[4]
    H, W = f.shape
    size = (320, round(H * 320 / W))
    small, guide = f.small(size, "linear"), f.guide(size, "linear")
    assert (small is not None) == (guide is not None) == planar
    if not planar:
        return
    ref = cv2.resize(f.image, size, interpolation=cv2.INTER_LINEAR).astype(int)
    d = np.abs(small.astype(int) - ref)
    assert d.mean() < 0.6 and d.max() <= 6, (d.mean(), d.max())
    rows, _, lut = guide
    g = np.abs(lut[rows[:, :W]].astype(int) - cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY))
    assert g.mean() < 1.5 and g.max() <= 6, (g.mean(), g.max())
