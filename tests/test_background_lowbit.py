"""Tests of the background stage on low-bitrate video (issue 10.1): the tuned low-bitrate
conditions render deterministically from a seed and go through a real low-bitrate H.264
round trip."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.conditions import CONDITIONS, _decode, _encode, render_condition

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
