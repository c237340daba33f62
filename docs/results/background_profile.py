"""Where the background stage's time goes, per sub-step, on the shared clip at 720p and
transcoded to 480p (issue 11.1): CPU time (time.thread_time) of each method of
`BackgroundSubtractor.apply` and of the picture's plane paths, inclusive (a method's
figure holds the methods it calls), in ms per frame, the stage primed as `mocapcam run
video` primes it, the frames decoded one at a time as the run decodes them, one core.

    PYTHONPATH=$PWD python docs/results/background_profile.py [--frames N]

The wrappers add ~1 us per call: compare the rows with each other, not with `mocapcam
bench` (which times `apply` alone).
"""

from __future__ import annotations

import argparse
import functools
import os
import tempfile
import time
from pathlib import Path

import mocapcam.background as bgmod
from mocapcam.bench import SHARED_VIDEO, one_core, transcode
from mocapcam.config import load_config
from mocapcam.sources import VideoSource, _AvPicture

METHODS = (
    "apply",
    "_processing_frame",
    "_alpha",
    "_segment",
    "_hysteresis",
    "_remove_shadows",
    "_bridge_labelled",
    "_ghosts",
    "_fill",
    "_trim_rim",
    "_protected",
    "_refined",
    "_silhouette",
)


def _wrap(owner: object, name: str, label: str, times: dict[str, float]) -> None:
    f = getattr(owner, name)

    @functools.wraps(f)
    def timed(*a, **k):
        t = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            times[label] = times.get(label, 0.0) + time.thread_time() - t

    setattr(owner, name, timed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=400)
    args = ap.parse_args()
    one_core()
    times: dict[str, float] = {}
    sub = bgmod.BackgroundSubtractor
    for name in METHODS:
        if hasattr(sub, name):
            _wrap(sub, name, name, times)
    for name in ("detect_scaled", "learn"):
        _wrap(bgmod._RunningGaussian, name, f"gauss.{name}", times)
    for name in ("small", "guide"):
        _wrap(_AvPicture, name, f"picture.{name}", times)
    _wrap(bgmod, "_refine_mask", "kernel _refine_mask", times)
    cfg = load_config().background
    print(f"background sub-steps, CPU ms/frame, one core, load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory() as tmp:
        v480 = Path(tmp) / "480p.mp4"
        transcode(SHARED_VIDEO, v480, 480)
        rows: dict[str, dict[str, float]] = {}
        for label, path in (("720p", SHARED_VIDEO), ("480p", v480)):
            src = VideoSource(path, max_frames=args.frames)
            for _ in range(2):  # the first pass loads the kernels
                stage = bgmod.BackgroundSubtractor(cfg)
                stage.prime(src.iter_sample_frames(cfg.prime_frames))
                times.clear()
                n = 0
                for frame in src:
                    stage.apply(frame)
                    n += 1
            rows[label] = {k: 1000.0 * v / max(n, 1) for k, v in times.items()}
    names = sorted(rows["720p"], key=lambda k: -rows["720p"][k])
    print(f"{'step':<24} {'720p':>6} {'480p':>6}")
    for k in names:
        print(f"{k:<24} {rows['720p'][k]:>6.3f} {rows['480p'].get(k, float('nan')):>6.3f}")


if __name__ == "__main__":
    main()
