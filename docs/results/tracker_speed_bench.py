import sys, time
import numpy as np
from mocapcam.directions import load_tracker_module
from mocapcam.model import PoseModel
from mocapcam.containers import PoseDensity, PoseEstimate
old = load_tracker_module(sys.argv[1]) if len(sys.argv) > 1 else None
import mocapcam.tracker as new
m = PoseModel.load()
def bench(mod, space, steps=150):
    rng = np.random.default_rng(0)
    kw = {"space": space} if space is not None else {}
    tr = mod.CondensationTracker(m.dynamics, mod.TrackerConfig(), seed=0, **kw)
    tr_demo = np.load("mocapcam/data/demo_truth.npz")["x"]
    xs = tr_demo[np.isfinite(tr_demo[:, 0])].astype(float)
    ests = []
    for i in range(steps + 1):
        x = xs[i % len(xs)]
        means = x + rng.normal(0, 0.05, (8, x.size))
        w = np.sort(rng.random(8))[::-1]; w /= w.sum()
        ests.append(PoseEstimate(PoseDensity(w, means, np.full((8, x.size), 0.02)), 0.95, np.zeros(0)))
    tr.update(ests[0])
    c0 = time.process_time(); t0 = time.perf_counter()
    for e in ests[1:]:
        tr.update(e)
    return 1e3 * (time.process_time() - c0) / steps, 1e3 * (time.perf_counter() - t0) / steps
for rep in range(2):
    if old is not None:
        print("eaf79c9 tracker    cpu %.2f wall %.2f ms/frame" % bench(old, None))
    print("current, no space  cpu %.2f wall %.2f ms/frame" % bench(new, None))
    print("current, twins on  cpu %.2f wall %.2f ms/frame" % bench(new, m.pose_space))
