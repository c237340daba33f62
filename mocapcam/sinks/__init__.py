"""Result sinks: Rerun recordings (`rerun_sink`) and MCAP logs with Foxglove schemas (`mcap_sink`).

Import the submodules directly (`from mocapcam.sinks.rerun_sink import RerunSink`); this package
itself only holds what both share (body sides, joint-array checks) and imports neither
rerun nor mcap.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..containers import FrameResult
from ..errors import ShapeError


def joint_sides(joint_names: Sequence[str]) -> NDArray[np.int64]:
    """Side of each joint: 1 right, 2 left, 0 centre, shape (J,).

    Right: names ending in "_R"/"_r"/"Right"/".R" or starting with "r"/"R" followed by an upper-case
    letter or "_" (CMU "rfemur", "rhand"), or "right"; left likewise with "L"/"l"/"left".
    """
    out = np.zeros(len(joint_names), np.int64)
    for i, n in enumerate(joint_names):
        low = n.lower()
        for side, ch, word in ((1, "r", "right"), (2, "l", "left")):
            if (
                low.endswith(("_" + ch, "." + ch, word))
                or low.startswith((word, ch + "_"))
                or (len(n) > 1 and n[0].lower() == ch and _cmu_limb(low[1:]))
            ):
                out[i] = side
                break
    return out


def _cmu_limb(rest: str) -> bool:
    """CMU ASF limb names after their r/l prefix."""
    return rest in {
        "hipjoint",
        "femur",
        "tibia",
        "foot",
        "toes",
        "clavicle",
        "humerus",
        "radius",
        "wrist",
        "hand",
        "fingers",
        "thumb",
        "shoulder",
        "elbow",
        "knee",
        "ankle",
        "hip",
    }


def check_joints(result: FrameResult, n_joints: int) -> None:
    """ShapeError unless hypotheses_joints is (K, J, 3) and track_joints (J, 3) for J = n_joints."""
    hj, tj = result.hypotheses_joints, result.track_joints
    if hj is not None and (np.ndim(hj) != 3 or np.shape(hj)[1:] != (n_joints, 3)):
        raise ShapeError(
            f"FrameResult.hypotheses_joints must be an array of shape (_, {n_joints}, 3), "
            f"got {np.shape(hj)}"
        )
    if tj is not None and np.shape(tj) != (n_joints, 3):
        raise ShapeError(
            f"FrameResult.track_joints must be an array of shape ({n_joints}, 3), got {np.shape(tj)}"
        )
