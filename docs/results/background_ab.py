"""A/B of the background stage: main's `mocapcam/background.py` vs this checkout's, interleaved.

    PYTHONPATH=$PWD python docs/results/background_ab.py [VIDEO] [--ref main] [--frames N]
        [--input frame|image]

Both `BackgroundSubtractor`s (default config) are primed from the clip as `mocapcam run
video` does (`iter_sample_frames`), then fed the same decoded frames in one process pinned to
one core (`mocapcam.bench.one_core`); each frame is given to both, in alternating order, and
the CPU time (time.thread_time) of each `apply` is summed. Each stage is given the `Frame`
as `mocapcam run` gives it (PyAV: read through the decoder's planes, `Frame.small` and
`Frame.guide`; the picture's cached small luma is dropped before each stage, so both pay
for it), or with `--input image` the BGR array. The first 30 frames are run through both
once before (numba loads, or compiles, its kernels on their first call). The 480p input is
the clip transcoded by `mocapcam.bench.transcode`. Also printed: the mean and min IoU of
the two stages' masks (at full frame size) and the frames where they disagree on
`present`, so a speed change that alters results shows.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

import mocapcam
from mocapcam.background import BackgroundSubtractor
from mocapcam.bench import SHARED_VIDEO, one_core, transcode
from mocapcam.sources import open_source


def old_module(ref: str, tmp: Path):
    """`mocapcam/background.py` at git `ref`, imported as a module of the mocapcam package."""
    repo = Path(mocapcam.__file__).resolve().parent.parent
    src = subprocess.run(
        ["git", "-C", str(repo), "show", f"{ref}:mocapcam/background.py"],
        check=True, capture_output=True, text=True,
    ).stdout  # fmt: skip
    path = tmp / "background_ref.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("mocapcam._background_ref", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def full_mask(sil, shape) -> np.ndarray:
    H, W = shape
    if sil.mask.shape == (H, W):
        return sil.mask > 127
    return cv2.resize(sil.mask, (W, H), interpolation=cv2.INTER_LINEAR) > 127


def _fresh(frame):
    """The frame as a stage reads it, without what another stage cached in its picture."""
    pic = getattr(frame, "_picture", None)
    if pic is not None and hasattr(pic, "_small_luma"):
        pic._small_luma = None
    return frame


def warm(path: Path, classes, frames: int = 30) -> None:
    """Run each stage class over the clip's first frames (numba loads, or compiles, its
    kernels on their first call: not part of the figures)."""
    src = open_source("video", str(path), max_frames=frames)
    for cls in classes:
        s = cls()
        s.prime(src.iter_sample_frames(s.cfg.prime_frames))
        for frame in src:
            s.apply(frame)


def ab(path: Path, old_cls, frames: int, image: bool = False) -> str:
    warm(path, (old_cls, BackgroundSubtractor))
    src = open_source("video", str(path), max_frames=frames)
    stages = {"old": old_cls(), "new": BackgroundSubtractor()}
    for s in stages.values():
        s.prime(src.iter_sample_frames(s.cfg.prime_frames))
    cpu = dict.fromkeys(stages, 0.0)
    ious, flips, n = [], 0, 0
    for frame in src:
        order = ("old", "new") if n % 2 == 0 else ("new", "old")
        out = {}
        for name in order:
            x = frame.image if image else _fresh(frame)
            t = time.thread_time()
            out[name] = stages[name].apply(x)
            cpu[name] += time.thread_time() - t
        a, b = out["old"], out["new"]
        if a.present != b.present:
            flips += 1
        elif a.present:
            ma, mb = (full_mask(s, frame.shape) for s in (a, b))
            ious.append(np.count_nonzero(ma & mb) / max(np.count_nonzero(ma | mb), 1))
        n += 1
    h, w = frame.shape
    iou = np.asarray(ious) if ious else np.ones(1)
    return (
        f"{w}x{h} {n:4d} frames  old {1000 * cpu['old'] / n:6.3f}  new {1000 * cpu['new'] / n:6.3f}"
        f" ms/frame  (x{cpu['old'] / max(cpu['new'], 1e-12):.2f})  old/new mask IoU mean"
        f" {iou.mean():.4f} min {iou.min():.4f}, present differs on {flips} frames"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("video", nargs="?", type=Path, default=SHARED_VIDEO)
    ap.add_argument("--ref", default="main", help="git ref of the old background.py")
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--input", choices=("frame", "image"), default="frame")
    args = ap.parse_args()
    one_core()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        old = old_module(args.ref, tmp)
        v480 = tmp / "480p.mp4"
        transcode(args.video, v480, 480)
        load = " ".join(f"{x:.2f}" for x in os.getloadavg())
        print(f"# background A/B: old = {args.ref}:mocapcam/background.py, new = this checkout;")
        print(
            f"# {args.video.name}, primed, one core, input {args.input}, CPU ms/frame of apply;"
            f" load {load}"
        )
        for p in (args.video, v480):
            print(ab(p, old.BackgroundSubtractor, args.frames, args.input == "image"), flush=True)


if __name__ == "__main__":
    main()
