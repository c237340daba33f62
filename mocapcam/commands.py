"""Implementations of the `mocapcam` subcommands (argument parsing lives in cli.py)."""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .config import Config, load_config
from .errors import InputError
from .model import PoseModel, atomic_savez

_T0 = __import__("time").perf_counter()
DEMO_VIDEO = Path(__file__).resolve().parent / "data" / "demo.mp4"
DEMO_TRUTH = Path(__file__).resolve().parent / "data" / "demo_truth.npz"


def _config(args: argparse.Namespace) -> Config:
    return load_config(getattr(args, "config", None))


def _seed(args: argparse.Namespace, cfg: Config) -> int:
    s = getattr(args, "seed", None)
    return int(s) if s is not None else int(cfg.train.seed)


def _progress(total: int | None, desc: str, quiet: bool = False):
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="frame",
        disable=quiet or not sys.stderr.isatty(),
        dynamic_ncols=True,
    )


# ------------------------------------------------------------------------------------- run
def cmd_run(args: argparse.Namespace) -> int:
    from .output import PosesWriter
    from .pipeline import Pipeline
    from .sources import open_source

    cfg = _config(args)
    seed = _seed(args, cfg)
    spec = args.path
    truth = args.truth
    if args.source == "video" and spec is None:
        spec = str(DEMO_VIDEO)
        truth = truth or DEMO_TRUTH
    if args.source == "camera":
        spec = int(spec) if spec is not None else 0
    source = open_source(args.source, spec, topic=getattr(args, "topic", None))
    model = PoseModel.load(args.model)
    pipeline = Pipeline(model, cfg, seed=seed)
    truth_data = _load_truth(truth, model) if truth else None

    stem = Path(str(spec)).stem if args.source != "camera" else f"camera{spec}"
    frames = iter(source)
    first = next(frames, None)  # the first frame gives the image size for the sinks
    if first is None:
        raise InputError(f"no frames in {spec}")
    frame_size = (first.image.shape[1], first.image.shape[0])
    frames = itertools.chain([first], frames)
    rrd_out = None
    sinks: list[Any] = []
    poses = None
    ok = False
    _sigterm_as_interrupt()
    try:
        if not args.no_rerun:
            from .sinks.rerun_sink import RerunSink, open_recording

            rrd_out = args.out
            if rrd_out is None and not (args.connect or args.spawn or args.serve):
                rrd_out = Path(cfg.run.recordings_dir) / f"{stem}.rrd"
            rec = open_recording(
                "mocapcam",
                out_path=rrd_out,
                connect=args.connect,
                spawn=args.spawn,
                serve=args.serve,
            )
            sinks.append(
                RerunSink(
                    rec,
                    joint_names=_joint_names(model),
                    parents=_parents(model),
                    video_path=str(spec) if args.source == "video" else None,
                    frame_size=frame_size,
                )
            )
        if args.mcap_out:
            from .sinks.mcap_sink import McapSink

            sinks.append(
                McapSink(args.mcap_out, joint_names=_joint_names(model), parents=_parents(model))
            )
        poses = PosesWriter(args.poses_out, model, cfg.run.top_k) if args.poses_out else None
        total = getattr(source, "frame_count", None) or None
        if args.max_frames:
            total = min(total or args.max_frames, args.max_frames)
        with _progress(total, f"mocapcam {stem}", args.quiet) as bar:
            for i, result in enumerate(pipeline.process(frames)):
                if truth_data is not None:
                    result = _with_truth(result, truth_data, model)
                for s in sinks:
                    s.log(result)
                if poses is not None:
                    poses.add(result)
                bar.update(1)
                if args.max_frames and i + 1 >= args.max_frames:
                    break
        if poses is not None:
            poses.close(pipeline.tracker)
        ok = True
    finally:
        # The Rerun file is always closed (it stays a valid recording of the frames so far);
        # an MCAP output is only renamed into place after a complete run.
        for s in sinks:
            if not ok and hasattr(s, "abort"):
                s.abort()
            else:
                s.close()
    n = pipeline.times.frames
    msg = f"mocapcam: {n} frames"
    skipped = getattr(source, "skipped", 0)
    if skipped:
        msg += f", {skipped} corrupt frames skipped"
    if rrd_out is not None:
        msg += f"; recording {rrd_out}"
    if args.mcap_out:
        msg += f"; MCAP {args.mcap_out}"
    if args.poses_out:
        msg += f"; poses {args.poses_out}"
    print(msg, file=sys.stderr)
    return 0


def _sigterm_as_interrupt() -> None:
    """`kill` ends a run like Ctrl-C, so the recording gets its footer."""
    import signal

    def handler(signum, frame):
        raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not in the main thread
        pass


def _joint_names(model: PoseModel) -> tuple[str, ...]:
    return tuple(model.pose_space.joint_names) if model.pose_space is not None else ()


def _parents(model: PoseModel) -> np.ndarray:
    return (
        np.asarray(model.pose_space.parents) if model.pose_space is not None else np.zeros(0, int)
    )


def _load_truth(path: Path, model: PoseModel) -> dict[str, np.ndarray] | None:
    """synth-video ground truth, with its poses re-encoded in the model's pose space."""
    from .model import load_npz
    from .synth import truth_pose_vectors

    truth = load_npz(path, "ground-truth file")
    if model.pose_space is None or "channels" not in truth:
        return None
    x = truth_pose_vectors(truth, model.pose_space)
    euler = np.full((len(x), len(model.pose_space.euler_names)), np.nan)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.any():
        euler[ok] = model.pose_space.euler(x[ok])
    truth["euler_model"] = euler  # once, not per frame
    return truth


def _with_truth(result, truth: dict[str, np.ndarray], model: PoseModel):
    """Attach the RMS joint-angle error of the tracker's (or top mode's) pose to a result."""
    import dataclasses

    from .pose import rms_angle_error_deg

    i = result.frame.index
    if i >= len(truth["euler_model"]) or not bool(truth["presence"][i]):
        return result
    e_true = truth["euler_model"][i][None]
    if result.track is not None and result.track.tracked:
        x_est = result.track.pose[None]
    elif result.estimate is not None:
        x_est = result.estimate.density.means[:1]
    else:
        return result
    sp = model.pose_space
    err = float(rms_angle_error_deg(sp.euler(x_est), e_true)[0])
    return dataclasses.replace(result, truth_error_deg=err)


# ---------------------------------------------------------------------------------- export
def export_options(args: argparse.Namespace) -> Any:
    from .export import ExportOptions

    return ExportOptions(gaps=args.gaps, fov_deg=args.fov, units=args.bvh_units)


def cmd_export(args: argparse.Namespace) -> int:
    from .export import PoseTrack, export_track, summary_line

    outs = {k: getattr(args, f"{k}_out") for k in ("bvh", "csv", "trc", "c3d")}
    if not any(outs.values()):
        raise InputError("nothing to export: give --bvh-out, --csv-out, --trc-out or --c3d-out")
    space = PoseModel.load(args.model).pose_space if args.model is not None else None
    track = PoseTrack.load(args.poses, space=space)
    summary = export_track(track, **outs, options=export_options(args))
    print(f"mocapcam: {summary_line(summary)}", file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------- training side
def cmd_synth(args: argparse.Namespace) -> int:
    from .synth import build_dataset

    cfg = _config(args)
    build_dataset(args.mocap, args.out, cfg=cfg.synth, seed=_seed(args, cfg), progress=True)
    print(f"mocapcam: dataset written to {args.out}", file=sys.stderr)
    return 0


def default_video_clips() -> list[Path]:
    """Bandai walks held out of training (test B's clips): the person walks across and back."""
    from .cli import DEFAULT_MOCAP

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
        raise InputError(f"--out must be an .mp4 file, got {out}")
    truth = out.with_suffix(".npz")
    vcfg = cfg.synth_video
    if args.seconds is not None:
        vcfg = replace(vcfg, "synth_video", duration_s=args.seconds)
    # Pose vectors in the model's own pose space, so eval-track compares like with like.
    model_path = args.model or (BUNDLED_MODEL if BUNDLED_MODEL.is_file() else None)
    space = PoseModel.load(model_path).pose_space if model_path is not None else None
    clips = args.mocap or default_video_clips()
    make_synth_video(clips, out, truth, cfg=vcfg, seed=_seed(args, cfg), pose_space=space)
    print(f"mocapcam: wrote {out} and {truth}", file=sys.stderr)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from . import train

    cfg = _config(args)
    seed = _seed(args, cfg)
    if args.descriptors is not None:
        model = train.train_from_descriptors(args.descriptors, cfg, seed)
    elif args.dataset is not None:
        model = train.train_from_dataset(args.dataset, cfg, seed)
    else:
        from .cli import DEFAULT_MOCAP

        model = train.train_from_mocap(args.mocap or DEFAULT_MOCAP, cfg, seed)
    model.save(args.out)
    import resource
    import time

    t = model.metadata.get("timing", {})
    n = model.metadata.get("training_data", {}).get("n")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    steps = ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in t.items())
    print(
        f"mocapcam: model written to {args.out} ({Path(args.out).stat().st_size / 1e6:.1f} MB); "
        f"{n} training pairs; {steps}; wall {time.perf_counter() - _T0:.0f} s; peak RSS {rss:.0f} MB",
        file=sys.stderr,
    )
    return 0


def cmd_predict(args: argparse.Namespace) -> int:
    from .predict import predict

    arrays = predict(
        PoseModel.load(args.model),
        masks_dir=args.input,
        descriptors=args.descriptors,
        top_k=args.top_k,
    )
    atomic_savez(args.out, arrays)
    print(f"mocapcam: {len(arrays['names'])} predictions written to {args.out}", file=sys.stderr)
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_model, format_table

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
        Path(args.out).write_text(json.dumps(report, indent=2))
    return 0


def cmd_eval_track(args: argparse.Namespace) -> int:
    from .evaluate import evaluate_tracking, format_tracking

    cfg = _config(args)
    video = args.video or DEMO_VIDEO
    truth = args.truth or (DEMO_TRUTH if args.video is None else Path(video).with_suffix(".npz"))
    report = evaluate_tracking(
        video,
        truth,
        args.model,
        cfg,
        seed=_seed(args, cfg),
        out_prefix=args.out,
        threshold_deg=args.threshold,
    )
    print(format_tracking(report))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    print(run_bench(args.video, args.model, _config(args), frames=args.frames))
    return 0
