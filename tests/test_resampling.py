from __future__ import annotations

import numpy as np
import pytest
from filterpy.monte_carlo import resampling as fp

from mocapcam import resampling as rs
from mocapcam.errors import ShapeError


class _Feed:
    """Stands in for filterpy's module-level `random` and serves fixed uniform draws."""

    def __init__(self, draws: np.ndarray) -> None:
        self.draws = draws
        self.calls: list[int | None] = []

    def __call__(self, size: int | None = None):
        self.calls.append(size)
        if size is None:
            return float(self.draws[0])
        return self.draws[:size].copy()


def _weights(rng: np.random.Generator, n: int, kind: str) -> np.ndarray:
    if kind == "uniform":
        return np.full(n, 1.0 / n)
    if kind == "peaked":
        w = np.exp(rng.normal(0, 3.0, n))
    elif kind == "sparse":
        w = np.where(rng.random(n) < 0.1, rng.random(n), 0.0)
        w[0] += 1e-3
    else:
        w = rng.random(n)
    return w / w.sum()


KINDS = ["uniform", "random", "peaked", "sparse"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [1, 7, 500])
@pytest.mark.parametrize(
    "ours, theirs",
    [
        (rs.systematic_resample, fp.systematic_resample),
        (rs.stratified_resample, fp.stratified_resample),
        (rs.multinomial_resample, fp.multinomial_resample),
    ],
)
def test_matches_filterpy_on_same_draws(monkeypatch, ours, theirs, kind, n):
    rng = np.random.default_rng(n)
    w = _weights(rng, n, kind)
    draws = rng.random(n)
    feed = _Feed(draws)
    monkeypatch.setattr(fp, "random", feed)
    expected = theirs(w)
    assert feed.calls, "filterpy did not draw through the patched function"
    u = draws[0] if ours is rs.systematic_resample else draws
    np.testing.assert_array_equal(ours(w, u=u), expected)


@pytest.mark.parametrize("kind", KINDS)
def test_residual_matches_filterpy_deterministic_part_and_liu_chen_rest(monkeypatch, kind):
    n = 500
    rng = np.random.default_rng(3)
    w = _weights(rng, n, kind)
    draws = rng.random(n)
    monkeypatch.setattr(fp, "random", _Feed(draws))
    theirs = fp.residual_resample(w)
    ours = rs.residual_resample(w, u=draws)
    k = int(np.floor(n * w).sum())
    # floor(N w) copies: identical to filterpy
    np.testing.assert_array_equal(ours[:k], theirs[:k])
    # the rest: filterpy's multinomial on the residual N w - floor(N w) with the same draws
    # (filterpy itself normalises w - floor(N w), which is not a distribution)
    residual = n * w - np.floor(n * w)
    if n - k:
        monkeypatch.setattr(fp, "random", _Feed(draws))
        np.testing.assert_array_equal(
            ours[k:], fp.multinomial_resample(residual / residual.sum())[: n - k]
        )


@pytest.mark.parametrize("method", ["systematic", "stratified", "residual", "multinomial"])
@pytest.mark.parametrize("kind", KINDS)
def test_invariants(method, kind):
    rng = np.random.default_rng(11)
    n = 257
    w = _weights(rng, n, kind)
    for _ in range(20):
        idx = rs.resample(w, rng, method)
        assert idx.shape == (n,) and idx.dtype == np.intp
        assert idx.min() >= 0 and idx.max() < n
        assert np.all(w[idx] > 0), "a zero-weight particle was selected"
        counts = np.bincount(idx, minlength=n)
        if method in ("systematic", "stratified"):
            assert np.all(np.diff(idx) >= 0), "indices not sorted"
        if method in ("systematic", "residual"):
            assert np.all(counts >= np.floor(n * w) - 1e-9)
        if method == "systematic":
            assert np.all(counts <= np.ceil(n * w) + 1e-9)


def test_unbiased_counts():
    # E[count_i] = N w_i for every scheme
    n, reps = 50, 4000
    rng = np.random.default_rng(5)
    w = _weights(rng, n, "random")
    for method in ["systematic", "stratified", "residual", "multinomial"]:
        counts = np.zeros(n)
        for _ in range(reps):
            counts += np.bincount(rs.resample(w, rng, method), minlength=n)
        np.testing.assert_allclose(counts / reps, n * w, atol=0.15, err_msg=method)


def test_seeded_and_generator_only():
    w = _weights(np.random.default_rng(0), 100, "random")
    state = np.random.get_state()
    a = rs.stratified_resample(w, np.random.default_rng(42))
    b = rs.stratified_resample(w, np.random.default_rng(42))
    c = rs.stratified_resample(w, np.random.default_rng(43))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    after = np.random.get_state()
    assert state[0] == after[0] and np.array_equal(state[1], after[1]), "global state touched"


@pytest.mark.parametrize(
    "weights, kwargs, match",
    [
        (np.ones((3, 2)), {"u": 0.5}, r"shape \(N,\)"),
        (np.array([1.0, -1.0]), {"u": 0.5}, ">= 0"),
        (np.zeros(3), {"u": 0.5}, "positive sum"),
        (np.ones(3), {}, "exactly one"),
        (np.ones(3), {"u": 1.5}, r"\[0, 1\)"),
    ],
)
def test_errors(weights, kwargs, match):
    with pytest.raises(ShapeError, match=match):
        rs.systematic_resample(weights, **kwargs)


def test_effective_sample_size():
    assert rs.effective_sample_size(np.ones(10)) == pytest.approx(10.0)
    assert rs.effective_sample_size(np.eye(1, 10)[0]) == pytest.approx(1.0)
