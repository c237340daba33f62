"""The Python API: `mocapcam.track(source) -> Track`, and the run-then-export step that the
CLI, the batch runner and the API share.

>>> import mocapcam
>>> track = mocapcam.track(mocapcam.DEMO_VIDEO, max_frames=90)   # the embedded demo clip
>>> len(track), track.fps
(90, 30.0)
>>> track.joints.shape          # (frames, joints, xyz): mm, camera axes, pelvis-relative
(90, 21, 3)
>>> int(track.tracked.sum()) > 30   # the person walks in at about frame 33
True
>>> [(start, end)] = track.to_bvh("demo.bvh")["takes"]   # one take, first tracked frame on
>>> 25 <= start <= 45, end
(True, 90)
>>> track.to_csv("demo.csv")["files"], track.to_trc("demo.trc")["files"]
(['demo.csv'], ['demo.trc'])

Frame rates: a video and an MCAP log carry their own; an image folder has none (give
`fps`, else 30 is taken, with a warning). The tracker's dynamics, learned at the training
rate, are resampled to the source's rate (`Dynamics.at_fps`) before the stream starts.
"""

from __future__ import annotations

import dataclasses
import logging
import tempfile
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

log = logging.getLogger("mocapcam")

DEMO_VIDEO = Path(__file__).resolve().parent / "data" / "demo.mp4"
EXPORT_FORMATS = ("bvh", "csv", "trc", "c3d")


# ------------------------------------------------------------------------ frame rate
def source_kind(source: str | Path | int) -> str:
    """ "camera" for an int, "images" for a folder of images, "mcap" for .mcap or a
    rosbag2 folder (metadata.yaml), else "video"."""
    if isinstance(source, int):
        return "camera"
    p = Path(source)
    if p.is_dir():
        return "mcap" if (p / "metadata.yaml").is_file() else "images"
    return "mcap" if p.suffix.lower() == ".mcap" else "video"


def stream_fps(kind: str, source: Any, fps: float | None = None) -> float:
    """The frame rate of an opened source: `fps` when given, else the source's own (video
    container, MCAP log times); an image folder has none: 30, with a warning."""
    if fps is not None:
        if not (np.isfinite(fps) and fps > 0):
            raise InputError(f"--fps must be a number > 0, got {fps}")
        return float(fps)
    if kind in ("images", "folder"):
        warnings.warn(
            "an image folder has no timing: taking 30 fps (give --fps for the real rate)",
            stacklevel=2,
        )
    rate = float(getattr(source, "fps", 0.0) or 0.0)
    return rate if rate > 0 else 30.0


def model_at_fps(model: Any, fps: float) -> Any:
    """The model with its tracker dynamics resampled to `fps` (the same model when they
    already run at that rate, or it has none). `Dynamics.at_fps` warns when it cannot."""
    dyn = getattr(model, "dynamics", None)
    if dyn is None or abs(float(dyn.fps) - fps) < 1e-6 * fps:
        return model
    if not hasattr(dyn, "at_fps"):  # pragma: no cover - older dynamics
        warnings.warn(
            f"the tracker's dynamics run at {dyn.fps:g} fps and cannot be resampled to the "
            f"source's {fps:g} fps: tracking assumes {dyn.fps:g} fps",
            stacklevel=2,
        )
        return model
    log.info("mocapcam: tracker dynamics resampled from %g to %g fps", dyn.fps, fps)
    return dataclasses.replace(model, dynamics=dyn.at_fps(fps))


# --------------------------------------------------------------------- run + exports
@dataclass(frozen=True)
class RunResult:
    """summary: run_stream's RunSummary; poses: the `--poses-out` arrays (when kept);
    export: export_track's summary (when exports were asked for)."""

    summary: Any
    poses: dict[str, NDArray[Any]] | None = None
    export: dict[str, Any] | None = None


def run_with_exports(
    kind: str,
    spec: Any,
    *,
    outputs: Any = None,
    exports: Mapping[str, str | Path | None] | None = None,
    export_options: Any = None,
    keep_poses: bool = False,
    **run_kw: Any,
) -> RunResult:
    """`run_stream(kind, spec, outputs=outputs, **run_kw)` (which runs the tracker's
    dynamics at the source's rate), then the exports {"bvh"|"csv"|"trc"|"c3d": path} from
    the stream's poses (through a temporary `--poses-out` when none is asked for). The
    export paths are checked with the other outputs before the stream starts."""
    from .atomic import check_outputs, hold_locks
    from .run import RunOutputs

    outputs = outputs if outputs is not None else RunOutputs(rerun=False)
    exports = {k: Path(v) for k, v in (exports or {}).items() if v is not None}
    bad = [k for k in exports if k not in EXPORT_FORMATS]
    if bad:
        raise InputError(f"unknown export format {bad[0]!r} (one of {', '.join(EXPORT_FORMATS)})")
    spec_path = None if kind == "camera" or spec is None else Path(str(spec))
    labelled = {**outputs.labelled(), **{f"--{k}-out": p for k, p in exports.items()}}
    check_outputs(labelled, [spec_path, run_kw.get("truth"), *run_kw.get("inputs", ())])
    # the exports are written after the stream: their locks are taken before it starts
    with hold_locks({f"--{k}-out": p for k, p in exports.items()}):
        return _run_and_export(kind, spec, outputs, exports, export_options, keep_poses, run_kw)


def _run_and_export(
    kind: str,
    spec: Any,
    outputs: Any,
    exports: dict[str, Path],
    export_options: Any,
    keep_poses: bool,
    run_kw: dict[str, Any],
) -> RunResult:
    """The stream, then the exports from its poses (`run_with_exports`)."""
    from .export import PoseTrack, export_track
    from .model import load_npz
    from .run import run_stream

    want = bool(exports) or keep_poses
    arrays = None
    with tempfile.TemporaryDirectory(prefix="mocapcam-") as tmp:
        temporary = want and outputs.poses is None
        if temporary:
            outputs = dataclasses.replace(outputs, poses=Path(tmp) / "poses.npz")
        summary = run_stream(kind, spec, outputs=outputs, **run_kw)
        if want:
            arrays = load_npz(outputs.poses, "poses")
        if temporary:
            kept = {k: v for k, v in summary.outputs.items() if k != "--poses-out"}
            summary = dataclasses.replace(summary, outputs=kept)
    ex = None
    if exports:
        ex = export_track(PoseTrack.from_arrays(arrays), **exports, options=export_options)  # type: ignore[arg-type]
    return RunResult(summary, arrays if keep_poses else None, ex)


# ---------------------------------------------------------------------------- Track
class Track:
    """Per-frame results of one tracked stream (N frames; P pose dims, J joints, K modes).

    frame (N,), time (N,) s, tracked (N,) bool, presence (N,) p(human), pose (N, P) the
    tracker's filtered pose vector (NaN when off; the top mode when the tracker is off in
    a tracker-less run), smoothed (N, P) the smoothed trajectory, joints (N, J, 3) mm
    (camera axes, pelvis-relative), hypotheses (N, K, P) and probabilities (N, K) the
    particle set's modes; joint_names (J,), fps, space (the PoseSpace: `space.euler(x)`
    gives the skeleton's Euler angles). `to_bvh` / `to_csv` / `to_trc` / `to_c3d` write
    the exports (mocapcam.export) and return their summary.
    """

    def __init__(self, arrays: Mapping[str, NDArray[Any]], space: Any, fps: float) -> None:
        self.arrays = dict(arrays)
        self.space = space
        self.fps = float(fps)

    def __len__(self) -> int:
        return len(self.arrays["frame"])

    def __repr__(self) -> str:
        return f"Track({len(self)} frames at {self.fps:g} fps, {int(self.tracked.sum())} tracked)"

    def _a(self, key: str) -> NDArray[Any]:
        return self.arrays[key]

    frame = property(lambda self: self._a("frame"))
    time = property(lambda self: self._a("time"))
    tracked = property(lambda self: self._a("tracked").astype(bool))
    presence = property(lambda self: self._a("presence"))
    pose = property(lambda self: self._a("pose"))
    smoothed = property(lambda self: self._a("smoothed"))
    joints = property(lambda self: self._a("joints"))
    hypotheses = property(lambda self: self._a("hypotheses"))
    probabilities = property(lambda self: self._a("probabilities"))
    joint_names = property(lambda self: tuple(str(n) for n in self._a("joint_names")))

    @classmethod
    def load(cls, path: str | Path, space: Any = None) -> Track:
        """From a `mocapcam run ... --poses-out` file."""
        from .export import PoseTrack
        from .model import load_npz

        arrays = load_npz(path, "poses file")
        pt = PoseTrack.from_arrays(arrays, space=space, what=str(path))
        return cls(arrays, pt.space, pt.fps)

    def save(self, path: str | Path) -> Path:
        """The arrays as a `--poses-out` file (atomic)."""
        from .model import atomic_savez

        atomic_savez(path, {**self.arrays, "fps": np.array(self.fps)})
        return Path(path)

    def _export(self, fmt: str, path: str | Path, **options: Any) -> dict[str, Any]:
        from .export import ExportOptions, PoseTrack, export_track

        pt = PoseTrack.from_arrays(self.arrays, space=self.space, fps=self.fps)
        return export_track(pt, **{fmt: path}, options=ExportOptions(**options))

    def to_bvh(self, path: str | Path, **options: Any) -> dict[str, Any]:
        """BVH (gaps="fill"|"split", fov_deg, units, ... as in ExportOptions)."""
        return self._export("bvh", path, **options)

    def to_csv(self, path: str | Path, **options: Any) -> dict[str, Any]:
        return self._export("csv", path, **options)

    def to_trc(self, path: str | Path, **options: Any) -> dict[str, Any]:
        return self._export("trc", path, **options)

    def to_c3d(self, path: str | Path, **options: Any) -> dict[str, Any]:
        return self._export("c3d", path, **options)


def track(
    source: str | Path | int,
    *,
    kind: str | None = None,
    model: str | Path | Any | None = None,
    config: str | Path | None = None,
    fps: float | None = None,
    max_frames: int | None = None,
    seed: int | None = None,
    topic: str | None = None,
    progress: bool = False,
) -> Track:
    """Track the person in a video file (or camera index, image folder, MCAP log) -> Track.

    kind: "video" | "camera" | "images" | "mcap" (default: from the source). model: a
    model path or a loaded PoseModel (default: the bundled one). fps: the source's frame
    rate when it has no timing (image folders, MCAP without log times).
    """
    from .config import load_config
    from .model import PoseModel

    kind = kind or source_kind(source)
    m = model if isinstance(model, PoseModel) else PoseModel.load(model)
    cfg = load_config(config)
    run = run_with_exports(
        kind,
        source,
        model=m,
        cfg=cfg,
        inputs=[config, None if isinstance(model, PoseModel) else model],
        seed=int(seed) if seed is not None else int(cfg.train.seed),
        max_frames=max_frames,
        fps=fps,
        keep_poses=True,
        topic=topic,
        progress=progress,
    )
    poses = run.poses or {}
    return Track(poses, m.pose_space, float(poses.get("fps", fps or 30.0)))
