"""RerunSink: write recordings from hand-built FrameResults, verify with `rerun rrd verify`,
read back."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import BANDAI_JOINTS, ROOT, VIDEO

from mocapcam.containers import (
    Frame,
    FrameResult,
    PoseDensity,
    PoseEstimate,
    Silhouette,
    TrackState,
)
from mocapcam.errors import InputError
from mocapcam.sinks import Sink, joint_sides
from mocapcam.sinks.rerun_sink import RerunSink, open_recording

JOINTS = list(BANDAI_JOINTS)
PARENTS = np.array([-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 1, 14, 15, 16, 1, 18, 19, 20])
RERUN = Path(sys.executable).with_name("rerun")


def _rerun_cmd() -> list[str]:
    return [str(RERUN)] if RERUN.exists() else [sys.executable, "-m", "rerun"]


def stick_figure(t: float) -> np.ndarray:
    """(22, 3) joints in mm, camera frame (y down), walking-ish arms and legs at phase t."""
    s = np.sin(t)
    j = np.zeros((22, 3))
    j[1] = (0, 0, 0)
    j[2], j[3], j[4], j[5] = (0, -150, 0), (0, -300, 0), (0, -450, 0), (0, -580, 0)
    for side, x in ((0, 180.0), (1, -180.0)):  # left at +x (the subject faces the camera)
        sh, sg = 6 + 4 * side, 1 if side == 0 else -1
        j[sh] = (x * 0.6, -420, 0)
        j[sh + 1] = (x, -400, 0)
        j[sh + 2] = (x * 1.1, -150, 150 * s * sg)
        j[sh + 3] = (x * 1.15, 50, 250 * s * sg)
        lg = 14 + 4 * side
        j[lg] = (x * 0.5, 50, 0)
        j[lg + 1] = (x * 0.5, 480, -200 * s * sg)
        j[lg + 2] = (x * 0.5, 900, -100 * s * sg)
        j[lg + 3] = (x * 0.5, 920, 100)
    return j


def synthetic_results(
    frames: list[Frame], *, seed: int = 0, truth: bool = True
) -> list[FrameResult]:
    """FrameResults built by hand: an ellipse silhouette, 1-3 modes, tracker on after frame 2."""
    rng = np.random.default_rng(seed)
    out = []
    for f in frames:
        h, w = f.image.shape[:2]
        scale = 0.25
        mask = np.zeros((int(h * scale), int(w * scale)), np.uint8)
        cx, cy = int(mask.shape[1] * (0.3 + 0.01 * (f.index % 40))), mask.shape[0] // 2
        cv2.ellipse(mask, (cx, cy), (mask.shape[1] // 16, mask.shape[0] // 3), 0, 0, 360, 255, -1)
        cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        contour = (
            (cs[0][:, 0, :].astype(np.float32) / scale) if cs else np.zeros((0, 2), np.float32)
        )
        x, y, bw, bh = cv2.boundingRect(mask)
        sil = Silhouette(
            mask=mask,
            scale=scale,
            contour=contour,
            bbox=(int(x / scale), int(y / scale), int(bw / scale), int(bh / scale)),
            present=True,
        )
        k = 1 + f.index % 3
        wts = np.sort(rng.dirichlet(np.ones(k)))[::-1]
        dens = PoseDensity(weights=wts, means=rng.normal(size=(k, 12)), variances=np.ones((k, 12)))
        est = PoseEstimate(
            density=dens, presence=float(0.5 + 0.5 * np.sin(f.index / 5)), phi=np.zeros(23)
        )
        tracked = f.index >= 2
        track = TrackState(
            tracked=tracked,
            reinitialised=f.index == 2,
            pose=np.zeros(12),
            modes=np.zeros((1, 12)),
            mode_weights=np.ones(1),
            log_likelihood=-1.0,
        )
        hyp = np.stack([stick_figure(f.index / 4 + i) for i in range(k)])
        out.append(
            FrameResult(
                frame=f,
                silhouette=sil,
                estimate=est,
                track=track,
                hypotheses_joints=hyp,
                probabilities=wts,
                track_joints=stick_figure(f.index / 4) if tracked else None,
                truth_error_deg=float(5 + f.index % 7) if truth else None,
            )
        )
    return out


def synthetic_frames(n: int, w: int = 160, h: int = 120, t0: int = 0) -> list[Frame]:
    rng = np.random.default_rng(1)
    return [
        Frame(
            index=i,
            time_ns=t0 + i * 33_333_333,
            image=rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
        )
        for i in range(n)
    ]


def rrd_verify(path: Path, check_footers: bool = True) -> subprocess.CompletedProcess:
    cmd = [
        *_rerun_cmd(),
        "rrd",
        "verify",
        f"--check-footers={str(check_footers).lower()}",
        str(path),
    ]
    return subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=120)


def entity_rows(path: Path) -> tuple[Counter, dict[str, set[str]]]:
    """Temporal rows per entity path and the timelines each entity uses, read back with
    rerun.chunk."""
    from rerun.chunk import RrdReader

    rows: Counter = Counter()
    timelines: dict[str, set[str]] = {}
    static: Counter = Counter()
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static[chunk.entity_path] += chunk.num_rows
        else:
            rows[chunk.entity_path] += chunk.num_rows
            timelines.setdefault(chunk.entity_path, set()).update(chunk.timeline_names)
    rows["__static__"] = sum(static.values())
    return rows, timelines, static


def instance_counts(path: Path, entity: str, component: str = "positions") -> list[int]:
    """Per temporal row of `entity` (in frame order), how many instances `component` holds."""
    from rerun.chunk import RrdReader

    rows = []
    for chunk in RrdReader(path).stream():
        if chunk.is_static or chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        names = [n for n in rb.schema.names if n.endswith(":" + component)]
        if not names:
            continue
        frames = rb.column("frame").to_pylist()
        col = rb.column(names[0])
        rows += [(f, len(x) if x.is_valid else 0) for f, x in zip(frames, col)]
    return [n for _, n in sorted(rows)]


def with_lagged(results: list[FrameResult], lag: int, joints_of) -> list[FrameResult]:
    """`results` with frame t carrying a fixed-lag pose of frame t - lag (joints_of(t - lag))
    wherever the tracker was on there (synthetic_results: from frame 2)."""
    import dataclasses

    from mocapcam.containers import LaggedPose

    out = []
    for r in results:
        f = r.frame.index - lag
        lp = None
        if f >= 2:
            t = results[f].frame.time_ns
            lp = LaggedPose(f, t, np.zeros(12), joints_of(f))
        out.append(dataclasses.replace(r, lagged=lp))
    return out


def _write(path: Path, results: list[FrameResult], **kw) -> RerunSink:
    rec = open_recording("mocapcam_test", out_path=path)
    h, w = results[0].frame.image.shape[:2]
    with RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(w, h), **kw) as sink:
        for r in results:
            sink.log(r)
    return sink


def test_joint_sides() -> None:
    sides = joint_sides(
        JOINTS + ["rfemur", "lhand", "RightArm", "LeftFoot", "root", "lowerback", "rtibia"]
    )
    assert list(sides[:6]) == [0] * 6
    assert sides[JOINTS.index("Hand_R")] == 1 and sides[JOINTS.index("Hand_L")] == 2
    assert list(sides[22:]) == [1, 2, 1, 2, 0, 0, 1]


def test_recording_jpeg_images(tmp_path: Path) -> None:
    n = 40
    results = synthetic_results(synthetic_frames(n))
    out = tmp_path / "rec.rrd"
    sink = _write(out, results, truth=True, flush_every=7)
    assert isinstance(sink, Sink) and not sink.uses_video_asset
    v = rrd_verify(out)
    assert v.returncode == 0, v.stderr
    rows, timelines, static = entity_rows(out)
    assert rows["/world/camera/image"] == n and rows["/world/camera/contour"] == n
    # masks are logged when they change (+ one row for the scale transform)
    distinct = 1 + sum(
        not np.array_equal(a.silhouette.mask, b.silhouette.mask)
        for a, b in itertools.pairwise(results)
    )
    assert rows["/world/camera/mask"] == distinct + 1 and distinct < n
    m = len(sink.layout.sel)  # points per skeleton
    assert instance_counts(out, "/world/track") == [0, 0] + [m] * (n - 2)  # on from frame 2
    ks = [1 + i % 3 for i in range(n)]
    assert instance_counts(out, "/world/hypotheses") == [k * m for k in ks]  # one entity
    assert instance_counts(out, "/world/hypotheses/labels", "labels") == ks
    assert (
        rows["/series/presence"] == n
        and rows["/series/tracked"] == n
        and rows["/series/error_deg"] == n
    )
    assert rows["/series/probability/0"] == n and rows["/series/probability/2"] == sum(
        k >= 3 for k in ks
    )
    assert {"frame", "time"} <= timelines["/world/camera/image"]
    assert static["/world"] >= 1 and static["/world/camera"] >= 1  # coordinates, pinhole
    # batched: one chunk per entity per flush_every frames, not one per frame
    from rerun.chunk import RrdReader

    chunks = [c for c in RrdReader(out).stream() if c.entity_path == "/series/tracked"]
    assert len([c for c in chunks if not c.is_static]) <= -(-n // 7)


def test_solution_threshold_and_labels_come_from_the_arguments(tmp_path: Path) -> None:
    results = synthetic_results(synthetic_frames(6))
    out = tmp_path / "thr.rrd"
    _write(out, results, solution_probability=0.45)
    from rerun.chunk import RrdReader

    vals = []
    for c in RrdReader(out).stream():
        if c.entity_path == "/series/solutions" and not c.is_static:
            rb = c.to_record_batch()
            vals += [v[0] for v in rb.column("Scalars:scalars").to_pylist()]
    assert vals == [r.estimate.solutions(0.45) for r in results]
    assert vals != [r.estimate.solutions(0.1) for r in results]


def test_skeleton_is_placed_in_the_silhouette_box() -> None:
    from mocapcam.sinks import place_skeleton

    j = stick_figure(0.0)
    f, (cx, cy) = 800.0, (640.0, 360.0)
    bbox = (700, 100, 120, 500)
    off = place_skeleton(j, bbox, f, (cx, cy))
    p = j + off
    uv = p[:, :2] / p[:, 2:] * f + [cx, cy]
    # the body (joints plus head and sole margins) spans the box height, centred on it
    top = (p[:, 1].min() - 110.0) / p[:, 2].mean() * f + cy
    bottom = (p[:, 1].max() + 70.0) / p[:, 2].mean() * f + cy
    assert top == pytest.approx(100, abs=15) and bottom == pytest.approx(600, abs=15)
    assert uv[:, 0].min() > 700 - 40 and uv[:, 0].max() < 820 + 40
    assert place_skeleton(j, (0, 0, 0, 0), f, (cx, cy)) is None


def test_recording_without_estimate_or_truth(tmp_path: Path) -> None:
    frames = synthetic_frames(3)
    results = [
        FrameResult(frame=r.frame, silhouette=r.silhouette, estimate=None, track=None)
        for r in synthetic_results(frames, truth=False)
    ]
    out = tmp_path / "bare.rrd"
    _write(out, results)
    assert rrd_verify(out).returncode == 0
    rows, _, _ = entity_rows(out)
    assert rows["/series/tracked"] == 3 and "/series/presence" not in rows
    assert instance_counts(out, "/world/track") == [0, 0, 0]


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_recording_video_asset_and_timestamps(tmp_path: Path) -> None:
    from mocapcam.sources import VideoSource

    frames = list(VideoSource(VIDEO, max_frames=10))
    out = tmp_path / "video.rrd"
    sink = _write(out, synthetic_results(frames), video_path=VIDEO)
    assert sink.uses_video_asset
    assert rrd_verify(out).returncode == 0
    rows, _, static = entity_rows(out)
    assert (
        rows["/world/camera/image"] == 10 and static["/world/camera/image"] >= 1
    )  # asset once, references per frame
    size = out.stat().st_size
    assert size < VIDEO.stat().st_size + 10 * 60_000  # the video once, not JPEGs per frame


def test_epoch_times_use_a_timestamp_timeline(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    out = tmp_path / "epoch.rrd"
    _write(out, synthetic_results(synthetic_frames(3, t0=1_700_000_000_000_000_000)))
    assert rrd_verify(out).returncode == 0
    kinds = set()
    for chunk in RrdReader(out).stream():
        if not chunk.is_static and chunk.entity_path == "/series/tracked":
            rb = chunk.to_record_batch()
            kinds.add(str(rb.schema.field("time").type))
    assert any("timestamp" in k for k in kinds), kinds


def test_blueprint_is_in_the_file(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    out = tmp_path / "bp.rrd"
    _write(out, synthetic_results(synthetic_frames(2)))
    assert len(RrdReader(out).blueprints()) == 1


def test_wrong_joint_count_is_a_shape_error(tmp_path: Path) -> None:
    from dataclasses import replace

    from mocapcam.errors import ShapeError

    r = synthetic_results(synthetic_frames(1))[0]
    rec = open_recording("mocapcam_test", out_path=tmp_path / "x.rrd")
    with (
        RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120)) as sink,
        pytest.raises(
            ShapeError, match=r"hypotheses_joints must be an array of shape \(_, 22, 3\)"
        ),
    ):
        sink.log(replace(r, hypotheses_joints=r.hypotheses_joints[:, :5]))


def test_bad_parents() -> None:
    with pytest.raises(InputError, match="parents must be"):
        RerunSink(None, joint_names=JOINTS, parents=PARENTS[:-1], frame_size=(10, 10))  # type: ignore[arg-type]


def test_a_frame_interrupted_mid_log_goes_whole(tmp_path: Path, monkeypatch) -> None:
    """Ctrl-C between two of `log`'s appends (here: in `_add_poses`, after the frame's
    silhouette was kept) leaves no half frame in the block: `abort` sends the frames before
    it and the recording verifies (CI once failed here: the block's lists were 6 and 5
    long, place_skeletons raised ValueError, the run exited 1 instead of 130)."""
    out = tmp_path / "int.rrd"
    results = synthetic_results(synthetic_frames(8))
    rec = open_recording("mocapcam_test", out_path=out)
    sink = RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120))
    real = sink._add_poses

    def poses(result):
        if result.frame.index == 6:
            raise KeyboardInterrupt
        real(result)

    monkeypatch.setattr(sink, "_add_poses", poses)
    with pytest.raises(KeyboardInterrupt):
        for r in results:
            sink.log(r)
    b = sink._block
    lens = {len(getattr(b, k)) for k in ("frame", "time", "contour", "bbox", "track", "error")}
    assert lens == {6} and all(row < 6 for row, _ in b.mask)
    sink.abort()
    assert rrd_verify(out).returncode == 0
    rows, _, _ = entity_rows(out)
    assert rows["/world/camera/image"] == 6


WRITER = textwrap.dedent("""
    import signal, sys, time
    # Ctrl-C raises KeyboardInterrupt even when started from a shell that ignores SIGINT
    # for background jobs (Python then installs no handler of its own)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    sys.path[:0] = [{root!r}, {tests!r}]
    from test_rerun_sink import JOINTS, PARENTS, synthetic_frames, synthetic_results
    from mocapcam.sinks.rerun_sink import RerunSink, open_recording
    rec = open_recording("mocapcam_crash", out_path=sys.argv[1])
    sink = RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120), flush_every=5)
    for r in synthetic_results(synthetic_frames(400)):
        sink.log(r)
        if r.frame.index == 40:
            print("ready", flush=True)
        time.sleep(0.01)
""")


@pytest.mark.filterwarnings("ignore:RRD file has no footer")
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "kill-9"])
def test_killed_writer_leaves_a_recording_that_opens(tmp_path: Path, sig: int) -> None:
    out = tmp_path / "killed.rrd"
    script = tmp_path / "writer.py"
    script.write_text(WRITER.format(root=str(ROOT), tests=str(ROOT / "tests")))
    p = subprocess.Popen(
        [sys.executable, str(script), str(out)],
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    time.sleep(0.3)
    p.send_signal(sig)
    p.wait(timeout=30)
    assert out.exists() and out.stat().st_size > 0
    # Ctrl-C runs the normal shutdown (footer written); kill -9 cannot write the footer (an
    # index), but every chunk written so far loads and is interpreted correctly.
    v = rrd_verify(out, check_footers=sig != signal.SIGKILL)
    assert v.returncode == 0, v.stderr
    rows, _, _ = entity_rows(out)
    assert 30 <= rows["/world/camera/image"] < 400


def test_open_recording_default_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    results = synthetic_results(synthetic_frames(2))
    rec = open_recording("mocapcam_default")
    sink = RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120))
    for r in results:
        sink(r)
    sink.close()
    out = tmp_path / "recordings" / "mocapcam_default.rrd"
    assert out.is_file() and rrd_verify(out).returncode == 0


def _views(container) -> list:
    out = []
    for c in getattr(container, "contents", None) or []:
        if hasattr(c, "origin"):
            out.append(c)
        out += _views(c)
    return out


@pytest.mark.parametrize(("size", "truth"), [((1280, 720), True), ((720, 1280), False)])
def test_default_blueprint(size: tuple[int, int], truth: bool) -> None:
    from mocapcam.sinks.rerun_sink import default_blueprint

    bp = default_blueprint(size, truth=truth)
    names = [v.name for v in _views(bp.root_container)]
    assert any("ground truth" in n for n in names) == truth  # the error panel only with truth
    top = bp.root_container.contents[0]
    share = top.column_shares[0] / sum(top.column_shares)
    # portrait video: the camera column is narrow, so the image fills it without wide margins
    assert (share < 0.3) if size[1] > size[0] else (share >= 0.45)


def test_series_colours_are_distinct() -> None:
    from mocapcam.sinks import rerun_sink as rs

    panel = [rs.PRESENCE_RGB, rs.TRACKED_RGB, *rs.PROBABILITY_RGB[:4]]
    assert len(set(panel)) == len(panel)


def test_smoothed_trajectory_and_properties(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from mocapcam.containers import SmoothedTrack

    n = 12
    results = synthetic_results(synthetic_frames(n))
    out = tmp_path / "smooth.rrd"
    rec = open_recording("mocapcam_test", out_path=out)
    props = {"source": "video walk.mp4", "model": "m.npz", "config_hash": "abc"}
    with RerunSink(
        rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120), name="walk",
        properties=props,
    ) as sink:  # fmt: skip
        for r in results:
            sink.log(r)
        joints = np.stack([stick_figure(i / 4) for i in range(n)])
        joints[:2] = np.nan  # tracker off
        sink.log_smoothed(
            SmoothedTrack(
                frame=np.arange(n), time_ns=np.arange(n) * 33_333_333,
                pose=np.zeros((n, 12)), joints=joints,
            )
        )  # fmt: skip
    assert rrd_verify(out).returncode == 0
    m = len(sink.layout.sel)
    assert instance_counts(out, "/world/smoothed") == [m] * (n - 2)
    text = " ".join(
        str(c.to_record_batch().to_pylist())
        for c in RrdReader(out).stream()
        if c.entity_path.startswith("/__properties")
    )
    assert "walk" in text and "video walk.mp4" in text and "abc" in text


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_a_viewer_fails_at_once() -> None:
    from mocapcam.errors import ViewerError

    url = f"rerun+http://127.0.0.1:{_free_port()}/proxy"
    t0 = time.perf_counter()
    with pytest.raises(ViewerError, match="no Rerun viewer is listening"):
        open_recording("mocapcam_test", connect=url)
    assert time.perf_counter() - t0 < 5
    with pytest.raises(ViewerError, match="not a Rerun viewer URL"):
        open_recording("mocapcam_test", connect="http://localhost:1/x")


def test_spawn_without_a_display(monkeypatch: pytest.MonkeyPatch) -> None:
    from mocapcam.errors import ViewerError

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if not sys.platform.startswith("linux"):
        pytest.skip("the display check is for Linux")
    with pytest.raises(ViewerError, match="no display"):
        open_recording("mocapcam_test", spawn=True, grpc_port=_free_port())


def test_stdout_is_alone_and_not_a_terminal(tmp_path: Path) -> None:
    from mocapcam.errors import UsageError

    with pytest.raises(UsageError, match="cannot be combined"):
        open_recording("mocapcam_test", out_path=tmp_path / "a.rrd", stdout=True)


def test_serve_binds_localhost_and_serves_the_web_viewer(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    import urllib.request

    grpc, web = _free_port(), _free_port()
    rec = open_recording("mocapcam_test", serve=True, grpc_port=grpc, web_port=web)
    url = rec.mocapcam_serving
    assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}")
    assert url in capsys.readouterr().err  # the URL to open is printed
    with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as r:
        assert r.status == 200  # the web viewer itself
    import socket

    with socket.create_connection(("127.0.0.1", grpc), timeout=5):
        pass
    # bound to localhost only: the machine's other addresses do not answer
    other = socket.gethostbyname(socket.gethostname())
    if not other.startswith("127."):
        with pytest.raises(OSError), socket.create_connection((other, grpc), timeout=2):
            pass
    sink = RerunSink(rec, joint_names=JOINTS, parents=PARENTS, frame_size=(160, 120))
    for r in synthetic_results(synthetic_frames(3)):
        sink.log(r)
    rec.mocapcam_serving = None  # a test does not wait for Ctrl-C
    sink.close()


@pytest.mark.parametrize("shape", [(480, 854), (720, 1280), (1080, 1920), (200, 321)])
def test_reduced_mask_samples_like_opencv_nearest(shape: tuple[int, int]) -> None:
    """The overlay mask equals cv2.resize(INTER_NEAREST) of the full mask (> 0), though only
    the silhouette's box is read, for integer and non-integer size ratios."""
    h, w = shape
    rng = np.random.default_rng(h)
    mask = np.zeros((h, w), np.uint8)
    x, y, bw, bh = int(w * 0.3), int(h * 0.2), int(w * 0.15), int(h * 0.6)
    mask[y : y + bh, x : x + bw] = 255 * (rng.random((bh, bw)) > 0.3)
    sil = Silhouette(mask, 1.0, np.zeros((0, 2), np.float32), (x, y, bw, bh), True)
    from mocapcam.sinks import MaskReducer
    from mocapcam.sinks.rerun_sink import MASK_MAX_WIDTH as w2

    reduce = MaskReducer(w2)
    small, scale = reduce(sil)

    ref = cv2.resize(mask, (w2, max(round(h * w2 / w), 1)), interpolation=cv2.INTER_NEAREST)
    assert small.shape == ref.shape and scale == pytest.approx(w2 / w)
    assert np.array_equal(small, (ref > 0).astype(np.uint8))
    empty = Silhouette(np.zeros((h, w), np.uint8), 1.0, np.zeros((0, 2), np.float32),
                       (0, 0, 0, 0), False)  # fmt: skip
    assert not reduce(empty)[0].any()


@pytest.mark.parametrize("shape", [(480, 854), (720, 1280), (200, 321), (180, 320)])
def test_reduced_mask_of_a_crop_equals_the_full_masks(shape: tuple[int, int]) -> None:
    """A silhouette that holds only its box's crop (Silhouette.from_crop, as the background
    stage makes them) reduces to the reduction of its full mask, the crop at the frame's
    corners and edges or wider than the box, and without building the full mask."""
    from mocapcam.sinks import MaskReducer
    from mocapcam.sinks.rerun_sink import MASK_MAX_WIDTH as w2

    h, w = shape
    rng = np.random.default_rng(w)
    reduce = MaskReducer(w2)
    for x, y, cw, ch in ((0, 0, 40, 90), (w - 37, h - 61, 37, 61), (w // 3, 5, 75, h - 5)):
        crop = (255 * (rng.random((ch, cw)) > 0.3)).astype(np.uint8)
        crop[:, :3] = 0  # the person's box within the crop
        crop[-2:] = 0
        bx, by, bw, bh = cv2.boundingRect(crop)
        box = (x + bx, y + by, bw, bh)
        sil = Silhouette.from_crop(
            crop, (x, y), (h, w), 1.0, np.zeros((0, 2), np.float32), box, True
        )
        small, scale = reduce(sil)
        assert sil._mask is None
        whole = Silhouette(sil.mask, 1.0, sil.contour, box, True)
        ref, ref_scale = reduce(whole)
        assert scale == ref_scale and np.array_equal(small, ref) and small.dtype == np.uint8
        size = (min(w, w2), max(round(h * min(w, w2) / w), 1))
        cv = cv2.resize(sil.mask, size, interpolation=cv2.INTER_NEAREST) > 0
        assert np.array_equal(small, cv.astype(np.uint8))
        small[:] = 7  # a new array each call (the MCAP sink scales it in place)
        assert sil.crop[0].max() == 255 and not np.shares_memory(small, crop)


def test_fixed_lag_poses_are_logged_at_their_own_frames(tmp_path: Path) -> None:
    """A fixed-lag pose arriving with frame t for frame t - lag is logged at frame t - lag,
    placed where that frame's skeleton was, also across a block boundary."""
    from rerun.chunk import RrdReader

    n, lag = 30, 7
    results = synthetic_results(synthetic_frames(n))
    with_lag = with_lagged(results, lag, lambda f: stick_figure(f / 4) + 5.0)
    out = tmp_path / "lag.rrd"
    sink = _write(out, with_lag, flush_every=10)
    assert rrd_verify(out).returncode == 0
    m = len(sink.layout.sel)
    assert instance_counts(out, "/world/lagged") == [m] * (n - lag - 2)
    # each lagged skeleton sits 5 mm off the tracked skeleton of its own frame
    pos: dict[str, dict[int, np.ndarray]] = {"/world/lagged": {}, "/world/track": {}}
    for chunk in RrdReader(out).stream():
        if chunk.is_static or chunk.entity_path not in pos:
            continue
        rb = chunk.to_record_batch()
        col = rb.column(next(c for c in rb.schema.names if c.endswith(":positions")))
        for f, x in zip(rb.column("frame").to_pylist(), col.to_pylist(), strict=True):
            if x:
                pos[chunk.entity_path][f] = np.asarray(x)
    assert sorted(pos["/world/lagged"]) == list(range(2, n - lag))
    for f, p in pos["/world/lagged"].items():
        np.testing.assert_allclose(p, pos["/world/track"][f] + 5.0, atol=1e-3)
