"""Outputs that are never lost (issue 11.3): `run_stream`, the atomic-output helper and the
`mocapcam run` exit codes for every output-safety case."""

from __future__ import annotations

import errno
import hashlib
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mocapcam.atomic import OutputFile, check_outputs, partial_path
from mocapcam.cli import main
from mocapcam.commands import DEMO_TRUTH, DEMO_VIDEO
from mocapcam.errors import EXIT_INPUT, EXIT_OUTPUT, OutputError


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _error_line(capsys, code: int, expected: int, *words: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert code == expected, err
    assert err and err[-1].startswith("mocapcam: error:"), err
    for w in words:
        assert w in err[-1], err
    return err[-1]


def _run(*args: str | Path, model: Path | None = None) -> int:
    extra = ["--model", str(model)] if model is not None else []
    return main(["run", *map(str, args), *extra, "--max-frames", "3", "-q"])


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    """Six demo frames as PNG files; frame 4 has another size (an error mid-stream)."""
    folder = tmp_path_factory.mktemp("imgs")
    cap = cv2.VideoCapture(str(DEMO_VIDEO))
    for i in range(6):
        ok, im = cap.read()
        assert ok
        if i == 4:
            im = cv2.resize(im, (320, 180))
        cv2.imwrite(str(folder / f"{i:03d}.png"), im)
    return folder


# ------------------------------------------------------------------ refused before opening
@pytest.mark.parametrize("option", ["--out", "--mcap-out", "--poses-out"])
def test_output_equal_to_the_input_is_refused(option, tmp_path, capsys):
    video = tmp_path / "clip.mp4"
    video.write_bytes(DEMO_VIDEO.read_bytes())
    before = _digest(video)
    extra = [] if option == "--out" else ["--no-rerun"]
    code = _run("video", video, option, video, *extra)
    _error_line(capsys, code, EXIT_OUTPUT, option, "also an input")
    assert _digest(video) == before


def test_output_equal_to_the_model_or_truth_is_refused(tmp_path, capsys, small_model_path):
    before = _digest(small_model_path)
    code = _run("video", "--poses-out", small_model_path, "--no-rerun", model=small_model_path)
    _error_line(capsys, code, EXIT_OUTPUT, "--poses-out", "also an input")
    assert _digest(small_model_path) == before
    code = _run("video", "--mcap-out", DEMO_TRUTH, "--no-rerun")  # the demo's default truth
    _error_line(capsys, code, EXIT_OUTPUT, "--mcap-out", "also an input")


def test_two_outputs_on_one_path_are_refused(tmp_path, capsys):
    out = tmp_path / "same.rrd"
    code = _run("video", "--out", out, "--mcap-out", tmp_path / "." / "same.rrd")
    _error_line(capsys, code, EXIT_OUTPUT, "--mcap-out", "same file as --out")
    assert list(tmp_path.iterdir()) == []


def test_output_that_is_a_folder(tmp_path, capsys):
    code = _run("video", "--out", tmp_path)
    _error_line(capsys, code, EXIT_OUTPUT, str(tmp_path), "is a folder")


def test_output_under_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    code = _run("video", "--poses-out", tmp_path / "f" / "p.npz", "--no-rerun")
    _error_line(capsys, code, EXIT_OUTPUT, "--poses-out", "not a folder")


def test_unwritable_folder_names_path_and_reason(tmp_path, monkeypatch, capsys):
    real_open = os.open

    def deny(path, *a, **k):
        if str(path).endswith(".lock"):
            raise PermissionError(errno.EACCES, "Permission denied", str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", deny)
    code = _run("video", "--out", tmp_path / "o.rrd")
    _error_line(capsys, code, EXIT_OUTPUT, "o.rrd", "permission denied")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    code = _run("video", "--out", ro / "o.rrd")
    _error_line(capsys, code, EXIT_OUTPUT, "o.rrd", "permission denied")


def test_usage_and_input_errors_have_their_own_codes(tmp_path, capsys):
    assert main(["run", "camera", "abc", "-q"]) == EXIT_INPUT
    _error_line(capsys, EXIT_INPUT, EXIT_INPUT, "camera", "'abc'")
    code = _run("video", "--no-rerun", "--out", tmp_path / "x.rrd")
    _error_line(capsys, code, 2, "--no-rerun")


# ------------------------------------------------------------------ two runs, one output
def test_second_run_on_the_same_output_is_refused(tmp_path, capsys):
    out = tmp_path / "o.rrd"
    with OutputFile(out, "--out") as first:
        code = _run("video", "--out", out)
        line = _error_line(capsys, code, EXIT_OUTPUT, str(out), "another mocapcam run")
        assert f"pid {os.getpid()}" in line
        first.path.write_bytes(b"first run's recording")
    assert out.read_bytes() == b"first run's recording"
    assert not (tmp_path / ".o.rrd.lock").exists()  # released
    assert _run("video", "--out", out) == 0  # and free again


def test_lock_of_a_dead_process_does_not_block(tmp_path):
    out = tmp_path / "o.npz"
    (tmp_path / ".o.npz.lock").write_text("999999\n")  # left behind by a killed run
    with OutputFile(out) as f:
        f.path.write_bytes(b"data")
    assert out.read_bytes() == b"data"


# ------------------------------------------------------------------ failures keep the old file
def test_failed_run_keeps_the_previous_outputs(images, tmp_path, capsys, small_model_path):
    """An error at frame 4: old files untouched, partial files clearly named, the poses of
    frames 0-3 kept."""
    rrd, poses, mcap = tmp_path / "o.rrd", tmp_path / "p.npz", tmp_path / "m.mcap"
    for p in (rrd, poses, mcap):
        p.write_bytes(b"the previous good output")
    args = ["run", "images", str(images), "--model", str(small_model_path), "-q"]
    args += ["--out", str(rrd), "--poses-out", str(poses), "--mcap-out", str(mcap)]
    code = main(args)
    _error_line(capsys, code, EXIT_INPUT, "size")
    for p in (rrd, poses, mcap):
        assert p.read_bytes() == b"the previous good output"
    assert partial_path(rrd).stat().st_size > 0
    with np.load(partial_path(poses)) as f:
        assert not f["complete"]
        np.testing.assert_array_equal(f["frame"], [0, 1, 2, 3])
    assert not list(tmp_path.glob(".*.lock"))


def test_poses_checkpoint_survives_a_crash(tmp_path, small_model_path):
    """Checkpoints every N frames: even without the final write (killed), the file on disk
    holds every frame up to the last checkpoint."""
    from mocapcam.config import load_config
    from mocapcam.model import PoseModel
    from mocapcam.output import PosesWriter
    from mocapcam.pipeline import Pipeline
    from mocapcam.sources import open_source

    model = PoseModel.load(small_model_path)
    pipe = Pipeline(model, load_config())
    w = PosesWriter(tmp_path / "p.npz", model, tracker=pipe.tracker, checkpoint_every=4)
    for r in pipe.process(open_source("video", str(DEMO_VIDEO), max_frames=10)):
        w.log(r)
    with np.load(tmp_path / "p.npz") as f:  # no close(): as if the process died here
        assert not f["complete"] and len(f["frame"]) == 8
        assert f["joints"].shape[0] == 8


def test_poses_row_interrupted_mid_add_goes_whole(tmp_path, small_model_path, monkeypatch):
    """Ctrl-C in the middle of a frame's row (after some of its columns were appended):
    the row goes whole, and `abort` saves the frames before it, every column as long."""
    from mocapcam.config import load_config
    from mocapcam.model import PoseModel
    from mocapcam.output import PosesWriter, frame_geometry
    from mocapcam.pipeline import Pipeline
    from mocapcam.sources import open_source

    model = PoseModel.load(small_model_path)
    pipe = Pipeline(model, load_config())
    w = PosesWriter(tmp_path / "p.npz", model, tracker=pipe.tracker, checkpoint_every=0)
    calls = []

    def geometry(sil):  # called after the row's first columns are in
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return frame_geometry(sil)

    monkeypatch.setattr("mocapcam.output.frame_geometry", geometry)
    with pytest.raises(KeyboardInterrupt):
        for r in pipe.process(open_source("video", str(DEMO_VIDEO), max_frames=10)):
            w.log(r)
    assert {len(v) for v in w.rows.values()} == {5}
    w.abort()
    with np.load(tmp_path / "p.npz") as f:
        assert not f["complete"]
        np.testing.assert_array_equal(f["frame"], [0, 1, 2, 3, 4])
        assert len(f["pose"]) == len(f["bbox"]) == 5


def test_disk_full_is_one_line_and_keeps_the_previous_file(tmp_path):
    """A file-size limit stands in for a full disk (same failure: a write that fails)."""
    for option, name in (("--out", "o.rrd"), ("--mcap-out", "o.mcap")):
        target = tmp_path / name
        target.write_bytes(b"previous")

        def limit() -> None:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
            resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

        extra = [] if option == "--out" else ["--no-rerun"]
        r = subprocess.run(
            [sys.executable, "-m", "mocapcam.cli", "run", "video", option, str(target), *extra]
            + ["--max-frames", "120", "-q"],
            capture_output=True,
            text=True,
            preexec_fn=limit,
            timeout=600,
            check=False,
        )
        err = r.stderr.strip().splitlines()
        assert r.returncode == EXIT_OUTPUT, r.stderr
        assert len(err) == 1 and err[0].startswith("mocapcam: error:") and name in err[0], err
        assert target.read_bytes() == b"previous"


def test_check_outputs_unit(tmp_path):
    a = tmp_path / "a.rrd"
    assert check_outputs({"--out": a, "--mcap-out": None}, [tmp_path / "v.mp4"]) == {"--out": a}
    a.write_text("x")
    (tmp_path / "link.rrd").symlink_to(a)
    with pytest.raises(OutputError, match="also an input"):
        check_outputs({"--out": tmp_path / "link.rrd"}, [a])
    with pytest.raises(OutputError, match="same file"):
        check_outputs({"--out": a, "--poses-out": tmp_path / "link.rrd"})


def test_run_stream_summary(small_model_path):
    from mocapcam.config import load_config
    from mocapcam.model import PoseModel
    from mocapcam.run import run_stream

    s = run_stream(
        "video",
        DEMO_VIDEO,
        model=PoseModel.load(small_model_path),
        cfg=load_config(),
        max_frames=5,
        truth=DEMO_TRUTH,
        keep_results=True,
    )
    assert s.frames == 5 and len(s.results) == 5 and 0 <= s.tracked_fraction <= 1
    assert s.announced > 5 and s.fps > 0 and s.outputs == {}


def test_connect_without_a_viewer_is_one_line_exit_5(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = subprocess.run(
        [sys.executable, "-m", "mocapcam.cli", "run", "video", "--max-frames", "5", "-q"]
        + ["--connect", f"rerun+http://127.0.0.1:{port}/proxy"],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        cwd=tmp_path,
    )
    err = r.stderr.strip().splitlines()
    assert r.returncode == 5, r.stderr
    assert len(err) == 1 and err[0].startswith("mocapcam: error: --connect "), err
    assert "no Rerun viewer is listening" in err[0]
