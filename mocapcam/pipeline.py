"""The frame pipeline: source -> background -> descriptor -> model -> tracker -> sinks.

A stream: `Pipeline.process(frames)` is a generator of `FrameResult`, one per frame, holding
no more than the current frame (the tracker's smoothing history is bounded per frame).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .config import Config, Interval, Rule, validate
from .containers import Frame, FrameResult, LaggedPose, SmoothedTrack
from .model import PoseModel

#: Poses per forward-kinematics call of `Pipeline.joints` (bounded temporaries).
JOINTS_BLOCK = 512


@dataclass(frozen=True)
class RunConfig:
    """[run]: what `mocapcam run` computes and logs.

    top_k: hypotheses per frame kept in results (paper: best of the top 4).
    solution_probability: modes above this count as 'solutions' (paper Fig. 4: 0.1).
    track: run the Condensation tracker (needs a model with dynamics).
    recordings_dir: where recordings go by default.
    decode_thread: `mocapcam run` decodes in a thread beside the processing (a few frames
    ahead, `sources.Prefetched`): less wall time when a second core is free, the same
    CPU time.
    """

    top_k: int = 4
    solution_probability: float = 0.1
    track: bool = True
    recordings_dir: str = "recordings"
    decode_thread: bool = True

    constraints: ClassVar[dict[str, Rule]] = {
        "top_k": Interval(1, 32),
        "solution_probability": Interval(0.0, 1.0, "neither"),
    }

    def __post_init__(self) -> None:
        validate(self)


@dataclass
class StageTimes:
    """Accumulated seconds per stage (for `mocapcam bench` and the progress bar)."""

    seconds: dict[str, float] = field(default_factory=dict)
    frames: int = 0

    def add(self, stage: str, dt: float) -> None:
        self.seconds[stage] = self.seconds.get(stage, 0.0) + dt

    def ms_per_frame(self) -> dict[str, float]:
        n = max(self.frames, 1)
        return {k: 1000.0 * v / n for k, v in self.seconds.items()}


class Pipeline:
    """Stateful per-stream pipeline. One `process` call per stream.

    joints: fill FrameResult.hypotheses_joints / track_joints (forward kinematics of the
    top-k modes and of the tracker's pose, one batched call per frame). Pass False when no
    consumer reads them (evaluation on pose vectors, benchmarks without a sink): the
    results then carry None there and the "joints" stage costs nothing.
    """

    def __init__(
        self, model: PoseModel, cfg: Config, seed: int | None = None, joints: bool = True
    ) -> None:
        from .background import BackgroundSubtractor
        from .synthesis import Synthesis
        from .tracker import CondensationTracker

        if model.descriptor is None:
            from .errors import ModelError

            raise ModelError(
                "this model was trained from precomputed descriptors and has no "
                "shape-context codebook: it cannot run on images"
            )
        self.model = model
        self.cfg = cfg
        self.background = BackgroundSubtractor(cfg.background)
        self.tracker = (
            CondensationTracker(model.dynamics, cfg.tracker, seed=seed, space=model.pose_space)
            if cfg.run.track and model.dynamics is not None
            else None
        )
        self.synthesis = (
            Synthesis(model.pose_space, cfg.synthesis)
            if cfg.synthesis.enabled and model.pose_space is not None
            else None
        )
        self.times = StageTimes()
        self._last_contour: NDArray[np.float32] | None = None
        self._last_estimate = None
        self.reused = 0  # frames whose estimate was reused (unchanged silhouette)
        #: the clock of the stage times (bench: time.thread_time, CPU time of this thread)
        self.clock = time.perf_counter
        self._index: list[int] = []  # frame index and time of each tracker update
        self._time_ns: list[int] = []
        self._lag_seen = -1  # the tracker update whose fixed-lag pose was output last
        self.space = model.pose_space
        self.with_joints = bool(joints) and self.space is not None

    def joints(self, x: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """(..., P) pose vectors -> (..., J, 3) camera-frame mm joints (NaN rows stay NaN).
        Forward kinematics in blocks of JOINTS_BLOCK poses: its temporaries (~5 KB per pose)
        stay bounded for a whole smoothed trajectory (10,000 frames at once: +67 MB)."""
        if self.space is None:
            return None
        flat = x.reshape(-1, x.shape[-1])
        ok = np.all(np.isfinite(flat), axis=1)
        out = np.full((flat.shape[0], len(self.space.joint_names), 3), np.nan)
        rows = np.flatnonzero(ok)
        for lo in range(0, len(rows), JOINTS_BLOCK):
            r = rows[lo : lo + JOINTS_BLOCK]
            out[r] = self.space.joints_camera(flat[r])
        return out.reshape(*x.shape[:-1], len(self.space.joint_names), 3)

    def step(self, frame: Frame) -> FrameResult:
        clock = self.clock
        t0 = clock()
        sil = self.background.apply(frame)  # a Frame: its decoder's small frame and luma
        t1 = clock()
        self.times.add("background", t1 - t0)
        estimate = None
        if sil.present and self._same_contour(sil.contour):
            # the silhouette has not changed (a person standing still in a static scene):
            # descriptor and estimate are functions of the contour, so they are reused
            estimate = self._last_estimate
            self.reused += 1
        elif sil.present:
            z = self.model.descriptor.transform_contour(sil.contour)
            t2 = clock()
            self.times.add("descriptor", t2 - t1)
            estimate = self.model.estimate_descriptors(z[None])[0]
            t1 = clock()
            self.times.add("model", t1 - t2)
            if self.synthesis is not None:  # analysis by synthesis: modes vs the silhouette
                estimate = self.synthesis.reweight(estimate, sil)
                t2, t1 = t1, clock()
                self.times.add("synthesis", t1 - t2)
            self._last_contour, self._last_estimate = sil.contour, estimate
        track = None
        if self.tracker is not None:
            track = self.tracker.update(estimate, sil)
            self._index.append(frame.index)
            self._time_ns.append(frame.time_ns)
        lag_pose = self._new_lagged()
        t3 = clock()
        self.times.add("tracker", t3 - t1)
        hyp_j = probs = track_j = None
        lagged = None
        k = 0
        if estimate is not None:
            k = min(self.cfg.run.top_k, len(estimate.density.weights))
            probs = estimate.density.weights[:k]
        if self.with_joints:
            # one forward-kinematics call for the k modes and the tracker's pose
            poses = [estimate.density.means[:k]] if estimate is not None else []
            tracked = track is not None and track.tracked
            if tracked:
                poses.append(track.pose[None])  # type: ignore[union-attr]
            if lag_pose is not None:
                poses.append(lag_pose[2][None])
            if poses:
                j = self.joints(np.concatenate(poses) if len(poses) > 1 else poses[0])
                if estimate is not None:
                    hyp_j = j[:k]  # type: ignore[index]
                if tracked:
                    track_j = j[k if estimate is not None else 0]  # type: ignore[index]
                if lag_pose is not None:
                    lagged = LaggedPose(*lag_pose, joints=j[-1])  # type: ignore[index]
            self.times.add("joints", clock() - t3)
        elif lag_pose is not None:
            lagged = LaggedPose(*lag_pose)
        self.times.frames += 1
        return FrameResult(frame, sil, estimate, track, hyp_j, probs, track_j, lagged=lagged)

    def _new_lagged(self) -> tuple[int, int, NDArray[np.float64]] | None:
        """(frame index, time_ns, pose) of the tracker's fixed-lag output when this update
        gave a new one for a frame where the tracker was on, else None."""
        lag = self.tracker.fixed_lag() if self.tracker is not None else None
        if lag is None or lag[0] <= self._lag_seen:
            return None
        f, pose = lag
        self._lag_seen = f
        if not np.all(np.isfinite(pose)):
            return None
        return self._index[f], self._time_ns[f], np.asarray(pose, np.float64)

    def _same_contour(self, contour: NDArray[np.float32]) -> bool:
        last = self._last_contour
        return last is not None and last.shape == contour.shape and np.array_equal(last, contour)

    def smoothed(self) -> SmoothedTrack | None:
        """The tracker's smoothed trajectory over the frames processed so far (None without
        a tracker or before the first frame), with its joints when the model has a skeleton."""
        if self.tracker is None or not self._index:
            return None
        pose = np.asarray(self.tracker.smooth(), np.float64)
        joints = self.joints(pose) if self.space is not None else None
        return SmoothedTrack(
            frame=np.asarray(self._index, np.int64),
            time_ns=np.asarray(self._time_ns, np.int64),
            pose=pose,
            joints=joints,
        )

    def prime(self, source: object) -> bool:
        """Prime the background model from a seekable file source before the run.

        A source with `iter_sample_frames` (a video file) gives `cfg.background.prime_frames`
        frames spread over the clip, from which the background is estimated (a person in
        view from the first frame). Live sources have none: nothing happens. Returns True
        when the model was primed. (Hook of the background stage; `run_stream` calls it.
        Cost: decoding up to 20 s of the file once more, before the first frame, and the
        background's own estimate from the samples.)
        """
        n = self.cfg.background.prime_frames
        sample = getattr(source, "iter_sample_frames", None)
        if n <= 0 or not callable(sample) or self.background.frames_seen > 0:
            return False
        seen = 0

        def counted(frames: Iterable) -> Iterator:
            nonlocal seen
            for f in frames:
                seen += 1
                yield f

        # one full-size frame at a time: the background keeps them at its processing scale
        self.background.prime(counted(sample(n)))
        return seen > 0

    def process(self, frames: Iterable[Frame]) -> Iterator[FrameResult]:
        for frame in frames:
            yield self.step(frame)
