"""The background stage's masks on a real clip against MediaPipe Pose's image landmarks (a
reference where the clip has no ground-truth mask):

    /tmp/mpenv/bin/python docs/results/mediapipe_compare.py landmarks VIDEO MP.npz
    python docs/results/mask_vs_mediapipe.py VIDEO MP.npz [KEY=VALUE ...]

KEY=VALUE: [background] settings compared with the default (e.g. weak_shadow_ratio=0).
Per setting, over the frames where both have a person: "excess" = the share of mask pixels
outside a generous body envelope drawn from the landmarks (limbs as lines 0.14 of the
landmarks' height thick, the torso and head filled, dilated by 0.05 of that height): a
shadow, a reflection, a ghost; "missed" = the share of visible landmarks (visibility
> 0.5, face points excluded) farther than 0.03 of the height from the mask: holes, cut
limbs; "below" = how far the mask reaches under the lowest foot landmark, in that height;
with the frames whose excess is over 0.1 and whose mask reaches 0.05 below the feet.
"""

from __future__ import annotations

import dataclasses
import sys

import cv2
import numpy as np

from mocapcam.background import BackgroundConfig, BackgroundSubtractor
from mocapcam.sources import VideoSource

LIMBS = [(11, 13), (13, 15), (12, 14), (14, 16), (23, 25), (25, 27), (24, 26), (26, 28)]
LIMBS += [(27, 29), (29, 31), (27, 31), (28, 30), (30, 32), (28, 32), (11, 12), (23, 24)]
BODY = list(range(11, 33))  # shoulders down: no face points
FEET = [27, 28, 29, 30, 31, 32]


def envelope(p: np.ndarray, shape: tuple[int, int], height: float) -> np.ndarray:
    env = np.zeros(shape, np.uint8)
    t = max(round(0.14 * height), 3)
    for a, b in LIMBS:
        cv2.line(env, tuple(map(int, p[a, :2])), tuple(map(int, p[b, :2])), 1, t)
    cv2.fillConvexPoly(env, p[[11, 12, 24, 23], :2].astype(np.int32), 1)
    head = p[:11, :2]
    c, r = head.mean(0), max(np.linalg.norm(head - head.mean(0), axis=1).max() * 1.6, t / 2)
    cv2.circle(env, tuple(map(int, c)), int(r), 1, -1)
    k = max(round(0.05 * height), 1) * 2 + 1
    return cv2.dilate(env, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))


def score(video: str, lm: np.ndarray, **kw: float) -> dict[str, object]:
    sub = BackgroundSubtractor(dataclasses.replace(BackgroundConfig(), **kw))
    sub.prime(VideoSource(video).iter_sample_frames(sub.cfg.prime_frames))
    excess, missed, below, bad = [], [], [], []
    for f in VideoSource(video):
        s = sub.apply(f)
        p = lm[f.index]
        if not s.present or not np.isfinite(p).all():
            continue
        m = s.mask > 0
        vis = p[BODY, 2] > 0.5
        height = p[:, 1].max() - p[:, 1].min()
        if vis.sum() < 6 or height < 50:
            continue
        env = envelope(p, m.shape, height) > 0
        excess.append((m & ~env).sum() / max(m.sum(), 1))
        dist = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, 3)
        q = np.clip(p[BODY][vis, :2].astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
        missed.append(float(np.mean(dist[q[:, 1], q[:, 0]] > 0.03 * height)))
        rows = np.flatnonzero(m.any(1))
        below.append((rows[-1] - p[FEET, 1].max()) / height)
        if excess[-1] > 0.1 and below[-1] > 0.05:
            bad.append(f.index)
    arr = {"excess": np.array(excess), "missed": np.array(missed), "below": np.array(below)}
    return {"n": len(excess), "bad": bad, **arr}


def main() -> None:
    video, mp_path, *settings = sys.argv[1:]
    lm = np.load(mp_path)["image"]
    runs = [("default", {})]
    for kv in settings:
        k, v = kv.split("=")
        runs.append((kv, {k: float(v)}))
    head = f"{'setting':<24} {'frames':>6} {'excess':>7} {'>0.1':>6} {'missed':>7} {'below':>6}"
    print(f"{head} {'>0.05':>6}  frames excess > 0.1 and below > 0.05")
    for name, kw in runs:
        r = score(video, lm, **kw)
        e, mi, b = r["excess"], r["missed"], r["below"]
        row = f"{name:<24} {r['n']:>6} {e.mean():>7.3f} {np.mean(e > 0.1):>6.1%} {mi.mean():>7.3f}"
        bad = f"{len(r['bad'])}: {r['bad'][:40]}"
        print(f"{row} {np.median(b):>6.3f} {np.mean(b > 0.05):>6.1%}  {bad}")


if __name__ == "__main__":
    main()
