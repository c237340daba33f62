"""`mocapcam bench`: decode-only, per-stage and end-to-end frames/s, in one run, on one core.

The process pins itself to one CPU (os.sched_setaffinity) and OpenCV to one thread, so the
figures are per core. The 480p input is the same video transcoded once into a temporary file,
so its decode-only rate is a real decode.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from .config import Config
from .jit import load_stats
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
    """`src` scaled to `height` lines, re-encoded as H.264 (as the source is) when ffmpeg
    is there."""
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


@dataclass
class Measure:
    """One measured run: frames, wall seconds, CPU seconds of the whole process (all
    threads: with the process on one core, what one idle core would take), per-stage CPU
    ms/frame of the main thread, and extras (recording size, RSS...)."""

    frames: int
    wall_s: float
    cpu_s: float
    stages: dict[str, float] = field(default_factory=dict)
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def cpu_fps(self) -> float:
        return self.frames / self.cpu_s if self.cpu_s > 0 else 0.0


class _Clock:
    """Wall and process CPU time since start()."""

    def __init__(self) -> None:
        self.w0, self.c0 = time.perf_counter(), time.process_time()

    def stop(self) -> tuple[float, float]:
        return time.perf_counter() - self.w0, time.process_time() - self.c0


def _decode_only(path: Path, frames: int, decoder: str = "opencv") -> Measure:
    """Decode only: "opencv" (cv2.VideoCapture.read, BGR conversion included: the ratios'
    denominator, the rate issue 11.1 measured) or "pyav" (what `mocapcam run` decodes
    with: no conversion)."""
    from .sources import VideoSource

    n = 0
    clock = _Clock()
    for _ in VideoSource(path, max_frames=frames, decoder=decoder):
        n += 1
    return Measure(n, *clock.stop())


def _timed_frames(source, times: dict[str, float]):
    """Frames of `source`, adding the main thread's CPU time spent decoding to times["decode"]."""
    it = iter(source)
    while True:
        t = time.thread_time()
        frame = next(it, None)
        times["decode"] = times.get("decode", 0.0) + time.thread_time() - t
        if frame is None:
            return
        yield frame


def _pipeline(path: Path, model: PoseModel, cfg: Config, frames: int, rrd: Path | None) -> Measure:
    """Decode + pipeline (+ the Rerun sink writing `rrd`), stage times in main-thread CPU."""
    from .pipeline import Pipeline
    from .sources import open_source

    source = open_source("video", str(path), max_frames=frames)
    # forward kinematics (FrameResult joints) only when a sink consumes them
    pipe = Pipeline(model, cfg, seed=0, joints=rrd is not None)
    pipe.prime(source)  # as `mocapcam run video` does before the stream (not timed here)
    pipe.clock = time.thread_time
    decode: dict[str, float] = {}
    clock = _Clock()
    sink = None
    if rrd is not None:
        sink = _rerun_sink(rrd, model, cfg, path, source.size)
    n, t_sink = 0, 0.0
    for r in pipe.process(_timed_frames(source, decode)):
        if sink is not None:
            ts = time.thread_time()
            sink.log(r)
            t_sink += time.thread_time() - ts
        n += 1
    t_smooth = 0.0
    if sink is not None:
        ts = time.thread_time()
        smoothed = pipe.smoothed()  # the tracker's smoother (tracker.smooth), once at the end
        t_smooth = time.thread_time() - ts
        sink.log_smoothed(smoothed)
        sink.close()
        t_sink += time.thread_time() - ts - t_smooth
    wall, cpu = clock.stop()
    stages = {"decode": 1000 * decode.get("decode", 0.0) / max(n, 1), **pipe.times.ms_per_frame()}
    if sink is not None:
        stages["smoother"] = 1000 * t_smooth / max(n, 1)
        stages["rerun sink"] = 1000 * t_sink / max(n, 1)
    stages["other threads"] = max(1000 * cpu / max(n, 1) - sum(stages.values()), 0.0)
    return Measure(n, wall, cpu, stages)


def _rerun_sink(rrd: Path, model: PoseModel, cfg: Config, video: Path, size):
    from .sinks.rerun_sink import RerunSink, open_recording

    sp = model.pose_space
    return RerunSink(
        open_recording("mocapcam-bench", out_path=rrd),
        joint_names=tuple(sp.joint_names),
        parents=sp.parents,
        video_path=str(video),
        frame_size=size,
        solution_probability=cfg.run.solution_probability,
        top_k=cfg.run.top_k,
        name=video.stem,
    )


def _prime_cpu(path: Path, model: PoseModel, cfg: Config, frames: int) -> float:
    """CPU seconds of `Pipeline.prime` for a run of the first `frames` frames of `path`
    (what `mocapcam run video --max-frames frames` primes from), kernels already loaded:
    a fixed cost of the N-frame command that its 1-frame run, which primes from its one
    frame, does not show."""
    from .pipeline import Pipeline
    from .sources import open_source

    source = open_source("video", str(path), max_frames=frames)
    pipe = Pipeline(model, cfg, seed=0)
    t0 = time.process_time()
    pipe.prime(source)
    return time.process_time() - t0


def _command_env(pycache: Path) -> dict[str, str]:
    """The child's environment: this checkout first on the path, and Python's bytecode
    cache on, kept under `pycache` (PYTHONPYCACHEPREFIX: nothing written beside the
    sources). An installed package has its .pyc files (pip compiles them at install);
    with PYTHONDONTWRITEBYTECODE set, as on some CI machines, every command would compile
    mocapcam's and its libraries' sources again (~0.5 s CPU) and time that instead."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPYCACHEPREFIX"] = str(pycache)
    return env


def _whole_command(path: Path, frames: int, out: Path) -> Measure:
    """`mocapcam run video PATH --out OUT --max-frames N` in a child process on this core:
    wall time and the child's CPU time, start-up (imports, model load) included, the
    bytecode cache warm (`_command_env`: a first, untimed run fills it)."""
    import resource
    import subprocess
    import sys

    entry = "from mocapcam.cli import entry; entry()"  # what the installed `mocapcam` runs
    cmd = [sys.executable, "-c", entry, "run", "video", str(path), "--out", str(out)]
    cmd += ["--max-frames", str(frames), "--quiet"]
    pycache = out.parent / "pycache"
    env = _command_env(pycache)
    if not pycache.is_dir():  # fill the bytecode cache (a 1-frame run), untimed
        warm = [*cmd[:7], str(out.with_suffix(".warm.rrd")), "--max-frames", "1", "--quiet"]
        subprocess.run(warm, env=env, capture_output=True, check=False)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"mocapcam run failed: {proc.stderr.strip().splitlines()[-1:]}")
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    return Measure(frames, wall, cpu, extra={"peak_rss_mb": r1.ru_maxrss / 1024})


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
        (
            f"  renderer: {n} silhouettes (8 characters, 128x96 canvas) at "
            f"{n / t_render:.0f} silhouettes/s"
        ),
        (
            f"  descriptor on rendered masks: {1000 * t_desc:.2f} ms/silhouette "
            f"({len(masks)} masks, {np.mean([np.count_nonzero(x) for x in masks]):.0f} px each)"
        ),
    ]


#: Frames of the warm-up recording before the measured rows.
WARMUP_FRAMES = 40


def _command_table(commands: list[tuple[str, Measure, Measure, Measure]]) -> str:
    """The whole command on a long stream: its fixed cost (start-up, model load, priming,
    closing: the 1-frame command) and its per-frame rate after it."""
    n = commands[0][2].frames
    hdr = (
        f"{'input':<6} {'frames':>6} {'1-frame':>8} {'N-frame':>8} {'decode':>7} "
        f"{'command':>8} {'ratio':>6} {'steady':>7} {'ratio':>7}"
    )
    out = [
        f"whole command on the clip looped to {n} frames (stream copy), CPU seconds / fps:",
        hdr,
        (
            f"{'':<6} {'':>6} {'cmd s':>8} {'cmd s':>8} {'fps':>7} {'fps':>8} {'cmd':>6} "
            f"{'fps':>7} {'steady':>7}"
        ),
        "-" * len(hdr),
    ]
    for label, one, many, dec in commands:
        steady = (many.frames - 1) / max(many.cpu_s - one.cpu_s, 1e-9)
        out.append(
            f"{label:<6} {many.frames:>6} {one.cpu_s:>8.2f} {many.cpu_s:>8.2f} "
            f"{dec.cpu_fps:>7.0f} {many.cpu_fps:>8.0f} {many.cpu_fps / dec.cpu_fps:>6.2f} "
            f"{steady:>7.0f} {steady / dec.cpu_fps:>7.2f}"
        )
    out.append(
        "1-frame = `mocapcam run video` with --max-frames 1 (imports, model load, priming, "
        "closing); steady = (N - 1) / (N-frame - 1-frame): the rate once started."
    )
    return "\n".join(out)


def run_bench(
    video: Path | None,
    model_path: Path | None,
    cfg: Config,
    frames: int = 400,
    command_frames: int = 2000,
) -> str:
    one_core()
    video = Path(video) if video is not None else SHARED_VIDEO
    model = PoseModel.load(model_path)
    blas_one_thread()  # libraries the model's modules loaded
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    title = f"mocapcam bench: {video.name}, {frames} frames max, 1 core (pid {os.getpid()})"
    lines = [f"{title}, load average {load:.1f} on {os.cpu_count()} cores", ""]
    hdr = (
        f"{'input':<6} {'clock':<5} {'decode':>7} {'pipeline':>8} {'+rerun':>7} {'command':>8}"
        f" {'ratio':>6} {'ratio':>6} {'ratio':>6}"
    )
    lines += [
        hdr,
        (
            f"{'':<6} {'':<5} {'fps':>7} {'fps':>8} {'fps':>7} {'fps':>8} {'pipe':>6} "
            f"{'+rerun':>6} {'cmd':>6}"
        ),
        "-" * len(hdr),
    ]
    stage_lines = []
    with tempfile.TemporaryDirectory() as tmp:
        v480 = Path(tmp) / "480p.mp4"
        transcode(video, v480, 480)
        lines.insert(1, f"inputs: 720p = {_codec(video)}, 480p = {_codec(v480)} (transcoded once)")
        # one-time costs of the first recording in a process (Rerun's threads and encoders
        # starting, first calls): paid once per run of `mocapcam run`, not per frame
        # and since the kernels load on first use (mocapcam.jit), their loads too
        k0, s0 = load_stats()
        warm = _pipeline(video, model, cfg, WARMUP_FRAMES, Path(tmp) / "warm.rrd")
        k1, s1 = load_stats()
        steady = _pipeline(video, model, cfg, WARMUP_FRAMES, Path(tmp) / "warm2.rrd")
        once = max(warm.cpu_s - steady.cpu_s, 0.0)
        commands = []
        primes: dict[str, float] = {}
        for label, path in (("720p", video), ("480p", v480)):
            rrd = Path(tmp) / f"{label}.rrd"
            dec = _decode_only(path, frames)
            dec_av = _decode_only(path, frames, "pyav")
            bare = _pipeline(path, model, cfg, frames, None)
            full = _pipeline(path, model, cfg, frames, rrd)
            cmd = _whole_command(path, frames, Path(tmp) / f"{label}-cmd.rrd")
            if command_frames > frames:
                looped = Path(tmp) / f"{label}-loop.mp4"
                looped_video(path, looped, command_frames)
                one = _whole_command(looped, 1, Path(tmp) / f"{label}-one.rrd")
                many = _whole_command(looped, command_frames, Path(tmp) / f"{label}-many.rrd")
                dec_long = _decode_only(looped, command_frames)
                commands.append((label, one, many, dec_long))
                primes[label] = _prime_cpu(looped, model, cfg, command_frames)
            for clock, get in (("wall", "fps"), ("cpu", "cpu_fps")):
                d, p, f, c = (getattr(m, get) for m in (dec, bare, full, cmd))
                lines.append(
                    f"{label:<6} {clock:<5} {d:>7.0f} {p:>8.0f} {f:>7.0f} {c:>8.0f} "
                    f"{p / d:>6.2f} {f / d:>6.2f} {c / d:>6.2f}"
                )
            stage_lines.append(
                f"{label} decode only, CPU ms/frame: OpenCV (BGR) {1000 / dec.cpu_fps:.2f}, "
                f"PyAV (no conversion, what the pipeline decodes with) {1000 / dec_av.cpu_fps:.2f}"
            )
            size = rrd.stat().st_size
            st = ", ".join(f"{k} {v:.2f}" for k, v in full.stages.items())
            stage_lines.append(f"{label} +rerun, CPU ms/frame: {st}")
            stage_lines.append(
                f"{label} recording {size / 1024:.0f} KiB = {size / full.frames / 1024:.1f} "
                f"KiB/frame; command peak RSS {cmd.extra['peak_rss_mb']:.0f} MB"
            )
    lines.append("")
    lines.extend(stage_lines)
    lines.append(
        f"first recording in a process: +{once:.2f} s CPU once ({WARMUP_FRAMES}-frame run "
        f"{warm.cpu_s:.2f} s, the same run again {steady.cpu_s:.2f} s; warmed up before the "
        f"rows above), of which {k1 - k0} kernels loaded on first use {s1 - s0:.2f} s"
    )
    if commands:
        lines += ["", _command_table(commands)]
        lines.append(
            f"priming in the {command_frames}-frame command (in-process, kernels loaded): "
            + ", ".join(f"{k} {v:.2f} s CPU" for k, v in primes.items())
            + " (up to 20 s of the clip decoded once more): fixed, but counted in 'steady'"
        )
    lines.append("")
    lines.extend(_training_side(model))
    lines.append("")
    lines += [
        "decode = decode only with OpenCV (BGR conversion included; the pipeline decodes with",
        "PyAV, its rows below); pipeline = decode -> background -> descriptor -> model -> tracker",
        "(no sink, no joints); +rerun = pipeline + forward kinematics (joints) + the Rerun sink",
        "(log, smoothed trajectory, close); command = `mocapcam run video PATH --out X.rrd",
        "--max-frames N` in a child process (start-up and model load included; Python's",
        "bytecode cache on and warm, as in an installed package).",
        "ratio = fps / decode-only fps of the same file (goal for +rerun: >= 0.5 at 720p, >= 0.3",
        "at 480p). wall = elapsed time (shared machine: depends on the load); cpu = CPU time",
        "of the process, all threads (on one core: the time an idle core would take).",
        "Per-stage figures: CPU time of the main thread; 'other threads' = the rest of the",
        "process CPU time (Rerun's batcher, encoder and file writer, OpenCV's decoder threads).",
        "smoother = the tracker's offline smoothing (Pipeline.smoothed), once at the end of the",
        "run, per frame; before it was counted in 'rerun sink'.",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- --long N
def _long_child(path: Path, frames: int, rrd: Path, model_path: str | None) -> dict:
    """One long run (in a child process, so that its peak RSS is its own): per-frame wall
    and CPU times of the pipeline + Rerun sink, peak RSS after closing."""
    import resource

    from .config import load_config
    from .pipeline import Pipeline
    from .sources import open_source

    one_core()
    cfg = load_config(None)
    model = PoseModel.load(model_path)
    blas_one_thread()
    source = open_source("video", str(path), max_frames=frames)
    pipe = Pipeline(model, cfg, seed=0)
    pipe.prime(source)  # as `mocapcam run video` does before the stream (not timed here)
    sink = _rerun_sink(rrd, model, cfg, path, source.size)
    wall, cpu = [], []
    w0, c0 = time.perf_counter(), time.process_time()
    for r in pipe.process(source):
        sink.log(r)
        w1, c1 = time.perf_counter(), time.process_time()
        wall.append(w1 - w0)
        cpu.append(c1 - c0)
        w0, c0 = w1, c1
    t = time.perf_counter()
    sink.log_smoothed(pipe.smoothed())
    sink.close()
    close_s = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"wall": wall, "cpu": cpu, "close_s": close_s, "peak_rss_mb": peak}


def _run_long_child(path: Path, frames: int, rrd: Path, model_path: Path | None) -> dict:
    import json
    import subprocess
    import sys

    code = (
        "import json, sys; from pathlib import Path; from mocapcam.bench import _long_child; "
        "r = _long_child(Path(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3]), "
        "sys.argv[4] or None); print(json.dumps(r))"
    )
    args = [sys.executable, "-c", code, str(path), str(frames), str(rrd), str(model_path or "")]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)}
    proc = subprocess.run(args, env=env, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"long run failed: {proc.stderr.strip().splitlines()[-3:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def looped_video(src: Path, dst: Path, frames: int) -> None:
    """`src` repeated into a `frames`-frame video without re-encoding (ffmpeg stream copy)."""
    import subprocess

    import cv2
    import imageio_ffmpeg

    cap = cv2.VideoCapture(str(src))
    n = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 1)
    cap.release()
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y"]
    cmd += ["-stream_loop", str(frames // n + 1), "-i", str(src), "-c", "copy"]
    cmd += ["-frames:v", str(frames), str(dst)]
    subprocess.run(cmd, check=True, capture_output=True)


def run_long(video: Path | None, model_path: Path | None, frames: int, window: int = 1000) -> str:
    """`mocapcam bench --long N`: a 1,000-frame run and an N-frame run of the shared clip
    looped (stream copy), each in its own process on one core, with the Rerun sink on."""
    import numpy as np

    video = Path(video) if video is not None else SHARED_VIDEO
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        (
            f"mocapcam bench --long {frames}: {video.name} looped, Rerun sink on, 1 core, "
            f"load average {load:.1f} on {os.cpu_count()} cores"
        ),
        "",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        long_mp4 = Path(tmp) / "long.mp4"
        looped_video(video, long_mp4, frames)
        short = _run_long_child(long_mp4, window, Path(tmp) / "short.rrd", model_path)
        long = _run_long_child(long_mp4, frames, Path(tmp) / "long.rrd", model_path)
        size = (Path(tmp) / "long.rrd").stat().st_size
    hdr = f"{'':<28} {'wall ms/frame':>13} {'cpu ms/frame':>12}"
    lines += [hdr, "-" * len(hdr)]
    w, c = np.asarray(long["wall"]) * 1e3, np.asarray(long["cpu"]) * 1e3
    first, last = slice(0, window), slice(len(w) - window, len(w))
    for name, sl in ((f"first {window} frames", first), (f"last {window} frames", last)):
        lines.append(f"{name:<28} {w[sl].mean():>13.2f} {c[sl].mean():>12.2f}")
    lines.append(
        f"{'last / first':<28} {w[last].mean() / w[first].mean():>13.2f} "
        f"{c[last].mean() / c[first].mean():>12.2f}   (goal <= 1.10)"
    )
    lines.append("")
    rs, rl = short["peak_rss_mb"], long["peak_rss_mb"]
    lines.append(f"peak RSS, closing included: {window} frames {rs:.0f} MB, {frames} frames")
    lines.append(f"  {rl:.0f} MB: {100 * (rl / rs - 1):+.1f}% (goal <= +15%)")
    lines.append(
        f"closing took {short['close_s']:.1f} s / {long['close_s']:.1f} s; the {frames}-frame "
        f"recording is {size / 2**20:.0f} MiB"
    )
    return "\n".join(lines)
