"""Descriptor speed and the effect of fewer contour points (issue 11, descriptor item).

    PYTHONPATH=. python docs/descriptor_speed.py DATASET_DIR [MODEL.npz]

Scores the (bundled) model on the dataset's test_a / test_b silhouettes with its codebook
and the descriptor at 300, 240 and 200 contour points (the model is not retrained, so
this bounds the change from below), and times transform_contour on video-scale contours
(CPU time per silhouette, min over repeats; compare ratios within one run).
"""

from __future__ import annotations

import dataclasses
import sys
import time

import cv2
import numpy as np

from mocapcam.descriptor import ShapeContextDescriptor, contour_from_mask
from mocapcam.evaluate import Scorer
from mocapcam.model import PoseModel
from mocapcam.synth import load_dataset


def with_points(base: ShapeContextDescriptor, n: int) -> ShapeContextDescriptor:
    d = ShapeContextDescriptor(dataclasses.replace(base.cfg, n_points=n))
    d._set(base.centres_, base.sigma_)
    return d


def main(dataset: str, model_path: str | None = None) -> None:
    m = PoseModel.load(model_path)
    base = m.descriptor
    print(f"{'set':<7}{'points':>7}{'mm top':>8}{'mm b4':>8}{'deg top':>9}{'deg b4':>8}")
    for split in ("test_a", "test_b"):
        ds = load_dataset(f"{dataset}/{split}.npz")
        masks = ds.masks()
        for n in (300, 240, 200):
            Z = with_points(base, n).transform_masks(masks)
            H, W = m.hypotheses(m.estimate_descriptors(Z), 4)
            r = Scorer(m.pose_space).score(
                H, W, ds.x.astype(float), ds.joints_cam.astype(float), False
            )
            print(
                f"{split:<7}{n:>7}{r['mm_top']:>8.1f}{r['mm_best']:>8.1f}"
                f"{r['rms_top']:>9.2f}{r['rms_best']:>8.2f}"
            )
    ds = load_dataset(f"{dataset}/test_a.npz")
    masks = ds.masks(np.arange(0, len(ds), 6))
    cons = [
        contour_from_mask(cv2.resize(x, (216, 288), interpolation=cv2.INTER_NEAREST)) for x in masks
    ]
    for n in (300, 200):
        d = with_points(base, n)
        best = min(_time(d, cons) for _ in range(7))
        print(f"transform_contour, {n} points: {1000 * best:.3f} ms CPU per silhouette")


def _time(d: ShapeContextDescriptor, cons: list) -> float:
    t = time.process_time()
    for c in cons:
        d.transform_contour(c)
    return (time.process_time() - t) / len(cons)


if __name__ == "__main__":
    main(*sys.argv[1:3])
