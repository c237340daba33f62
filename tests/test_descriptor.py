"""Tests of mocapcam.descriptor: shape contexts, codebook, invariances, persistence, errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from mocapcam.descriptor import (
    DescriptorConfig,
    ShapeContextDescriptor,
    contour_from_mask,
    sample_contour,
    shape_contexts,
)
from mocapcam.errors import ConfigError, ModelError, NotFittedError, ShapeError


def stick_mask(
    angles: np.ndarray, size: int = 240, scale: float = 1.0, shift=(0.0, 0.0)
) -> np.ndarray:
    """A stick-figure person (head, torso, two 2-segment arms and legs) as uint8 (size, size).

    angles: (8,) limb angles in radians from straight down: upper/lower arm L, R, upper/lower
    leg L, R (absolute, image plane). Drawn with thick lines; `scale` and `shift` (pixels)
    transform the figure about the image centre.
    """
    m = np.zeros((size, size), np.uint8)
    s = scale * size / 240.0
    cx, cy = size / 2 + shift[0], size / 2 + shift[1]

    def P(x: float, y: float) -> tuple[int, int]:
        return round(cx + x * s), round(cy + y * s)

    def limb(start, a1, a2, l1, l2, th):
        e = (start[0] + l1 * np.sin(a1), start[1] + l1 * np.cos(a1))
        f = (e[0] + l2 * np.sin(a2), e[1] + l2 * np.cos(a2))
        cv2.line(m, P(*start), P(*e), 255, max(1, int(th * s)))
        cv2.line(m, P(*e), P(*f), 255, max(1, int(th * s * 0.8)))

    cv2.circle(m, P(0, -85), max(1, int(11 * s)), 255, -1)
    cv2.ellipse(m, P(0, -40), (max(1, int(16 * s)), max(1, int(34 * s))), 0, 0, 360, 255, -1)
    a = angles
    limb((-8, -66), a[0], a[1], 30, 28, 9)
    limb((8, -66), a[2], a[3], 30, 28, 9)
    limb((-7, -8), a[4], a[5], 45, 45, 13)
    limb((7, -8), a[6], a[7], 45, 45, 13)
    return m


def random_poses(n: int, rng: np.random.Generator) -> np.ndarray:
    base = np.array([0.3, 0.1, -0.3, -0.1, 0.2, 0.0, -0.2, 0.0])
    return base + rng.normal(0, 0.5, (n, 8))


@pytest.fixture(scope="module")
def fitted() -> ShapeContextDescriptor:
    rng = np.random.default_rng(1)
    masks = [stick_mask(a) for a in random_poses(60, rng)]
    return ShapeContextDescriptor(DescriptorConfig(train_contexts=8000)).fit(masks, rng)


def _l1(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).sum())


def test_histogram_properties(fitted) -> None:
    z = fitted.transform_mask(stick_mask(random_poses(1, np.random.default_rng(5))[0]))
    assert z.shape == (100,) and z.dtype == np.float64
    assert np.all(z >= 0) and z.sum() == pytest.approx(1.0)
    assert np.count_nonzero(z) > 10  # soft votes spread over many centres


def test_translation_scale_invariance_and_mirror(fitted) -> None:
    rng = np.random.default_rng(7)
    poses = random_poses(8, rng)
    # an asymmetric pose (one arm raised sideways, one leg forward) for the mirror test
    asym = np.array([1.6, 1.2, -0.1, 0.0, 0.7, 0.3, -0.1, 0.0])
    # reference figures ~ 2x the 240-px design size on a 960-px canvas; variants 0.5x .. 2x
    ref = [fitted.transform_mask(stick_mask(a, 960, scale=0.5)) for a in poses]
    between = [_l1(ref[i], ref[j]) for i in range(len(ref)) for j in range(i + 1, len(ref))]
    typical = float(np.median(between))
    for a, z in zip(poses, ref):
        for k, shift in [
            (1.0, (170.0, -40.0)),
            (0.5, (-230.0, 120.0)),
            (2.0, (0.0, 0.0)),
            (0.7, (200.0, 190.0)),
        ]:
            zt = fitted.transform_mask(stick_mask(a, 960, scale=0.5 * k, shift=shift))
            assert _l1(z, zt) < 0.35 * typical, (k, shift, _l1(z, zt), typical)
    za = fitted.transform_mask(stick_mask(asym, 480))
    zm = fitted.transform_mask(stick_mask(asym, 480)[:, ::-1].copy())
    zs = fitted.transform_mask(stick_mask(asym, 480, shift=(30.0, 10.0)))
    assert _l1(za, zm) > 3 * _l1(za, zs)
    assert _l1(za, zm) > 0.5 * typical


def test_contour_and_mask_agree(fitted) -> None:
    m = stick_mask(random_poses(1, np.random.default_rng(2))[0])
    c = contour_from_mask(m)
    assert c.dtype == np.float32 and c.shape[1] == 2 and len(c) > 100
    np.testing.assert_allclose(fitted.transform_contour(c), fitted.transform_mask(m))
    # contours in full-frame coordinates (4x, offset) describe the same shape
    z4 = fitted.transform_contour(c * 4 + np.float32([500, 300]))
    assert _l1(z4, fitted.transform_mask(m)) < 1e-9
    zz = fitted.transform_masks([m, m > 0, c])
    assert zz.shape == (3, 100)
    np.testing.assert_allclose(zz[0], zz[1])
    np.testing.assert_allclose(zz[0], zz[2])


def test_shape_contexts_by_hand() -> None:
    # four points on a square: from (0,0) the others lie at angles 0, 90 (y down) and 45 deg
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    h = shape_contexts(p, n_radial=2, n_angular=8, r_inner=0.5, r_outer=2.0)
    assert h.shape == (4, 16)
    np.testing.assert_allclose(h.sum(axis=1), 1.0)
    # mean pairwise distance = (4 * 1 + 2 * sqrt 2) / 6; all points in range
    a = h[0].reshape(2, 8).sum(axis=0)  # angular profile of point 0
    # angle bins start at -pi: 0 rad -> bin 4, pi/4 -> bin 5, pi/2 -> bin 6
    np.testing.assert_allclose(a[[4, 5, 6]], 1 / 3)
    s = sample_contour(p, 8)
    np.testing.assert_allclose(s[:3], [[0, 0], [0.5, 0], [1, 0]])


def test_codebook_deterministic(fitted) -> None:
    rng = np.random.default_rng(1)
    masks = [stick_mask(a) for a in random_poses(60, rng)]
    again = ShapeContextDescriptor(DescriptorConfig(train_contexts=8000)).fit(masks, rng)
    np.testing.assert_array_equal(again.centres_, fitted.centres_)
    assert again.sigma_ == fitted.sigma_
    other = ShapeContextDescriptor(DescriptorConfig(train_contexts=8000)).fit(
        masks, np.random.default_rng(99)
    )
    assert not np.array_equal(other.centres_, fitted.centres_)


def test_persistence_roundtrip(fitted, tmp_path) -> None:
    arr = fitted.to_arrays("m.desc.")
    np.savez(tmp_path / "d.npz", **arr)
    with np.load(tmp_path / "d.npz", allow_pickle=False) as f:
        back = ShapeContextDescriptor.from_arrays(dict(f), "m.desc.")
    assert back.cfg == fitted.cfg
    m = stick_mask(random_poses(1, np.random.default_rng(3))[0])
    np.testing.assert_array_equal(back.transform_mask(m), fitted.transform_mask(m))
    with pytest.raises(ModelError, match="missing"):
        ShapeContextDescriptor.from_arrays(
            {k: v for k, v in arr.items() if "sigma" not in k}, "m.desc."
        )


def test_errors(fitted) -> None:
    with pytest.raises(NotFittedError):
        ShapeContextDescriptor().transform_mask(stick_mask(np.zeros(8)))
    with pytest.raises(ShapeError, match="at least"):
        fitted.transform_mask(np.zeros((50, 50), np.uint8))  # empty
    tiny = np.zeros((50, 50), np.uint8)
    tiny[10:12, 10:12] = 255
    with pytest.raises(ShapeError, match="at least"):
        fitted.transform_mask(tiny)
    assert fitted.describe_or_none(np.zeros((0, 2), np.float32)) is None
    with pytest.raises(ShapeError, match=r"\(N, 2\)"):
        fitted.transform_contour(np.zeros((30, 3)))
    with pytest.raises(ShapeError):
        fitted.transform_mask(np.zeros((5, 5, 3), np.uint8))
    with pytest.raises(ShapeError, match="none"):
        ShapeContextDescriptor().fit([])
    # all-foreground mask: the contour is the image border, still a valid (box) shape
    z = fitted.transform_mask(np.full((60, 40), 255, np.uint8))
    assert z.sum() == pytest.approx(1.0)
    with pytest.raises(ConfigError, match="r_outer"):
        DescriptorConfig(r_inner=1.0, r_outer=0.5)
    with pytest.raises(ConfigError, match="soft_neighbours"):
        DescriptorConfig(soft_neighbours=0)


def _reference_contexts(p, n_radial=5, n_angular=12, r_inner=0.125, r_outer=3.0):
    """Shape contexts the direct way: all ordered pairs, atan2 angles, log-radial bins."""
    p = np.asarray(p, np.float64)
    n = len(p)
    d = p[None, :, :] - p[:, None, :]  # d[i, j] = p_j - p_i
    r = np.hypot(d[..., 0], d[..., 1])
    mean_r = r.sum() / (n * (n - 1))
    edges = mean_r * np.exp(np.linspace(np.log(r_inner), np.log(r_outer), n_radial + 1)[1:])
    rb = np.searchsorted(edges, r, side="right")
    ab = np.floor((np.arctan2(d[..., 1], d[..., 0]) + np.pi) * n_angular / (2 * np.pi))
    ab = ab.astype(int) % n_angular
    h = np.zeros((n, n_radial * n_angular))
    for i in range(n):
        for j in range(n):
            if i != j and rb[i, j] < n_radial:
                h[i, rb[i, j] * n_angular + ab[i, j]] += 1
    return h / (n - 1)


@pytest.mark.parametrize("n_angular", [12, 8, 7])
def test_fast_contexts_match_the_direct_definition(n_angular: int) -> None:
    rng = np.random.default_rng(5)
    # pixel-like points: many pairs exactly on the axes (and, with 8 bins, exactly on a
    # 45-degree edge, where float rounding alone decides: so off-grid points there)
    grid = rng.integers(0, 40, (60, 2)).astype(float)
    if n_angular == 8:
        grid += rng.uniform(-0.3, 0.3, grid.shape)
    pts = np.vstack([grid, [[0, 0], [10, 0], [0, 10], [10, 10]]])
    fast = shape_contexts(pts, n_angular=n_angular)
    ref = _reference_contexts(pts, n_angular=n_angular)
    assert fast.shape == ref.shape
    # same counts except where float32 rounding puts a pair on the other side of an edge
    assert np.abs(fast - ref).sum() * (len(pts) - 1) <= 0.002 * len(pts) ** 2
