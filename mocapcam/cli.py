"""The `mocapcam` command: one subcommand per job.

User mistakes (MocapcamError) print one line `mocapcam: error: ...` and exit non-zero;
nothing half-written is left behind (writers go through a temporary file and rename).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from . import __version__
from .errors import MocapcamError

DEFAULT_MOCAP = (
    Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "mocap" / "bandai-1"
)


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        help="pipeline/training config TOML (default: configs/default.toml)",
    )


def _add_seed(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=None, help="random seed (default: from config)")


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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="mocapcam",
        description="Markerless 3D human motion capture from one static camera "
        "(Agarwal & Triggs 2005: shape-context silhouettes -> mixture of regressors -> "
        "self-initialising Condensation tracker).",
    )
    ap.add_argument("--version", action="version", version=f"mocapcam {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")

    # --- run ---------------------------------------------------------------------------
    run = sub.add_parser(
        "run",
        help="run the pipeline on a video, camera, image folder or MCAP log",
        description="Run background subtraction, descriptors, the mixture of "
        "regressors and the tracker over a stream of frames; write a Rerun "
        "recording (and optionally MCAP and a poses .npz).",
    )
    rsub = run.add_subparsers(dest="source", metavar="SOURCE", required=True)
    specs = {
        "video": ("a video file OpenCV can read (default: the embedded demo clip)", "PATH", "?"),
        "camera": ("a live camera by index (default 0)", "INDEX", "?"),
        "images": ("a folder of image files, in file-name order", "DIR", None),
        "mcap": ("camera images from an MCAP log or rosbag2 MCAP folder", "PATH", None),
    }
    for name, (helptext, metavar, nargs) in specs.items():
        p = rsub.add_parser(name, help=helptext, description=f"Run the pipeline on {helptext}.")
        p.add_argument("path", metavar=metavar, nargs=nargs, default=None)
        if name == "mcap":
            p.add_argument("--topic", default=None, help="image topic (default: the only one)")
        p.add_argument(
            "--model", type=Path, default=None, help="model .npz (default: bundled model)"
        )
        _add_config(p)
        _add_seed(p)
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
            "--serve", action="store_true", help="serve a Rerun web viewer and stream to it"
        )
        p.add_argument("--no-rerun", action="store_true", help="write no Rerun recording")
        p.add_argument(
            "--mcap-out", type=Path, default=None, help="also write results as Foxglove MCAP"
        )
        p.add_argument(
            "--poses-out",
            type=Path,
            default=None,
            help="write per-frame tracker output (.npz, PRED.npz naming)",
        )
        p.add_argument(
            "--truth",
            type=Path,
            default=None,
            help="ground-truth .npz from synth-video (logs the error time series)",
        )
        p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
        p.add_argument("--quiet", action="store_true", help="no progress bar")

    # --- export (issue 12.1) -------------------------------------------------------------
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

    # --- training side -----------------------------------------------------------------
    s = sub.add_parser(
        "synth",
        help="render a synthetic silhouette dataset from mocap",
        description="Render silhouettes of the body models performing real mocap "
        "from random cameras: splits train / A (unseen characters) / B (unseen "
        "clips) / C (subset of train), in the format of docs/DATASET.md.",
    )
    s.add_argument(
        "--mocap", type=Path, default=DEFAULT_MOCAP, help="folder of BVH or ASF/AMC files"
    )
    s.add_argument("--out", type=Path, required=True, help="output dataset folder")
    _add_config(s)
    _add_seed(s)

    v = sub.add_parser(
        "synth-video",
        help="render a synthetic video with ground truth",
        description="A character performs real mocap over a static textured "
        "background, walking out of the picture and back; writes an mp4 and a "
        "ground-truth .npz (pose, 3D joints, masks, presence).",
    )
    v.add_argument(
        "--mocap",
        type=Path,
        nargs="*",
        default=None,
        help="mocap files to perform (default: Bandai walks)",
    )
    v.add_argument(
        "--out", type=Path, required=True, help="output .mp4 (truth goes beside it as .npz)"
    )
    v.add_argument("--seconds", type=float, default=None, help="clip length cap (0 = all passes)")
    v.add_argument(
        "--model",
        type=Path,
        default=None,
        help="express the ground-truth poses in this model's pose space (default: bundled)",
    )
    _add_config(v)
    _add_seed(v)

    t = sub.add_parser(
        "train",
        help="train a pose model",
        description="Train the model end to end (mocap -> synthetic silhouettes "
        "-> descriptors -> KPCA -> mixture of regressors, + tracker dynamics), from "
        "an existing dataset folder, or from precomputed arrays (--descriptors).",
    )
    g = t.add_mutually_exclusive_group()
    g.add_argument("--mocap", type=Path, default=None, help="folder of BVH or ASF/AMC files")
    g.add_argument(
        "--dataset", type=Path, default=None, help="dataset folder made by `mocapcam synth`"
    )
    g.add_argument(
        "--descriptors",
        type=Path,
        default=None,
        help=".npz with `descriptors` (N, D) non-negative histograms and `poses` (N, P)",
    )
    t.add_argument("--out", type=Path, required=True, help="model .npz to write")
    _add_config(t)
    _add_seed(t)

    pr = sub.add_parser(
        "predict",
        help="pose hypotheses for silhouettes or descriptors",
        description="Predict the top-K pose hypotheses with probabilities for a "
        "folder of binary PNG masks (person = 255) or a descriptors .npz.",
    )
    pr.add_argument("--model", type=Path, default=None, help="model .npz (default: bundled model)")
    g = pr.add_mutually_exclusive_group(required=True)
    g.add_argument("--input", type=Path, help="folder of binary PNG masks, sorted by file name")
    g.add_argument("--descriptors", type=Path, help=".npz holding `descriptors` (N, D)")
    pr.add_argument("--out", type=Path, required=True, help="PRED.npz to write")
    pr.add_argument("-k", "--top-k", type=int, default=4, help="hypotheses per input (default 4)")

    e = sub.add_parser(
        "eval",
        help="the paper's Fig. 4 evaluation and baselines",
        description="Evaluate a model on test sets A, B, C of a dataset: solution "
        "counts, RMS joint-angle, geodesic and 3D joint errors of the top and best-"
        "of-4 solutions, calibration, beside nearest-neighbour, ridge, kernel ridge "
        "and the clustering ablations.",
    )
    e.add_argument("--model", type=Path, default=None, help="model .npz (default: bundled model)")
    e.add_argument(
        "--dataset",
        type=Path,
        default=None,
        help="dataset folder (default: render the default one into a cache)",
    )
    e.add_argument(
        "--mocap", type=Path, default=DEFAULT_MOCAP, help="mocap folder for the default dataset"
    )
    e.add_argument("--no-ablations", action="store_true", help="skip retraining the ablations")
    e.add_argument("--out", type=Path, default=None, help="also write the table as JSON")
    _add_config(e)
    _add_seed(e)

    et = sub.add_parser(
        "eval-track",
        help="tracking evaluation on a synthetic video (Fig. 8)",
        description="Run the pipeline on a synth-video clip and compare the "
        "tracker, the per-frame top mode and the smoothed trajectory with the "
        "ground truth; writes a per-frame CSV and a PNG plot.",
    )
    et.add_argument(
        "video",
        type=Path,
        nargs="?",
        default=None,
        help="synth-video .mp4 (default: the embedded demo; truth .npz beside it)",
    )
    et.add_argument("--truth", type=Path, default=None, help="ground truth .npz")
    et.add_argument("--model", type=Path, default=None, help="model .npz (default: bundled model)")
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
    _add_config(et)
    _add_seed(et)

    b = sub.add_parser(
        "bench",
        help="speed of each stage and of the whole pipeline",
        description="Decode-only and per-stage / end-to-end frames/s with and "
        "without the Rerun sink, on the shared 720p video and at 480p, one core.",
    )
    b.add_argument(
        "--video", type=Path, default=None, help="video (default: the shared real video)"
    )
    b.add_argument("--model", type=Path, default=None)
    b.add_argument("--frames", type=int, default=400, help="frames per measurement")
    _add_config(b)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 2
    if args.command in ("run", "bench", "eval-track", "predict"):
        # Per-frame work is many small matrix products: BLAS threads only add contention
        # (set before NumPy is first imported; an explicit user setting wins).
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    try:
        from . import commands

        return int(getattr(commands, "cmd_" + args.command.replace("-", "_"))(args) or 0)
    except MocapcamError as e:
        print(f"mocapcam: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("mocapcam: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1


if __name__ == "__main__":
    sys.exit(main())
