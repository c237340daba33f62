"""Synthetic training/test sets (`mocapcam synth`) and tracking videos (`mocapcam synth-video`).

Paper §1 / Fig. 1 and Fig. 4: silhouettes synthesised from real motion-capture poses on
several body models, with a train set, test set A (characters never used in training),
test set B (trained characters, motion clips never used in training) and C (a subset of
the training set). Fig. 7-8: a sequence in which the subject leaves the field of view
several times. The on-disk formats are documented in docs/DATASET.md.
"""

from __future__ import annotations

import fnmatch
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from . import __version__
from .bodies import BodyModel, load_bodies, select_bodies
from .camera import Camera, CameraConfig, camera_from_view, sample_camera
from .config import CONFIG_DIR, check, to_dict
from .errors import InputError, ModelError
from .motion import Motion, Skeleton, list_motion_files, load_motion, resample
from .pose import PoseSpace
from .render import (
    RenderConfig,
    as_layout,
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

    def __post_init__(self) -> None:
        check(1.0 <= self.fps <= 240.0, "fps", "must be in [1, 240]", self.fps)
        check(self.frame_step >= 1, "frame_step", "must be >= 1", self.frame_step)
        check(
            1 <= self.views_per_frame <= 64,
            "views_per_frame",
            "must be in [1, 64]",
            self.views_per_frame,
        )
        check(0.0 <= self.c_fraction <= 1.0, "c_fraction", "must be in [0, 1]", self.c_fraction)
        check(self.cross_frame_step >= 1, "cross_frame_step", "must be >= 1", self.cross_frame_step)
        for key in ("max_train", "max_test_a", "max_test_b", "max_test_d", "max_test_e"):
            check(getattr(self, key) >= 0, key, "must be >= 0", getattr(self, key))
        check(
            len(self.canvas) == 2 and min(self.canvas) >= 16,
            "canvas",
            "must be (height, width) with both >= 16",
            self.canvas,
        )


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
) -> dict[str, NDArray]:
    """Render `views_per_frame` random views of each of `frames` of `motion`.

    Each view: a camera from sample_camera around the frame's pelvis and a character drawn
    uniformly from `bodies`. Returns per-row arrays (N = len(frames) * views): masks (N, h, w),
    x (N, P), joints_cam (N, J', 3), character (N,), frame (N,), bbox (N, 4), K/R_cw (N,3,3),
    t (N, 3).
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
    cams = [
        sample_camera(rng, cfg.camera, pos[f, pel], NOMINAL_HEIGHT_MM * bodies[b].height_scale)
        for f, b in zip(row_f, body_i)
    ]
    R = np.stack([c.R_cw for c in cams])
    t = np.stack([c.t for c in cams])
    Xc = np.einsum("nij,nkj->nki", R, pos[row_f]) + t[:, None]  # (N, J, 3) camera frame
    f_ref = 1000.0
    ref = Camera(
        f_ref, f_ref, 0.0, 0.0, cfg.camera.width, cfg.camera.height, np.eye(3), np.zeros(3)
    )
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
                parts.append(render_views(m, fr, job.bodies, space, cfg, rng))
                clips.append(np.full(len(fr) * cfg.views_per_frame, m.name))
            bar.update(1)
    return _concat(parts, clips, space, cfg)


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
        _SplitJob("train", train_m, pools["train"], cfg.max_train, seeds[0]),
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
    per_split = {j.split: _render_split(j, space, cfg, bar) for j in jobs}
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
    }


# --------------------------------------------------------------------------------------
# synthetic tracking videos
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SynthVideoConfig:
    """`mocapcam synth-video`: one character walking across a static camera's view.

    character: body model name (default a test character). width/height/fps: the video.
    fov: vertical field of view (deg); distance: camera to walking line (mm); elevation:
    camera elevation (deg); wall_distance: the background wall's distance behind the
    walking line (mm; places the wall/floor edge in the image). Each mocap clip is one pass across the view (alternating
    direction), cut to the frames whose pelvis is within the view's half-width + `margin`
    (mm) of the centre; `gap_s` seconds of empty scene separate passes (and start the video
    when `start_empty`). duration_s: total length cap (0 = all passes). noise_sigma: sensor
    noise (grey levels); light_amplitude / light_period_s: slow global lighting change.
    store_masks: include the per-frame ground-truth masks (packbits) in the truth file.
    """

    character: str = "hana"
    width: int = 640
    height: int = 360
    fps: float = 30.0
    fov: float = 50.0
    distance: float = 3300.0
    elevation: float = 4.0
    wall_distance: float = 1500.0
    margin: float = 600.0
    gap_s: float = 0.8
    start_empty: bool = False
    duration_s: float = 0.0
    noise_sigma: float = 2.0
    light_amplitude: float = 0.05
    light_period_s: float = 6.0
    store_masks: bool = True

    def __post_init__(self) -> None:
        check(
            self.width >= 64 and self.height >= 64,
            "width",
            "video size must be >= 64 px",
            (self.width, self.height),
        )
        check(1.0 <= self.fps <= 120.0, "fps", "must be in [1, 120]", self.fps)
        check(10.0 <= self.fov <= 100.0, "fov", "must be in [10, 100] degrees", self.fov)
        check(
            1000.0 <= self.distance <= 20000.0,
            "distance",
            "must be in [1000, 20000] mm",
            self.distance,
        )
        check(
            -30.0 <= self.elevation <= 60.0,
            "elevation",
            "must be in [-30, 60] degrees",
            self.elevation,
        )
        check(self.wall_distance >= 0.0, "wall_distance", "must be >= 0 mm", self.wall_distance)
        check(self.margin >= 0.0, "margin", "must be >= 0 mm", self.margin)
        check(self.gap_s >= 0.0, "gap_s", "must be >= 0 s", self.gap_s)
        check(self.duration_s >= 0.0, "duration_s", "must be >= 0 s (0 = no cap)", self.duration_s)
        check(
            0.0 <= self.noise_sigma <= 50.0, "noise_sigma", "must be in [0, 50]", self.noise_sigma
        )
        check(
            0.0 <= self.light_amplitude < 0.5,
            "light_amplitude",
            "must be in [0, 0.5)",
            self.light_amplitude,
        )
        check(self.light_period_s > 0.0, "light_period_s", "must be > 0 s", self.light_period_s)


def textured_background(
    width: int, height: int, rng: np.random.Generator, horizon: int | None = None
) -> NDArray[np.uint8]:
    """A static indoor-like scene (H, W, 3) BGR: a brick wall meeting the floor at image row
    `horizon` (default about 2/3 down), boxes standing on the floor, multi-scale texture."""
    img = np.zeros((height, width, 3), np.float32)
    if horizon is None:
        horizon = int(height * rng.uniform(0.62, 0.7))
    horizon = int(np.clip(horizon, height // 4, height - 4))
    wall = rng.uniform(120, 190, 3)
    floor = rng.uniform(60, 120, 3)
    img[:horizon] = wall
    img[horizon:] = floor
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
    ramp = np.linspace(1.08, 0.9, width, dtype=np.float32)[None, :, None]
    img *= ramp
    for s in (4, 16, 64):
        n = rng.standard_normal((height // s + 2, width // s + 2)).astype(np.float32)
        img += cv2.resize(n, (width, height), interpolation=cv2.INTER_CUBIC)[..., None] * (
            6.0 / s**0.3
        )
    return np.clip(img, 0, 255).astype(np.uint8)


def _yaw(angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class _FfmpegH264Writer:
    """Frames piped into imageio-ffmpeg's bundled ffmpeg as H.264 (yuv420p, faststart): an mp4
    that browsers and the Rerun viewer play as a video asset (OpenCV's own 'mp4v' MPEG-4
    Part 2 is not playable there)."""

    def __init__(self, exe: str, path: Path, fps: float, size: tuple[int, int]) -> None:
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
                "medium",
                "-crf",
                "23",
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


def _open_writer(path: Path, fps: float, size: tuple[int, int]) -> Any:
    try:
        import imageio_ffmpeg

        return _FfmpegH264Writer(imageio_ffmpeg.get_ffmpeg_exe(), path, fps, size)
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

    Each clip in `mocap_paths` becomes one pass of the character across the static camera
    (the walk is rotated about the vertical to run along the image x axis, alternately
    left-to-right and right-to-left, and centred on the view), with `gap_s` of empty scene
    between passes, so the person leaves and re-enters the picture. The pose vectors use
    `pose_space` (default: a PoseSpace fitted on these clips); the truth also stores the
    file channels and the effective world->camera rotation per frame, so the pose vector of
    any other PoseSpace of the same skeleton is ``space.encode_rotations(local, R_eff)``
    (see `truth_pose_vectors`). Returns a summary dict (frames, present, seconds, bytes).
    """
    if not mocap_paths:
        raise InputError("synth-video: no mocap files given")
    all_bodies = list(bodies) if bodies is not None else load_bodies(CONFIG_DIR / "bodies")
    body = select_bodies(all_bodies, names=[cfg.character])[0]
    rng = np.random.default_rng(seed)
    motions = [_load_common(Path(p), cfg.fps) for p in mocap_paths]
    sk = motions[0].skeleton
    for m in motions[1:]:
        if m.skeleton.names != sk.names:
            raise InputError(
                f"synth-video: clip {m.name} has another skeleton than {motions[0].name}"
            )
    space = pose_space if pose_space is not None else PoseSpace.fit(motions)
    layout = as_layout(sk)
    pel = sk.names.index(space.pelvis)
    jidx = np.array([sk.names.index(n) for n in space.joint_names])
    target = np.array([0.0, 900.0 * body.height_scale, 0.0])
    cam = camera_from_view(0.0, cfg.elevation, cfg.distance, cfg.fov, cfg.width, cfg.height, target)
    right = cam.R_cw[0] * np.array([1.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    half_w = cfg.distance * (cfg.width / 2) / cam.fx
    gap = round(cfg.gap_s * cfg.fps)
    max_frames = round(cfg.duration_s * cfg.fps) if cfg.duration_s > 0 else None

    # plan: a list of (motion index or -1 for empty, frame, yaw, shift)
    seg_pos, seg_rot, seg_ch, seg_clip, seg_valid, seg_Reff = [], [], [], [], [], []
    C = motions[0].channels.shape[1]

    def add_empty(k: int) -> None:
        J = sk.n_joints
        seg_pos.append(np.full((k, J, 3), np.nan))
        seg_rot.append(np.tile(np.eye(3), (k, J, 1, 1)))
        seg_ch.append(np.full((k, C), np.nan))
        seg_clip.append(np.full(k, ""))
        seg_valid.append(np.zeros(k, bool))
        seg_Reff.append(np.tile(cam.R_cw, (k, 1, 1)))

    if cfg.start_empty and gap:
        add_empty(gap)
    for i, m in enumerate(motions):
        pos = m.joint_positions()
        root = pos[:, pel]
        d = (root[-1] - root[0]) * np.array([1.0, 0.0, 1.0])
        direction = right if i % 2 == 0 else -right
        if np.linalg.norm(d) < 300.0:
            yaw = rng.uniform(-np.pi, np.pi)
        else:
            # _yaw(a) adds a to the heading atan2(x, z): turn the walk onto `direction`
            yaw = math.atan2(direction[0], direction[2]) - math.atan2(d[0], d[2])
        Ry = _yaw(yaw)
        mid = 0.5 * (root[0] + root[-1]) * np.array([1.0, 0.0, 1.0])
        world = (pos - mid) @ Ry.T
        lateral = world[:, pel] @ right
        keep = np.flatnonzero(np.abs(lateral) <= half_w + cfg.margin)
        if len(keep) == 0:
            continue
        keep = np.arange(keep[0], keep[-1] + 1)
        seg_pos.append(world[keep])
        seg_rot.append(m.local_rotations()[keep])
        seg_ch.append(m.channels[keep])
        seg_clip.append(np.full(len(keep), m.name))
        seg_valid.append(np.ones(len(keep), bool))
        seg_Reff.append(np.tile(cam.R_cw @ Ry, (len(keep), 1, 1)))
        if gap and i < len(motions) - 1:
            add_empty(gap)
    pos_all = np.concatenate(seg_pos)
    rot_all = np.concatenate(seg_rot)
    ch_all = np.concatenate(seg_ch)
    clip_all = np.concatenate(seg_clip)
    valid = np.concatenate(seg_valid)
    R_eff = np.concatenate(seg_Reff)
    if max_frames is not None:
        pos_all, rot_all, ch_all, clip_all, valid, R_eff = (
            a[:max_frames] for a in (pos_all, rot_all, ch_all, clip_all, valid, R_eff)
        )
    F = len(valid)

    wall_base = cam.project(np.array([[0.0, 0.0, -cfg.wall_distance]]))[0, 1]
    bg = textured_background(cfg.width, cfg.height, rng, round(wall_base)).astype(np.float32)
    out_mp4, out_truth_npz = Path(out_mp4), Path(out_truth_npz)
    out_mp4.parent.mkdir(parents=True, exist_ok=True)
    out_truth_npz.parent.mkdir(parents=True, exist_ok=True)
    writer = _open_writer(out_mp4, cfg.fps, (cfg.width, cfg.height))
    masks = np.zeros((F, cfg.height, cfg.width), np.uint8)
    visible = np.zeros(F)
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
    try:
        for f in range(F):
            frame = bg.copy()
            if valid[f]:
                img, mask = render_person(pos_all[f], layout, body, cam)
                masks[f] = mask
                full = int(np.count_nonzero(render_silhouette(pos_all[f], layout, body, big)))
                visible[f] = np.count_nonzero(mask) / full if full else 0.0
                alpha = cv2.GaussianBlur(mask, (3, 3), 0).astype(np.float32)[..., None] / 255.0
                frame = frame * (1.0 - alpha) + img.astype(np.float32) * alpha
            frame = frame * light[f] + rng.normal(0.0, cfg.noise_sigma, frame.shape).astype(
                np.float32
            )
            writer.write(np.clip(frame, 0, 255).astype(np.uint8))
    finally:
        writer.release()

    present = masks.reshape(F, -1).any(axis=1)
    x = np.full((F, space.dim), np.nan)
    if valid.any():
        x[valid] = space.encode_rotations(rot_all[valid], R_eff[valid])
    eul = np.full((F, len(space.euler_names)), np.nan)
    if valid.any():
        eul[valid] = space.euler(x[valid])
    Xc = cam.to_camera(pos_all)
    truth = {
        "x": x.astype(np.float32),
        "euler": eul.astype(np.float32),
        "joints_cam": (Xc[:, jidx] - Xc[:, pel : pel + 1]).astype(np.float32),
        "pelvis_cam": Xc[:, pel].astype(np.float32),
        "presence": present,
        "in_scene": valid,
        "visible_fraction": visible.astype(np.float32),
        "times_s": times,
        "frame": np.arange(F),
        "clip": clip_all,
        "channels": ch_all.astype(np.float32),
        "R_eff": R_eff.astype(np.float32),
        "joint_names": np.array(space.joint_names),
        "parents": space.parents,
        "skeleton": np.array(sk.to_json()),
        "character": np.array(body.name),
        "fps": np.array(cfg.fps),
        **cam.to_arrays("camera_"),
        **space.to_arrays(""),
        "metadata": np.array(
            json.dumps(
                {
                    "format_version": VIDEO_TRUTH_FORMAT,
                    "package_version": __version__,
                    "seed": seed,
                    "config": to_dict(cfg),
                    "mocap": [str(p) for p in mocap_paths],
                    "masks_stored": cfg.store_masks,
                    "licence": LICENCE_NOTE,
                }
            )
        ),
    }
    if cfg.store_masks:
        truth["masks"] = pack_masks(masks)
        truth["mask_shape"] = np.array([cfg.height, cfg.width], np.int64)
    np.savez_compressed(out_truth_npz, **truth)
    return {
        "frames": F,
        "present": int(present.sum()),
        "seconds": F / cfg.fps,
        "mp4_bytes": out_mp4.stat().st_size,
        "truth_bytes": out_truth_npz.stat().st_size,
    }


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
