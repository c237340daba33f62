from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocapcam.augment import (
    AugmentConfig,
    augment_mask,
    augment_masks,
    mask_errors,
    refit_canvas,
    summarise_errors,
)
from mocapcam.errors import ConfigError

OFF = {
    "probability": 1.0,
    "offset_std": 0.0,
    "roughness": 0.0,
    "blur_max": 0.0,
    "concavity_prob": 0.0,
    "head_cut_prob": 0.0,
    "leg_loss_rate": 0.0,
    "feet_cut_prob": 0.0,
    "shadow_prob": 0.0,
    "missing_rate": 0.0,
    "extra_rate": 0.0,
    "border_prob": 0.0,
}


def _person(h: int = 128, w: int = 96) -> np.ndarray:
    """A stick-figure-like silhouette: head, torso, two legs apart (a concavity between)."""
    m = np.zeros((h, w), np.uint8)
    cv2.circle(m, (48, 14), 9, 255, -1)
    cv2.rectangle(m, (36, 24), (60, 70), 255, -1)
    cv2.rectangle(m, (36, 70), (44, 122), 255, -1)
    cv2.rectangle(m, (52, 70), (60, 122), 255, -1)
    return m


def test_mask_errors_of_a_perfect_and_a_dilated_mask() -> None:
    m = _person()
    e = mask_errors(m, m)
    assert e["iou"] == 1.0 and e["offset"] == 0.0 and e["missing_chunks"] == []
    assert e["feet_cut"] == 0.0 and e["head_cut"] == 0.0 and e["concavity_fill"] == 0.0
    big = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (7, 7)))
    d = mask_errors(m, big)
    H = 118.0  # rows 5..122 of the figure
    assert d["offset"] == pytest.approx(3.0 / H, abs=1.0 / H) and d["extra"] > 0.1
    cut = m.copy()
    cut[:24] = 0
    c = mask_errors(m, cut)
    assert c["head_cut"] == pytest.approx(19.0 / H, abs=1.5 / H) and c["feet_cut"] == 0.0
    s = summarise_errors([e, d, c, {"empty": True, "iou": 0.0}])
    assert (
        s["frames"] == 4 and s["empty_rate"] == 0.25 and s["head_cut_rate"] == pytest.approx(1 / 3)
    )


def test_augmentation_is_seeded_and_off_means_unchanged() -> None:
    masks = np.stack([_person()] * 6)
    on = AugmentConfig(enabled=True)
    a1, p1 = augment_masks(masks, np.random.default_rng(4), on)
    a2, p2 = augment_masks(masks, np.random.default_rng(4), on)
    assert np.array_equal(a1, a2) and np.array_equal(p1, p2)
    assert not np.array_equal(a1[p1], masks[p1])
    assert np.array_equal(a1[~p1], masks[~p1])
    off, picked = augment_masks(masks, np.random.default_rng(0), AugmentConfig(enabled=False))
    assert not picked.any() and np.array_equal(off, masks)
    same = augment_mask(masks[0], np.random.default_rng(1), AugmentConfig(**OFF))
    assert np.array_equal(same, masks[0])


@pytest.mark.parametrize(
    ("change", "check"),
    [
        ({"head_cut_prob": 1.0}, lambda e: e["head_cut"] >= 0.035),
        ({"feet_cut_prob": 1.0}, lambda e: e["feet_cut"] >= 0.015),
        (
            {"concavity_prob": 1.0, "concavity_size": (0.1, 0.1)},
            lambda e: e["concavity_fill"] > 0.5,
        ),
        ({"leg_loss_rate": 3.0}, lambda e: e["missing"] > 0.01),
        ({"offset_mean": 0.03}, lambda e: e["offset"] > 0.015),
        ({"border_prob": 1.0, "border_max": 0.3}, lambda e: e["missing"] > 0.01),
    ],
)
def test_each_degradation_does_what_it_says(change, check) -> None:
    m = _person()
    cfg = AugmentConfig(**{**OFF, **change})
    for seed in range(5):
        out = augment_mask(m, np.random.default_rng(seed), cfg)
        assert out.shape == m.shape and set(np.unique(out)) <= {0, 255}
        n, _ = cv2.connectedComponents(out)
        assert n == 2  # one person blob, as the background stage keeps
        assert check(mask_errors(m, out)), (change, seed)


def test_refit_canvas_fills_the_canvas() -> None:
    m = np.zeros((300, 200), np.uint8)
    m[100:200, 50:80] = 255
    c = refit_canvas(m, (128, 96))
    ys = np.nonzero(c)[0]
    assert ys.max() - ys.min() + 1 == pytest.approx(0.94 * 128, abs=2)


def test_bad_augment_config_names_the_key() -> None:
    with pytest.raises(ConfigError, match="head_cut_prob"):
        AugmentConfig(head_cut_prob=1.5)
    with pytest.raises(ConfigError, match="leg_loss_size"):
        AugmentConfig(leg_loss_size=(0.2, 0.1))
