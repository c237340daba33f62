"""Shared numeric kernels: the one home for squared distances, nearest neighbours, k-means,
log-sum-exp and diagonal-Gaussian log densities (issue 13).

Rotations (Euler angles, quaternions, slerp) are not here: scipy.spatial.transform
(`Rotation`, `Slerp`) does that job and motion.py / pose.py call it directly.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from . import kernels
from .errors import ShapeError

__all__ = ["ProjectedKnn", "diag_gauss_logpdf", "kmeans", "knn", "logsumexp", "sqdist"]


def sqdist(
    a: NDArray[np.floating],
    b: NDArray[np.floating],
    b2: NDArray[np.floating] | None = None,
    opencv: bool = True,
) -> NDArray[np.floating]:
    """Squared Euclidean distances between the rows of a (n, D) and b (m, D): (n, m), >= 0.

    |a|^2 + |b|^2 - 2 a b^T, clipped at 0; b2 (m,) = the squared norms of b when known.
    float32 inputs use OpenCV's gemm (and einsum norms) unless `opencv` is False: for the
    descriptor's small products NumPy's OpenBLAS wakes its thread pool, which costs several
    ms on a busy machine; for one query against a large memory (knn) NumPy's product is
    faster. The two paths agree to rounding.
    """
    if opencv and a.dtype == np.float32 and b.dtype == np.float32:
        if b2 is None:
            b2 = np.einsum("ij,ij->i", b, b)
        ab = cv2.gemm(a, b, 1.0, None, 0.0, flags=cv2.GEMM_2_T)
        d = np.einsum("ij,ij->i", a, a)[:, None] + b2[None, :] - 2.0 * ab
    else:
        if b2 is None:
            b2 = np.sum(b * b, axis=1)
        d = np.sum(a * a, axis=1)[:, None] + b2[None, :] - 2.0 * (a @ b.T)
    return np.maximum(d, 0.0, out=d)


def knn(
    Q: NDArray[np.floating],
    S: NDArray[np.floating],
    k: int,
    s2: NDArray[np.floating] | None = None,
    exclude: NDArray[np.bool_] | None = None,
    chunk_elems: int = 4_000_000,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """The k nearest rows of S (N, D) for each row of Q (M, D), Euclidean, nearest first.

    s2 (N,): the squared norms of S when known. exclude (M, N) bool: candidates masked out
    per query (rows with fewer than k candidates get the rest at distance 10, index of a
    masked row). Works in chunks of about chunk_elems distances. Returns distances (M, k)
    (float64) and indices (M, k).
    """
    m, n = Q.shape[0], S.shape[0]
    k = min(k, n)
    if s2 is None:
        s2 = np.sum(S * S, axis=1)
    dist = np.empty((m, k))
    idx = np.empty((m, k), dtype=np.int64)
    step = max(1, chunk_elems // max(n, 1))
    for a in range(0, m, step):
        D = sqdist(Q[a : a + step], S, s2, opencv=False)
        if exclude is not None:
            D[exclude[a : a + step]] = np.inf
        part = (
            np.argpartition(D, k - 1, axis=1)[:, :k]
            if k < n
            else np.tile(np.arange(n), (D.shape[0], 1))
        )
        dp = np.take_along_axis(D, part, axis=1)
        o = np.argsort(dp, axis=1, kind="stable")
        idx[a : a + step] = np.take_along_axis(part, o, axis=1)
        dist[a : a + step] = np.sqrt(np.take_along_axis(dp, o, axis=1))
    if exclude is not None:  # fewer candidates than k: park the rest far away
        dist = np.where(np.isfinite(dist), dist, 10.0)
    return dist, idx


def kmeans(
    data: NDArray[np.floating],
    k: int,
    rng: np.random.Generator,
    n_iter: int = 100,
    n_init: int = 1,
    float32: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """k-means of data (n, d): k-means++ seeding (Arthur & Vassilvitskii 2007), then Lloyd
    iterations until the labels stop changing or n_iter; the best (lowest within-cluster
    sum of squares) of n_init runs. A cluster that empties is re-seeded at the points
    farthest from their centres.

    float32: assignment distances in float32 (faster on large data; centres stay float64).
    Deterministic for a given `rng` state. Returns centres (k, d) and labels (n,) in
    0..k-1. Raises ShapeError when n < k.
    """
    x = np.asarray(data, np.float64)
    n = x.shape[0]
    if x.ndim != 2 or n < k or k < 1:
        raise ShapeError(f"k-means needs data (n, d) with n >= k={k}, got {x.shape}")
    xa = x.astype(np.float32) if float32 else x
    best: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None
    best_cost = np.inf
    for _ in range(n_init):
        centres, labels = _lloyd(x, xa, _kmeans_pp(x, k, rng), n_iter)
        if n_init == 1:
            return centres, labels
        cost = float(np.sum(np.min(sqdist(x, centres), axis=1)))
        if cost < best_cost:
            best, best_cost = (centres, labels), cost
    return best


def _kmeans_pp(x: NDArray[np.float64], k: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """k-means++ seeds (k, d): each next seed drawn with probability ~ squared distance to
    the nearest seed so far."""
    n = x.shape[0]
    centres = np.empty((k, x.shape[1]))
    centres[0] = x[rng.integers(n)]
    closest = sqdist(x, centres[:1])[:, 0]
    for j in range(1, k):
        tot = closest.sum()
        centres[j] = x[rng.choice(n, p=closest / tot) if tot > 0 else rng.integers(n)]
        np.minimum(closest, sqdist(x, centres[j : j + 1])[:, 0], out=closest)
    return centres


def _lloyd(
    x: NDArray[np.float64], xa: NDArray[np.floating], centres: NDArray[np.float64], n_iter: int
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Lloyd iterations from `centres` (k, d) on x (n, d) (xa: x in the assignment dtype).
    Returns centres and the labels (n,) of the last assignment."""
    n, k = x.shape[0], centres.shape[0]
    labels = np.full(n, -1, np.int64)
    for _ in range(n_iter):
        d = sqdist(xa, centres.astype(xa.dtype))
        new = np.argmin(d, axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k).astype(np.float64)
        sums = np.zeros_like(centres)
        np.add.at(sums, labels, x)
        empty = counts == 0
        centres[~empty] = sums[~empty] / counts[~empty, None]
        if empty.any():
            far = np.argsort(-d[np.arange(n), labels])[: int(empty.sum())]
            centres[empty] = x[far]
    return centres, labels.astype(np.int64)


def logsumexp(
    a: NDArray[np.float64], axis: int | None = -1, keepdims: bool = False
) -> NDArray[np.float64]:
    """log sum exp of `a` along `axis`; equal to scipy.special.logsumexp to rounding.

    A deliberate copy: scipy's version (array-API dispatch, complex and sign handling) costs
    ~30 us per call, which is a third of a tracker step that calls it on small arrays several
    times per frame. This is the plain max-shift form; rows that are all -inf give -inf.
    """
    a = np.asarray(a, dtype=float)
    m = a.max(axis=axis, keepdims=True)
    if not np.isfinite(m).all():  # rows of -inf (or inf): shift those by 0 instead
        m = np.where(np.isfinite(m), m, 0.0)
    e = a - m
    np.exp(e, out=e)
    s = e.sum(axis=axis, keepdims=True)
    with np.errstate(divide="ignore"):
        out = np.log(s, out=s)
    out += m
    return out if keepdims else (np.squeeze(out, axis=axis) if axis is not None else out.item())


def diag_gauss_logpdf(
    x: NDArray[np.float64],
    means: NDArray[np.float64],
    variances: NDArray[np.float64],
    weights: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """log(w_k N(x_i; means_k, diag(variances_k))) for x (N, D), means and variances (K, D),
    weights (K,) (None: 1): (N, K).

    Expanded into matrix products, sum_d (x - mu)^2 / v = x^2 (1/v)^T - 2 x (mu/v)^T +
    sum mu^2 / v: O(N K D) flops in BLAS instead of an (N, K, D) temporary.
    """
    iv = 1.0 / variances
    m_iv = means * iv
    lw = 0.0 if weights is None else np.log(np.maximum(weights, 1e-300))
    const = (
        lw
        - 0.5 * np.sum(np.log(2 * np.pi * variances), axis=1)
        - 0.5 * np.sum(means * m_iv, axis=1)
    )
    quad = (x * x) @ iv.T - 2.0 * (x @ m_iv.T)
    return const[None, :] - 0.5 * quad


def _quantised(
    ext: NDArray[np.float64], dtype: type[np.signedinteger]
) -> tuple[NDArray[np.signedinteger], NDArray[np.float32], NDArray[np.float32], float]:
    """ProjectedKnn's row projections ext (N, d + 1) in the integer dtype, one scale per
    column: (ext_q (d + 1, N) C-contiguous, scale (d + 1,) float32 with ext ~ ext_q.T *
    scale, |ext_q.T * scale|^2 per row (N,) float32, delta: the largest row error
    |ext - ext_q.T * scale|, by which the search widens its bound)."""
    level = float(np.iinfo(dtype).max)
    top = np.abs(ext).max(axis=0)
    scale = np.where(top > 0, top / level, 1.0).astype(np.float32)
    q = np.clip(np.round(ext / scale.astype(np.float64)), -level, level)
    ext_q = np.ascontiguousarray(q.T, dtype=dtype)
    qf = q * scale.astype(np.float64)
    ext2 = np.sum(qf * qf, axis=1).astype(np.float32)
    delta = float(np.sqrt(np.max(np.sum((ext - qf) ** 2, axis=1))))
    return ext_q, scale, ext2, delta


class ProjectedKnn:
    """Exact k nearest neighbours of single queries in a fixed set S (N, D), float32, with a
    PCA lower bound that prunes most rows before any full distance is computed.

    With P the top-`dims` principal axes of S (mean mu) and, for any row m, p(m) = P (m -
    mu) and e(m) = |(I - P)(m - mu)|: |q - m|^2 >= |p(q) - p(m)|^2 + (e(q) - e(m))^2 (the
    projection onto the subspace and the reverse triangle inequality in its complement).
    A query computes that bound for every row (one (N, dims + 1) product), the full
    distances of the k rows of smallest bound (an upper bound tau on the k-th distance), then
    the full distances of the rows whose bound is <= tau only. The answer is the brute-force
    one (`knn`), up to float32 rounding of ties. For batches of many queries `knn`'s matrix
    product is faster; `query` switches to it above `batch` rows.
    """

    def __init__(self, S: NDArray[np.floating], dims: int = 24, batch: int = 16) -> None:
        S = kernels.arg(S, np.float32)  # the kernel's signature: writeable C
        if S.ndim != 2 or S.shape[0] == 0:
            raise ShapeError(f"ProjectedKnn needs rows S (N, D), got {S.shape}")
        self.S = S
        self.s2 = np.einsum("ij,ij->i", S, S)
        self.batch = batch
        mu = S.mean(axis=0, dtype=np.float64)
        C = S.astype(np.float64) - mu
        dims = int(min(dims, S.shape[1]))
        _, vecs = np.linalg.eigh(C.T @ C)  # ascending eigenvalues
        self.axes = np.ascontiguousarray(vecs[:, ::-1][:, :dims].T, dtype=np.float32)  # (d, D)
        self.mu = mu.astype(np.float32)
        proj = C @ self.axes.T.astype(np.float64)
        rest = np.sqrt(np.maximum(np.sum(C * C, axis=1) - np.sum(proj * proj, axis=1), 0.0))
        ext = np.column_stack([proj, rest])
        self.ext_t = np.ascontiguousarray(ext.T, dtype=np.float32)  # (d + 1, N): q @ ext_t
        self.ext2 = np.sum(ext * ext, axis=1).astype(np.float32)
        # the single query's pass over all rows reads them as int16 (half the bytes: the
        # search's cost when the caches are cold): ext' = ext_q * scale, within delta of ext
        self.ext_q, self.ext_scale, self.ext2_q, self.ext_delta = _quantised(ext, np.int16)
        #: the same as int8 (a quarter of the bytes, ~10% more candidates than int16, the
        #: same neighbours): the refined model's frame path (kernels.projected_knn_q's
        #: int8 signature, through kernels.refined_one)
        self.ext8 = _quantised(ext, np.int8)

    def query(self, Q: NDArray[np.floating], k: int) -> tuple[NDArray[np.float64], NDArray]:
        """Distances (M, k) float64 and indices (M, k) of the k nearest rows of S for each row
        of Q (M, D), nearest first."""
        Q = np.asarray(Q, dtype=np.float32)
        k = min(k, self.S.shape[0])
        if Q.shape[0] > self.batch or 2 * k >= self.S.shape[0]:
            return knn(Q, self.S, k, self.s2)
        dist = np.empty((Q.shape[0], k))
        idx = np.empty((Q.shape[0], k), dtype=np.int64)
        for i, q in enumerate(Q):
            dist[i], idx[i] = self._one(q, k)
        return dist, idx

    def _one(self, q: NDArray[np.float32], k: int) -> tuple[NDArray[np.float64], NDArray]:
        """One query in one compiled loop (kernels.projected_knn_q: the bound from the int16
        projections); `_one_numpy` is the same search with NumPy calls (distances equal to
        float32 rounding)."""
        dist, idx = kernels.projected_knn_q(
            kernels.arg(q, np.float32),
            self.mu,
            self.axes,
            self.ext_q,
            self.ext_scale,
            self.ext2_q,
            self.ext_delta,
            self.S,
            self.s2,
            k,
        )
        if idx[0] < 0:  # cannot happen unless rounding beat the slack: the full search
            d, i = knn(q[None], self.S, k, self.s2)
            return d[0], i[0]
        return dist, idx

    def _one_numpy(self, q: NDArray[np.float32], k: int) -> tuple[NDArray[np.float64], NDArray]:
        """`_one` with NumPy calls: the reference formulation of the kernel."""
        c = q - self.mu
        qe = np.empty(self.ext_t.shape[0], np.float32)
        qe[:-1] = self.axes @ c
        qe[-1] = np.sqrt(max(float(c @ c) - float(qe[:-1] @ qe[:-1]), 0.0))
        bound = qe @ self.ext_t  # the lower bound on |q - m|^2 of every row, in 2 passes
        bound *= -2.0
        bound += self.ext2
        q2 = float(q @ q)
        seeds = np.argpartition(bound, k - 1)[:k]
        tau = float(np.max(self.s2[seeds] - 2.0 * (self.S[seeds] @ q))) + q2
        # the bound's float32 rounding (about 1e-6 here) must not drop a true neighbour
        cand = np.flatnonzero(bound <= tau - float(qe @ qe) + 1e-4 + 1e-5 * abs(tau))
        if cand.size < k:  # cannot happen unless rounding beat the slack: the full search
            d, i = knn(q[None], self.S, k, self.s2)
            return d[0], i[0]
        d2 = self.s2[cand] - 2.0 * (self.S[cand] @ q)
        part = np.argpartition(d2, k - 1)[:k] if k < cand.size else np.arange(cand.size)
        o = part[np.argsort(d2[part], kind="stable")]
        return np.sqrt(np.maximum(d2[o].astype(np.float64) + q2, 0.0)), cand[o]
