"""Tracker ms/frame: the eaf79c9 tracker (path given) against the current one, in one run.

python docs/results/tracker_speed_bench.py /tmp/tracker_eaf79c9.py   (PYTHONPATH=repo root)
"""

from __future__ import annotations

import sys
import time

import numpy as np

import mocapcam.tracker as new
from mocapcam.containers import PoseDensity, PoseEstimate
from mocapcam.directions import load_tracker_module
from mocapcam.model import BUNDLED_MODEL, PoseModel

old = load_tracker_module(sys.argv[1]) if len(sys.argv) > 1 else None
model = PoseModel.load()


def bench(mod, space, steps: int = 150) -> tuple[float, float]:
    """(CPU ms, wall ms) per update over `steps` frames of an 8-component density."""
    rng = np.random.default_rng(0)
    kw = {"space": space} if space is not None else {}
    tr = mod.CondensationTracker(model.dynamics, mod.TrackerConfig(), seed=0, **kw)
    demo = np.load(BUNDLED_MODEL.parent / "demo_truth.npz")["x"]
    xs = demo[np.isfinite(demo[:, 0])].astype(float)
    ests = []
    for i in range(steps + 1):
        x = xs[i % len(xs)]
        means = x + rng.normal(0, 0.05, (8, x.size))
        w = np.sort(rng.random(8))[::-1]
        w /= w.sum()
        dens = PoseDensity(w, means, np.full((8, x.size), 0.02))
        ests.append(PoseEstimate(dens, 0.95, np.zeros(0)))
    tr.update(ests[0])
    c0, t0 = time.process_time(), time.perf_counter()
    for e in ests[1:]:
        tr.update(e)
    return 1e3 * (time.process_time() - c0) / steps, 1e3 * (time.perf_counter() - t0) / steps


for _ in range(2):
    if old is not None:
        print("eaf79c9 tracker    cpu {:.2f} wall {:.2f} ms/frame".format(*bench(old, None)))
    print("current, no space  cpu {:.2f} wall {:.2f} ms/frame".format(*bench(new, None)))
    print(
        "current, twins on  cpu {:.2f} wall {:.2f} ms/frame".format(*bench(new, model.pose_space))
    )
