"""Fitting: descriptors -> KPCA -> mixture of regressors (+ codebook and dynamics from mocap).

Three entry points, one per `mocapcam train` input:
- `train_from_mocap`: mocap folder -> synthetic dataset (synth.py) -> `train_from_dataset`;
- `train_from_dataset`: a `mocapcam synth` folder -> codebook, descriptors, model, dynamics;
- `train_from_descriptors`: precomputed (descriptors, poses) arrays of any kind.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from .config import Config, Interval, Options, Rule, validate
from .errors import InputError, ShapeError
from .model import REGRESSORS, PoseModel, PoseRegressor, atomic_savez, load_npz, make_regressor


@dataclass(frozen=True)
class TrainConfig:
    """[train]: end-to-end training.

    codebook_silhouettes: training silhouettes whose shape contexts feed the k-means codebook.
    dynamics_fps: frame rate the tracker dynamics are learned at (the video's usual rate).
    dynamics_views: random camera azimuths per mocap clip when encoding dynamics sequences.
    dataset_dir: where `train` (from mocap) renders its dataset ("" = a temporary folder).
    seed: seed of dataset rendering, codebook/negative sampling and dynamics views; the
      other stages have their own `seed` keys (CLI --seed sets every one).
    regressor: a model.REGRESSORS name: "refined" (default: kernel regressor + neighbour
      modes, mocapcam/refine.py, beyond the paper, [refine]) or "mixture" (the paper's KPCA
      + mixture of regressors, [kpca] and [mixture]).
    """

    codebook_silhouettes: int = 1500
    dynamics_fps: float = 30.0
    dynamics_views: int = 4
    dataset_dir: str = ""
    seed: int = 0
    regressor: str = "refined"

    constraints: ClassVar[dict[str, Rule]] = {
        "regressor": Options(*REGRESSORS),
        "codebook_silhouettes": Interval(10, 1_000_000),
        "dynamics_fps": Interval(1.0, 1000.0),
        "dynamics_views": Interval(1, 360),
        "seed": Interval(0, 2**63 - 1),
    }

    def __post_init__(self) -> None:
        validate(self)


def check_training_arrays(Z: Any, X: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    Z = np.asarray(Z, dtype=np.float64)
    X = np.asarray(X, dtype=np.float64)
    if Z.ndim != 2:
        raise ShapeError(f"descriptors must be an array of shape (N, D), got {Z.shape}")
    if X.ndim != 2 or X.shape[0] != Z.shape[0]:
        raise ShapeError(f"poses must be an array of shape ({Z.shape[0]}, P), got {X.shape}")
    if not np.all(np.isfinite(Z)) or np.any(Z < 0):
        raise ShapeError("descriptors must be finite non-negative histograms")
    if not np.all(np.isfinite(X)):
        raise ShapeError("poses must be finite")
    return Z, X


def negative_masks(
    rng: np.random.Generator, n: int, canvas: tuple[int, int] = (128, 96)
) -> list[NDArray[np.uint8]]:
    """Non-human foreground blobs for calibrating the presence probability: ellipses, boxes,
    random polygons, unions of discs and wide 'vehicle'/'animal' shapes, at random aspect."""
    import cv2

    h, w = canvas
    out = []
    for i in range(n):
        m = np.zeros((h, w), np.uint8)
        kind = i % 5
        c = (w / 2 + rng.uniform(-8, 8), h / 2 + rng.uniform(-8, 8))
        if kind == 0:
            axes = (int(rng.uniform(8, w * 0.45)), int(rng.uniform(8, h * 0.45)))
            cv2.ellipse(
                m, (int(c[0]), int(c[1])), axes, float(rng.uniform(0, 180)), 0, 360, 255, -1
            )
        elif kind == 1:
            box = cv2.boxPoints(
                (
                    (c[0], c[1]),
                    (rng.uniform(10, w * 0.9), rng.uniform(10, h * 0.9)),
                    float(rng.uniform(0, 90)),
                )
            )
            cv2.fillConvexPoly(m, box.astype(np.int32), 255)
        elif kind == 2:
            k = int(rng.integers(5, 12))
            ang = np.sort(rng.uniform(0, 2 * np.pi, k))
            r = rng.uniform(0.2, 0.45, k) * min(h, w)
            pts = np.stack([c[0] + r * np.cos(ang), c[1] + r * np.sin(ang) * h / w], 1)
            cv2.fillPoly(m, [pts.astype(np.int32)], 255)
        elif kind == 3:
            for _ in range(int(rng.integers(2, 6))):
                cv2.circle(
                    m,
                    (int(rng.uniform(w * 0.2, w * 0.8)), int(rng.uniform(h * 0.2, h * 0.8))),
                    int(rng.uniform(6, 22)),
                    255,
                    -1,
                )
        else:  # wide body on legs / wheels
            bw, bh = rng.uniform(0.5, 0.9) * w, rng.uniform(0.15, 0.35) * h
            cv2.rectangle(
                m,
                (int(c[0] - bw / 2), int(c[1] - bh / 2)),
                (int(c[0] + bw / 2), int(c[1] + bh / 2)),
                255,
                -1,
            )
            for x in np.linspace(c[0] - bw / 2.5, c[0] + bw / 2.5, int(rng.integers(2, 5))):
                cv2.rectangle(
                    m,
                    (int(x - 3), int(c[1])),
                    (int(x + 3), int(c[1] + rng.uniform(10, 35))),
                    255,
                    -1,
                )
        out.append(m)
    return out


FRAGMENTS = ("head_arms", "torso", "legs", "side", "head")


def fragment_masks(
    masks: list[NDArray[np.uint8]], rng: np.random.Generator, kinds: tuple[str, ...] = FRAGMENTS
) -> tuple[list[NDArray[np.uint8]], list[str]]:
    """Pieces of whole-person masks that are not a whole person (presence negatives): the
    head with the arms (top 25-40 % of the body), a torso piece (a band of 20-40 % of the
    height in the upper middle), the legs alone (bottom 35-50 %), a lengthwise side piece
    (30-45 % of the width) or the head alone (top 12-20 %); the largest blob of each.
    Returns the fragments (each with >= 30 foreground pixels) and their kinds."""
    import cv2

    out, names = [], []
    for i, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        if ys.size < 50:
            continue
        top, bot, left, right = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        h, w = bot - top, right - left
        kind = kinds[i % len(kinds)]
        keep = np.zeros_like(m)
        if kind == "head_arms":
            keep[top : top + int(h * rng.uniform(0.25, 0.4))] = 255
        elif kind == "torso":
            a = top + int(h * rng.uniform(0.15, 0.3))
            keep[a : a + int(h * rng.uniform(0.2, 0.4)), left + w // 5 : right - w // 5] = 255
        elif kind == "legs":
            keep[bot - int(h * rng.uniform(0.35, 0.5)) : bot] = 255
        elif kind == "side":
            cut = int(w * rng.uniform(0.3, 0.45))
            if rng.random() < 0.5:
                keep[:, left : left + cut] = 255
            else:
                keep[:, right - cut : right] = 255
        else:
            keep[top : top + int(h * rng.uniform(0.12, 0.2))] = 255
        piece = cv2.bitwise_and(m, keep)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(piece, connectivity=8)
        if n < 2:
            continue
        big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[big, cv2.CC_STAT_AREA] < 30:
            continue
        out.append(np.where(lab == big, 255, 0).astype(np.uint8))
        names.append(kind)
    return out, names


def border_cut_masks(
    masks: list[NDArray[np.uint8]], rng: np.random.Generator
) -> list[NDArray[np.uint8]]:
    """Whole people partly outside the picture (presence positives): 8-20 % of the body cut
    off at the bottom (feet), the top (head) or a side, as by an image border."""
    out = []
    for i, m in enumerate(masks):
        ys, xs = np.nonzero(m)
        if ys.size < 50:
            continue
        top, bot, left, right = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
        c = m.copy()
        f = rng.uniform(0.08, 0.2)
        side = i % 4
        if side == 0:
            c[bot - int((bot - top) * f) :] = 0
        elif side == 1:
            c[: top + int((bot - top) * f)] = 0
        elif side == 2:
            c[:, : left + int((right - left) * f)] = 0
        else:
            c[:, right - int((right - left) * f) :] = 0
        out.append(c)
    return out


def presence_negatives(
    descriptor: Any, masks_of: Any, n: int, canvas: tuple[int, int], rng: np.random.Generator
) -> NDArray[np.float64]:
    """Descriptors of non-people for calibrating presence: 500 non-human blobs, up to 1000
    fragments of the dataset's own masks (head and arms, torso pieces, legs, sides) and 300
    histograms no silhouette makes (ood_histograms: the presence classifier extrapolates,
    and without them the uniform histogram scored p(human) 0.996)."""
    pick = np.sort(rng.choice(n, size=min(n, 1000), replace=False))
    frags, _ = fragment_masks(list(masks_of(pick)), rng)
    Z = descriptor.transform_masks(negative_masks(rng, 500, canvas) + frags)
    return np.vstack([Z, ood_histograms(rng, 100, descriptor.dim)[:300]])


def ood_histograms(rng: np.random.Generator, n: int, dim: int) -> NDArray[np.float64]:
    """Histograms (1 + 3n, dim) far from any silhouette's: the uniform one, Dirichlet(1) and
    Dirichlet(0.3) draws, and the uniform one mixed half-and-half with a Dirichlet(1) draw."""
    u = np.full((1, dim), 1.0 / dim)
    d1 = rng.dirichlet(np.ones(dim), n)
    d3 = rng.dirichlet(0.3 * np.ones(dim), n)
    mix = 0.5 * u + 0.5 * rng.dirichlet(np.ones(dim), n)
    return np.vstack([u, d1, d3, mix])


def fit_regressor(
    Z: NDArray[Any],
    X: NDArray[Any],
    cfg: Config,
    seed: int,
    Z_negative: NDArray[Any] | None = None,
    groups: NDArray[Any] | None = None,
    error_fn: Any = None,
    kind: str | None = None,
) -> tuple[PoseRegressor, dict]:
    """The regressor named by cfg.train.regressor (or `kind`, see model.REGRESSORS) fitted
    on descriptors Z (N, D) and poses X (N, P), with the hints Z_negative (descriptors of
    non-human blobs, for presence), groups (clip of each row, for held-out-clip
    calibration) and error_fn(H, X) -> (M,) (which mode counts as correct).
    Returns (regressor, timings)."""
    kind = kind or cfg.train.regressor
    Z, X = check_training_arrays(Z, X)
    t0 = time.perf_counter()
    reg = make_regressor(kind, cfg).fit(
        Z, X, groups=groups, error_fn=error_fn, Z_negative=Z_negative
    )
    return reg, {f"{kind}_s": time.perf_counter() - t0}


def train_from_descriptors(path: str | Path, cfg: Config, seed: int = 0) -> PoseModel:
    """`mocapcam train --descriptors FILE.npz`: FILE holds `descriptors` (N, D), `poses` (N, P),
    optionally `pose_names` (P,)."""
    arrays = load_npz(path, "descriptor file")
    for key in ("descriptors", "poses"):
        if key not in arrays:
            raise InputError(
                f"{path}: missing array '{key}' (expected 'descriptors' (N, D) and 'poses' (N, P))"
            )
    Z, X = check_training_arrays(arrays["descriptors"], arrays["poses"])
    names = (
        tuple(str(s) for s in arrays["pose_names"])
        if "pose_names" in arrays
        else tuple(f"pose[{i}]" for i in range(X.shape[1]))
    )
    if len(names) != X.shape[1]:
        raise ShapeError(f"pose_names must have {X.shape[1]} entries, got {len(names)}")
    regressor, timing = fit_regressor(Z, X, cfg, seed)
    return PoseModel(
        regressor=regressor,
        pose_names=names,
        metadata={
            "config": cfg.to_dict(),
            "seed": seed,
            "regressor": cfg.train.regressor,
            "training_data": {
                "source": str(path),
                "n": int(Z.shape[0]),
                "descriptor_dim": int(Z.shape[1]),
                "pose_dim": int(X.shape[1]),
            },
            "timing": timing,
        },
    )


def describe_dataset(
    descriptor: Any,
    masks_of: Any,
    n: int,
    chunk: int = 2000,
    progress: bool = False,
    desc: str = "descriptors",
    cache: Path | None = None,
) -> NDArray[np.float64]:
    """Descriptors (n, D) of a dataset split, unpacking masks `chunk` at a time (in
    parallel, a wave of chunks per worker, under `batch.use_engine`). cache: an .npz to
    read them from when it holds n rows, else to write them to (see descriptor_cache)."""
    from tqdm import tqdm

    from .batch import engine_workers, parallel_map

    if cache is not None and cache.is_file():
        with np.load(cache, allow_pickle=False) as f:
            if f["descriptors"].shape == (n, descriptor.dim):
                return f["descriptors"]
    Z = np.empty((n, descriptor.dim))
    workers = engine_workers()
    if workers > 1:
        chunk = min(chunk, max(10, -(-n // (4 * workers))))  # a few chunks per worker
    spans = [slice(s, min(n, s + chunk)) for s in range(0, n, chunk)]
    with tqdm(total=n, desc=desc, unit="sil", disable=not progress) as bar:
        for w in range(0, len(spans), max(workers, 1)):
            wave = spans[w : w + max(workers, 1)]
            parts = parallel_map(_describe_masks, [(descriptor, masks_of(sl)) for sl in wave])
            for sl, z in zip(wave, parts):
                Z[sl] = z
                bar.update(sl.stop - sl.start)
    if cache is not None:
        atomic_savez(cache, {"descriptors": Z})
    return Z


def _describe_masks(item: tuple[Any, NDArray[np.uint8]]) -> NDArray[np.float64]:
    """One chunk's descriptors (a picklable task for `batch.parallel_map`)."""
    descriptor, masks = item
    return descriptor.transform_masks(masks)


def descriptor_cache(descriptor: Any, split_file: Path) -> Path:
    """Where the descriptors of a dataset split under this codebook are cached: beside the
    split, keyed by the codebook and the split file's size and time."""
    import hashlib

    h = hashlib.sha1()
    for a in descriptor.to_arrays("").values():
        h.update(np.ascontiguousarray(a).tobytes())
    st = split_file.stat()
    h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
    return split_file.parent / f".descriptors-{split_file.stem}-{h.hexdigest()[:12]}.npz"


def fit_dynamics(space: Any, clips: list[Path], cfg: Config, seed: int) -> Any:
    """Tracker dynamics from mocap: each clip resampled to the video rate and encoded as seen
    by `dynamics_views` cameras at random azimuths (the state holds the camera-frame pelvis
    orientation, so turning about the vertical is part of the learned motion)."""
    from .camera import camera_from_view
    from .dynamics import Dynamics
    from .motion import load_motion, resample

    rng = np.random.default_rng(seed + 7)
    seqs = []
    for path in clips:
        m = resample(load_motion(path), cfg.train.dynamics_fps)
        if m.n_frames < 4:
            continue
        for _ in range(cfg.train.dynamics_views):
            cam = camera_from_view(
                float(rng.uniform(0, 360)),
                float(rng.uniform(-5, 25)),
                4000.0,
                50.0,
                640,
                480,
                np.zeros(3),
            )
            seqs.append(space.encode(m, cam.R_cw))
    if not seqs:
        raise InputError("no mocap clip long enough to learn the tracker dynamics")
    return Dynamics.fit(seqs, fps=cfg.train.dynamics_fps, cfg=cfg.dynamics)


def train_from_dataset(
    dataset_dir: str | Path, cfg: Config, seed: int = 0, progress: bool = True
) -> PoseModel:
    """A `mocapcam synth` folder -> codebook, descriptors, KPCA, mixture, dynamics."""
    from .descriptor import ShapeContextDescriptor
    from .synth import load_dataset

    t0 = time.perf_counter()
    ds = load_dataset(Path(dataset_dir) / "train.npz")
    rng = np.random.default_rng(seed)
    n = len(ds)
    pick = np.sort(rng.choice(n, size=min(n, cfg.train.codebook_silhouettes), replace=False))
    descriptor = ShapeContextDescriptor(cfg.descriptor).fit(list(ds.masks(pick)))
    t1 = time.perf_counter()
    Z = describe_dataset(
        descriptor,
        ds.masks,
        n,
        progress=progress,
        desc="train: descriptors",
        cache=descriptor_cache(descriptor, Path(dataset_dir) / "train.npz"),
    )
    t2 = time.perf_counter()
    Zneg = presence_negatives(descriptor, ds.masks, n, ds.canvas, rng)
    regressor, timing = fit_regressor(
        Z,
        ds.x.astype(np.float64),
        cfg,
        seed,
        Zneg,
        groups=ds.clip,
        error_fn=angle_error_fn(ds.pose_space),
    )
    if cfg.refine.legs == "split" and hasattr(regressor, "fit_leg_orders"):
        regressor.fit_leg_orders(ds.pose_space)  # the memory rows' leg orders (refine.py)
    t3 = time.perf_counter()
    mocap_dir = Path(ds.metadata.get("mocap_dir", ""))
    clips = [mocap_dir / c for c in ds.metadata.get("clips", [])]
    clips = [c if c.suffix else _find_clip(mocap_dir, c.name) for c in clips]
    dynamics = fit_dynamics(ds.pose_space, [c for c in clips if c is not None], cfg, seed)
    t4 = time.perf_counter()
    timing.update(codebook_s=t1 - t0, descriptors_s=t2 - t1, dynamics_s=t4 - t3)
    return PoseModel(
        regressor=regressor,
        pose_names=pose_vector_names(ds.pose_space),
        descriptor=descriptor,
        pose_space=ds.pose_space,
        dynamics=dynamics,
        metadata={
            "config": cfg.to_dict(),
            "seed": seed,
            "regressor": cfg.train.regressor,
            "training_data": {
                "dataset": str(dataset_dir),
                "n": int(n),
                "characters": ds.metadata.get("characters"),
                "clips": len(ds.metadata.get("clips", [])),
                "mocap_dir": str(mocap_dir),
                "licence": ds.metadata.get("licence"),
            },
            "timing": timing,
        },
    )


def angle_error_fn(space: Any):
    """error_fn(H (M, P), X (M, P)) -> (M,) RMS joint-angle error in degrees (the eval metric)."""
    from .pose import rms_angle_error_deg

    return lambda H, X: rms_angle_error_deg(space.euler(H), space.euler(X))


def pose_vector_names(space: Any) -> tuple[str, ...]:
    """Names of the learning-representation dimensions: "<joint>.rot6d[i]"."""
    names = [
        space.skeleton.names[j] if isinstance(j, (int, np.integer)) else str(j)
        for j in space.body_joints
    ]
    return tuple(f"{n}.rot6d[{i}]" for n in names for i in range(6))


def _find_clip(folder: Path, stem: str) -> Path | None:
    for suffix in (".bvh", ".amc"):
        if (folder / f"{stem}{suffix}").is_file():
            return folder / f"{stem}{suffix}"
    return None


def train_from_mocap(
    mocap_dir: str | Path, cfg: Config, seed: int = 0, progress: bool = True
) -> PoseModel:
    """Mocap folder -> synthetic dataset (rendered into cfg.train.dataset_dir or a temporary
    folder) -> `train_from_dataset`."""
    import tempfile

    from .synth import build_dataset

    if cfg.train.dataset_dir:
        out = Path(cfg.train.dataset_dir)
        build_dataset(mocap_dir, out, cfg=cfg.synth, seed=seed, progress=progress)
        return train_from_dataset(out, cfg, seed, progress)
    with tempfile.TemporaryDirectory(prefix="mocapcam-train-") as tmp:
        build_dataset(mocap_dir, tmp, cfg=cfg.synth, seed=seed, progress=progress)
        return train_from_dataset(tmp, cfg, seed, progress)
