"""Clean-mask versus pipeline-mask test error (issue 10 item 3, "train as you test").

The same test poses are scored twice: from the clean rendered silhouette (what `mocapcam
eval` measures) and from the mask the background stage delivers on a rendered video of
them (what `mocapcam run` sees). The difference is the gap that training on clean renders
leaves; training data degraded like the stage's masks (mocapcam/augment.py, wider cameras
and bodies) should shrink it. `python -m mocapcam.gap` runs:

1. `train_variant`: a moderate dataset (`--max-train` rows) for each variant, "before"
   (the clean training data: 6 original characters, test cameras, no body jitter, no mask
   augmentation), "after" (the wider data of the defaults plus the mask augmentation) and
   optionally "after-noaug" (the defaults), and a model trained on each;
2. `test_clips`: synth-video clips of unseen characters walking held-out clips in several
   directions (rendered once, cached in the work folder);
3. `clip_contours`: per frame with the whole person in view, the clean mask's contour and
   the background stage's (`BackgroundSubtractor` over the video, as in the pipeline);
4. `score`: top-1 and best-of-4 3D joint error (mm) and RMS joint-angle error (deg) of each
   model on both, per character set; `format_gap` prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .config import Config, load_config

#: Test clips: held out of training (set B's style), walks in several directions.
GAP_CLIPS = (
    "dataset-1_walk_proud_001.bvh",
    "dataset-1_walk_proud_002.bvh",
    "dataset-1_walk-left_proud_001.bvh",
)
GAP_DIRECTIONS = (0.0, 135.0, -45.0)
#: The original six training characters (before this issue's wider set).
ORIGINAL_TRAIN = ("alex", "bea", "carl", "dana", "emil", "fay")


def variant_config(cfg: Config, variant: str, max_train: int, names: Sequence[str]) -> Config:
    """The synth config of one variant: "before" = clean renders of the original training
    characters with the test cameras; "after" = cfg's wider training data with the mask
    augmentation on; "after-noaug" = the same without it (the defaults)."""
    s = cfg.synth
    common: dict[str, Any] = {
        "max_test_a": 0,
        "max_test_b": 0,
        "max_test_d": 0,
        "max_test_e": 0,
        "cross_corpus_dir": "",
    }
    if variant == "before":
        synth = dataclasses.replace(
            s,
            characters=tuple(names),
            train_camera=s.camera,
            body_height_jitter=0.0,
            body_girth_jitter=0.0,
            augment=dataclasses.replace(s.augment, enabled=False),
            max_train=max_train,
            **common,
        )
    elif variant == "after-noaug":  # wider cameras, characters and bodies; clean masks
        synth = dataclasses.replace(
            s,
            characters=tuple(names),
            augment=dataclasses.replace(s.augment, enabled=False),
            max_train=max_train,
            **common,
        )
    else:  # "after": with the mask augmentation (off in the defaults)
        synth = dataclasses.replace(
            s,
            characters=tuple(names),
            augment=dataclasses.replace(s.augment, enabled=True),
            max_train=max_train,
            **common,
        )
    return dataclasses.replace(cfg, synth=synth)


def train_variant(
    mocap_dir: Path, work: Path, cfg: Config, variant: str, max_train: int, seed: int
) -> Any:
    """Phase 1: render the variant's training set into work/<variant>/ and train a model."""
    from .bodies import load_bodies
    from .synth import build_dataset
    from .train import train_from_dataset

    bodies = load_bodies()
    train = [b.name for b in bodies if b.split == "train"]
    test = [b.name for b in bodies if b.split == "test"]
    names = (list(ORIGINAL_TRAIN) if variant == "before" else train) + test
    vcfg = variant_config(cfg, variant, max_train, names)
    out = work / variant
    build_dataset(mocap_dir, out, cfg=vcfg.synth, seed=seed, progress=False)
    return train_from_dataset(out, vcfg, seed, progress=False)


def test_clips(
    mocap_dir: Path, work: Path, characters: Sequence[str], space: Any, seed: int
) -> list[tuple[Path, Path]]:
    """Phase 2: one synth-video clip per character (GAP_CLIPS in GAP_DIRECTIONS), cached."""
    from .synth import SynthVideoConfig, make_synth_video

    out = []
    for i, ch in enumerate(characters):
        mp4, npz = work / f"clip_{ch}.mp4", work / f"clip_{ch}.npz"
        if not (mp4.is_file() and npz.is_file()):
            vcfg = SynthVideoConfig(character=ch, directions=GAP_DIRECTIONS)
            paths = [mocap_dir / c for c in GAP_CLIPS]
            make_synth_video(paths, mp4, npz, cfg=vcfg, seed=seed + i, pose_space=space)
        out.append((mp4, npz))
    return out


def clip_contours(
    mp4: Path, npz: Path, full_view: float = 0.95
) -> tuple[list[NDArray], list[NDArray | None], dict[str, NDArray]]:
    """Phase 3: (clean contours, pipeline contours or None when the stage found nobody,
    truth arrays of those frames) for frames with >= full_view of the person in view."""
    from .background import BackgroundSubtractor
    from .descriptor import contour_from_mask
    from .sources import open_source

    with np.load(npz, allow_pickle=False) as z:
        truth = {k: z[k] for k in z.files}
    shape = tuple(int(v) for v in truth["mask_shape"])
    keep = truth["in_scene"] & (truth["visible_fraction"] >= full_view)
    sub = BackgroundSubtractor()
    clean: list[NDArray] = []
    pipe: list[NDArray | None] = []
    for t, frame in enumerate(open_source("video", mp4)):
        if t >= len(keep):
            break
        sil = sub.apply(frame.image)
        if not keep[t]:
            continue
        bits = np.unpackbits(truth["masks"][t], count=shape[0] * shape[1]).reshape(shape)
        clean.append(contour_from_mask(bits))
        pipe.append(sil.contour if sil.present else None)
    rows = np.flatnonzero(keep)[: len(clean)]
    sel = {k: truth[k][rows] for k in ("joints_cam", "channels", "R_eff", "in_scene")}
    sel.update(skeleton=truth["skeleton"])
    return clean, pipe, sel


def _scores(model: Any, contours: Sequence[NDArray], x: NDArray, j: NDArray) -> dict[str, float]:
    from .evaluate import Scorer

    Z = np.stack([model.descriptor.transform_contour(c) for c in contours])
    H, W = model.hypotheses(model.estimate_descriptors(Z), 4)
    r = Scorer(model.pose_space).score(H, W, x, j, probabilistic=False)
    return {k: r[k] for k in ("n", "mm_top", "mm_best", "rms_top", "rms_best")}


def score(model: Any, clips: Sequence[tuple[list, list, dict]]) -> dict[str, Any]:
    """Phase 4: the model's errors from clean and from pipeline masks on the same frames
    (those where the stage found the person), and the share of frames where it did not."""
    from .synth import truth_pose_vectors

    clean, pipe, xs, js, missed, total = [], [], [], [], 0, 0
    for c, p, truth in clips:
        x = truth_pose_vectors(truth, model.pose_space)
        for i in range(len(c)):
            total += 1
            if p[i] is None or len(p[i]) < model.descriptor.cfg.min_contour_points:
                missed += 1
                continue
            clean.append(c[i])
            pipe.append(p[i])
            xs.append(x[i])
            js.append(truth["joints_cam"][i])
    X, J = np.asarray(xs, float), np.asarray(js, float)
    return {
        "frames": total,
        "stage_missed": missed,
        "clean": _scores(model, clean, X, J),
        "pipeline": _scores(model, pipe, X, J),
    }


def evaluate_gap(
    mocap_dir: str | Path,
    work_dir: str | Path,
    *,
    cfg: Config | None = None,
    max_train: int = 4000,
    characters: Sequence[str] = ("gus", "hana"),
    variants: Sequence[str] = ("before", "after"),
    seed: int = 0,
    reuse_models: bool = False,
) -> dict[str, Any]:
    """The gap table's numbers: {variant: {"train_s", "scores": score(...)}} (see module).
    Each variant's model is saved as work_dir/<variant>/model.npz; reuse_models loads it
    from there instead of training again (e.g. to score other characters)."""
    from .model import PoseModel

    cfg = cfg or load_config()
    mocap_dir, work = Path(mocap_dir), Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"max_train": max_train, "characters": list(characters)}
    clips = None
    for v in variants:
        t0 = time.perf_counter()
        saved = work / v / "model.npz"
        if reuse_models and saved.is_file():
            model = PoseModel.load(saved)
        else:
            model = train_variant(mocap_dir, work, cfg, v, max_train, seed)
            model.save(saved)
        t1 = time.perf_counter()
        if clips is None:
            paths = test_clips(mocap_dir, work, characters, model.pose_space, seed)
            clips = [clip_contours(mp4, npz) for mp4, npz in paths]
        report[v] = {"train_s": t1 - t0, "scores": score(model, clips)}
    return report


def format_gap(report: dict[str, Any]) -> str:
    """The before/after table: clean vs pipeline top-1 / best-of-4, mm and deg, and gaps."""
    chars = ", ".join(report["characters"])
    title = f"clean-mask vs pipeline-mask test error, characters {chars}, "
    header = f"{'variant':<12}{'frames':>7}{'missed':>7}{'masks':>10}{'mm top':>8}{'mm b4':>7}"
    lines = [
        title + f"{report['max_train']} training rows",
        header + f"{'deg top':>8}{'deg b4':>7}",
    ]
    for v in [k for k in report if isinstance(report[k], dict) and "scores" in report[k]]:
        s = report[v]["scores"]
        for kind in ("clean", "pipeline"):
            r = s[kind]
            lines.append(
                f"{v:<12}{s['frames']:>7}{s['stage_missed']:>7}{kind:>10}{r['mm_top']:>8.1f}"
                f"{r['mm_best']:>7.1f}{r['rms_top']:>8.2f}{r['rms_best']:>7.2f}"
            )
        g_mm = s["pipeline"]["mm_top"] - s["clean"]["mm_top"]
        g_deg = s["pipeline"]["rms_top"] - s["clean"]["rms_top"]
        gap = f"{v:<12}{'gap (pipeline - clean, top-1)':>39}"
        lines.append(f"{gap}{g_mm:>8.1f}{'':>7}{g_deg:>8.2f}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """python -m mocapcam.gap [--mocap DIR] [--work DIR] [--max-train N] [--characters ...]"""
    from .cli import DEFAULT_MOCAP

    ap = argparse.ArgumentParser(prog="python -m mocapcam.gap", description=__doc__.split("\n")[0])
    ap.add_argument("--mocap", type=Path, default=DEFAULT_MOCAP)
    ap.add_argument("--work", type=Path, default=Path(".cache") / "gap")
    ap.add_argument("--max-train", type=int, default=4000)
    ap.add_argument("--characters", default="gus,hana")
    ap.add_argument("--variants", default="before,after")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the report as JSON")
    ap.add_argument("--reuse-models", action="store_true", help="load work/<variant>/model.npz")
    a = ap.parse_args(argv)
    rep = evaluate_gap(
        a.mocap,
        a.work,
        max_train=a.max_train,
        characters=a.characters.split(","),
        variants=a.variants.split(","),
        seed=a.seed,
        reuse_models=a.reuse_models,
    )
    print(format_gap(rep))
    if a.json:
        a.json.write_text(json.dumps(rep, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
