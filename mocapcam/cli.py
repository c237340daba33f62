"""The `mocapcam` command: one subcommand per job (argument parsing; the jobs are in commands.py).

User mistakes (MocapcamError) print one line `mocapcam: error: ...` and exit with the code
of their kind (errors.py, README "Exit codes"); outputs are written under a temporary name
and renamed on success, so nothing half-written is left looking complete.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from . import __version__
from .config import DEFAULT_MOCAP
from .errors import EXIT_INTERRUPTED, EXIT_USAGE, MocapcamError

#: `run` sources: name -> (help, metavar of the positional argument, nargs).
RUN_SOURCES = {
    "video": (
        "video files OpenCV can read, or folders of them (several: a batch; default: the "
        + "embedded demo clip)",
        "PATH",
        "*",
    ),
    "camera": ("a live camera by index (default 0)", "INDEX", "?"),
    "images": ("a folder of image files, in file-name order", "DIR", None),
    "mcap": ("camera images from an MCAP log or rosbag2 MCAP folder", "PATH", None),
}

EPILOG = (
    "exit codes: 0 success, 2 usage or configuration error, 3 bad input (file, stream, "
    "model), 4 an output cannot be written, 5 Rerun viewer unreachable, 130 interrupted"
)


# ------------------------------------------------------------------------ shared options
def _common(p: argparse.ArgumentParser, config: bool = True, seed: bool = True) -> None:
    """--config, --seed, --verbose and --quiet, where they apply."""
    if config:
        p.add_argument(
            "--config",
            type=Path,
            default=None,
            help="pipeline/training config TOML (default: configs/default.toml)",
        )
    if seed:
        p.add_argument("--seed", type=int, default=None, help="random seed (default: [train] seed)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "-v", "--verbose", action="store_true", help="log details (and OpenCV/FFmpeg messages)"
    )
    g.add_argument(
        "-q", "--quiet", action="store_true", help="print nothing but errors (no progress)"
    )


def _model(p: argparse.ArgumentParser, what: str = "model .npz (default: bundled model)") -> None:
    p.add_argument("--model", type=Path, default=None, help=what)


def _subparser(sub: argparse._SubParsersAction, name: str, help: str, description: str):
    return sub.add_parser(name, help=help, description=description, epilog=EPILOG)


def add_export_arguments(p: argparse.ArgumentParser) -> None:
    """--bvh-out / --csv-out / --trc-out / --c3d-out and their options (run and export)."""
    for fmt, what in (
        ("bvh", "BVH animation"),
        ("csv", "CSV of 3D joints"),
        ("trc", "OpenSim TRC markers"),
        ("c3d", "C3D markers (needs ezc3d)"),
    ):
        p.add_argument(f"--{fmt}-out", type=Path, default=None, help=f"write a {what}")
    p.add_argument(
        "--gaps",
        choices=("fill", "split"),
        default="fill",
        help="where the tracker is off: interpolate (marked in CSV) or one BVH take per "
        "tracked stretch (default fill)",
    )
    p.add_argument(
        "--fov", type=float, default=50.0, help="camera's vertical field of view, degrees"
    )
    p.add_argument("--bvh-units", choices=("mm", "cm", "m"), default="cm", help="BVH length unit")


# ------------------------------------------------------------------------------ run
def _add_run(sub: argparse._SubParsersAction) -> None:
    run = _subparser(
        sub,
        "run",
        "run the pipeline on a video, camera, image folder or MCAP log",
        "Run background subtraction, descriptors, the pose model and the tracker over a "
        "stream of frames; write a Rerun recording (and optionally MCAP and a poses .npz).",
    )
    rsub = run.add_subparsers(
        dest="source", metavar="SOURCE", required=True, help="where the frames come from"
    )
    for name, (helptext, metavar, nargs) in RUN_SOURCES.items():
        p = rsub.add_parser(
            name, help=helptext, description=f"Run the pipeline on {helptext}.", epilog=EPILOG
        )
        p.add_argument("path", metavar=metavar, nargs=nargs, default=None, help=helptext)
        if name == "mcap":
            p.add_argument("--topic", default=None, help="image topic (default: the only one)")
        if name == "video":
            p.add_argument(
                "--truth",
                type=Path,
                default=None,
                help="ground-truth .npz of a synth-video clip (logs the error time series)",
            )
        _model(p)
        _common(p)
        _add_run_outputs(p)
        add_export_arguments(p)
        p.add_argument(
            "--fps",
            type=float,
            default=None,
            help="the source's frame rate when it has no timing (an image folder: default 30); "
            "the tracker's dynamics are resampled to the source's rate",
        )
        if name == "video":
            _add_batch(p)
        p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")


def _add_run_outputs(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="Rerun recording to write (default: recordings/<input stem>.rrd)",
    )
    p.add_argument(
        "--connect",
        nargs="?",
        const="rerun+http://127.0.0.1:9876/proxy",
        default=None,
        metavar="URL",
        help="stream to a running Rerun viewer instead of a file",
    )
    p.add_argument("--spawn", action="store_true", help="spawn a Rerun viewer and stream to it")
    p.add_argument(
        "--serve",
        action="store_true",
        help="serve the recording and a Rerun web viewer (prints the URL; serves until Ctrl-C)",
    )
    p.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="address --serve listens on (default 127.0.0.1; 0.0.0.0 opens it to the network)",
    )
    p.add_argument(
        "--stdout",
        action="store_true",
        help="write the Rerun stream to standard output (e.g. `... --stdout | rerun -`)",
    )
    p.add_argument("--no-rerun", action="store_true", help="write no Rerun recording")
    p.add_argument(
        "--mcap-out", type=Path, default=None, help="also write results as Foxglove MCAP"
    )
    p.add_argument(
        "--poses-out",
        type=Path,
        default=None,
        help="write per-frame tracker output (.npz, PRED.npz naming; checkpointed)",
    )


def add_parallel_arguments(p: argparse.ArgumentParser) -> None:
    """--jobs / --engine / --cluster (batch runs and training)."""
    p.add_argument("--jobs", type=int, default=1, help="parallel workers (default 1)")
    p.add_argument(
        "--engine",
        choices=("local", "dask", "ray"),
        default="local",
        help="local processes (default), or a Dask / Ray cluster (`pip install -e '.[cluster]'`)",
    )
    p.add_argument(
        "--cluster",
        default=None,
        metavar="ADDRESS",
        help="scheduler of a running Dask / Ray cluster (default: start a local one of --jobs "
        "workers for the run)",
    )


def _add_batch(p: argparse.ArgumentParser) -> None:
    """Several videos or folders: `run video A.mp4 B.mp4 DIR/ --out-dir OUT`."""
    p.add_argument(
        "--out-dir",
        type=Path,
        default=None,
        help="batch: write every input's outputs here (default: recordings/)",
    )
    p.add_argument(
        "--formats",
        default="rrd,npz",
        help="batch: outputs per input, of rrd,npz,mcap,bvh,csv,trc,c3d (default rrd,npz)",
    )
    p.add_argument(
        "--force", action="store_true", help="batch: redo inputs whose outputs all exist"
    )
    add_parallel_arguments(p)


# ------------------------------------------------------------------------------ export
def _add_export(sub: argparse._SubParsersAction) -> None:
    x = sub.add_parser(
        "export",
        help="BVH / CSV / TRC / C3D from a `run --poses-out` file",
        description="Export the smoothed track of a `mocapcam run ... --poses-out` file: "
        "BVH on the training skeleton (Y up, root on the ground plane), CSV and TRC "
        "(OpenSim, mm) 3D joints, C3D (needs ezc3d).",
    )
    x.add_argument("poses", type=Path, metavar="POSES.npz", help="the `run --poses-out` file")
    add_export_arguments(x)
    x.add_argument(
        "--model", type=Path, default=None, help="model whose skeleton to use (older files)"
    )
    _common(x, config=False, seed=False)


# ------------------------------------------------------------------------------ training side
def _add_synth(sub: argparse._SubParsersAction) -> None:
    s = _subparser(
        sub,
        "synth",
        "render a synthetic silhouette dataset from mocap",
        "Render silhouettes of the body models performing real mocap from random cameras: "
        "splits train / A (unseen characters) / B (unseen clips) / C (subset of train), in "
        "the format of docs/DATASET.md.",
    )
    s.add_argument("--mocap", type=Path, default=DEFAULT_MOCAP, help="folder of BVH or ASF/AMC")
    s.add_argument("--out", type=Path, required=True, help="output dataset folder")
    _common(s)

    v = _subparser(
        sub,
        "synth-video",
        "render a synthetic video with ground truth",
        "A character performs real mocap over a static textured background, walking out of "
        "the picture and back; writes an mp4 and a ground-truth .npz (pose, 3D joints, masks, "
        "presence).",
    )
    v.add_argument(
        "--mocap", type=Path, nargs="*", default=None, help="mocap files (default: Bandai walks)"
    )
    v.add_argument(
        "--out", type=Path, required=True, help="output .mp4 (truth goes beside it as .npz)"
    )
    v.add_argument("--seconds", type=float, default=None, help="clip length cap (0 = all passes)")
    _model(v, "express the ground-truth poses in this model's pose space (default: bundled)")
    _common(v)


def _add_train(sub: argparse._SubParsersAction) -> None:
    t = _subparser(
        sub,
        "train",
        "train a pose model",
        "Train the model end to end (mocap -> synthetic silhouettes -> descriptors -> KPCA "
        "-> regressor, + tracker dynamics), from an existing dataset folder, or from "
        "precomputed arrays (--descriptors).",
    )
    g = t.add_mutually_exclusive_group()
    g.add_argument("--mocap", type=Path, default=None, help="folder of BVH or ASF/AMC files")
    g.add_argument("--dataset", type=Path, default=None, help="dataset folder of `mocapcam synth`")
    g.add_argument(
        "--descriptors",
        type=Path,
        default=None,
        help=".npz with `descriptors` (N, D) non-negative histograms and `poses` (N, P)",
    )
    t.add_argument("--out", type=Path, required=True, help="model .npz to write")
    add_parallel_arguments(t)
    _common(t)


def _add_predict(sub: argparse._SubParsersAction) -> None:
    pr = _subparser(
        sub,
        "predict",
        "pose hypotheses for silhouettes or descriptors",
        "Predict the top-K pose hypotheses with probabilities for a folder of binary PNG "
        "masks (person = 255) or a descriptors .npz.",
    )
    _model(pr)
    g = pr.add_mutually_exclusive_group(required=True)
    g.add_argument("--input", type=Path, help="folder of binary PNG masks, sorted by file name")
    g.add_argument("--descriptors", type=Path, help=".npz holding `descriptors` (N, D)")
    pr.add_argument("--out", type=Path, required=True, help="PRED.npz to write")
    pr.add_argument("-k", "--top-k", type=int, default=4, help="hypotheses per input (default 4)")
    _common(pr, config=False, seed=False)


# ------------------------------------------------------------------------------ evaluation
def _add_eval(sub: argparse._SubParsersAction) -> None:
    e = _subparser(
        sub,
        "eval",
        "the paper's Fig. 4 evaluation and baselines",
        "Evaluate a model on test sets A, B, C of a dataset: solution counts, RMS "
        "joint-angle, geodesic and 3D joint errors of the top and best-of-4 solutions, "
        "calibration, beside nearest-neighbour, ridge, kernel ridge and the clustering "
        "ablations.",
    )
    _model(e)
    e.add_argument(
        "--dataset", type=Path, default=None, help="dataset folder (default: render into a cache)"
    )
    e.add_argument(
        "--mocap", type=Path, default=DEFAULT_MOCAP, help="mocap folder for the default dataset"
    )
    e.add_argument("--no-ablations", action="store_true", help="skip retraining the ablations")
    e.add_argument("--out", type=Path, default=None, help="also write the table as JSON")
    _common(e)

    et = _subparser(
        sub,
        "eval-track",
        "tracking evaluation on a synthetic video (Fig. 8)",
        "Run the pipeline on a synth-video clip and compare the tracker, the per-frame top "
        "mode and the smoothed trajectory with the ground truth; writes a per-frame CSV and "
        "a PNG plot (the plot needs matplotlib: pip install 'mocapcam[plots]').",
    )
    et.add_argument(
        "video",
        type=Path,
        nargs="?",
        default=None,
        help="synth-video .mp4 (default: the embedded demo; truth .npz beside it)",
    )
    et.add_argument("--truth", type=Path, default=None, help="ground truth .npz")
    _model(et)
    et.add_argument(
        "--out",
        type=Path,
        default=Path("recordings/eval-track"),
        help="output prefix for .csv and .png",
    )
    et.add_argument(
        "--threshold",
        type=float,
        default=35.0,
        help="recovery: frames from a re-appearance until the tracker's RMS error is "
        "below this many degrees (default 35)",
    )
    _common(et)


def _add_eval_directions(sub: argparse._SubParsersAction) -> None:
    ed = _subparser(
        sub,
        "eval-directions",
        "front/back over a synth-video suite of walking directions",
        "Render (or reuse) a synth-video clip per walking direction (towards, away, "
        "diagonals, sideways, turning; test characters, held-out clips), run the pipeline "
        "and print heading flips, 3D joint error, on/off switches and jumps of the tracker, "
        "the smoothed trajectory and the per-frame top mode.",
    )
    _model(ed)
    ed.add_argument(
        "--clips",
        type=Path,
        default=Path("recordings/directions"),
        help="folder of the suite's clips (rendered when missing)",
    )
    ed.add_argument(
        "--mocap", type=Path, default=DEFAULT_MOCAP, help="Bandai mocap folder for the clips"
    )
    ed.add_argument(
        "--tracker-from",
        type=Path,
        default=None,
        help="evaluate another tracker.py (e.g. `git show REV:mocapcam/tracker.py`) on the "
        "same observations",
    )
    ed.add_argument("--only", nargs="+", default=(), help="clip names to run (default: all)")
    ed.add_argument(
        "--suite",
        choices=("main", "tilt", "heldout", "fresh", "rates", "running"),
        default="main",
        help="main: the 9 clips tuned on; tilt: 5 of main's clips under a camera tilted 15 "
        "degrees down, tuned on; heldout: other directions, characters, camera heights and "
        "a running clip, never tuned on; fresh: a third suite (other characters, CMU and "
        "held-out Bandai clips, bent turning walks); rates: six main-like clips (four "
        "Bandai, two CMU 120 Hz walks) at 24, 25, 30, 50 and 60 fps; running: runs and "
        "dashes towards and away, tuned on (default: main)",
    )
    ed.add_argument(
        "--reuse-cached",
        action="store_true",
        help="reuse the observations cached beside the clips even if the model or the "
        "configuration changed since (compare trackers on the same observations)",
    )
    ed.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=(),
        help="track the same observations once per tracker seed and print the means over "
        "them (the clips are rendered with --seed)",
    )
    ed.add_argument("--out", type=Path, default=None, help="also write the figures as JSON")
    _common(ed)


def _add_eval_background(sub: argparse._SubParsersAction) -> None:
    eb = _subparser(
        sub,
        "eval-background",
        "background-stage IoU per rendered condition (issue 10.1)",
        "Render the condition suite (mocapcam/conditions.py: clothing, walls, shadows, "
        "light, noise, borders, a still start, sizes) and print per condition the mean / "
        "5th-percentile / min IoU, the false-positive rate on empty frames and the stage's "
        "ms per frame.",
    )
    eb.add_argument("--mocap", type=Path, default=DEFAULT_MOCAP, help="folder of Bandai BVH files")
    eb.add_argument("--condition", nargs="*", default=None, help="condition names (default: all)")
    eb.add_argument("--no-encode", action="store_true", help="skip the H.264 round trip")
    eb.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="folder keeping the rendered clips (rendered once, decoded on later runs)",
    )
    eb.add_argument(
        "--live", action="store_true", help="as live input: no background primed from the clip"
    )
    eb.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    _common(eb, seed=False)


def _add_bench(sub: argparse._SubParsersAction) -> None:
    b = _subparser(
        sub,
        "bench",
        "speed of each stage and of the whole pipeline",
        "Decode-only and per-stage / end-to-end frames/s with and without the Rerun sink, "
        "on the shared 720p video and at 480p, one core.",
    )
    b.add_argument("--video", type=Path, default=None, help="video (default: the shared video)")
    _model(b)
    b.add_argument("--frames", type=int, default=400, help="frames per measurement")
    b.add_argument(
        "--command-frames",
        type=int,
        default=2000,
        metavar="N",
        help="also time the whole command on the clip looped to N frames, and its fixed "
        "start-up cost (0 = skip)",
    )
    b.add_argument(
        "--long",
        type=int,
        default=None,
        metavar="N",
        help="instead: flat cost on an N-frame stream (the video looped): ms/frame of the "
        "first and last 1,000 frames and peak RSS against a 1,000-frame run, Rerun sink on",
    )
    _common(b, seed=False)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="mocapcam",
        description="Markerless 3D human motion capture from one static camera "
        "(Agarwal & Triggs 2005: shape-context silhouettes -> mixture of regressors -> "
        "self-initialising Condensation tracker).",
        epilog=EPILOG,
    )
    ap.add_argument("--version", action="version", version=f"mocapcam {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", help="what to do (see below)")
    for add in (
        _add_run,
        _add_export,
        _add_synth,
        _add_train,
        _add_predict,
        _add_eval,
        _add_eval_background,
        _add_bench,
    ):
        add(sub)
    _add_eval_directions(sub)
    return ap


# ------------------------------------------------------------------------------ main
class _StderrHandler(logging.StreamHandler):
    """A StreamHandler on whatever sys.stderr is when a line is written (not the stream of
    the first setup_logging call: the API and tests replace sys.stderr between calls)."""

    @property  # type: ignore[override]
    def stream(self) -> object:
        return sys.stderr

    @stream.setter
    def stream(self, value: object) -> None:  # the base class sets it: always sys.stderr
        pass


def setup_logging(verbose: bool = False, quiet: bool = False) -> None:
    """`mocapcam` log lines on stderr (INFO; DEBUG with --verbose; errors only with --quiet);
    OpenCV's, FFmpeg's and Rerun's own log lines only with --verbose. Must run before cv2
    is imported (the environment variables are read at import)."""
    level = logging.DEBUG if verbose else logging.ERROR if quiet else logging.INFO
    logger = logging.getLogger("mocapcam")
    logger.setLevel(level)
    if not any(getattr(h, "_mocapcam", False) for h in logger.handlers):
        h = _StderrHandler()
        h.setFormatter(logging.Formatter("%(message)s"))
        h._mocapcam = True  # type: ignore[attr-defined]
        logger.addHandler(h)
        logger.propagate = False
    env = {
        "OPENCV_LOG_LEVEL": "INFO" if verbose else "ERROR",
        "OPENCV_FFMPEG_LOGLEVEL": "24" if verbose else "-8",  # AV_LOG_WARNING / AV_LOG_QUIET
        "RUST_LOG": "info" if verbose else "off",
    }
    for k, v in env.items():  # --verbose wins over the environment; otherwise it wins
        if verbose:
            os.environ[k] = v
        else:
            os.environ.setdefault(k, v)
    if "cv2" in sys.modules:  # already imported (tests, the API): set its level directly
        from cv2.utils import logging as cvlog

        cvlog.setLogLevel(cvlog.LOG_LEVEL_INFO if verbose else cvlog.LOG_LEVEL_ERROR)


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return EXIT_USAGE
    setup_logging(getattr(args, "verbose", False), getattr(args, "quiet", False))
    if args.command in ("run", "bench", "eval-track", "eval-directions", "predict"):
        # Per-frame work is many small matrix products: BLAS threads only add contention
        # (set before NumPy is first imported; an explicit user setting wins).
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    try:
        from . import commands

        return int(getattr(commands, "cmd_" + args.command.replace("-", "_"))(args) or 0)
    except MocapcamError as e:
        _say(f"mocapcam: error: {e}")
        return e.exit_code
    except KeyboardInterrupt:
        _say("mocapcam: interrupted")
        return EXIT_INTERRUPTED
    except SystemError as e:
        # Ctrl-C while a compiled kernel was calling back into Python (numba unpickling
        # a constant on a kernel's first call): numba reports the KeyboardInterrupt as
        # a SystemError "returned a result with an exception set", caused by it
        # (one SystemError per compiled frame between the callback and us: walk the chain)
        if _caused_by_interrupt(e):
            _say("mocapcam: interrupted")
            return EXIT_INTERRUPTED
        raise
    except BrokenPipeError:
        return 1


def _say(line: str) -> None:
    """The one line of an error or an interrupt, on standard error; nothing when that is
    closed (`2>&-`: None, or writes fail), so that the exit code still tells. Never to
    standard output (print's file=None would go there: a `--stdout` stream)."""
    if sys.stderr is None:
        return
    try:
        print(line, file=sys.stderr)
    except (OSError, ValueError):
        pass


def _caused_by_interrupt(error: BaseException) -> bool:
    """Whether a KeyboardInterrupt is somewhere in `error`'s cause/context chain."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, KeyboardInterrupt):
            return True
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    return False


def entry() -> None:
    """The `mocapcam` command: `main`, then the process ends without the interpreter's
    teardown.

    By the time `main` returns every output is complete and renamed into place (the
    sinks flush and close their files and connections, `--poses-out` is written, the
    lock files are gone), so the teardown has nothing left to do for the user, yet it
    costs about 0.4 s of CPU on every run (freeing numba's compiled code and LLVM,
    stopping Rerun's threads): a fifth of a short run's start-up and shutdown. `main`
    itself returns normally, for tests and the API."""
    import logging

    code = main()
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        if stream is None:  # closed when the process started (`>&-`)
            continue
        try:
            stream.flush()
        except (OSError, ValueError):  # closed pipe: nothing more can be written
            pass
    os._exit(code)


if __name__ == "__main__":
    entry()
