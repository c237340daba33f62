"""The `mocapcam` command: help, version, and one clear line for every kind of bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mocapcam import __version__
from mocapcam.cli import main

COMMANDS = ["run", "synth", "synth-video", "train", "predict", "eval", "eval-track", "bench"]


def run_cli(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mocapcam.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
        check=False,
    )


def test_version(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert __version__ in capsys.readouterr().out


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help(command, capsys):
    with pytest.raises(SystemExit) as e:
        main([command, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "usage:" in out and len(out.splitlines()) > 3


def _one_error_line(capsys, code: int, *words: str) -> str:
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert err.startswith("mocapcam: error:"), err
    assert len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    return err


def test_missing_video(tmp_path, capsys):
    code = main(["run", "video", str(tmp_path / "nope.mp4"), "--out", str(tmp_path / "o.rrd")])
    _one_error_line(capsys, code, "not found", "nope.mp4")
    assert not (tmp_path / "o.rrd").exists()


def test_not_a_video(tmp_path, capsys):
    bad = tmp_path / "notes.mp4"
    bad.write_text("this is not a video\n" * 100)
    code = main(["run", "video", str(bad), "--out", str(tmp_path / "o.rrd")])
    _one_error_line(capsys, code, "not a readable video")


def test_model_of_another_version(tmp_path, capsys, small_model_path):
    with np.load(small_model_path, allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays["metadata"]))
    meta["format_version"] = 99
    arrays["metadata"] = np.array(json.dumps(meta))
    old = tmp_path / "old_model.npz"
    np.savez(old, **arrays)
    code = main(
        [
            "predict",
            "--model",
            str(old),
            "--descriptors",
            str(old),
            "--out",
            str(tmp_path / "p.npz"),
        ]
    )
    _one_error_line(capsys, code, "format version 99")
    assert not (tmp_path / "p.npz").exists()


def test_model_file_that_is_not_a_model(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 definitely not a zip")
    code = main(
        [
            "predict",
            "--model",
            str(junk),
            "--descriptors",
            str(junk),
            "--out",
            str(tmp_path / "p.npz"),
        ]
    )
    _one_error_line(capsys, code, "junk.npz")


def test_bad_config_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[tracker]\nparticles = 3\n")
    code = main(["run", "video", "--config", str(cfg), "--no-rerun", "--max-frames", "1"])
    _one_error_line(capsys, code, "tracker.particles", "unknown key")


def test_predict_rejects_negative_descriptors(tmp_path, capsys, small_model_path):
    d = tmp_path / "d.npz"
    np.savez(d, descriptors=-np.ones((3, 100)))
    code = main(
        [
            "predict",
            "--model",
            str(small_model_path),
            "--descriptors",
            str(d),
            "--out",
            str(tmp_path / "p.npz"),
        ]
    )
    _one_error_line(capsys, code, "non-negative")


def test_predict_wrong_width(tmp_path, capsys, small_model_path):
    d = tmp_path / "d.npz"
    np.savez(d, descriptors=np.ones((3, 7)))
    code = main(
        [
            "predict",
            "--model",
            str(small_model_path),
            "--descriptors",
            str(d),
            "--out",
            str(tmp_path / "p.npz"),
        ]
    )
    _one_error_line(capsys, code, "shape")


def test_no_command_prints_help():
    r = run_cli()
    assert r.returncode != 0 and "usage" in r.stdout


def test_ci_runs_exactly_the_readme_test_command():
    """.ci/run's command is the README's quick-start test command, lint included."""
    from conftest import ROOT

    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()[-1]
    quick = [ln.split("  #")[0].strip() for ln in readme.splitlines() if "'.[test]'" in ln]
    assert ci in quick, (ci, quick)
    assert "ruff check ." in ci and "ruff format --check ." in ci and "pytest" in ci


def _all_parsers(parser=None, path=()):
    import argparse

    from mocapcam.cli import build_parser

    parser = parser or build_parser()
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _all_parsers(sub, (*path, name))


def test_every_positional_argument_has_help():
    for path, parser in _all_parsers():
        for action in parser._actions:
            if not action.option_strings and action.dest != "help":
                assert action.help, f"mocapcam {' '.join(path)}: {action.dest} has no help"


def test_truth_only_where_it_applies():
    has_truth = {
        " ".join(path)
        for path, p in _all_parsers()
        if any("--truth" in a.option_strings for a in p._actions)
    }
    assert has_truth == {"run video", "eval-track"}


def test_opencv_and_ffmpeg_messages_only_with_verbose(tmp_path):
    """A damaged H.264 clip makes FFmpeg complain on every bad frame: not on the user's
    terminal unless --verbose."""
    from mocapcam.commands import DEMO_VIDEO

    data = bytearray(DEMO_VIDEO.read_bytes())
    rng = np.random.default_rng(0)
    for i in rng.integers(len(data) // 3, len(data), size=200):
        data[i] ^= 0xFF
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(bytes(data))
    args = ["run", "video", str(bad), "--no-rerun"]
    quiet, verbose = run_cli(*args), run_cli(*args, "--verbose")
    assert quiet.returncode == 0 and verbose.returncode == 0, quiet.stderr
    # OpenCV's backend prints "FFMPEG", PyAV's lines come as "FFmpeg h264: ..."
    assert "ffmpeg" not in (quiet.stdout + quiet.stderr).lower()
    assert "ffmpeg" in (verbose.stdout + verbose.stderr).lower()  # the damage is real
    assert quiet.stderr.strip().splitlines()[-1].startswith("mocapcam: ")


def test_truncated_video_says_how_many_frames_it_yielded(tmp_path):
    from mocapcam.commands import DEMO_VIDEO

    cut = tmp_path / "cut.mp4"
    cut.write_bytes(DEMO_VIDEO.read_bytes()[:60_000])
    r = run_cli("run", "video", str(cut), "--no-rerun")
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 0, r.stderr
    assert "frames in" in last and "the container announces 360 frames" in last, last


@pytest.mark.parametrize(
    "toml, words",
    [
        ("[background]\nvar_threshold = inf\n", ["background.var_threshold", "finite"]),
        ("[tracker]\nn_particles = 100000000\n", ["tracker.n_particles", "[2, 100000]"]),
        ("[kpca]\nretained_variance = nan\n", ["kpca.retained_variance", "finite"]),
    ],
)
def test_infinite_and_huge_config_values_are_one_line(tmp_path, capsys, toml, words):
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml)
    code = main(["run", "video", "--config", str(cfg), "--no-rerun", "--max-frames", "1"])
    _one_error_line(capsys, code, *words)
    assert code == 2


@pytest.mark.parametrize("bad", [np.array([["a"] * 100] * 3), np.ones((3, 100), complex)])
def test_predict_non_numeric_descriptors_is_one_line(tmp_path, capsys, bad):
    d = tmp_path / "d.npz"
    np.savez(d, descriptors=bad)
    code = main(["predict", "--descriptors", str(d), "--out", str(tmp_path / "p.npz")])
    _one_error_line(capsys, code, "numeric array", str(bad.dtype))
    assert code == 3 and not (tmp_path / "p.npz").exists()


def test_the_command_skips_the_teardown_yet_leaves_every_output_complete(tmp_path):
    """`python -m mocapcam.cli` (and the installed `mocapcam`) end through `cli.entry`,
    which exits without the interpreter's teardown: the recording, the MCAP log and the
    poses must be complete by then, and the exit code is main's."""
    from mcap.reader import make_reader
    from test_rerun_sink import rrd_verify

    rrd, mcap, poses = tmp_path / "o.rrd", tmp_path / "o.mcap", tmp_path / "o.npz"
    r = run_cli(
        "run", "video", "--max-frames", "12", "--out", str(rrd), "--mcap-out", str(mcap),
        "--poses-out", str(poses), "--quiet",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert rrd_verify(rrd).returncode == 0
    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count > 12
    with np.load(poses) as z:
        assert len(z["frame"]) == 12
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.mcap", "o.npz", "o.rrd"]
    bad = run_cli("run", "video", str(tmp_path / "nope.mp4"), "--no-rerun")
    assert bad.returncode == 3 and bad.stderr.strip().startswith("mocapcam: error:")
    assert len(bad.stderr.strip().splitlines()) == 1


def test_stdout_stream_whose_reader_closes_early_is_one_line():
    """`--stdout | head -c 1000`: the reader closes the pipe; one line and the output
    error's exit code, not Rerun's RuntimeError ("File-writer thread shut down
    prematurely") and its traceback."""
    cmd = [sys.executable, "-m", "mocapcam.cli", "run", "video", "--max-frames", "30"]
    cmd += ["--stdout", "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert len(p.stdout.read(1000)) == 1000
    p.stdout.close()
    err = p.stderr.read().decode()
    code = p.wait(timeout=600)
    assert code == 4, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mocapcam: error: standard output"), err


def test_stdout_stream_through_a_pipe_is_a_recording(tmp_path):
    """`--stdout | rerun -`: what comes through the pipe is a whole RRD stream."""
    from test_rerun_sink import rrd_verify

    cmd = [sys.executable, "-m", "mocapcam.cli", "run", "video", "--max-frames", "12"]
    p = subprocess.run(cmd + ["--stdout", "--quiet"], capture_output=True, timeout=300, check=False)
    assert p.returncode == 0 and not p.stderr, p.stderr
    (tmp_path / "piped.rrd").write_bytes(p.stdout)
    assert rrd_verify(tmp_path / "piped.rrd").returncode == 0


def _closing(fd: int):
    """preexec_fn: the child starts with descriptor fd closed (`>&-`, `2>&-`)."""
    return lambda: os.close(fd)


def test_closed_standard_streams_keep_the_exit_codes(tmp_path):
    """`--stdout >&-` is an output error in one line (the stream must not go to whatever
    file later takes descriptor 1); with standard error closed, a bad input still exits 3
    and a good run 0 (the error line has nowhere to go: it must not turn into exit 1)."""
    base = [sys.executable, "-m", "mocapcam.cli", "run", "video"]
    p = subprocess.run(
        [*base, "--max-frames", "5", "--stdout"],
        stderr=subprocess.PIPE, preexec_fn=_closing(1), timeout=300, check=False, cwd=tmp_path,
    )  # fmt: skip
    err = p.stderr.decode().strip()
    assert (
        p.returncode == 4
        and err == "mocapcam: error: standard output: is closed (nothing to write the stream to)"
    ), err
    for args, code in (([str(tmp_path / "nope.mp4")], 3), (["--max-frames", "5", "--no-rerun"], 0)):
        p = subprocess.run(
            base + args, stdout=subprocess.DEVNULL, preexec_fn=_closing(2), timeout=300,
            check=False, cwd=tmp_path,
        )  # fmt: skip
        assert p.returncode == code, args


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_stdout_on_a_full_disk_is_one_line():
    """`--stdout > /dev/full` (every write fails with ENOSPC): one line and the output
    error's exit code. Rerun's own stdout sink hung there for ever (its writer thread
    died on the first write and the call waited for it)."""
    cmd = [sys.executable, "-m", "mocapcam.cli", "run", "video", "--max-frames", "30"]
    with open("/dev/full", "wb") as full:
        p = subprocess.run(
            cmd + ["--stdout"], stdout=full, stderr=subprocess.PIPE, timeout=300, check=False
        )
    err = p.stderr.decode().strip()
    assert p.returncode == 4, err
    want = "mocapcam: error: standard output: cannot be written (No space left on device"
    assert len(err.splitlines()) == 1 and err.startswith(want), err


def test_ctrl_c_inside_a_compiled_kernel_is_an_interrupt(monkeypatch, capsys):
    """Ctrl-C while a numba kernel calls back into Python reaches us as a SystemError
    caused by the KeyboardInterrupt (seen in CI, on a kernel's first call): exit 130 with
    one line, as any Ctrl-C; another SystemError stays an error."""
    from mocapcam import commands
    from mocapcam.cli import main

    def interrupted(args, depth):
        # numba wraps it once per compiled frame between the callback and the caller
        # (CI saw two: the unpickle callback, then the kernel's dispatcher)
        try:
            if depth == 1:
                raise KeyboardInterrupt
            interrupted(args, depth - 1)
        except (KeyboardInterrupt, SystemError) as e:
            raise SystemError("returned a result with an exception set") from e

    for depth in (1, 2, 3):
        monkeypatch.setattr(commands, "cmd_run", lambda args, d=depth: interrupted(args, d))
        assert main(["run", "video", "--no-rerun"]) == 130
        assert capsys.readouterr().err.strip() == "mocapcam: interrupted"

    def broken(args):
        raise SystemError("something else")

    monkeypatch.setattr(commands, "cmd_run", broken)
    with pytest.raises(SystemError):
        main(["run", "video", "--no-rerun"])
