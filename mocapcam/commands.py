"""Implementations of the `mocapcam` subcommands (argument parsing lives in cli.py)."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import TYPE_CHECKING

from .atomic import check_outputs, hold_locks, write_atomically
from .config import DEFAULT_MOCAP, Config, load_config
from .errors import InputError, UsageError
from .model import PoseModel

if TYPE_CHECKING:
    from .export import ExportOptions
    from .run import RunOutputs

log = logging.getLogger("mocapcam")

_T0 = __import__("time").perf_counter()
DEMO_VIDEO = Path(__file__).resolve().parent / "data" / "demo.mp4"
DEMO_TRUTH = Path(__file__).resolve().parent / "data" / "demo_truth.npz"


def _config(args: argparse.Namespace) -> Config:
    """The config file (default configs/default.toml); `--seed` sets every section's seed."""
    cfg = load_config(getattr(args, "config", None))
    seed = getattr(args, "seed", None)
    return cfg.with_seed(seed) if seed is not None else cfg


def _seed(args: argparse.Namespace, cfg: Config) -> int:
    """The seed of dataset rendering and dynamics ([train] seed; `--seed` sets them all)."""
    return int(cfg.train.seed)


# ------------------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    from .api import run_with_exports

    if args.source == "video":
        if _is_batch(args):
            return cmd_batch(args)
        args.path = args.path[0] if args.path else None
    cfg = _config(args)
    spec, truth = _run_input(args)
    outputs = _run_outputs(args, cfg, spec)
    _sigterm_as_interrupt()
    run = run_with_exports(
        args.source,
        spec,
        exports={k: getattr(args, f"{k}_out") for k in ("bvh", "csv", "trc", "c3d")},
        export_options=export_options(args),
        fps=args.fps,
        model=args.model,
        cfg=cfg,
        outputs=outputs,
        truth=truth,
        topic=getattr(args, "topic", None),
        max_frames=args.max_frames,
        inputs=[args.config],
        progress=not args.quiet,
    )
    summary = run.summary
    log.info("%s", _closing_line(summary, args.max_frames))
    if run.export is not None:
        from .export import summary_line

        log.info("mocapcam: %s", summary_line(run.export))
    return 0


# ----------------------------------------------------------------------------------- batch
def _is_batch(args: argparse.Namespace) -> bool:
    """Several inputs, a folder, or any batch option -> a batch run."""
    paths = args.path or []
    return (
        len(paths) > 1
        or any(Path(p).is_dir() for p in paths)
        or args.out_dir is not None
        or args.jobs != 1
        or args.engine != "local"
        or args.cluster is not None
    )


def cmd_batch(args: argparse.Namespace) -> int:
    """`run video A.mp4 B.mp4 DIR/ --out-dir OUT`: one stream per file (mocapcam/batch.py)."""
    import time

    from . import batch

    single = {
        "--out": args.out,
        "--mcap-out": args.mcap_out,
        "--poses-out": args.poses_out,
        "--truth": args.truth,
        "--connect": args.connect,
        "--spawn": args.spawn or None,
        "--serve": args.serve or None,
        **{f"--{k}-out": getattr(args, f"{k}_out") for k in ("bvh", "csv", "trc", "c3d")},
    }
    given = [k for k, v in single.items() if v]
    if given:
        raise UsageError(
            f"{given[0]} names one run's output: a batch names its outputs by --out-dir and "
            "--formats"
        )
    if not args.path:
        raise UsageError("a batch needs input files or folders")
    cfg = _config(args)
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    if args.no_rerun and "rrd" in formats:
        formats.remove("rrd")
    inputs = batch.expand_inputs(args.path, "video")
    jobs = batch.plan(
        inputs,
        args.out_dir or Path(cfg.run.recordings_dir),
        formats,
        force=args.force,
        model=args.model,
        config=args.config,
        seed=args.seed,
        max_frames=args.max_frames,
        fps=args.fps,
        export=export_options(args),
    )
    t0 = time.perf_counter()

    def report(r: batch.JobResult) -> None:
        log.info("mocapcam: %s %s%s", r.status, r.input, f": {r.error}" if r.error else "")

    results = batch.run_batch(jobs, args.engine, args.jobs, args.cluster, on_result=report)
    log.warning("%s", batch.format_table(results, time.perf_counter() - t0))
    return batch.exit_code(results)


def _run_input(args: argparse.Namespace) -> tuple[str | None, Path | None]:
    """The source spec and ground truth (the embedded demo clip and its truth by default)."""
    truth = getattr(args, "truth", None)
    if args.source == "video" and args.path is None:
        return str(DEMO_VIDEO), truth or DEMO_TRUTH
    if args.max_frames is not None and args.max_frames < 1:
        raise UsageError(f"--max-frames must be >= 1, got {args.max_frames}")
    return args.path, truth


def _run_outputs(args: argparse.Namespace, cfg: Config, spec: str | None) -> RunOutputs:
    """--out / viewers / --mcap-out / --poses-out; the default recordings/<stem>.rrd."""
    from .run import RunOutputs

    viewers = args.connect or args.spawn or args.serve or args.stdout
    rrd = args.out
    if rrd is None and not viewers and not args.no_rerun:
        stem = f"camera{spec or 0}" if args.source == "camera" else Path(str(spec)).stem
        rrd = Path(cfg.run.recordings_dir) / f"{stem}.rrd"
    if args.no_rerun and (args.out or viewers):
        raise UsageError(
            "--no-rerun cannot be combined with --out, --connect, --spawn, --serve or --stdout"
        )
    return RunOutputs(
        rrd=rrd,
        mcap=args.mcap_out,
        poses=args.poses_out,
        connect=args.connect,
        spawn=args.spawn,
        serve=args.serve,
        bind=args.bind,
        stdout=args.stdout,
        rerun=not args.no_rerun,
    )


def _closing_line(s, max_frames: int | None) -> str:
    """ "mocapcam: 401 frames in 20.1 s (19.9 fps), tracked 83%; recording recordings/x.rrd"."""
    msg = (
        f"mocapcam: {s.frames} frames in {s.elapsed_s:.1f} s ({s.fps:.1f} fps), "
        f"tracked {100 * s.tracked_fraction:.0f}%"
    )
    if s.skipped:
        msg += f", {s.skipped} corrupt frames skipped"
    seen = s.frames + s.skipped
    if s.announced and seen < s.announced and not (max_frames and s.frames >= max_frames):
        msg += f"; the container announces {s.announced} frames (truncated or damaged?)"
    names = {"--out": "recording", "--mcap-out": "MCAP", "--poses-out": "poses"}
    for label, path in s.outputs.items():
        msg += f"; {names.get(label, label.removeprefix('--'))} {path}"
    return msg


def _sigterm_as_interrupt() -> None:
    """`kill` ends a run like Ctrl-C, so the recording gets its footer."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not in the main thread
        pass


# ---------------------------------------------------------------------------------- export
def export_options(args: argparse.Namespace) -> ExportOptions:
    from .export import ExportOptions

    return ExportOptions(gaps=args.gaps, fov_deg=args.fov, units=args.bvh_units)


def cmd_export(args: argparse.Namespace) -> int:
    from .export import PoseTrack, export_track, summary_line

    outs = {k: getattr(args, f"{k}_out") for k in ("bvh", "csv", "trc", "c3d")}
    if not any(outs.values()):
        raise InputError("nothing to export: give --bvh-out, --csv-out, --trc-out or --c3d-out")
    labelled = {f"--{k}-out": v for k, v in outs.items()}
    check_outputs(labelled, [args.poses, args.model])
    with hold_locks(labelled):  # a second export to the same file is refused at once
        space = PoseModel.load(args.model).pose_space if args.model is not None else None
        track = PoseTrack.load(args.poses, space=space)
        summary = export_track(track, **outs, options=export_options(args))
    log.info("mocapcam: %s", summary_line(summary))
    return 0


# ---------------------------------------------------------------------------- training side
def cmd_synth(args: argparse.Namespace) -> int:
    from .synth import build_dataset

    cfg = _config(args)
    build_dataset(args.mocap, args.out, cfg=cfg.synth, seed=_seed(args, cfg), progress=True)
    log.info("mocapcam: dataset written to %s", args.out)
    return 0


def default_video_clips() -> list[Path]:
    """Bandai walks held out of training (test B's clips): the person walks across and back."""
    clips = sorted(DEFAULT_MOCAP.glob("dataset-1_walk*_proud_*.bvh"))
    if not clips:
        raise InputError(f"no default walk clips in {DEFAULT_MOCAP}: give --mocap FILES")
    return clips


def cmd_synth_video(args: argparse.Namespace) -> int:
    from .config import replace
    from .model import BUNDLED_MODEL
    from .synth import make_synth_video

    cfg = _config(args)
    out = Path(args.out)
    if out.suffix.lower() != ".mp4":
        raise UsageError(f"--out must be an .mp4 file, got {out}")
    truth = out.with_suffix(".npz")
    check_outputs({"--out": out, "ground truth": truth}, [*(args.mocap or []), args.model])
    vcfg = cfg.synth_video
    if args.seconds is not None:
        vcfg = replace(vcfg, "synth_video", duration_s=args.seconds)
    # Pose vectors in the model's own pose space, so eval-track compares like with like.
    model_path = args.model or (BUNDLED_MODEL if BUNDLED_MODEL.is_file() else None)
    space = PoseModel.load(model_path).pose_space if model_path is not None else None
    clips = args.mocap or default_video_clips()
    make_synth_video(clips, out, truth, cfg=vcfg, seed=_seed(args, cfg), pose_space=space)
    log.info("mocapcam: wrote %s and %s", out, truth)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from . import train
    from .batch import use_engine

    check_outputs({"--out": args.out}, [args.descriptors, args.config])
    cfg = _config(args)
    seed = _seed(args, cfg)
    with use_engine(args.engine, args.jobs, args.cluster):  # rendering and descriptors
        if args.descriptors is not None:
            model = train.train_from_descriptors(args.descriptors, cfg, seed)
        elif args.dataset is not None:
            model = train.train_from_dataset(args.dataset, cfg, seed)
        else:
            model = train.train_from_mocap(args.mocap or DEFAULT_MOCAP, cfg, seed)
    write_atomically(args.out, model.save)
    import resource
    import time

    t = model.metadata.get("timing", {})
    n = model.metadata.get("training_data", {}).get("n")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    steps = ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in t.items())
    log.info(
        f"mocapcam: model written to {args.out} ({Path(args.out).stat().st_size / 1e6:.1f} MB); "
        f"{n} training pairs; {steps}; wall {time.perf_counter() - _T0:.0f} s; "
        f"peak RSS {rss:.0f} MB"
    )
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from .predict import predict

    check_outputs({"--out": args.out}, [args.model, args.descriptors, args.input])
    arrays = predict(
        PoseModel.load(args.model),
        masks_dir=args.input,
        descriptors=args.descriptors,
        top_k=args.top_k,
    )
    write_atomically(args.out, lambda p: _savez(p, arrays))
    log.info("mocapcam: %d predictions written to %s", len(arrays["names"]), args.out)
    return 0


def _savez(path: Path, arrays: dict) -> None:
    """np.savez_compressed to exactly `path` (no .npz appended to a partial name)."""
    import numpy as np

    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)


def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_model, format_table

    check_outputs({"--out": args.out}, [args.model, args.config])
    cfg = _config(args)
    report = evaluate_model(
        args.model,
        args.dataset,
        cfg,
        seed=_seed(args, cfg),
        mocap_dir=args.mocap,
        ablations=not args.no_ablations,
    )
    print(format_table(report))
    if args.out:
        write_atomically(args.out, lambda p: p.write_text(json.dumps(report, indent=2)))
    return 0


def cmd_eval_track(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_tracking, format_tracking

    cfg = _config(args)
    video = args.video or DEMO_VIDEO
    truth = args.truth or (DEMO_TRUTH if args.video is None else Path(video).with_suffix(".npz"))
    prefix = Path(args.out)
    outs = {"--out (csv)": prefix.with_suffix(".csv"), "--out (png)": prefix.with_suffix(".png")}
    check_outputs(outs, [video, truth, args.model, args.config])
    with hold_locks(outs):  # written atomically at the end; a second run is refused now
        report = evaluate_tracking(
            video,
            truth,
            args.model,
            cfg,
            out_prefix=prefix,
            threshold_deg=args.threshold,
        )
    print(format_tracking(report))
    return 0


def cmd_eval_background(args: argparse.Namespace) -> int:
    from .conditions import eval_background_report

    if args.out:
        check_outputs({"--out": args.out}, [args.config, args.cache, args.mocap])
    text = eval_background_report(
        args.mocap,
        args.condition,
        _config(args).background,
        encode=not args.no_encode,
        cache=args.cache,
        prime=not args.live,
    )
    print(text)
    if args.out:
        write_atomically(args.out, lambda p: p.write_text(text + "\n"))
    return 0


def cmd_eval_directions(args: argparse.Namespace) -> int:
    from .directions import evaluate_directions, format_directions, write_json

    if args.out is not None:
        check_outputs({"--out": args.out}, [args.config, args.model, args.clips])
    cfg = _config(args)
    report = evaluate_directions(
        args.clips,
        args.mocap,
        args.model,
        cfg,
        seed=_seed(args, cfg),
        tracker_from=args.tracker_from,
        only=args.only,
        reuse_observations="any" if args.reuse_cached else True,
        suite=args.suite,
        tracker_seeds=args.seeds,
    )
    print(format_directions(report))
    if args.out is not None:
        write_atomically(args.out, lambda p: write_json(report, p))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench, run_long

    if args.long is not None:
        if args.long < 2000:
            raise UsageError(f"--long must be at least 2000 frames, got {args.long}")
        print(run_long(args.video, args.model, args.long))
        return 0
    print(
        run_bench(
            args.video,
            args.model,
            _config(args),
            frames=args.frames,
            command_frames=args.command_frames,
        )
    )
    return 0
