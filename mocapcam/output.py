"""`--poses-out`: per-frame tracker output in the PRED.npz naming of `mocapcam predict`.

The writer is a sink (context manager, `log`, `abort`) and checkpoints: every
`checkpoint_every` frames the frames so far are saved to its path (atomically, so the file
on disk is always a complete .npz), and on an error the frames up to the failing one are
saved. A checkpoint or an aborted run's file says so: `complete` is False and `smoothed`
is the unsmoothed pose (the smoother needs the whole stream).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .containers import FrameResult
from .export import frame_geometry
from .model import PoseModel, atomic_savez
from .sinks import SinkBase

_ROWS = ("tracked", "hypotheses", "probabilities", "pose", "frame", "time", "presence")
#: for the exports (mocapcam/export.py): silhouette box and foot point per frame
_GEOMETRY = ("bbox", "foot")


class PosesWriter(SinkBase):
    """Collects per-frame results (a few hundred bytes a frame) and writes them atomically.

    path: the .npz to write (run_stream gives the partial name of an `OutputFile`).
    tracker: the stream's CondensationTracker (its `smooth()` fills `smoothed` at the end)
    or None. checkpoint_every: frames between checkpoints (0 = only at the end).
    """

    def __init__(
        self,
        path: str | Path,
        model: PoseModel,
        n_modes: int = 4,
        tracker: Any = None,
        checkpoint_every: int = 1000,
        fps: float | None = None,
    ) -> None:
        self.path = Path(path)
        self.model = model
        self.k = n_modes
        self.P = len(model.pose_names)
        self.tracker = tracker
        self.checkpoint_every = int(checkpoint_every)
        self.rows: dict[str, list] = {k: [] for k in _ROWS + _GEOMETRY}
        self.fps = fps
        self.image_size = (0, 0)
        self._joints: list[NDArray[np.float32]] = []  # FK of the rows done so far, in blocks
        self._closed = False

    # ------------------------------------------------------------------ sink protocol
    def log(self, r: FrameResult) -> None:
        n0 = len(self.rows["frame"])
        try:
            self.add(r)
        except BaseException:  # Ctrl-C between two appends too: no half row is saved
            for rows in self.rows.values():
                del rows[n0:]
            raise
        n = len(self.rows["frame"])
        if self.checkpoint_every and n % self.checkpoint_every == 0:
            self._save(complete=False)

    def close(self) -> None:
        """Write the whole stream with the smoothed trajectory."""
        if not self._closed:
            self._closed = True
            self._save(complete=True)

    def abort(self) -> None:
        """Save the frames so far (marked incomplete); the last checkpoint stays if this fails."""
        if not self._closed:
            self._closed = True
            try:
                self._save(complete=False)
            except OSError:
                pass

    # ------------------------------------------------------------------ rows
    def add(self, r: FrameResult) -> None:
        H = np.full((self.k, self.P), np.nan)
        W = np.zeros(self.k)
        pose = np.full(self.P, np.nan)
        tracked = bool(r.track is not None and r.track.tracked)
        if tracked:
            m = min(self.k, len(r.track.mode_weights))
            H[:m], W[:m] = r.track.modes[:m], r.track.mode_weights[:m]
            pose = r.track.pose
        elif r.track is None and r.estimate is not None:  # no tracker: per-frame modes
            m = min(self.k, len(r.estimate.density.weights))
            H[:m], W[:m] = r.estimate.density.means[:m], r.estimate.density.weights[:m]
            pose = H[0]
        self.rows["tracked"].append(tracked)
        self.rows["hypotheses"].append(H.astype(np.float32))
        self.rows["probabilities"].append(W.astype(np.float32))
        self.rows["pose"].append(pose.astype(np.float32))
        self.rows["frame"].append(r.frame.index)
        self.rows["time"].append(r.frame.time_ns * 1e-9)
        self.rows["presence"].append(r.estimate.presence if r.estimate is not None else 0.0)
        bbox, foot = frame_geometry(r.silhouette)
        self.rows["bbox"].append(bbox)
        self.rows["foot"].append(foot)
        self.image_size = r.frame.size  # (w, h) without converting the frame

    def _joints_so_far(self, pose: NDArray[np.float32]) -> NDArray[np.float32]:
        """(N, J, 3) joints of every row, computing only the rows added since the last call."""
        sp = self.model.pose_space
        done = sum(len(b) for b in self._joints)
        new = pose[done:]
        J = np.full((len(new), len(sp.joint_names), 3), np.nan, np.float32)
        ok = np.all(np.isfinite(new), axis=1)
        if ok.any():
            J[ok] = sp.joints_camera(new[ok].astype(np.float64))
        self._joints.append(J)
        return np.concatenate(self._joints)

    def arrays(self, complete: bool) -> dict[str, NDArray[Any]]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        n = len(out["frame"])
        if n == 0:
            out["hypotheses"] = np.zeros((0, self.k, self.P), np.float32)
            out["probabilities"] = np.zeros((0, self.k), np.float32)
            out["pose"] = np.zeros((0, self.P), np.float32)
            out["bbox"] = np.zeros((0, 4), np.float32)
            out["foot"] = np.zeros((0, 2), np.float32)
        smooth = complete and self.tracker is not None and n
        out["smoothed"] = (
            np.asarray(self.tracker.smooth(), dtype=np.float32) if smooth else out["pose"].copy()
        )
        out["pose_names"] = np.array(self.model.pose_names)
        sp = self.model.pose_space
        if sp is not None:
            out["joints"] = self._joints_so_far(out["pose"])
            out["joint_names"] = np.array(sp.joint_names)
        out["complete"] = np.array(bool(complete))
        out["image_size"] = np.array(self.image_size, np.int64)
        if self.fps:
            out["fps"] = np.array(float(self.fps))
        if sp is not None:
            out.update(sp.to_arrays(""))  # the skeleton, for the BVH export
        return out

    def _save(self, complete: bool) -> None:
        atomic_savez(self.path, self.arrays(complete))
