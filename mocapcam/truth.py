"""Ground truth of a synth-video clip (its .npz), compared with a model's pose estimates.

One home for what `run --truth` and `eval-track` both need: the truth's poses re-encoded
in the model's pose space, converted to the skeleton's Euler channels once at load, and
the RMS joint-angle error of estimates against them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .errors import InputError

__all__ = ["GroundTruth"]


@dataclass(frozen=True)
class GroundTruth:
    """presence (F,) bool; x (F, P) pose vectors in the model's space, NaN where no person is
    in the scene; euler (F, E) the same as Euler channels (degrees)."""

    presence: NDArray[np.bool_]
    x: NDArray[np.float64]
    euler: NDArray[np.float64]
    space: object

    @classmethod
    def load(cls, path: str | Path, space: object) -> GroundTruth:
        """Read a synth-video truth .npz for a model with pose space `space` (a PoseSpace)."""
        from .model import load_npz
        from .synth import truth_pose_vectors

        if space is None:
            raise InputError(f"ground truth {path}: the model has no skeleton to compare with")
        truth = load_npz(path, "ground-truth file")
        missing = [k for k in ("presence", "channels", "skeleton", "in_scene") if k not in truth]
        if missing:
            raise InputError(f"ground truth {path}: not a synth-video truth (no {missing[0]!r})")
        try:
            x = truth_pose_vectors(truth, space)
        except (ValueError, KeyError, IndexError) as e:
            raise InputError(f"ground truth {path}: does not fit the model's skeleton ({e})")
        presence = np.asarray(truth["presence"], bool)
        if presence.shape != (len(x),):
            raise InputError(f"ground truth {path}: presence {presence.shape} vs {len(x)} poses")
        euler = np.full((len(x), len(space.euler_names)), np.nan)
        ok = np.all(np.isfinite(x), axis=1)
        if ok.any():
            euler[ok] = space.euler(x[ok])
        return cls(presence, x, euler, space)

    def __len__(self) -> int:
        return len(self.presence)

    def errors_deg(self, x_est: NDArray[np.float64], frames: NDArray[np.int64]) -> NDArray:
        """RMS joint-angle error (degrees) of estimates x_est (N, P) at frame indices (N,);
        -1 where the person is absent, the frame is beyond the truth, or x_est is NaN."""
        from .pose import rms_angle_error_deg

        frames = np.asarray(frames, np.int64)
        e = np.full(len(frames), -1.0)
        inside = (frames >= 0) & (frames < len(self))
        ok = inside.copy()
        ok[inside] &= self.presence[frames[inside]]
        ok &= np.all(np.isfinite(x_est), axis=1)
        ok[ok] &= np.all(np.isfinite(self.euler[frames[ok]]), axis=1)
        if ok.any():
            e[ok] = rms_angle_error_deg(self.space.euler(x_est[ok]), self.euler[frames[ok]])
        return e

    def error_deg(self, x_est: NDArray[np.float64], frame: int) -> float | None:
        """The error of one pose vector (P,) at one frame, or None when it is unknown."""
        e = float(self.errors_deg(np.asarray(x_est, float)[None], np.array([frame]))[0])
        return e if e >= 0 else None
