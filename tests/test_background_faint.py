"""Faint shadows the person casts on the wall beside them (`weak_shadow_ratio`): weak pixels
that darken a textured wall uniformly are dropped; the same darkening over a plain wall
(clothing of the wall's hue) is kept."""

from __future__ import annotations

import numpy as np

from mocapcam.background import _faint_drop


def _scene(textured: bool):
    h, w = 60, 80
    bg = np.full((h, w, 3), 200, np.uint8)
    if textured:
        bg[::6] = 150  # mortar lines every 6 rows
        bg[:, ::10] = 150
    img = bg.copy()
    fg = np.zeros((h, w), np.uint8)
    fg[10:50, 20:35] = 255  # the person (strong)
    img[10:50, 20:35] = 40
    region = (slice(20, 45), slice(35, 55))  # beside the person, 7% darker
    img[region] = (bg[region].astype(np.float32) * 0.93).astype(np.uint8)
    diff = np.abs(img.astype(np.int16) - bg).max(axis=2).astype(np.uint8)
    thresh = np.full((h, w), 18, np.uint8)
    return diff, thresh, fg, img.reshape(h, -1), bg.reshape(h, -1), region


def _drop(textured: bool):
    diff, thresh, fg, img, bg, region = _scene(textured)
    out, n = _faint_drop(diff, thresh, fg, img, bg, 0, 0, 60, 80, 0.5, 0.85, 0.1, 24.0, 0.5, 6, 0.6)
    return out, n, region


def test_faint_shadow_on_a_textured_wall_is_dropped():
    out, n, region = _drop(True)
    assert n > 0
    assert out[region].mean() > 0.8  # most of the darkened patch (weak pixels) dropped
    assert out[:, :20].sum() == 0 and out[:, 56:].sum() == 0  # nothing elsewhere


def test_same_darkening_over_a_plain_wall_is_kept():
    out, n, _ = _drop(False)
    assert n == 0 and out.sum() == 0  # no texture to tell a shadow: it may be clothing


def test_strong_and_lighter_pixels_are_never_dropped():
    diff, thresh, fg, img, bg, region = _scene(True)
    img3 = img.reshape(60, 80, 3)
    img3[region] = np.minimum(bg.reshape(60, 80, 3)[region].astype(np.int16) + 12, 255)
    diff = np.abs(img3.astype(np.int16) - bg.reshape(60, 80, 3)).max(axis=2).astype(np.uint8)
    _, n = _faint_drop(
        diff, thresh, fg, img3.reshape(60, -1), bg, 0, 0, 60, 80, 0.5, 0.85, 0.1, 24.0, 0.5, 6, 0.6
    )
    assert n == 0  # lighter than the wall: not a shadow
