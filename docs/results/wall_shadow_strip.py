"""The shared clip's masks with the faint wall-shadow rule off (top row,
`weak_shadow_ratio = 0`) and on (bottom row, the default 0.85), cropped round the person:
    python docs/results/wall_shadow_strip.py OUT.png 80 140 200 260 320
(docs/figures/wall_shadow_real.jpg is that strip at 0.75 scale)."""

import dataclasses
import sys

import cv2
import numpy as np

from mocapcam.background import BackgroundConfig, BackgroundSubtractor
from mocapcam.sources import VideoSource

V = "/work/shared/data/video/walk-side-wall.mp4"
want = [int(a) for a in sys.argv[2:]]
frames = list(VideoSource(V))
imgs = {f.index: f.image for f in frames if f.index in want}
rows = []
for r in (0.0, 0.85):
    sub = BackgroundSubtractor(dataclasses.replace(BackgroundConfig(), weak_shadow_ratio=r))
    fr = list(VideoSource(V))
    sub.prime(fr[::3])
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
