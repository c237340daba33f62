"""Synthetic training/test sets (`mocapcam synth`) and tracking videos (`mocapcam synth-video`).

Paper §1 / Fig. 1 and Fig. 4: silhouettes synthesised from real motion-capture poses on
several body models, with a train set, test set A (characters never used in training),
test set B (trained characters, motion clips never used in training) and C (a subset of
the training set). Fig. 7-8: a sequence in which the subject leaves the field of view
several times. The on-disk formats are documented in docs/DATASET.md.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from . import __version__
from .augment import AugmentConfig, augment_masks
from .bodies import BodyModel, jitter_body, load_bodies, select_bodies
from .camera import Camera, CameraConfig, camera_from_view, sample_camera
from .config import CONFIG_DIR, Each, Interval, Rule, check, to_dict, validate
from .errors import InputError, ModelError
from .motion import Motion, Skeleton, list_motion_files, load_motion, resample
from .pose import PoseSpace
from .render import (
    RenderConfig,
    as_layout,
    body_primitives,
    render_person,
    render_silhouette,
    render_silhouettes_canvas,
)

DATASET_FORMAT = 1
VIDEO_TRUTH_FORMAT = 1
SPLITS = ("train", "test_a", "test_b", "c")
#: Optional splits, written when their inputs exist: D (cross-corpus motion, test
#: characters) and E (held-out characters, split = "holdout" in configs/bodies).
OPTIONAL_SPLITS = ("test_d", "test_e")
#: Nominal standing height (mm) of a height_scale = 1 character, for framing cameras.
NOMINAL_HEIGHT_MM = 1750.0
LICENCE_NOTE = (
    "Poses from the mocap files given; Bandai-Namco-Research-Motiondataset-1 is "
    "CC BY-NC 4.0 (non-commercial), and so is anything trained on it."
)


@dataclass(frozen=True)
class SynthConfig:
    """What `mocapcam synth` renders.

    fps: common frame rate every clip is resampled to; frame_step: keep every k-th frame.
    views_per_frame: random cameras per kept frame, each with a character drawn from the
    split's pool. characters: names to use (empty = all in configs/bodies); training uses
    the split="train" ones, test A the split="test" ones. held_out_clips: fnmatch patterns on
    file stems of clips kept out of training (test B). c_fraction: share of the training
    rows copied into set C. max_*: caps on rows per split (frames are subsampled evenly).
    canvas: (height, width) of the stored silhouette canvas.
    cross_corpus_dir: mocap folder of another corpus for set D (relative paths are taken
    from the mocap folder; "" or a missing folder = no set D): its clips are retargeted to
    the training skeleton (mocapcam/retarget.py) and rendered with the test characters,
    every cross_frame_step-th frame. Set E renders the split = "holdout" characters on the
    training clips (like A); no holdout character, no set E.
    Training rows only (issue 10 item 3, train as you test): cameras from `train_camera`
    (its image size is `camera`'s)
    (wider heights, tilts, focal lengths, roll, off-centre; the test sets keep `camera`),
    each training character varied per clip (height_scale times U(1 +- body_height_jitter),
    torso and limb radii times U(1 +- body_girth_jitter)), and silhouettes degraded like
    the background stage's masks by `augment` (mocapcam/augment.py).
    """

    fps: float = 30.0
    frame_step: int = 4
    views_per_frame: int = 2
    characters: tuple[str, ...] = ()
    held_out_clips: tuple[str, ...] = ("*_proud_*", "*_18")
    c_fraction: float = 0.05
    max_train: int = 20000
    max_test_a: int = 1200
    max_test_b: int = 1200
    cross_corpus_dir: str = "../cmu"
    cross_frame_step: int = 2
    max_test_d: int = 1200
    max_test_e: int = 1200
    canvas: tuple[int, int] = (128, 96)
    camera: CameraConfig = field(default_factory=CameraConfig)
    train_camera: CameraConfig = field(
        default_factory=lambda: CameraConfig(
            elevation_min=-10.0,
            elevation_max=35.0,
            fov_min=30.0,
            fov_max=70.0,
            roll_max=6.0,
            offcentre=0.3,
        )
    )
    body_height_jitter: float = 0.06
    body_girth_jitter: float = 0.12
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    constraints: ClassVar[dict[str, Rule]] = {
        "fps": Interval(1.0, 240.0),
        "frame_step": Interval(1, 10_000),
        "views_per_frame": Interval(1, 64),
        "c_fraction": Interval(0.0, 1.0),
        "max_train": Interval(0, 10_000_000),
        "max_test_a": Interval(0, 10_000_000),
        "max_test_b": Interval(0, 10_000_000),
        "cross_frame_step": Interval(1, 10_000),
        "max_test_d": Interval(0, 10_000_000),
        "max_test_e": Interval(0, 10_000_000),
        "canvas": Each(Interval(16, 4096)),  # (height, width)
        "body_height_jitter": Interval(0.0, 0.3),
        "body_girth_jitter": Interval(0.0, 0.3),
    }

    def __post_init__(self) -> None:
        validate(self)


# --------------------------------------------------------------------------------------
# mask packing and the dataset container
# --------------------------------------------------------------------------------------


def pack_masks(masks: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(N, h, w) masks (nonzero = person) -> (N, ceil(h*w/8)) uint8 np.packbits rows."""
    m = np.asarray(masks)
    return np.packbits(m.reshape(len(m), -1) > 0, axis=1)


def unpack_masks(packed: NDArray[np.uint8], shape: Sequence[int]) -> NDArray[np.uint8]:
    """Inverse of pack_masks: (N, nbytes) -> (N, h, w) uint8, person = 255."""
    h, w = int(shape[0]), int(shape[1])
    bits = np.unpackbits(np.asarray(packed, np.uint8), axis=1, count=h * w)
    return (bits.reshape(-1, h, w) * np.uint8(255)).astype(np.uint8)


@dataclass(frozen=True)
class SynthDataset:
    """One split as loaded from disk (see docs/DATASET.md for every array).

    masks_packed: (N, nbytes) uint8; canvas: (h, w). x: (N, P) pose vectors; euler: (N, A)
    degrees; joints_cam: (N, J', 3) mm camera frame, pelvis-relative; character, clip: (N,)
    str; frame: (N,) int; bbox: (N, 4) x, y, w, h image px; K, R_cw: (N, 3, 3); t: (N, 3);
    image_size: (2,) width, height; pose_space: the PoseSpace; metadata: dict.
    """

    split: str
    masks_packed: NDArray[np.uint8]
    canvas: tuple[int, int]
    x: NDArray[np.float32]
    euler: NDArray[np.float32]
    joints_cam: NDArray[np.float32]
    character: NDArray[np.str_]
    clip: NDArray[np.str_]
    frame: NDArray[np.int32]
    bbox: NDArray[np.float32]
    K: NDArray[np.float32]
    R_cw: NDArray[np.float32]
    t: NDArray[np.float32]
    image_size: NDArray[np.int64]
    pose_space: PoseSpace
    metadata: dict

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def masks(self, index: Any = slice(None)) -> NDArray[np.uint8]:
        """Unpacked masks (n, h, w) uint8 person = 255 for rows `index` (int, slice, array)."""
        p = self.masks_packed[index]
        return unpack_masks(p[None] if p.ndim == 1 else p, self.canvas)

    def camera(self, i: int) -> Camera:
        """The camera of row i."""
        K = self.K[i].astype(float)
        return Camera(
            K[0, 0],
            K[1, 1],
            K[0, 2],
            K[1, 2],
            int(self.image_size[0]),
            int(self.image_size[1]),
            self.R_cw[i].astype(float),
            self.t[i].astype(float),
        )


_DATASET_KEYS = (
    "masks",
    "canvas",
    "x",
    "euler",
    "joints_cam",
    "character",
    "clip",
    "frame",
    "bbox",
    "K",
    "R_cw",
    "t",
    "image_size",
    "pose_space",
    "joint_names",
    "parents",
    "metadata",
)


def save_dataset(path: str | Path, arrays: Mapping[str, NDArray]) -> Path:
    """Write one split's arrays (keys of docs/DATASET.md) as a compressed npz."""
    missing = [k for k in _DATASET_KEYS if k not in arrays]
    if missing:
        raise InputError(f"save_dataset: missing array {missing[0]!r}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(p, **arrays)
    return p


def load_dataset(path: str | Path) -> SynthDataset:
    """Read one split written by build_dataset (allow_pickle=False)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: dataset file not found")
    with np.load(p, allow_pickle=False) as z:
        missing = [k for k in _DATASET_KEYS if k not in z.files]
        if missing:
            raise ModelError(f"{p}: not a mocapcam dataset (missing array {missing[0]!r})")
        meta = json.loads(str(z["metadata"][()]))
        if meta.get("format_version") != DATASET_FORMAT:
            raise ModelError(
                f"{p}: dataset format version {meta.get('format_version')}, "
                f"expected {DATASET_FORMAT}"
            )
        return SynthDataset(
            split=meta.get("split", p.stem),
            masks_packed=z["masks"],
            canvas=tuple(int(v) for v in z["canvas"]),
            x=z["x"],
            euler=z["euler"],
            joints_cam=z["joints_cam"],
            character=z["character"],
            clip=z["clip"],
            frame=z["frame"],
            bbox=z["bbox"],
            K=z["K"],
            R_cw=z["R_cw"],
            t=z["t"],
            image_size=z["image_size"],
            pose_space=PoseSpace.from_arrays(z, ""),
            metadata=meta,
        )


# --------------------------------------------------------------------------------------
# building datasets
# --------------------------------------------------------------------------------------


def _load_common(path: Path, fps: float) -> Motion:
    m = load_motion(path)
    return m if abs(m.frame_rate - fps) < 1e-6 else resample(m, fps)


def is_held_out(stem: str, patterns: Sequence[str]) -> bool:
    """True when the clip's file stem matches one of the fnmatch `patterns`."""
    return any(fnmatch.fnmatch(stem, p) for p in patterns)


def _even_subset(n: int, k: int) -> NDArray[np.int64]:
    """k indices spread evenly over range(n) (all of them when k >= n)."""
    if k >= n:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, k).round().astype(np.int64))


def render_views(
    motion: Motion,
    frames: NDArray[np.int64],
    bodies: Sequence[BodyModel],
    space: PoseSpace,
    cfg: SynthConfig,
    rng: np.random.Generator,
    render_cfg: RenderConfig | None = None,
    camera_cfg: CameraConfig | None = None,
) -> dict[str, NDArray]:
    """Render `views_per_frame` random views of each of `frames` of `motion`.

    Each view: a camera from sample_camera (camera_cfg, default cfg.camera) around the
    frame's pelvis and a character drawn uniformly from `bodies`. Returns per-row arrays
    (N = len(frames) * views): masks (N, h, w), x (N, P), joints_cam (N, J', 3),
    character (N,), frame (N,), bbox (N, 4), K/R_cw (N, 3, 3), t (N, 3).
    """
    layout = as_layout(motion.skeleton)
    pos = motion.joint_positions()[frames]  # (F, J, 3) world mm
    rots = motion.local_rotations()[frames]
    names = motion.skeleton.names
    jidx = np.array([names.index(n) for n in space.joint_names])
    pel = names.index(space.pelvis)
    V = cfg.views_per_frame
    n = len(frames) * V
    row_f = np.repeat(np.arange(len(frames)), V)
    body_i = rng.integers(0, len(bodies), size=n)
    cam_cfg = camera_cfg or cfg.camera
    cams = [
        sample_camera(rng, cam_cfg, pos[f, pel], NOMINAL_HEIGHT_MM * bodies[b].height_scale)
        for f, b in zip(row_f, body_i)
    ]
    R = np.stack([c.R_cw for c in cams])
    t = np.stack([c.t for c in cams])
    Xc = np.einsum("nij,nkj->nki", R, pos[row_f]) + t[:, None]  # (N, J, 3) camera frame
    f_ref = 1000.0
    ref = Camera(f_ref, f_ref, 0.0, 0.0, cam_cfg.width, cam_cfg.height, np.eye(3), np.zeros(3))
    masks = np.zeros((n,) + tuple(cfg.canvas), np.uint8)
    bbox = np.zeros((n, 4))
    for b in np.unique(body_i):
        rows = np.flatnonzero(body_i == b)
        masks[rows], bb = render_silhouettes_canvas(
            Xc[rows],
            layout,
            bodies[b],
            ref,
            cfg.canvas,
            world=False,
            cfg=render_cfg or RenderConfig(),
        )
        bbox[rows] = bb
    fx = np.array([c.fx for c in cams])
    cxy = np.array([[c.cx, c.cy] for c in cams])
    bbox[:, :2] = bbox[:, :2] * (fx / f_ref)[:, None] + cxy
    bbox[:, 2:] *= (fx / f_ref)[:, None]
    x = space.encode_rotations(rots[row_f], R)
    return {
        "masks": masks,
        "x": x,
        "joints_cam": Xc[:, jidx] - Xc[:, pel : pel + 1],
        "character": np.array([bodies[b].name for b in body_i]),
        "frame": frames[row_f].astype(np.int32),
        "bbox": bbox,
        "K": np.stack([c.K for c in cams]),
        "R_cw": R,
        "t": t,
    }


def _plan(
    motions: Sequence[Motion], cfg: SynthConfig, cap: int, step: int | None = None
) -> list[NDArray[np.int64]]:
    """Kept frames per motion: every `step`-th (default frame_step), then thinned evenly to
    <= cap rows."""
    step = step or cfg.frame_step
    frames = [np.arange(0, m.n_frames, step) for m in motions]
    total = sum(len(f) for f in frames) * cfg.views_per_frame
    if total <= cap:
        return frames
    keep = cap / total
    return [f[_even_subset(len(f), math.floor(len(f) * keep))] for f in frames]


def cross_corpus_folder(mocap_dir: str | Path, cfg: SynthConfig) -> Path | None:
    """The folder of set D's clips (cfg.cross_corpus_dir, relative to mocap_dir), or None when
    it is not configured or holds no mocap file."""
    if not cfg.cross_corpus_dir:
        return None
    folder = Path(cfg.cross_corpus_dir)
    if not folder.is_absolute():
        folder = Path(mocap_dir) / folder
    folder = folder.resolve()
    if not folder.is_dir() or not list_motion_files(folder):
        return None
    if folder == Path(mocap_dir).resolve():
        raise InputError(f"synth: cross_corpus_dir {folder} is the training mocap folder itself")
    return folder


def cross_corpus_motions(folder: Path, space: PoseSpace, fps: float) -> list[Motion]:
    """Every clip of `folder` resampled to `fps` and retargeted to the training skeleton."""
    from .retarget import retarget

    return [retarget(_load_common(f, fps), space) for f in list_motion_files(folder)]


@dataclass(frozen=True)
class _SplitJob:
    """One split to render: its motions, character pool, row cap, seed and frame step."""

    split: str
    motions: list[Motion]
    bodies: list[BodyModel]
    cap: int
    seed: int
    step: int | None = None
    training: bool = False


def _render_clip(
    job: _SplitJob,
    m: Motion,
    frames: NDArray[np.int64],
    space: PoseSpace,
    cfg: SynthConfig,
    rng: np.random.Generator,
) -> dict[str, NDArray]:
    """One clip's rows of a split; training rows with varied bodies, wider cameras and
    background-stage-like silhouettes (SynthConfig docstring)."""
    if not job.training:
        part = render_views(m, frames, job.bodies, space, cfg, rng)
        part["augmented"] = np.zeros(len(part["x"]), bool)
        return part
    h, g = cfg.body_height_jitter, cfg.body_girth_jitter
    bodies = [jitter_body(b, rng, h, g) for b in job.bodies]
    cam = dataclasses.replace(cfg.train_camera, width=cfg.camera.width, height=cfg.camera.height)
    part = render_views(m, frames, bodies, space, cfg, rng, camera_cfg=cam)
    part["masks"], part["augmented"] = augment_masks(part["masks"], rng, cfg.augment)
    return part


def _render_split(
    job: _SplitJob, space: PoseSpace, cfg: SynthConfig, bar: Any
) -> dict[str, NDArray]:
    """Render one split's rows (render_views per clip) and concatenate them."""
    bar.set_description(f"synth: rendering {job.split}")
    parts: list[dict[str, NDArray]] = []
    clips: list[NDArray] = []
    if job.bodies and job.motions and job.cap > 0:
        rng = np.random.default_rng(int(job.seed))
        for m, fr in zip(job.motions, _plan(job.motions, cfg, job.cap, job.step)):
            if len(fr):
                parts.append(_render_clip(job, m, fr, space, cfg, rng))
                clips.append(np.full(len(fr) * cfg.views_per_frame, m.name))
            bar.update(1)
    return _concat(parts, clips, space, cfg)


def _render_splits(
    jobs: list[_SplitJob], space: PoseSpace, cfg: SynthConfig, bar: Any
) -> dict[str, dict[str, NDArray]]:
    """Every split's rows; the splits in parallel under `batch.use_engine` (each split
    keeps its own seeded stream, so the rows are the same either way)."""
    from .batch import engine_workers, parallel_map

    if engine_workers() <= 1:
        return {j.split: _render_split(j, space, cfg, bar) for j in jobs}
    order = sorted(jobs, key=lambda j: -len(j.motions) * len(j.bodies))  # longest first
    rows = parallel_map(_render_split_task, [(j, space, cfg) for j in order])
    bar.update(sum(len(j.motions) for j in jobs))
    by_split = {j.split: r for j, r in zip(order, rows)}
    return {j.split: by_split[j.split] for j in jobs}


def _render_split_task(item: tuple[_SplitJob, PoseSpace, SynthConfig]) -> dict[str, NDArray]:
    """`_render_split` as a picklable task (no progress bar in a worker)."""
    from types import SimpleNamespace

    job, space, cfg = item
    quiet = SimpleNamespace(set_description=lambda *_: None, update=lambda *_: None)
    return _render_split(job, space, cfg, quiet)


def build_dataset(
    mocap_dir: str | Path,
    out_dir: str | Path,
    *,
    cfg: SynthConfig = SynthConfig(),
    seed: int = 0,
    progress: bool = True,
    bodies: Sequence[BodyModel] | None = None,
) -> dict[str, Path]:
    """Render train / test_a / test_b / c (and test_d, test_e) splits from mocap_dir's files.

    Clips matching cfg.held_out_clips form test B (with training characters); the other
    clips are the training clips, rendered with training characters (train) and with
    test characters (test A). C is a random c_fraction of the train rows. D: the clips of
    cfg.cross_corpus_dir (another corpus) retargeted to the training skeleton, with the test
    characters. E: the split = "holdout" characters on the training clips. A PoseSpace is
    fitted on the training clips and stored in every split. Same seed, same files.
    Returns {split: path of out_dir/<split>.npz}; also writes out_dir/pose_space.json.
    """
    files = list_motion_files(mocap_dir)
    if not files:
        raise InputError(f"{mocap_dir}: no .bvh or .amc files found")
    all_bodies = list(bodies) if bodies is not None else load_bodies(CONFIG_DIR / "bodies")
    if cfg.characters:
        all_bodies = select_bodies(all_bodies, names=cfg.characters)
    pools = {s: select_bodies(all_bodies, s) for s in ("train", "test", "holdout")}
    if not pools["train"]:
        raise InputError('synth: no training characters (split = "train") selected')
    train_files = [f for f in files if not is_held_out(f.stem, cfg.held_out_clips)]
    held_files = [f for f in files if is_held_out(f.stem, cfg.held_out_clips)]
    if not train_files:
        raise InputError(
            f"synth: every clip in {mocap_dir} matches held_out_clips {cfg.held_out_clips}"
        )
    cross = cross_corpus_folder(mocap_dir, cfg)
    from tqdm import tqdm  # training only: not imported by `mocapcam run` (config sections)

    bar = tqdm(total=len(files), desc="synth: loading mocap", disable=not progress, unit="clip")
    motions: dict[str, Motion] = {}
    for f in train_files + held_files:
        motions[f.stem] = _load_common(f, cfg.fps)
        bar.update(1)
    train_m = [motions[f.stem] for f in train_files]
    held_m = [motions[f.stem] for f in held_files]
    space = PoseSpace.fit(train_m)
    cross_m = cross_corpus_motions(cross, space, cfg.fps) if cross and pools["test"] else []
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, 2**63 - 1, size=5)
    jobs = [
        _SplitJob("train", train_m, pools["train"], cfg.max_train, seeds[0], training=True),
        _SplitJob("test_a", train_m, pools["test"], cfg.max_test_a, seeds[1]),
        _SplitJob("test_b", held_m, pools["train"], cfg.max_test_b, seeds[2]),
    ]
    if cross_m:
        jobs.append(
            _SplitJob(
                "test_d", cross_m, pools["test"], cfg.max_test_d, seeds[3], cfg.cross_frame_step
            )
        )
    if pools["holdout"]:
        jobs.append(_SplitJob("test_e", train_m, pools["holdout"], cfg.max_test_e, seeds[4]))
    bar.reset(total=sum(len(j.motions) for j in jobs))
    per_split = _render_splits(jobs, space, cfg, bar)
    tr = per_split["train"]
    c_rows = np.sort(
        np.random.default_rng(int(seeds[0]) + 1).choice(
            len(tr["x"]), size=round(cfg.c_fraction * len(tr["x"])), replace=False
        )
    )
    per_split["c"] = {k: v[c_rows] for k, v in tr.items()}
    per_split["c"]["train_index"] = c_rows.astype(np.int64)
    bar.close()
    common = {
        "seed": seed,
        "config": to_dict(cfg),
        "mocap_dir": str(mocap_dir),
        "train_characters": [b.name for b in pools["train"]],
        "test_characters": [b.name for b in pools["test"]],
        "holdout_characters": [b.name for b in pools["holdout"]],
        "held_out_clips": [f.stem for f in held_files],
        "cross_corpus_dir": str(cross) if cross_m else "",
        "cross_corpus_clips": [m.name for m in cross_m],
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = {
        split: _write_split(out, split, per_split[split], space, cfg, common)
        for split in SPLITS + OPTIONAL_SPLITS
        if split in per_split
    }
    (out / "pose_space.json").write_text(space.to_json())
    return results


def _write_split(
    out: Path,
    split: str,
    arr: dict[str, NDArray],
    space: PoseSpace,
    cfg: SynthConfig,
    common: dict[str, Any],
) -> Path:
    """Save one split's arrays with its metadata (docs/DATASET.md) as out/<split>.npz."""
    meta = {
        "format_version": DATASET_FORMAT,
        "package_version": __version__,
        "split": split,
        "n": len(arr["x"]),
        "characters": sorted(set(arr["character"].tolist())),
        "clips": sorted(set(arr["clip"].tolist())),
        **common,
        "licence": LICENCE_NOTE,
    }
    arrays = dict(arr)
    arrays.update(
        {
            "metadata": np.array(json.dumps(meta)),
            "canvas": np.array(cfg.canvas, np.int64),
            "image_size": np.array([cfg.camera.width, cfg.camera.height], np.int64),
            "joint_names": np.array(space.joint_names),
            "parents": space.parents,
            **space.to_arrays(""),
        }
    )
    return save_dataset(out / f"{split}.npz", arrays)


def _concat(
    parts: list[dict[str, NDArray]], clips: list[NDArray], space: PoseSpace, cfg: SynthConfig
) -> dict[str, NDArray]:
    """Concatenate render_views outputs into one split's stored arrays (compact dtypes)."""
    if not parts:
        nj = len(space.joint_names)
        return {
            "masks": np.zeros((0, (cfg.canvas[0] * cfg.canvas[1] + 7) // 8), np.uint8),
            "x": np.zeros((0, space.dim), np.float32),
            "euler": np.zeros((0, len(space.euler_names)), np.float32),
            "joints_cam": np.zeros((0, nj, 3), np.float32),
            "character": np.array([], "<U1"),
            "clip": np.array([], "<U1"),
            "frame": np.zeros(0, np.int32),
            "bbox": np.zeros((0, 4), np.float32),
            "K": np.zeros((0, 3, 3), np.float32),
            "R_cw": np.zeros((0, 3, 3), np.float32),
            "t": np.zeros((0, 3), np.float32),
            "augmented": np.zeros(0, bool),
        }
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    x = cat["x"]
    return {
        "masks": pack_masks(cat["masks"]),
        "x": x.astype(np.float32),
        "euler": space.euler(x).astype(np.float32),
        "joints_cam": cat["joints_cam"].astype(np.float32),
        "character": cat["character"],
        "clip": np.concatenate(clips),
        "frame": cat["frame"],
        "bbox": cat["bbox"].astype(np.float32),
        "K": cat["K"].astype(np.float32),
        "R_cw": cat["R_cw"].astype(np.float32),
        "t": cat["t"].astype(np.float32),
        "augmented": cat["augmented"],
    }


# --------------------------------------------------------------------------------------
# synthetic tracking videos
# --------------------------------------------------------------------------------------


#: Clothing colour presets (B, G, R) of `SynthVideoConfig.clothing` ("wall": see there).
CLOTHING_COLOURS: dict[str, tuple[int, int, int]] = {
    "grey": (118, 118, 118),
    "black": (28, 28, 30),
    "white": (232, 234, 236),
}


@dataclass(frozen=True)
class SynthVideoConfig:
    """`mocapcam synth-video`: one character walking through a static camera's view.

    character: body model name (default a test character). width/height/fps: the video.
    fov: vertical field of view (deg); distance: camera to walking line (mm); elevation:
    camera elevation (deg); wall_distance: the background wall's distance behind the
    walking line (mm; places the wall/floor edge in the image).

    Passes: each mocap clip is one pass, rotated about the vertical so that its net travel
    runs along `directions[i % len(directions)]` (azimuth in degrees on the ground plane:
    0 = left-to-right across the image, 180 = right-to-left, 90 = towards the camera,
    -90 = away from it, 45 / 135 / -45 / -135 the diagonals); a curving clip keeps its own
    curvature. A pass is cut to its longest run of frames whose pelvis is within the view's
    half-width + `margin` (mm) of the centre, with the whole body's height in the picture
    and in front of the wall; passes with a depth component are centred on the usable
    depth range. `offset` shifts every pass sideways by that fraction of the view's
    half-width (about 1 = half the person outside the frame on a depth walk). `gap_s`
    seconds of empty scene separate passes (and start the video when `start_empty`).
    `start_still_s` > 0: instead, the video starts with the person already in view,
    standing nearly still (the first pass's first in-view pose, swaying by a few mm) for
    that many seconds before walking off. duration_s: total length cap (0 = all passes).

    Conditions: `clothing` = "own" (the character's colours), "grey", "black", "white" or
    "wall" (the wall's own colour, 15% darker: the same hue as the background); `wall` =
    "textured" (bricks, boxes, texture), "panels" (vertical boards with grain, a shelf and
    boxes) or "plain"; `wall_colour` (B, G, R), empty = drawn
    from the seed; `shadow_strength` > 0 casts the person's shadow on the floor from a
    directional light (the floor gets that much darker inside it; not in the masks);
    exposure: the whole scene's brightness factor (< 1: a darker room; the sensor noise
    stays); noise_sigma: sensor noise (grey levels); light_amplitude / light_period_s: slow global
    lighting drift. store_masks: include the per-frame ground-truth masks (packbits) in
    the truth file.
    """

    character: str = "hana"
    width: int = 640
    height: int = 360
    fps: float = 30.0
    fov: float = 50.0
    distance: float = 3300.0
    elevation: float = 4.0
    wall_distance: float = 1500.0
    directions: tuple[float, ...] = (0.0, 180.0)
    margin: float = 600.0
    offset: float = 0.0
    gap_s: float = 0.8
    start_empty: bool = False
    start_still_s: float = 0.0
    duration_s: float = 0.0
    clothing: Literal["own", "grey", "black", "white", "wall"] = "own"
    wall: Literal["textured", "plain", "panels"] = "textured"
    wall_colour: tuple[int, ...] = ()
    shadow_strength: float = 0.0
    exposure: float = 1.0
    noise_sigma: float = 2.0
    light_amplitude: float = 0.05
    light_period_s: float = 6.0
    store_masks: bool = True

    constraints: ClassVar[dict[str, Rule]] = {
        "width": Interval(64, 8192),
        "height": Interval(64, 8192),
        "fps": Interval(1.0, 120.0),
        "fov": Interval(10.0, 100.0),
        "distance": Interval(1000.0, 20000.0),
        "elevation": Interval(-30.0, 60.0),
        "wall_distance": Interval(0.0, 100_000.0),
        "directions": Each(Interval(-3600.0, 3600.0)),
        "margin": Interval(0.0, 100_000.0),
        "offset": Interval(-2.0, 2.0),
        "gap_s": Interval(0.0, 3600.0),
        "start_still_s": Interval(0.0, 600.0),
        "duration_s": Interval(0.0, 86_400.0),  # 0 = no cap
        "wall_colour": Each(Interval(0, 255)),
        "shadow_strength": Interval(0.0, 1.0, "left"),
        "exposure": Interval(0.05, 4.0),
        "noise_sigma": Interval(0.0, 50.0),
        "light_amplitude": Interval(0.0, 0.5, "left"),
        "light_period_s": Interval(0.0, 86_400.0, "right"),
    }

    def __post_init__(self) -> None:
        validate(self)
        check(len(self.directions) >= 1, "directions", "must list at least one azimuth", ())
        check(
            len(self.wall_colour) in (0, 3),
            "wall_colour",
            "must be empty (from the seed) or 3 integers in 0..255 (B, G, R)",
            self.wall_colour,
        )


def textured_background(
    width: int,
    height: int,
    rng: np.random.Generator,
    horizon: int | None = None,
    *,
    plain: bool = False,
    wall_colour: Sequence[float] | None = None,
    pattern: str = "bricks",
) -> NDArray[np.uint8]:
    """A static indoor-like scene (H, W, 3) BGR: a wall meeting the floor at image row
    `horizon` (default about 2/3 down). Textured: a brick wall, boxes standing on the floor,
    multi-scale texture; plain: one flat wall colour and floor with a gentle light ramp and
    a faint grain. wall_colour: (B, G, R) of the wall (None: drawn from rng); pattern:
    "bricks" or "panels" (vertical boards of varying shade with a wood grain, a shelf)."""
    img = np.zeros((height, width, 3), np.float32)
    if horizon is None:
        horizon = int(height * rng.uniform(0.62, 0.7))
    horizon = int(np.clip(horizon, height // 4, height - 4))
    wall = rng.uniform(120, 190, 3)
    floor = rng.uniform(60, 120, 3)
    if wall_colour is not None:
        wall = np.asarray(wall_colour, float)
    img[:horizon] = wall
    img[horizon:] = floor
    if not plain and pattern == "panels":
        _panels_and_shelf(img, wall, horizon, rng)
    elif not plain:
        _bricks_and_boxes(img, wall, horizon, rng)
    ramp = np.linspace(1.08, 0.9, width, dtype=np.float32)[None, :, None]
    img *= ramp
    for s in (4, 16, 64) if not plain else (64,):
        n = rng.standard_normal((height // s + 2, width // s + 2)).astype(np.float32)
        img += cv2.resize(n, (width, height), interpolation=cv2.INTER_CUBIC)[..., None] * (
            6.0 / s**0.3
        )
    return np.clip(img, 0, 255).astype(np.uint8)


def _panels_and_shelf(
    img: NDArray[np.float32], wall: NDArray[np.float64], horizon: int, rng: np.random.Generator
) -> None:
    """Paint vertical boards with a grain on the wall (rows above `horizon`), a shelf and
    2 boxes on the floor."""
    height, width = img.shape[:2]
    x = 0
    while x < width:
        bw = int(rng.uniform(0.04, 0.09) * width)
        shade = rng.uniform(0.8, 1.15)
        grain = 1.0 + 0.06 * np.sin(
            np.arange(horizon, dtype=np.float32)[:, None] / rng.uniform(3, 9)
            + rng.uniform(0, 6.3, bw)[None, :]
        )
        img[:horizon, x : x + bw] = (wall * shade)[None, None, :] * grain[:, : width - x, None]
        img[:horizon, x : x + 1] *= 0.6  # the gap between boards
        x += bw
    y = int(rng.uniform(0.25, 0.4) * horizon)
    x0 = int(rng.uniform(0, 0.5) * width)
    cv2.rectangle(img, (x0, y), (x0 + width // 3, y + max(3, height // 60)), (60, 70, 90), -1)
    for _ in range(2):
        w, h = int(rng.uniform(0.08, 0.2) * width), int(rng.uniform(0.1, 0.25) * height)
        bx, by = int(rng.uniform(0, width - w)), int(horizon + rng.uniform(0, 0.04) * height - h)
        cv2.rectangle(img, (bx, by), (bx + w, by + h), rng.uniform(30, 220, 3).tolist(), -1)


def _bricks_and_boxes(
    img: NDArray[np.float32], wall: NDArray[np.float64], horizon: int, rng: np.random.Generator
) -> None:
    """Paint a brick pattern on the wall (rows above `horizon`) and 3 boxes on the floor."""
    height, width = img.shape[:2]
    bh = max(6, height // 24)
    bw = 3 * bh
    for r, y in enumerate(range(0, horizon, bh)):
        off = (r % 2) * bw // 2
        for x in range(-off, width, bw):
            shade = rng.uniform(0.85, 1.12)
            cv2.rectangle(
                img, (x + 1, y + 1), (x + bw - 2, y + bh - 2), (wall * shade).tolist(), -1
            )
    for _ in range(3):
        w, h = int(rng.uniform(0.08, 0.2) * width), int(rng.uniform(0.1, 0.3) * height)
        x0, y0 = int(rng.uniform(0, width - w)), int(horizon + rng.uniform(0, 0.04) * height - h)
        cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), rng.uniform(30, 220, 3).tolist(), -1)


def _yaw(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class _FfmpegH264Writer:
    """Frames piped into imageio-ffmpeg's bundled ffmpeg as H.264 (yuv420p, faststart): an mp4
    that browsers and the Rerun viewer play as a video asset (OpenCV's own 'mp4v' MPEG-4
    Part 2 is not playable there)."""

    def __init__(
        self,
        exe: str,
        path: Path,
        fps: float,
        size: tuple[int, int],
        preset: str = "medium",
        crf: int = 23,
    ) -> None:
        import subprocess

        w, h = size
        self.proc = subprocess.Popen(
            [
                exe,
                "-hide_banner",
                "-loglevel",
                "error",
                "-y",
                "-f",
                "rawvideo",
                "-pix_fmt",
                "bgr24",
                "-s",
                f"{w}x{h}",
                "-r",
                f"{fps}",
                "-i",
                "-",
                "-an",
                "-c:v",
                "libx264",
                "-preset",
                preset,
                "-crf",
                str(int(crf)),
                "-pix_fmt",
                "yuv420p",
                "-movflags",
                "+faststart",
                str(path),
            ],
            stdin=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )

    def write(self, frame: NDArray[np.uint8]) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(np.ascontiguousarray(frame).tobytes())

    def release(self) -> None:
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        err = self.proc.stderr.read().decode(errors="replace") if self.proc.stderr else ""
        if self.proc.wait() != 0:
            raise InputError(f"ffmpeg could not encode the video: {err.strip().splitlines()[-1:]}")


def _open_writer(
    path: Path, fps: float, size: tuple[int, int], preset: str = "medium", crf: int = 23
) -> Any:
    """An mp4 writer (`write(frame)`, `release()`): H.264 via ffmpeg (x264 `preset`, constant
    rate factor `crf`: larger = lower bitrate), else OpenCV's avc1 / mp4v."""
    try:
        import imageio_ffmpeg

        return _FfmpegH264Writer(imageio_ffmpeg.get_ffmpeg_exe(), path, fps, size, preset, crf)
    except (ImportError, RuntimeError, OSError):
        pass
    for code in ("avc1", "mp4v"):
        w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*code), fps, size)
        if w.isOpened():
            return w
        w.release()
    raise InputError(
        f"{path}: no mp4 video encoder (tried H.264 via ffmpeg, avc1, mp4v) is available"
    )


@dataclass(frozen=True)
class VideoPlan:
    """Per-frame content of a synthetic video (F frames), before rendering.

    pos: (F, J, 3) world joint positions in mm (NaN in empty frames); rot: (F, J, 3, 3)
    local joint rotations; channels: (F, C) file channels; clip: (F,) clip name ("" when
    empty); valid: (F,) bool, a person is in the scene; R_eff: (F, 3, 3) world->camera
    rotation composed with the pass's yaw; direction: (F,) the pass's walking azimuth in
    degrees (NaN when empty); pass_index: (F,) the pass number (-1 when empty).
    """

    pos: NDArray[np.float64]
    rot: NDArray[np.float64]
    channels: NDArray[np.float64]
    clip: NDArray[np.str_]
    valid: NDArray[np.bool_]
    R_eff: NDArray[np.float64]
    direction: NDArray[np.float64]
    pass_index: NDArray[np.int64]

    @property
    def n_frames(self) -> int:
        return len(self.valid)


def video_camera(cfg: SynthVideoConfig, body: BodyModel) -> Camera:
    """The static camera of a synthetic video, looking at the walking line's centre."""
    target = np.array([0.0, 900.0 * body.height_scale, 0.0])
    return camera_from_view(
        0.0, cfg.elevation, cfg.distance, cfg.fov, cfg.width, cfg.height, target
    )


def ground_axes(cam: Camera) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(right, towards): unit ground-plane vectors along the image x axis and towards the
    camera; a walking azimuth a runs along cos(a) * right + sin(a) * towards."""
    right = cam.R_cw[0] * np.array([1.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    towards = cam.centre * np.array([1.0, 0.0, 1.0])
    towards /= np.linalg.norm(towards)
    return right, towards


def _whole_height_in_view(
    cam: Camera, ground_xz: NDArray[np.float64], height_mm: float
) -> NDArray[np.bool_]:
    """(N,) True where a person of `height_mm` standing at the (N, 3) ground points (y
    ignored) has feet and head inside the image rows (3% tolerance) and is in front."""
    feet = ground_xz * np.array([1.0, 0.0, 1.0])
    head = feet + np.array([0.0, height_mm, 0.0])
    pts = np.concatenate([feet, head])
    z = cam.to_camera(pts)[:, 2]
    v = cam.project(pts)[:, 1]
    tol = 0.03 * cam.height
    ok = (z > 100.0) & (v >= -tol) & (v <= cam.height + tol)
    n = len(feet)
    return ok[:n] & ok[n:]


def _usable_ahead(cfg: SynthVideoConfig, cam: Camera, height_mm: float) -> tuple[float, float]:
    """The range of positions along `towards` (mm from the walking line) where a person is
    in front of the wall (with 300 mm to spare) and wholly in the picture's height."""
    _, towards = ground_axes(cam)
    far = -(cfg.wall_distance - 300.0)
    ahead = np.arange(far, cfg.distance, 25.0)
    ok = _whole_height_in_view(cam, ahead[:, None] * towards, height_mm)
    near = float(ahead[ok].max()) if ok.any() else 0.0
    return min(far, near), near


def _in_view(
    pelvis: NDArray[np.float64], cfg: SynthVideoConfig, cam: Camera, height_mm: float
) -> NDArray[np.bool_]:
    """(F,) frames of a placed pass that are shown: pelvis within the view's half-width at
    its depth + `margin`, in front of the wall, the whole body's height in the picture."""
    right, towards = ground_axes(cam)
    lateral, ahead = pelvis @ right, pelvis @ towards
    half_w = (cfg.distance - ahead) * (cfg.width / 2) / cam.fx
    return (
        (np.abs(lateral) <= half_w + cfg.margin)
        & (ahead >= -(cfg.wall_distance - 300.0))
        & _whole_height_in_view(cam, pelvis, height_mm)
    )


def _longest_run(ok: NDArray[np.bool_]) -> NDArray[np.int64]:
    """Indices of the longest run of consecutive True values (empty if none)."""
    if not ok.any():
        return np.zeros(0, np.int64)
    d = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    k = int(np.argmax(ends - starts))
    return np.arange(starts[k], ends[k])


def _place_pass(
    pos: NDArray[np.float64],
    pel: int,
    azimuth_deg: float,
    cfg: SynthVideoConfig,
    cam: Camera,
    height_mm: float,
    rng: np.random.Generator,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rotate and shift one clip's (T, J, 3) world joints onto its walking direction.

    The net ground travel (first to last pelvis position) is turned onto the azimuth (a
    clip that hardly travels gets a random heading); the walk's midpoint goes to the view's
    centre line (shifted by `offset` half-widths sideways) and, for a walk with a depth
    component, to the middle of the usable depth range. Returns (placed joints, yaw R_y).
    """
    right, towards = ground_axes(cam)
    a = math.radians(azimuth_deg)
    direction = math.cos(a) * right + math.sin(a) * towards
    root = pos[:, pel]
    d = (root[-1] - root[0]) * np.array([1.0, 0.0, 1.0])
    if np.linalg.norm(d) < 300.0:
        yaw = rng.uniform(-np.pi, np.pi)
    else:
        # _yaw(a) adds a to the heading atan2(x, z): turn the walk onto `direction`
        yaw = math.atan2(direction[0], direction[2]) - math.atan2(d[0], d[2])
    Ry = _yaw(yaw)
    mid = 0.5 * (root[0] + root[-1]) * np.array([1.0, 0.0, 1.0])
    shift = cfg.offset * cfg.distance * (cfg.width / 2) / cam.fx * right
    if abs(math.sin(a)) > 1e-6:
        lo, hi = _usable_ahead(cfg, cam, height_mm)
        shift = shift + 0.5 * (lo + hi) * towards
    return (pos - mid) @ Ry.T + shift, Ry


def _still_start(
    world: NDArray[np.float64], cfg: SynthVideoConfig, cam: Camera, pel: int
) -> tuple[int, NDArray[np.float64]]:
    """For `start_still_s`: the first frame of a placed pass at which the pelvis is well
    inside the view, and (S, J, 3) joints standing there nearly still (a sway of 8 mm)."""
    right, towards = ground_axes(cam)
    pelvis = world[:, pel]
    half_w = (cfg.distance - pelvis @ towards) * (cfg.width / 2) / cam.fx
    inside = np.flatnonzero(np.abs(pelvis @ right) <= 0.6 * half_w)
    f0 = int(inside[0]) if len(inside) else 0
    n = round(cfg.start_still_s * cfg.fps)
    t = np.arange(n) / cfg.fps
    sway = 8.0 * np.sin(2 * np.pi * 0.3 * t)[:, None, None] * right
    return f0, world[f0][None] + sway


def plan_passes(
    motions: Sequence[Motion],
    cfg: SynthVideoConfig,
    cam: Camera,
    body: BodyModel,
    pel: int,
    rng: np.random.Generator,
) -> VideoPlan:
    """Phase 1 of `make_synth_video`: place each clip as a pass and lay out the frames.

    Passes cycle through `cfg.directions`; `gap_s` of empty scene between passes (and at
    the start with `start_empty`); `start_still_s` opens with the person standing in view.
    The result is cut to `duration_s`.
    """
    sk = motions[0].skeleton
    J, C = sk.n_joints, motions[0].channels.shape[1]
    height_mm = NOMINAL_HEIGHT_MM * 1.06 * body.height_scale  # head top above the nominal
    gap = round(cfg.gap_s * cfg.fps)
    segs: list[tuple[Any, ...]] = []

    def add_empty(k: int) -> None:
        segs.append(
            (
                np.full((k, J, 3), np.nan),
                np.tile(np.eye(3), (k, J, 1, 1)),
                np.full((k, C), np.nan),
                np.full(k, ""),
                np.zeros(k, bool),
                np.tile(cam.R_cw, (k, 1, 1)),
                np.full(k, np.nan),
                np.full(k, -1, np.int64),
            )
        )

    still = cfg.start_still_s > 0
    if cfg.start_empty and gap and not still:
        add_empty(gap)
    n_pass = 0
    for i, m in enumerate(motions):
        az = float(cfg.directions[i % len(cfg.directions)])
        world, Ry = _place_pass(m.joint_positions(), pel, az, cfg, cam, height_mm, rng)
        keep = _longest_run(_in_view(world[:, pel], cfg, cam, height_mm))
        rot, ch = m.local_rotations(), m.channels
        if still and n_pass == 0 and len(keep):
            f0, standing = _still_start(world[keep], cfg, cam, pel)
            keep = keep[f0:]
            k = len(standing)
            world = np.concatenate([standing, world[keep]])
            idx = np.concatenate([np.full(k, keep[0]), keep])
            rot, ch, keep = rot[idx], ch[idx], np.arange(len(idx))
        if len(keep) == 0:
            continue
        n = len(keep)
        segs.append(
            (
                world[keep],
                rot[keep],
                ch[keep],
                np.full(n, m.name),
                np.ones(n, bool),
                np.tile(cam.R_cw @ Ry, (n, 1, 1)),
                np.full(n, az),
                np.full(n, n_pass, np.int64),
            )
        )
        n_pass += 1
        if gap and i < len(motions) - 1:
            add_empty(gap)
    if not segs:
        raise InputError("synth-video: no clip passes through the camera's view")
    arrays = [np.concatenate(parts) for parts in zip(*segs)]
    if cfg.duration_s > 0:
        arrays = [a[: round(cfg.duration_s * cfg.fps)] for a in arrays]
    return VideoPlan(*arrays)


def clothed(body: BodyModel, cfg: SynthVideoConfig, wall_colour: Sequence[float]) -> BodyModel:
    """The character with `cfg.clothing` applied to top and bottom (shoes, skin, hair kept)."""
    if cfg.clothing == "own":
        return body
    if cfg.clothing == "wall":
        col = tuple(int(np.clip(round(0.85 * c), 0, 255)) for c in wall_colour)
    else:
        col = CLOTHING_COLOURS[cfg.clothing]
    return dataclasses.replace(body, top_colour=col, bottom_colour=col)


def shadow_light(rng: np.random.Generator) -> NDArray[np.float64]:
    """A unit direction of light rays (from the light into the scene) from high up in
    front, to one side: the person's shadow falls behind them and sideways on the floor."""
    side = rng.choice([-1.0, 1.0]) * rng.uniform(0.3, 0.7)
    v = np.array([side, -1.0, -rng.uniform(0.4, 0.8)])
    return v / np.linalg.norm(v)


def render_floor_shadow(
    joints: NDArray[np.float64],
    layout: Any,
    body: BodyModel,
    cam: Camera,
    light: NDArray[np.float64],
) -> NDArray[np.uint8]:
    """Mask (H, W) uint8 (255 = shadow) of the body's shadow on the floor plane y = 0.

    Every primitive (capsule: spheres at both ends; convex hull) is projected onto the
    floor along the light rays (X -> X - X_y / L_y * L), then through the camera; the
    shadow of a convex solid is the convex hull of its projected points.
    """
    prims = body_primitives(joints, layout, body)
    dirs = _unit_sphere(20)
    solids = [
        np.concatenate([a + ra * dirs, b + rb * dirs])
        for a, b, ra, rb in zip(
            prims.cap_a[0], prims.cap_b[0], prims.cap_ra, prims.cap_rb, strict=True
        )
    ] + [h[0] for h in prims.hulls]
    mask = np.zeros((cam.height, cam.width), np.uint8)
    for pts in solids:
        flat = pts - (pts[:, 1:2] / light[1]) * light
        uv = cam.project(flat).astype(np.float32)
        if (cam.to_camera(flat)[:, 2] < 100.0).any():
            continue
        hull = cv2.convexHull(uv)[:, 0, :]
        cv2.fillConvexPoly(mask, np.rint(hull * 8).astype(np.int32), 255, cv2.LINE_8, 3)
    return mask


def _unit_sphere(n: int) -> NDArray[np.float64]:
    """(n, 3) roughly uniform unit vectors (Fibonacci sphere)."""
    k = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * k / n)
    th = np.pi * (1 + 5**0.5) * k
    return np.stack([np.cos(th) * np.sin(phi), np.cos(phi), np.sin(th) * np.sin(phi)], 1)


@dataclass(frozen=True)
class VideoScene:
    """What stays fixed over a synthetic video: the camera, the empty scene (H, W, 3)
    float32 BGR, the wall/floor edge row, the (clothed) character, its skeleton layout,
    and the light direction of cast shadows (None: no shadows)."""

    cam: Camera
    background: NDArray[np.float32]
    horizon: int
    body: BodyModel
    layout: Any
    light: NDArray[np.float64] | None


def build_scene(
    cfg: SynthVideoConfig, cam: Camera, body: BodyModel, layout: Any, rng: np.random.Generator
) -> VideoScene:
    """Phase 2 of `make_synth_video`: the background, the clothing, the shadow light."""
    horizon = round(cam.project(np.array([[0.0, 0.0, -cfg.wall_distance]]))[0, 1])
    wall = cfg.wall_colour if cfg.wall_colour else None
    bg = textured_background(
        cfg.width,
        cfg.height,
        rng,
        horizon,
        plain=cfg.wall == "plain",
        wall_colour=wall,
        pattern="panels" if cfg.wall == "panels" else "bricks",
    )
    top = int(np.clip(horizon, cfg.height // 4, cfg.height - 4))
    wall_mean = bg[: max(top - 1, 1)].reshape(-1, 3).mean(0)
    light = shadow_light(rng) if cfg.shadow_strength > 0 else None
    return VideoScene(cam, bg.astype(np.float32), top, clothed(body, cfg, wall_mean), layout, light)


def render_frames(
    plan: VideoPlan, scene: VideoScene, cfg: SynthVideoConfig, rng: np.random.Generator
) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8], float]]:
    """Phase 3 of `make_synth_video`: yield (frame (H, W, 3) uint8 BGR, person mask (H, W)
    uint8 255 = person, visible fraction of the person inside the frame) per frame.

    The person is composited over the scene (anti-aliased edge), after the floor shadow;
    then the global lighting drift and the sensor noise apply to the whole frame.
    """
    cam, F = scene.cam, plan.n_frames
    times = np.arange(F) / cfg.fps
    light = 1.0 + cfg.light_amplitude * np.sin(2 * np.pi * times / cfg.light_period_s)
    big = Camera(
        cam.fx,
        cam.fy,
        cam.cx + cfg.width,
        cam.cy + cfg.height,
        3 * cfg.width,
        3 * cfg.height,
        cam.R_cw,
        cam.t,
    )
    empty = np.zeros((cfg.height, cfg.width), np.uint8)
    noise = _NoiseBank(rng, (cfg.height, cfg.width), cfg.noise_sigma) if cfg.noise_sigma else None
    for f in range(F):
        frame = scene.background.copy()
        mask, visible = empty, 0.0
        if plan.valid[f]:
            if scene.light is not None:
                shadow = render_floor_shadow(
                    plan.pos[f], scene.layout, scene.body, cam, scene.light
                )
                shadow[: scene.horizon] = 0
                s = cv2.GaussianBlur(shadow, (0, 0), 1.5).astype(np.float32)
                frame *= 1.0 - (cfg.shadow_strength / 255.0) * s[..., None]
            img, mask = render_person(plan.pos[f], scene.layout, scene.body, cam)
            visible = _visible_fraction(mask, plan.pos[f], scene, big)
            x, y, w, h = cv2.boundingRect(mask)
            if w:  # composite on the person's box (+2 px for the soft edge) only
                ys = slice(max(y - 2, 0), y + h + 2)
                xs = slice(max(x - 2, 0), x + w + 2)
                a = cv2.GaussianBlur(mask[ys, xs], (3, 3), 0).astype(np.float32)[..., None]
                a *= np.float32(1.0 / 255.0)
                frame[ys, xs] += (img[ys, xs].astype(np.float32) - frame[ys, xs]) * a
        frame *= np.float32(light[f] * cfg.exposure)
        if noise is not None:
            frame += noise.draw(rng)
        yield np.clip(frame, 0, 255).astype(np.uint8), mask, visible


class _NoiseBank:
    """Sensor noise frames, cheaply: a few padded fields of Gaussian noise (sigma, rounded
    to int8) drawn once; each frame takes one of them at a random offset (4 x 33 x 33
    combinations, so no pattern repeats visibly), all from the video's generator."""

    def __init__(
        self, rng: np.random.Generator, shape: tuple[int, int], sigma: float, k: int = 4
    ) -> None:
        h, w = shape
        self.shape = shape
        field = rng.standard_normal((k, h + 32, w + 32, 3), dtype=np.float32) * np.float32(sigma)
        self.fields = np.clip(np.rint(field), -127, 127).astype(np.int8)

    def draw(self, rng: np.random.Generator) -> NDArray[np.int8]:
        k = int(rng.integers(len(self.fields)))
        dy, dx = (int(v) for v in rng.integers(0, 33, 2))
        h, w = self.shape
        return self.fields[k, dy : dy + h, dx : dx + w]


def _visible_fraction(
    mask: NDArray[np.uint8], joints: NDArray[np.float64], scene: VideoScene, big: Camera
) -> float:
    """Share of the whole-body silhouette inside the frame: 1 when the mask does not touch
    the image border, else its area over that of a render on a 3x larger canvas."""
    if not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()):
        return 1.0 if mask.any() else 0.0
    full = int(np.count_nonzero(render_silhouette(joints, scene.layout, scene.body, big)))
    return float(np.count_nonzero(mask) / full) if full else 0.0


def video_truth(
    plan: VideoPlan,
    masks: NDArray[np.uint8],
    visible: NDArray[np.float64],
    scene: VideoScene,
    space: PoseSpace,
    sk: Skeleton,
    cfg: SynthVideoConfig,
    meta: Mapping[str, Any],
) -> dict[str, NDArray]:
    """Phase 4 of `make_synth_video`: the truth arrays (docs/DATASET.md) of a rendered plan.

    masks: (F, H, W) uint8 person masks; visible: (F,) visible fractions; meta: extra
    metadata entries (seed, mocap files).
    """
    cam, F = scene.cam, plan.n_frames
    valid = plan.valid
    pel = sk.names.index(space.pelvis)
    jidx = np.array([sk.names.index(n) for n in space.joint_names])
    present = masks.reshape(F, -1).any(axis=1)
    x = np.full((F, space.dim), np.nan)
    eul = np.full((F, len(space.euler_names)), np.nan)
    if valid.any():
        x[valid] = space.encode_rotations(plan.rot[valid], plan.R_eff[valid])
        eul[valid] = space.euler(x[valid])
    Xc = cam.to_camera(plan.pos)
    truth = {
        "x": x.astype(np.float32),
        "euler": eul.astype(np.float32),
        "joints_cam": (Xc[:, jidx] - Xc[:, pel : pel + 1]).astype(np.float32),
        "pelvis_cam": Xc[:, pel].astype(np.float32),
        "presence": present,
        "in_scene": valid,
        "visible_fraction": visible.astype(np.float32),
        "times_s": np.arange(F) / cfg.fps,
        "frame": np.arange(F),
        "clip": plan.clip,
        "direction_deg": plan.direction.astype(np.float32),
        "pass_index": plan.pass_index,
        "channels": plan.channels.astype(np.float32),
        "R_eff": plan.R_eff.astype(np.float32),
        "joint_names": np.array(space.joint_names),
        "parents": space.parents,
        "skeleton": np.array(sk.to_json()),
        "character": np.array(scene.body.name),
        "fps": np.array(cfg.fps),
        **cam.to_arrays("camera_"),
        **space.to_arrays(""),
        "metadata": np.array(
            json.dumps(
                {
                    "format_version": VIDEO_TRUTH_FORMAT,
                    "package_version": __version__,
                    **meta,
                    "config": to_dict(cfg),
                    "masks_stored": cfg.store_masks,
                    "licence": LICENCE_NOTE,
                }
            )
        ),
    }
    if cfg.store_masks:
        truth["masks"] = pack_masks(masks)
        truth["mask_shape"] = np.array([cfg.height, cfg.width], np.int64)
    return truth


def load_video_clips(
    mocap_paths: Sequence[str | Path], fps: float
) -> tuple[list[Motion], Skeleton]:
    """The clips of a synthetic video at `fps`, checked to share one skeleton."""
    if not mocap_paths:
        raise InputError("synth-video: no mocap files given")
    motions = [_load_common(Path(p), fps) for p in mocap_paths]
    sk = motions[0].skeleton
    for m in motions[1:]:
        if m.skeleton.names != sk.names:
            raise InputError(
                f"synth-video: clip {m.name} has another skeleton than {motions[0].name}"
            )
    return motions, sk


def prepare_video(
    mocap_paths: Sequence[str | Path],
    cfg: SynthVideoConfig,
    seed: int,
    pose_space: PoseSpace | None = None,
    bodies: Sequence[BodyModel] | None = None,
) -> tuple[VideoPlan, VideoScene, PoseSpace, Skeleton, np.random.Generator]:
    """Phases 1-2 of `make_synth_video` (plan the passes, build the scene), from the seed.

    Returns (plan, scene, pose space, skeleton, the generator to render with)."""
    all_bodies = list(bodies) if bodies is not None else load_bodies(CONFIG_DIR / "bodies")
    body = select_bodies(all_bodies, names=[cfg.character])[0]
    rng = np.random.default_rng(seed)
    motions, sk = load_video_clips(mocap_paths, cfg.fps)
    space = pose_space if pose_space is not None else PoseSpace.fit(motions)
    cam = video_camera(cfg, body)
    plan = plan_passes(motions, cfg, cam, body, sk.names.index(space.pelvis), rng)
    scene = build_scene(cfg, cam, body, as_layout(sk), rng)
    return plan, scene, space, sk, rng


def make_synth_video(
    mocap_paths: Sequence[str | Path],
    out_mp4: str | Path,
    out_truth_npz: str | Path,
    *,
    cfg: SynthVideoConfig = SynthVideoConfig(),
    seed: int = 0,
    pose_space: PoseSpace | None = None,
    bodies: Sequence[BodyModel] | None = None,
) -> dict[str, Any]:
    """Write a synthetic tracking clip and its per-frame ground truth.

    Each clip in `mocap_paths` becomes one pass of the character through the static
    camera's view along `cfg.directions` (see `SynthVideoConfig`), with `gap_s` of empty
    scene between passes, so the person leaves and re-enters the picture. The pose vectors
    use `pose_space` (default: a PoseSpace fitted on these clips); the truth also stores the
    file channels and the effective world->camera rotation per frame, so the pose vector of
    any other PoseSpace of the same skeleton is ``space.encode_rotations(local, R_eff)``
    (see `truth_pose_vectors`). Returns a summary dict (frames, present, seconds, bytes).

    Phases: `prepare_video` (`plan_passes`, `build_scene`), `render_frames` into the mp4,
    `video_truth` into the npz.
    """
    plan, scene, space, sk, rng = prepare_video(mocap_paths, cfg, seed, pose_space, bodies)
    F = plan.n_frames
    out_mp4, out_truth_npz = Path(out_mp4), Path(out_truth_npz)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    out_truth_npz.parent.mkdir(parents=True, exist_ok=True)
    meta = {"seed": seed, "mocap": [str(p) for p in mocap_paths]}
    truth = write_video(plan, scene, space, sk, cfg, rng, out_mp4, out_truth_npz, meta)
    return {
        "frames": F,
        "present": int(truth["presence"].sum()),
        "seconds": F / cfg.fps,
        "mp4_bytes": out_mp4.stat().st_size,
        "truth_bytes": out_truth_npz.stat().st_size,
    }


def write_video(
    plan: VideoPlan,
    scene: VideoScene,
    space: PoseSpace,
    sk: Skeleton,
    cfg: SynthVideoConfig,
    rng: np.random.Generator,
    out_mp4: Path,
    out_truth_npz: Path,
    meta: Mapping[str, Any],
) -> dict[str, NDArray]:
    """Phases 3-4 of `make_synth_video` for a prepared plan and scene: `render_frames` into
    the mp4 (the masks and visible fractions kept), `video_truth` into the npz (with `meta`);
    returns the truth arrays. (`directions` renders its bent walks through it too.)"""
    F = plan.n_frames
    masks = np.zeros((F, cfg.height, cfg.width), np.uint8)
    visible = np.zeros(F)
    writer = _open_writer(out_mp4, cfg.fps, (cfg.width, cfg.height))
    try:
        for f, (frame, mask, vis) in enumerate(render_frames(plan, scene, cfg, rng)):
            writer.write(frame)
            masks[f], visible[f] = mask, vis
    finally:
        writer.release()
    truth = video_truth(plan, masks, visible, scene, space, sk, cfg, meta)
    np.savez_compressed(out_truth_npz, **truth)
    return truth


def truth_pose_vectors(truth: Mapping[str, NDArray], space: PoseSpace) -> NDArray[np.float64]:
    """Re-encode a synth-video truth's poses in another PoseSpace of the same skeleton.

    Returns (F, space.dim), NaN rows where no person is in the scene.
    """
    sk = Skeleton.from_json(str(np.asarray(truth["skeleton"])[()]))
    ch = np.asarray(truth["channels"], float)
    valid = np.asarray(truth["in_scene"], bool)
    x = np.full((len(ch), space.dim), np.nan)
    if valid.any():
        local = sk.local_rotations_from_channels(ch[valid])
        x[valid] = space.encode_rotations(local, np.asarray(truth["R_eff"], float)[valid])
    return x


def character_sheet(
    motion: Motion,
    bodies: Sequence[BodyModel],
    frame: int = 40,
    views: Sequence[float] = (0.0, 90.0, 45.0),
    size: tuple[int, int] = (240, 300),
    distance: float = 2700.0,
) -> NDArray[np.uint8]:
    """Contact sheet (BGR image) of every body in `bodies` in the same pose and cameras.

    One row per azimuth in `views` (shaded person on light grey), plus, under the first
    row, the binary silhouettes. size: (width, height) of each cell.
    """
    J = motion.joint_positions()[frame]
    layout = as_layout(motion.skeleton)
    pel = layout.pelvis
    rows = []
    for v, az in enumerate(views):
        cam = camera_from_view(az, 8.0, distance, 50.0, size[0], size[1], J[pel])
        cells, sils = [], []
        for b in bodies:
            img, mask = render_person(J, layout, b, cam)
            img = img.copy()
            img[mask == 0] = 235
            cv2.putText(
                img,
                f"{b.name} ({b.split})",
                (5, 18),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.5,
                (0, 0, 0),
                1,
                cv2.LINE_AA,
            )
            cells.append(img)
            sils.append(cv2.cvtColor(mask, cv2.COLOR_GRAY2BGR))
        rows.append(np.hstack(cells))
        if v == 0:
            rows.append(np.hstack(sils))
    return np.vstack(rows)


#: Clips of the embedded demo (held out of the default training set: unseen motion) and its
#: settings (a test character: unseen body).
DEMO_CLIPS = ("dataset-1_walk_proud_001.bvh", "dataset-1_walk_proud_002.bvh")
DEMO_CONFIG = SynthVideoConfig(
    character="hana", distance=3000.0, margin=300.0, duration_s=12.0, gap_s=0.7, start_empty=True
)
DEMO_DIR = Path(__file__).resolve().parent / "data"


def make_demo(
    mocap_dir: str | Path, out_dir: str | Path = DEMO_DIR, seed: int = 0
) -> dict[str, Any]:
    """Regenerate the embedded demo: out_dir/demo.mp4 + out_dir/demo_truth.npz."""
    out = Path(out_dir)
    paths = [Path(mocap_dir) / c for c in DEMO_CLIPS]
    return make_synth_video(
        paths, out / "demo.mp4", out / "demo_truth.npz", cfg=DEMO_CONFIG, seed=seed
    )
