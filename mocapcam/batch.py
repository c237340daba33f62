"""Many streams at once: `mocapcam run video A.mp4 B.mp4 DIR/ ... --out-dir OUT`.

The phases, one function each:

1. `expand_inputs`: files and folders (searched recursively for the source kind's files)
   -> a sorted list of distinct input files;
2. `plan`: one `Job` per input, its outputs named so that they cannot collide (two
   `walk.mp4` in different folders become `a_walk.*` and `b_walk.*`: as many parent
   folders as it takes), skipped when every output already exists (unless `force`);
3. an `Engine` runs `run_job` once per job and yields the `JobResult`s as they complete:
   each task is one stateful stream (source -> pipeline -> sinks) that writes its own
   outputs to the shared file system and returns a small summary (frames, tracked
   fraction, seconds, paths, error), never the frames;
4. `format_table`: the per-file summary; `exit_code`: 0 when nothing failed, else the
   exit code of the first failure (a bad file fails alone; the others complete).

Engines (`--engine`, `--jobs N`, `--cluster ADDRESS`):

- ``local`` (default): `--jobs 1` in this process, more in a pool of N worker processes
  (spawned: each loads the model once).
- ``dask``: `dask.distributed` (`pip install -e '.[cluster]'`): `--cluster tcp://host:8786`
  submits to a running scheduler; without it a `LocalCluster` of `--jobs` single-threaded
  worker processes is started for the run. Chosen for this workload: tasks are a few
  independent, long, stateful streams whose large outputs stay on the shared file
  system, so nothing needs Ray's shared-memory object store or actors; `distributed` is
  pure Python (no extra daemons), a local cluster starts in a couple of seconds, and the
  same client reaches an existing scheduler (or dask-jobqueue / dask-kubernetes).
- ``ray``: the same on Ray (`ray.init(address)` or a local Ray of `--jobs` CPUs), one
  remote task per video; needs `pip install ray` (not in the extra: heavier to install).

The same engines parallelise `mocapcam train`'s rendering and descriptor steps through
`parallel_map` (set with `use_engine` for the duration of a call).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from .errors import EXIT_INTERNAL, InputError, MocapcamError, UsageError

log = logging.getLogger("mocapcam")

ENGINES = ("local", "dask", "ray")
#: File suffixes a folder is searched for, per source kind.
SUFFIXES = {
    "video": (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"),
    "mcap": (".mcap",),
}
#: Output formats of a batch run and their file suffixes.
FORMATS = {
    "rrd": ".rrd",
    "npz": ".npz",
    "mcap": ".mcap",
    "bvh": ".bvh",
    "csv": ".csv",
    "trc": ".trc",
    "c3d": ".c3d",
}


# ----------------------------------------------------------------------------- inputs
def expand_inputs(specs: Sequence[str | Path], kind: str = "video") -> list[Path]:
    """Files as given and folders searched recursively for `kind`'s suffixes -> sorted,
    distinct files (by resolved path). A missing path or a folder with none is an error."""
    if kind not in SUFFIXES:
        raise UsageError(f"several inputs work for {', '.join(SUFFIXES)} sources, not {kind!r}")
    out: dict[Path, Path] = {}
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            found = sorted(
                f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in SUFFIXES[kind]
            )
            if not found:
                raise InputError(f"{p}: no {kind} files ({' '.join(SUFFIXES[kind])}) in it")
            for f in found:
                out.setdefault(f.resolve(), f)
        elif p.exists():
            out.setdefault(p.resolve(), p)
        else:
            raise InputError(f"{p}: no such file or folder")
    return sorted(out.values(), key=lambda f: str(f))


def output_names(inputs: Sequence[Path]) -> list[str]:
    """Distinct output names: the file stem; two files of one folder with one stem get
    their suffix (`walk_mp4`, `walk_avi`); then as many parent folders as it takes to
    tell names apart (`a_walk`, `b_walk`); a numbered name as the last resort."""
    files = [Path(os.path.abspath(f)) for f in inputs]
    key = [(str(f.parent).lower(), f.stem.lower()) for f in files]
    base = [
        f"{f.stem}_{f.suffix.lstrip('.')}" if key.count(k) > 1 else f.stem
        for f, k in zip(files, key)
    ]
    parents = [f.parent.parts[1:] for f in files]
    level = [0] * len(files)
    for _ in range(64):
        names = [
            "_".join([*parents[i][len(parents[i]) - level[i] :], base[i]]) if level[i] else base[i]
            for i in range(len(files))
        ]
        groups: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            groups.setdefault(n.lower(), []).append(i)  # case-insensitive file systems too
        clash = [i for g in groups.values() if len(g) > 1 for i in g]
        if not clash:
            return names
        grown = False
        for i in clash:
            if level[i] < len(parents[i]):
                level[i] += 1
                grown = True
        if not grown:
            break
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n.lower()] = seen.get(n.lower(), 0) + 1
        out.append(n if seen[n.lower()] == 1 else f"{n}-{seen[n.lower()]}")
    return out


# ------------------------------------------------------------------------------ plan
@dataclass(frozen=True)
class Job:
    """One stream of a batch: its input, output files (format -> path) and run options."""

    input: Path
    name: str
    outputs: dict[str, Path]
    kind: str = "video"
    model: Path | None = None
    config: Path | None = None
    seed: int | None = None
    max_frames: int | None = None
    fps: float | None = None
    export: Any = None  # mocapcam.export.ExportOptions
    skip: bool = False


@dataclass(frozen=True)
class JobResult:
    """What a task returns (small: no frames). status: "done", "skipped" or "failed"."""

    input: Path
    name: str
    status: str
    frames: int = 0
    tracked_fraction: float = 0.0
    elapsed_s: float = 0.0
    outputs: dict[str, Path] = field(default_factory=dict)
    error: str = ""
    exit_code: int = 0


def plan(
    inputs: Sequence[Path],
    out_dir: str | Path,
    formats: Sequence[str] = ("rrd", "npz"),
    *,
    force: bool = False,
    **options: Any,
) -> list[Job]:
    """One Job per input with outputs `out_dir/<name>.<format>`; `skip` when all exist."""
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise UsageError(
            f"unknown output format {bad[0] if bad else ''!r} (one of {', '.join(FORMATS)})"
        )
    out = Path(out_dir)
    jobs = []
    for f, name in zip(inputs, output_names(inputs)):
        paths = {fmt: out / f"{name}{FORMATS[fmt]}" for fmt in formats}
        skip = not force and all(p.is_file() for p in paths.values())
        jobs.append(Job(Path(f), name, paths, skip=skip, **options))
    return jobs


# --------------------------------------------------------------------------- one task
_MODELS: dict[str, Any] = {}


def _model(path: Path | None) -> Any:
    """The model, loaded once per worker process."""
    from .model import PoseModel

    key = str(path)
    if key not in _MODELS:
        _MODELS[key] = PoseModel.load(path)
    return _MODELS[key]


def run_job(job: Job) -> JobResult:
    """Run one stream into its outputs (in whichever process the engine chose). Never
    raises for a bad input: the error comes back in the result."""
    if job.skip:
        return JobResult(job.input, job.name, "skipped", outputs=dict(job.outputs))
    t0 = time.perf_counter()
    try:
        from .api import run_with_exports
        from .config import load_config
        from .run import RunOutputs

        cfg = load_config(job.config)
        outs = job.outputs
        run = run_with_exports(
            job.kind,
            job.input,
            outputs=RunOutputs(
                rrd=outs.get("rrd"),
                mcap=outs.get("mcap"),
                poses=outs.get("npz"),
                rerun="rrd" in outs,
            ),
            exports={k: outs[k] for k in ("bvh", "csv", "trc", "c3d") if k in outs},
            export_options=job.export,
            model=_model(job.model),
            cfg=cfg,
            seed=job.seed if job.seed is not None else int(cfg.train.seed),
            max_frames=job.max_frames,
            fps=job.fps,
            inputs=[job.model, job.config],
            recording_name=f"mocapcam {job.name}",
        )
        s = run.summary
        return JobResult(
            job.input,
            job.name,
            "done",
            frames=s.frames,
            tracked_fraction=s.tracked_fraction,
            elapsed_s=time.perf_counter() - t0,
            outputs=dict(outs),
        )
    except MocapcamError as e:
        return _failed(job, str(e), e.exit_code, t0)
    except Exception as e:  # noqa: BLE001 - a bug or a library's error: this file fails alone
        return _failed(job, f"{type(e).__name__}: {e}", EXIT_INTERNAL, t0)


def _failed(job: Job, error: str, code: int, t0: float) -> JobResult:
    return JobResult(
        job.input, job.name, "failed", elapsed_s=time.perf_counter() - t0, error=error,
        exit_code=code,
    )  # fmt: skip


# ---------------------------------------------------------------------------- engines
class Engine(Protocol):
    """Runs a picklable function over items; results as they complete, as (index, result)."""

    name: str
    workers: int

    def imap_unordered(
        self, fn: Callable[[Any], Any], items: Sequence[Any]
    ) -> Iterator[tuple[int, Any]]: ...

    def close(self) -> None: ...


class SerialEngine:
    """In this process, one item after the other."""

    name, workers = "local", 1

    def imap_unordered(self, fn, items):
        for i, it in enumerate(items):
            yield i, fn(it)

    def close(self) -> None:
        pass


class ProcessEngine:
    """A pool of `jobs` spawned worker processes on this machine."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.workers = jobs
        self.pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))

    def imap_unordered(self, fn, items):
        from concurrent.futures import as_completed

        futures = {self.pool.submit(fn, it): i for i, it in enumerate(items)}
        for f in as_completed(futures):
            yield futures[f], _result(f.result)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class DaskEngine:
    """dask.distributed: a scheduler at `address`, or a LocalCluster of `jobs` processes."""

    name = "dask"

    def __init__(self, jobs: int, address: str | None = None) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise UsageError(
                "--engine dask needs dask.distributed: pip install -e '.[cluster]'"
            ) from None
        self.cluster = None
        if address:
            try:
                self.client = Client(address, timeout="20s")
            except (OSError, TimeoutError) as e:
                raise InputError(f"--cluster {address}: cannot reach the scheduler ({e})") from None
        else:
            self.cluster = LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self.client = Client(self.cluster)
        self.workers = len(self.client.scheduler_info()["workers"]) or jobs

    def imap_unordered(self, fn, items):
        from distributed import as_completed

        futures = [self.client.submit(fn, it, pure=False) for it in items]
        index = {f.key: i for i, f in enumerate(futures)}
        for f in as_completed(futures):
            yield index[f.key], _result(f.result)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


class RayEngine:
    """Ray: `ray.init(address)` or a local Ray of `jobs` CPUs; one remote task per item."""

    name = "ray"

    def __init__(self, jobs: int, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise UsageError("--engine ray needs Ray: pip install ray") from None
        self.ray = ray
        kw: dict[str, Any] = {"address": address} if address else {"num_cpus": jobs}
        ray.init(include_dashboard=False, log_to_driver=False, **kw)
        self.workers = int(ray.cluster_resources().get("CPU", jobs))

    def imap_unordered(self, fn, items):
        remote = self.ray.remote(num_cpus=1)(_call)
        refs = [remote.remote(fn, it) for it in items]
        index = {r: i for i, r in enumerate(refs)}
        pending = list(refs)
        while pending:
            (ref,), pending = self.ray.wait(pending, num_returns=1)
            yield index[ref], _result(lambda r=ref: self.ray.get(r))

    def close(self) -> None:
        self.ray.shutdown()


def _call(fn: Callable[[Any], Any], item: Any) -> Any:
    """fn(item): a plain function for Ray (which refuses builtins and callables)."""
    return fn(item)


def _result(get: Callable[[], Any]) -> Any:
    """A task's result, or the exception that killed its worker (returned, not raised)."""
    try:
        return get()
    except Exception as e:  # noqa: BLE001 - the task's error, or its worker died: the caller decides
        return e


def open_engine(engine: str = "local", jobs: int = 1, cluster: str | None = None) -> Engine:
    """Make an engine (see the module docstring)."""
    if engine not in ENGINES:
        raise UsageError(f"--engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    if cluster and engine == "local":
        raise UsageError("--cluster needs --engine dask or ray")
    if engine == "dask":
        return DaskEngine(jobs, cluster)
    if engine == "ray":
        return RayEngine(jobs, cluster)
    return SerialEngine() if jobs == 1 else ProcessEngine(jobs)


# ------------------------------------------------------------------------------ batch
def run_batch(
    jobs: Sequence[Job],
    engine: str = "local",
    n_jobs: int = 1,
    cluster: str | None = None,
    on_result: Callable[[JobResult], None] | None = None,
) -> list[JobResult]:
    """Run every job (skipped ones cost nothing) -> results in the jobs' order."""
    results: list[JobResult | None] = [None] * len(jobs)
    todo = [i for i, j in enumerate(jobs) if not j.skip]
    for i, j in enumerate(jobs):
        if j.skip:
            results[i] = run_job(j)
            if on_result:
                on_result(results[i])  # type: ignore[arg-type]
    if todo:
        eng = open_engine(engine, min(n_jobs, len(todo)) if engine == "local" else n_jobs, cluster)
        try:
            for k, r in eng.imap_unordered(run_job, [jobs[i] for i in todo]):
                i = todo[k]
                if isinstance(r, BaseException):
                    r = _failed(
                        jobs[i], f"worker died: {type(r).__name__}: {r}", EXIT_INTERNAL, 0.0
                    )
                results[i] = r
                if on_result:
                    on_result(results[i])  # type: ignore[arg-type]
        finally:
            eng.close()
    return [r for r in results if r is not None]


def format_table(results: Sequence[JobResult], wall_s: float | None = None) -> str:
    """The per-file summary: status, frames, tracked %, seconds, fps, output or error."""
    rows = [("input", "status", "frames", "tracked", "seconds", "fps", "outputs / error")]
    for r in results:
        fps = f"{r.frames / r.elapsed_s:.1f}" if r.status == "done" and r.elapsed_s > 0 else ""
        rows.append(
            (
                str(r.input),
                r.status,
                str(r.frames) if r.status == "done" else "",
                f"{100 * r.tracked_fraction:.0f}%" if r.status == "done" else "",
                f"{r.elapsed_s:.1f}" if r.status != "skipped" else "",
                fps,
                r.error if r.status == "failed" else _common_outputs(r.outputs),
            )
        )
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]) - 1)]
    lines = [
        "  ".join(v.ljust(w) for v, w in zip(row[:-1], widths)) + "  " + row[-1] for row in rows
    ]
    n = {s: sum(r.status == s for r in results) for s in ("done", "skipped", "failed")}
    tail = f"{n['done']} done, {n['skipped']} skipped, {n['failed']} failed"
    if wall_s is not None:
        tail += f"; {wall_s:.1f} s wall"
    return "\n".join([*lines, tail])


def _common_outputs(outputs: dict[str, Path]) -> str:
    if not outputs:
        return ""
    paths = list(outputs.values())
    stem = paths[0].with_suffix("")
    if all(p.with_suffix("") == stem for p in paths):
        return f"{stem}.{{{','.join(p.suffix.lstrip('.') for p in paths)}}}"
    return " ".join(str(p) for p in paths)


def exit_code(results: Iterable[JobResult]) -> int:
    """0 when no job failed, else the exit code of the first failure."""
    return next((r.exit_code or EXIT_INTERNAL for r in results if r.status == "failed"), 0)


# ------------------------------------------------------------------ parallel training
_ENGINE: list[Engine] = []


@contextlib.contextmanager
def use_engine(
    engine: str = "local", jobs: int = 1, cluster: str | None = None
) -> Iterator[Engine]:
    """Within the block, `parallel_map` runs on this engine (`mocapcam train --jobs`)."""
    eng = open_engine(engine, jobs, cluster)
    _ENGINE.append(eng)
    try:
        yield eng
    finally:
        _ENGINE.remove(eng)
        eng.close()


def engine_workers() -> int:
    """Workers of the engine set by `use_engine` (1 without one)."""
    return _ENGINE[-1].workers if _ENGINE else 1


def parallel_map(fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
    """[fn(x) for x in items] on the engine set by `use_engine` (in order; serial without
    one). fn and items must pickle (a top-level function, arrays). A task's exception is
    raised here."""
    items = list(items)
    if not _ENGINE or _ENGINE[-1].workers <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    out: list[Any] = [None] * len(items)
    for i, r in _ENGINE[-1].imap_unordered(fn, items):
        if isinstance(r, BaseException):
            raise r
        out[i] = r
    return out
