"""The frame path's modes scored like `mocapcam eval` (issue 11.1: the one-row kernel row in
16-bit fixed point, kernels.refined_head_q).

`mocapcam eval` scores whole test sets through the batch path (RefinedMixture.estimate on
many rows: the float32 BLAS kernel row), which a frame never takes; this scores every test
row through the one-row path the pipeline takes (PoseModel.estimate_descriptors on one row:
kernels.refined_one) beside the batch path, with eval's Scorer: RMS joint-angle error (deg)
and mean 3D joint error (mm) of the density's top mode and of the best of its 4 modes.

    python docs/results/model_onerow_eval.py DATASET_DIR [MODEL]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mocapcam.evaluate import Scorer, dataset_splits
from mocapcam.model import PoseModel
from mocapcam.synth import load_dataset
from mocapcam.train import describe_dataset, descriptor_cache


def main(ds: Path, model_path: str | None = None) -> None:
    model = PoseModel.load(model_path)
    scorer = Scorer(model.pose_space)
    print("set      n   batch (float32 row): deg top/b4, mm top/b4   frame (16-bit row)   max|dH|")
    for split, label in dataset_splits(ds).items():
        d = load_dataset(ds / f"{split}.npz")
        cache = descriptor_cache(model.descriptor, ds / f"{split}.npz")
        Z = describe_dataset(model.descriptor, d.masks, len(d), cache=cache)
        x, j = d.x.astype(np.float64), d.joints_cam.astype(np.float64)
        batch = model.estimate_batch(Z)
        order = np.argsort(-batch.weights, axis=1, kind="stable")
        Hb = np.take_along_axis(batch.means, order[:, :, None], axis=1)
        Wb = np.take_along_axis(batch.weights, order, axis=1)
        ests = [model.estimate_descriptors(z[None])[0] for z in Z]
        Hf = np.stack([e.density.means for e in ests])
        Wf = np.stack([e.density.weights for e in ests])
        cols = []
        for H, W in ((Hb, Wb), (Hf, Wf)):
            r = scorer.score(H, W, x, j, True)
            cols.append(
                f"{r['rms_top']:6.2f} {r['rms_best']:6.2f} {r['mm_top']:6.1f} {r['mm_best']:6.1f}"
            )
        print(
            f"{label:4s} {len(d):5d}   {cols[0]:33s}   {cols[1]:26s}   {np.abs(Hb - Hf).max():.1e}"
        )


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2] if len(sys.argv) > 2 else None)
