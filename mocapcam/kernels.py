"""Compiled per-frame kernels (numba, issue 11.1): the pose stack's hot loops in few calls.

The per-frame stages (descriptor, model, tracker, joints) work on small arrays, where the
~1-5 us overhead of each NumPy call, not the arithmetic, sets the cost. Each kernel here
fuses one stage's many small array operations into one compiled loop with the same float
semantics as the NumPy formulation it replaces (float32 where that one is float32, the
same summation order where a result is compared with a threshold), so its outputs equal
the NumPy ones to float rounding; tests/test_kernels.py checks each against it on real
model inputs.

All kernels have explicit signatures, with ``cache=True`` (the machine code is stored
beside this file, or in numba's user cache directory when that is not writable), and are
compiled for exactly those signatures on their first use (`mocapcam.jit.njit`: a command
loads only the kernels it calls, ~6 ms each from the cache, instead of all of them at
import): the first run on a machine compiles (tens of seconds, once), later runs load
the cache.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import carray, types
from numba.extending import intrinsic

from .jit import njit

__all__ = ["arg", "sample_contour", "shape_context_counts", "soft_vote"]

_OPTS = {"cache": True, "fastmath": False, "nogil": True, "boundscheck": False}


def arg(a, dtype) -> np.ndarray:
    """a as the kernels' signatures take it: a writeable C-contiguous array of dtype; a
    itself when it is one already (checked in ~0.3 us, where np.require's general path
    costs ~4 us: a frame passes ~40 arrays to kernels), else a copy (read-only inputs,
    views, other dtypes)."""
    if type(a) is np.ndarray and a.dtype == dtype and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.require(a, dtype, ("C", "W"))


@njit(**_OPTS)
def _lse(v):  # pragma: no cover - compiled
    """numerics.logsumexp of a 1-D array: max-shifted (shift 0 for a non-finite max),
    sequential sum (the kernels' one formulation of it)."""
    m = v[0]
    for i in range(1, v.shape[0]):
        m = max(m, v[i])
    if not np.isfinite(m):
        m = 0.0
    s = 0.0
    for i in range(v.shape[0]):
        s += np.exp(v[i] - m)
    return np.log(s) + m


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
        for u in range(8):  # 8 partial sums (a sequential float64 sum is latency bound)
            acc[u] = 0.0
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
    Equal to `_vote_numpy` to float32 rounding (its product is OpenCV's gemm).
    A context's zero bins add exact zeros to |x|^2 and x.c: only its nonzero bins (~18 of
    60, listed branch-free) are summed, in the same order (the same sums)."""
    n, dim = ctx.shape
    m = centres_t.shape[1]
    h = np.zeros(m)
    x = np.empty(dim, np.float32)
    nz = np.empty(dim + 1, np.int64)
    dot = np.empty(m, np.float32)
    dist = np.empty(m, np.float32)
    dbits = dist.view(np.int32)  # distances >= +0: their bits order as they do
    cand = np.empty(m + 1, np.int64)
    size = m // k
    top = np.empty(k, np.float32)
    nn = np.empty(k, np.int64)
    w = np.empty(k, np.float32)
    for i in range(n):
        nnz = 0
        for d in range(dim):  # branch-free list of the nonzero bins
            x[d] = np.float32(ctx[i, d])
            nz[nnz] = d
            nnz += np.int64(x[d] != 0)
        x2 = np.float32(0.0)
        for t in range(nnz):
            xd = x[nz[t]]
            x2 += xd * xd
        for c in range(m):
            dot[c] = 0.0
        for t in range(nnz):
            d = nz[t]
            xd = x[d]
            for c in range(m):
                dot[c] += xd * centres_t[d, c]
        for c in range(m):  # branch-free: vectorises
            v = x2 + c2[c] - np.float32(2.0) * dot[c]
            dist[c] = v if v > 0 else np.float32(0.0)
        # the k smallest, sorted by (distance, index), without data-dependent branches
        # over all m (their mispredictions were the cost): the largest of the minima of k
        # blocks (integer minima of the bits: they vectorise) bounds the k-th smallest from
        # above; the few entries <= that bound are compacted branch-free, then
        # insertion-sorted
        bound = np.int32(-2147483647)
        for b in range(k):
            lo = b * size
            hi = lo + size if b < k - 1 else m
            bm = dbits[lo]
            for c in range(lo + 1, hi):
                bm = min(bm, dbits[c])
            bound = max(bound, bm)
        nc = 0
        for c in range(m):
            cand[nc] = c
            nc += np.int64(dbits[c] <= bound)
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


# ---------------------------------------------------------------------- model (refine.py)
@njit(**_OPTS)
def _gram_sqdist(gram, diag, a, ga, out):  # pragma: no cover - compiled
    """refine._gram_sqdist for one query: |x_j - sum_i a_i x_i|^2 (k,) into out (ga: the
    product gram a; the loops run along the rows of the symmetric gram: they vectorise)."""
    k = a.shape[0]
    for i in range(k):
        ga[i] = 0.0
    for j in range(k):
        aj = a[j]
        for i in range(k):
            ga[i] += gram[j, i] * aj
    aga = 0.0
    for i in range(k):
        aga += a[i] * ga[i]
    for i in range(k):
        v = aga + diag[i] - ga[i] - ga[i]
        out[i] = max(0.0, v)


@njit(
    "Tuple((float64[:, :, ::1], float64[:, ::1], float64[:, ::1]))(float64[:, ::1], "
    "float64[:, ::1], int8[::1], int64[:, ::1], float64[:, ::1], float64[:, ::1], float64, "
    "float64, float64, float64, int64, int64)",
    **_OPTS,
)
def refined_modes(
    r,
    residuals,
    legs,
    idx,
    d,
    fallback,
    radius,
    weight_scale,
    median_scale,
    median_step,
    n_modes,
    iters,
):  # pragma: no cover - compiled
    """refine.RefinedMixture._modes for M queries, from the memory's residuals (N, P), leg
    orders legs (N,) (-1, 0 = either, +1: refine.gram_modes) and each query's neighbour
    indices idx (M, k) and distances d (M, k): the samples r + res (r (M, P) = correction *
    r(z)), greedy weighted mean-shift modes of one leg order each on their centred Gram
    matrix (gram_modes), the weighted geometric medians (gram_geometric_median) of the top
    mode's order and of all samples, and the top mode's steps toward each. Returns means
    (M, n_modes, P) (unfound modes at fallback (M, P); the top one stepped toward its
    order's median), the raw mass (M, n_modes), most massive first (stable order), and the
    point answers (M, P) (the top mode stepped toward the median of all samples; the top
    mode itself when the samples hold one leg order). float64 like the NumPy formulation;
    sums run in another order (results equal to ~1e-12)."""
    M, k = idx.shape
    P = residuals.shape[1]
    means = np.empty((M, n_modes, P))
    mass_out = np.zeros((M, n_modes))
    point = np.empty((M, P))
    lab = np.empty(k, np.int8)
    compat = np.empty(k, np.bool_)
    order_of = np.zeros(n_modes, np.int8)
    wmed = np.empty(k)
    res = np.empty((k, P))
    cen_t = np.empty((P, k))
    mu = np.empty(P)
    step = np.empty(P)
    gram = np.empty((k, k))
    G = np.empty((k, k))
    diag = np.empty(k)
    w = np.empty(k)
    wm = np.empty(k)
    wa = np.empty(k)
    alive = np.empty(k, np.bool_)
    member = np.empty(k, np.bool_)
    a = np.empty(k)
    ga = np.empty(k)
    d2 = np.empty(k)
    dens = np.empty(k)
    C = np.empty((n_modes, k))
    mass = np.empty(n_modes)
    found = np.empty(n_modes, np.bool_)
    order = np.empty(n_modes, np.int64)
    inv = -0.5 / radius**2
    r4 = 4.0 * radius**2
    iw = -(weight_scale**2)
    im = -(median_scale**2)
    for m in range(M):
        # the samples' residuals, centred, and their Gram matrix
        split = False
        for j in range(k):
            row = idx[m, j]
            lab[j] = legs[row]
            split |= lab[j] != 0
            for p in range(P):
                res[j, p] = residuals[row, p]
        for p in range(P):
            mu[p] = 0.0
        for j in range(k):
            for p in range(P):
                mu[p] += res[j, p]
        for p in range(P):
            mu[p] /= k
        for j in range(k):
            for p in range(P):
                cen_t[p, j] = res[j, p] - mu[p]
        for i in range(k):
            for j in range(k):
                gram[i, j] = 0.0
        for i in range(k):  # innermost along j: vectorises
            for p in range(P):
                c = cen_t[p, i]
                for j in range(k):
                    gram[i, j] += c * cen_t[p, j]
        for i in range(k):
            diag[i] = gram[i, i]
        for i in range(k):  # gram is exactly symmetric (the same products, in order): so is G
            for j in range(i, k):
                v = diag[i] + diag[j] - 2.0 * gram[i, j]
                G[i, j] = np.exp(inv * (max(0.0, v)))
                G[j, i] = G[i, j]
        # neighbour weights (adaptive bandwidth: the 5th neighbour's distance)
        h = d[m, min(k - 1, 4)] + 1e-12
        for j in range(k):
            u = d[m, j] / h
            u *= u
            u *= 0.5
            w[j] = np.exp(u / iw)
            wm[j] = np.exp(u / im)
        # greedy modes
        for j in range(k):
            alive[j] = True
        for q in range(n_modes):
            mass[q] = 0.0
            found[q] = False
            for j in range(k):
                C[q, j] = 0.0
        for q in range(n_modes):
            any_alive = False
            for j in range(k):
                any_alive |= alive[j]
            if not any_alive:
                break
            for j in range(k):
                wa[j] = w[j] if alive[j] else 0.0
            for i in range(k):
                dens[i] = 0.0
            for j in range(k):  # G symmetric: dens = G wa along G's rows
                wj = wa[j]
                for i in range(k):
                    dens[i] += G[j, i] * wj
            seed = -1
            best = 0.0
            for i in range(k):
                s = dens[i] if alive[i] else -1.0
                if seed < 0 or s > best:
                    seed = i
                    best = s
            # the mode's leg order: the seed's, or (seed in the dead zone) the heavier order
            # among the seed's kernel weights; its samples: that order's and the dead zone's
            o = lab[seed]
            if o == 0:
                plus = 0.0
                minus = 0.0
                for j in range(k):
                    g = G[seed, j] * wa[j]
                    if lab[j] > 0:
                        plus += g
                    elif lab[j] < 0:
                        minus += g
                o = np.int8(1) if plus >= minus else np.int8(-1)
            order_of[q] = o
            for j in range(k):
                compat[j] = lab[j] == 0 or lab[j] == o
                if not compat[j]:
                    wa[j] = 0.0
            s = 0.0
            for j in range(k):
                a[j] = G[seed, j] * wa[j]
                s += a[j]
            s = max(s, 1e-300)
            for j in range(k):
                a[j] /= s
            for _ in range(iters):
                _gram_sqdist(gram, diag, a, ga, d2)
                s = 0.0
                for j in range(k):
                    d2[j] = np.exp(inv * d2[j]) * wa[j]
                    s += d2[j]
                if s > 1e-300:
                    for j in range(k):
                        a[j] = d2[j] / s
            _gram_sqdist(gram, diag, a, ga, d2)
            s = 0.0
            for j in range(k):
                member[j] = ((d2[j] < r4 and compat[j]) or j == seed) and alive[j]
                if member[j]:
                    s += w[j]
                    alive[j] = False
            for j in range(k):
                C[q, j] = a[j]
            mass[q] = s
            found[q] = True
        # most massive first (stable)
        for q in range(n_modes):
            order[q] = q
        for q in range(1, n_modes):
            o = order[q]
            pos = q
            while pos > 0 and mass[order[pos - 1]] < mass[o]:
                order[pos] = order[pos - 1]
                pos -= 1
            order[pos] = o
        # means: convex combinations of the samples r + res (innermost along p)
        for q in range(n_modes):
            o = order[q]
            mass_out[m, q] = mass[o]
            if found[o]:
                for p in range(P):
                    means[m, q, p] = 0.0
                for j in range(k):
                    c = C[o, j]
                    for p in range(P):
                        means[m, q, p] += c * (r[m, p] + res[j, p])
            else:
                for p in range(P):
                    means[m, q, p] = fallback[m, p]
        # the weighted geometric medians, from the top mode, and the top mode's steps
        # toward them by at most median_step radii: pass 0 over all samples (the point
        # answer), pass 1 over the top mode's leg order (the density's top mode; the point
        # answer when the samples hold one order)
        for p in range(P):
            mu[p] = means[m, 0, p]  # the top mode before its step
        for g_pass in range(2 if split else 1):
            for j in range(k):
                use = g_pass == 0 or lab[j] == 0 or lab[j] == order_of[order[0]]
                wmed[j] = wm[j] if use else 0.0
                a[j] = C[order[0], j] if found[order[0]] else 1.0 / k
            for _ in range(10):
                _gram_sqdist(gram, diag, a, ga, d2)
                s = 0.0
                for j in range(k):
                    d2[j] = wmed[j] / (np.sqrt(d2[j]) + 1e-9)
                    s += d2[j]
                for j in range(k):
                    a[j] = d2[j] / s
            for p in range(P):
                step[p] = 0.0
            for j in range(k):
                c = a[j]
                for p in range(P):
                    step[p] += c * (r[m, p] + res[j, p])
            nrm = 0.0
            for p in range(P):
                step[p] -= mu[p]
                nrm += step[p] * step[p]
            f = min(1.0, median_step * radius / max(np.sqrt(nrm), 1e-12))
            for p in range(P):
                means[m, 0, p] = mu[p] + step[p] * f
            if g_pass == 0:
                for p in range(P):
                    point[m, p] = means[m, 0, p]
    return means, mass_out, point


# ---------------------------------------------------------------------- nearest neighbours
@njit(**_OPTS)
def _kth_smallest(values, k):  # pragma: no cover - compiled
    """The k-th smallest (k >= 1) of values (n,): Hoare's quickselect on a copy, middle
    pivot (np.sort takes seconds to compile)."""
    a = values.copy()
    lo, hi, t = 0, a.shape[0] - 1, k - 1
    while lo < hi:
        pivot = a[(lo + hi) // 2]
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if t <= j:
            hi = j
        elif t >= i:
            lo = i
        else:
            break
    return a[t]


@njit(**_OPTS)
def _full_d2(S, s2, q, n):  # pragma: no cover - compiled
    """|S_n|^2 - 2 S_n . q (float32, 4 partial sums) for row n."""
    D = S.shape[1]
    a0 = a1 = a2 = a3 = np.float32(0.0)
    j = 0
    while j + 4 <= D:
        a0 += S[n, j] * q[j]
        a1 += S[n, j + 1] * q[j + 1]
        a2 += S[n, j + 2] * q[j + 2]
        a3 += S[n, j + 3] * q[j + 3]
        j += 4
    while j < D:
        a0 += S[n, j] * q[j]
        j += 1
    return s2[n] - np.float32(2.0) * ((a0 + a1) + (a2 + a3))


@njit(**_OPTS)
def _full_d2_rows(S, s2, q, rows, nr, out):  # pragma: no cover - compiled
    """_full_d2 of rows[:nr] into out[:nr], two rows at a time (their 8 partial sums
    overlap the memory reads; each row's sums are _full_d2's, in its order)."""
    D = S.shape[1]
    i = 0
    while i + 2 <= nr:
        n = rows[i]
        m = rows[i + 1]
        a0 = a1 = a2 = a3 = np.float32(0.0)
        b0 = b1 = b2 = b3 = np.float32(0.0)
        j = 0
        while j + 4 <= D:
            a0 += S[n, j] * q[j]
            b0 += S[m, j] * q[j]
            a1 += S[n, j + 1] * q[j + 1]
            b1 += S[m, j + 1] * q[j + 1]
            a2 += S[n, j + 2] * q[j + 2]
            b2 += S[m, j + 2] * q[j + 2]
            a3 += S[n, j + 3] * q[j + 3]
            b3 += S[m, j + 3] * q[j + 3]
            j += 4
        while j < D:
            a0 += S[n, j] * q[j]
            b0 += S[m, j] * q[j]
            j += 1
        out[i] = s2[n] - np.float32(2.0) * ((a0 + a1) + (a2 + a3))
        out[i + 1] = s2[m] - np.float32(2.0) * ((b0 + b1) + (b2 + b3))
        i += 2
    if i < nr:
        out[i] = _full_d2(S, s2, q, rows[i])


@njit(**_OPTS)
def _query_projection(q, mu, axes):  # pragma: no cover - compiled
    """The query's PCA coordinates (qe: nd axes + the residual's norm, float32), |qe|^2
    (float64) and |q|^2 (float32): the projected kNN's first pass (both kernels)."""
    D = q.shape[0]
    nd = axes.shape[0]
    c = np.empty(D, np.float32)
    cc = np.float32(0.0)
    q2 = np.float32(0.0)
    for j in range(D):
        c[j] = q[j] - mu[j]
        cc += c[j] * c[j]
        q2 += q[j] * q[j]
    qe = np.empty(nd + 1, np.float32)
    pp = np.float32(0.0)
    for a in range(nd):
        s = np.float32(0.0)
        for j in range(D):
            s += axes[a, j] * c[j]
        qe[a] = s
        pp += s * s
    qe[nd] = np.float32(np.sqrt(max(np.float64(cc) - np.float64(pp), 0.0)))
    qq = np.float64(pp) + np.float64(qe[nd]) * np.float64(qe[nd])
    return qe, qq, q2


@njit(**_OPTS)
def _projection_bound(ext2, ext, coef):  # pragma: no cover - compiled
    """The PCA lower bound of every row's squared distance, float32: ext2[n] + sum_a
    coef[a] ext[a, n] over the rows' projections ext (d + 1, N; float32, or int16 with
    the quantisation scale folded into coef = -2 qe scale)."""
    N = ext2.shape[0]
    A = coef.shape[0]
    bound = np.empty(N, np.float32)
    for n in range(N):
        bound[n] = ext2[n]
    a = 0
    while a + 2 <= A:  # two components per pass over the bounds (the same sums, in order)
        f0 = coef[a]
        f1 = coef[a + 1]
        e0 = ext[a]
        e1 = ext[a + 1]
        for n in range(N):
            bound[n] = (bound[n] + f0 * np.float32(e0[n])) + f1 * np.float32(e1[n])
        a += 2
    if a < A:
        f0 = coef[a]
        e0 = ext[a]
        for n in range(N):
            bound[n] += f0 * np.float32(e0[n])
    return bound


@njit(**_OPTS)
def _seed_bound(bound, S, s2, q, k):  # pragma: no cover - compiled
    """Seeds: the row of smallest bound in each of 4k blocks; the k-th smallest of their
    full squared distances (without |q|^2), an upper bound on the k-th neighbour's."""
    N = bound.shape[0]
    nb = min(4 * k, N)
    size = N // nb
    seed_d = np.empty(nb, np.float32)
    seeds = np.empty(nb, np.int64)
    for b in range(nb):
        lo = b * size
        hi = lo + size if b < nb - 1 else N
        bi = lo
        bv = bound[lo]
        for n in range(lo + 1, hi):
            if bound[n] < bv:
                bv = bound[n]
                bi = n
        seeds[b] = bi
    _full_d2_rows(S, s2, q, seeds, nb, seed_d)
    return _kth_smallest(seed_d, k)


@njit(**_OPTS)
def _nearest_candidates(bound, lim, S, s2, q, q2, k):  # pragma: no cover - compiled
    """The k nearest of the rows whose bound is <= lim, sorted by (distance, row): full
    float32 distances of the candidates only, those <= the k-th smallest in row order,
    insertion-sorted (stable). rows[0] = -1 when fewer than k rows are candidates."""
    N = bound.shape[0]
    cand = np.empty(N, np.int64)
    nc = 0
    for n in range(N):  # branch-free compaction
        cand[nc] = n
        nc += np.int64(bound[n] <= lim)
    dist = np.empty(k)
    rows = np.empty(k, np.int64)
    if nc < k:
        rows[0] = -1
        return dist, rows
    d2 = np.empty(nc, np.float32)
    _full_d2_rows(S, s2, q, cand, nc, d2)
    kth = _kth_smallest(d2, k)
    o = np.empty(nc, np.int64)
    no = 0
    for i in range(nc):
        o[no] = i
        no += np.int64(d2[i] <= kth)
    for i in range(1, no):
        ci = o[i]
        v = d2[ci]
        pos = i
        while pos > 0 and d2[o[pos - 1]] > v:
            o[pos] = o[pos - 1]
            pos -= 1
        o[pos] = ci
    for i in range(k):
        v = np.float64(d2[o[i]]) + np.float64(q2)
        dist[i] = np.sqrt(max(0.0, v))
        rows[i] = cand[o[i]]
    return dist, rows


@njit(
    "Tuple((float64[::1], int64[::1]))(float32[::1], float32[::1], float32[:, ::1], "
    "float32[:, ::1], float32[::1], float32[:, ::1], float32[::1], int64)",
    **_OPTS,
)
def projected_knn(q, mu, axes, ext_t, ext2, S, s2, k):  # pragma: no cover - compiled
    """numerics.ProjectedKnn's exact single query in one loop: the PCA lower bound of every
    row's squared distance (ext2 - 2 qe . ext), an upper bound tau on the k-th distance
    from the full distances of the rows of smallest bound in 4k blocks (the k-th smallest
    of those), the full distances of the rows whose bound is <= tau only, and their k
    smallest, sorted by (distance, row). float32 like the NumPy formulation (sums in
    another order: distances equal to float32 rounding). Returns distances (k,) float64 and
    rows (k,); rows[0] = -1 when the bound's rounding left fewer than k candidates (the
    caller then searches all rows)."""
    nd = axes.shape[0]
    qe, qq, q2 = _query_projection(q, mu, axes)
    coef = np.empty(nd + 1, np.float32)
    for a in range(nd + 1):
        coef[a] = np.float32(-2.0) * qe[a]
    bound = _projection_bound(ext2, ext_t, coef)
    # seeds: the row of smallest bound in each of 4k blocks; tau from their full distances
    tau = np.float64(_seed_bound(bound, S, s2, q, k)) + np.float64(q2)
    lim = np.float32(tau - qq + 1e-4 + 1e-5 * abs(tau))
    return _nearest_candidates(bound, lim, S, s2, q, q2, k)


_KNN_Q = (
    "Tuple((float64[::1], int64[::1]))(float32[::1], float32[::1], float32[:, ::1], "
    "{}[:, ::1], float32[::1], float32[::1], float64, float32[:, ::1], float32[::1], int64)"
)


@njit([_KNN_Q.format("int16"), _KNN_Q.format("int8")], **_OPTS)
def projected_knn_q(q, mu, axes, ext_q, scale, ext2, delta, S, s2, k):  # pragma: no cover
    """projected_knn with the rows' projections stored as int16 (ext_q (d + 1, N), value
    ext_q * scale per component: half the bytes of the pass that reads all N rows, the
    stage's cost when the caches are cold). The bound then holds for the quantised
    projections ext', within delta (the largest |ext - ext'|, a row's rounding) of the
    exact ones: |qe - ext'| <= |qe - ext| + delta <= sqrt(tau) + delta keeps every true
    neighbour among the candidates; their full distances are the same float32 ones as
    projected_knn's, so is the answer (ext2: |ext'|^2 per row). int8 projections
    (RefinedMixture's frame path): a quarter of the float32 bytes, a wider delta and ~10%
    more candidates, the same answer."""
    nd = axes.shape[0]
    qe, qq, q2 = _query_projection(q, mu, axes)
    coef = np.empty(nd + 1, np.float32)
    for a in range(nd + 1):
        coef[a] = np.float32(-2.0) * qe[a] * scale[a]
    bound = _projection_bound(ext2, ext_q, coef)
    tau = np.float64(_seed_bound(bound, S, s2, q, k)) + np.float64(q2)
    reach = np.sqrt(max(tau, 0.0)) + delta
    lim = np.float32(reach * reach - qq + 1e-4 + 1e-5 * abs(tau))
    return _nearest_candidates(bound, lim, S, s2, q, q2, k)


# ---------------------------------------------------------------------- joints (pose.py)
@njit(**_OPTS)
def _rotation_6d(x, n, o, R):  # pragma: no cover - compiled
    """pose.rotation_from_6d of x[n, o : o + 6] into R (3, 3): Gram-Schmidt with its
    fallbacks (a zero first column -> e_x; a second column parallel to the first -> any
    unit vector orthogonal to it), the same float64 operations."""
    x1, y1, z1 = x[n, o], x[n, o + 1], x[n, o + 2]
    n1 = np.sqrt(x1 * x1 + y1 * y1 + z1 * z1)
    if n1 > 1e-12:
        inv = 1.0 / n1
        x1, y1, z1 = x1 * inv, y1 * inv, z1 * inv
    else:
        x1, y1, z1 = 1.0, y1 * 0.0, z1 * 0.0
    x2, y2, z2 = x[n, o + 3], x[n, o + 4], x[n, o + 5]
    d = x1 * x2 + y1 * y2 + z1 * z2
    x2, y2, z2 = x2 - d * x1, y2 - d * y1, z2 - d * z1
    n2 = np.sqrt(x2 * x2 + y2 * y2 + z2 * z2)
    if n2 > 1e-12:
        inv2 = 1.0 / n2
        x2, y2, z2 = x2 * inv2, y2 * inv2, z2 * inv2
    else:  # b1 x e_x, or b1 x e_y
        if abs(x1) < 0.9:
            ax, ay, az = 0.0, z1, -y1
        else:
            ax, ay, az = -z1, 0.0, x1
        na = np.sqrt(ax * ax + ay * ay + az * az)
        x2, y2, z2 = ax / na, ay / na, az / na
    R[0, 0], R[1, 0], R[2, 0] = x1, y1, z1
    R[0, 1], R[1, 1], R[2, 1] = x2, y2, z2
    R[0, 2] = y1 * z2 - z1 * y2
    R[1, 2] = z1 * x2 - x1 * z2
    R[2, 2] = x1 * y2 - y1 * x2


@njit("float64[:, ::1](float64[:, ::1], int64[::1], float64[::1])", **_OPTS)
def twin_gather(x, src, sign):  # pragma: no cover - compiled
    """pose.PoseSpace.twin for axis-aligned rigs: every body joint's 6-D rotation to a
    matrix, then out[:, i] = rotations.flat[:, src[i]] * sign[i] (flat index joint * 9 +
    row * 3 + column)."""
    N, P = x.shape
    nb = P // 6
    out = np.empty((N, src.shape[0]))
    flat = np.empty(nb * 9)
    R = np.empty((3, 3))
    for n in range(N):
        for b in range(nb):
            _rotation_6d(x, n, 6 * b, R)
            for i in range(3):
                for c in range(3):
                    flat[9 * b + 3 * i + c] = R[i, c]
        for i in range(src.shape[0]):
            out[n, i] = flat[src[i]] * sign[i]
    return out


@njit(
    "float64[:, :, ::1](float64[:, ::1], int64[::1], int64[::1], float64[:, ::1], "
    "float64[:, :, ::1])",
    **_OPTS,
)
def joints_fk(x, body_slot, parents, trans, rest):  # pragma: no cover - compiled
    """pose.PoseSpace.joints_camera: pose vectors x (N, 6 Jb) -> joints (N, J', 3): each
    body joint's 6-D rotation to a matrix (rotation_from_6d's Gram-Schmidt and its
    fallbacks), then forward kinematics down the joint list (parents[m] < m; joint 0 the
    pelvis at the origin, its rotation the camera-frame orientation; non-body joints at
    their rest rotation; trans (J', 3) each joint's offset from its parent). The same
    float64 operations as the NumPy formulation."""
    N = x.shape[0]
    nb = body_slot.shape[0]
    nj = parents.shape[0]
    out = np.zeros((N, nj, 3))
    local = np.empty((nj, 3, 3))
    glob = np.empty((nj, 3, 3))
    for n in range(N):
        for m in range(nj):
            for i in range(3):
                for j in range(3):
                    local[m, i, j] = rest[m, i, j]
        for b in range(nb):
            _rotation_6d(x, n, 6 * b, local[body_slot[b]])
        for i in range(3):
            for j in range(3):
                glob[0, i, j] = local[0, i, j]
        for m in range(1, nj):
            p = parents[m]
            for i in range(3):
                t = 0.0
                for k in range(3):
                    t += glob[p, i, k] * trans[m, k]
                out[n, m, i] = out[n, p, i] + t
                for j in range(3):
                    s = 0.0
                    for k in range(3):
                        s += glob[p, i, k] * local[m, k, j]
                    glob[m, i, j] = s
    return out


# ---------------------------------------------------------------------- tracker
@njit(
    "float64[:, ::1](float64[:, ::1], float64[:, ::1], float64[:, ::1], float64[::1])",
    **_OPTS,
)
def diag_gauss_mixture(x, means, variances, weights):  # pragma: no cover - compiled
    """numerics.diag_gauss_logpdf: log(w_k N(x_i; mu_k, diag(v_k))) (N, K) for x (N, P),
    means and variances (K, P), weights (K,), summed directly (not expanded into products:
    equal to rounding, without the expansion's cancellation). Innermost along the
    particles (x transposed once): the N sums of a component run in vector lanes, each
    summed over p in order (the same sums, bit for bit, as with the K sums innermost,
    1.6x faster at N = 200, K = 8, P = 96)."""
    N, P = x.shape
    K = means.shape[0]
    out = np.empty((N, K))
    xt = np.empty((P, N))
    for i in range(N):
        for p in range(P):
            xt[p, i] = x[i, p]
    acc = np.empty(N)
    for k in range(K):
        c = np.log(max(weights[k], 1e-300))
        s = 0.0
        for p in range(P):
            s += np.log(2 * np.pi * variances[k, p])
        const = c - 0.5 * s
        for i in range(N):
            acc[i] = 0.0
        for p in range(P):
            m = means[k, p]
            iv = 1.0 / variances[k, p]
            row = xt[p]
            for i in range(N):
                d = row[i] - m
                acc[i] += d * d * iv
        for i in range(N):
            out[i, k] = const - 0.5 * acc[i]
    return out


@njit(
    "Tuple((float64[:, ::1], float64[::1]))(float64[:, ::1], float64[::1], float64[:, ::1], "
    "float64[:, ::1], float64[::1], int64[::1], float64[::1], float64[:, ::1])",
    **_OPTS,
)
def optimal_draws(prior_mean, q, means, variances, weights, parents, u, e):  # pragma: no cover
    """tracker.optimal_proposal from its random draws: u (N,) uniforms (the component) and
    e (N, P) standard normals (the draw), particle i's prior mean prior_mean[parents[i]]
    (U, P). The predictive log-likelihoods pred (U, K) = log w_k N(mu_k; m, diag(q + V_k))
    once per distinct row, their log-sum-exp and responsibilities; component k_i = the
    number of cumulative responsibilities below u_i times their total; x_i = (s_k / q) m +
    s_k mu_k / V_k + sqrt(s_k) e_i with s_k = 1 / (1 / q + 1 / V_k). Returns x (N, P) and
    log_pred (N,)."""
    U, P = prior_mean.shape
    K = means.shape[0]
    N = parents.shape[0]
    vq = np.empty((K, P))
    for k in range(K):
        for p in range(P):
            vq[k, p] = q[p] + variances[k, p]
    pred = diag_gauss_mixture(prior_mean, means, vq, weights)
    lse = np.empty(U)
    resp = np.empty((U, K))
    for j in range(U):
        lse[j] = _lse(pred[j])
        for k in range(K):
            resp[j, k] = np.exp(pred[j, k] - lse[j])
    gain = np.empty((K, P))
    offset = np.empty((K, P))
    sd = np.empty((K, P))
    for k in range(K):
        for p in range(P):
            iq = 1.0 / q[p]
            s = 1.0 / (iq + 1.0 / variances[k, p])
            gain[k, p] = s * iq
            offset[k, p] = s * means[k, p] / variances[k, p]
            sd[k, p] = np.sqrt(s)
    x = np.empty((N, P))
    log_pred = np.empty(N)
    cum = np.empty(K)
    for i in range(N):
        j = parents[i]
        log_pred[i] = lse[j]
        c = 0.0
        for k in range(K):
            c += resp[j, k]
            cum[k] = c
        t = u[i] * cum[K - 1]
        kk = 0
        for k in range(K):
            kk += np.int64(cum[k] < t)
        kk = min(kk, K - 1)
        for p in range(P):
            x[i, p] = (gain[kk, p] * prior_mean[j, p] + offset[kk, p]) + e[i, p] * sd[kk, p]
    return x, log_pred


@njit("float64(float64[:, ::1], float64[:, ::1], float64[::1])", **_OPTS)
def log_expected_density(means, variances, weights):  # pragma: no cover - compiled
    """tracker.log_expected_density: log sum_jk w_j w_k N(mu_j; mu_k, V_j + V_k) of a
    diagonal Gaussian mixture (K, P)."""
    K, P = means.shape
    lw = np.empty(K)
    for k in range(K):
        lw[k] = np.log(max(weights[k], 1e-300))
    terms = np.empty(K * K)
    for j in range(K):
        for k in range(j, K):  # the (k, j) sum is the (j, k) one, bit for bit
            s = 0.0
            for p in range(P):
                v = variances[j, p] + variances[k, p]
                d = means[j, p] - means[k, p]
                s += d * d / v + np.log(2 * np.pi * v)
            terms[j * K + k] = -0.5 * s + lw[j] + lw[k]
            terms[k * K + j] = -0.5 * s + lw[k] + lw[j]
    return _lse(terms)


@njit("float64[::1](float64[:, ::1], float64[::1])", **_OPTS)
def heading(x, f):  # pragma: no cover - compiled
    """pose.PoseSpace.heading: atan2(R[0] . f, R[2] . f) of the pelvis rotation (the first
    6-D block of each row of x (N, P)), f the forward axis (3,)."""
    N = x.shape[0]
    out = np.empty(N)
    R = np.empty((3, 3))
    for n in range(N):
        _rotation_6d(x, n, 0, R)
        a = R[0, 0] * f[0] + R[0, 1] * f[1] + R[0, 2] * f[2]
        b = R[2, 0] * f[0] + R[2, 1] * f[1] + R[2, 2] * f[2]
        out[n] = np.arctan2(a, b)
    return out


# ---------------------------------------------------------------------- model, one row
@njit(
    "Tuple((int64, float64[::1], float64[::1]))(float64[::1], uint16[:, ::1], float32[::1], "
    "int16[:, ::1], float64[::1], int64)",
    **_OPTS,
)
def refined_head_q(z, basis_q, bscale, coef_q, cscale, degree):  # pragma: no cover
    """RefinedMixture's per-query front for one descriptor z (D,) (a frame; issue 11.1): the
    histogram checks (status 1: a NaN or inf entry, 2: a negative one; the caller raises),
    the square-rooted unit-sum histogram s (D,), and the kernel row k_b = (s . basis_b)^degree
    against the basis times the coefficients (the regression's dual coefficients and the
    presence classifier's): (P + 1,) float64. The operands in 16-bit fixed point
    (refine._fixed_point_head): the basis transposed (D, B) as uint16 with one scale per
    basis row (basis_b ~ basis_q[:, b] * bscale[b]), the coefficients (B, P + 1) as int16
    with one scale per column (out[c] = cscale[c] sum_b k_b coef_q[b, c]), summed in
    float32 (8 lanes): half the bytes of float32 operands (2.4 -> 1.2 MB per frame: the
    stage's cost once other stages have evicted them) and twice the lanes of float64 sums.
    r(z) moves by <= 1.5e-3 against the float64 formulation on the eval sets (the
    per-dimension pose noise is ~0.13; the density's weights, from the neighbours'
    distances, do not move), the presence by <= 1e-3."""
    D = z.shape[0]
    B = basis_q.shape[1]
    C = coef_q.shape[1]
    s = np.empty(D)
    out = np.zeros(C)
    tot = 0.0
    for d in range(D):
        v = z[d]
        if not np.isfinite(v):
            return 1, s, out
        if v < 0:
            return 2, s, out
        tot += v
    inv = 1.0 / tot if tot > 0 else 1.0
    for d in range(D):
        s[d] = np.sqrt(z[d] * inv)
    g = np.zeros(B, np.float32)
    for d in range(D):  # innermost along the basis: vectorises
        sd = np.float32(s[d])
        if sd != 0:
            for b in range(B):
                g[b] += sd * np.float32(basis_q[d, b])
    acc = np.zeros(C, np.float32)
    for b in range(B):
        base = g[b] * bscale[b]
        kb = np.float32(1.0)
        p = degree
        while p:  # kb = g^degree by repeated squaring
            if p & 1:
                kb *= base
            base *= base
            p >>= 1
        for c in range(C):
            acc[c] += kb * np.float32(coef_q[b, c])
    for c in range(C):
        out[c] = np.float64(acc[c]) * cscale[c]
    return 0, s, out


@njit(
    "Tuple((float64[:, ::1], float64[::1]))(float64[:, ::1], float64[::1], float64[::1], "
    "float64, float64, float64, float64, float64, float64[::1])",
    **_OPTS,
)
def refined_tail(mass, d1, score, t0, slope, d_ref, u_lo, u_hi, coef):  # pragma: no cover
    """RefinedMixture.estimate's last step per query: the mode probabilities mass^(1/T)
    normalised (refine._temper; zero mass stays zero), T = exp(t0 + slope * u) with u =
    log(max(d1, 1e-12) / d_ref) clipped to [u_lo, u_hi] (_temperature), and the presence
    sigmoid(coef . [1, score, d1, log(max(d1, 1e-6))]) (_presence). Returns weights (M, K)
    and presence (M,)."""
    M, K = mass.shape
    w = np.empty((M, K))
    pres = np.empty(M)
    for m in range(M):
        u = np.log(max(d1[m], 1e-12) / d_ref)
        u = min(max(u, u_lo), u_hi)
        T = np.exp(t0 + slope * u)
        top = -np.inf
        for k in range(K):
            w[m, k] = np.log(mass[m, k]) / T if mass[m, k] > 0 else -np.inf
            top = max(top, w[m, k])
        s = 0.0
        for k in range(K):
            w[m, k] = np.exp(w[m, k] - top)
            s += w[m, k]
        for k in range(K):
            w[m, k] /= s
        a = coef[0] + score[m] * coef[1] + d1[m] * coef[2]
        a += np.log(max(d1[m], 1e-6)) * coef[3]
        pres[m] = 1.0 / (1.0 + np.exp(-a))
    return w, pres


@njit(**_OPTS)
def _row_quad(a, d, aw):  # pragma: no cover - compiled
    """Per row i of a (R, C): sum_c (a_ic d_c) a_ic, summed over c in order (R,); the
    products a_ic d_c into aw when it has a's shape. Four rows at a time: four independent
    sums in flight (the same sums, bit for bit, as one row after the other)."""
    R, C = a.shape
    keep = aw.shape[0] == R
    out = np.empty(R)
    i = 0
    while i + 4 <= R:
        s0 = s1 = s2 = s3 = 0.0
        for c in range(C):
            dc = d[c]
            a0, a1, a2, a3 = a[i, c] * dc, a[i + 1, c] * dc, a[i + 2, c] * dc, a[i + 3, c] * dc
            if keep:
                aw[i, c], aw[i + 1, c], aw[i + 2, c], aw[i + 3, c] = a0, a1, a2, a3
            s0 += a0 * a[i, c]
            s1 += a1 * a[i + 1, c]
            s2 += a2 * a[i + 2, c]
            s3 += a3 * a[i + 3, c]
        out[i], out[i + 1], out[i + 2], out[i + 3] = s0, s1, s2, s3
        i += 4
    while i < R:
        s = 0.0
        for c in range(C):
            a0 = a[i, c] * d[c]
            if keep:
                aw[i, c] = a0
            s += a0 * a[i, c]
        out[i] = s
        i += 1
    return out


@njit(
    "Tuple((int64, float64))(float64[::1], uint16[:, ::1], float32[::1], int16[:, ::1], "
    "float64[::1], int64, "
    "float64[::1], float32[::1], float32[:, ::1], int8[:, ::1], float32[::1], float32[::1], "
    "float64, float32[:, ::1], float32[::1], int64, float64[:, ::1], int8[::1], float64[::1], "
    "int64, float64[::1], float64[:, ::1], float64[::1], float64[:, ::1], float64[:, ::1])",
    **_OPTS,
)
def refined_one(
    z,
    basis_q,
    bscale,
    coef_q,
    cscale,
    degree,
    x_mean,
    mu,
    axes,
    ext_q,
    scale,
    ext2,
    delta,
    S,
    s2,
    k,
    residuals,
    legs,
    par,
    iters,
    presence_coef,
    noise,
    out_w,
    out_means,
    out_var,
):  # pragma: no cover - compiled
    """RefinedMixture's whole answer for one descriptor z (D,) in one call (a frame's model
    stage, issue 11.1): refined_head_q (checks, kernel row), projected_knn_q on the float32
    square-rooted histogram (the memory's exact k nearest), refined_modes and refined_tail
    on that one row, then DensityBatch.estimates' stable sort by weight (most probable
    first) with the weights renormalised as NumPy sums 1-D arrays shorter than 8 (in
    order). The same kernels on the same values as RefinedMixture._estimate: the same
    results bit for bit, without the five calls' Python glue and their boxed arrays.
    par: correction, mode radius, weight_scale, median_scale, median_step, temperature,
    its slope, distance_ref, u_lo, u_hi. Writes the sorted weights out_w (K,), means
    out_means (K, P) and the variances out_var (K, P) (noise's rows in that order); returns
    (status, presence): status 1 / 2 a NaN-or-inf / negative entry (the caller raises),
    3 the projected search's rounding fallback (the caller runs the general path), 4 more
    than 7 modes (the caller renormalises; out_w as refined_tail gives it, sorted)."""
    status, s, out = refined_head_q(z, basis_q, bscale, coef_q, cscale, degree)
    if status:
        return status, 0.0
    P = x_mean.shape[0]
    D = s.shape[0]
    q = np.empty(D, np.float32)
    for d in range(D):
        q[d] = np.float32(s[d])
    dist, rows = projected_knn_q(q, mu, axes, ext_q, scale, ext2, delta, S, s2, k)
    if rows[0] < 0:
        return 3, 0.0
    r = np.empty((1, P))
    cr = np.empty((1, P))
    for p in range(P):
        r[0, p] = out[p] + x_mean[p]
        cr[0, p] = par[0] * r[0, p]
    K = out_w.shape[0]
    means, mass, _ = refined_modes(
        cr,
        residuals,
        legs,
        rows.reshape((1, k)),
        dist.reshape((1, k)),
        r,
        par[1],
        par[2],
        par[3],
        par[4],
        K,
        iters,
    )
    d1 = np.empty(1)
    d1[0] = dist[0]
    score = np.empty(1)
    score[0] = out[P]
    w, pres = refined_tail(mass, d1, score, par[5], par[6], par[7], par[8], par[9], presence_coef)
    order = np.empty(K, np.int64)
    for i in range(K):  # stable, descending (argsort(-w, kind="stable"))
        o = i
        pos = i
        while pos > 0 and w[0, order[pos - 1]] < w[0, o]:
            order[pos] = order[pos - 1]
            pos -= 1
        order[pos] = o
    tot = 0.0
    for i in range(K):
        out_w[i] = w[0, order[i]]
        tot += out_w[i]
    if K < 8:
        for i in range(K):
            out_w[i] = out_w[i] / tot
    for i in range(K):
        o = order[i]
        for p in range(P):
            out_means[i, p] = means[0, o, p]
            out_var[i, p] = noise[o, p]
    return (4 if K >= 8 else 0), pres[0]


_DESCRIBE = (
    "int64({}[:, ::1], int64, int64, int64, float64[::1], float32[::1], int16[::1], int16[::1], "
    "float32[:, ::1], float32[::1], int64, float32, float64[::1])"
)


@njit([_DESCRIBE.format("float32"), _DESCRIBE.format("float64")], **_OPTS)
def describe_contour(
    contour, n, n_radial, n_angular, radial, slopes, lut, lut_rev, centres_t, c2, k, coef, out
):  # pragma: no cover - compiled
    """ShapeContextDescriptor.transform_contour in one call (a frame's descriptor stage,
    issue 11.1): the finiteness check, sample_contour (on the contour's values as float64,
    exactly), shape_context_counts on the float32 points, soft_vote into out (n_centres,):
    the same kernels on the same values, so the same descriptor bit for bit, without the
    three calls' Python glue. Returns 0, or the error the caller raises: 1 non-finite
    coordinates, 2 zero length, 3 zero spread."""
    m = contour.shape[0]
    c = np.empty((m, 2))
    for i in range(m):
        for a in range(2):
            v = np.float64(contour[i, a])
            if not np.isfinite(v):
                return 1
            c[i, a] = v
    pts = sample_contour(c, n)
    if n and np.isnan(pts[0, 0]):
        return 2
    p = np.empty((n, 2), np.float32)
    for i in range(n):
        p[i, 0] = np.float32(pts[i, 0])
        p[i, 1] = np.float32(pts[i, 1])
    ctx = shape_context_counts(p, n_radial, n_angular, radial, slopes, lut, lut_rev)
    if np.isnan(ctx[0, 0]):
        return 3
    h = soft_vote(ctx, centres_t, c2, k, coef)
    for i in range(h.shape[0]):
        out[i] = h[i]
    return 0


@njit(
    "float64[:, ::1](float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], float64, "
    "float64)",
    **_OPTS,
)
def log_transition(mu, x, dinv, u, logdet, scale):  # pragma: no cover - compiled
    """dynamics.Dynamics.log_transition_from_mean: log N(x_j; mu_i, scale^2 Q) (M, N) with
    Q^-1 = diag(dinv) - u u^T (Woodbury): the same expansion qa + qb - 2 cross (clipped at
    0), its three products by BLAS (np.dot), the element-wise rest in loops (the NumPy
    version's ~14 array operations)."""
    M, P = mu.shape
    N = x.shape[0]
    muw = np.empty((M, P))
    qa = _row_quad(mu, dinv, muw)
    muu = np.dot(mu, u)
    xu = np.dot(x, u)
    cross = np.dot(muw, np.ascontiguousarray(x.T))
    cross_u = np.dot(muu, np.ascontiguousarray(xu.T))
    qb = _row_quad(x, dinv, muw[:0])
    tb = _row_quad(xu, np.ones(u.shape[1]), xu[:0])
    for j in range(N):
        qb[j] -= tb[j]
    ta = _row_quad(muu, np.ones(u.shape[1]), muu[:0])
    for i in range(M):
        qa[i] -= ta[i]
    s2 = scale * scale
    const = logdet + P * np.log(2 * np.pi * s2)
    out = np.empty((M, N))
    for i in range(M):
        for j in range(N):
            m = qa[i] + qb[j] - 2.0 * (cross[i, j] - cross_u[i, j])
            out[i, j] = -0.5 * (max(m, 0.0) / s2 + const)
    return out


@njit(**_OPTS)
def _logaddexp(x, y):  # pragma: no cover - compiled
    """np.logaddexp's formula (npy_logaddexp)."""
    if x == y:
        return x + np.log(2.0)
    t = x - y
    if t > 0:
        return x + np.log1p(np.exp(-t))
    if t <= 0:
        return y + np.log1p(np.exp(t))
    return t


@njit(
    "Tuple((float64[::1], float64[::1]))(float64[::1], float64[::1], float64[::1], float64, "
    "float64, float64, float64)",
    **_OPTS,
)
def front_back(branch, heading, d_obs, theta, kappa, hazard, power):  # pragma: no cover
    """CondensationTracker._front_back's arithmetic per particle: the branch belief l (N,)
    leaks towards 1/2 with the per-frame hazard, the heading evidence kappa cos(h - theta)
    and its twin's -kappa cos(h + theta) (heading (N,); empty: no evidence), the
    observation's front/back term power * d_obs; returns the log weight factor log z (N,)
    and the new belief (N,). np.logaddexp's formula throughout."""
    n = branch.shape[0]
    log_z = np.empty(n)
    belief = np.empty(n)
    a = np.log1p(-hazard)
    b = np.log(hazard)
    has_h = heading.shape[0] == n
    for i in range(n):
        l0 = _logaddexp(a + branch[i], b) - _logaddexp(b + branch[i], a)
        e = 0.0
        e_twin = 0.0
        if has_h:
            e = kappa * np.cos(heading[i] - theta)
            e_twin = -kappa * np.cos(heading[i] + theta)
        there = e_twin + power * d_obs[i]
        log_z[i] = _logaddexp(-_logaddexp(0.0, -l0) + e, -_logaddexp(0.0, l0) + there)
        belief[i] = l0 + e - there
    return log_z, belief


@njit("UniTuple(float64, 2)(float64[:, ::1], float64, float64)", **_OPTS)
def travel_fit(ground, fps, speed0):  # pragma: no cover - compiled
    """tracker._travel_fit: the least-squares ground velocity over the window ground (W, 2)
    (rows with a NaN skipped; fewer than max(5, W // 2) usable rows: (0, 0)) -> (direction
    atan2(v_x, v_z), confidence speed^2 / (speed^2 + speed0^2 + 4 se^2))."""
    W = ground.shape[0]
    n = 0
    st = 0.0
    for t in range(W):
        if np.isfinite(ground[t, 0]) and np.isfinite(ground[t, 1]):
            n += 1
            st += t
    if n < max(5, W // 2):
        return 0.0, 0.0
    tm = st / n
    gm0 = 0.0
    gm1 = 0.0
    for t in range(W):
        if np.isfinite(ground[t, 0]) and np.isfinite(ground[t, 1]):
            gm0 += ground[t, 0]
            gm1 += ground[t, 1]
    gm0 /= n
    gm1 /= n
    sxx = 0.0
    v0 = 0.0
    v1 = 0.0
    for t in range(W):
        if np.isfinite(ground[t, 0]) and np.isfinite(ground[t, 1]):
            tc = t - tm
            sxx += tc * tc
            v0 += tc * (ground[t, 0] - gm0)
            v1 += tc * (ground[t, 1] - gm1)
    v0 /= sxx
    v1 /= sxx
    ss = 0.0
    for t in range(W):
        if np.isfinite(ground[t, 0]) and np.isfinite(ground[t, 1]):
            tc = t - tm
            r0 = ground[t, 0] - gm0 - tc * v0
            r1 = ground[t, 1] - gm1 - tc * v1
            ss += r0 * r0 + r1 * r1
    se2 = ss / max(n - 2, 1) / sxx * fps * fps
    speed2 = (v0 * v0 + v1 * v1) * fps * fps
    return np.arctan2(v0, v1), speed2 / (speed2 + speed0 * speed0 + 4.0 * se2)


@njit(
    "float64[::1](float64[:, ::1], float64[::1], float64[::1], float64[::1], float64, float64)",
    **_OPTS,
)
def fresh_correction(lt, counts, log_j, log_q, eps, f):  # pragma: no cover - compiled
    """CondensationTracker._fresh_correction after the transition terms lt (U, m): log pi
    = log sum_u counts_u exp(lt_u) - log sum counts (the previous particles' mixture; a
    max-shifted log-sum-exp per column), then log of ((1 - eps) pi + eps J) / ((1 - f) pi
    + f q) relative to (1 - eps) / (1 - f), np.logaddexp's formula (log_j = log J(x),
    log_q = log p(x | z), (m,))."""
    U, m = lt.shape
    out = np.empty(m)
    lc = np.empty(U)
    tot = 0.0
    for u in range(U):
        lc[u] = np.log(counts[u])
        tot += counts[u]
    ltot = np.log(tot)
    a, b = np.log1p(-eps), np.log(eps)
    c, d = np.log1p(-f), np.log(f)
    for j in range(m):
        top = -np.inf
        for u in range(U):
            top = max(top, lt[u, j] + lc[u])
        if not np.isfinite(top):
            top = 0.0
        s = 0.0
        for u in range(U):
            s += np.exp(lt[u, j] + lc[u] - top)
        log_pi = np.log(s) + top - ltot
        num = _logaddexp(a + log_pi, b + log_j[j])
        den = _logaddexp(c + log_pi, d + log_q[j])
        out[j] = num - den - (a - c)
    return out


@njit(
    "Tuple((float64[:, ::1], float64[::1], int64[::1]))(float64[:, ::1], float64[::1], "
    "float64[:, ::1], int64)",
    **_OPTS,
)
def particle_modes(x, w, comp, n_modes):  # pragma: no cover - compiled
    """CondensationTracker._modes: particles x (N, P) with weights w (N,) clustered by
    their most responsible component (first argmax of comp (N, K)); the clusters' masses
    (weights summed in particle order), the n_modes heaviest with mass > 0 (stable
    order), their weighted means and renormalised masses. Returns modes (M, P), weights
    (M,), components (M,)."""
    N, P = x.shape
    K = comp.shape[1]
    lab = np.empty(N, np.int64)
    mass = np.zeros(K)
    for i in range(N):
        best = 0
        for k in range(1, K):
            if comp[i, k] > comp[i, best]:
                best = k
        lab[i] = best
        mass[best] += w[i]
    order = np.empty(K, np.int64)
    for k in range(K):  # stable sort by decreasing mass
        pos = k
        while pos > 0 and mass[order[pos - 1]] < mass[k]:
            order[pos] = order[pos - 1]
            pos -= 1
        order[pos] = k
    M = 0
    while M < min(n_modes, K) and mass[order[M]] > 0:
        M += 1
    modes = np.zeros((M, P))
    mw = np.empty(M)
    comps = np.empty(M, np.int64)
    tot = 0.0
    for q in range(M):
        comps[q] = order[q]
        mw[q] = mass[order[q]]
        tot += mw[q]
    for i in range(N):
        for q in range(M):
            if lab[i] == comps[q]:
                wi = w[i]
                for p in range(P):
                    modes[q, p] += wi * x[i, p]
    for q in range(M):
        for p in range(P):
            modes[q, p] /= mw[q]
        mw[q] /= tot
    return modes, mw, comps


# ------------------------------------------------------------- tracker, fused steps
@njit(
    "Tuple((float64[:, ::1], float64[::1]))(float64[:, ::1], float64[:, ::1], float64[:, ::1], "
    "float64[::1])",
    **_OPTS,
)
def mixture_terms(x, means, variances, weights):  # pragma: no cover - compiled
    """diag_gauss_mixture's component terms comp (N, K) and their log-sum-exp per row
    (log p(x_i), (N,)) in one call (tracker.component_log_likelihoods + logsumexp)."""
    comp = diag_gauss_mixture(x, means, variances, weights)
    N = x.shape[0]
    lse = np.empty(N)
    for i in range(N):
        lse[i] = _lse(comp[i])
    return comp, lse


@njit(
    "float64[:, ::1](float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], "
    "float64[:, ::1])",
    **_OPTS,
)
def mixture_draws(weights, means, variances, u, e):  # pragma: no cover - compiled
    """containers.PoseDensity.sample from its random draws: the components as
    Generator.choice(K, p=weights / sum) picks them from u (n,) (the cumulative sum of p
    divided by its last entry, searchsorted side="right"), then means[k] + e * sqrt(V_k)
    with e (n, P) standard normals."""
    K, P = means.shape
    n = u.shape[0]
    tot = 0.0
    for k in range(K):
        tot += weights[k]
    cdf = np.empty(K)
    c = 0.0
    for k in range(K):
        c += weights[k] / tot
        cdf[k] = c
    last = cdf[K - 1]
    for k in range(K):
        cdf[k] = cdf[k] / last
    out = np.empty((n, P))
    for i in range(n):
        kk = 0
        while kk < K and cdf[kk] <= u[i]:
            kk += 1
        for p in range(P):
            out[i, p] = means[kk, p] + e[i, p] * np.sqrt(variances[kk, p])
    return out


@njit(
    "Tuple((float64[:, ::1], float64[:, ::1], float64[::1], float64[::1]))(float64[:, ::1], "
    "float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], int64[::1], float64[::1], "
    "float64[:, ::1], int64[::1], float64[:, ::1])",
    **_OPTS,
)
def optimal_step(prior, q, means, variances, weights, rows, u, e, where, fresh):  # pragma: no cover
    """CondensationTracker._propose's arithmetic with the optimal proposal, from its random
    draws: optimal_draws (prior means prior (U, P); x (N, P), log_pred), rows `where`
    replaced by the fresh draws fresh (m, P), the component terms comp (N, K) and log
    p(x_i) (lpdf, (N,)) of every particle, and the observation term lobs (log_pred; lpdf
    for the fresh rows)."""
    x, lobs = optimal_draws(prior, q, means, variances, weights, rows, u, e)
    P = x.shape[1]
    for j in range(where.shape[0]):
        for p in range(P):
            x[where[j], p] = fresh[j, p]
    comp, lpdf = mixture_terms(x, means, variances, weights)
    for j in range(where.shape[0]):
        lobs[where[j]] = lpdf[where[j]]
    return x, comp, lpdf, lobs


@njit("float64(float64[::1])", **_OPTS)
def mean_log(v):  # pragma: no cover - compiled
    """tracker._mean_log: log mean exp(v) (max-shifted, sequential sum)."""
    return _lse(v) - np.log(v.shape[0])


@njit("float64[::1](float64[::1], float64[::1], float64[::1], float64)", **_OPTS)
def particle_weights(lobs, log_corr, log_front, power):  # pragma: no cover - compiled
    """tracker._normalise(power * lobs + log_corr + log_front): exp(logw - max), summing to 1
    (the update's weights; log_front empty: none)."""
    n = lobs.shape[0]
    has_f = log_front.shape[0] == n
    w = np.empty(n)
    for i in range(n):
        w[i] = power * lobs[i] + log_corr[i]
        if has_f:
            w[i] = w[i] + log_front[i]
    m = w[0]
    for i in range(1, n):
        m = max(m, w[i])
    s = 0.0
    for i in range(n):
        w[i] = np.exp(w[i] - m)
        s += w[i]
    for i in range(n):
        w[i] /= s
    return w


@njit("int64[::1](float64[::1], float64, int64)", **_OPTS)
def systematic(w, u0, n):  # pragma: no cover - compiled
    """resampling.systematic_resample for weights w (N,) (finite, >= 0, positive sum: the
    offset u0: positions (u0 + i) / n against the normalised cumulative sum (its last bin
    closed at 1), the first bin above each (side="right"). Weights with a negative or
    non-finite entry or no positive sum give an empty array (the caller raises)."""
    N = w.shape[0]
    tot = 0.0
    for i in range(N):
        if not (w[i] >= 0 and np.isfinite(w[i])):
            return np.empty(0, np.int64)
        tot += w[i]
    if not (tot > 0 and np.isfinite(tot)):
        return np.empty(0, np.int64)
    cdf = np.empty(N)
    c = 0.0
    for i in range(N):
        c += w[i] / tot
        cdf[i] = c
    cdf[N - 1] = 1.0
    out = np.empty(n, np.int64)
    j = 0
    for i in range(n):
        pos = (u0 + i) / n
        while j < N and cdf[j] <= pos:
            j += 1
        out[i] = min(j, N - 1)
    return out


@njit("Tuple((float64[:, :, ::1], int64[::1]))(float64[:, :, ::1], int64[::1])", **_OPTS)
def distinct_rows(states, idx):  # pragma: no cover - compiled
    """CondensationTracker._set_particles for sorted indices idx (N,): the distinct rows
    states[unique idx] (U, order, P) and each index's position among them (N,)."""
    N = idx.shape[0]
    parents = np.empty(N, np.int64)
    U = 0
    for i in range(N):
        if i == 0 or idx[i] != idx[i - 1]:
            U += 1
        parents[i] = U - 1
    O, P = states.shape[1], states.shape[2]
    out = np.empty((U, O, P))
    u = -1
    for i in range(N):
        if i == 0 or idx[i] != idx[i - 1]:
            u += 1
            for o in range(O):
                for p in range(P):
                    out[u, o, p] = states[idx[i], o, p]
    return out, parents


@njit("float64[:, :, ::1](float64[:, :, ::1], float64, float64[::1])", **_OPTS)
def turn_to_heading(states, theta, f):  # pragma: no cover - compiled
    """tracker.turn_heading(states, theta - PoseSpace.heading(states[:, 0])): states (J,
    order, P) with the root turned about the camera's y axis to face theta (every time
    slice by the same angle; f the forward axis (3,))."""
    J, O, P = states.shape
    out = states.copy()
    R = np.empty((3, 3))
    x0 = np.empty((1, P))
    for j in range(J):
        for p in range(P):
            x0[0, p] = states[j, 0, p]
        _rotation_6d(x0, 0, 0, R)
        a = R[0, 0] * f[0] + R[0, 1] * f[1] + R[0, 2] * f[2]
        b = R[2, 0] * f[0] + R[2, 1] * f[1] + R[2, 2] * f[2]
        d = theta - np.arctan2(a, b)
        c, s = np.cos(d), np.sin(d)
        for o in range(O):
            for k in (0, 3):
                va, vb = states[j, o, k], states[j, o, k + 2]
                out[j, o, k] = c * va + s * vb
                out[j, o, k + 2] = c * vb - s * va
    return out


@njit(
    "Tuple((float64[:, :, ::1], float64[::1]))(float32[:, :, ::1], float32[::1], float32[::1], "
    "float32[::1], int64[::1], float64[::1], float64, float64, float64)",
    **_OPTS,
)
def smoother_candidates(states, em0, em1, h, src, sign, theta, kappa, power):  # pragma: no cover
    """CondensationTracker._candidates with twins: the stored particles (M, order, P)
    float32 as float64, then their twins (twin_gather's src, sign), and their emissions
    power * em0 + kappa cos(h - theta), power * em1 - kappa cos(h + theta) (em0, em1 the
    stored emissions and twin emissions, heading h (M,)). Returns candidates (2M, order,
    P), emissions (2M,)."""
    M, O, P = states.shape
    cand = np.empty((2 * M, O, P))
    flat = np.empty((M * O, P))
    for m in range(M):
        for o in range(O):
            for p in range(P):
                v = np.float64(states[m, o, p])
                cand[m, o, p] = v
                flat[m * O + o, p] = v
    tw = twin_gather(flat, src, sign)
    for m in range(M):
        for o in range(O):
            for p in range(P):
                cand[M + m, o, p] = tw[m * O + o, p]
    em = np.empty(2 * M)
    for m in range(M):
        hm = np.float64(h[m])
        em[m] = power * np.float64(em0[m]) + kappa * np.cos(hm - theta)
        em[M + m] = power * np.float64(em1[m]) + -kappa * np.cos(hm + theta)
    return cand, em


@njit(
    "Tuple((int64[::1], float64[::1]))(float64[:, ::1], float64[:, ::1], float64[::1], "
    "float64[:, ::1], float64, float64, float64[::1], float64[::1], boolean)",
    **_OPTS,
)
def max_product(mu, x, dinv, u, logdet, scale, delta, em, mirrored):  # pragma: no cover
    """One step of the smoother's max-product pass (CondensationTracker._forward_step): the
    transition log N(x_j; mu_i, scale^2 Q) (log_transition; mirrored: mu holds the first
    half of the previous candidates only and the matrix is [[T, T x], [T x, T]] with T x
    the cross half), score_ij = delta_i + T_ij, the first argmax over i per candidate j
    (np.argmax: a NaN wins) and the new scores score[arg_j, j] + em_j."""
    lt = log_transition(mu, x, dinv, u, logdet, scale)
    C = x.shape[0]
    Cp = delta.shape[0]
    m = C // 2
    arg = np.empty(C, np.int64)
    out = np.empty(C)
    # the scores row by row (i outer: contiguous rows of lt, the C candidates in vector
    # lanes), the first maximum per column by a strict >; a NaN anywhere sends its column
    # to the loop below (np.argmax: the first NaN wins)
    best = np.zeros(C)
    nan = False
    for i in range(Cp):
        di = delta[i]
        if mirrored and i >= m:
            r = lt[i - m]
            for j in range(C):
                v = di + (r[j + m] if j < m else r[j - m])
                nan |= np.isnan(v)
                if i == 0 or v > best[j]:
                    best[j] = v
                    arg[j] = i
        else:
            r = lt[i]
            for j in range(C):
                v = di + r[j]
                nan |= np.isnan(v)
                if i == 0 or v > best[j]:
                    best[j] = v
                    arg[j] = i
    if not nan:
        for j in range(C):
            out[j] = best[j] + em[j]
        return arg, out
    for j in range(C):
        best = -1
        bv = 0.0
        for i in range(Cp):
            if mirrored and i >= m:
                jj = j + m if j < m else j - m
                v = delta[i] + lt[i - m, jj]
            else:
                v = delta[i] + lt[i, j]
            if np.isnan(v):
                best = i
                bv = v
                break
            if best < 0 or v > bv:
                best = i
                bv = v
        arg[j] = best
        out[j] = bv + em[j]
    return arg, out


@njit(
    "Tuple((float64[::1], float64[::1], float64[::1]))(float64[:, :, ::1], float64[:, ::1], "
    "float64[::1], float64[::1], float64[::1], float64, float64, float64, float64, float64, "
    "boolean, float64[::1], int64[::1], float64[::1])",
    **_OPTS,
)
def front_back_swap(
    states, comp, lpdf, branch, d_obs, theta, kappa, hazard, power, margin, with_h, f, src, sign
):  # pragma: no cover - compiled
    """CondensationTracker._front_back in one loop: each particle's heading (with_h; the
    `heading` kernel's arithmetic on states[:, 0], forward axis f), the `front_back`
    belief update and evidence, and the particles whose new belief is below -margin
    swapped to their twins in place (every time slice: twin_gather's src, sign; their
    component terms comp (N, 2K) rolled by K, lpdf += d_obs, belief negated, heading pi -
    h). Returns log z (N,), the beliefs (N,), the headings (N,; empty without with_h)."""
    N, O, P = states.shape
    K2 = comp.shape[1]
    k = K2 // 2
    h = np.empty(N if with_h else 0)
    R = np.empty((3, 3))
    for i in range(N):
        if with_h:
            _rotation_6d(states[i], 0, 0, R)  # the root of time slice 0
            a = R[0, 0] * f[0] + R[0, 1] * f[1] + R[0, 2] * f[2]
            b = R[2, 0] * f[0] + R[2, 1] * f[1] + R[2, 2] * f[2]
            h[i] = np.arctan2(a, b)
    log_z, belief = front_back(branch, h, d_obs, theta, kappa, hazard, power)
    tmp = np.empty(K2)
    for i in range(N):
        if belief[i] < -margin:
            tw = twin_gather(states[i], src, sign)
            for o in range(O):
                for p in range(P):
                    states[i, o, p] = tw[o, p]
            for c in range(K2):
                tmp[c] = comp[i, c]
            for c in range(K2):
                comp[i, c] = tmp[(c + k) % K2]
            lpdf[i] += d_obs[i]
            belief[i] = -belief[i]
            if with_h:
                h[i] = np.pi - h[i]
    return log_z, belief, h


@njit(
    "Tuple((float32[:, :, ::1], float32[::1], int16[::1]))(float64[:, :, ::1], float64[::1], "
    "float64[:, ::1], int64[::1])",
    **_OPTS,
)
def record_subset(states, lpdf, comp, sub):  # pragma: no cover - compiled
    """CondensationTracker._record's subset: states[sub] and lpdf[sub] as float32 and each
    kept particle's most responsible component (the first argmax of comp[sub]) as int16."""
    M = sub.shape[0]
    O, P = states.shape[1], states.shape[2]
    K = comp.shape[1]
    st = np.empty((M, O, P), np.float32)
    em = np.empty(M, np.float32)
    lab = np.empty(M, np.int16)
    for m in range(M):
        i = sub[m]
        for o in range(O):
            for p in range(P):
                st[m, o, p] = np.float32(states[i, o, p])
        em[m] = np.float32(lpdf[i])
        best = 0
        for c in range(1, K):
            if comp[i, c] > comp[i, best]:
                best = c
        lab[m] = np.int16(best)
    return st, em, lab


@njit(
    "Tuple((float64[::1], float64[:, ::1], float64[:, ::1]))(float64[::1], float64[:, ::1], "
    "float64[:, ::1], float64, int64[::1], float64[::1], int64[::1], boolean[::1])",
    **_OPTS,
)
def twin_mixture(weights, means, variances, b, src, sign, vsrc, from_mean):  # pragma: no cover
    """CondensationTracker._observation: the mixture (K components) and its depth-mirror
    twins -> 2K components: weights (1 - b) w, b w; means and twin_gather(means) (src,
    sign); variances and PoseSpace.twin_variances (the gather vsrc, or for the entries
    from_mean the mean of the source joint's 6 variances)."""
    K, P = means.shape
    w = np.empty(2 * K)
    mu = np.empty((2 * K, P))
    v = np.empty((2 * K, P))
    tw = twin_gather(means, src, sign)
    for k in range(K):
        w[k] = (1 - b) * weights[k]
        w[K + k] = b * weights[k]
        for p in range(P):
            mu[k, p] = means[k, p]
            mu[K + k, p] = tw[k, p]
            v[k, p] = variances[k, p]
        for p in range(P):
            if from_mean[p]:
                j = vsrc[p] // 6
                s = 0.0
                for c in range(6):
                    s += variances[k, 6 * j + c]
                v[K + k, p] = s / 6
            else:
                v[K + k, p] = variances[k, vsrc[p]]
    return w, mu, v


@njit(
    "float64[::1](float32[:, :, ::1], int16[::1], int64, boolean, int64[::1], float64[::1])",
    **_OPTS,
)
def smoothed_pose(states, labels, j, mode, src, sign):  # pragma: no cover - compiled
    """CondensationTracker._smoothed_pose for axis-aligned rigs: candidate j of a frame's
    stored particles states (M, order, P) float32 (j >= M: the twin of particle j - M):
    the particle itself, or (mode) the mean of the stored particles with its label
    (float64, summed in particle order like NumPy's mean over axis 0), twinned for
    j >= M (twin_gather's src, sign)."""
    M, P = states.shape[0], states.shape[2]
    i = j % M
    x = np.zeros((1, P))
    if mode:
        c = 0
        for r in range(M):
            if labels[r] == labels[i]:
                c += 1
                for p in range(P):
                    x[0, p] += np.float64(states[r, 0, p])
        for p in range(P):
            x[0, p] = x[0, p] / c
    else:
        for p in range(P):
            x[0, p] = np.float64(states[i, 0, p])
    if j >= M:
        return twin_gather(x, src, sign)[0]
    return x[0]


@njit(
    "float64[::1](float64[:, ::1], float64[:, ::1], float64[::1], float64[:, ::1], float64, "
    "float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], float64[::1], float64, "
    "float64)",
    **_OPTS,
)
def fresh_correction_all(
    mu, x, dinv, u, logdet, counts, pm, pv, one, log_q, eps, f
):  # pragma: no cover
    """CondensationTracker._fresh_correction in one call: the transition terms
    log_transition(mu, x) (U, m), the pose prior log J(x) (diag_gauss_mixture with the
    prior pm, pv (1, P) and weight one (1,)), then fresh_correction."""
    lt = log_transition(mu, x, dinv, u, logdet, 1.0)
    log_j = diag_gauss_mixture(x, pm, pv, one)[:, 0].copy()
    return fresh_correction(lt, counts, log_j, log_q, eps, f)


@njit("float64[:, :, ::1](float64[:, :, ::1], float64, float64[::1], float64[::1])", **_OPTS)
def turn_upright(states, theta, f, up):  # pragma: no cover - compiled
    """tracker.turn_upright: states (J, order, P) with the root turned about the pelvis's
    own up axis (up, pelvis frame; f the forward axis) of the first time slice so that
    PoseSpace.heading becomes theta (every time slice by the same rotation)."""
    J, O, P = states.shape
    out = states.copy()
    R = np.empty((3, 3))
    K = np.empty((3, 3))
    x0 = np.empty((1, P))
    v, u, vp, w = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    n0, n2 = np.cos(theta), -np.sin(theta)
    m0, m2 = np.sin(theta), np.cos(theta)
    for j in range(J):
        for p in range(P):
            x0[0, p] = states[j, 0, p]
        _rotation_6d(x0, 0, 0, R)
        for i in range(3):
            v[i] = R[i, 0] * f[0] + R[i, 1] * f[1] + R[i, 2] * f[2]
            u[i] = R[i, 0] * up[0] + R[i, 1] * up[1] + R[i, 2] * up[2]
        vu = v[0] * u[0] + v[1] * u[1] + v[2] * u[2]
        for i in range(3):
            vp[i] = v[i] - vu * u[i]
        w[0] = u[1] * vp[2] - u[2] * vp[1]
        w[1] = u[2] * vp[0] - u[0] * vp[2]
        w[2] = u[0] * vp[1] - u[1] * vp[0]
        a = vu * u[0] * n0 + vu * u[2] * n2
        b = vp[0] * n0 + vp[2] * n2
        c = w[0] * n0 + w[2] * n2
        phi = np.arctan2(c, b)
        ratio = -a / max(np.sqrt(b * b + c * c), 1e-12)
        alpha = np.arccos(min(1.0, max(-1.0, ratio)))
        pm = vu * u[0] * m0 + vu * u[2] * m2
        bm = vp[0] * m0 + vp[2] * m2
        cm = w[0] * m0 + w[2] * m2
        d = phi + alpha
        d2 = phi - alpha
        if pm + np.cos(d2) * bm + np.sin(d2) * cm > pm + np.cos(d) * bm + np.sin(d) * cm:
            d = d2
        s, c1 = np.sin(d), 1.0 - np.cos(d)
        K[0, 0], K[0, 1], K[0, 2] = 0.0, -u[2], u[1]
        K[1, 0], K[1, 1], K[1, 2] = u[2], 0.0, -u[0]
        K[2, 0], K[2, 1], K[2, 2] = -u[1], u[0], 0.0
        for o in range(O):
            for k in (0, 3):
                for i in range(3):
                    acc = states[j, o, k + i]
                    for q in range(3):
                        kk = K[i, 0] * K[0, q] + K[i, 1] * K[1, q] + K[i, 2] * K[2, q]
                        acc += (s * K[i, q] + c1 * kk) * states[j, o, k + q]
                    out[j, o, k + i] = acc
    return out


# ---------------------------------------------------------------------- random draws
_M32 = np.uint64(0xFFFFFFFF)
#: PCG64's 128-bit LCG multiplier (PCG_DEFAULT_MULTIPLIER_128)
_PCG_MUL = 0x2360ED051FC65DA44385DF649FCCF645


@intrinsic
def _lcg128(typingctx, hi, lo, inc_hi, inc_lo):  # pragma: no cover - compiled
    """PCG64's state step, state * multiplier + inc mod 2^128, on the 128-bit words
    (high, low) in LLVM's i128 (one 64 x 64 -> 128 multiply, as NumPy's C code does it;
    numba has no 128-bit integer type). Returns the new (high, low)."""
    u64 = types.uint64
    sig = types.UniTuple(u64, 2)(u64, u64, u64, u64)

    def codegen(context, builder, signature, args):
        i128, i64 = ir.IntType(128), ir.IntType(64)
        shift = ir.Constant(i128, 64)

        def wide(h, low):
            return builder.or_(builder.shl(builder.zext(h, i128), shift), builder.zext(low, i128))

        s = builder.mul(wide(args[0], args[1]), ir.Constant(i128, _PCG_MUL))
        s = builder.add(s, wide(args[2], args[3]))
        hi_word = builder.trunc(builder.lshr(s, shift), i64)
        return context.make_tuple(builder, signature.return_type, [hi_word, builder.trunc(s, i64)])

    return sig, codegen


@njit(**_OPTS)
def _pcg64_next(hi, lo, inc_hi, inc_lo):  # pragma: no cover - compiled
    """PCG64's next 64-bit output (NumPy's pcg64_next64, XSL-RR) after the state
    (hi, lo) with increment (inc_hi, inc_lo): (output, new hi, new lo)."""
    hi, lo = _lcg128(hi, lo, inc_hi, inc_lo)
    v = hi ^ lo
    rot = hi >> np.uint64(58)
    return (v >> rot) | (v << ((np.uint64(64) - rot) & np.uint64(63))), hi, lo


@njit(**_OPTS)
def _to_double(r):  # pragma: no cover - compiled
    """NumPy's next_double of the output r: its top 53 bits over 2^53, in [0, 1)."""
    return np.float64(np.int64(r >> np.uint64(11))) * (1.0 / 9007199254740992.0)


@njit(**_OPTS)
def _normals_into(hi, lo, ih, il, out, ki, wi, fi):  # pragma: no cover - compiled
    """NumPy's random_standard_normal (the 256-layer ziggurat, tables ki, wi, fi) into
    out (n,) from the PCG64 state (hi, lo) with increment (ih, il); the new (hi, lo)."""
    i = 0
    n = out.shape[0]
    while i < n:
        r, hi, lo = _pcg64_next(hi, lo, ih, il)
        idx = np.int64(r & np.uint64(0xFF))
        rabs = np.int64((r >> np.uint64(9)) & np.uint64(0x000FFFFFFFFFFFFF))
        # x * -1.0 is -x exactly (signed zeros included): no branch on a random bit
        sign = 1.0 - 2.0 * np.float64(np.int64((r >> np.uint64(8)) & np.uint64(1)))
        x = np.float64(rabs) * wi[idx] * sign
        if rabs < np.int64(ki[idx]):  # 99.3% of the draws
            out[i] = x
            i += 1
        elif idx == 0:  # the tail beyond r (Marsaglia's method, 1 - U against log(0))
            while True:
                r, hi, lo = _pcg64_next(hi, lo, ih, il)
                xx = -0.27366123732975828 * np.log1p(-_to_double(r))
                r, hi, lo = _pcg64_next(hi, lo, ih, il)
                yy = -np.log1p(-_to_double(r))
                if yy + yy > xx * xx:
                    t = 3.6541528853610088 + xx
                    out[i] = -t if (rabs >> 8) & 1 else t
                    i += 1
                    break
        else:
            r, hi, lo = _pcg64_next(hi, lo, ih, il)
            if (fi[idx - 1] - fi[idx]) * _to_double(r) + fi[idx] < np.exp(-0.5 * x * x):
                out[i] = x
                i += 1
    return hi, lo


@njit(**_OPTS)
def _uniforms(hi, lo, ih, il, n):  # pragma: no cover - compiled
    """n doubles as Generator.random(n) draws them; (u, new hi, new lo)."""
    u = np.empty(n)
    for i in range(n):
        r, hi, lo = _pcg64_next(hi, lo, ih, il)
        u[i] = _to_double(r)
    return u, hi, lo


@njit(**_OPTS)
def _next_uint32(hi, lo, ih, il, has, buf):  # pragma: no cover - compiled
    """PCG64's next_uint32: the high half of the last 64-bit output when one is kept in
    (has, buf), else the low half of a new one (its high half kept); (v, hi, lo, has, buf)."""
    if has:
        return buf, hi, lo, np.uint64(0), buf
    r, hi, lo = _pcg64_next(hi, lo, ih, il)
    return r & _M32, hi, lo, np.uint64(1), r >> np.uint64(32)


@njit(**_OPTS)
def _bounded(hi, lo, ih, il, has, buf, rng):  # pragma: no cover - compiled
    """NumPy's random_bounded_uint64(0, rng) for 0 < rng < 2^32 - 1 (Lemire's method on
    PCG64's next_uint32: the low half of a 64-bit output, its high half kept for the next
    call in (has, buf)); (value, hi, lo, has, buf)."""
    if rng == 0:
        return np.uint64(0), hi, lo, has, buf
    rng_excl = rng + np.uint64(1)
    v, hi, lo, has, buf = _next_uint32(hi, lo, ih, il, has, buf)
    m = v * rng_excl
    leftover = m & _M32
    if leftover < rng_excl:
        threshold = (_M32 - rng) % rng_excl
        while leftover < threshold:
            v, hi, lo, has, buf = _next_uint32(hi, lo, ih, il, has, buf)
            m = v * rng_excl
            leftover = m & _M32
    return m >> np.uint64(32), hi, lo, has, buf


@njit(**_OPTS)
def _draws(
    hi, lo, ih, il, has, buf, n_u, out, pop, n_choice, n_u2, out2, ki, wi, fi
):  # pragma: no cover
    """pcg64_draws on the state words; (u, where, u2, hi, lo, has, buf)."""
    u, hi, lo = _uniforms(hi, lo, ih, il, n_u)
    hi, lo = _normals_into(hi, lo, ih, il, out, ki, wi, fi)
    where = np.empty(n_choice, dtype=np.int64)
    if n_choice > 0:
        # Floyd: for j = pop - n .. pop - 1, a uniform value in [0, j], or j if taken
        for j in range(pop - n_choice, pop):
            val, hi, lo, has, buf = _bounded(hi, lo, ih, il, has, buf, np.uint64(j))
            v = np.int64(val)
            for q in range(j - pop + n_choice):
                if where[q] == v:
                    v = j
                    break
            where[j - pop + n_choice] = v
        # the shuffle (_shuffle_int(size, 1)): i = n - 1 .. 1 swapped with a draw in [0, i]
        for i in range(n_choice - 1, 0, -1):
            val, hi, lo, has, buf = _bounded(hi, lo, ih, il, has, buf, np.uint64(i))
            k = np.int64(val)
            t = where[k]
            where[k] = where[i]
            where[i] = t
    u2, hi, lo = _uniforms(hi, lo, ih, il, n_u2)
    hi, lo = _normals_into(hi, lo, ih, il, out2, ki, wi, fi)
    return u, where, u2, hi, lo, has, buf


_DRAWS = (
    "Tuple((float64[::1], int64[::1], float64[::1]))({}, int64, float64[::1], int64, int64, "
    "int64, float64[::1], uint64[::1], float64[::1], float64[::1])"
)


@njit(_DRAWS.format("uint64[::1]"), **_OPTS)
def pcg64_draws(st, n_u, out, pop, n_choice, n_u2, out2, ki, wi, fi):  # pragma: no cover
    """On a PCG64 stream, NumPy's Generator calls in this order: u = random(n_u), then
    standard_normal(out=out), then where = choice(pop, n_choice, replace=False) (only
    when n_choice > 0: Floyd's algorithm, then the shuffle), then u2 = random(n_u2), then
    standard_normal(out=out2); returns (u, where, u2). st (6,) uint64: the state (high,
    low words), the increment (high, low), has_uint32 and uinteger (the 32-bit half a
    bounded draw left), advanced in place. NumPy's own algorithms (next_double; the
    ziggurat, random_standard_normal, with its tables ki, wi, fi: mocapcam.ziggurat;
    bounded integers by Lemire's method), so the same values bit for bit, at ~1/3 of
    NumPy's cost here (the generator inlined, its state in registers, the normal's sign
    applied without a branch, no Python between the calls)."""
    u, where, u2, hi, lo, has, buf = _draws(
        st[0], st[1], st[2], st[3], st[4], st[5], n_u, out, pop, n_choice, n_u2, out2, ki, wi, fi
    )
    st[0], st[1], st[4], st[5] = hi, lo, has, buf
    return u, where, u2


@intrinsic
def _u64_pointer(typingctx, addr):  # pragma: no cover - compiled
    """The address addr (int64) as a uint64 pointer (for carray)."""
    sig = types.CPointer(types.uint64)(types.int64)

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], ir.PointerType(ir.IntType(64)))

    return sig, codegen


@njit(_DRAWS.format("int64"), **_OPTS)
def pcg64_draws_at(addr, n_u, out, pop, n_choice, n_u2, out2, ki, wi, fi):  # pragma: no cover
    """pcg64_draws on the PCG64 bit generator's own state struct at addr
    (PCG64.ctypes.state_address: NumPy's pcg64_state, a pointer to the 128-bit state and
    increment, little-endian words, then has_uint32 and uinteger as two 32-bit fields),
    read and written in place: no Python state dictionary built and parsed per call
    (~10 us here). tracker.pcg64_draws_match checks the layout against PCG64.state."""
    hdr = carray(_u64_pointer(addr), 2)
    st = carray(_u64_pointer(np.int64(hdr[0])), 4)
    u, where, u2, hi, lo, has, buf = _draws(
        st[1], st[0], st[3], st[2], hdr[1] & _M32, hdr[1] >> np.uint64(32),
        n_u, out, pop, n_choice, n_u2, out2, ki, wi, fi,
    )  # fmt: skip
    st[0], st[1] = lo, hi
    hdr[1] = has | (buf << np.uint64(32))
    return u, where, u2


@njit(
    "void(float64[:, ::1], float64[::1], float32[:, ::1], float64[::1], float64[:, ::1])",
    cache=True,
    fastmath={"reassoc", "contract"},
    nogil=True,
    boundscheck=False,
)
def ar_mean_f32(x, m, a, c, out):  # pragma: no cover - compiled
    """The dynamics' mean out = (x - m) a^T + c with the products in float32
    (Dynamics.mean_f32): x (N, K) float64, the states' time slices laid end to end (K =
    order P); m (K,) float64 the centre (x - m in float64, then rounded: the float32
    error scales with |x - m|, not |x|); a (P, K) float32, the coefficients side by
    side; c (P,) float64 (the offset plus the centre's product); out (N, P) float64. Each
    output is a dot product of a's row with x's row, in float32 and reassociated (the
    sums in vector lanes: fastmath reassoc/contract, this kernel only), four rows of x
    per pass over a's row. The tracker's products are small (~100 x 96 x 96, 32 x 96 x
    96, 8 x 96 x 96), where OpenBLAS's dgemm costs ~10 us a call beyond its ~25
    GFlop/s; this takes ~2/3 of its time for 100 rows, ~1/3 for 8. The float32 sums'
    error is ~1e-7 of |a| |x - m|."""
    n, k = x.shape
    p = a.shape[0]
    xs = np.empty((n, k), np.float32)
    for i in range(n):
        for j in range(k):
            xs[i, j] = np.float32(x[i, j] - m[j])
    i = 0
    while i + 4 <= n:
        x0, x1, x2, x3 = xs[i], xs[i + 1], xs[i + 2], xs[i + 3]
        for j in range(p):
            r = a[j]
            s0 = s1 = s2 = s3 = np.float32(0.0)
            for q in range(k):
                rq = r[q]
                s0 += rq * x0[q]
                s1 += rq * x1[q]
                s2 += rq * x2[q]
                s3 += rq * x3[q]
            out[i, j] = c[j] + s0
            out[i + 1, j] = c[j] + s1
            out[i + 2, j] = c[j] + s2
            out[i + 3, j] = c[j] + s3
        i += 4
    while i < n:
        x0 = xs[i]
        for j in range(p):
            r = a[j]
            s0 = np.float32(0.0)
            for q in range(k):
                s0 += r[q] * x0[q]
            out[i, j] = c[j] + s0
        i += 1
