"""`njit` that loads an explicitly typed kernel on its first use, not at import (issue 11.1).

numba's `njit("sig", cache=True)` compiles (or loads from its cache) every signature when
the decorator runs, so importing `kernels.py` and `background.py` loaded every kernel the
package has (~5 ms of CPU each from the cache, ~55 of them) before a command did anything,
whether it used them or not. This `njit` is the same decorator with the same options and
the same signatures; a kernel given one becomes a `LazyDispatcher`, which compiles exactly
those signatures (from the cache when it is valid) and then disables further compilation
the first time it is needed: called from Python, or typed as the callee of another kernel
being compiled. From then on it is numba's own dispatcher doing what the eager one does
(the same overloads, the same argument conversions and errors for arguments that do not
match), so results are identical; only the time of the cache load moves to the first call.
Kernels without a signature are numba's lazy dispatchers already and are returned as
`numba.njit` makes them.
"""

from __future__ import annotations

import time

from numba import njit as _numba_njit
from numba.core import typeinfer
from numba.core.compiler_lock import global_compiler_lock
from numba.core.registry import CPUDispatcher

__all__ = ["LazyDispatcher", "load_stats", "njit"]

#: kernels loaded in this process and the CPU seconds of their loads (`load_stats`).
_LOADS = {"kernels": 0, "seconds": 0.0}


def load_stats() -> tuple[int, float]:
    """(kernels loaded so far in this process, CPU seconds of the loading threads spent on
    it): the cache loads, the first one with numba's target set-up (~0.25 s: its typing
    and lowering registries, scipy.linalg for BLAS), or compilations where the cache is
    stale. `mocapcam bench` reports it within the first recording's one-time cost."""
    return int(_LOADS["kernels"]), float(_LOADS["seconds"])


class LazyDispatcher(CPUDispatcher):
    """A CPU dispatcher whose explicit signatures are compiled on its first use."""

    _pending: tuple | None = None

    def _load_signatures(self) -> None:
        """Compile the declared signatures (once; under numba's compiler lock, so two
        threads calling a kernel for the first time load it once), then disable further
        compilation exactly as the eager decorator does."""
        with global_compiler_lock:
            sigs = self._pending
            if sigs is None:
                return
            t0 = time.thread_time()
            with typeinfer.register_dispatcher(self):
                for sig in sigs:
                    self.compile(sig)
            self._pending = None
            self.disable_compile()
            _LOADS["kernels"] += 1
            _LOADS["seconds"] += time.thread_time() - t0

    def _compile_for_args(self, *args, **kws):
        # numba's C dispatcher found no overload for a call from Python (only possible
        # before the load: compilation is disabled after it) and asks for a callable to
        # run it with: load the declared signatures and hand back the dispatcher itself,
        # which now picks among them (and rejects arguments that match none, as the
        # eager one does). A second thread that got here during the load finds it done.
        self._load_signatures()
        return self

    def get_call_template(self, args, kws):
        # Typed as the callee of another kernel being compiled: load first, so typing
        # sees the declared signatures only, as it does for an eager dispatcher.
        if self._pending is not None:
            self._load_signatures()
        return super().get_call_template(args, kws)

    @property
    def signatures(self):
        if self._pending is not None:
            self._load_signatures()
        return super().signatures

    def _reduce_states(self):
        # Pickled (to another process): as the eager dispatcher, with its signatures.
        self._load_signatures()
        return super()._reduce_states()


def njit(*args, **options):
    """numba.njit with the same arguments; a kernel with explicit signatures is loaded on
    its first use (see the module docstring)."""
    if not args or callable(args[0]):
        return _numba_njit(*args, **options)
    sigs = args[0] if isinstance(args[0], list) else [args[0]]

    def wrap(func):
        # numba's own decorator, without the signatures, sets the target options exactly
        # as it does for an eager kernel; the lazy dispatcher takes them over.
        template = _numba_njit(**{k: v for k, v in options.items() if k != "cache"})(func)
        disp = LazyDispatcher(
            py_func=func, locals=template.locals, targetoptions=template.targetoptions
        )
        if options.get("cache", False):
            disp.enable_caching()
        disp._pending = tuple(sigs)
        return disp

    return wrap
