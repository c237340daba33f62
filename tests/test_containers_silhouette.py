"""Silhouette: a whole mask, or a crop of it whose full mask is built only when read."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from mocapcam.containers import Silhouette
from mocapcam.errors import ShapeError

NO_CONTOUR = np.zeros((0, 2), np.float32)


def _crop_sil(h: int = 72, w: int = 128) -> tuple[Silhouette, np.ndarray]:
    rng = np.random.default_rng(3)
    crop = (255 * (rng.random((30, 20)) > 0.4)).astype(np.uint8)
    full = np.zeros((h, w), np.uint8)
    full[10:40, 50:70] = crop
    sil = Silhouette.from_crop(crop, (50, 10), (h, w), 1.0, NO_CONTOUR, (50, 10, 20, 30), True)
    return sil, full


def test_crop_silhouette_builds_its_mask_once_on_first_read() -> None:
    sil, full = _crop_sil()
    assert sil.shape == (72, 128) and sil._mask is None  # not built by construction
    c, x, y = sil.crop
    assert (x, y) == (50, 10) and c.shape == (30, 20)
    assert sil._mask is None  # nor by reading the crop or the shape
    m = sil.mask
    assert m.dtype == np.uint8 and np.array_equal(m, full)
    assert sil.mask is m  # kept


def test_whole_mask_silhouette_is_its_own_crop() -> None:
    mask = np.zeros((6, 9), np.uint8)
    mask[2, 3] = 255
    sil = Silhouette(mask, 0.5, NO_CONTOUR, (6, 4, 2, 2), True)
    assert sil.mask is mask and sil.shape == (6, 9)
    c, x, y = sil.crop
    assert c is mask and (x, y) == (0, 0)
    kw = Silhouette(mask=mask, scale=0.5, contour=NO_CONTOUR, bbox=(6, 4, 2, 2), present=True)
    assert kw.mask is mask and kw.bbox == (6, 4, 2, 2) and kw.scale == 0.5 and kw.present


def test_absent_silhouette_from_an_empty_crop() -> None:
    empty = np.zeros((0, 0), np.uint8)
    sil = Silhouette.from_crop(empty, (0, 0), (720, 1280), 1.0, NO_CONTOUR, (0, 0, 0, 0), False)
    assert sil.mask.shape == (720, 1280) and not sil.mask.any()


def test_validation_errors() -> None:
    with pytest.raises(ShapeError, match=r"Silhouette.mask must be an array of shape \(_, _\)"):
        Silhouette(np.zeros((4, 4, 3), np.uint8), 1.0, NO_CONTOUR, (0, 0, 0, 0), False)
    with pytest.raises(ShapeError, match=r"Silhouette.contour must be an array of shape \(_, 2\)"):
        Silhouette(np.zeros((4, 4), np.uint8), 1.0, np.zeros((3, 3)), (0, 0, 0, 0), False)
    with pytest.raises(ShapeError, match=r"Silhouette.crop must be an array"):
        Silhouette.from_crop(
            np.zeros(4, np.uint8), (0, 0), (4, 4), 1.0, NO_CONTOUR, (0,) * 4, False
        )
    for origin in ((-1, 0), (0, -1), (120, 0), (0, 50)):
        with pytest.raises(ShapeError, match="is not inside a mask of shape"):
            Silhouette.from_crop(
                np.zeros((30, 20), np.uint8), origin, (72, 128), 1.0, NO_CONTOUR, (0,) * 4, False
            )


def test_read_only_and_pickles_as_its_crop() -> None:
    sil, full = _crop_sil()
    with pytest.raises(AttributeError, match="read-only"):
        sil.bbox = (0, 0, 0, 0)  # type: ignore[misc]
    for other in (pickle.loads(pickle.dumps(sil)), copy.deepcopy(sil)):
        assert other._mask is None and other.shape == sil.shape and other.bbox == sil.bbox
        assert np.array_equal(other.mask, full) and np.array_equal(other.contour, sil.contour)
    whole = Silhouette(full, 1.0, NO_CONTOUR, (50, 10, 20, 30), True)
    assert np.array_equal(pickle.loads(pickle.dumps(whole)).mask, full)
    assert "128x72" in repr(sil)
