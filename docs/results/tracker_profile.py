"""The tracker's per-frame cost by sub-step (issue 11.1): CondensationTracker.update and
the fixed-lag output Pipeline.step asks for, over the stored observations of a clip.

    python docs/results/tracker_profile.py OBS.observations.npz [OBS2 ...]   (PYTHONPATH=repo)

OBS: an observation cache as eval-directions writes them beside its clips
(mocapcam.directions.save_observations; the shared clip's: observe() and
save_observations, see tracker_speed.md). Pinned to one core, BLAS on one thread. Prints
per clip: the plain update's CPU ms/frame (time.thread_time, the best of 3 passes), then
each wrapped method's and kernel's inclusive and self CPU us per tracked frame (one
instrumented pass; the wrappers' own cost, ~1 us per call, is inside the parents' self
time: the calls column says how many per frame; Dynamics.mean / mean_f32 and the
tracker's Generator draws are timed too).
"""

from __future__ import annotations

import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import mocapcam.tracker as trk
from mocapcam import kernels
from mocapcam.bench import blas_one_thread, one_core
from mocapcam.config import load_config
from mocapcam.directions import load_observations
from mocapcam.model import PoseModel, load_npz

#: the tracker methods and module functions timed (inclusive), with every kernel call
METHODS = [
    "_observe_ground",
    "_switch",
    "_observation",
    "_propose",
    "_heading_jumps",
    "_fresh",
    "_fresh_correction",
    "_lost_test",
    "_front_back",
    "_twin_log_ratio",
    "_modes",
    "_leg_order",
    "_pose",
    "_record",
    "_systematic",
    "_set_particles",
    "_append",
    "_advance_smoother",
    "_forward_step",
    "_candidates",
    "_max_product",
    "_pose_on_path",
    "_smoothed_pose",
    "_travel_steady",
    "_travel_now",
    "_front_back_travel",
    "_turn",
    "_backtrack",
]
FUNCS = [
    "_optimal_randoms",
    "proposal_draws",
    "travel_direction",
    "ground_position",
    "bottom_cut_depth",
    "bottom_cut_width_depth",
    "log_expected_density",
    "_mixture_terms",
    "_box",
    "_ground",
    "_cut_depth",
    "_cut_width_depth",
]

_stack: list[str] = []
_incl: dict[str, float] = defaultdict(float)
_child: dict[str, float] = defaultdict(float)
_calls: dict[str, int] = defaultdict(int)


def _timed(name, fn):
    def wrapper(*a, **k):
        path = "/".join([*_stack, name])
        _stack.append(name)
        t0 = time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            dt = time.thread_time() - t0
            _stack.pop()
            _incl[path] += dt
            _calls[path] += 1
            if _stack:
                _child["/".join(_stack)] += dt

    return wrapper


class _RngProxy:
    """A tracker's Generator with its draws timed (its bit generator passed through)."""

    def __init__(self, rng):
        self._rng = rng
        self.bit_generator = rng.bit_generator
        for name in ("random", "standard_normal", "choice", "normal", "integers"):
            setattr(self, name, _timed("rng." + name, getattr(rng, name)))


class _KernelProxy:
    """kernels as the tracker module sees it, each function timed."""

    def __getattr__(self, name):
        f = getattr(kernels, name)
        return _timed("k." + name, f) if callable(f) and name != "arg" else f


def _load(path: Path):
    key = json.loads(str(load_npz(path, "observation cache")["metadata"]))["key"]
    return load_observations(path, key)


def _run(model, cfg, obs, seed=0, timed_rng=False):
    tr = trk.CondensationTracker(model.dynamics, cfg.tracker, seed=seed, space=model.pose_space)
    if timed_rng:
        tr.rng = _RngProxy(tr.rng)
    t = 0.0
    on = 0
    for e, s in zip(obs.estimates, obs.silhouettes, strict=True):
        t0 = time.thread_time()
        st = tr.update(e, s)
        tr.fixed_lag()
        t += time.thread_time() - t0
        on += st.tracked
    return t, on


def main(paths: list[str]) -> None:
    one_core()
    blas_one_thread()
    model = PoseModel.load()
    cfg = load_config()
    for p in paths:
        obs = _load(Path(p))
        _run(model, cfg, obs)  # kernels loaded, caches warm
        best = min(_run(model, cfg, obs)[0] for _ in range(3))
        n = len(obs.estimates)
        _, on = _run(model, cfg, obs)
        print(
            f"{Path(p).name}: {n} frames, {on} tracked; update + fixed_lag "
            f"{1e3 * best / n:.3f} ms/frame CPU (best of 3; {1e3 * best / on:.3f} per tracked)"
        )
        # (names an older tracker.py does not have are skipped)
        saved = {
            m: getattr(trk.CondensationTracker, m)
            for m in METHODS
            if hasattr(trk.CondensationTracker, m)
        }
        saved_f = {f: getattr(trk, f) for f in FUNCS if hasattr(trk, f)}
        saved_k = trk.kernels
        dyn_mean, dyn_mean32 = trk.Dynamics.mean, trk.Dynamics.mean_f32
        try:
            trk.Dynamics.mean = _timed("Dynamics.mean", dyn_mean)
            trk.Dynamics.mean_f32 = _timed("Dynamics.mean_f32", dyn_mean32)
            for m, f in saved.items():
                setattr(trk.CondensationTracker, m, _timed(m, f))
            for m, f in saved_f.items():
                setattr(trk, m, _timed(m, f))
            trk.kernels = _KernelProxy()
            _incl.clear(), _child.clear(), _calls.clear()
            upd = trk.CondensationTracker.update
            trk.CondensationTracker.update = _timed("update", upd)
            total, _ = _run(model, cfg, obs, timed_rng=True)
            trk.CondensationTracker.update = upd
        finally:
            trk.Dynamics.mean, trk.Dynamics.mean_f32 = dyn_mean, dyn_mean32
            for m, f in saved.items():
                setattr(trk.CondensationTracker, m, f)
            for m, f in saved_f.items():
                setattr(trk, m, f)
            trk.kernels = saved_k
        print(f"  instrumented: {1e3 * total / on:.3f} ms per tracked frame")
        print(f"  {'step':<58}{'incl us':>9}{'self us':>9}{'calls':>7}")
        for path in sorted(_incl):
            depth = path.count("/")
            name = "  " * depth + path.rsplit("/", 1)[-1]
            inc = 1e6 * _incl[path] / on
            slf = 1e6 * (_incl[path] - _child.get(path, 0.0)) / on
            if inc >= 2.0:
                print(f"  {name:<58}{inc:9.1f}{slf:9.1f}{_calls[path] / on:7.2f}")


if __name__ == "__main__":
    main(sys.argv[1:])
