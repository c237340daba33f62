"""Masks of the shared clip under one [background] setting at several values, a row of
frames per value, cropped round the person (wall_shadow_strip.py, floor_reflection_strip.py
draw their figures with it): the mask in red, its outline in green, optionally MediaPipe's
foot landmarks (image landmarks 27-32) as cyan dots."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import cv2
import numpy as np

from mocapcam.background import BackgroundConfig, BackgroundSubtractor
from mocapcam.sources import VideoSource

VIDEO = "/work/shared/data/video/walk-side-wall.mp4"
TILE_H, PAD = 400, 40


def _tile(img: np.ndarray, sil, label: str, feet: np.ndarray | None) -> np.ndarray:
    img = img.copy()
    if sil.present:
        m = sil.mask > 0
        img[m] = (0.5 * img[m] + 0.5 * np.array([0, 0, 255])).astype(np.uint8)
        m8 = m.astype(np.uint8)
        cs, _ = cv2.findContours(m8, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (0, 255, 0), 2)
        if feet is not None and np.isfinite(feet).all():
            for p in feet:
                cv2.circle(img, (int(p[0]), int(p[1])), 4, (255, 255, 0), -1)
        x, y, w, h = cv2.boundingRect(m8)
        img = img[max(y - PAD, 0) : y + h + PAD, max(x - PAD, 0) : x + w + PAD]
    img = cv2.resize(img, (int(img.shape[1] * TILE_H / img.shape[0]), TILE_H))
    cv2.putText(img, label, (5, 25), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 0), 2)
    return img


def strip(
    out: str,
    key: str,
    values: Sequence[float],
    frames: Sequence[int],
    landmarks: np.ndarray | None = None,
    prime_every: int = 0,
) -> None:
    """Write the strip to out: a row per value of [background] key. Primed from every
    prime_every-th frame of the clip, or with 0 as `mocapcam run video` primes
    (`iter_sample_frames`). landmarks: (T, 33, 3) MediaPipe image landmarks or None."""
    want = set(frames)
    rows = []
    for v in values:
        sub = BackgroundSubtractor(dataclasses.replace(BackgroundConfig(), **{key: v}))
        src = VideoSource(VIDEO)
        if prime_every:
            sub.prime(list(src)[::prime_every])
        else:
            sub.prime(src.iter_sample_frames(sub.cfg.prime_frames))
        tiles = []
        for f in VideoSource(VIDEO):
            s = sub.apply(f)
            if f.index in want:
                feet = None if landmarks is None else landmarks[f.index, 27:33]
                tiles.append(_tile(f.image, s, f"{f.index} r={v}", feet))
        rows.append(tiles)
    w = max(sum(t.shape[1] for t in row) for row in rows)
    canvas = np.zeros((TILE_H * len(rows), w, 3), np.uint8)
    for i, row in enumerate(rows):
        x = 0
        for t in row:
            canvas[i * TILE_H : (i + 1) * TILE_H, x : x + t.shape[1]] = t
            x += t.shape[1]
    cv2.imwrite(out, canvas)
