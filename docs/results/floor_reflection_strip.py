"""The shared clip's masks with the floor-reflection rule off (top row,
`shadow_reflection_margin = 0`) and on (bottom row, the default 0.15), cropped round the
person; MediaPipe's foot landmarks (MP.npz, key "image", optional) as cyan dots:
    python docs/results/floor_reflection_strip.py OUT.png [MP.npz] 80 140 200 260"""

import dataclasses
import sys

import cv2
import numpy as np

from mocapcam.background import BackgroundConfig, BackgroundSubtractor
from mocapcam.sources import VideoSource

V = "/work/shared/data/video/walk-side-wall.mp4"
args = sys.argv[2:]
lm = np.load(args.pop(0))["image"] if args[0].endswith(".npz") else None
want = [int(a) for a in args]
frames = list(VideoSource(V))
imgs = {f.index: f.image for f in frames if f.index in want}
rows = []
for r in (0.0, 0.15):
    sub = BackgroundSubtractor(dataclasses.replace(BackgroundConfig(), shadow_reflection_margin=r))
    fr = list(VideoSource(V))
    sub.prime(VideoSource(V).iter_sample_frames(sub.cfg.prime_frames))
    tiles = []
    for f in fr:
        s = sub.apply(f)
        if f.index in want:
            img = imgs[f.index].copy()
            if s.present:
                m = s.mask > 0
                img[m] = (0.5 * img[m] + 0.5 * np.array([0, 0, 255])).astype(np.uint8)
                cs, _ = cv2.findContours(
                    m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
                )
                cv2.drawContours(img, cs, -1, (0, 255, 0), 2)
                if lm is not None and np.isfinite(lm[f.index]).all():
                    for p in lm[f.index, 27:33]:
                        cv2.circle(img, (int(p[0]), int(p[1])), 4, (255, 255, 0), -1)
                x, y, w, h = cv2.boundingRect(m.astype(np.uint8))
                pad = 40
                img = img[max(y - pad, 0) : y + h + pad, max(x - pad, 0) : x + w + pad]
            img = cv2.resize(img, (int(img.shape[1] * 400 / img.shape[0]), 400))
            cv2.putText(
                img, f"{f.index} r={r}", (5, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 0), 2
            )
            tiles.append(img)
    rows.append(tiles)
w = max(sum(t.shape[1] for t in row) for row in rows)
out = np.zeros((800, w, 3), np.uint8)
for i, row in enumerate(rows):
    x = 0
    for t in row:
        out[i * 400 : (i + 1) * 400, x : x + t.shape[1]] = t
        x += t.shape[1]
cv2.imwrite(sys.argv[1], out)
