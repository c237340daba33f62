"""The floor-reflection rule of the shadow removal (`shadow_reflection_margin`, condition 7
of `_remove_shadows_opencv`): on a glossy floor the shoes' and trousers' reflection lies
right under the feet, within the legs' reach, and stayed with the person (the shared real
clip: docs/results/floor_reflection.txt)."""

import numpy as np

from mocapcam.background import BackgroundConfig, BackgroundSubtractor

WALL = (170, 172, 168)
ALL = (slice(0, None), slice(0, None))


def _scene(glossy: bool, seed: int = 0):
    """(fg, img, bg, person, below) of an 80 x 60 crop: a light wall above row 40, a floor
    below (dark grey, glossy; or mid grey); a person with a red top (rows 4-34) and legs
    down to row 62. glossy: black trousers (ratio 0.3 to the floor), white soles (rows
    63-64), under them their reflection (rows 65-74, the floor 0.78 of itself); else
    trousers of the floor's grey (0.7 of it: shadow-like), a red hand over the thigh
    (rows 50-52), no reflection. below: the reflection's pixels."""
    rng = np.random.default_rng(seed)
    h, w = 80, 60
    bg = np.empty((h, w, 3), np.float64)
    bg[:40] = WALL
    bg[40:] = (60, 62, 64) if glossy else (120, 121, 119)
    img = bg.copy()
    person = np.zeros((h, w), bool)
    below = np.zeros((h, w), bool)
    img[4:35, 18:42] = (40, 40, 150)
    person[4:35, 18:42] = True
    ratio = 0.3 if glossy else 0.7
    for x0 in (20, 32):  # the legs
        img[35:63, x0 : x0 + 8] = ratio * bg[35:63, x0 : x0 + 8]
        person[35:63, x0 : x0 + 8] = True
        if glossy:
            img[63:65, x0 - 1 : x0 + 10] = (235, 235, 235)  # the soles
            person[63:65, x0 - 1 : x0 + 10] = True
            # the reflection fades away from the contact row: 0.70 -> 0.88 of the floor
            fade = np.linspace(0.70, 0.88, 10)[:, None, None]
            img[65:75, x0 - 1 : x0 + 10] = fade * bg[65:75, x0 - 1 : x0 + 10]
            below[65:75, x0 - 1 : x0 + 10] = True
    if not glossy:
        img[50:53, 14:24] = (30, 40, 160)  # a hand
        person[50:53, 14:24] = True
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    fg = ((person | below) * 255).astype(np.uint8)
    return fg, img, bg.astype(np.uint8), person, below


def _remove(fg, img, bg, margin: float) -> np.ndarray:
    sub = BackgroundSubtractor(BackgroundConfig(shadow_reflection_margin=margin))
    sub._background = lambda: bg  # the learned background: the empty scene
    out = sub._remove_shadows(fg, img, ALL)
    assert np.array_equal(out, sub._remove_shadows_opencv(fg, img, bg)), margin
    return out


def test_reflection_under_the_feet_is_trimmed() -> None:
    """The reflection under the soles goes (but its top 2 rows, the contact row), the legs
    and soles stay; without the rule it is kept whole (within the legs' reach); the
    compiled stage equals its OpenCV / NumPy formulation."""
    margin = 0.15  # the value measured on the shared clip (the default is off)
    for seed in (0, 1, 2):
        fg, img, bg, person, below = _scene(glossy=True, seed=seed)
        off = _remove(fg, img, bg, 0.0)
        on = _remove(fg, img, bg, margin)
        assert np.count_nonzero(off[below]) > 0.9 * np.count_nonzero(below), seed
        assert np.count_nonzero(on[67:][below[67:]]) == 0, seed
        assert np.count_nonzero(on[person] == 0) <= 0.02 * np.count_nonzero(person), seed


def test_same_hue_trousers_on_a_floor_of_their_grey_are_kept() -> None:
    """Trousers of the floor's grey, shadow-like all down the legs: the bottom rows are
    all candidates but of the legs' own ratio, not lighter than them: kept."""
    margin = 0.15
    for seed in (0, 1, 2):
        fg, img, bg, person, _ = _scene(glossy=False, seed=seed)
        off = _remove(fg, img, bg, 0.0)
        on = _remove(fg, img, bg, margin)
        assert np.array_equal(on, off), seed
        assert np.count_nonzero(on[person] == 0) <= 0.02 * np.count_nonzero(person), seed


def _shoes(leg_ratio: float, shoe_ratio: float, seed: int):
    """(fg, img, bg, shoes) of an 80 x 60 crop: a light plain floor (200) below row 40, legs
    of ratio leg_ratio down to row 57 and shoes of the floor's hue, shoe_ratio of it, rows
    58-64 (a uniform shoe, no reflection under it)."""
    rng = np.random.default_rng(seed)
    h, w = 80, 60
    bg = np.empty((h, w, 3), np.float64)
    bg[:40] = WALL
    bg[40:] = (200, 201, 199)
    img = bg.copy()
    person = np.zeros((h, w), bool)
    img[4:35, 18:42] = (40, 40, 150)
    person[4:35, 18:42] = True
    for x0 in (20, 32):
        img[35:58, x0 : x0 + 8] = leg_ratio * bg[35:58, x0 : x0 + 8]
        person[35:58, x0 : x0 + 8] = True
        img[58:65, x0 - 1 : x0 + 10] = shoe_ratio * bg[58:65, x0 - 1 : x0 + 10]
        person[58:65, x0 - 1 : x0 + 10] = True
    img = np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8)
    shoes = person.copy()
    shoes[:58] = False
    return (person * 255).astype(np.uint8), img, bg.astype(np.uint8), shoes


def test_shoes_of_the_floors_hue_under_dark_trousers_are_kept() -> None:
    """Black trousers on a light floor (too dark for a shadow candidate) over shoes of the
    floor's hue darker than it: the shoes' rows are all candidates and lighter than the
    legs, as a reflection's, but uniform, where a reflection fades away from the contact
    row: kept (without the fade test 21% of their pixels were)."""
    for leg, shoe, seed in ((0.15, 0.5, 0), (0.15, 0.8, 1), (0.2, 0.7, 2), (0.2, 0.9, 3)):
        fg, img, bg, shoes = _shoes(leg, shoe, seed)
        on = _remove(fg, img, bg, 0.15)
        assert np.count_nonzero(on[shoes]) >= 0.95 * np.count_nonzero(shoes), (leg, shoe)
