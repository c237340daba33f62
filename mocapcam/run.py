"""`mocapcam run` as a function: one stream of frames through the pipeline into its outputs.

`run_stream(source_kind, spec, model=..., cfg=..., outputs=RunOutputs(...)) -> RunSummary`
is the body of `mocapcam run`, shared by the CLI, the batch runner and the Python API.
Its phases:

1. `check_outputs`: refuse outputs that are inputs or that clash, before anything opens;
2. open the source and read its first frame (the image size the sinks need); start the
   decode thread (`[run] decode_thread`) and prime the background (files);
3. enter every sink in one `ExitStack`: each output file through an `OutputFile` (a lock
   beside it, written under its `.partial` name, renamed when the run succeeds);
4. stream: pipeline -> ground-truth error (optional) -> every sink -> progress;
5. unwind the stack: sinks close (or abort on an error), finished files are renamed.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager, ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

from .atomic import OutputFile, check_outputs, os_error_reason
from .config import Config
from .containers import Frame, FrameResult
from .errors import InputError, MocapcamError, OutputError, ViewerError, first_line
from .model import PoseModel

log = logging.getLogger("mocapcam")

__all__ = ["FileOutput", "RunContext", "RunOutputs", "RunSummary", "run_stream"]

#: Seconds between progress lines when stderr is not a terminal.
PROGRESS_EVERY_S = 5.0


@dataclass(frozen=True)
class RunContext:
    """What a sink factory may need to know about the stream it writes."""

    model: PoseModel
    cfg: Config
    pipeline: Any  # mocapcam.pipeline.Pipeline
    source: Any
    frame_size: tuple[int, int]
    stem: str
    video_path: str | None
    truth: bool = False
    source_name: str = ""
    model_name: str = ""


#: A factory making a sink that writes the given (partial) path.
SinkFactory = Callable[[Path, RunContext], AbstractContextManager]


@dataclass(frozen=True)
class FileOutput:
    """One more output file of a run (exports): `label` names it in messages ("--bvh-out")."""

    label: str
    path: Path
    open: SinkFactory


@dataclass(frozen=True)
class RunOutputs:
    """Where a run's results go. rrd: Rerun recording file; connect/spawn/serve: Rerun
    viewers; mcap: Foxglove MCAP; poses: the per-frame .npz; files: more output files."""

    rrd: Path | None = None
    mcap: Path | None = None
    poses: Path | None = None
    connect: str | None = None
    spawn: bool = False
    serve: bool = False
    bind: str = "127.0.0.1"
    stdout: bool = False
    rerun: bool = True
    files: tuple[FileOutput, ...] = ()

    def labelled(self) -> dict[str, Path | None]:
        out: dict[str, Path | None] = {"--out": self.rrd, "--mcap-out": self.mcap}
        out["--poses-out"] = self.poses
        out.update({f.label: f.path for f in self.files})
        return out


@dataclass(frozen=True)
class RunSummary:
    """frames processed, of them tracked; elapsed seconds; frames the source skipped as
    undecodable and announced (the container's count, 0 when unknown); the output files
    written; results: every FrameResult when asked for (`keep_results`), else None."""

    frames: int
    tracked: int
    elapsed_s: float
    skipped: int = 0
    announced: int = 0
    outputs: dict[str, Path] = field(default_factory=dict)
    results: list[FrameResult] | None = None

    @property
    def tracked_fraction(self) -> float:
        return self.tracked / self.frames if self.frames else 0.0

    @property
    def fps(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0


# ------------------------------------------------------------------------------ the run
def run_stream(
    source_kind: str,
    spec: str | Path | int | None,
    *,
    model: PoseModel | str | Path | None,
    cfg: Config,
    outputs: RunOutputs = RunOutputs(rerun=False),
    seed: int | None = None,
    truth: Path | None = None,
    topic: str | None = None,
    max_frames: int | None = None,
    fps: float | None = None,
    inputs: Sequence[Path | None] = (),
    progress: bool = False,
    keep_results: bool = False,
    recording_name: str = "mocapcam",
) -> RunSummary:
    """Run the pipeline over one source (see the module docstring for the phases).

    source_kind: "video" | "camera" | "images" | "mcap"; spec: its path or camera index.
    model: a PoseModel, or a model file to load (None: the bundled model) once the
    outputs are checked.
    fps: the source's frame rate when it has no timing (image folders, MCAP without
    log times); the tracker's dynamics are resampled to the source's rate.
    inputs: other input files of the run (model, config) that no output may overwrite.
    progress: a bar on a terminal, else a line every few seconds, on stderr.
    seed: the tracker's seed (default: [tracker] seed).
    """
    from .api import model_at_fps, stream_fps
    from .pipeline import Pipeline
    from .sources import Prefetched, open_source
    from .truth import GroundTruth

    spec_path = None if source_kind == "camera" or spec is None else Path(str(spec))
    model_path = None if isinstance(model, PoseModel) else model
    check_outputs(outputs.labelled(), [spec_path, truth, model_path, *inputs])
    if not isinstance(model, PoseModel):
        model = PoseModel.load(model)
    source = open_source(source_kind, spec, topic=topic, max_frames=max_frames, fps=fps)
    model = model_at_fps(model, stream_fps(source_kind, source, fps))
    first, frames = _first_frame(source, spec)
    stem = f"camera{spec if spec is not None else 0}" if spec_path is None else spec_path.stem
    gt = GroundTruth.load(truth, model.pose_space) if truth is not None else None
    pipeline = Pipeline(model, cfg, seed=seed)
    with ExitStack() as stack:  # the first entered closes last
        if cfg.run.decode_thread:  # started now, it also decodes ahead while priming runs
            frames = stack.enter_context(Prefetched(frames))
        pipeline.prime(source)  # a file: background estimated from the clip before the run
        ctx = RunContext(
            model=model,
            cfg=cfg,
            pipeline=pipeline,
            source=source,
            frame_size=first.size,
            stem=stem,
            # a turned video (portrait phone video) would be shown as stored: frames instead
            video_path=str(spec_path)
            if source_kind == "video" and not getattr(source, "rotation", 0)
            else None,
            truth=gt is not None,
            source_name=f"{source_kind} {spec if spec is not None else ''}".strip(),
            model_name=str(model_path) if model_path is not None else "bundled default model",
        )
        total = getattr(source, "frame_count", 0) or None
        if max_frames:
            total = min(total or max_frames, max_frames)
        t0 = time.perf_counter()
        kept: list[FrameResult] | None = [] if keep_results else None
        sinks = _enter_sinks(stack, outputs, ctx, recording_name)
        bar = stack.enter_context(_Progress(total, stem, progress))
        n, tracked = _stream(pipeline.process(frames), gt, sinks, bar, kept)
        _log_smoothed(sinks, pipeline)
    written = {label: Path(p) for label, p in outputs.labelled().items() if p is not None}
    return RunSummary(
        frames=n,
        tracked=tracked,
        elapsed_s=time.perf_counter() - t0,
        skipped=int(getattr(source, "skipped", 0)),
        announced=int(getattr(source, "frame_count", 0) or 0),
        outputs=written,
        results=kept,
    )


def _stream(
    results: Iterator[FrameResult],
    gt: Any,
    sinks: list[_Named],
    bar: _Progress,
    kept: list[FrameResult] | None,
) -> tuple[int, int]:
    """Every result: ground-truth error (when known) -> every sink -> progress (-> kept).
    Returns (frames, frames tracked)."""
    n = tracked = 0
    for result in results:
        if gt is not None:
            result = _with_truth(result, gt)
        for sink in sinks:
            sink.log(result)
        n += 1
        tracked += bool(result.track is not None and result.track.tracked)
        bar.update(n, tracked)
        if kept is not None:
            kept.append(result)
    return n, tracked


def _first_frame(source: Any, spec: object) -> tuple[Frame, Iterator[Frame]]:
    """The first frame (its size configures the sinks) and an iterator over all frames."""
    import itertools

    frames = iter(source)
    first = next(frames, None)
    if first is None:
        raise InputError(f"no frames in {spec}")
    return first, itertools.chain([first], frames)


def _with_truth(result: FrameResult, gt: Any) -> FrameResult:
    """Attach the RMS joint-angle error of the tracker's pose (or the top mode) to a result."""
    if result.track is not None and result.track.tracked:
        x = result.track.pose
    elif result.estimate is not None:
        x = result.estimate.density.means[0]
    else:
        return result
    err = gt.error_deg(x, result.frame.index)
    return result if err is None else dataclasses.replace(result, truth_error_deg=err)


# ------------------------------------------------------------------------------ sinks
def _log_smoothed(sinks: list[_Named], pipeline: Any) -> None:
    """Hand the run's smoothed trajectory to the sinks that show it (Sink.log_smoothed)."""
    takers = [s for s in sinks if hasattr(s.sink, "log_smoothed")]
    smoothed = pipeline.smoothed() if takers else None
    if smoothed is None:
        return
    for s in takers:
        with _as_output_error(s.name, s.errors):
            s.sink.log_smoothed(smoothed)


def _enter_sinks(
    stack: ExitStack, outputs: RunOutputs, ctx: RunContext, recording_name: str
) -> list[_Named]:
    """Open every sink of `outputs` inside `stack` (the first entered closes last)."""
    sinks: list[_Named] = []
    viewers = outputs.connect or outputs.spawn or outputs.serve or outputs.stdout
    rerun = _rerun_factory(outputs, recording_name)
    if outputs.rerun and outputs.rrd is not None:
        # the Rerun SDK reports a failed file write (disk full...) as a RuntimeError
        sinks.append(_file_sink(stack, "--out", outputs.rrd, rerun, ctx, RuntimeError))
    elif outputs.rerun and viewers:
        sinks.append(_Named(_enter(stack, rerun(None, ctx)), "Rerun viewer", ()))
    if outputs.mcap is not None:
        sinks.append(_file_sink(stack, "--mcap-out", outputs.mcap, _mcap_sink, ctx))
    if outputs.poses is not None:
        sinks.append(_file_sink(stack, "--poses-out", outputs.poses, _poses_sink, ctx))
    for f in outputs.files:
        sinks.append(_file_sink(stack, f.label, f.path, f.open, ctx))
    return sinks


@dataclass(frozen=True)
class _Named:
    """A sink with the name its errors are reported under and the error types (besides
    OSError) that mean its output could not be written."""

    sink: Any
    name: str
    errors: tuple[type[Exception], ...]

    def log(self, result: FrameResult) -> None:
        with _as_output_error(self.name, self.errors):
            self.sink.log(result)


def _file_sink(
    stack: ExitStack,
    label: str,
    target: Path,
    factory: Callable,
    ctx: RunContext,
    *errors: type[Exception],
) -> _Named:
    """A sink writing `target` through an OutputFile (lock, partial name, rename on success)."""
    out = stack.enter_context(OutputFile(target, label))
    name = f"{label} {target}"
    stack.enter_context(_as_output_error(name, errors))  # errors while the sink finishes
    with _as_output_error(name, errors):
        sink = factory(out.path, ctx)
    return _Named(_enter(stack, sink), name, errors)


def _enter(stack: ExitStack, sink: Any) -> Any:
    """Enter a sink (the Sink protocol: a context manager that closes, or aborts on error)."""
    return stack.enter_context(sink)


@contextlib.contextmanager
def _viewer_errors(where: str, with_file: bool) -> Iterator[None]:
    """A Rerun viewer failure (nobody listening on --connect, no display for --spawn) as one
    ViewerError line; with a file sink as well, only the errors that name the viewer."""
    try:
        yield
    except RuntimeError as e:
        msg = first_line(e)
        words = ("grpc", "connect", "spawn", "viewer", "display")
        if not with_file or any(w in msg.lower() for w in words):
            raise ViewerError(f"Rerun viewer ({where}): {msg}") from None
        raise


@dataclass
class _ViewerGuarded:
    """A Rerun sink whose viewer failures become ViewerError (exit code 5)."""

    sink: Any
    where: str
    with_file: bool

    def __enter__(self) -> Self:
        with _viewer_errors(self.where, self.with_file):
            self.sink.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        with _viewer_errors(self.where, self.with_file):
            self.sink.__exit__(*exc)

    def log(self, result: FrameResult) -> None:
        with _viewer_errors(self.where, self.with_file):
            self.sink.log(result)

    def log_smoothed(self, smoothed: Any) -> None:
        with _viewer_errors(self.where, self.with_file):
            self.sink.log_smoothed(smoothed)


@contextlib.contextmanager
def _as_output_error(name: str, errors: tuple[type[Exception], ...] = ()) -> Iterator[None]:
    """An OSError (or one of `errors`) of a sink becomes one line naming its output."""
    try:
        yield
    except MocapcamError:
        raise
    except OSError as e:
        raise OutputError(f"{name}: cannot write ({os_error_reason(e)})") from None
    except errors as e:
        raise OutputError(f"{name}: cannot write ({e}){_free_space_note(name)}") from None


def _free_space_note(name: str) -> str:
    """ "; the disk is full" when the output's file system has (almost) no space left."""
    import shutil

    path = Path(name.split(" ", 1)[-1]).resolve().parent
    while not path.exists() and path != path.parent:
        path = path.parent
    try:
        free = shutil.disk_usage(path).free
    except OSError:
        return ""
    return "; the disk is full" if free < 1 << 20 else ""


def _rerun_factory(outputs: RunOutputs, name: str) -> SinkFactory:
    def make(path: Path | None, ctx: RunContext) -> Any:
        viewers = [f"--connect {outputs.connect}"] if outputs.connect else []
        viewers += ["--spawn"] * outputs.spawn + ["--serve"] * outputs.serve
        if not viewers:
            return make_sink(path, ctx)
        where = ", ".join(viewers)
        with _viewer_errors(where, path is not None):
            return _ViewerGuarded(make_sink(path, ctx), where, path is not None)

    viewers = bool(outputs.connect or outputs.spawn or outputs.serve)

    def make_sink(path: Path | None, ctx: RunContext) -> Any:
        from .sinks.rerun_sink import RerunSink, config_hash, open_recording

        rec = open_recording(
            name,
            out_path=path,
            connect=outputs.connect,
            spawn=outputs.spawn,
            serve=outputs.serve,
            bind=outputs.bind,
            stdout=outputs.stdout,
        )
        return RerunSink(
            rec,
            joint_names=_joint_names(ctx.model),
            parents=_parents(ctx.model),
            video_path=ctx.video_path,
            frame_size=ctx.frame_size,
            solution_probability=ctx.cfg.run.solution_probability,
            top_k=ctx.cfg.run.top_k,
            truth=ctx.truth,
            name=ctx.stem,
            # a viewer sees the data at least every second; a file takes bigger blocks
            flush_seconds=1.0 if (viewers or outputs.stdout) else None,
            properties={
                "source": ctx.source_name,
                "model": ctx.model_name,
                "config_hash": config_hash(ctx.cfg),
            },
        )

    return make


def _mcap_sink(path: Path, ctx: RunContext) -> Any:
    from .sinks.mcap_sink import McapSink

    return McapSink(
        path,
        joint_names=_joint_names(ctx.model),
        parents=_parents(ctx.model),
        frame_size=ctx.frame_size,
        solution_probability=ctx.cfg.run.solution_probability,
    )


def _poses_sink(path: Path, ctx: RunContext) -> Any:
    from .output import PosesWriter

    fps = getattr(ctx.source, "fps", None)
    return PosesWriter(path, ctx.model, ctx.cfg.run.top_k, tracker=ctx.pipeline.tracker, fps=fps)


def _joint_names(model: PoseModel) -> tuple[str, ...]:
    return tuple(model.pose_space.joint_names) if model.pose_space is not None else ()


def _parents(model: PoseModel) -> np.ndarray:
    sp = model.pose_space
    return np.asarray(sp.parents) if sp is not None else np.zeros(0, int)


# ------------------------------------------------------------------------------ progress
class _Progress:
    """A tqdm bar on a terminal; elsewhere (a log file, CI) a line every few seconds."""

    def __init__(self, total: int | None, stem: str, enabled: bool) -> None:
        self.total, self.stem, self.enabled = total, stem, enabled
        self.tty = sys.stderr is not None and sys.stderr.isatty()  # None: closed (`2>&-`)
        self.bar = None
        self.t0 = self.last = time.perf_counter()

    def __enter__(self) -> Self:
        if self.enabled and self.tty:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total, desc=f"mocapcam {self.stem}", unit="frame", dynamic_ncols=True
            )
        return self

    def update(self, n: int, tracked: int) -> None:
        if self.bar is not None:
            self.bar.update(1)
            return
        now = time.perf_counter()
        if self.enabled and now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            of = f"/{self.total}" if self.total else ""
            log.info(
                "mocapcam %s: %d%s frames, %.1f fps, tracked %.0f%%",
                self.stem,
                n,
                of,
                n / (now - self.t0),
                100.0 * tracked / n,
            )

    def __exit__(self, *exc: object) -> None:
        if self.bar is not None:
            self.bar.close()
