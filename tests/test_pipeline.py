"""End to end: `mocapcam run` on the demo clip, on MCAP logs, and when interrupted."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from fixtures_mcap import bitflipped_copy, truncated_copy, write_foxglove_sdk
from test_rerun_sink import entity_rows, instance_counts, rrd_verify

from mocapcam.cli import main
from mocapcam.commands import DEMO_TRUTH, DEMO_VIDEO


def demo_frames(n: int, step: int = 1) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(DEMO_VIDEO))
    out = []
    i = 0
    while len(out) < n:
        ok, img = cap.read()
        if not ok:
            break
        if i % step == 0:
            out.append(img)
        i += 1
    return out


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    """`mocapcam run video` exactly as the README's main job: demo clip, bundled model."""
    out = tmp_path_factory.mktemp("run")
    args = [
        "run",
        "video",
        "--out",
        str(out / "demo.rrd"),
        "--poses-out",
        str(out / "poses.npz"),
        "--mcap-out",
        str(out / "demo.mcap"),
        "--quiet",
    ]
    assert main(args) == 0
    return out


def test_recording_opens_and_holds_every_frame(demo_run):
    v = rrd_verify(demo_run / "demo.rrd")
    assert v.returncode == 0, v.stderr
    rows, timelines, static = entity_rows(demo_run / "demo.rrd")
    with np.load(DEMO_TRUTH) as t:
        n = len(t["presence"])
    assert rows["/world/camera/image"] == n  # video frame references, asset once (static)
    assert static["/world/camera/image"] >= 1
    assert rows["/series/tracked"] == n
    assert 0.6 * n < rows["/series/presence"] <= n  # logged for frames with a silhouette
    assert rows["/series/error_deg"] > 0  # the demo's ground truth is known
    assert max(instance_counts(demo_run / "demo.rrd", "/world/track")) > 0
    assert max(instance_counts(demo_run / "demo.rrd", "/world/hypotheses")) > 0
    assert max(instance_counts(demo_run / "demo.rrd", "/world/smoothed")) > 0
    assert {"frame", "time"} <= timelines["/world/camera/image"]


def test_poses_out_follows_presence(demo_run):
    from mocapcam.model import PoseModel

    model = PoseModel.load()
    with np.load(demo_run / "poses.npz") as f, np.load(DEMO_TRUTH) as t:
        present = t["presence"].astype(bool)
        n = len(present)
        P, J = model.pose_space.dim, len(model.pose_space.joint_names)
        assert f["tracked"].shape == (n,) and f["pose"].shape == (n, P)
        assert f["smoothed"].shape == (n, P) and f["joints"].shape == (n, J, 3)
        assert f["hypotheses"].shape[:2] == f["probabilities"].shape == (n, 4)
        assert np.all(np.diff(f["frame"]) == 1) and np.all(np.diff(f["time"]) > 0)
        tracked = f["tracked"].astype(bool)
        # Off while nobody is there, on for most of the time the person is in view.
        assert tracked[~present].mean() < 0.2
        assert tracked[present].mean() > 0.7
        assert np.all(np.isnan(f["pose"][~tracked]))
        assert np.all(np.isfinite(f["joints"][tracked]))


def test_mcap_out_is_complete(demo_run):
    from mcap.reader import make_reader

    assert (demo_run / "demo.mcap").is_file()
    assert not list(demo_run.glob("*.part"))
    with open(demo_run / "demo.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.topic for c in summary.channels.values()}
    assert {"/mocapcam/skeletons", "/mocapcam/mask"} <= topics
    assert summary.statistics.message_count > 300


def test_run_on_mcap_log(small_model_path, tmp_path):
    frames = demo_frames(40, step=3)
    log = write_foxglove_sdk(tmp_path / "cam.mcap", frames, kind="compressed", topic="/cam/image")
    out = tmp_path / "cam.rrd"
    assert (
        main(
            [
                "run",
                "mcap",
                str(log),
                "--model",
                str(small_model_path),
                "--out",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    assert rrd_verify(out).returncode == 0
    rows, _, _ = entity_rows(out)
    assert rows["/world/camera/image"] == 40  # compressed images for non-video input


@pytest.mark.parametrize("damage", ["truncated", "bitflipped"])
def test_damaged_mcap_is_one_line_error(small_model_path, tmp_path, capsys, damage):
    frames = demo_frames(30, step=3)
    log = write_foxglove_sdk(tmp_path / "cam.mcap", frames, kind="compressed", chunk_size=20000)
    bad = (truncated_copy if damage == "truncated" else bitflipped_copy)(
        log, tmp_path / "bad.mcap", 0.6
    )
    code = main(
        [
            "run",
            "mcap",
            str(bad),
            "--model",
            str(small_model_path),
            "--out",
            str(tmp_path / "bad.rrd"),
            "--mcap-out",
            str(tmp_path / "bad_out.mcap"),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    if code != 0:
        assert err[-1].startswith("mocapcam: error:") and "MCAP" in err[-1]
        assert not (tmp_path / "bad_out.mcap").exists()  # not renamed into place
    # Whatever was read before the damage is still a recording that opens (under its
    # partial name when the run failed: a failed run never looks complete).
    rrd = tmp_path / ("bad.rrd" if code == 0 else "bad.partial.rrd")
    assert rrd_verify(rrd).returncode == 0


def test_interrupt_leaves_a_recording_that_opens(small_model_path, tmp_path):
    from mocapcam.bench import looped_video

    rrd, poses = tmp_path / "int.rrd", tmp_path / "int.npz"
    # the demo clip 4 times over: long enough that the signal comes before the run ends
    video = tmp_path / "long.mp4"
    looped_video(DEMO_VIDEO, video, 4 * 360)
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mocapcam.cli",
            "run",
            "video",
            str(video),
            "--model",
            str(small_model_path),
            "--out",
            str(rrd),
            "--poses-out",
            str(poses),
            "--quiet",
        ],
        stderr=subprocess.PIPE,
        text=True,
        # a background job inherits SIGINT ignored: restore it for the child
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # noqa: PLW1509
    )
    deadline = time.time() + 120
    part = tmp_path / "int.partial.rrd"  # written under this name until the run succeeds
    # past the video asset (logged once when the Rerun sink opens) and a few batches of
    # frames, so that every sink (the poses writer too) is open when the signal comes
    enough = video.stat().st_size + 200_000
    while time.time() < deadline and (not part.exists() or part.stat().st_size < enough):
        time.sleep(0.2)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in err
    assert rrd_verify(part).returncode == 0 and not rrd.exists()
    assert not poses.exists()  # nothing half-written left as if complete
    with np.load(tmp_path / "int.partial.npz") as f:  # the frames so far, marked incomplete
        assert not f["complete"] and len(f["frame"]) > 0


def test_frames_changing_size_is_an_error(small_model_path, tmp_path, capsys):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i, im in enumerate(demo_frames(6)):
        if i == 4:
            im = cv2.resize(im, (320, 180))
        cv2.imwrite(str(folder / f"{i:03d}.png"), im)
    code = main(
        ["run", "images", str(folder), "--model", str(small_model_path), "--no-rerun", "--quiet"]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and err[-1].startswith("mocapcam: error:") and "size" in err[-1]


def test_unchanged_silhouette_reuses_the_estimate(monkeypatch):
    """A silhouette identical to the last one (a person standing still) is not described
    and estimated again: the reused estimate is the one computed for it."""
    from mocapcam.config import load_config
    from mocapcam.containers import Frame
    from mocapcam.model import PoseModel
    from mocapcam.pipeline import Pipeline

    model = PoseModel.load()
    pipe = Pipeline(model, load_config(None))
    frames = [Frame(index=i, time_ns=i * 33_000_000, image=img) for i, img in enumerate(
        demo_frames(120)
    )]  # fmt: skip
    sils = [pipe.background.apply(f.image) for f in frames]
    still = next(s for s in sils[60:] if s.present)
    calls = []
    orig = model.estimate_descriptors
    monkeypatch.setattr(pipe.background, "apply", lambda image: still)
    monkeypatch.setattr(
        model, "estimate_descriptors", lambda z: calls.append(1) or orig(z)
    )  # fmt: skip
    results = [pipe.step(f) for f in frames[:4]]
    assert len(calls) == 1 and pipe.reused == 3
    assert all(r.estimate is results[0].estimate for r in results)
    fresh = orig(model.descriptor.transform_contour(still.contour)[None])[0]
    np.testing.assert_allclose(results[3].estimate.density.means, fresh.density.means)


def test_fixed_lag_pose_comes_with_the_frame_lag_frames_later():
    """Each FrameResult carries the fixed-lag smoother's pose of the frame `lag` updates back
    (where the tracker was on there), with its joints, as the tracker output it."""
    from mocapcam.config import load_config
    from mocapcam.containers import Frame
    from mocapcam.model import PoseModel
    from mocapcam.pipeline import Pipeline

    cfg = load_config(None)
    pipe = Pipeline(PoseModel.load(), cfg, seed=0)
    frames = [Frame(index=10 + i, time_ns=i * 40_000_000, image=img) for i, img in enumerate(
        demo_frames(150)
    )]  # fmt: skip
    results = list(pipe.process(frames))
    lag = max(cfg.tracker.fixed_lag, cfg.tracker.travel_window // 2)
    got = [(i, r.lagged) for i, r in enumerate(results) if r.lagged is not None]
    assert len(got) > 50  # the person walks through most of the clip
    final = pipe.tracker.lagged()
    for i, lp in got:
        assert lp.frame == 10 + i - lag and lp.time_ns == (i - lag) * 40_000_000
        assert results[i - lag].track.tracked
        np.testing.assert_allclose(lp.pose, final[i - lag])
        np.testing.assert_allclose(lp.joints, pipe.joints(lp.pose[None])[0])
    # the track joints are still the tracker's own pose (the lagged pose is another row)
    r = next(r for _, r in ((i, results[i]) for i, _ in got) if r.track.tracked)
    np.testing.assert_allclose(r.track_joints, pipe.joints(r.track.pose[None])[0])


def test_demo_recording_shows_the_fixed_lag_pose(demo_run):
    rows, _, _ = entity_rows(demo_run / "demo.rrd")
    assert 0 < rows["/world/lagged"] <= rows["/world/track"]
