"""Tests of mocapcam.conditions: the background condition suite renders deterministically
from a seed, and contract 7 (frames, truth masks, pipeline masks) has the right shapes."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import BANDAI, ROOT

from mocapcam.conditions import (
    CONDITIONS,
    Condition,
    clip_scores,
    condition,
    condition_masks,
    render_condition,
)
from mocapcam.errors import InputError

#: A small, short version of the hardest settings (grey on grey, shadows, towards the camera).
TINY = Condition(
    "tiny",
    "test",
    {
        "width": 160,
        "height": 120,
        "duration_s": 3.0,
        "gap_s": 0.3,
        "clothing": "grey",
        "wall": "plain",
        "shadow_strength": 0.5,
        "noise_sigma": 4.0,
        "light_amplitude": 0.1,
        "directions": (0.0, 180.0),
    },
    seed=3,
)


def _frames(cond: Condition, seed: int | None = None, n: int = 30):
    it, total = render_condition(cond, BANDAI, seed)
    out = [(f.copy(), m.copy()) for _, (f, m, _) in zip(range(n), it)]
    return np.stack([f for f, _ in out]), np.stack([m for _, m in out]), total


def test_conditions_render_deterministically_from_a_seed() -> None:
    a, ma, n = _frames(TINY)
    b, mb, _ = _frames(TINY)
    assert n == 90 and np.array_equal(a, b) and np.array_equal(ma, mb)
    c, _, _ = _frames(TINY, seed=4)
    assert not np.array_equal(a, c)  # another seed: another scene and noise
    assert ma[:9].sum() == 0 and ma[12:].any()  # empty start, then the person


def test_panel_wall_and_dark_room_render_deterministically() -> None:
    """The held-out conditions' new settings: a board-panel wall, a darker room."""
    dark = Condition("tiny-dark", "test", {**TINY.video, "wall": "panels", "exposure": 0.45})
    a, ma, _ = _frames(dark, n=12)
    b, mb, _ = _frames(dark, n=12)
    assert np.array_equal(a, b) and np.array_equal(ma, mb)
    lit, _, _ = _frames(Condition("tiny-lit", "test", {**TINY.video, "wall": "panels"}), n=12)
    assert a.mean() < 0.6 * lit.mean()  # the same scene at 45% exposure (+ the same noise)


def test_every_preset_is_valid_and_named_once() -> None:
    assert sum(c.held_out for c in CONDITIONS) >= 3  # reported apart, not tuned on
    names = [c.name for c in CONDITIONS]
    assert len(set(names)) == len(names) >= 12
    sizes = {(c.config().width, c.config().height) for c in CONDITIONS}
    assert {(640, 480), (1280, 720)} <= sizes
    for c in CONDITIONS:
        c.config()  # every override is a valid SynthVideoConfig
        for clip in c.clips:
            assert (BANDAI / f"{clip}.bvh").is_file()
    with pytest.raises(InputError, match="unknown condition"):
        condition("nope")


def test_condition_masks_contract() -> None:
    clip = condition_masks(TINY, BANDAI, encode=False, keep_frames=True)
    T = len(clip.presence)
    assert clip.frames is not None and clip.frames.shape == (T, 120, 160, 3)
    assert clip.truth.shape == clip.pipeline.shape == (T, 120, 160)
    assert clip.truth.dtype == clip.pipeline.dtype == bool
    assert np.array_equal(clip.presence, clip.truth.reshape(T, -1).any(1))
    assert np.array_equal(clip.detected, clip.pipeline.reshape(T, -1).any(1))
    r = clip_scores(clip)
    assert r["false_positive_rate"] == 0.0 and r["mean_iou"] > 0.7, r


@pytest.mark.skipif(not (ROOT / "mocapcam" / "data" / "demo.mp4").exists(), reason="no demo")
def test_video_source_samples_frames_for_priming() -> None:
    from mocapcam.sources import open_source

    src = open_source("video", ROOT / "mocapcam" / "data" / "demo.mp4")
    frames = src.sample_frames(12)
    assert len(frames) == 12 and all(f.shape == (src.size[1], src.size[0], 3) for f in frames)
    assert not np.array_equal(frames[0], frames[-1])


@pytest.mark.parametrize("encode", [False, True])
def test_cached_clip_is_reused_and_gives_the_same_masks(tmp_path, encode: bool) -> None:
    cond = Condition("tiny-cache", "test", {**TINY.video, "duration_s": 1.5}, seed=3)
    a = condition_masks(cond, BANDAI, encode=encode, cache=tmp_path, keep_frames=True)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert len(files) == 2 and not any("partial" in f for f in files), files
    b = condition_masks(cond, BANDAI, encode=encode, cache=tmp_path, keep_frames=True)
    assert np.array_equal(a.frames, b.frames) and np.array_equal(a.truth, b.truth)
    assert np.array_equal(a.pipeline, b.pipeline) and np.array_equal(a.visible, b.visible)
    # another seed is another clip, not the cached one
    c = condition_masks(cond, BANDAI, encode=encode, cache=tmp_path, seed=9, keep_frames=True)
    assert len(list(tmp_path.iterdir())) == 4 and not np.array_equal(a.frames, c.frames)
