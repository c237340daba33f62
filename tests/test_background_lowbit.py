"""Tests of the background stage on low-bitrate video (issue 10.1): the tuned low-bitrate
conditions render deterministically from a seed and go through a real low-bitrate H.264
round trip; the rim test (`_trim_rim`) equals its OpenCV formulation and trims what the
codec leaves around the person."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.background import BackgroundConfig, BackgroundSubtractor, _rim
from mocapcam.conditions import (
    CONDITIONS,
    _decode,
    _encode,
    clip_scores,
    condition_masks,
    render_condition,
)

LOWBIT = [c for c in CONDITIONS if c.name.startswith("lowbit-")]


def _small(cond, **video):
    """The condition at 160x120, 2 s long (the same settings otherwise)."""
    v = {**cond.video, "width": 160, "height": 120, "duration_s": 2.0, "gap_s": 0.3, **video}
    return dataclasses.replace(cond, video=v)


def _frames(cond, seed=None, n=20):
    it, _ = render_condition(cond, BANDAI, seed)
    return np.stack([f.copy() for _, (f, _, _) in zip(range(n), it)])


def test_lowbit_conditions_are_tuned_low_bitrate_and_unlike_the_held_out_one() -> None:
    held = {c.name: c for c in CONDITIONS if c.held_out}["held-panels-low-bitrate"]
    assert len(LOWBIT) >= 2
    for c in LOWBIT:
        assert not c.held_out and 32 <= c.crf <= 36
        assert c.seed != held.seed and c.config().wall != "panels"


@pytest.mark.parametrize("cond", LOWBIT, ids=lambda c: c.name)
def test_lowbit_conditions_render_deterministically_from_a_seed(cond) -> None:
    small = _small(cond)
    a, b = _frames(small), _frames(small)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _frames(small, seed=cond.seed + 1000))


def test_lowbit_round_trip_is_a_lower_bitrate(tmp_path) -> None:
    """The condition's crf reaches the encoder: a smaller file than synth-video's crf 23,
    and frames further from the rendered ones."""
    cond = _small(LOWBIT[0], start_empty=False)
    frames = _frames(cond, n=30)
    size, errs = {}, {}
    for crf in (23, cond.crf):
        path = tmp_path / f"crf{crf}.mp4"
        _encode(frames, (160, 120), 30.0, path, crf)
        size[crf] = path.stat().st_size
        back = np.stack([f.image for f in _decode(path)])
        errs[crf] = np.abs(back.astype(int) - frames).mean()
    assert size[cond.crf] < 0.7 * size[23] and errs[cond.crf] > errs[23]


def _blobs(rng, h, w):
    """A 0/255 mask of a few filled ellipses (holes, borders, thin parts) and a
    difference image that is strong inside and fades over a blurred rim."""
    m = np.zeros((h, w), np.uint8)
    for _ in range(3):
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        ax = (int(rng.integers(2, w // 2)), int(rng.integers(2, h // 2)))
        cv2.ellipse(m, c, ax, float(rng.uniform(0, 180)), 0, 360, 255, -1)
    cv2.circle(m, (w // 2, h // 2), 3, 0, -1)
    d = cv2.GaussianBlur(m.astype(np.float32) * rng.uniform(0.2, 0.8), (0, 0), 1.5)
    d += rng.uniform(0, 30, (h, w)).astype(np.float32)
    return m, np.clip(d, 0, 255).astype(np.uint8)


def test_rim_kernel_equals_its_opencv_formulation() -> None:
    rng = np.random.default_rng(7)
    for ratio, radius in ((0.3, 2), (0.5, 1), (0.9, 3)):
        sub = BackgroundSubtractor(BackgroundConfig(rim_ratio=ratio, rim_radius=radius))
        for _ in range(20):
            h, w = int(rng.integers(8, 60)), int(rng.integers(8, 60))
            m, d = _blobs(rng, h, w)
            big = np.zeros((h + 9, w + 5), np.uint8)  # the crop at (4, 2) of the image
            big[4 : 4 + h, 2 : 2 + w] = d
            got = m.copy()
            _rim(got, big, 4, 2, ratio, radius)
            assert np.array_equal(got, sub._trim_rim_opencv(m, d))
    # a mask that is all rim, all blend: kept whole
    m = np.zeros((6, 6), np.uint8)
    m[2:4, 2:4] = 255
    d = np.zeros((6, 6), np.uint8)
    got = m.copy()
    assert _rim(got, d, 0, 0, 1.0, 1) == 0 and np.array_equal(got, m)


def test_low_bitrate_rim_is_trimmed(tmp_path) -> None:
    """A short low-bitrate clip (lowbit-textured's settings, 3 s): x264's blur, ringing and
    block residue at the person's edge read as foreground; with the rim test the masks
    fit the truth better (mean IoU 0.933 without it, as on main before; 0.952 with it)."""
    cond = dataclasses.replace(LOWBIT[0], video={**LOWBIT[0].video, "duration_s": 3.0})
    ious = {}
    for ratio in (0.0, BackgroundConfig().rim_ratio):
        clip = condition_masks(cond, BANDAI, cfg=BackgroundConfig(rim_ratio=ratio), cache=tmp_path)
        ious[ratio] = clip_scores(clip)["mean_iou"]
    assert ious[0.0] < 0.94 and ious[BackgroundConfig().rim_ratio] > ious[0.0] + 0.012, ious


def _hem_scene():
    """(fg, img, bg, shadow, person) of a 60 x 90 crop: a wall (light grey) above row 30,
    a green floor below; a grey coat of the wall's chromaticity (ratio 0.5 on the wall)
    over rows 5-46, dark red legs below it down to row 52; a cast shadow on the floor
    under the coat's hem (rows 47-56, ratio 0.46) and beside the feet (rows 50-56, 0.70
    from column 56), its ratio drifting 0.015 per pixel between them as a low bitrate
    leaves it (only the part beside the feet, beyond the legs' reach, is sure shadow)."""
    h, w = 60, 90
    bg = np.empty((h, w, 3), np.uint8)
    bg[:30] = (170, 172, 168)
    bg[30:] = (56, 92, 74)
    img = bg.copy()
    person = np.zeros((h, w), bool)
    shadow = np.zeros((h, w), bool)
    ratio = np.full(w, 0.46)
    ratio[40:56] = 0.46 + 0.015 * np.arange(1, 17)
    ratio[56:] = 0.70
    for x in range(24, 86):
        for y in range(47 if x < 40 else 50, 57):
            img[y, x] = np.round(ratio[x] * (bg[y, x].astype(float) + 1) - 1)
            shadow[y, x] = True
    img[5:47, 20:42] = np.round(0.5 * (bg[5, 20].astype(float) + 1) - 1)  # the coat
    person[5:47, 20:42] = True
    for x0 in (22, 36):  # the legs
        img[47:53, x0 : x0 + 4] = (30, 30, 140)
        person[47:53, x0 : x0 + 4] = True
    shadow &= ~person
    fg = ((person | shadow) * 255).astype(np.uint8)
    return fg, img, bg, shadow, person


def test_shadow_under_a_coats_hem_joins_along_the_floor() -> None:
    """The join's steps along the floor (`shadow_floor_colour`, `shadow_floor_ratio`)
    take out the shadow under a coat's hem whose ratio drifted away from the sure
    shadow's, below the legs (the feet's rows; the steps never go up, so the part between
    the legs above their ends stays), and keep the coat (of the shadow's ratio, in front
    of the wall) and the legs; the compiled stage equals its OpenCV / NumPy formulation.
    Without the steps (as on main before) a third of the shadow stays (0.33 -> 0.13)."""
    fg, img, bg, shadow, person = _hem_scene()
    kept, below = {}, {}
    for floor in (-1, BackgroundConfig().shadow_floor_colour):
        sub = BackgroundSubtractor(BackgroundConfig(shadow_floor_colour=floor))
        sub._background = lambda: bg  # the learned background: the empty scene
        out = sub._remove_shadows(fg, img, (slice(0, None), slice(0, None)))
        assert np.array_equal(out, sub._remove_shadows_opencv(fg, img, bg))
        assert np.count_nonzero(out[person] == 0) <= 0.02 * np.count_nonzero(person), floor
        kept[floor] = np.count_nonzero(out[shadow]) / np.count_nonzero(shadow)
        below[floor] = np.count_nonzero(out[53:][shadow[53:]])
    new = BackgroundConfig().shadow_floor_colour
    assert kept[-1] > 0.3 and kept[new] < 0.2 and below[-1] > 50 and below[new] == 0, (
        kept,
        below,
    )
