"""Train as you test (issue 10 item 3): training silhouettes that look like the background
stage's output on video, not like clean renders.

Two halves:

* **measure** (`mask_errors`, `summarise_errors`, `measure_video`): compare the background
  stage's masks on a rendered clip with the clip's ground-truth masks, in the person's own
  frame (lengths as fractions of the true silhouette's height H): boundary offset (dilated
  > 0 / eroded < 0) and its roughness, cut feet / head, missing chunks (holes at the
  boundary, same-colour regions lost), extra chunks (shadow remnants, background bits),
  filled concavities (merged legs, an arm merged with the body), IoU.
* **augment** (`AugmentConfig`, `augment_masks`): a seeded random degradation of canvas
  masks with those statistics, applied to the training rows by `synth.build_dataset`:

  1. boundary: the mask's signed distance plus an offset (dilate / erode), a smooth
     random field (wobbly boundary) and a Gaussian blur before thresholding (rounded
     corners), in units of H;
  2. merged concavities: a closing with a random elliptic kernel (legs merged, arm to body);
  3. shadow remnant: a flat ellipse at the feet; same-colour losses: the head (top rows),
     elongated pieces of the legs, the lower legs (bottom rows); missing / extra chunks:
     discs removed at / added on the boundary;
  4. partial visibility at the image border: a straight cut along one image axis;
  5. the largest component with its holes filled (what the background stage keeps).

The default parameters are the measured statistics of the background stage on rendered
clips of training characters (docs/results/mask_errors.json, `python -m mocapcam.augment`);
`[synth.augment] enabled` is false by default (docs/results/gap.txt: at 4,000 rows it did
not pay on the pipeline masks).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from .config import Each, Interval, Rule, validate
from .errors import InputError, ShapeError

__all__ = [
    "AugmentConfig",
    "augment_mask",
    "augment_masks",
    "mask_errors",
    "measure_video",
    "refit_canvas",
    "summarise_errors",
]

#: Chunks smaller than this (fraction of H^2) are boundary noise, not chunks.
MIN_CHUNK = 0.0015


# --------------------------------------------------------------------------------------
# measuring the background stage's errors
# --------------------------------------------------------------------------------------


def _signed_distance(mask: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Signed Euclidean distance (px) to the boundary of a 0/255 mask: > 0 inside."""
    inside = cv2.distanceTransform((mask > 0).astype(np.uint8), cv2.DIST_L2, 5)
    outside = cv2.distanceTransform((mask == 0).astype(np.uint8), cv2.DIST_L2, 5)
    return inside - outside


def _chunks(diff: NDArray[np.bool_], H: float) -> list[tuple[float, float]]:
    """Connected pieces of `diff` after a small opening: (area / H^2, centre height 0..1)."""
    k = max(3, round(0.012 * H) | 1)
    opened = cv2.morphologyEx(diff.astype(np.uint8), cv2.MORPH_OPEN, np.ones((k, k), np.uint8))
    n, _, stats, cent = cv2.connectedComponentsWithStats(opened, connectivity=8)
    out = []
    for i in range(1, n):
        a = stats[i, cv2.CC_STAT_AREA] / H**2
        if a >= MIN_CHUNK:
            out.append((float(a), float(cent[i, 1])))
    return out


def mask_errors(truth: NDArray, pred: NDArray) -> dict[str, Any]:
    """Errors of one predicted mask against its truth (both (h, w), nonzero = person).

    Returns (lengths as fractions of the truth's height H): iou; offset (median signed
    distance of the predicted boundary to the true one, > 0 = dilated) and roughness (its
    robust spread); feet_cut / head_cut (true bottom / top row minus the predicted one,
    > 0 = cut); missing / extra (pixel fractions of the true area); missing_chunks /
    extra_chunks ([(area / H^2, centre height from the top, 0..1)]); concavity_fill (share
    of the true silhouette's concavities, its closing by 0.1 H minus itself, that the
    prediction fills). An empty prediction gives {"empty": True}.
    """
    t = (np.asarray(truth) > 0).astype(np.uint8) * 255
    p = (np.asarray(pred) > 0).astype(np.uint8) * 255
    if t.shape != p.shape or t.ndim != 2:
        raise ShapeError(
            f"truth and pred must be (h, w) masks of one shape, got {t.shape}, {p.shape}"
        )
    ys, xs = np.nonzero(t)
    if len(ys) == 0:
        raise ShapeError("mask_errors: the true mask is empty")
    H = float(ys.max() - ys.min() + 1)
    pys, pxs = np.nonzero(p)
    if len(pys) == 0:
        return {"empty": True, "iou": 0.0}
    pad = int(0.2 * H) + 4
    y0, y1 = max(0, min(ys.min(), pys.min()) - pad), max(ys.max(), pys.max()) + pad + 1
    x0, x1 = max(0, min(xs.min(), pxs.min()) - pad), max(xs.max(), pxs.max()) + pad + 1
    t, p = t[y0:y1, x0:x1], p[y0:y1, x0:x1]
    tb, pb = t > 0, p > 0
    sd = _signed_distance(t)
    cont, _ = cv2.findContours(p, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = max(cont, key=len)[:, 0, :]
    # > 0: predicted boundary outside the truth; inside pixels have sd 1, 2, ... from the
    # true boundary pixels inwards, outside ones -1, -2, ...
    v = sd[pts[:, 1], pts[:, 0]]
    d = np.where(v > 0, 1.0 - v, -v) / H
    med = float(np.median(d))
    k = max(3, int(0.1 * H) | 1)
    closed = cv2.morphologyEx(
        t, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    )
    concave = (closed > 0) & ~tb
    area = float(tb.sum())
    y_top = float(ys.min() - y0)

    def rel(c: list[tuple[float, float]]) -> list[tuple[float, float]]:
        return [(a, (cy - y_top) / H) for a, cy in c]

    return {
        "empty": False,
        "iou": float((tb & pb).sum() / (tb | pb).sum()),
        "offset": med,
        "roughness": float(1.4826 * np.median(np.abs(d - med))),
        "feet_cut": float(ys.max() - pys.max()) / H,
        "head_cut": float(pys.min() - ys.min()) / H,
        "missing": float((tb & ~pb).sum() / area),
        "extra": float((pb & ~tb).sum() / area),
        "missing_chunks": rel(_chunks(tb & ~pb, H)),
        "extra_chunks": rel(_chunks(pb & ~tb, H)),
        "concavity_fill": float((concave & pb).sum() / concave.sum()) if concave.any() else 0.0,
    }


def summarise_errors(errors: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Statistics over frames of `mask_errors` results: mean / percentiles per measure,
    rates and sizes of chunks (per frame), and where they sit (bottom band = feet)."""
    ok = [e for e in errors if not e.get("empty")]
    out: dict[str, Any] = {"frames": len(errors), "empty_rate": 1 - len(ok) / max(len(errors), 1)}
    for key in ("iou", "offset", "roughness", "feet_cut", "head_cut", "missing", "extra",
                "concavity_fill"):  # fmt: skip
        v = np.array([e[key] for e in ok])
        if len(v):
            out[key] = {
                "mean": float(v.mean()),
                "std": float(v.std()),
                "p10": float(np.percentile(v, 10)),
                "p50": float(np.percentile(v, 50)),
                "p90": float(np.percentile(v, 90)),
            }
    for key in ("missing_chunks", "extra_chunks"):
        ch = [c for e in ok for c in e[key]]
        a = np.array([c[0] for c in ch])
        h = np.array([c[1] for c in ch])
        out[key] = {
            "per_frame": len(ch) / max(len(ok), 1),
            "radius_p50": float(np.sqrt(np.median(a) / np.pi)) if len(a) else 0.0,
            "radius_p90": float(np.sqrt(np.percentile(a, 90) / np.pi)) if len(a) else 0.0,
            "share_in_feet_band": float(np.mean(h > 0.85)) if len(h) else 0.0,
        }
    for key in ("feet_cut", "head_cut"):
        v = np.array([e[key] for e in ok])
        out[f"{key}_rate"] = float(np.mean(v > 0.02)) if len(v) else 0.0
    return out


def measure_video(
    video: str | Path, truth_npz: str | Path, full_view: float = 0.95, bg_cfg: Any = None
) -> list[dict[str, Any]]:
    """`mask_errors` of the background stage on every frame of a synth-video clip where at
    least `full_view` of the person is in the picture (truth npz with stored masks)."""
    from .background import BackgroundSubtractor
    from .conditions import silhouette_full_mask  # moved out of the stage module (issue 13)
    from .sources import open_source

    with np.load(truth_npz, allow_pickle=False) as z:
        if "masks" not in z.files:
            raise InputError(f"{truth_npz}: no stored masks (make it with store_masks = true)")
        shape = tuple(int(v) for v in z["mask_shape"])
        packed, vis = z["masks"], z["visible_fraction"]
    sub = BackgroundSubtractor(bg_cfg)
    out = []
    for t, frame in enumerate(open_source("video", Path(video))):
        if t >= len(vis):
            break
        sil = sub.apply(frame.image)
        if vis[t] < full_view:
            continue
        bits = np.unpackbits(packed[t], count=shape[0] * shape[1]).reshape(shape)
        out.append(mask_errors(bits, silhouette_full_mask(sil, shape)))
    return out


def video_truth_masks(truth_npz: str | Path, full_view: float = 0.95) -> list[NDArray]:
    """The ground-truth masks (h, w) uint8 of a synth-video truth file, frames >= full_view."""
    with np.load(truth_npz, allow_pickle=False) as z:
        shape = tuple(int(v) for v in z["mask_shape"])
        keep = np.flatnonzero(z["visible_fraction"] >= full_view)
        bits = np.unpackbits(z["masks"][keep], axis=1, count=shape[0] * shape[1])
    return list(bits.reshape(-1, *shape) * np.uint8(255))


def augmented_errors(
    truth: Sequence[NDArray],
    cfg: AugmentConfig,
    rng: np.random.Generator,
    canvas: tuple[int, int] = (128, 96),
) -> list[dict[str, Any]]:
    """`mask_errors` of augment_mask(true mask on the canvas) against that canvas mask: the
    statistics the augmentation produces, to compare with the stage's (calibration)."""
    out = []
    for t in truth:
        if not np.any(t):
            continue
        c = refit_canvas(t, canvas)
        out.append(mask_errors(c, augment_mask(c, rng, replace(cfg, probability=1.0))))
    return out


def measure_masks(pairs: Sequence[tuple[NDArray, NDArray]]) -> list[dict[str, Any]]:
    """`mask_errors` of (truth, pipeline) mask pairs (e.g. from mocapcam.conditions)."""
    return [mask_errors(t, p) for t, p in pairs if np.any(t)]


# --------------------------------------------------------------------------------------
# augmenting training masks
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AugmentConfig:
    """[synth.augment]: degrade training silhouettes like the background stage does.

    enabled: off by default: at 4,000 training rows it narrowed the clean-to-pipeline gap
    but did not lower the pipeline error (docs/results/gap.txt); the wider cameras,
    characters and bodies did. Lengths are fractions of the silhouette's height H.
    probability: share of training rows
    degraded (the others stay clean). Boundary: offset_mean / offset_std, dilation (> 0) or
    erosion, normal per mask; roughness: std of a smooth random boundary displacement with
    correlation length roughness_scale; blur_max: boundary blur sigma, uniform in
    [0, blur_max]. concavity_prob: chance of a closing with a kernel of diameter uniform in
    concavity_size (legs merged, an arm merged with the body). Same-colour losses (skin on
    a skin-coloured wall, grey trousers on a grey floor): head_cut_prob / head_cut: the top
    rows removed, uniform in head_cut (the head, raised hands); leg_loss_rate: mean number
    (Poisson) of elongated pieces removed from the lower body (centre between 45 % and 90 %
    of the height), half-widths uniform in leg_loss_size, 1-3x as tall; feet_cut_prob /
    feet_cut: the bottom rows removed. Extras: shadow_prob / shadow_size: a flat ellipse at
    the feet, half-width up to shadow_size; missing_rate / extra_rate: mean number of
    boundary discs removed / added anywhere, radius uniform in chunk_radius. border_prob /
    border_max: a straight cut along one image axis (a person partly outside the picture),
    up to border_max of the body's extent (bottom and sides more often than the top).
    """

    enabled: bool = False
    probability: float = 0.8
    offset_mean: float = 0.0
    offset_std: float = 0.003
    roughness: float = 0.004
    roughness_scale: float = 0.04
    blur_max: float = 0.01
    concavity_prob: float = 0.6
    concavity_size: tuple[float, float] = (0.03, 0.1)
    head_cut_prob: float = 0.3
    head_cut: tuple[float, float] = (0.04, 0.16)
    leg_loss_rate: float = 1.2
    leg_loss_size: tuple[float, float] = (0.015, 0.05)
    feet_cut_prob: float = 0.04
    feet_cut: tuple[float, float] = (0.02, 0.4)
    shadow_prob: float = 0.05
    shadow_size: float = 0.25
    missing_rate: float = 0.2
    extra_rate: float = 0.25
    chunk_radius: tuple[float, float] = (0.02, 0.08)
    border_prob: float = 0.1
    border_max: float = 0.35

    constraints: ClassVar[dict[str, Rule]] = {
        **dict.fromkeys(
            ("probability", "concavity_prob", "head_cut_prob", "feet_cut_prob", "shadow_prob"),
            Interval(0.0, 1.0),
        ),
        "border_prob": Interval(0.0, 1.0),
        "offset_mean": Interval(-0.1, 0.1),
        # fractions of the silhouette's height
        **dict.fromkeys(("offset_std", "roughness", "blur_max", "shadow_size"), Interval(0.0, 0.5)),
        "roughness_scale": Interval(0.005, 1.0),
        # pieces per mask
        **dict.fromkeys(("missing_rate", "extra_rate", "leg_loss_rate"), Interval(0.0, 10.0)),
        # (low, high) fractions of the height
        **dict.fromkeys(
            ("concavity_size", "chunk_radius", "head_cut", "leg_loss_size", "feet_cut"),
            Each(Interval(0.0, 0.5), increasing=True),
        ),
        "border_max": Interval(0.0, 0.8, "left"),
    }

    def __post_init__(self) -> None:
        validate(self)


def refit_canvas(
    mask: NDArray[np.uint8], canvas: tuple[int, int], fill: float = 0.94
) -> NDArray[np.uint8]:
    """A mask's bounding box scaled uniformly to fill `fill` of `canvas` (h, w) and centred,
    like `render.render_silhouettes_canvas`; returns (h, w) uint8 0/255."""
    hc, wc = canvas
    x, y, w, h = cv2.boundingRect((mask > 0).astype(np.uint8))
    out = np.zeros((hc, wc), np.uint8)
    if w == 0 or h == 0:
        return out
    s = fill * min(hc / h, wc / w)
    M = np.array([[s, 0, 0.5 * (wc - s * w) - s * x], [0, s, 0.5 * (hc - s * h) - s * y]])
    warped = cv2.warpAffine(mask.astype(np.float32), M, (wc, hc), flags=cv2.INTER_AREA)
    out[warped > 127.5] = 255
    return out


def _largest_filled(m: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The largest 8-connected component of a 0/255 mask with its holes filled."""
    cont, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros_like(m)
    if cont:
        cv2.drawContours(out, [max(cont, key=cv2.contourArea)], -1, 255, -1)
    return out


def _boundary(m: NDArray[np.uint8], H: float, cfg: AugmentConfig, rng: np.random.Generator):
    """Phase 1: offset + smooth random field + blur on the signed distance."""
    sd = _signed_distance(m)
    field = sd + np.float32(rng.normal(cfg.offset_mean, cfg.offset_std) * H)
    if cfg.roughness > 0:
        s = max(1.0, cfg.roughness_scale * H)
        noise = cv2.GaussianBlur(rng.standard_normal(m.shape).astype(np.float32), (0, 0), s)
        noise *= np.float32(cfg.roughness * H / max(float(noise.std()), 1e-6))
        field += noise
    out = (field > 0).astype(np.uint8) * 255
    blur = rng.uniform(0.0, cfg.blur_max) * H
    if blur >= 0.5:
        out = (cv2.GaussianBlur(out, (0, 0), blur) > 127).astype(np.uint8) * 255
    return out


def _disc_on_boundary(
    m: NDArray[np.uint8], H: float, cfg: AugmentConfig, rng: np.random.Generator, value: int
) -> None:
    """Phase 3: a disc of radius in chunk_radius at a random boundary point, set to value."""
    cont, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not cont:
        return
    pts = max(cont, key=len)[:, 0, :]
    x, y = pts[rng.integers(len(pts))]
    r = max(1, round(rng.uniform(*cfg.chunk_radius) * H))
    cv2.circle(m, (int(x), int(y)), r, value, -1)


def _same_colour_losses(
    m: NDArray[np.uint8], box: tuple[int, int, int, int], cfg: AugmentConfig, rng
) -> None:
    """Phase 3: parts lost where they look like the background: the head (top rows),
    pieces of the legs, the lower legs (bottom rows)."""
    _, y, _, h = box
    if rng.random() < cfg.head_cut_prob:
        m[: int(y + h * rng.uniform(*cfg.head_cut))] = 0
    for _ in range(rng.poisson(cfg.leg_loss_rate)):
        ys, xs = np.nonzero(m[int(y + 0.45 * h) : int(y + 0.9 * h)])
        if len(ys) == 0:
            break
        i = rng.integers(len(ys))
        a = max(1, round(rng.uniform(*cfg.leg_loss_size) * h))
        b = max(1, round(a * rng.uniform(1.0, 3.0)))
        centre = (int(xs[i]), int(ys[i] + y + 0.45 * h))
        cv2.ellipse(m, centre, (a, b), float(rng.uniform(-20, 20)), 0, 360, 0, -1)
    if rng.random() < cfg.feet_cut_prob:
        m[int(y + h * (1 - rng.uniform(*cfg.feet_cut))) :] = 0


def _feet(m: NDArray[np.uint8], box: tuple[int, int, int, int], cfg: AugmentConfig, rng):
    """Phase 3: a shadow remnant at the feet."""
    x, y, w, h = box
    if rng.random() < cfg.shadow_prob:
        foot = np.flatnonzero(m[min(y + h - 1, m.shape[0] - 1)])
        cx = float(foot.mean()) if len(foot) else x + w / 2
        a = max(2, int(rng.uniform(0.3, 1.0) * cfg.shadow_size * h))
        b = max(1, int(rng.uniform(0.015, 0.04) * h))
        cx += rng.choice([-1, 1]) * rng.uniform(0.3, 1.0) * a
        cv2.ellipse(m, (int(cx), int(y + h - b)), (a, b), 0, 0, 360, 255, -1)


def _border_cut(m: NDArray[np.uint8], box, cfg: AugmentConfig, rng) -> None:
    """Phase 4: the person partly outside the picture, cut along one image axis."""
    x, y, w, h = box
    side = rng.choice(4, p=[0.45, 0.25, 0.25, 0.05])  # bottom, left, right, top
    f = rng.uniform(0.05, cfg.border_max)
    if side == 0:
        m[int(y + h * (1 - f)) :] = 0
    elif side == 1:
        m[:, : int(x + w * f)] = 0
    elif side == 2:
        m[:, int(x + w * (1 - f)) :] = 0
    else:
        m[: int(y + h * f)] = 0


def augment_mask(
    mask: NDArray[np.uint8], rng: np.random.Generator, cfg: AugmentConfig = AugmentConfig()
) -> NDArray[np.uint8]:
    """One canvas mask (h, w) degraded like a background-stage mask (module docstring);
    returns (h, w) uint8 0/255 in the same placement (not re-fitted: the descriptor is
    translation and scale invariant). An empty mask, or one that would vanish, is returned
    as is."""
    m0 = (np.asarray(mask) > 0).astype(np.uint8) * 255
    if not m0.any():
        return m0
    hc, wc = m0.shape
    pad = hc // 3
    m = cv2.copyMakeBorder(m0, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    box = cv2.boundingRect(m)
    H = float(box[3])
    m = _boundary(m, H, cfg, rng)
    if rng.random() < cfg.concavity_prob:
        k = max(3, int(rng.uniform(*cfg.concavity_size) * H) | 1)
        m = cv2.morphologyEx(
            m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
        )
    _feet(m, box, cfg, rng)
    _same_colour_losses(m, box, cfg, rng)
    for value, rate in ((0, cfg.missing_rate), (255, cfg.extra_rate)):
        for _ in range(rng.poisson(rate)):
            _disc_on_boundary(m, H, cfg, rng, value)
    if rng.random() < cfg.border_prob:
        _border_cut(m, box, cfg, rng)
    m = _largest_filled(m)[pad : pad + hc, pad : pad + wc]
    return m if m.any() else m0


def augment_masks(
    masks: NDArray[np.uint8], rng: np.random.Generator, cfg: AugmentConfig = AugmentConfig()
) -> tuple[NDArray[np.uint8], NDArray[np.bool_]]:
    """Degrade a share cfg.probability of canvas masks (N, h, w); returns (masks (N, h, w)
    uint8 0/255, augmented (N,) bool). Same rng state, same result."""
    m = np.asarray(masks)
    if m.ndim != 3:
        raise ShapeError(f"masks must be an array of shape (N, h, w), got {m.shape}")
    out = m.copy()
    picked = rng.random(len(m)) < cfg.probability if cfg.enabled else np.zeros(len(m), bool)
    seeds = rng.integers(0, 2**63 - 1, size=len(m))
    for i in np.flatnonzero(picked):
        out[i] = augment_mask(m[i], np.random.default_rng(int(seeds[i])), cfg)
    return out, picked


def _main(argv: Sequence[str]) -> int:
    """python -m mocapcam.augment CLIP.mp4 [...]: the stage's error statistics (truth npz
    beside each clip) and those of the default augmentation applied to the true masks, as
    JSON."""
    if not argv:
        print("usage: python -m mocapcam.augment CLIP.mp4 [CLIP.mp4 ...]", file=sys.stderr)
        return 2
    errs, truth = [], []
    for v in argv:
        e = measure_video(v, Path(v).with_suffix(".npz"))
        print(f"{v}: {len(e)} frames", file=sys.stderr)
        errs += e
        truth += video_truth_masks(Path(v).with_suffix(".npz"))
    aug = augmented_errors(truth, AugmentConfig(), np.random.default_rng(0))
    report = {"background_stage": summarise_errors(errs), "augmentation": summarise_errors(aug)}
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))


def config_dict(cfg: AugmentConfig) -> dict[str, Any]:
    """The config as a plain dict (for metadata)."""
    return asdict(cfg)
