"""mocapcam.jit: kernels with explicit signatures load on first use and then behave exactly
as numba's eager dispatchers (same overloads, conversions, errors, results)."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest
from numba import njit as numba_njit

from mocapcam import jit
from mocapcam.jit import LazyDispatcher, load_stats, njit

SIG = "float32(float32[::1], float32)"


def _scaled_sum(a, s):  # pragma: no cover - compiled
    t = np.float32(0.0)
    for i in range(a.shape[0]):
        t += a[i] * s
    return t


def _pair(a, s):  # pragma: no cover - compiled (calls a lazy kernel from compiled code)
    return lazy_sum(a, s) + lazy_sum(a, s)


lazy_sum = njit(SIG, nogil=True)(_scaled_sum)
eager_sum = numba_njit(SIG, nogil=True)(_scaled_sum)
lazy_pair = njit(SIG, nogil=True)(_pair)


def test_nothing_is_compiled_until_first_use_then_the_declared_signature_only():
    f = njit(SIG)(_scaled_sum)
    assert isinstance(f, LazyDispatcher)
    assert f._pending is not None and not f.overloads
    a = np.arange(5, dtype=np.float32)
    assert f(a, np.float32(0.5)) == eager_sum(a, np.float32(0.5))
    assert f._pending is None and not f._can_compile
    assert [str(s) for s in f.signatures] == [str(s) for s in eager_sum.signatures]


def test_loads_are_counted_once():
    f = njit(SIG)(_scaled_sum)
    n0, s0 = load_stats()
    a = np.arange(3, dtype=np.float32)
    f(a, np.float32(1.0))
    f(a, np.float32(2.0))
    n1, s1 = load_stats()
    assert n1 == n0 + 1 and s1 > s0


def test_arguments_convert_and_fail_as_with_the_eager_dispatcher():
    a = np.linspace(0, 1, 7, dtype=np.float32)
    # a Python float becomes float32 through the declared signature (no float64 variant)
    assert lazy_sum(a, 0.1) == eager_sum(a, 0.1)
    assert len(lazy_sum.overloads) == 1
    for bad in (a.astype(np.float64), a[::2]):  # other dtype, not contiguous
        with pytest.raises(TypeError) as lazy_err:
            lazy_sum(bad, 0.1)
        with pytest.raises(TypeError) as eager_err:
            eager_sum(bad, 0.1)
        assert type(lazy_err.value) is type(eager_err.value)
    assert len(lazy_sum.overloads) == 1


def test_a_lazy_kernel_called_from_another_kernel():
    a = np.arange(4, dtype=np.float32)
    assert lazy_pair(a, np.float32(2.0)) == 2 * eager_sum(a, np.float32(2.0))
    assert lazy_sum._pending is None


def test_kernels_without_signatures_are_numbas_own():
    f = njit(cache=False)(_scaled_sum)
    assert type(f) is not LazyDispatcher


def test_pickled_with_its_signatures():
    f = pickle.loads(pickle.dumps(lazy_sum))
    a = np.arange(3, dtype=np.float32)
    assert f(a, np.float32(1.5)) == eager_sum(a, np.float32(1.5))
    assert not f._can_compile


def test_importing_the_kernels_loads_none_of_them():
    code = (
        "import gc, mocapcam.kernels, mocapcam.background\n"
        "from mocapcam.jit import LazyDispatcher\n"
        "ds = [o for o in gc.get_objects() if isinstance(o, LazyDispatcher)]\n"
        "print(len(ds), sum(d._pending is None for d in ds))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n, loaded = map(int, out.stdout.split())
    assert n >= 40 and loaded == 0
    assert jit.__all__ == ["LazyDispatcher", "load_stats", "njit"]
