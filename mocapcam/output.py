"""`--poses-out`: per-frame tracker output in the PRED.npz naming of `mocapcam predict`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .containers import FrameResult
from .model import PoseModel, atomic_savez


class PosesWriter:
    """Collects per-frame results (a few hundred bytes a frame) and writes them atomically."""

    def __init__(self, path: str | Path, model: PoseModel, n_modes: int = 4) -> None:
        self.path = Path(path)
        self.model = model
        self.k = n_modes
        self.P = len(model.pose_names)
        self.rows: dict[str, list] = {
            k: []
            for k in ("tracked", "hypotheses", "probabilities", "pose", "frame", "time", "presence")
        }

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

    def close(self, tracker=None) -> None:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        n = len(out["frame"])
        if n == 0:
            out["hypotheses"] = np.zeros((0, self.k, self.P), np.float32)
            out["probabilities"] = np.zeros((0, self.k), np.float32)
            out["pose"] = np.zeros((0, self.P), np.float32)
        out["smoothed"] = (
            np.asarray(tracker.smooth(), dtype=np.float32)
            if tracker is not None and n
            else out["pose"].copy()
        )
        out["pose_names"] = np.array(self.model.pose_names)
        sp = self.model.pose_space
        if sp is not None:
            J = np.full((n, len(sp.joint_names), 3), np.nan, np.float32)
            ok = np.all(np.isfinite(out["pose"]), axis=1)
            if ok.any():
                J[ok] = sp.joints_camera(out["pose"][ok].astype(np.float64))
            out["joints"] = J
            out["joint_names"] = np.array(sp.joint_names)
        atomic_savez(self.path, out)
