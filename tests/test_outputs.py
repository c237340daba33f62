"""The output-safety gaps closed in issue 11.3: exports (`mocapcam export`, `run --bvh-out`),
eval-track's CSV and plot, eval-background / eval-directions `--out`, the locks held by a
command that writes at its end, and `--spawn` without a usable display."""

from __future__ import annotations

import os
import shutil
import sys
import threading
from pathlib import Path

import pytest
from test_export import _poses_npz, side, walk  # noqa: F401 - fixtures

from mocapcam.atomic import OutputFile, OutputLock, hold_locks, partial_path, write_atomically
from mocapcam.cli import main
from mocapcam.commands import DEMO_TRUTH, DEMO_VIDEO
from mocapcam.errors import EXIT_OUTPUT, OutputError


def _last_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err and err[-1].startswith("mocapcam: error:"), err
    return err[-1]


# ------------------------------------------------------------------ the lock helpers
def test_hold_locks_lets_this_thread_write_and_refuses_others(tmp_path: Path) -> None:
    out = tmp_path / "a.csv"
    with hold_locks({"--csv-out": out, "--bvh-out": None}):
        assert (tmp_path / ".a.csv.lock").exists()
        write_atomically(out, lambda p: p.write_text("x"), "--csv-out")  # under the held lock
        assert out.read_text() == "x" and (tmp_path / ".a.csv.lock").exists()  # still held
        errors: list[BaseException] = []

        def other() -> None:
            try:
                with OutputFile(out, "--csv-out"):
                    pass
            except OutputError as e:
                errors.append(e)

        t = threading.Thread(target=other)
        t.start()
        t.join()
        assert errors and "another mocapcam run" in str(errors[0])
    assert not (tmp_path / ".a.csv.lock").exists()  # released once


def test_a_plain_lock_is_not_shared(tmp_path: Path) -> None:
    """Without hold_locks a second writer in the same thread is refused (two runs)."""
    out = tmp_path / "b.npz"
    with (
        OutputLock(out, "--out"),
        pytest.raises(OutputError, match="another mocapcam run"),
        OutputFile(out, "--out"),
    ):
        pass


# ------------------------------------------------------------------ export
def test_export_outputs_are_atomic_and_checked(side, tmp_path: Path, capsys) -> None:  # noqa: F811
    track, _ = side
    npz = _poses_npz(track, tmp_path / "walk.npz")
    before = npz.read_bytes()
    # an export onto its own input: refused before anything is read or written
    assert main(["export", str(npz), "--csv-out", str(npz)]) == EXIT_OUTPUT
    assert "--csv-out" in _last_error(capsys) and npz.read_bytes() == before
    # two outputs on one path
    csv = tmp_path / "o.csv"
    assert main(["export", str(npz), "--csv-out", str(csv), "--trc-out", str(csv)]) == EXIT_OUTPUT
    assert "same file" in _last_error(capsys) and not csv.exists()
    # another run holding the output: refused, the previous file untouched, no partial
    csv.write_text("previous\n")
    with OutputLock(csv, "--csv-out"):
        assert main(["export", str(npz), "--csv-out", str(csv)]) == EXIT_OUTPUT
        assert "another mocapcam run" in _last_error(capsys)
    assert csv.read_text() == "previous\n" and not partial_path(csv).exists()
    # and a normal export replaces it, leaving nothing else beside it
    assert main(["export", str(npz), "--csv-out", str(csv)]) == 0
    assert csv.read_text().startswith("frame")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.csv", "walk.npz"]


def test_export_into_an_unwritable_folder_is_one_line(side, tmp_path: Path, capsys) -> None:  # noqa: F811
    track, _ = side
    npz = _poses_npz(track, tmp_path / "walk.npz")
    blocker = tmp_path / "file"
    blocker.write_text("")
    code = main(["export", str(npz), "--bvh-out", str(blocker / "x.bvh")])
    assert code == EXIT_OUTPUT and "--bvh-out" in _last_error(capsys)


def test_run_export_is_locked_for_the_whole_run(tmp_path: Path, capsys) -> None:
    """`run --csv-out X` while another run holds X: refused at the start (not after the
    stream), X untouched."""
    csv = tmp_path / "d.csv"
    csv.write_text("old\n")
    args = ["run", "video", str(DEMO_VIDEO), "--no-rerun", "--max-frames", "5", "-q"]
    with OutputLock(csv, "--csv-out"):
        assert main([*args, "--csv-out", str(csv)]) == EXIT_OUTPUT
    assert "another mocapcam run" in _last_error(capsys) and csv.read_text() == "old\n"


# ------------------------------------------------------------------ eval-track, eval-* --out
def test_eval_track_outputs_are_checked_and_atomic(tmp_path: Path, capsys) -> None:
    # an --out prefix whose .csv is the truth file: refused before anything is read
    bad = tmp_path / "t.csv"
    bad.write_text("not an output\n")
    code = main(
        [
            "eval-track",
            str(DEMO_VIDEO),
            "--truth",
            str(bad),
            "--out",
            str(tmp_path / "t"),
        ]
    )
    assert code == EXIT_OUTPUT and "is also an input" in _last_error(capsys)
    assert bad.read_text() == "not an output\n"
    # a second run on the same outputs is refused before the evaluation starts
    prefix = tmp_path / "e"
    with OutputLock(prefix.with_suffix(".png"), "--out (png)"):
        code = main(["eval-track", "--out", str(prefix)])
    assert code == EXIT_OUTPUT and "another mocapcam run" in _last_error(capsys)
    assert not prefix.with_suffix(".csv").exists()


def test_eval_track_writes_csv_and_png_under_partial_names(tmp_path: Path, monkeypatch) -> None:
    """The plot fails half-way: the previous picture stays, the partial one is named so."""
    from mocapcam import evaluate

    prefix = tmp_path / "e"
    prefix.with_suffix(".png").write_bytes(b"previous picture")

    def broken(path, *a):
        Path(path).write_bytes(b"half a picture")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(evaluate, "_plot", broken)
    with pytest.raises(OutputError, match="disk full"):
        evaluate.evaluate_tracking(DEMO_VIDEO, DEMO_TRUTH, None, _cfg(), out_prefix=prefix)
    assert prefix.with_suffix(".png").read_bytes() == b"previous picture"
    assert partial_path(prefix.with_suffix(".png")).read_bytes() == b"half a picture"
    assert prefix.with_suffix(".csv").read_text().startswith("frame,")  # the CSV is complete


def _cfg():
    from mocapcam.config import load_config

    return load_config(None)


@pytest.mark.parametrize("command", ["eval-background", "eval-directions"])
def test_eval_out_equal_to_the_config_is_refused(command: str, tmp_path: Path, capsys) -> None:
    from mocapcam.config import write_default_config

    cfg = tmp_path / "c.toml"
    write_default_config(cfg)
    before = cfg.read_bytes()
    extra = ["--clips", str(tmp_path / "clips")] if command == "eval-directions" else []
    code = main([command, *extra, "--config", str(cfg), "--out", str(cfg)])
    assert code == EXIT_OUTPUT and "is also an input" in _last_error(capsys)
    assert cfg.read_bytes() == before


# ------------------------------------------------------------------ --spawn, no usable display
def test_spawn_with_a_display_that_cannot_be_opened(tmp_path: Path, capfd) -> None:
    """DISPLAY names no X server: one line with the viewer's own reason, and none of the
    viewer's output (winit) on our terminal."""
    from mocapcam.sinks.rerun_sink import _viewer_command

    if not sys.platform.startswith("linux"):
        pytest.skip("X11 display check")
    exe = _viewer_command()[0]
    if not (Path(exe).is_file() or shutil.which(exe)):
        pytest.skip("no rerun viewer executable")
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {"DISPLAY": ":97", "WAYLAND_DISPLAY": ""}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        from mocapcam.errors import ViewerError
        from mocapcam.sinks.rerun_sink import open_recording

        with pytest.raises(ViewerError) as e:
            open_recording("mocapcam_test", spawn=True, grpc_port=port)
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    msg = str(e.value)
    assert msg.startswith("--spawn: the Rerun viewer") and "\n" not in msg
    out, err = capfd.readouterr()
    assert "winit" not in err and "winit" not in out
