"""Presence that means "a whole person" (issue 10.5): the ROC of p(human) per source.

`python -m mocapcam.presence [--model M] [--conditions a,b] [--cache DIR]` renders the
background stage's condition suite (mocapcam.conditions.condition_masks, the stage as
`mocapcam run video` runs it) and scores the model's presence on:

- clean renders: the clips' ground-truth masks of frames with >= 95 % of the body in view;
- pipeline masks per condition: the stage's masks, split by their IoU with the truth into
  whole people (IoU >= 0.75, positives; a person partly outside the picture is whole when
  the visible part is), stage fragments (IoU < 0.4, e.g. a head and an arm: negatives) and
  the ambiguous rest (reported, not scored);
- fragments made from the whole pipeline masks (head and arms, a torso piece, legs, a side
  piece, the head; train.fragment_masks) and the same masks cut by an image border
  (train.border_cut_masks: positives, partial visibility at the border);
- non-human blobs (train.negative_masks) and out-of-distribution histograms that no
  silhouette makes (uniform, Dirichlet draws): negatives.

Per condition: ROC AUC of its positives against its negatives (plus the common blobs), the
rate above the tracker's `presence_on` threshold for each kind. Conditions marked
`held_out` by the suite, and those named in HELD_OUT here (not looked at while the presence
calibration was changed), are reported in a separate block.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: conditions not looked at while changing the presence calibration (reported apart)
HELD_OUT = (
    "grey-textured",
    "white",
    "wall-hue-plain",
    "shadows-wall-hue",
    "still-start",
    "turning-720p",
    "grey-720p",
)
WHOLE_IOU, FRAGMENT_IOU = 0.75, 0.4


def auc(pos: NDArray[np.float64], neg: NDArray[np.float64]) -> float:
    """ROC AUC = P(a positive scores above a negative), ties counted half (Mann-Whitney)."""
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    from scipy.stats import rankdata

    r = rankdata(np.concatenate([pos, neg]))
    return float((r[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def _iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    u = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / u) if u else 0.0


def condition_groups(
    clip: Any, rng: np.random.Generator, step: int = 3
) -> dict[str, list[NDArray[np.uint8]]]:
    """Masks (uint8 0/255) of one condition clip by kind (see the module docstring)."""
    from .train import border_cut_masks, fragment_masks

    groups: dict[str, list[NDArray[np.uint8]]] = {
        "clean render": [],
        "pipeline: whole": [],
        "pipeline: ambiguous": [],
        "pipeline: fragment": [],
    }
    for t in range(0, len(clip.truth), step):
        if clip.visible[t] >= 0.95 and clip.truth[t].any():
            groups["clean render"].append(clip.truth[t].astype(np.uint8) * 255)
        if not clip.detected[t] or not clip.presence[t]:
            continue
        iou = _iou(clip.pipeline[t], clip.truth[t])
        kind = "whole" if iou >= WHOLE_IOU else "fragment" if iou < FRAGMENT_IOU else "ambiguous"
        groups[f"pipeline: {kind}"].append(clip.pipeline[t].astype(np.uint8) * 255)
    whole = groups["pipeline: whole"]
    groups["pipeline, cut by a border"] = border_cut_masks(whole, rng)
    frags, kinds = fragment_masks(whole, rng)
    for f, k in zip(frags, kinds):
        groups.setdefault(f"pipeline fragment: {k}", []).append(f)
    return groups


POSITIVE = ("clean render", "pipeline: whole", "pipeline, cut by a border")
UNSCORED = ("pipeline: ambiguous",)


def presences(model: Any, masks: Sequence[NDArray[np.uint8]]) -> NDArray[np.float64]:
    """p(human) of each mask (masks without a usable contour are skipped)."""
    from .descriptor import contour_from_mask

    Z = [
        model.descriptor.describe_or_none(contour_from_mask(m))
        for m in masks  # a fragment can be tiny
    ]
    Z = [z for z in Z if z is not None]
    if not Z:
        return np.zeros(0)
    return model.estimate_batch(np.vstack(Z)).presence


def evaluate_presence(
    model: Any,
    mocap_dir: str | Path,
    names: Sequence[str] | None = None,
    cache: str | Path | None = None,
    seed: int = 0,
    threshold: float = 0.6,
) -> dict[str, Any]:
    """{condition: {kind: p-values}} plus the common negatives; see format_report."""
    from .conditions import CONDITIONS, condition_masks
    from .train import negative_masks, ood_histograms

    rng = np.random.default_rng(seed)
    conds = [c for c in CONDITIONS if names is None or c.name in names]
    out: dict[str, Any] = {"threshold": threshold, "conditions": {}, "held_out": []}
    for c in conds:
        clip = condition_masks(c, mocap_dir, cache=cache)
        groups = condition_groups(clip, rng)
        out["conditions"][c.name] = {k: presences(model, v) for k, v in groups.items()}
        if c.held_out or c.name in HELD_OUT:
            out["held_out"].append(c.name)
        print(f"presence: {c.name} done", file=sys.stderr)
    out["blobs"] = presences(model, negative_masks(rng, 300, (480, 640)))
    ood = ood_histograms(rng, 50, model.descriptor_dim)
    out["ood"] = model.estimate_batch(ood).presence
    out["uniform"] = float(out["ood"][0])
    return out


def _row(name: str, kinds: dict[str, NDArray], blobs: NDArray, thr: float) -> str:
    pos = np.concatenate([kinds[k] for k in POSITIVE if k in kinds])
    neg = np.concatenate(
        [v for k, v in kinds.items() if k not in POSITIVE and k not in UNSCORED] + [blobs]
    )
    frag = np.concatenate(
        [v for k, v in kinds.items() if k not in POSITIVE and k not in UNSCORED] or [np.zeros(0)]
    )

    def rate(v: NDArray) -> str:
        return f"{np.mean(v >= thr):6.2f}" if len(v) else "     -"

    cells = [rate(kinds.get(k, np.zeros(0))) for k in POSITIVE]
    return (
        f"{name:<20} {auc(pos, neg):6.3f} {auc(pos, frag):6.3f} {len(pos):5d} {len(frag):5d} "
        + " ".join(cells)
        + f" {rate(kinds.get('pipeline: ambiguous', np.zeros(0)))}"
        + f" {rate(kinds.get('pipeline: fragment', np.zeros(0)))} {rate(frag)}"
    )


def format_report(rep: dict[str, Any]) -> str:
    thr = rep["threshold"]
    hdr = (
        f"{'condition':<20} {'AUC':>6} {'AUCfr':>6} {'npos':>5} {'nneg':>5} {'clean':>6} "
        f"{'whole':>6} {'border':>6} {'ambig':>6} {'stgfr':>6} {'allfr':>6}"
    )
    lines = [
        "presence p(human) per source (issue 10.5): AUC = positives (clean renders, whole",
        "pipeline masks, the same cut by a border) vs negatives (fragments of the pipeline",
        "masks, the stage's own fragments with IoU < 0.4, non-human blobs); AUCfr = the same",
        f"without the blobs; then the fraction with p >= presence_on ({thr}) per kind:",
        "clean, whole, border-cut (positives), ambiguous (0.4 <= IoU < 0.75), stage",
        "fragments, all fragments (negatives).",
        "",
        hdr,
        "-" * len(hdr),
    ]
    conds = rep["conditions"]
    blobs = rep["blobs"]
    for title, names in (
        ("", [n for n in conds if n not in rep["held_out"]]),
        ("held out (not looked at while changing presence)", rep["held_out"]),
    ):
        if title and names:
            lines += ["", title]
        rows = [_row(n, conds[n], blobs, thr) for n in names]
        lines += rows
        if names:
            merged = {
                k: np.concatenate([conds[n].get(k, np.zeros(0)) for n in names])
                for k in {k for n in names for k in conds[n]}
            }
            lines.append(_row("  all of the above", merged, blobs, thr))
    ood = rep["ood"]
    lines += [
        "",
        (
            f"non-human blobs: {len(blobs)}, p >= {thr}: {np.mean(blobs >= thr):.3f}, "
            f"mean p {blobs.mean():.3f}"
        ),
        (
            f"out-of-distribution histograms: uniform p = {rep['uniform']:.3f}; {len(ood)} "
            f"(uniform, Dirichlet(1), Dirichlet(0.3), half uniform): p >= {thr}: "
            f"{np.mean(ood >= thr):.3f}, max p {ood.max():.3f}"
        ),
    ]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    from .model import PoseModel

    ap = argparse.ArgumentParser(prog="python -m mocapcam.presence", description=__doc__)
    ap.add_argument("--model", default=None, help="model .npz (default: bundled)")
    ap.add_argument(
        "--mocap",
        default="../shared/data/mocap/bandai-1",
        help="the Bandai folder (the suite's clips; default relative to the repository root)",
    )
    ap.add_argument("--conditions", default="", help="comma-separated names (default: all)")
    ap.add_argument("--cache", default=None, help="folder of rendered condition clips")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    model = PoseModel.load(a.model)
    names = [n for n in a.conditions.split(",") if n] or None
    rep = evaluate_presence(model, a.mocap, names, a.cache, a.seed)
    print(format_report(rep))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
