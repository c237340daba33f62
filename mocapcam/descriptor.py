"""Silhouette -> the 100-D histogram of shape contexts (Agarwal & Triggs 2004/2006, ref. [1]).

Following Agarwal & Triggs (CVPR 2004 §2; PAMI 2006 §3.1) and Belongie, Malik & Puzicha
(PAMI 2002, shape contexts):

1. sample `n_points` points uniformly by arc length along the silhouette's outer contour;
2. at each point i, a log-polar histogram of the positions of all other points j:
   `n_radial` (5) logarithmic radial bins over [r_inner, r_outer] x the mean pairwise point
   distance (scale invariance), times `n_angular` (12) bins of the absolute image angle
   atan2(dy, dx) (not rotation-normalised, so left-right mirrored silhouettes differ).
   Each context is normalised by (n - 1) so that it does not depend on n: a 60-D vector;
3. vector-quantise each context against a codebook of `n_centres` (100) centres learned by
   k-means on contexts from training silhouettes, with a soft vote to the
   `soft_neighbours` nearest centres, Gaussian-weighted by distance;
4. the descriptor z = votes / n_points: a (100,) histogram summing to 1.

Too few contour points (an empty or tiny mask) raise `ShapeError`: callers should only
describe silhouettes with ``Silhouette.present``; use `describe_or_none` to get None instead.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from . import kernels
from .config import Interval, Rule, validate
from .errors import ModelError, NotFittedError, ShapeError
from .numerics import kmeans, sqdist

__all__ = [
    "DescriptorConfig",
    "ShapeContextDescriptor",
    "contour_from_mask",
    "sample_contour",
    "shape_contexts",
]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class DescriptorConfig:
    """Settings of the descriptor (TOML section ``[descriptor]``)."""

    #: Points sampled uniformly along the contour (ref. [1]: 400-500 edge points). The cost
    #: grows as n^2; 200 instead of 300 changes the bundled model's test errors by < 1 mm
    #: (docs/results/descriptor_speed.txt) at 0.6x the time.
    n_points: int = 200
    #: Log-polar bins: radial x angular (paper: 5 x 12 = 60-D contexts).
    n_radial: int = 5
    n_angular: int = 12
    #: Radial range, relative to the mean pairwise distance of the sampled points
    #: (Belongie et al.: 1/8 .. 2; Agarwal & Triggs: about 1/8 .. 3, so the outer ring
    #: spans most of the silhouette). Points nearer than r_inner count in the first ring;
    #: farther than r_outer are not counted.
    r_inner: float = 0.125
    r_outer: float = 3.0
    #: Codebook size (the descriptor's dimension; paper: 100).
    n_centres: int = 100
    #: Each context votes to this many nearest centres (1 = hard vector quantisation).
    soft_neighbours: int = 5
    #: Gaussian vote kernel width, as a multiple of the codebook's median
    #: context-to-nearest-centre distance (learned in fit).
    soft_sigma: float = 1.0
    #: Contexts drawn (at random, seeded) from the training silhouettes for k-means.
    train_contexts: int = 30000
    #: Lloyd iterations of k-means (after k-means++ seeding).
    kmeans_iters: int = 25
    #: Fewer contour points than this (before resampling) is an error.
    min_contour_points: int = 16
    seed: int = 0

    constraints: ClassVar[dict[str, Rule]] = {
        "n_points": Interval(20, 10_000),
        "n_radial": Interval(1, 64),
        "n_angular": Interval(1, 360),
        "r_inner": Interval(0.0, None, "neither"),
        "r_outer": Interval("r_inner", None, "neither"),
        "n_centres": Interval(2, 10_000),
        "soft_neighbours": Interval(1, "n_centres"),
        "soft_sigma": Interval(0.0, None, "neither"),
        "train_contexts": Interval("n_centres", 10_000_000),
        "kmeans_iters": Interval(1, 10_000),
        "min_contour_points": Interval(3, 10_000),
        "seed": Interval(0, 2**63 - 1),
    }

    def __post_init__(self) -> None:
        validate(self)

    @property
    def context_dim(self) -> int:
        """Dimension of one shape context (n_radial * n_angular)."""
        return self.n_radial * self.n_angular


# ---------------------------------------------------------------------- geometry
def contour_from_mask(mask: NDArray) -> NDArray[np.float32]:
    """Largest outer contour of a binary mask (h, w) (nonzero = inside); float32 (N, 2) (x, y).

    Every boundary pixel is kept (CHAIN_APPROX_NONE). An empty mask gives shape (0, 2).
    """
    if not isinstance(mask, np.ndarray) or mask.ndim != 2:
        got = getattr(mask, "shape", type(mask).__name__)
        raise ShapeError(f"mask must be an array of shape (h, w), got {got}")
    m = mask if mask.dtype == np.uint8 else (mask != 0).astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2), np.float32)
    big = max(contours, key=len)
    return big[:, 0, :].astype(np.float32)


def sample_contour(contour: NDArray, n: int) -> NDArray[np.float64]:
    """n points at equal arc-length steps along the closed polygon `contour` (N, 2); (n, 2).

    Starts at contour[0]; linear interpolation on the cumulative arc length (one compiled
    loop, kernels.sample_contour; `sample_contour_numpy` is the same with np.interp).
    """
    c = kernels.arg(contour, np.float64)  # the kernel's signature: writeable C
    out = kernels.sample_contour(c, int(n))
    if n and np.isnan(out[0, 0]) and np.all(np.isfinite(c)):
        raise ShapeError("contour has zero length (all points coincide)")
    return out


def sample_contour_numpy(contour: NDArray, n: int) -> NDArray[np.float64]:
    """`sample_contour` with NumPy (vectorised np.interp on the cumulative arc length): the
    reference formulation of the kernel (tests/test_kernels.py)."""
    c = np.asarray(contour, np.float64)
    closed = np.vstack([c, c[:1]])
    seg = np.sqrt(np.sum(np.diff(closed, axis=0) ** 2, axis=1))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        raise ShapeError("contour has zero length (all points coincide)")
    t = np.arange(n) * (total / n)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


@lru_cache(maxsize=8)
def _pair_rows(n: int, dim: int) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
    """Histogram row offsets of the circular pairs (i, i + s mod n), s = 1 .. n // 2, laid
    out (n // 2, n): i * dim (broadcast, (1, n)) and ((i + s) mod n) * dim ((n // 2, n)).
    Each unordered pair appears once, except for even n the last row (s = n / 2), where
    (i, i + n/2) and (i + n/2, i) are the same pair: that row counts one direction only."""
    h = n // 2
    i = np.arange(n)
    s = np.arange(1, h + 1)[:, None]
    return (i * dim).astype(np.int32)[None, :], (((i + s) % n) * dim).astype(np.int32)


@lru_cache(maxsize=8)
def _angle_tables(
    n_angular: int,
) -> tuple[NDArray[np.float32], NDArray[np.int16], NDArray[np.int16]]:
    """For n_angular divisible by 4: tan of the bin edges inside one quadrant, and the bin
    (bin 0 starting at -pi) of code = k + q * quadrant and of its reverse direction, where
    k counts the edges below |angle| from the x axis and quadrant = left + 2 lower."""
    q = n_angular // 4
    slopes = np.tan(np.arange(1, q) * (2 * np.pi / n_angular)).astype(np.float32)
    k = np.arange(q)
    lut = np.concatenate([2 * q + k, 4 * q - 1 - k, 2 * q - 1 - k, k]).astype(np.int16)
    return slopes, lut, ((lut + 2 * q) % n_angular).astype(np.int16)


def _angle_bins(
    dx: NDArray[np.float32], dy: NDArray[np.float32], n_angular: int
) -> tuple[NDArray[np.integer], NDArray[np.integer]]:
    """Angular bin of atan2(dy, dx) (bin 0 starting at -pi) and of the reverse direction.

    For n_angular divisible by 4 without atan2 and with few passes: the bin inside a
    quadrant from comparisons of |dy| with |dx| tan(edge), the quadrant from the signs, one
    table look-up (a direction exactly on an edge may fall on the other side than atan2's
    float rounding puts it)."""
    if n_angular % 4:
        scale = np.float32(n_angular / (2 * np.pi))
        ab = np.floor((np.arctan2(dy, dx) + np.float32(np.pi)) * scale).astype(np.intp)
        rev = np.floor((np.arctan2(-dy, -dx) + np.float32(np.pi)) * scale).astype(np.intp)
        return ab % n_angular, rev % n_angular
    slopes, lut, lut_rev = _angle_tables(n_angular)
    adx, ady = np.abs(dx), np.abs(dy)
    # quadrants as atan2's half-open intervals [0, 90), [90, 180], [-180, -90), [-90, 0):
    # a direction on an axis goes to the quadrant counter-clockwise of it (the 1e-6 tilt)
    e = np.float32(1e-6)
    code = (dx - e * dy < 0).view(np.int8) + np.int8(2) * (dy + e * dx < 0).view(np.int8)
    code *= np.int8(n_angular // 4)
    for t in slopes:
        code += (ady >= adx * t).view(np.int8)
    return lut.take(code), lut_rev.take(code)


def _shifted_rows(v2: NDArray[np.float32], rows: int, n: int) -> NDArray[np.float32]:
    """The read-only view (rows, n) of the doubled vector v2 (2n,) whose row s - 1 is
    v2[s : s + n] (no copy)."""
    step = v2.strides[0]
    return np.ndarray((rows, n), v2.dtype, v2, step, (step, step))


@lru_cache(maxsize=8)
def _radial_factors(n_radial: int, r_inner: float, r_outer: float) -> NDArray[np.float64]:
    """The ring edges (n_radial,) in units of the mean pairwise distance."""
    return np.exp(np.linspace(np.log(r_inner), np.log(r_outer), n_radial + 1)[1:])


def shape_contexts(
    points: NDArray,
    n_radial: int = 5,
    n_angular: int = 12,
    r_inner: float = 0.125,
    r_outer: float = 3.0,
) -> NDArray[np.float64]:
    """Log-polar shape contexts of n points (n, 2) -> (n, n_radial * n_angular).

    Belongie et al. 2002 eq. (1), as `shape_contexts_numpy` (which documents it): for
    n_angular divisible by 4 in one compiled loop over the pairs
    (kernels.shape_context_counts: the same float32 arithmetic and bins, the same counts),
    else with NumPy.
    """
    if n_angular % 4:
        return shape_contexts_numpy(points, n_radial, n_angular, r_inner, r_outer)
    p = kernels.arg(points, np.float32)
    slopes, lut, lut_rev = _angle_tables(n_angular)
    radial = _radial_factors(n_radial, float(r_inner), float(r_outer))
    out = kernels.shape_context_counts(p, n_radial, n_angular, radial, slopes, lut, lut_rev)
    if np.isnan(out[0, 0]):
        raise ShapeError("points have zero spread (all coincide)")
    return out


def shape_contexts_numpy(
    points: NDArray,
    n_radial: int = 5,
    n_angular: int = 12,
    r_inner: float = 0.125,
    r_outer: float = 3.0,
) -> NDArray[np.float64]:
    """Log-polar shape contexts of n points (n, 2) -> (n, n_radial * n_angular), NumPy (the
    reference formulation of the kernel, tests/test_kernels.py).

    Belongie et al. 2002 eq. (1): h_i(k) = #{q != p_i : (q - p_i) in bin(k)}, with radii
    normalised by the mean pairwise distance (Agarwal & Triggs 2006 §3.1) and counts
    divided by (n - 1). Bin index k = radial * n_angular + angular. Radial bins are
    logarithmic over [r_inner, r_outer] x mean distance (nearer points fall in the first,
    farther ones are not counted); the angle is the absolute image angle atan2(dy, dx)
    of q - p_i (image y down), bin 0 starting at -pi. Each unordered pair is computed once
    (the reverse direction is the opposite angle).
    """
    p = np.asarray(points, np.float32)
    n = p.shape[0]
    half = n // 2
    dim = (n_radial + 1) * n_angular  # one more ring: the pairs out of range, dropped below
    ri, rj = _pair_rows(n, dim)
    # every pair once as (i, i + s mod n), s = 1 .. n // 2: strided views of the doubled
    # coordinates, no gathers; row s - 1 holds p[i + s] - p[i]
    x2, y2 = np.concatenate([p[:, 0], p[:, 0]]), np.concatenate([p[:, 1], p[:, 1]])
    dx = _shifted_rows(x2, half, n) - x2[:n]
    dy = _shifted_rows(y2, half, n) - y2[:n]
    r2 = dx * dx + dy * dy
    dist = np.sqrt(r2)
    total = float(dist.sum(dtype=np.float64))
    if n % 2 == 0:  # the last row lists its pairs twice
        total -= 0.5 * float(dist[-1].sum(dtype=np.float64))
    mean_r = 2.0 * total / (n * (n - 1))
    if mean_r <= 0:
        raise ShapeError("points have zero spread (all coincide)")
    edges = mean_r * np.exp(np.linspace(np.log(r_inner), np.log(r_outer), n_radial + 1)[1:])
    # radial bin = number of edges <= r (n_radial = out of range), compared as squares
    rb = np.zeros(r2.shape, np.int16 if dim > 127 else np.int8)
    for e2 in (edges * edges).astype(np.float32):
        rb += (r2 >= e2).view(np.int8)
    ab, ab_rev = _angle_bins(dx, dy, n_angular)
    rb *= n_angular
    base = rb
    h = np.bincount((ri + (base + ab)).ravel(), minlength=n * dim)
    back = half - (n % 2 == 0)  # rows whose reverse direction is a new pair
    h += np.bincount((rj[:back] + (base[:back] + ab_rev[:back])).ravel(), minlength=n * dim)
    h = h.reshape(n, n_radial + 1, n_angular)[:, :n_radial].reshape(n, -1)
    return h.astype(np.float64) / (n - 1)


def _k_smallest(d: NDArray[np.float32], k: int) -> tuple[NDArray[np.intp], NDArray[np.float32]]:
    """Columns (n, k) and values (n, k) of the k smallest entries of each row of d (n, m),
    nearest first, by k rounds of argmin (for small k far cheaper than argpartition's
    per-row selection). d is overwritten (the picked entries become inf)."""
    rows = np.arange(d.shape[0])
    nn = np.empty((d.shape[0], k), np.intp)
    dk = np.empty((d.shape[0], k), d.dtype)
    for q in range(k):
        j = d.argmin(axis=1)
        nn[:, q] = j
        dk[:, q] = d[rows, j]
        d[rows, j] = np.inf
    return nn, dk


# ---------------------------------------------------------------------- descriptor
class ShapeContextDescriptor:
    """Histogram of shape contexts (Agarwal & Triggs 2004): silhouette -> (n_centres,) summing to 1.

    `fit` learns the codebook (`centres_`, (n_centres, n_radial * n_angular)) and the vote
    kernel width (`sigma_`); the transforms need a fitted codebook.
    """

    def __init__(self, cfg: DescriptorConfig | None = None) -> None:
        self.cfg = cfg or DescriptorConfig()
        self.centres_: NDArray[np.float64] | None = None
        self.sigma_: float | None = None
        self._c2: NDArray[np.float32] | None = None
        self._centres32: NDArray[np.float32] | None = None
        self._centres32_t: NDArray[np.float32] | None = None

    @property
    def dim(self) -> int:
        """Descriptor length (n_centres)."""
        return self.cfg.n_centres

    @property
    def fitted(self) -> bool:
        return self.centres_ is not None

    # ------------------------------------------------------------------ contexts
    def _points(self, contour: NDArray) -> NDArray[np.float64]:
        c = np.asarray(contour)
        if c.ndim != 2 or c.shape[1] != 2:
            raise ShapeError(f"contour must be an array of shape (N, 2), got {c.shape}")
        if c.shape[0] < self.cfg.min_contour_points:
            raise ShapeError(
                f"contour has {c.shape[0]} points, need at least {self.cfg.min_contour_points} "
                "(empty or tiny silhouette)"
            )
        if not np.all(np.isfinite(c)):
            raise ShapeError("contour has non-finite coordinates")
        return sample_contour(c, self.cfg.n_points)

    def contexts(self, contour: NDArray) -> NDArray[np.float64]:
        """The (n_points, n_radial * n_angular) shape contexts of a contour (N, 2)."""
        c = self.cfg
        return shape_contexts(self._points(contour), c.n_radial, c.n_angular, c.r_inner, c.r_outer)

    @staticmethod
    def _as_contour(item: NDArray) -> NDArray:
        a = np.asarray(item)
        if a.ndim == 2 and a.shape[1] == 2 and np.issubdtype(a.dtype, np.floating):
            return a
        if a.ndim == 2:
            return contour_from_mask(a)
        raise ShapeError(
            f"expected a contour (N, 2) float or a mask (h, w), got shape {a.shape} {a.dtype}"
        )

    # ------------------------------------------------------------------ fitting
    def fit(
        self, contours_or_masks: Sequence[NDArray], rng: np.random.Generator | int | None = None
    ) -> ShapeContextDescriptor:
        """Learn the codebook by k-means on contexts of training silhouettes.

        contours_or_masks: float contours (N, 2) and/or masks (h, w) (uint8/bool).
        rng: Generator or seed (default: cfg.seed). Contexts are pooled, `train_contexts`
        of them drawn without replacement, clustered into `n_centres` centres.
        """
        c = self.cfg
        gen = (
            rng
            if isinstance(rng, np.random.Generator)
            else np.random.default_rng(c.seed if rng is None else rng)
        )
        if len(contours_or_masks) == 0:
            raise ShapeError("fit needs at least one silhouette, got none")
        ctx = np.concatenate([self.contexts(self._as_contour(x)) for x in contours_or_masks])
        if ctx.shape[0] < c.n_centres:
            raise ShapeError(f"fit needs at least {c.n_centres} contexts, got {ctx.shape[0]}")
        if ctx.shape[0] > c.train_contexts:
            ctx = ctx[np.sort(gen.choice(ctx.shape[0], c.train_contexts, replace=False))]
        centres, labels = kmeans(ctx, c.n_centres, gen, c.kmeans_iters, float32=True)
        nearest = np.sqrt(np.sum((ctx - centres[labels]) ** 2, axis=1))
        sigma = float(np.median(nearest)) * c.soft_sigma
        self._set(centres, max(sigma, 1e-6))
        return self

    def _set(self, centres: NDArray[np.float64], sigma: float) -> None:
        c = self.cfg
        if centres.shape != (c.n_centres, c.context_dim):
            raise ModelError(
                f"codebook must have shape ({c.n_centres}, {c.context_dim}), got {centres.shape}"
            )
        self.centres_ = np.ascontiguousarray(centres, np.float64)
        self.sigma_ = float(sigma)
        self._centres32 = self.centres_.astype(np.float32)
        self._c2 = np.einsum("ij,ij->i", self._centres32, self._centres32)
        self._centres32_t = np.ascontiguousarray(self._centres32.T)

    # ------------------------------------------------------------------ transforms
    def _vote(self, ctx: NDArray[np.float64]) -> NDArray[np.float64]:
        """Soft vector quantisation of contexts (n, 60) -> histogram (n_centres,) summing to 1:
        the float32 squared distances to the centres, the k nearest centres and their
        Gaussian votes in one compiled loop (kernels.soft_vote; `_vote_numpy` is the NumPy
        formulation, equal to float32 rounding)."""
        if self.centres_ is None:
            raise NotFittedError(
                "ShapeContextDescriptor is not fitted: call fit() or from_arrays() first"
            )
        return kernels.soft_vote(
            ctx,
            self._centres32_t,
            self._c2,
            self.cfg.soft_neighbours,
            np.float32(-0.5 / self.sigma_**2),
        )

    def _vote_numpy(self, ctx: NDArray[np.float64]) -> NDArray[np.float64]:
        """`_vote` with NumPy calls only: the reference formulation of the kernel."""
        if self.centres_ is None:
            raise NotFittedError(
                "ShapeContextDescriptor is not fitted: call fit() or from_arrays() first"
            )
        c = self.cfg
        k = c.soft_neighbours
        # float32 keeps the (n, 60) x (60, K) product small enough that OpenBLAS stays on
        # one thread (its threaded path costs ~4x more on a busy machine)
        d2 = sqdist(ctx.astype(np.float32), self._centres32, self._c2)  # (n, K)
        n = ctx.shape[0]
        if k == 1:
            return np.bincount(np.argmin(d2, axis=1), minlength=c.n_centres).astype(np.float64) / n
        nn, dk = _k_smallest(d2, k)  # (n, k) each
        # Gaussian weights, shifted by the nearest distance for stability; each context votes 1
        w = np.exp((dk - dk[:, :1]) * (-0.5 / self.sigma_**2))
        w /= w.sum(axis=1, keepdims=True)
        return np.bincount(nn.ravel(), weights=w.ravel(), minlength=c.n_centres) / n

    def transform_contour(self, contour: NDArray) -> NDArray[np.float64]:
        """Descriptor of a contour (N, 2) (any coordinates: full-frame or mask pixels);
        (n_centres,). A float32 or float64 contour with n_angular divisible by 4 (a frame's
        silhouette) in one compiled call (kernels.describe_contour: sampling, contexts and
        votes, the same values as the three steps below)."""
        c = np.asarray(contour)
        cfg = self.cfg
        if (
            c.dtype not in (np.float32, np.float64)
            or cfg.n_angular % 4
            or self.centres_ is None
            or c.ndim != 2
            or c.shape[1] != 2
            or c.shape[0] < cfg.min_contour_points
        ):
            return self._vote(self.contexts(contour))  # the errors and the other cases
        slopes, lut, lut_rev = _angle_tables(cfg.n_angular)
        out = np.empty(cfg.n_centres)
        status = kernels.describe_contour(
            kernels.arg(c, c.dtype),
            cfg.n_points,
            cfg.n_radial,
            cfg.n_angular,
            _radial_factors(cfg.n_radial, float(cfg.r_inner), float(cfg.r_outer)),
            slopes,
            lut,
            lut_rev,
            self._centres32_t,
            self._c2,
            cfg.soft_neighbours,
            np.float32(-0.5 / self.sigma_**2),
            out,
        )
        if status:
            raise ShapeError(
                (
                    "contour has non-finite coordinates",
                    "contour has zero length (all points coincide)",
                    "points have zero spread (all coincide)",
                )[status - 1]
            )
        return out

    def transform_mask(self, mask: NDArray) -> NDArray[np.float64]:
        """Descriptor of a binary mask (h, w), from its largest outer contour; (n_centres,)."""
        return self.transform_contour(contour_from_mask(mask))

    def transform_masks(self, masks: Sequence[NDArray]) -> NDArray[np.float64]:
        """Descriptors of many masks (or float contours) -> (n, n_centres)."""
        out = np.empty((len(masks), self.cfg.n_centres))
        for i, m in enumerate(masks):
            out[i] = self.transform_contour(self._as_contour(m))
        return out

    def describe_or_none(self, contour: NDArray) -> NDArray[np.float64] | None:
        """Like `transform_contour`, but None for an empty or too-small contour."""
        if np.asarray(contour).shape[0] < self.cfg.min_contour_points:
            return None
        return self.transform_contour(contour)

    # ------------------------------------------------------------------ persistence
    def to_arrays(self, prefix: str = "descriptor.") -> dict[str, np.ndarray]:
        """Fitted state as plain arrays: centres (n_centres, 60), sigma (), config (JSON str)."""
        if self.centres_ is None:
            raise NotFittedError("ShapeContextDescriptor is not fitted: nothing to save")
        meta = {"format_version": FORMAT_VERSION, "config": asdict(self.cfg)}
        return {
            f"{prefix}centres": self.centres_.copy(),
            f"{prefix}sigma": np.asarray(self.sigma_, np.float64),
            f"{prefix}metadata": np.asarray(json.dumps(meta)),
        }

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], prefix: str = "descriptor."
    ) -> ShapeContextDescriptor:
        """Rebuild a fitted descriptor saved by `to_arrays` (config included)."""
        keys = [f"{prefix}centres", f"{prefix}sigma", f"{prefix}metadata"]
        missing = [k for k in keys if k not in arrays]
        if missing:
            raise ModelError(f"descriptor arrays missing: {', '.join(missing)}")
        try:
            meta = json.loads(str(np.asarray(arrays[keys[2]])[()]))
        except json.JSONDecodeError as e:
            raise ModelError(f"{keys[2]}: not valid JSON ({e})") from None
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelError(
                f"{keys[2]}: format version {meta.get('format_version')!r}, "
                f"expected {FORMAT_VERSION}"
            )
        obj = cls(DescriptorConfig(**meta["config"]))
        obj._set(np.asarray(arrays[keys[0]], np.float64), float(np.asarray(arrays[keys[1]])))
        return obj
