"""Vectorised, seedable particle resamplers (equivalents of ``filterpy.monte_carlo``).

filterpy's resamplers loop in Python and draw from NumPy's global random state. These are
pure functions: they take the normalised weights and either a ``numpy.random.Generator`` or
the explicit uniform draws, and return the resampled indices, shape (N,), dtype intp.
Given the same uniform draws they return the same indices as filterpy (tests check this),
except for filterpy's residual resampler, which normalises ``weights - floor(N w)`` instead
of the residual ``N w - floor(N w)``; here the residual part is drawn as Liu & Chen intend.

Every function returns sorted indices except :func:`multinomial_resample` (whose indices
follow the order of the draws, as filterpy's) and the residual part of
:func:`residual_resample` (deterministic copies first, then the residual draws in order).

References
----------
.. [1] J. S. Liu and R. Chen. Sequential Monte Carlo methods for dynamic systems.
   JASA 93(443):1032-1044, 1998 (residual resampling).
.. [2] G. Kitagawa. Monte Carlo filter and smoother for non-Gaussian nonlinear state space
   models. J. Comput. Graph. Stat. 5(1):1-25, 1996 (stratified and systematic resampling).
.. [3] R. Douc, O. Cappe, E. Moulines. Comparison of resampling schemes for particle
   filtering. ISPA 2005 (variance comparison; systematic = Kitagawa's "deterministic").
.. [4] R. Labbe. FilterPy, ``filterpy/monte_carlo/resampling.py`` (the reference code).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ShapeError

Method = Literal["systematic", "stratified", "residual", "multinomial"]


def _weights(weights: ArrayLike) -> NDArray[np.float64]:
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 1 or w.shape[0] == 0:
        raise ShapeError(f"weights must be a non-empty array of shape (N,), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ShapeError("weights must be finite and >= 0, got negative or non-finite values")
    s = w.sum()
    if s <= 0:
        raise ShapeError(f"weights must have a positive sum, got {s!r}")
    return w / s


def _uniforms(
    rng: np.random.Generator | None, u: ArrayLike | None, n: int, name: str
) -> NDArray[np.float64]:
    if (rng is None) == (u is None):
        raise ShapeError(
            f"{name}: pass exactly one of rng (a numpy Generator) or u (uniform draws)"
        )
    if u is None:
        return rng.random(n)  # type: ignore[union-attr]
    arr = np.atleast_1d(np.asarray(u, dtype=np.float64))
    if arr.ndim != 1 or arr.shape[0] < n:
        raise ShapeError(f"{name}: u must have shape ({n},), got {arr.shape}")
    if np.any(arr < 0) or np.any(arr >= 1):
        raise ShapeError(f"{name}: u must lie in [0, 1)")
    return arr[:n]


def _cumsum(w: NDArray[np.float64]) -> NDArray[np.float64]:
    c = np.cumsum(w)
    c[-1] = 1.0  # round-off: the last bin always closes at 1
    return c


def systematic_resample(
    weights: ArrayLike,
    rng: np.random.Generator | None = None,
    *,
    u: float | ArrayLike | None = None,
    n: int | None = None,
) -> NDArray[np.intp]:
    """Systematic resampling [2, 3]: one offset u ~ U[0, 1), positions (u + i) / n.

    weights: (N,) non-negative (normalised here). rng or u (a scalar in [0, 1)).
    n: number of indices to draw (default N). Returns sorted indices (n,); particle i is
    copied floor(n w_i) or ceil(n w_i) times.
    """
    w = _weights(weights)
    n = w.shape[0] if n is None else int(n)
    if n < 1:
        raise ShapeError(f"systematic_resample: n must be >= 1, got {n}")
    u0 = _uniforms(rng, u, 1, "systematic_resample")[0]
    positions = (u0 + np.arange(n)) / n
    # filterpy's loop picks the first j with positions[i] < cumsum[j]  <=>  side="right"
    return np.minimum(np.searchsorted(_cumsum(w), positions, side="right"), w.shape[0] - 1)


def stratified_resample(
    weights: ArrayLike, rng: np.random.Generator | None = None, *, u: ArrayLike | None = None
) -> NDArray[np.intp]:
    """Stratified resampling [2]: one draw in each of the N strata, positions (u_i + i) / N.

    weights: (N,). rng or u (N,) in [0, 1). Returns sorted indices (N,).
    """
    w = _weights(weights)
    n = w.shape[0]
    positions = (_uniforms(rng, u, n, "stratified_resample") + np.arange(n)) / n
    return np.minimum(np.searchsorted(_cumsum(w), positions, side="right"), n - 1)


def multinomial_resample(
    weights: ArrayLike, rng: np.random.Generator | None = None, *, u: ArrayLike | None = None
) -> NDArray[np.intp]:
    """Multinomial resampling: N independent draws by inverting the cumulative weights.

    weights: (N,). rng or u (N,) in [0, 1). Returns indices (N,) in the order of the draws.
    """
    w = _weights(weights)
    n = w.shape[0]
    return np.searchsorted(_cumsum(w), _uniforms(rng, u, n, "multinomial_resample"))


def residual_resample(
    weights: ArrayLike, rng: np.random.Generator | None = None, *, u: ArrayLike | None = None
) -> NDArray[np.intp]:
    """Residual resampling [1]: floor(N w_i) copies of particle i, the rest multinomially.

    The R = N - sum_i floor(N w_i) remaining indices are drawn from the residual weights
    (N w_i - floor(N w_i)) / R. weights: (N,). rng or u: (N,) uniforms of which the first R
    are used (R is not known to the caller in advance). Returns indices (N,): the
    deterministic copies sorted, then the residual draws.
    """
    w = _weights(weights)
    n = w.shape[0]
    nw = n * w
    # a relative 1e-12 guards N w_i = 0.99999... after normalisation; sum(copies) <= N still
    copies = np.floor(nw * (1.0 + 1e-12)).astype(np.intp)
    k = int(copies.sum())
    det = np.repeat(np.arange(n), copies)
    r = n - k
    if u is not None:
        draws = _uniforms(None, u, r, "residual_resample")
    else:
        draws = _uniforms(rng, None, r, "residual_resample")
    if r == 0:
        return det
    residual = np.maximum(nw - copies, 0.0)
    c = _cumsum(residual / residual.sum())
    return np.concatenate([det, np.searchsorted(c, draws)])


_METHODS = {
    "systematic": systematic_resample,
    "stratified": stratified_resample,
    "residual": residual_resample,
    "multinomial": multinomial_resample,
}


def resample(
    weights: ArrayLike, rng: np.random.Generator, method: Method = "systematic"
) -> NDArray[np.intp]:
    """Dispatch to one of the resamplers by name; weights (N,), returns indices (N,)."""
    try:
        fn = _METHODS[method]
    except KeyError:
        raise ShapeError(f"method must be one of {sorted(_METHODS)}, got {method!r}") from None
    return fn(weights, rng)


def effective_sample_size(weights: ArrayLike) -> float:
    """Kish's effective sample size 1 / sum(w_i^2) of the normalised weights (N,)."""
    w = _weights(weights)
    return float(1.0 / np.sum(w * w))
