"""Compiled per-frame kernels (numba, issue 11.1): the pose stack's hot loops in few calls.

The per-frame stages (descriptor, model, tracker, joints) work on small arrays, where the
~1-5 us overhead of each NumPy call, not the arithmetic, sets the cost. Each kernel here
fuses one stage's many small array operations into one compiled loop with the same float
semantics as the NumPy formulation it replaces (float32 where that one is float32, the
same summation order where a result is compared with a threshold), so its outputs equal
the NumPy ones to float rounding; tests/test_kernels.py checks each against it on real
model inputs.

All kernels are compiled ahead of their first call from explicit signatures, with
``cache=True`` (the machine code is stored beside this file, or in numba's user cache
directory when that is not writable): the first import on a machine compiles (a few
seconds, once), later imports load the cache (tens of milliseconds).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sample_contour", "shape_context_counts", "soft_vote"]

_OPTS = {"cache": True, "fastmath": False, "nogil": True, "boundscheck": False}


# ---------------------------------------------------------------------- descriptor
@njit("float64[:, ::1](float64[:, ::1], int64)", **_OPTS)
def sample_contour(c, n):  # pragma: no cover - compiled
    """descriptor.sample_contour: n points at equal arc-length steps along the closed
    polygon c (N, 2) float64, np.interp's formula (slope * (t - s_j) + y_j, the end
    point's value at or past the last knot). A zero-length contour gives NaN rows (the
    caller raises)."""
    m = c.shape[0]
    s = np.empty(m + 1)
    s[0] = 0.0
    for i in range(m):
        j = i + 1 if i + 1 < m else 0
        dx = c[j, 0] - c[i, 0]
        dy = c[j, 1] - c[i, 1]
        s[i + 1] = s[i] + np.sqrt(dx * dx + dy * dy)
    total = s[m]
    out = np.empty((n, 2))
    if total <= 0:
        out[:] = np.nan
        return out
    step = total / n
    j = 0
    for q in range(n):
        t = q * step
        while j < m and s[j + 1] <= t:  # j: the last knot with s[j] <= t
            j += 1
        j1 = j + 1 if j + 1 < m else 0  # the closed polygon's point j + 1
        for a in range(2):
            y0 = c[j, a] if j < m else c[0, a]
            if j == m or s[j] == t:
                out[q, a] = y0
                continue
            y1 = c[j1, a]
            slope = (y1 - y0) / (s[j + 1] - s[j])
            v = slope * (t - s[j]) + y0
            if np.isnan(v):
                v = slope * (t - s[j + 1]) + y1
                if np.isnan(v) and y0 == y1:
                    v = y0
            out[q, a] = v
    return out


@njit(
    "float64[:, ::1](float32[:, ::1], int64, int64, float64[::1], float32[::1], int16[::1], "
    "int16[::1])",
    **_OPTS,
)
def shape_context_counts(p, n_radial, n_angular, radial, slopes, lut, lut_rev):  # pragma: no cover
    """descriptor.shape_contexts for n_angular divisible by 4: (n, n_radial * n_angular)
    counts / (n - 1), every unordered pair (i, i + s mod n), s = 1 .. n // 2, once, in
    float32 like `shape_contexts_numpy` (the same bins: the same counts, but for a pair
    within float rounding of a ring edge, as the mean distance's float64 sum runs in
    another order); radial = exp of the log-spaced ring edges (n_radial,) (times the mean
    pairwise distance here); slopes, lut, lut_rev: descriptor._angle_tables.
    Per shift s, one branch-free (vectorisable) loop computes the pairs' bin codes and a
    second one counts them: data-dependent branches and scattered increments in one loop
    cost ~4x more. An all-coincident point set gives a NaN first entry (the caller
    raises)."""
    n = p.shape[0]
    half = n // 2
    dim = n_radial * n_angular
    out = np.zeros((n, dim))
    x2 = np.empty(2 * n, np.float32)  # doubled coordinates: j = i + s without a wrap
    y2 = np.empty(2 * n, np.float32)
    for i in range(n):
        x2[i] = x2[i + n] = p[i, 0]
        y2[i] = y2[i + n] = p[i, 1]
    # the mean pairwise distance: float32 distances, float64 sums
    dl = np.empty(n, np.float32)
    acc = np.zeros(8)
    total = 0.0
    for s in range(1, half + 1):
        for i in range(n):
            dx = x2[i + s] - x2[i]
            dy = y2[i + s] - y2[i]
            dl[i] = np.sqrt(dx * dx + dy * dy)
        acc[:] = 0.0  # 8 partial sums (a sequential float64 sum is latency bound)
        for i0 in range(0, n - 7, 8):
            for u in range(8):
                acc[u] += dl[i0 + u]
        row = 0.0
        for i in range(n - n % 8, n):
            row += dl[i]
        for u in range(8):
            row += acc[u]
        total += 0.5 * row if (s == half and n % 2 == 0) else row  # that row lists pairs twice
    mean_r = 2.0 * total / (n * (n - 1))
    if not mean_r > 0:
        out[0, 0] = np.nan
        return out
    e2 = np.empty(n_radial, np.float32)
    for b in range(n_radial):
        e = mean_r * radial[b]
        e2[b] = np.float32(e * e)
    q = np.int32(n_angular // 4)
    eps = np.float32(1e-6)
    back = half - (1 if n % 2 == 0 else 0)  # shifts whose reverse direction is a new pair
    # column of code = ring * n_angular + angle code, forward and reverse direction; ring
    # n_radial (out of range) goes to a spare last column. int16 counts (n, dim + 1): the
    # table stays in the L1 cache (the scattered increments are the loop's cost)
    wide = (n_radial + 1) * n_angular
    fwd = np.empty(wide, np.int64)
    rev = np.empty(wide, np.int64)
    for r in range(n_radial + 1):
        for a in range(n_angular):
            fwd[r * n_angular + a] = r * n_angular + lut[a] if r < n_radial else dim
            rev[r * n_angular + a] = r * n_angular + lut_rev[a] if r < n_radial else dim
    counts = np.zeros((n, dim + 1), np.int16)
    code = np.empty(n, np.int32)
    r2 = np.empty(n, np.float32)
    adx = np.empty(n, np.float32)
    ady = np.empty(n, np.float32)
    na = np.int32(n_angular)
    for s in range(1, half + 1):
        # loops over the n pairs of this shift innermost: they vectorise
        for i in range(n):
            dx = x2[i + s] - x2[i]
            dy = y2[i + s] - y2[i]
            r2[i] = dx * dx + dy * dy
            c = np.int32(dx - eps * dy < 0) + np.int32(2) * np.int32(dy + eps * dx < 0)
            code[i] = c * q
            adx[i] = abs(dx)
            ady[i] = abs(dy)
        for t in range(slopes.shape[0]):
            st = slopes[t]
            for i in range(n):
                code[i] += np.int32(ady[i] >= adx[i] * st)
        for b in range(n_radial):
            eb = e2[b]
            for i in range(n):
                code[i] += na * np.int32(r2[i] >= eb)
        for i in range(n):
            counts[i, fwd[code[i]]] += 1
        if s <= back:
            for i in range(n - s):
                counts[i + s, rev[code[i]]] += 1
            for i in range(n - s, n):
                counts[i + s - n, rev[code[i]]] += 1
    inv = np.float64(n - 1)
    for i in range(n):
        for b in range(dim):
            out[i, b] = counts[i, b] / inv
    return out


@njit("float64[::1](float64[:, ::1], float32[:, ::1], float32[::1], int64, float32)", **_OPTS)
def soft_vote(ctx, centres_t, c2, k, coef):  # pragma: no cover - compiled
    """descriptor.ShapeContextDescriptor._vote: contexts ctx (n, D) (as float32) against
    the codebook centres_t (D, K) float32 (transposed) with squared norms c2 (K,): float32
    squared distances |x|^2 + |c|^2 - 2 x.c (clipped at 0), each row's k nearest centres
    (ties: the lower index first, as k rounds of argmin), float32 Gaussian weights
    exp((d - d_min) * coef) normalised to 1, accumulated in float64 in row order, / n.
    Equal to `_vote_numpy` to float32 rounding (its product is OpenCV's gemm)."""
    n, dim = ctx.shape
    m = centres_t.shape[1]
    h = np.zeros(m)
    x = np.empty(dim, np.float32)
    dot = np.empty(m, np.float32)
    dist = np.empty(m, np.float32)
    cand = np.empty(m + 1, np.int64)
    size = m // k
    top = np.empty(k, np.float32)
    nn = np.empty(k, np.int64)
    w = np.empty(k, np.float32)
    for i in range(n):
        x2 = np.float32(0.0)
        for d in range(dim):
            x[d] = np.float32(ctx[i, d])
            x2 += x[d] * x[d]
        dot[:] = 0.0
        for d in range(dim):
            xd = x[d]
            if xd != 0:
                for c in range(m):
                    dot[c] += xd * centres_t[d, c]
        for c in range(m):  # branch-free: vectorises
            v = x2 + c2[c] - np.float32(2.0) * dot[c]
            dist[c] = v if v > 0 else np.float32(0.0)
        # the k smallest, sorted by (distance, index), without data-dependent branches
        # over all m (their mispredictions were the cost): the largest of the minima of k
        # blocks bounds the k-th smallest from above; the few entries <= that bound are
        # compacted branch-free, then insertion-sorted
        bound = np.float32(-np.inf)
        for b in range(k):
            lo = b * size
            hi = lo + size if b < k - 1 else m
            bm = dist[lo]
            for c in range(lo + 1, hi):
                v = dist[c]
                bm = min(bm, v)
            bound = max(bound, bm)
        nc = 0
        for c in range(m):
            cand[nc] = c
            nc += np.int64(dist[c] <= bound)
        for r in range(nc):
            c = cand[r]
            v = dist[c]
            pos = r
            while pos > 0 and dist[cand[pos - 1]] > v:  # stable: equal values keep order
                cand[pos] = cand[pos - 1]
                pos -= 1
            cand[pos] = c
        for r in range(k):
            nn[r] = cand[r]
            top[r] = dist[cand[r]]
        tot = np.float32(0.0)
        for r in range(k):
            w[r] = np.exp((top[r] - top[0]) * coef)
            tot += w[r]
        for r in range(k):
            h[nn[r]] += np.float64(w[r] / tot)
    for c in range(m):
        h[c] /= n
    return h
