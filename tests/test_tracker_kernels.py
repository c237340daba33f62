"""The tracker kernels' rewritten loops (issue 11.1) against their plain formulations, bit
for bit, on the edge cases the shared clip does not reach (NaN scores, ties, odd sizes)."""

from __future__ import annotations

import numpy as np
import pytest

from mocapcam import kernels
from mocapcam.containers import PoseDensity
from mocapcam.dynamics import Dynamics
from mocapcam.errors import ShapeError
from mocapcam.numerics import diag_gauss_logpdf
from mocapcam.tracker import (
    _TABLES,
    _numpy_draws,
    _pcg64_struct_matches,
    log_expected_density,
    log_expected_density_numpy,
    pcg64_draws_match,
    proposal_draws,
    uniform_normal_draws,
)


def _argmax_step(lt, delta, em, mirrored):
    """max_product's arg-max after the transition terms lt, as np.argmax sees it."""
    m = lt.shape[1] // 2
    full = np.vstack([lt, np.hstack([lt[:, m:], lt[:, :m]])]) if mirrored else lt
    score = delta[:, None] + full
    arg = np.argmax(score, axis=0)
    return arg, score[arg, np.arange(score.shape[1])] + em


@pytest.mark.parametrize("mirrored", [False, True])
@pytest.mark.parametrize("case", ["plain", "ties", "nan", "first-nan", "-inf"])
def test_max_product_argmax_equals_numpy(mirrored, case):
    rng = np.random.default_rng(3)
    p, c = 7, 10
    mu = rng.normal(size=(c // 2 if mirrored else c, p))
    x = rng.normal(size=(c, p))
    dinv = rng.uniform(0.5, 2.0, p)
    u = rng.normal(size=(p, 2)) * 0.1
    delta, em = rng.normal(size=c), rng.normal(size=c)
    if case == "ties":
        delta[:] = 1.0
        x[:] = x[0]  # every score of a column equal: the first row wins
    elif case == "nan":
        delta[4] = np.nan
    elif case == "first-nan":
        delta[0] = np.nan
    elif case == "-inf":
        delta[:] = -np.inf
    lt = kernels.log_transition(mu, x, dinv, u, 0.3, 2.0)
    arg, out = kernels.max_product(mu, x, dinv, u, 0.3, 2.0, delta, em, mirrored)
    ref_arg, ref_out = _argmax_step(lt, delta, em, mirrored)
    assert np.array_equal(arg, ref_arg)
    assert np.array_equal(out, ref_out, equal_nan=True)


@pytest.mark.parametrize("rows", [1, 3, 4, 7, 11])
def test_row_quad_equals_sequential_sums(rows):
    """log_transition's row sums, four rows at a time with a remainder: each row's sum is
    the one summed alone, in order (Python floats: the same IEEE operations)."""
    rng = np.random.default_rng(rows)
    a, d = rng.normal(size=(rows, 9)), rng.uniform(0.5, 2.0, 9)
    aw = np.empty_like(a)
    got = kernels._row_quad(a, d, aw)
    for i in range(rows):
        s = 0.0
        for c in range(9):
            s += float(a[i, c] * d[c]) * float(a[i, c])
        assert got[i] == s
    assert np.array_equal(aw, a * d)
    assert np.array_equal(kernels._row_quad(a, d, aw[:0]), got)  # without the products


@pytest.mark.parametrize("n", [1, 3, 8, 37])
def test_diag_gauss_mixture_equals_numpy(n):
    rng = np.random.default_rng(n)
    k, p = 5, 13
    x = rng.normal(size=(n, p))
    means = rng.normal(size=(k, p))
    var = rng.uniform(0.1, 2.0, (k, p))
    w = rng.dirichlet(np.ones(k))
    w[2] = 0.0  # a zero weight: log(1e-300)
    got = kernels.diag_gauss_mixture(x, means, var, w)
    assert np.allclose(got, diag_gauss_logpdf(x, means, var, np.maximum(w, 1e-300)), atol=1e-9)
    # each row on its own: the sums do not depend on the other particles
    for i in range(n):
        assert np.array_equal(
            kernels.diag_gauss_mixture(x[i : i + 1].copy(), means, var, w), got[i : i + 1]
        )


def test_log_expected_density_symmetric_pairs_equal_numpy():
    rng = np.random.default_rng(5)
    dens = PoseDensity(
        rng.dirichlet(np.ones(4)), rng.normal(size=(4, 10)), rng.uniform(0.1, 1.0, (4, 10))
    )
    assert np.isclose(log_expected_density(dens), log_expected_density_numpy(dens), atol=1e-10)


@pytest.mark.parametrize("n", [1, 3, 21])
def test_window_equals_a_maxlen_deque(n):
    """The ground positions' window (_Window) holds what deque(maxlen=n) holds, in order,
    through appends past its buffer and clears."""
    from collections import deque

    from mocapcam.tracker import _Window

    rng = np.random.default_rng(n)
    w, d = _Window(n), deque(maxlen=n)
    for _ in range(300):
        if rng.random() < 0.03:
            w.clear()
            d.clear()
        g = rng.normal(size=2)
        w.append(g)
        d.append(g)
        assert len(w) == len(d)
        assert np.array_equal(w.rows(), np.array(d).reshape(-1, 2))


def test_pcg64_draws_equal_numpy_bit_for_bit():
    """proposal_draws (kernels.pcg64_draws) against Generator.random, standard_normal and
    choice(replace=False): the proposal's per-frame sequence, with and without a buffered
    32-bit half in PCG64's state (choice leaves one; it must survive the doubles), choices
    of other sizes, and a long run through the ziggurat's wedges and tail; the values and
    the states after equal."""
    assert pcg64_draws_match()
    ref, mine = np.random.default_rng(11), np.random.default_rng(11)
    out_ref, out = np.empty((200, 96)), np.empty((200, 96))
    f_ref, f = np.empty((10, 96)), np.empty((10, 96))
    for t in range(60):
        pop, k = [(200, 10), (200, 0), (7, 7), (1000, 3), (200, 1)][t % 5]
        want = _numpy_draws(ref, 200, out_ref, pop, k, 10, f_ref)
        got = proposal_draws(mine, 200, out, pop, k, 10, f)
        assert all(np.array_equal(a, b) for a, b in zip(want, got, strict=True))
        assert np.array_equal(out, out_ref) and np.array_equal(f, f_ref)
        assert ref.bit_generator.state == mine.bit_generator.state
        if t % 3 == 0:  # NumPy's own draws between (integers: 64-bit draws, its own buffer)
            assert ref.integers(100, size=3).tolist() == mine.integers(100, size=3).tolist()
        assert np.array_equal(ref.random(10), uniform_normal_draws(mine, 10, np.empty((0, 96))))
    big_ref = ref.standard_normal(1_000_000)
    big = np.empty(1_000_000)
    uniform_normal_draws(mine, 0, big)
    assert np.array_equal(big, big_ref)
    assert ref.bit_generator.state == mine.bit_generator.state


def test_pcg64_draws_at_the_state_struct_equal_the_state_dict_path():
    """kernels.pcg64_draws_at (PCG64's state struct in place) and kernels.pcg64_draws
    (PCG64.state's words) give the same draws and leave the same state."""
    assert _pcg64_struct_matches()
    a, b = np.random.default_rng(4), np.random.default_rng(4)
    for pop, k in [(200, 10), (200, 10), (30, 7), (200, 0)]:
        oa, ob = np.empty(500), np.empty(500)
        got_a = kernels.pcg64_draws_at(
            a.bit_generator.ctypes.state_address, 3, oa, pop, k, 1, np.empty(9), *_TABLES
        )
        st = b.bit_generator.state
        x, inc = st["state"]["state"], st["state"]["inc"]
        m = (1 << 64) - 1
        w = np.array(
            [x >> 64, x & m, inc >> 64, inc & m, st["has_uint32"], st["uinteger"]], np.uint64
        )
        got_b = kernels.pcg64_draws(w, 3, ob, pop, k, 1, np.empty(9), *_TABLES)
        st["state"]["state"] = (int(w[0]) << 64) | int(w[1])
        st["has_uint32"], st["uinteger"] = int(w[4]), int(w[5])
        b.bit_generator.state = st
        assert all(np.array_equal(p, q) for p, q in zip(got_a, got_b, strict=True))
        assert np.array_equal(oa, ob) and a.bit_generator.state == b.bit_generator.state


def test_proposal_draws_other_bit_generators_use_numpy():
    """Another bit generator (no compiled PCG64 path) gets NumPy's own draws."""
    ref, mine = np.random.Generator(np.random.SFC64(5)), np.random.Generator(np.random.SFC64(5))
    out, f = np.empty((3, 4)), np.empty((2, 4))
    u, where, u2 = proposal_draws(mine, 6, out, 50, 4, 2, f)
    assert np.array_equal(u, ref.random(6)) and np.array_equal(out, ref.standard_normal((3, 4)))
    assert np.array_equal(where, ref.choice(50, 4, replace=False))
    assert np.array_equal(u2, ref.random(2)) and np.array_equal(f, ref.standard_normal((2, 4)))


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("rows", [0, 1, 3, 4, 5, 9])
def test_mean_f32_equals_mean_to_float32_rounding(order, rows):
    """Dynamics.mean_f32 (kernels.ar_mean_f32: float32 products of the states' offsets from
    the pose mean) against the float64 mean, blocks of four rows and the remainder, into a
    strided out too; its error scales with |x - pose_mean|, not |x|."""
    rng = np.random.default_rng(order * 10 + rows)
    p = 13
    coefs = rng.normal(size=(order, p, p)) / p
    pose_mean = rng.normal(size=p) * 50.0  # far from 0: the centring keeps the error small
    dyn = Dynamics(
        coefs, rng.normal(size=p), rng.normal(size=(p, 2)) * 0.1, np.full(p, 0.01), 30.0,
        pose_mean=pose_mean,
    )  # fmt: skip
    states = pose_mean + rng.normal(size=(rows, order, p))
    ref = dyn.mean(states)
    got = dyn.mean_f32(states)
    assert got.shape == ref.shape == (rows, p) and got.dtype == np.float64
    bound = 1e-6 * (
        np.abs(coefs).sum(axis=(0, 2)) * np.abs(states - pose_mean).max(initial=0.0) + 1
    )
    assert np.all(np.abs(got - ref) <= bound)
    into = np.zeros((rows, 2 * p))[:, ::2]  # not C-contiguous: computed, then copied in
    assert dyn.mean_f32(states, out=into) is into
    assert np.array_equal(into, got)
    with pytest.raises(ShapeError):
        dyn.mean_f32(states[:, :, :-1])
