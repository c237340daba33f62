"""The Python API: mocapcam.track(...) -> Track, its exports, the frame-rate handling."""

from __future__ import annotations

import doctest
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

import mocapcam
import mocapcam.api
from mocapcam.api import DEMO_VIDEO, Track, model_at_fps, stream_fps
from mocapcam.errors import InputError
from mocapcam.export import read_trc
from mocapcam.model import PoseModel
from mocapcam.motion import read_bvh


@pytest.fixture(scope="module")
def model() -> PoseModel:
    return PoseModel.load(None)


@pytest.fixture(scope="module")
def demo_track(model: PoseModel) -> Track:
    return mocapcam.track(DEMO_VIDEO, model=model, max_frames=80)


def test_the_module_example(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The doctest at the top of mocapcam/api.py (the README's example) runs as written."""
    monkeypatch.chdir(tmp_path)
    res = doctest.testmod(mocapcam.api, optionflags=doctest.ELLIPSIS)
    assert res.attempted >= 6 and res.failed == 0
    # the take runs from the first tracked frame (25-45, asserted by the doctest) to frame 90
    assert 45 <= read_bvh(tmp_path / "demo.bvh").n_frames <= 65


def test_track_results(demo_track: Track) -> None:
    t = demo_track
    n = len(t)
    assert n == 80 and t.fps == 30.0
    P = t.space.dim
    assert t.pose.shape == t.smoothed.shape == (n, P)
    assert t.hypotheses.shape[0] == n and t.hypotheses.shape[2] == P
    assert t.probabilities.shape == t.hypotheses.shape[:2]
    assert t.joints.shape == (n, len(t.joint_names), 3)
    on = t.tracked
    # the scene is empty up to frame 22; 23-26 show less than half of the person at the
    # border (boxes 31-92 px high of 186): not tracked; on once most of the body is in
    assert not on[:27].any() and on[40:].all()
    assert np.all(np.isfinite(t.smoothed[on])) and np.all(np.isnan(t.smoothed[~on]))
    np.testing.assert_allclose(t.probabilities[on].sum(axis=1), 1.0, atol=1e-4)
    np.testing.assert_allclose(np.diff(t.time), 1 / 30.0, atol=1e-3)


def test_track_exports_and_reload(demo_track: Track, tmp_path: Path) -> None:
    s = demo_track.to_trc(tmp_path / "d.trc", gaps="split")
    names, _, markers = read_trc(tmp_path / "d.trc")
    assert s["takes"] and tuple(names) == demo_track.joint_names
    assert np.isnan(markers[:27]).all() and np.isfinite(markers[45:]).all()
    back = Track.load(demo_track.save(tmp_path / "d.npz"))
    assert len(back) == len(demo_track) and back.fps == demo_track.fps
    np.testing.assert_array_equal(back.smoothed, demo_track.smoothed)


def test_missing_input_is_one_clear_error(model: PoseModel, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="nope.mp4"):
        mocapcam.track(tmp_path / "nope.mp4", model=model)


def test_dynamics_follow_the_source_rate(model: PoseModel) -> None:
    assert model.dynamics.fps == 30.0
    assert model_at_fps(model, 30.0) is model
    m25 = model_at_fps(model, 25.0)
    assert m25.dynamics.fps == 25.0 and model.dynamics.fps == 30.0  # a copy, not a change
    assert m25.pose_space is model.pose_space


def test_fps_of_sources() -> None:
    class Src:
        fps = 24.0

    assert stream_fps("video", Src()) == 24.0
    assert stream_fps("mcap", Src(), fps=12.5) == 12.5
    with pytest.warns(UserWarning, match="no timing"):
        assert stream_fps("images", Src()) == 24.0
    with pytest.raises(InputError, match="fps"):
        stream_fps("images", Src(), fps=0.0)


def _image_folder(path: Path, n: int) -> Path:
    cap = cv2.VideoCapture(str(DEMO_VIDEO))
    path.mkdir()
    for i in range(n):
        ok, im = cap.read()
        assert ok
        cv2.imwrite(str(path / f"f{i:04d}.png"), im)
    return path


def test_image_folder_takes_fps(model: PoseModel, tmp_path: Path) -> None:
    folder = _image_folder(tmp_path / "frames", 45)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # fps given: no "no timing" warning
        t = mocapcam.track(folder, model=model, fps=25.0)
    assert t.fps == 25.0 and len(t) == 45
    np.testing.assert_allclose(np.diff(t.time), 1 / 25.0, atol=1e-6)
    with pytest.warns(UserWarning, match="no timing"):
        t30 = mocapcam.track(folder, model=model, max_frames=5)
    assert t30.fps == 30.0
