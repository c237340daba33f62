"""`mocapcam bench`: decode-only, per-stage and end-to-end frames/s, in one run, on one core.

The process pins itself to one CPU (os.sched_setaffinity) and OpenCV to one thread, so the
figures are per core. The 480p input is the same video transcoded once into a temporary file,
so its decode-only rate is a real decode.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

from .config import Config
from .model import PoseModel

SHARED_VIDEO = (
    Path(__file__).resolve().parent.parent.parent
    / "shared"
    / "data"
    / "video"
    / "walk-side-wall.mp4"
)


def one_core() -> None:
    import cv2

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cv2.setNumThreads(1)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"  # BLAS libraries loaded from now on
    blas_one_thread()  # ... and those already loaded


def blas_one_thread() -> int:
    """Limit the already-loaded OpenBLAS libraries (numpy's, scipy's) to one thread.

    With the process pinned to one core, OpenBLAS's default worker threads (one per core
    of the machine) time-slice against the main thread on that core and make small matrix
    products ~10x slower (a 4 ms tracker step became 30 ms). Uses threadpoolctl when it is
    installed, else calls each library's ``*openblas*set_num_threads*`` entry point
    (found via /proc/self/maps) with ctypes. Returns the number of libraries limited.
    """
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
        return 1
    except ImportError:
        pass
    import ctypes

    try:
        with open("/proc/self/maps") as f:
            libs = sorted({ln.split()[-1] for ln in f if "openblas" in ln.lower() and ".so" in ln})
    except OSError:
        return 0
    names = (
        "scipy_openblas_set_num_threads64_",
        "scipy_openblas_set_num_threads",
        "openblas_set_num_threads64_",
        "openblas_set_num_threads",
    )
    n = 0
    for path in libs:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in names:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.argtypes = [ctypes.c_int]
                fn(1)
                n += 1
                break
    return n


def transcode(src: Path, dst: Path, height: int) -> None:
    """`src` scaled to `height` lines, re-encoded as H.264 (as the source is) when ffmpeg is there."""
    import cv2

    from .synth import _open_writer

    cap = cv2.VideoCapture(str(src))
    fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
    writer = None
    while True:
        ok, img = cap.read()
        if not ok:
            break
        h, w = img.shape[:2]
        size = (int(round(w * height / h / 2) * 2), height)
        if writer is None:
            writer = _open_writer(dst, fps, size)
        writer.write(cv2.resize(img, size, interpolation=cv2.INTER_AREA))
    cap.release()
    if writer is not None:
        writer.release()


def _codec(path: Path) -> str:
    """'h264 1280x720' style description of a video file's codec (FOURCC) and size."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
        four = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).strip("\0 ").lower()
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        cap.release()
    return f"{four or '?'} {w}x{h}"


def _decode_only(path: Path, frames: int) -> float:
    from .sources import open_source

    n = 0
    t0 = time.perf_counter()
    for _ in open_source("video", str(path)):
        n += 1
        if n >= frames:
            break
    return n / (time.perf_counter() - t0)


def _pipeline(path: Path, model: PoseModel, cfg: Config, frames: int, rrd: Path | None):
    from .pipeline import Pipeline
    from .sources import open_source

    source = open_source("video", str(path))
    # forward kinematics (FrameResult joints) only when a sink consumes them
    pipe = Pipeline(model, cfg, seed=0, joints=rrd is not None)
    sink = None
    if rrd is not None:
        from .sinks.rerun_sink import RerunSink, open_recording

        rec = open_recording("mocapcam-bench", out_path=rrd)
        sp = model.pose_space
        sink = RerunSink(
            rec,
            joint_names=tuple(sp.joint_names),
            parents=sp.parents,
            video_path=str(path),
            frame_size=getattr(source, "size", None),
        )
    n = 0
    t_sink = 0.0
    t0 = time.perf_counter()
    for r in pipe.process(source):
        if sink is not None:
            ts = time.perf_counter()
            sink.log(r)
            t_sink += time.perf_counter() - ts
        n += 1
        if n >= frames:
            break
    if sink is not None:
        ts = time.perf_counter()
        sink.close()
        t_sink += time.perf_counter() - ts
    total = time.perf_counter() - t0
    stages = pipe.times.ms_per_frame()
    if sink is not None:
        stages["rerun sink"] = 1000 * t_sink / max(n, 1)
    return n / total, stages


def _training_side(model: PoseModel) -> list[str]:
    """Mocap loading, the batched silhouette renderer and the descriptor on rendered masks."""
    import numpy as np

    from .bodies import load_bodies
    from .camera import camera_from_view
    from .motion import list_motion_files, load_motion
    from .render import render_silhouettes_canvas

    mocap = SHARED_VIDEO.parent.parent / "mocap" / "bandai-1"
    files = list_motion_files(mocap)
    if not files:
        return [f"training side: no mocap in {mocap}"]
    t0 = time.process_time()
    motions = [load_motion(f) for f in files]
    t_load = time.process_time() - t0
    walk = next((m for m in motions if "walk_normal" in m.name), motions[0])
    P = walk.joint_positions()
    bodies = load_bodies()
    n, t_render, masks = 0, 0.0, []
    for k, body in enumerate(bodies):
        cam = camera_from_view(45.0 * k, 10.0, 4000.0, 50.0, 640, 480, P[0, 1])
        Xc = cam.to_camera(P)
        t0 = time.process_time()
        m, _ = render_silhouettes_canvas(Xc, walk.skeleton, body, cam, world=False)
        t_render += time.process_time() - t0
        n += len(m)
        masks.extend(m[:: max(1, len(m) // 25)])
    t0 = time.process_time()
    model.descriptor.transform_masks(masks)
    t_desc = (time.process_time() - t0) / len(masks)
    frames = sum(m.n_frames for m in motions)
    return [
        "training side (CPU time, one core):",
        f"  mocap: {len(files)} BVH files, {frames} frames loaded in {t_load:.2f} s",
        f"  renderer: {n} silhouettes (8 characters, 128x96 canvas) at {n / t_render:.0f} silhouettes/s",
        (
            f"  descriptor on rendered masks: {1000 * t_desc:.2f} ms/silhouette "
            f"({len(masks)} masks, {np.mean([np.count_nonzero(x) for x in masks]):.0f} px each)"
        ),
    ]


def run_bench(video: Path | None, model_path: Path | None, cfg: Config, frames: int = 400) -> str:
    one_core()
    video = Path(video) if video is not None else SHARED_VIDEO
    model = PoseModel.load(model_path)
    blas_one_thread()  # libraries the model's modules loaded
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    title = f"mocapcam bench: {video.name}, {frames} frames max, 1 core (pid {os.getpid()})"
    lines = [f"{title}, load average {load:.1f} on {os.cpu_count()} cores (wall-clock fps)", ""]
    hdr = f"{'input':<8} {'decode fps':>10} {'pipeline fps':>12} {'+rerun fps':>10} {'ratio':>6}  per-stage ms/frame"
    lines.append(hdr)
    lines.append("-" * len(hdr))
    with tempfile.TemporaryDirectory() as tmp:
        v480 = Path(tmp) / "480p.mp4"
        transcode(video, v480, 480)
        lines.insert(1, f"inputs: 720p = {_codec(video)}, 480p = {_codec(v480)} (transcoded once)")
        for label, path in (("720p", video), ("480p", v480)):
            dec = _decode_only(path, frames)
            fps, _ = _pipeline(path, model, cfg, frames, None)
            fps_rr, stages_rr = _pipeline(path, model, cfg, frames, Path(tmp) / f"{label}.rrd")
            size = (Path(tmp) / f"{label}.rrd").stat().st_size
            st = ", ".join(f"{k} {v:.2f}" for k, v in stages_rr.items())
            lines.append(
                f"{label:<8} {dec:>10.0f} {fps:>12.0f} {fps_rr:>10.0f} {fps / dec:>6.2f}  {st}"
            )
            lines.append(
                f"{'':<8} recording {size / 1024:.0f} KiB = {size / frames / 1024:.1f} KiB/frame"
            )
    lines.append("")
    lines.extend(_training_side(model))
    lines.append("")
    lines.append("ratio = pipeline fps (no sink) / decode-only fps; the goal is >= 0.5")
    lines.append(
        "pipeline fps = source -> background -> descriptor -> model -> tracker (no sink, so no "
        "joints); +rerun adds forward kinematics (joints) and the Rerun sink"
    )
    return "\n".join(lines)
