"""Beyond the paper: a kernel regressor with neighbour-residual modes (issue 7).

The paper-faithful mixture of regressors (mixture.py) loses accuracy to its 23-D KPCA, its
linear experts and its generative gate. This model keeps what it gives -- several pose
hypotheses with calibrated probabilities, a presence probability, sub-millisecond
inference -- and is more accurate:

1. A kernel ridge regressor r(z) on the full Bhattacharyya kernel (Nystroem / subset of
   regressors basis, as baselines.KernelRidge) gives the conditional mean of x.
2. Multimodality comes from the neighbours: for the k nearest training descriptors z_i
   (Hellinger distance), the samples x_i' = x_i + lambda (r(z) - r(z_i)) are the neighbours'
   poses moved by the regressor's change between z_i and z (lambda = `correction`; the
   residuals x_i - lambda r(z_i) are stored). Where the silhouette is ambiguous the samples
   split into clusters (e.g. left/right or front/back swaps), whose means are the modes.
3. Modes are found by weighted mean-shift in pose space, greedily: the densest sample seeds
   a mode, two mean-shift steps refine it, its members (within 2 radii) are removed, and so
   on up to n_modes. With leg orders (`legs = "split"`, issue 10.2/10.6), each mode holds
   the samples of one leg order only (which foot is ahead along the pelvis's forward axis;
   feet together, the dead zone, join either): a silhouette seen from the side does not
   tell the orders apart, and a mean over both puts the feet together, so the other order
   becomes its own mode with its own probability. A mode's probability is its members'
   share of the neighbour weights,
   tempered by a temperature that grows with the distance to the nearest training
   descriptor (log T = a + b log(d1 / d_ref)), fitted on held-out training folds.
4. The most probable mode is moved toward the weighted geometric median of all samples
   (the Bayes-optimal point under the per-frame RMS error), by at most median_step radii,
   so it hedges toward the other modes but stays inside its own. With leg orders that
   hedge is the point answer's only: the density's top mode moves toward the median of
   its own order's samples (the median of all would pull the feet together again).
   The point answer (`point_estimate`, the single pose a per-frame evaluation scores) falls
   back from that mode toward the regression: r(z) + beta (mode - r(z)) with
   beta = sigmoid(a + b log(d1 / d_ref)), b <= 0, fitted on the held-out calibration queries
   (other clips' neighbours) to minimise its error (issue 10.6), or simply beta = 0 (the
   regression) or 1 (the mode) unless the fit clearly beats both there. The neighbour modes
   memorise the training motions; where they do not beat the regressor on held-out clips
   (novel motion, e.g. CMU clips for a Bandai-trained model) the point answer is the
   regressor's own estimate. The density (`estimate`: what the tracker weighs its particles
   by) keeps the modes as found: a fallen-back top mode is a blend of the branches (legs
   pulled together, the tracker's stride shrinks), not a pose of either.
5. Presence: a logistic in the Hellinger distance to the nearest training descriptor,
   calibrated on held-out folds (or against descriptors of non-human blobs).

Calibration (temperature, per-rank noise, presence) uses held-out training rows: fold
models r_f trained without the row's fold, neighbours from the other folds only and, when
`groups` (clips) are given, from other clips only, so near-duplicate frames do not make the
probabilities over-confident.

Input: the raw descriptors Z (N, D) (non-negative histograms), not KPCA features: nearest
neighbours in the full space are markedly better than in a truncated KPCA space.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from . import kernels
from .config import Interval, Options, Rule, validate
from .containers import DensityBatch, PoseDensity, PoseEstimate
from .errors import ModelError, NotFittedError, ShapeError
from .kpca import bhattacharyya_kernel, check_histograms, sqrt_histograms
from .numerics import ProjectedKnn, knn
from .state import config_from_json, read_state, write_state

__all__ = ["RefineConfig", "RefinedMixture", "leg_labels", "leg_offsets"]

ErrorFn = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refined (kernel regressor + neighbour modes) model.

    degree: Bhattacharyya polynomial kernel exponent (paper §3: 6).
    max_basis: kernel ridge basis size (a seeded random subset of the training set).
    alpha: kernel ridge weight, scale-free as baselines.KernelRidgeConfig.alpha.
    (Issue 10.6, per-frame accuracy: max_basis 6000, alpha 2e-3, fallback "auto" put the
    point answer below kernel ridge on every `mocapcam eval` set, D included (the 15k-row
    synth set: held-out-clip error 23.07 -> 22.96 deg from 3000 to 4500 basis functions,
    alpha 2e-3 the best of 1e-3, 2e-3, 4e-3), but it is not the default: it loses to this
    config per frame on sets B and E, the model costs +0.16 ms per descriptor, and the
    tracker does worse on its modes (eval-directions, mean of seeds 0-3, causal tracker:
    held-out suite 129.0 -> 132.1 mm, flips 5.2 -> 6.8%; main suite 126.3 -> 126.5 mm with
    the density's modes as found, 127.6 mm while the fallback still moved its top mode).)
    n_neighbors: training neighbours that vote for the modes of one query.
    weight_scale: neighbour weight exp(-d^2 / 2h^2) with h = weight_scale * the distance to
      the 5th neighbour (adaptive bandwidth) for the mode probabilities.
    median_scale: the same for the weights of the geometric median of the top mode.
    median_step: the top mode moves toward the samples' geometric median by at most this
      many mode radii (0 = plain mode mean; large = the median itself, which hedges between
      equally probable modes and may then lie on neither).
    mode_radius: pose-space mean-shift radius, as a fraction of the RMS norm of the training
      residuals (so it is unit-free: angles, 6-D rotations or mm).
    n_modes: modes returned per query (n_classes_).
    fallback: "auto" = the point answer (point_estimate) is r(z) + beta(d1) (mode - r(z)),
      beta a logistic in log d1 (non-increasing) fitted on held-out calibration queries, or
      0 or 1 when the fit does not clearly beat them, so it is the regressor's where the
      neighbour modes do not pay on held-out clips; "off" = the top mode as found (beta = 1,
      the default). Either way the density (estimate) keeps the modes as found.
    residuals: "in_sample" (x_i - r(z_i) under the final regressor: the samples are the
      neighbours' poses moved by r(z) - r(z_i), so the regressor's own estimation noise
      cancels) or "out_of_fold" (x_i - r_oof(z_i), honest test-time errors).
    correction: lambda of the samples x_i + lambda (r(z) - r(z_i)): 1 = full regression
      correction of each neighbour's pose, 0 = the neighbours' raw poses; "auto" = the
      value of CORRECTION_GRID with the smallest held-out error (top mode + best mode).
    n_folds: folds of the out-of-fold residuals and of the calibration.
    max_calibration: held-out training points used to fit the temperature and presence.
    max_memory: training examples kept for neighbour lookup (seeded random subset);
      stored as float16, (max_memory, D + P) values.
    presence_quantile, presence_at_median: presence is 0.5 at this quantile of the held-out
      nearest-neighbour distances and presence_at_median at their median.
    seed: seed of the basis, folds and memory subsets.
    legs: "split" = leg-order consistent modes (issue 10.2/10.6): a mode's mean-shift members
      and the density's top-mode median are the samples of one leg order (the sign of the
      left-minus-right foot offset along the pelvis's forward axis, `leg_offsets`, stored
      per memory row; a model fitted without them has none and behaves as "off"), so the
      modes keep the stride; the point answer still hedges toward the median of all
      samples. "off" = modes over both orders (their means put the feet together), the
      default: "split" (the bundled model with `fit_leg_orders`) raises the stride of the
      density's top mode on the `mocapcam eval` sets A/B/D 0.68/0.55/0.47 -> 0.88/0.80/0.65
      of the truth's with the point answer's top-1 unchanged (21.56/23.95/34.41 ->
      21.58/23.94/34.41 deg), and on the main direction suite (seeds 0-3) the tracker's
      0.50 -> 0.58 and the top mode's 0.54 -> 0.80, but the tracker does worse there:
      3D error 125 -> 128 mm, joint jumps > 200 mm 59 -> 67 (held-out suite: 129 -> 130
      mm, flips 3.7 -> 4.2%, jumps 50 -> 67). A committed leg order is wrong on part of
      the side views, and the tracker follows its top mode; refitting the calibration
      with the orders (temperature, per-rank noise) did not change that (main: 129 mm).
    leg_dead_zone: feet closer than this fraction of the median |offset| of the memory rows
      (along the forward axis) are "together": such samples join a mode of either order.
    """

    degree: int = 6
    max_basis: int = 3000
    alpha: float = 1e-3
    n_neighbors: int = 40
    weight_scale: float = 1.0
    median_scale: float = 0.5
    mode_radius: float = 0.36
    median_step: float = 2.0
    n_modes: int = 4
    fallback: Literal["auto", "off"] = "off"
    residuals: Literal["in_sample", "out_of_fold"] = "in_sample"
    correction: float | Literal["auto"] = "auto"
    n_folds: int = 4
    max_calibration: int = 3000
    max_memory: int = 20000
    presence_quantile: float = 0.99
    presence_at_median: float = 0.99
    seed: int = 0
    legs: Literal["split", "off"] = "off"
    leg_dead_zone: float = 0.1

    constraints: ClassVar[dict[str, Rule]] = {
        "degree": Interval(1, 64),
        "max_basis": Interval(2, 100_000),
        "alpha": Interval(0.0, None, "neither"),
        "n_neighbors": Interval(5, 10_000),
        "weight_scale": Interval(0.0, None, "neither"),
        "median_scale": Interval(0.0, None, "neither"),
        "mode_radius": Interval(0.0, None, "neither"),
        "median_step": Interval(0.0, None),
        "n_modes": Interval(1, 64),
        "correction": (Interval(0.0, 1.0), Options("auto")),
        "n_folds": Interval(2, 100),
        "max_calibration": Interval(10, 10_000_000),
        "max_memory": Interval(10, 10_000_000),
        "presence_quantile": Interval(0.5, 1.0, "neither"),
        "presence_at_median": Interval(0.5, 1.0, "neither"),
        "seed": Interval(0, 2**63 - 1),
        "leg_dead_zone": Interval(0.0, 10.0),
    }

    def __post_init__(self) -> None:
        validate(self)


# ---------------------------------------------------------------------------- kernels
def _fit_kernel_ridge(
    S: NDArray[np.float64],
    X: NDArray[np.float64],
    basis: NDArray[np.int64],
    degree: int,
    alpha: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Subset-of-regressors kernel ridge on square-rooted histograms S (N, D), targets X (N, P).

    c = (K_nb^T K_nb + lam N K_bb)^-1 K_nb^T (X - x_mean) (Rasmussen & Williams 2006, §8.3.1),
    lam = alpha tr(K_nb^T K_nb) / (N tr(K_bb)). Returns basis rows (B, D), c (B, P), x_mean (P,).
    """
    n = S.shape[0]
    B = S[basis]
    Knb = bhattacharyya_kernel(S, B, degree)
    Kbb = bhattacharyya_kernel(B, B, degree)
    xm = X.mean(axis=0)
    H = Knb.T @ Knb
    tr = float(np.trace(H))
    lam = alpha * tr / (n * max(float(np.trace(Kbb)), 1e-300))
    A = H + lam * n * Kbb + 1e-10 * tr / B.shape[0] * np.eye(B.shape[0])
    return B, np.linalg.solve(A, Knb.T @ (X - xm)), xm


def _adaptive_weights(d: NDArray[np.float64], scale: float) -> NDArray[np.float64]:
    """Gaussian neighbour weights (M, k) with bandwidth scale * (5th neighbour distance)."""
    return np.exp(_bandwidth_units(d) / -(scale**2))


def _bandwidth_units(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """(d / h)^2 / 2 (M, k) for neighbour distances d (M, k), h the 5th neighbour's distance:
    the weights at bandwidth scale * h are exp(-units / scale^2)."""
    u = d / (d[:, [min(d.shape[1] - 1, 4)]] + 1e-12)
    u *= u
    u *= 0.5
    return u


def neighbour_modes(
    samples: NDArray[np.float64],
    w: NDArray[np.float64],
    radius: float,
    n_modes: int,
    iters: int = 2,
    legs: NDArray[np.integer] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Greedy weighted mean-shift modes of per-query sample sets.

    samples (M, k, P), weights w (M, k) >= 0. Mode q: the sample of highest kernel density
    sum_j w_j exp(-|x_i - x_j|^2 / 2 r^2) among the unclaimed ones seeds it, `iters`
    mean-shift steps move it, the unclaimed samples within 2 r are its members and are
    removed. With leg orders legs (M, k) (-1, +1; 0 = either), the mode's samples are those
    of the seed's order (see gram_modes). Returns means (M, n_modes, P), raw mass (M,
    n_modes) = members' weight sum (0 for a mode that found no samples), found (M, n_modes).
    """
    C, mass, found, _ = gram_modes(sample_gram(samples), w, radius, n_modes, iters, legs)
    return C @ samples, mass, found


def sample_gram(samples: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gram matrices (M, k, k) of the per-query samples (M, k, P), centred per query (every
    distance below is translation-invariant; centring keeps the cancellation small)."""
    c = samples - samples.mean(axis=1, keepdims=True)
    return c @ c.transpose(0, 2, 1)


def _gram_sqdist(
    gram: NDArray[np.float64], diag: NDArray[np.float64], a: NDArray[np.float64]
) -> NDArray[np.float64]:
    """|x_j - y|^2 (M, k) for y = sum_i a_i x_i (a (M, k) rows summing to 1), from the Gram
    matrices (M, k, k) and their diagonals (M, k). (Few, small array operations: this runs
    ~20 times per query at inference.)"""
    ga = np.matmul(gram, a[:, :, None])[:, :, 0]
    d2 = (a * ga).sum(axis=1, keepdims=True) + diag
    d2 -= ga
    d2 -= ga
    return np.maximum(d2, 0.0, out=d2)


def gram_modes(
    gram: NDArray[np.float64],
    w: NDArray[np.float64],
    radius: float,
    n_modes: int,
    iters: int = 2,
    legs: NDArray[np.integer] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.int8]]:
    """neighbour_modes on the samples' Gram matrices (M, k, k): every mode mean is a convex
    combination of the samples, so the mean-shift runs on the k combination weights and
    never touches the P pose dimensions. Leg orders legs (M, k) (-1, +1, 0 = feet together;
    None: all 0): a mode's order is its seed's or, for a seed with the feet together, the
    heavier order among the seed's kernel weights; its mean-shift weights and members are
    the samples of that order and of the dead zone, so samples of the other order are left
    for a mode of their own instead of being averaged in (which puts the feet together).
    Returns the weights C (M, n_modes, k) (mode q's mean = C[:, q] @ samples; a row of
    zeros for a mode that found nothing), the raw mass (M, n_modes), found (M, n_modes) and
    each mode's leg order (M, n_modes) (+1 or -1)."""
    M, k, _ = gram.shape
    lab = np.zeros((M, k), np.int8) if legs is None else np.asarray(legs, np.int8)
    diag = np.ascontiguousarray(np.diagonal(gram, axis1=1, axis2=2))
    inv = -0.5 / radius**2
    G = np.exp(inv * np.maximum(diag[:, :, None] + diag[:, None, :] - 2.0 * gram, 0.0))
    alive = np.ones((M, k), dtype=bool)
    C = np.zeros((M, n_modes, k))
    mass = np.zeros((M, n_modes))
    found = np.zeros((M, n_modes), dtype=bool)
    orders = np.ones((M, n_modes), np.int8)
    rows = np.arange(M)
    for q in range(n_modes):
        ok = alive.any(axis=1)
        if not ok.any():
            break
        wa = w * alive
        dens = np.matmul(G, wa[:, :, None])[:, :, 0]
        dens[~alive] = -1.0
        seed = dens.argmax(axis=1)
        g = G[rows, seed] * wa
        heavier = np.where((g * (lab > 0)).sum(axis=1) >= (g * (lab < 0)).sum(axis=1), 1, -1)
        o = np.where(lab[rows, seed] != 0, lab[rows, seed], heavier).astype(np.int8)
        compat = (lab == 0) | (lab == o[:, None])
        wa = wa * compat
        g = G[rows, seed] * wa
        a = g / np.maximum(g.sum(axis=1, keepdims=True), 1e-300)
        for _ in range(iters):
            gg = np.exp(inv * _gram_sqdist(gram, diag, a))
            gg *= wa
            s = gg.sum(axis=1, keepdims=True)
            a = np.where(s > 1e-300, gg / np.maximum(s, 1e-300), a)
        member = (_gram_sqdist(gram, diag, a) < 4.0 * radius**2) & compat
        member[rows, seed] = True
        member &= alive
        C[:, q] = a * ok[:, None]
        mass[:, q] = (w * member).sum(axis=1)  # 0 where no sample was left (ok False)
        found[:, q] = ok
        orders[:, q] = o
        alive &= ~member
    return C, mass, found, orders


def geometric_median(
    samples: NDArray[np.float64],
    w: NDArray[np.float64],
    start: NDArray[np.float64],
    iters: int = 10,
) -> NDArray[np.float64]:
    """Weighted geometric median argmin_y sum_i w_i |y - x_i| of samples (M, k, P) by
    Weiszfeld's iteration from start (M, P). Returns (M, P)."""
    y = start.copy()
    for _ in range(iters):
        dist = np.sqrt(np.sum((samples - y[:, None]) ** 2, axis=-1)) + 1e-9
        a = w / dist
        y = np.einsum("mk,mkp->mp", a, samples) / a.sum(axis=1, keepdims=True)
    return y


def gram_geometric_median(
    gram: NDArray[np.float64],
    w: NDArray[np.float64],
    start: NDArray[np.float64],
    iters: int = 10,
) -> NDArray[np.float64]:
    """geometric_median on the samples' Gram matrices (M, k, k) from a start that is a
    convex combination start (M, k) of the samples (Weiszfeld's iterates are too): returns
    the combination weights (M, k) of the median."""
    diag = np.ascontiguousarray(np.diagonal(gram, axis1=1, axis2=2))
    a = start
    for _ in range(iters):
        b = np.sqrt(_gram_sqdist(gram, diag, a))
        b += 1e-9
        np.divide(w, b, out=b)
        a = b / b.sum(axis=1, keepdims=True)
    return a


def leg_offsets(space: Any, X: NDArray[np.float64]) -> NDArray[np.float64]:
    """Signed leg-order offsets (N,) in mm of poses X (N, P) in the pose space `space`: the
    first foot joint with a mirrored twin minus its twin, along the pelvis's forward axis on
    the ground plane (the body's own leg order, whatever the heading; the tracker's
    `leg_order` is its sign). Zeros for a skeleton without such feet."""
    from .tracker import _foot_joints

    X = np.asarray(X, dtype=np.float64)
    feet = _foot_joints(space)
    if feet is None or X.shape[0] == 0:
        return np.zeros(X.shape[0])
    j = space.joints_camera(X)
    h = space.heading(X)
    d = j[:, feet[0]] - j[:, feet[1]]
    return d[:, 0] * np.sin(h) + d[:, 2] * np.cos(h)


def leg_labels(offsets: NDArray[np.float64], dead_zone: float) -> NDArray[np.int8]:
    """Leg orders (N,) int8 of signed offsets (N,) (`leg_offsets`): +1 / -1 by their sign, 0
    (feet together: either order) within dead_zone times the median |offset| of the nonzero
    ones. All 0 when every offset is 0 (no leg orders known)."""
    a = np.abs(offsets)
    if not np.any(a > 0):
        return np.zeros(offsets.shape, np.int8)
    lab = np.sign(offsets).astype(np.int8)
    lab[a < dead_zone * float(np.median(a[a > 0]))] = 0
    return lab


def _step_toward(
    top: NDArray[np.float64], target: NDArray[np.float64], limit: float
) -> NDArray[np.float64]:
    """top (M, P) moved toward target (M, P) by at most `limit` (Euclidean)."""
    step = target - top
    norm = np.sqrt((step * step).sum(axis=1, keepdims=True))
    return top + step * np.minimum(1.0, limit / np.maximum(norm, 1e-12))


def _temper(mass: NDArray[np.float64], T: float | NDArray[np.float64]) -> NDArray[np.float64]:
    """Normalised mass^(1/T), rows (M, K) summing to 1 (zero mass stays zero); T a scalar or
    one temperature per row (M,)."""
    pos = mass > 0
    T = np.asarray(T, dtype=np.float64).reshape(-1, 1) if np.ndim(T) else float(T)
    L = np.where(pos, np.log(np.where(pos, mass, 1.0)) / T, -np.inf)
    L = L - L.max(axis=1, keepdims=True)
    E = np.exp(L)
    return E / E.sum(axis=1, keepdims=True)


# ---------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class _FitPlan:
    """The seeded row choices of one fit (drawn in this order from one Generator).

    fold (N,): fold of each row. basis (B,): kernel basis of the final regressor.
    cal (C,): calibration (held-out) queries. keep (N',): rows kept as the neighbour memory.
    fold_basis: per fold f, the basis (positions within the rows of the other folds).
    """

    fold: NDArray[np.int64]
    basis: NDArray[np.int64]
    cal: NDArray[np.int64]
    keep: NDArray[np.int64]
    fold_basis: tuple[NDArray[np.int64], ...]


@dataclass(frozen=True)
class _Calibration:
    """The held-out calibration queries: memory poses X_mem (N', P) and regressions r_mem
    (F or 1, N', P), the queries' neighbours idx (C, k) at distances d (C, k), their folds
    (C,), held-out regressions r_cal (C, P) and true poses X_cal (C, P)."""

    X_mem: NDArray[np.float64]
    r_mem: NDArray[np.float64]
    idx: NDArray[np.int64]
    query_fold: NDArray[np.int64]
    r_cal: NDArray[np.float64]
    d: NDArray[np.float64]
    X_cal: NDArray[np.float64]


#: neighbour corrections tried by correction = "auto"
CORRECTION_GRID = (0.0, 0.25, 0.5, 0.7, 0.85, 1.0)
#: fallback coefficients (a, b) of beta = 1 (no fallback: fallback = "off", or a model
#: saved before the fallback existed)
FALLBACK_OFF = (40.0, 0.0)
#: fallback coefficients of beta = 0: the top answer is the regression r(z)
FALLBACK_REGRESSION = (-40.0, 0.0)
#: points along r(z) -> top mode at which the fallback fit evaluates each query's error
FALLBACK_STEPS = 21


def _clearly_below(e: NDArray[np.float64], ref: NDArray[np.float64]) -> bool:
    """Is the mean of the paired errors e (C,) below that of ref (C,) by more than two
    standard errors of the differences?"""
    diff = e - ref
    return bool(diff.mean() < -2.0 * diff.std() / np.sqrt(len(diff)))


def _fallback_weight(
    coef: NDArray[np.float64], d1: NDArray[np.float64], d_ref: float
) -> NDArray[np.float64]:
    """beta (M,) = sigmoid(a + b log(d1 / d_ref)) for nearest distances d1 (M,): the share of
    the top mode's offset from the regression that is kept (b <= 0: less far from the
    training descriptors; an exact training descriptor keeps it all)."""
    return expit(coef[0] + coef[1] * np.log(np.maximum(d1, 1e-12) / d_ref))


class RefinedMixture:
    """p(x | z) as a mixture of n_modes Gaussians from kernel ridge + neighbour residual modes,
    with presence; a PoseRegressor (model.py) on raw descriptors Z (M, D).

    fit(Z, X, groups=, error_fn=, Z_negative=); estimate(Z) -> DensityBatch (weights (M, K)
    most massive mode first, means (M, K, P), variances (K, P), presence (M,));
    presence(Z); to_arrays / from_arrays.
    Fitted state: basis_ (B, D), dual_coef_ (B, P), x_mean_ (P,), memory_ (N', D) float16
    square-rooted descriptors, residuals_ (N', P) float16 (x_i - correction_ r(z_i)),
    correction_, temperature_, temperature_slope_, noise_ (K, P), presence_coef_ (4,),
    presence_dual_ (B,), residual_scale_, distance_ref_, u_range_ (2,), fallback_ (2,) (the
    point answer's fallback toward r(z): beta = sigmoid(a + b log(d1 / distance_ref_))).
    """

    name = "refined"

    def __init__(self, cfg: RefineConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else RefineConfig()
        self.basis_: NDArray[np.float64] | None = None

    @classmethod
    def from_config(cls, cfg: Any) -> RefinedMixture:
        """From the whole Config ([refine])."""
        return cls(cfg.refine)

    # ------------------------------------------------------------------ fitting
    def fit(
        self,
        Z: NDArray[np.float64],
        X: NDArray[np.float64],
        *,
        groups: NDArray[Any] | None = None,
        error_fn: ErrorFn | None = None,
        Z_negative: NDArray[np.float64] | None = None,
        leg_offsets: NDArray[np.float64] | None = None,
    ) -> RefinedMixture:
        """Fit on histograms Z (N, D) and poses X (N, P). Returns self.

        groups (N,), optional: e.g. the clip of each row. Calibration queries then get no
        neighbours from their own group, so near-duplicates (other views, adjacent frames)
        do not make the fitted probabilities over-confident. Residuals use random folds.
        error_fn(H (M, P), X (M, P)) -> (M,), optional: the error that decides which mode is
        "the correct one" in calibration (e.g. RMS joint-angle error through the pose space,
        as `mocapcam eval` scores); default Euclidean distance of the pose vectors.
        Z_negative (M, D), optional: descriptors of non-human blobs; presence() is then a
        class-balanced logistic regression on the nearest-neighbour distance (held-out
        humans vs these) instead of the quantile rule.
        leg_offsets (N,), optional: each pose's signed leg-order offset (module function
        `leg_offsets(space, X)`); the modes are then leg-order consistent (legs = "split"),
        in the calibration too. Without it the model has no leg orders (as legs = "off";
        `fit_leg_orders(space)` adds them afterwards).
        """
        cfg = self.cfg
        Z, X, gid = _check_fit_inputs(Z, X, groups, cfg.n_folds)
        S = sqrt_histograms(Z, True)
        plan = self._plan(Z.shape[0])
        self.leg_offsets_ = _check_leg_offsets(leg_offsets, Z.shape[0])[plan.keep]
        self._legs = self._leg_orders()
        # 1. the conditional mean r(z): kernel ridge on every row
        self.basis_, self.dual_coef_, self.x_mean_ = _fit_kernel_ridge(
            S, X, plan.basis, cfg.degree, cfg.alpha
        )
        # 2. held-out regressions r_f (trained without fold f) at the calibration queries and
        #    at the memory rows
        r_cal, r_mem = self._held_out_regressions(S, X, plan)
        held = X[plan.cal] - r_cal
        self.residual_scale_ = float(np.sqrt(np.mean(np.sum(held**2, axis=1))))
        self.noise_ = np.tile(np.maximum(held.var(axis=0), 1e-12), (cfg.n_modes, 1))
        # 3. the calibration queries' neighbours, from other folds (and other clips) only
        mem_S = S[plan.keep]
        s2 = np.sum(mem_S * mem_S, axis=1)
        d, idx = self._calibration_neighbours(S[plan.cal], mem_S, s2, plan, gid)
        self.distance_ref_ = float(max(np.median(d[:, 0]), 1e-12))
        # 4. the neighbour correction (cross-validated when "auto"), the queries' modes
        #    under it, which mode was right, and the point answer's fallback toward r(z)
        calib = _Calibration(X[plan.keep], r_mem, idx, plan.fold[plan.cal], r_cal, d, X[plan.cal])
        self.correction_ = self._choose_correction(calib, error_fn)
        Hc, mass, best, self.fallback_ = self._calibration_modes(
            calib, self.correction_, error_fn, fallback=True
        )
        # 5. mode probabilities (temperature), per-rank noise, presence
        self._fit_temperature(mass, best, d[:, 0])
        self._fit_rank_noise(Hc, X[plan.cal], best)
        self._fit_presence(d[:, 0], S[plan.cal], Z_negative, mem_S, s2)
        # 6. the memory: square-rooted descriptors and their corrected residuals
        self.memory_ = mem_S.astype(np.float16)
        self.residuals_ = self._memory_residuals(X[plan.keep], mem_S, r_mem).astype(np.float16)
        self.calibration_ece_ = _ece(_temper(mass, self._temperature(d[:, 0])), best)
        self._prepare()
        return self

    def _plan(self, n: int) -> _FitPlan:
        """Folds, bases, calibration and memory rows, seeded by cfg.seed."""
        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        fold = rng.permutation(n) % cfg.n_folds
        nb = min(cfg.max_basis, n)

        def basis_of(rows: NDArray[np.int64]) -> NDArray[np.int64]:
            return np.sort(rng.choice(rows.size, size=min(nb, rows.size), replace=False))

        basis = basis_of(np.arange(n))
        cal = np.sort(rng.choice(n, size=min(cfg.max_calibration, n), replace=False))
        keep = np.sort(rng.choice(n, size=min(cfg.max_memory, n), replace=False))
        fold_basis = tuple(basis_of(np.flatnonzero(fold != f)) for f in range(cfg.n_folds))
        return _FitPlan(fold, basis, cal, keep, fold_basis)

    def _held_out_regressions(
        self, S: NDArray[np.float64], X: NDArray[np.float64], plan: _FitPlan
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """r_cal (C, P): each calibration query's regression by the fold model that did not
        see it; r_mem (F, N', P): the memory rows' regressions by each fold model r_f
        ("in_sample" residuals), or (1, N', P) their own out-of-fold regressions."""
        cfg = self.cfg
        cal, keep = plan.cal, plan.keep
        r_cal = np.empty((cal.size, X.shape[1]))
        oof = np.empty_like(X) if cfg.residuals == "out_of_fold" else None
        r_mem = []
        for f in range(cfg.n_folds):
            tr = np.flatnonzero(plan.fold != f)
            B, c, xm = _fit_kernel_ridge(S[tr], X[tr], plan.fold_basis[f], cfg.degree, cfg.alpha)
            qf = plan.fold[cal] == f
            r_cal[qf] = bhattacharyya_kernel(S[cal[qf]], B, cfg.degree) @ c + xm
            if oof is not None:
                te = np.flatnonzero(plan.fold == f)
                oof[te] = bhattacharyya_kernel(S[te], B, cfg.degree) @ c + xm
            else:
                r_mem.append(bhattacharyya_kernel(S[keep], B, cfg.degree) @ c + xm)
        return r_cal, (oof[keep][None] if oof is not None else np.stack(r_mem))

    def _calibration_neighbours(
        self,
        Q: NDArray[np.float64],
        mem_S: NDArray[np.float64],
        s2: NDArray[np.float64],
        plan: _FitPlan,
        gid: NDArray[np.int64] | None,
    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """Neighbours (C, k) of the calibration queries Q in the memory, excluding the
        query's own fold and, with groups, its own group (clip)."""
        exclude = plan.fold[plan.cal][:, None] == plan.fold[plan.keep][None, :]
        if gid is not None:
            exclude |= gid[plan.cal][:, None] == gid[plan.keep][None, :]
        return knn(Q, mem_S, self.cfg.n_neighbors, s2, exclude)

    def _calibration_modes(
        self, c: _Calibration, lam: float, error_fn: ErrorFn | None, fallback: bool = False
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
        """The calibration queries' modes as found (C, K, P), raw masses (C, K), best mode
        (C,) and the point answer's fallback coefficients (2,) (fitted on the point answers:
        the top mode moved toward all samples' median, see _modes) under the neighbour
        correction lam; the fallback is fitted only when `fallback` (else FALLBACK_OFF: the
        correction is chosen on the modes, once, not per fallback fit). The masses, best
        modes and (in fit) the temperature and per-rank noise are the density's, which
        keeps the modes as found: the fallback moves the point answer only."""
        res_nb = _neighbour_residuals(c.X_mem, c.r_mem, c.idx, c.query_fold, lam)
        H, mass, _, point = self._modes(lam * c.r_cal, res_nb, c.d, c.r_cal, self._legs_at(c.idx))
        coef = np.array(FALLBACK_OFF)
        if fallback:
            coef = self._fit_fallback(point, c.r_cal, c.X_cal, c.d[:, 0], error_fn)
        return H, mass, _best_modes(H, c.X_cal, error_fn), coef

    def _fit_fallback(
        self,
        top: NDArray[np.float64],
        r: NDArray[np.float64],
        X: NDArray[np.float64],
        d1: NDArray[np.float64],
        error_fn: ErrorFn | None,
    ) -> NDArray[np.float64]:
        """Coefficients (a, b) of beta = sigmoid(a + b log(d1 / distance_ref_)), b <= 0, that
        minimise the mean error of r + beta (top - r) against the truth X (C, P) over the
        held-out queries (top modes top (C, P), their regressions r (C, P), nearest distances
        d1 (C,)); FALLBACK_OFF with fallback = "off". The error is error_fn's, by default
        the Euclidean distance (not squared: the top answer is scored by its RMS error, and a
        squared error would always favour the conditional mean over a mode). Grid search;
        each query's error is interpolated along the segment r -> top from FALLBACK_STEPS
        points. The fitted (a, b) is kept only where it clearly beats both beta = 1 and
        beta = 0 (FALLBACK_REGRESSION), see below."""
        if self.cfg.fallback == "off":
            return np.array(FALLBACK_OFF)
        n = FALLBACK_STEPS - 1
        steps = np.linspace(0.0, 1.0, n + 1)
        E = _errors(r[:, None, :] + steps[None, :, None] * (top - r)[:, None, :], X, error_fn)
        if error_fn is None:
            E = np.sqrt(E)  # the Euclidean distance, as the RMS errors are scored
        rows = np.arange(len(d1))
        best, best_err = np.array(FALLBACK_OFF), np.inf
        for a in (FALLBACK_REGRESSION[0], *np.linspace(-6.0, 6.0, 25), FALLBACK_OFF[0]):
            for b in np.linspace(0.0, -8.0, 17):
                t = _fallback_weight(np.array([a, b]), d1, self.distance_ref_) * n
                lo = np.minimum(t.astype(np.int64), n - 1)
                f = t - lo
                e = (1 - f) * E[rows, lo] + f * E[rows, lo + 1]
                if e.mean() < best_err - 1e-12:
                    best, best_err, best_e = np.array([a, b]), float(e.mean()), e
                if a in (FALLBACK_REGRESSION[0], FALLBACK_OFF[0]):
                    break  # b does not matter at beta = 0 or 1
        # The simplest answer the held-out rows support: the fit only if it clearly beats both
        # the mode as found (beta = 1) and the regression (beta = 0); else the regression if
        # it clearly beats the mode; else the mode (a tie, e.g. two equally likely branches,
        # keeps a real mode). "Clearly": by 2 standard errors of the paired differences.
        e_mode, e_reg = E[:, -1], E[:, 0]
        if _clearly_below(best_e, e_mode) and _clearly_below(best_e, e_reg):
            return best
        if _clearly_below(e_reg, e_mode):
            return np.array(FALLBACK_REGRESSION)
        return np.array(FALLBACK_OFF)

    def _choose_correction(self, c: _Calibration, error_fn: ErrorFn | None) -> float:
        """cfg.correction, or for "auto" the value of CORRECTION_GRID whose held-out modes
        have the smallest mean of (top-mode error + best-mode error): strong corrections
        pay where neighbours are dense, weak ones where they are far (small sets)."""
        if self.cfg.correction != "auto":
            return float(self.cfg.correction)
        scores = []
        for lam in CORRECTION_GRID:
            H, _, best, _ = self._calibration_modes(c, lam, error_fn)
            err = _errors(H, c.X_cal, error_fn)
            rows = np.arange(len(best))
            scores.append(float(np.mean(err[:, 0]) + np.mean(err[rows, best])))
        self.correction_scores_ = np.asarray(scores)
        return float(CORRECTION_GRID[int(np.argmin(scores))])

    def _memory_residuals(
        self, X_mem: NDArray[np.float64], mem_S: NDArray[np.float64], r_mem: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """x_i - correction_ r(z_i) of the memory rows, under the final regressor (in_sample)
        or the out-of-fold one."""
        if self.cfg.residuals == "out_of_fold":
            return X_mem - self.correction_ * r_mem[0]
        return X_mem - self.correction_ * self.regress_rows(mem_S)

    def _fit_temperature(
        self, mass: NDArray[np.float64], best: NDArray[np.int64], d1: NDArray[np.float64]
    ) -> None:
        """temperature_, temperature_slope_ (log T = a + b log(d1 / distance_ref_)) fitted
        on the calibration queries' raw mode masses and best modes."""
        u = np.log(np.maximum(d1, 1e-12) / self.distance_ref_)
        self.u_range_ = np.quantile(u, [0.01, 0.99])
        self.temperature_, self.temperature_slope_ = _fit_temperature(
            mass, best, np.clip(u, *self.u_range_)
        )

    def _fit_rank_noise(
        self, H: NDArray[np.float64], X: NDArray[np.float64], best: NDArray[np.int64]
    ) -> None:
        """noise_[q]: the mean squared error of hypothesis q where it was the best one (at
        least 5 such queries; else the held-out regression variance stays)."""
        for q in range(self.cfg.n_modes):
            sel = best == q
            if sel.sum() >= 5:
                self.noise_[q] = np.maximum(np.mean((H[sel, q] - X[sel]) ** 2, axis=0), 1e-12)

    def _fit_presence(
        self,
        d1: NDArray[np.float64],
        S_cal: NDArray[np.float64],
        Z_negative: NDArray[np.float64] | None,
        mem_S: NDArray[np.float64],
        s2: NDArray[np.float64],
    ) -> None:
        """presence = sigmoid(presence_coef_ . [1, s(z), d1, log d1]), d1 the distance to the
        nearest memory descriptor, s(z) = k(z, basis_) presence_dual_ a kernel classifier.

        Without negatives: a logistic in d1 alone, 0.5 at the presence_quantile of the
        held-out distances d1 (C,) and presence_at_median at their median. With Z_negative
        (non-human blobs, fragments of people): the kernel classifier humans (the held-out
        queries S_cal) against them on one half of each, the logistic in the three features
        (class-balanced) on the other half."""
        cfg = self.cfg
        self.presence_dual_ = np.zeros(self.basis_.shape[0])
        if Z_negative is None:
            lo = float(np.quantile(d1, cfg.presence_quantile))
            med = float(np.median(d1))
            logit = float(np.log(cfg.presence_at_median / (1.0 - cfg.presence_at_median)))
            slope = logit / max(lo - med, 1e-9)
            self.presence_coef_ = np.array([slope * lo, 0.0, -slope, 0.0])
            return
        Sn = sqrt_histograms(check_histograms(Z_negative, "Z_negative", mem_S.shape[1]), True)
        dn = knn(Sn, mem_S, 1, s2)[0][:, 0]
        rng = np.random.default_rng(cfg.seed + 1)
        hp, hn = rng.random(len(d1)) < 0.5, rng.random(len(dn)) < 0.5
        Kp = bhattacharyya_kernel(S_cal, self.basis_, cfg.degree)
        Kn = bhattacharyya_kernel(Sn, self.basis_, cfg.degree)
        Kbb = bhattacharyya_kernel(self.basis_, self.basis_, cfg.degree)
        self.presence_dual_ = _kernel_classifier(Kp[hp], Kn[hn], Kbb, cfg.alpha)
        fp = _presence_features(Kp[~hp] @ self.presence_dual_, d1[~hp])
        fn = _presence_features(Kn[~hn] @ self.presence_dual_, dn[~hn])
        self.presence_coef_ = _balanced_logistic(fp, fn)

    def fit_leg_orders(self, space: Any) -> RefinedMixture:
        """Leg orders for a model fitted without them (e.g. saved before they existed): the
        memory rows' offsets `leg_offsets(space, x_i)` from their poses, rebuilt as
        x_i = residual_i + correction_ r(z_i) (exact up to float16 rounding for in-sample
        residuals, the default; out-of-fold residuals give the poses the final regressor
        would have given). The calibration (temperature, per-rank noise) stays as fitted.
        Returns self."""
        self._check_fitted()
        X = self.residuals_.astype(np.float64) + self.correction_ * self.regress_rows(
            self.memory_.astype(np.float64)
        )
        self.leg_offsets_ = leg_offsets(space, X)
        self._prepare()
        return self

    def _leg_orders(self) -> NDArray[np.int8]:
        """The memory rows' leg orders (N',) int8 (`leg_labels`; all 0 with legs = "off" or
        without offsets)."""
        if self.cfg.legs == "off":
            return np.zeros(self.leg_offsets_.shape, np.int8)
        return np.ascontiguousarray(leg_labels(self.leg_offsets_, self.cfg.leg_dead_zone))

    def _legs_at(self, idx: NDArray[np.int64]) -> NDArray[np.int8] | None:
        """Leg orders (M, k) of the memory rows idx (M, k); None when there are none."""
        return self._legs[idx] if self._legs.any() else None

    def _temperature(self, d1: NDArray[np.float64]) -> NDArray[np.float64]:
        """Per-query temperature (M,) from the nearest-neighbour distances d1 (M,)."""
        u = np.clip(np.log(np.maximum(d1, 1e-12) / self.distance_ref_), *self.u_range_)
        return np.exp(self.temperature_ + self.temperature_slope_ * u)

    def _prepare(self) -> None:
        """Inference constants, once per fitted or loaded model (issue 11): the neighbour
        memory as float32 (the stored one is float16 anyway) with its projected-bound exact
        index, and the kernel basis and the regression and presence coefficients as float32,
        one matrix product for both (float32 changes r(z) by ~1e-5 of its scale)."""
        self._mem = self.memory_.astype(np.float32)
        self._legs = self._leg_orders()
        self._index = ProjectedKnn(self._mem)
        self._mem2 = self._index.s2
        self._res = self.residuals_.astype(np.float64)
        self._basis32 = np.ascontiguousarray(self.basis_, dtype=np.float32)
        self._basis32_t = np.ascontiguousarray(self._basis32.T)
        self._coef32 = np.ascontiguousarray(
            np.column_stack([self.dual_coef_, self.presence_dual_]), dtype=np.float32
        )
        self._head16 = _fixed_point_head(self._basis32_t, self._coef32)

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if self.basis_ is None:
            raise NotFittedError("RefinedMixture is not fitted: call fit(Z, X) first")

    @property
    def n_modes(self) -> int:
        """Number of modes per query (K)."""
        self._check_fitted()
        return int(self.noise_.shape[0])

    n_classes_ = n_modes

    @property
    def has_leg_orders(self) -> bool:
        """Are the modes leg-order consistent (legs = "split" and offsets stored)?"""
        self._check_fitted()
        return bool(self._legs.any())

    @property
    def n_features(self) -> int:
        """Descriptor length D."""
        self._check_fitted()
        return int(self.basis_.shape[1])

    @property
    def pose_dim(self) -> int:
        """Pose vector length P."""
        self._check_fitted()
        return int(self.x_mean_.shape[0])

    def _modes(
        self,
        r: NDArray[np.float64],
        res: NDArray[np.float64],
        d: NDArray[np.float64],
        fallback: NDArray[np.float64],
        legs: NDArray[np.int8] | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_], NDArray[np.float64]]:
        """Modes of the samples r (M, P) + res (M, k, P) (r = correction * r(z), res =
        x_i - correction * r(z_i)), neighbour distances d (M, k), the samples' leg orders
        legs (M, k) (None: none known): means (M, K, P) (unfound modes at `fallback` (M,
        P), the regression; the top one moved toward the geometric median of its order's
        samples), raw mass (M, K), found, and the point answers (M, P) (the top mode moved
        toward the median of all samples: the top mode itself without leg orders)."""
        cfg = self.cfg
        samples = r[:, None, :] + res
        gram = sample_gram(res)  # = the samples' Gram: distances do not see the shift r
        radius = cfg.mode_radius * self.residual_scale_
        u = _bandwidth_units(d)
        w = np.exp(u / -(cfg.weight_scale**2))
        C, mass, found, orders = gram_modes(gram, w, radius, cfg.n_modes, legs=legs)
        order = np.argsort(-mass, axis=1, kind="stable")  # most massive mode first
        rows = np.arange(len(order))[:, None]
        C, mass, found = C[rows, order], mass[rows, order], found[rows, order]
        start = np.where(found[:, :1], C[:, 0], 1.0 / C.shape[2])
        wm = np.exp(u / -(cfg.median_scale**2))
        median = gram_geometric_median(gram, wm, start)
        both = np.matmul(np.concatenate([C, median[:, None]], axis=1), samples)  # (M, K+1, P)
        means = np.where(found[:, :, None], both[:, :-1], fallback[:, None, :])
        # Mode 0 moves toward the geometric median by at most median_step radii, so it stays
        # a point of the most probable mode when the modes are equally heavy.
        lim = cfg.median_step * radius
        top = means[:, 0].copy()
        point = _step_toward(top, both[:, -1], lim)
        means[:, 0] = point
        if legs is not None and np.any(legs != 0):
            # the density's top mode: toward the median of its own order's samples only
            o = orders[rows[:, 0], order[:, 0]]
            wo = wm * ((legs == 0) | (legs == o[:, None]))
            own = gram_geometric_median(gram, wo, start)
            means[:, 0] = _step_toward(top, np.matmul(own[:, None], samples)[:, 0], lim)
        return means, mass, found, point

    def _fall_back(
        self, top: NDArray[np.float64], r: NDArray[np.float64], d1: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """The point answers (M, P) r + beta (top - r) of top modes top (M, P), regressions r
        (M, P) and nearest distances d1 (M,), beta (M,) the fitted fallback weight (top
        itself when beta = 1: fallback "off", or a model saved before the fallback)."""
        if self.fallback_[0] >= FALLBACK_OFF[0] and self.fallback_[1] == 0.0:
            return top.copy()
        beta = _fallback_weight(self.fallback_, d1, self.distance_ref_)
        return r + beta[:, None] * (top - r)

    def _features(self, Z: object) -> NDArray[np.float64]:
        self._check_fitted()
        Z = check_histograms(Z, "Z", self.basis_.shape[1])
        return sqrt_histograms(Z, True)

    def regress(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """The kernel ridge conditional mean r(z) for Z (M, D): (M, P)."""
        return self.regress_rows(self._features(Z))

    def regress_rows(self, S: NDArray[np.float64]) -> NDArray[np.float64]:
        """r(z) (M, P) for square-rooted unit-sum histograms S (M, D)."""
        return (
            bhattacharyya_kernel(S, self.basis_, self.cfg.degree) @ self.dual_coef_ + self.x_mean_
        )

    def _nearest(self, S: NDArray[np.float64], k: int) -> tuple[NDArray, NDArray]:
        """Distances (M, k) float64 and indices (M, k) of the nearest memory rows."""
        return self._index.query(S, k)

    def _kernel_outputs(
        self, S: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """r(z) (M, P) and the presence classifier's score (M,) for square-rooted histograms
        S (M, D), from one float32 kernel row per query."""
        K = bhattacharyya_kernel(S.astype(np.float32), self._basis32, self.cfg.degree)
        out = (K @ self._coef32).astype(np.float64)
        return out[:, :-1] + self.x_mean_, out[:, -1]

    def estimate(self, Z: NDArray[np.float64]) -> DensityBatch:
        """p(x | z) and presence for descriptors Z (M, D) (or one (D,)), one neighbour
        search per query: weights (M, K) (rows sum to 1, most massive mode first), means
        (M, K, P), variances (K, P), presence (M,); the modes as found (the point answer's
        fallback is `point_estimate`'s). The modes in one compiled loop
        (kernels.refined_modes; `estimate_numpy` is the NumPy formulation); one row (a
        frame's descriptor) with its checks, features and kernel row in one more
        (kernels.refined_head_q: the kernel row in 16-bit fixed point)."""
        return self._estimate(Z)[0]

    def estimate_and_point(
        self, Z: NDArray[np.float64]
    ) -> tuple[DensityBatch, NDArray[np.float64]]:
        """estimate(Z) and point_estimate(Z) from one pass."""
        b, r, d1, point = self._estimate(Z)
        return b, self._fall_back(point, r, d1)

    def _estimate(
        self, Z: NDArray[np.float64]
    ) -> tuple[DensityBatch, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """estimate(Z), the regressions r(z) (M, P), the nearest distances d1 (M,) and the
        top modes moved toward all samples' median (M, P) (the point answers before the
        fallback; the density's top modes without leg orders)."""
        self._check_fitted()
        Z1 = np.asarray(Z)
        D = self.basis_.shape[1]
        if Z1.dtype == np.float64 and Z1.shape in ((D,), (1, D)):
            S, r, score = self._head_one(Z1.reshape(-1))
        else:
            S = self._features(Z)
            r, score = self._kernel_outputs(S)
        d, idx = self._nearest(S, self.cfg.n_neighbors)
        cfg = self.cfg
        means, mass, point = kernels.refined_modes(
            self.correction_ * r,
            self._res,
            self._legs,
            kernels.arg(idx, np.int64),
            kernels.arg(d, np.float64),
            r,
            cfg.mode_radius * self.residual_scale_,
            cfg.weight_scale,
            cfg.median_scale,
            cfg.median_step,
            cfg.n_modes,
            2,
        )
        w, presence = kernels.refined_tail(
            mass,
            kernels.arg(d[:, 0], np.float64),
            kernels.arg(score, np.float64),
            self.temperature_,
            self.temperature_slope_,
            self.distance_ref_,
            float(self.u_range_[0]),
            float(self.u_range_[1]),
            kernels.arg(self.presence_coef_, np.float64),
        )
        return DensityBatch(w, means, self.noise_, presence), r, d[:, 0], point

    def estimate_one(self, z: NDArray[np.float64]) -> PoseEstimate | None:
        """`estimate(z[None]).estimates()[0]` for one descriptor z (D,) float64, the same
        values bit for bit from one compiled call (kernels.refined_one: a frame's model
        stage without the five kernels' glue, issue 11.1). None when z is not a clean
        histogram (NaN, inf or negative entries: the caller's checks raise) or in the
        projected search's rounding fallback: the caller then takes the general path."""
        self._check_fitted()
        cfg = self.cfg
        K, P = self.noise_.shape
        par = np.array(
            [
                self.correction_,
                cfg.mode_radius * self.residual_scale_,
                cfg.weight_scale,
                cfg.median_scale,
                cfg.median_step,
                self.temperature_,
                self.temperature_slope_,
                self.distance_ref_,
                self.u_range_[0],
                self.u_range_[1],
            ]
        )
        idx = self._index
        k = min(cfg.n_neighbors, idx.S.shape[0])
        if 2 * k >= idx.S.shape[0] or cfg.n_modes != K:  # the general path's search / error
            return None
        w, means, var = np.empty(K), np.empty((K, P)), np.empty((K, P))
        status, presence = kernels.refined_one(
            kernels.arg(z, np.float64),
            *self._head16,
            cfg.degree,
            kernels.arg(self.x_mean_, np.float64),
            idx.mu,
            idx.axes,
            *idx.ext8,
            idx.S,
            idx.s2,
            k,
            self._res,
            self._legs,
            par,
            2,
            kernels.arg(self.presence_coef_, np.float64),
            kernels.arg(self.noise_, np.float64),
            w,
            means,
            var,
        )
        if status == 4:  # 8 or more modes: NumPy's pairwise sum renormalises
            w = w / w.sum()
        elif status:
            return None
        return PoseEstimate(PoseDensity(weights=w, means=means, variances=var), float(presence))

    def _head_one(
        self, z: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """S (1, D), r(z) (1, P) and the presence score (1,) of one descriptor (D,) float64;
        the errors of check_histograms."""
        status, s, out = kernels.refined_head_q(
            kernels.arg(z, np.float64), *self._head16, self.cfg.degree
        )
        if status:
            check_histograms(z, "Z", self.basis_.shape[1])  # raises the one-line error
        return s[None], (out[:-1] + self.x_mean_)[None], out[-1:]

    def estimate_numpy(self, Z: NDArray[np.float64]) -> DensityBatch:
        """`estimate` by NumPy array operations (the kernel row as one float32 product, the
        modes by `_modes` as the fit's calibration computes them): the reference
        formulation of the kernels."""
        S = self._features(Z)
        r, score = self._kernel_outputs(S)
        d, idx = self._nearest(S, self.cfg.n_neighbors)
        means, mass, _, _ = self._modes(
            self.correction_ * r, self._res[idx], d, r, self._legs_at(idx)
        )
        w = _temper(mass, self._temperature(d[:, 0]))
        return DensityBatch(w, means, self.noise_, self._presence(score, d[:, 0]))

    def point_estimate(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """The point answer (M, P) for descriptors Z (M, D): the density's most probable mode
        moved toward the regression, r(z) + beta (mode - r(z)), beta the fallback fitted on
        held-out clips (fallback "auto", issue 10.6; the mode itself with "off"). The single
        pose to report per frame; the tracker weighs its particles by `estimate`'s modes."""
        return self.estimate_and_point(Z)[1]

    def predict_arrays(
        self, Z: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """(weights (M, K), means (M, K, P), variances (K, P)) of estimate(Z)."""
        b = self.estimate(Z)
        return b.weights, b.means, b.variances

    def predict_density(
        self, Z: NDArray[np.float64], top_k: int | None = None
    ) -> list[PoseDensity]:
        """p(x | z) for each row of Z (M, D): M PoseDensity with modes sorted by probability;
        with top_k, only the top_k most probable modes, weights renormalised."""
        return self.estimate(Z).densities(top_k)

    def presence(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Probability in [0, 1] that each row of Z (M, D) is a human descriptor: (M,).

        sigmoid(presence_coef_ . [1, s(z), d1(z), log d1(z)]) with d1 the Hellinger distance
        to the nearest stored training descriptor and s(z) = k(z, basis_) presence_dual_."""
        S = self._features(Z)
        return self._presence(self._kernel_outputs(S)[1], self._nearest(S, 1)[0][:, 0])

    def _presence(self, score: NDArray[np.float64], d1: NDArray[np.float64]) -> NDArray[np.float64]:
        """presence from the kernel classifier's scores (M,) and nearest distances d1 (M,)."""
        return expit(_presence_features(score, d1) @ self.presence_coef_)

    # ------------------------------------------------------------------ persistence
    _ARRAYS = (
        "basis_",
        "dual_coef_",
        "x_mean_",
        "memory_",
        "residuals_",
        "noise_",
        "u_range_",
        "presence_coef_",
        "presence_dual_",
        "fallback_",
        "leg_offsets_",
    )
    _SCALARS = (
        "correction_",
        "temperature_",
        "temperature_slope_",
        "distance_ref_",
        "residual_scale_",
    )

    def to_arrays(self, prefix: str = "refine.") -> dict[str, np.ndarray]:
        """Fitted state as plain arrays, keys `prefix + name` (config as a JSON string).
        The kernel basis and coefficients are stored as float32, the memory as float16."""
        self._check_fitted()
        return write_state(self, prefix, (*self._ARRAYS, *self._SCALARS), self.cfg, float32=True)

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], prefix: str = "refine."
    ) -> RefinedMixture:
        """Inverse of to_arrays. Missing, non-finite or inconsistent arrays raise ModelError."""
        arrays = dict(arrays)
        # a model saved before the top mode's fallback existed: none (its behaviour then)
        arrays.setdefault(prefix + "fallback", np.array(FALLBACK_OFF))
        # a model saved before leg orders existed: none (its behaviour then, see legs)
        if prefix + "memory" in arrays:
            arrays.setdefault(prefix + "leg_offsets", np.zeros(len(arrays[prefix + "memory"])))
        st = read_state(arrays, prefix, (*cls._ARRAYS, *cls._SCALARS, "config"), "refined model")
        self = cls(config_from_json(RefineConfig, st.pop("config"), "refined model"))
        for k in cls._ARRAYS:
            setattr(self, k, np.asarray(st[k], dtype=np.float64))
        self.memory_ = np.asarray(st["memory_"], dtype=np.float16)
        self.residuals_ = np.asarray(st["residuals_"], dtype=np.float16)
        for k in cls._SCALARS:
            setattr(self, k, float(st[k]))
        self._check_shapes()
        self._prepare()
        return self

    def _check_shapes(self) -> None:
        if self.basis_.ndim != 2 or self.x_mean_.ndim != 1:
            raise ModelError(
                f"refined model state: basis {self.basis_.shape} must be (B, D) and x_mean "
                f"{self.x_mean_.shape} (P,)"
            )
        (B, D), P = self.basis_.shape, self.x_mean_.shape[0]
        want = {
            "dual_coef": (self.dual_coef_, (B, P)),
            "memory": (self.memory_, (self.memory_.shape[0], D)),
            "residuals": (self.residuals_, (self.memory_.shape[0], P)),
            "noise": (self.noise_, (self.noise_.shape[0], P)),
            "u_range": (self.u_range_, (2,)),
            "presence_coef": (self.presence_coef_, (4,)),
            "presence_dual": (self.presence_dual_, (B,)),
            "fallback": (self.fallback_, (2,)),
            "leg_offsets": (self.leg_offsets_, (self.memory_.shape[0],)),
        }
        for name, (a, shape) in want.items():
            if a.shape != shape:
                raise ModelError(
                    f"refined model state: shapes disagree: {name} {a.shape}, expected "
                    f"{shape} (basis {self.basis_.shape}, memory {self.memory_.shape})"
                )


def _fixed_point_head(
    basis_t: NDArray[np.float32], coef: NDArray[np.float32]
) -> tuple[NDArray[np.uint16], NDArray[np.float32], NDArray[np.int16], NDArray[np.float64]]:
    """The one-row kernel row's operands in 16-bit fixed point (kernels.refined_head_q): the
    transposed basis (D, B), >= 0 (square-rooted histograms), as uint16 with one scale per
    basis row, and the coefficients (B, C) as int16 with one scale per column. Half the
    2.4 MB that a frame's model stage streams through; rounding errors of 1/65535 of a
    basis row's largest entry and 1/32767 of a column's."""
    b = basis_t.astype(np.float64)
    top = b.max(axis=0)
    bscale = np.where(top > 0, top / 65535.0, 1.0).astype(np.float32)
    basis_q = np.clip(np.round(b / bscale.astype(np.float64)), 0, 65535).astype(np.uint16)
    c = coef.astype(np.float64)
    ctop = np.abs(c).max(axis=0)
    cscale = np.where(ctop > 0, ctop / 32767.0, 1.0)
    coef_q = np.clip(np.round(c / cscale), -32767, 32767).astype(np.int16)
    return np.ascontiguousarray(basis_q), bscale, np.ascontiguousarray(coef_q), cscale


def _check_fit_inputs(
    Z: object, X: object, groups: object, n_folds: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64] | None]:
    """Validated Z (N, D), X (N, P) and group ids (N,) (None without groups)."""
    Z = check_histograms(Z, "Z")
    X = np.asarray(X, dtype=np.float64)
    n = Z.shape[0]
    if X.ndim != 2 or X.shape[0] != n:
        raise ShapeError(f"X must be an array of shape ({n}, P), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ShapeError(f"X {X.shape} holds NaN or inf entries")
    if n < 4 * n_folds:
        raise ShapeError(f"Z {Z.shape}: need at least {4 * n_folds} training rows")
    if groups is None:
        return Z, X, None
    g = np.asarray(groups)
    if g.shape != (n,):
        raise ShapeError(f"groups must be an array of shape ({n},), got {g.shape}")
    return Z, X, np.unique(g, return_inverse=True)[1].ravel()


def _check_leg_offsets(offsets: object, n: int) -> NDArray[np.float64]:
    """Validated leg-order offsets (n,) (zeros: none given)."""
    if offsets is None:
        return np.zeros(n)
    a = np.asarray(offsets, dtype=np.float64)
    if a.shape != (n,):
        raise ShapeError(f"leg_offsets must be an array of shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ShapeError(f"leg_offsets {a.shape} holds NaN or inf entries")
    return a


def _neighbour_residuals(
    X_mem: NDArray[np.float64],
    r_mem: NDArray[np.float64],
    idx: NDArray[np.int64],
    query_fold: NDArray[np.int64],
    lam: float,
) -> NDArray[np.float64]:
    """x_i - lam r(z_i) (C, k, P) of each calibration query's neighbours idx (C, k), with
    r the fold model that did not see the query (r_mem (F, N', P)) or the neighbour's own
    out-of-fold regression (r_mem (1, N', P))."""
    if r_mem.shape[0] == 1:
        return (X_mem - lam * r_mem[0])[idx]
    out = np.empty((idx.shape[0], idx.shape[1], X_mem.shape[1]))
    for f in range(r_mem.shape[0]):
        qf = query_fold == f
        out[qf] = (X_mem - lam * r_mem[f])[idx[qf]]
    return out


def _errors(
    H: NDArray[np.float64], X: NDArray[np.float64], error_fn: ErrorFn | None
) -> NDArray[np.float64]:
    """Error (C, K) of each hypothesis of H (C, K, P) against the truth X (C, P), by
    error_fn (default: squared Euclidean)."""
    if error_fn is None:
        return np.sum((H - X[:, None]) ** 2, axis=2)
    err = np.stack([np.asarray(error_fn(H[:, q], X), float) for q in range(H.shape[1])], axis=1)
    if err.shape != H.shape[:2]:
        raise ShapeError(f"error_fn must return shape ({H.shape[0]},), got {err.shape[:1]}")
    return err


def _best_modes(
    H: NDArray[np.float64], X: NDArray[np.float64], error_fn: ErrorFn | None
) -> NDArray[np.int64]:
    """Index (C,) of the hypothesis of H (C, K, P) nearest the truth X (C, P)."""
    return np.argmin(_errors(H, X, error_fn), axis=1)


# ---------------------------------------------------------------------------- calibration
def _presence_features(score: NDArray[np.float64], d1: NDArray[np.float64]) -> NDArray:
    """[1, s, d1, log d1] (M, 4): the presence logistic's inputs."""
    return np.stack([np.ones_like(d1), score, d1, np.log(np.maximum(d1, 1e-6))], axis=1)


def _kernel_classifier(
    Kp: NDArray[np.float64], Kn: NDArray[np.float64], Kbb: NDArray[np.float64], alpha: float
) -> NDArray[np.float64]:
    """Dual coefficients c (B,) of a class-balanced kernel ridge classifier s(z) = k(z) c
    (1 for humans, kernel rows Kp (n, B); 0 for the rest, Kn (m, B)); the ridge as
    _fit_kernel_ridge's (alpha scale-free on the basis Gram matrix Kbb)."""
    K = np.vstack([Kp, Kn])
    w = np.concatenate([np.full(len(Kp), 0.5 / len(Kp)), np.full(len(Kn), 0.5 / len(Kn))])
    y = np.concatenate([np.ones(len(Kp)), np.zeros(len(Kn))])
    H = K.T @ (K * w[:, None])
    tr = float(np.trace(H))
    lam = alpha * tr / max(float(np.trace(Kbb)), 1e-300)
    A = H + lam * Kbb + 1e-10 * tr / Kbb.shape[0] * np.eye(Kbb.shape[0])
    return np.linalg.solve(A, K.T @ (w * y))


def _balanced_logistic(
    Fp: NDArray[np.float64], Fn: NDArray[np.float64], l2: float = 1e-3
) -> NDArray[np.float64]:
    """Coefficients (F,) of p = sigmoid(F . coef): class-balanced logistic regression of
    humans (features Fp (n, F), first column 1) against non-humans (Fn (m, F)), Newton's
    method on standardised features with a small L2 penalty (none on the intercept)."""
    F = np.vstack([Fp, Fn])
    y = np.concatenate([np.ones(len(Fp)), np.zeros(len(Fn))])
    sw = np.concatenate([np.full(len(Fp), 0.5 / len(Fp)), np.full(len(Fn), 0.5 / len(Fn))])
    mu, sd = F.mean(axis=0), F.std(axis=0)
    mu[0], sd[0] = 0.0, 1.0
    sd = np.where(sd > 1e-12, sd, 1.0)
    U = (F - mu) / sd
    pen = np.full(F.shape[1], l2)
    pen[0] = 0.0
    beta = np.zeros(F.shape[1])
    for _ in range(100):
        p = expit(U @ beta)
        g = U.T @ (sw * (p - y)) + pen * beta
        Hm = (U * (sw * p * (1 - p))[:, None]).T @ U + np.diag(pen + 1e-9)
        step = np.linalg.solve(Hm, g)
        beta = beta - step
        if np.max(np.abs(step)) < 1e-10:
            break
    coef = beta / sd
    coef[0] = beta[0] - np.sum(beta[1:] * mu[1:] / sd[1:])
    return coef


def _fit_temperature(
    mass: NDArray[np.float64], best: NDArray[np.int64], u: NDArray[np.float64]
) -> tuple[float, float]:
    """Distance-dependent temperature scaling (Guo et al. 2017, extended): log T = a + b u
    with u (M,) = log(d1 / median d1) of each held-out query, (a, b) minimising the negative
    log-likelihood of `best` (M,) under mass^(1/T) (M, K). Grid search, a in
    [log 0.2, log 10], b in [-1, 4]; returns (a, b)."""
    rows = np.arange(mass.shape[0])
    best_ab, best_nll = (0.0, 0.0), np.inf
    for a in np.linspace(np.log(0.2), np.log(10.0), 33):
        for b in np.linspace(-1.0, 4.0, 21):
            p = _temper(mass, np.exp(a + b * u))[rows, best]
            v = float(-np.mean(np.log(np.maximum(p, 1e-6))))
            if v < best_nll:
                best_nll, best_ab = v, (float(a), float(b))
    return best_ab


def _ece(
    W: NDArray[np.float64], best: NDArray[np.int64], bins: int = 5, min_p: float = 0.1
) -> float:
    """Expected calibration error of the modes with probability > min_p in W (M, K): is a
    mode of probability p the best one about p of the time? (as evaluate.calibration)."""
    k = W.shape[1]
    p = W.ravel()
    correct = (np.arange(k)[None, :] == best[:, None]).ravel()
    keep = p > min_p
    p, correct = p[keep], correct[keep]
    if p.size == 0:
        return 0.0
    idx = np.clip(np.digitize(p, np.linspace(min_p, 1.0, bins + 1)) - 1, 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            ece += sel.mean() * abs(correct[sel].mean() - p[sel].mean())
    return float(ece)
