"""The Silhouette's full-res mask made only when read (issue 11.1): CPU time of the
background stage's `apply` and of the Rerun sink's mask reducer, per frame, before
(the package at git revision --before, imported beside this one: the (H, W) mask built
every frame, the reducer sampling it) and after (this tree: `Silhouette.from_crop`, the reducer
sampling the crop), both stages fed the same decoded frame, their order alternating
frame by frame, one core, the shared clip at 720p and transcoded to 480p. Also checks
that both give equal silhouettes and reduced masks on every frame.

    PYTHONPATH=$PWD python docs/results/mask_crop_profile.py [--before REV] [--frames N]
"""

from __future__ import annotations

import argparse
import importlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

import mocapcam.background as bgmod
import mocapcam.sinks as smod
from mocapcam.bench import SHARED_VIDEO, one_core, transcode
from mocapcam.config import load_config
from mocapcam.containers import Frame
from mocapcam.sources import VideoSource

REPO = Path(__file__).resolve().parents[2]


def _before(rev: str, tmp: Path) -> ModuleType:
    """The package `mocapcam` at git revision `rev`, imported as `mocapcam_before` (its
    relative imports stay inside it; its kernels compile into `tmp`)."""
    out = tmp / "before"
    out.mkdir()
    tar = subprocess.run(
        ["git", "-C", str(REPO), "archive", rev, "mocapcam"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(out)], input=tar, check=True)
    (out / "mocapcam").rename(out / "mocapcam_before")
    sys.path.insert(0, str(out))
    return importlib.import_module("mocapcam_before")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", default="983a1f2")
    ap.add_argument("--frames", type=int, default=400)
    args = ap.parse_args()
    one_core()
    cfg = load_config().background
    print(
        f"Silhouette mask on read, before {args.before} / after (this tree), CPU ms/frame, "
        f"one core, load {os.getloadavg()[0]:.1f}"
    )
    print(f"{'':6} {'stage before':>12} {'after':>7} {'sink before':>12} {'after':>7}  frames")
    with tempfile.TemporaryDirectory() as tmp:
        old = _before(args.before, Path(tmp))
        old_bg = importlib.import_module("mocapcam_before.background")
        old_sinks = importlib.import_module("mocapcam_before.sinks")
        old_frame = importlib.import_module("mocapcam_before.containers").Frame

        def before(frame: Frame) -> Frame:  # the same picture in the old package's Frame
            return old_frame(frame.index, frame.time_ns, picture=frame._picture)

        print(f"before: {old.__file__} ({args.before}), after: {bgmod.__file__}")
        v480 = Path(tmp) / "480p.mp4"
        transcode(SHARED_VIDEO, v480, 480)
        for label, path in (("720p", SHARED_VIDEO), ("480p", v480)):
            src = VideoSource(path, max_frames=args.frames)
            for _ in range(2):  # the first pass loads the kernels
                stages = [old_bg.BackgroundSubtractor(cfg), bgmod.BackgroundSubtractor(cfg)]
                reducers = [old_sinks.MaskReducer(320), smod.MaskReducer(320)]
                stages[0].prime(before(f) for f in src.iter_sample_frames(cfg.prime_frames))
                stages[1].prime(src.iter_sample_frames(cfg.prime_frames))
                t_stage, t_sink, n = [0.0, 0.0], [0.0, 0.0], 0
                for frame in src:
                    frames = (before(frame), frame)
                    sils, reds = [None, None], [None, None]
                    for k in (0, 1) if n % 2 == 0 else (1, 0):
                        t0 = time.thread_time()
                        sils[k] = stages[k].apply(frames[k])
                        t1 = time.thread_time()
                        reds[k] = reducers[k](sils[k])
                        t2 = time.thread_time()
                        t_stage[k] += t1 - t0
                        t_sink[k] += t2 - t1
                    a, b = sils
                    same = (
                        a.bbox == b.bbox
                        and a.present == b.present
                        and a.scale == b.scale
                        and np.array_equal(a.contour, b.contour)
                        and reds[0][1] == reds[1][1]
                        and np.array_equal(reds[0][0], reds[1][0])
                        and np.array_equal(a.mask, b.mask)  # (read last: after's is built here)
                    )
                    if not same:
                        raise SystemExit(f"{label} frame {frame.index}: before != after")
                    n += 1
            ms = [1000.0 * t / n for t in (*t_stage, *t_sink)]
            print(f"{label:6} {ms[0]:>12.3f} {ms[1]:>7.3f} {ms[2]:>12.3f} {ms[3]:>7.3f}  {n} equal")


if __name__ == "__main__":
    main()
