"""The background stage's condition suite (issue 10.1) and its evaluation.

Each `Condition` is a short `synth-video` clip rendered under one difficulty: clothing
grey / black / white / of the wall's own hue, plain and textured walls, cast floor
shadows, lighting drift, sensor noise, a person partly outside the frame, a person in view
and nearly still from the first frame, 640x480 and 1280x720. Every clip is deterministic
from its seed and uses held-out motion (the `*_proud_*` clips) and test characters (gus,
hana).

- `render_condition`: the clip's frames, ground-truth masks and visible fractions;
- `condition_masks` (contract 7): frames, ground-truth masks and the background stage's
  masks for one condition (for error models of the stage and presence ROCs);
- `evaluate_background`: score the stage on any clip with ground truth (a video file or
  frames in memory);
- `evaluate_conditions` / `format_table`: the per-condition table of
  `mocapcam eval-background`;
- `time_background`: ms per frame of the stage alone on a condition's frames.

The stage itself lives in `mocapcam.background`; this module only renders and scores.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from .background import BackgroundConfig, BackgroundSubtractor
from .containers import Frame, Silhouette
from .errors import InputError, ShapeError
from .synth import SynthVideoConfig, _open_writer, prepare_video, render_frames

__all__ = [
    "CONDITIONS",
    "HELD_OUT",
    "Condition",
    "ConditionClip",
    "condition_masks",
    "evaluate_background",
    "evaluate_conditions",
    "format_table",
    "mask_iou",
    "render_condition",
    "silhouette_full_mask",
    "time_background",
]

#: Bandai clips of the suite: held out of the default training set (`*_proud_*`).
WALKS = ("dataset-1_walk_proud_001", "dataset-1_walk_proud_002")
TURNS = ("dataset-1_walk-left_proud_001", "dataset-1_walk-right_proud_001")
#: A light grey wall (B, G, R) for the same-hue cases (issue 10: grey coat, grey wall).
LIGHT_GREY = (176, 178, 180)


@dataclass(frozen=True)
class Condition:
    """One clip of the suite: a name, what it tests, the video settings, the clips, a seed.

    video: `SynthVideoConfig` field overrides (on top of `BASE`); min_visible: frames with
    at least this visible fraction of the body are scored for IoU (a sliver of a person at
    the border is legitimately missed).
    """

    name: str
    description: str
    video: dict[str, Any] = field(default_factory=dict)
    clips: tuple[str, ...] = WALKS
    seed: int = 0
    min_visible: float = 0.8
    #: x264 constant rate factor of the H.264 round trip (23 = synth-video's; larger =
    #: lower bitrate, more codec artefacts).
    crf: int = 23
    #: Held out: not looked at while tuning the stage; reported separately.
    held_out: bool = False

    def config(self) -> SynthVideoConfig:
        return dataclasses.replace(BASE, **self.video)


#: What every condition starts from: 640x480, 30 fps, an empty start, two passes with a
#: gap, 9 s at most.
BASE = SynthVideoConfig(
    width=640,
    height=480,
    character="gus",
    start_empty=True,
    gap_s=1.0,
    duration_s=8.0,
    margin=300.0,
    store_masks=True,
)

_DEPTH = (90.0, -90.0)  # towards the camera, then away
_GREY = {"clothing": "grey", "wall_colour": LIGHT_GREY}

CONDITIONS: tuple[Condition, ...] = (
    Condition("own-textured", "own clothes, textured wall (reference)", {}, seed=1),
    Condition(
        "grey-plain-towards",
        "grey clothes on a plain light grey wall, walking towards / away (issue 10 hard case)",
        {**_GREY, "wall": "plain", "directions": _DEPTH},
        seed=2,
    ),
    Condition(
        "grey-textured",
        "grey clothes on a textured light grey wall, across",
        {**_GREY, "character": "hana"},
        seed=3,
    ),
    Condition("black", "black clothes, textured wall", {"clothing": "black"}, seed=4),
    Condition(
        "white",
        "white clothes, light grey plain wall",
        {"clothing": "white", "wall": "plain", "wall_colour": LIGHT_GREY},
        seed=5,
    ),
    Condition(
        "wall-hue-plain",
        "clothes of the wall's own hue, 15% darker, plain wall (MOG2 calls it shadow)",
        {"clothing": "wall", "wall": "plain", "directions": (45.0, -135.0)},
        seed=6,
    ),
    Condition(
        "shadows",
        "cast floor shadows (must be removed), own clothes",
        {"shadow_strength": 0.5, "character": "hana"},
        seed=7,
    ),
    Condition(
        "shadows-wall-hue",
        "cast floor shadows and clothes of the wall's hue (shadow removed, clothes kept)",
        {"shadow_strength": 0.5, "clothing": "wall", "wall": "plain", "directions": (0.0, 135.0)},
        seed=8,
    ),
    Condition(
        "light-drift",
        "slow lighting drift of +-15% over 8 s",
        {"light_amplitude": 0.15, "light_period_s": 8.0},
        seed=9,
    ),
    Condition("noise", "sensor noise sigma 7 grey levels", {"noise_sigma": 7.0}, seed=10),
    Condition(
        "partly-outside",
        "walking towards / away along the image border, part of the body outside",
        {"directions": _DEPTH, "offset": 0.9, "character": "hana"},
        seed=11,
        min_visible=0.4,
    ),
    Condition(
        "still-start",
        "in view from frame 0, standing nearly still for 4 s, then walking off",
        {"start_still_s": 4.0, "start_empty": False, "duration_s": 9.0},
        clips=TURNS,
        seed=12,
    ),
    Condition(
        "turning-720p",
        "1280x720, turning walks (walk-left / walk-right)",
        {"width": 1280, "height": 720, "character": "hana", "duration_s": 6.0},
        clips=TURNS,
        seed=13,
    ),
    Condition(
        "grey-720p",
        "1280x720, grey clothes on a textured light grey wall, diagonal walks",
        {"width": 1280, "height": 720, **_GREY, "directions": (-45.0, 135.0), "duration_s": 6.0},
        seed=14,
    ),
    # low bitrates (issue 10.1: web and phone footage is often heavily compressed): x264's
    # 8x8 / 16x16 blocks, smeared chroma and ringing at edges at crf 32-36
    Condition(
        "lowbit-textured",
        "own clothes, textured wall, H.264 at crf 35",
        {"directions": (45.0, -135.0)},
        seed=15,
        crf=35,
    ),
    Condition(
        "lowbit-shadows",
        "cast floor shadows, grey clothes, textured light grey wall, H.264 at crf 33",
        {**_GREY, "shadow_strength": 0.5, "directions": (0.0, 180.0)},
        seed=16,
        crf=33,
    ),
    Condition(
        "lowbit-plain-shadows",
        "cast floor shadows, own clothes, plain wall, diagonal walks, H.264 at crf 36",
        {"shadow_strength": 0.45, "wall": "plain", "directions": (-45.0, 135.0)},
        seed=17,
        crf=36,
    ),
)


#: Held out (issue 10.1, contract 4): conditions the stage was not tuned on, reported apart.
#: Other clothing / wall colours, a second wall pattern, other motions, a darker room,
#: another camera distance and height, a lower video bitrate.
HELD_OUT: tuple[Condition, ...] = (
    Condition(
        "held-blue-wall-hue",
        "clothes of a blue brick wall's own hue, diagonal walks, hana",
        {
            "clothing": "wall",
            "wall_colour": (150, 110, 80),
            "character": "hana",
            "directions": (135.0, -45.0),
        },
        seed=101,
        held_out=True,
    ),
    Condition(
        "held-dark-room",
        "a room at 45% exposure (same sensor noise), own clothes, running / dashing",
        {"exposure": 0.45, "noise_sigma": 3.0},
        clips=("dataset-1_run_proud_001", "dataset-1_dash_proud_001"),
        seed=102,
        held_out=True,
    ),
    Condition(
        "held-near-high",
        "camera higher (20 degrees down) and nearer (2.4 m), grey clothes on light grey",
        {**_GREY, "distance": 2400.0, "elevation": 20.0, "directions": (30.0, -150.0)},
        seed=103,
        held_out=True,
    ),
    Condition(
        "held-panels-low-bitrate",
        "board-panel wall, cast shadows, H.264 at crf 34 (a low bitrate)",
        {"wall": "panels", "shadow_strength": 0.4, "character": "hana"},
        seed=104,
        crf=34,
        held_out=True,
    ),
    Condition(
        "held-panels-far-720p",
        "1280x720, board-panel wall, person far (4.5 m), walking back and sideways",
        {
            "width": 1280,
            "height": 720,
            "wall": "panels",
            "distance": 4500.0,
            "directions": (-90.0, 180.0),
            "duration_s": 6.0,
        },
        clips=("dataset-1_walk-back_proud_001", "dataset-1_walk_proud_002"),
        seed=105,
        held_out=True,
    ),
)
CONDITIONS = CONDITIONS + HELD_OUT


def condition(name: str) -> Condition:
    """The suite's condition called `name` (InputError naming the known ones otherwise)."""
    for c in CONDITIONS:
        if c.name == name:
            return c
    raise InputError(
        f"unknown condition {name!r} (expected one of {', '.join(c.name for c in CONDITIONS)})"
    )


def _clip_paths(cond: Condition, mocap_dir: Path) -> list[Path]:
    paths = [Path(mocap_dir) / f"{c}.bvh" for c in cond.clips]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        raise InputError(f"condition {cond.name}: mocap file not found: {missing[0]}")
    return paths


def render_condition(
    cond: Condition, mocap_dir: str | Path, seed: int | None = None
) -> tuple[Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8], float]], int]:
    """The condition's frames, lazily: (iterator of (frame (H, W, 3) uint8 BGR, truth mask
    (H, W) uint8 255 = person, visible fraction), number of frames). seed: default the
    condition's own; the same seed gives the same frames."""
    cfg = cond.config()
    s = cond.seed if seed is None else seed
    plan, scene, _, _, rng = prepare_video(_clip_paths(cond, Path(mocap_dir)), cfg, s)
    return render_frames(plan, scene, cfg, rng), plan.n_frames


def _encode(
    frames: Iterable[NDArray[np.uint8]], size: tuple[int, int], fps: float, path: Path, crf: int
) -> None:
    """Encode frames as the synth-video mp4 does (H.264, x264 `crf`) into `path`."""
    writer = _open_writer(path, fps, size, preset="veryfast", crf=crf)
    try:
        for f in frames:
            writer.write(f)
    finally:
        writer.release()


def _decode(path: Path) -> list[Frame]:
    """The clip's frames as `mocapcam run video` hands them to the background stage (the
    video source's `Frame`s: PyAV's planes, read at the processing scale), so that the
    condition suite scores the stage on the path a run takes."""
    from .sources import open_source  # the I/O module owns the decoders

    return list(open_source("video", path))


def _cache_key(cond: Condition, seed: int | None, encode: bool) -> str:
    """A name for the rendered clip of `cond`: its name and a hash of what renders it."""
    import hashlib

    from . import __version__

    what = repr((cond.config(), cond.clips, cond.seed if seed is None else seed, encode))
    what += repr((cond.crf if encode else None, __version__))
    return f"{cond.name}-{hashlib.sha1(what.encode()).hexdigest()[:12]}"


def _rendered(
    cond: Condition, mocap_dir: str | Path, seed: int | None, encode: bool, cache: Path | None
) -> tuple[Sequence[Frame] | NDArray[np.uint8], NDArray[np.bool_], NDArray[np.float64]]:
    """(frames as the stage sees them: the decoded mp4's `Frame`s, or (T, H, W, 3) BGR
    without `encode`; truth (T, H, W) bool; visible (T,)).

    cache: a folder keeping each rendered clip (the mp4 after the round trip and an npz of
    packbits truth masks; uncompressed frames (.npy) without `encode`): a second call with
    the same condition, seed and package version decodes it instead of rendering.
    """
    vcfg = cond.config()
    H, W = vcfg.height, vcfg.width
    paths = None
    if cache is not None:
        cache = Path(cache)
        cache.mkdir(parents=True, exist_ok=True)
        key = _cache_key(cond, seed, encode)
        paths = (cache / f"{key}.{'mp4' if encode else 'npy'}", cache / f"{key}.npz")
        if paths[0].is_file() and paths[1].is_file():
            with np.load(paths[1], allow_pickle=False) as z:
                truth = np.unpackbits(z["truth"], axis=1, count=H * W).reshape(-1, H, W) > 0
                visible = z["visible"]
            frames: Sequence[Frame] | NDArray[np.uint8] = (
                _decode(paths[0]) if encode else np.asarray(np.load(paths[0], mmap_mode="r"))
            )
            if len(frames) != len(truth):
                raise InputError(
                    f"{paths[0]}: cached clip has {len(frames)} frames, its truth {len(truth)}"
                )
            return frames, truth, visible
    it, n = render_condition(cond, mocap_dir, seed)
    truth = np.zeros((n, H, W), bool)
    visible = np.zeros(n)
    rendered = np.zeros((n, H, W, 3), np.uint8)
    for t, (img, mask, vis) in enumerate(it):
        rendered[t], truth[t], visible[t] = img, mask > 0, vis
    frames = rendered
    with tempfile.TemporaryDirectory(prefix="mocapcam-cond-") as tmp:
        if encode:
            mp4 = Path(tmp) / "clip.mp4"
            _encode(rendered, (W, H), vcfg.fps, mp4, cond.crf)
            frames = _decode(mp4)
            if len(frames) != n:
                raise InputError(f"condition {cond.name}: decoded {len(frames)} of {n} frames")
        if paths is not None:  # written beside the target, renamed when complete
            part = paths[0].with_name(paths[0].name + ".partial")
            if encode:
                shutil.copyfile(mp4, part)
            else:
                with part.open("wb") as fh:
                    np.save(fh, rendered)
            partz = paths[1].with_name(paths[1].name + ".partial.npz")
            np.savez(partz, truth=np.packbits(truth.reshape(n, -1), axis=1), visible=visible)
            part.replace(paths[0])
            partz.replace(paths[1])
    return frames, truth, visible


def prime_like_a_file(
    sub: BackgroundSubtractor,
    frames: Sequence[Frame] | NDArray[np.uint8],
    fps: float = 30.0,
    span_s: float = 20.0,
) -> None:
    """Prime `sub` as `mocapcam run video` does for a file (`VideoSource.sample_frames`):
    `prime_frames` frames spread evenly over the first `span_s` seconds."""
    total = min(len(frames), round(span_s * fps))
    k = min(sub.cfg.prime_frames, total)
    if k > 0:
        sub.prime([frames[i] for i in np.linspace(0, total - 1, k).round().astype(int)])


def _images(frames: Sequence[Frame] | NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(T, H, W, 3) BGR of the frames (a Frame converts on this first access)."""
    if isinstance(frames, np.ndarray):
        return frames
    return np.stack([f.image for f in frames])


@dataclass(frozen=True)
class ConditionClip:
    """One rendered condition with the background stage's output (contract 7).

    frames: (T, H, W, 3) uint8 BGR (None unless asked for); truth: (T, H, W) bool person
    masks; pipeline: (T, H, W) bool masks of the background stage (full-frame size);
    presence: (T,) bool, some person pixel in the frame; detected: (T,) bool, the stage
    reported a person; visible: (T,) float fraction of the body inside the frame;
    scored: (T,) bool, frames scored for IoU (visible >= the condition's min_visible);
    ms_per_frame: the stage's CPU time per frame (`apply` only, priming excluded).
    """

    name: str
    frames: NDArray[np.uint8] | None
    truth: NDArray[np.bool_]
    pipeline: NDArray[np.bool_]
    presence: NDArray[np.bool_]
    detected: NDArray[np.bool_]
    visible: NDArray[np.float64]
    scored: NDArray[np.bool_]
    ms_per_frame: float


def condition_masks(
    cond: Condition | str,
    mocap_dir: str | Path,
    *,
    cfg: BackgroundConfig | None = None,
    seed: int | None = None,
    encode: bool = True,
    keep_frames: bool = False,
    cache: str | Path | None = None,
    prime: bool = True,
) -> ConditionClip:
    """Render a condition clip and run the background stage over it (contract 7).

    The stage sees the clip as `mocapcam run video` does: as a seekable file (primed with
    the whole clip, `BackgroundSubtractor.prime`) and, with `encode`, after an H.264
    round trip. cfg: the stage's settings (default config); keep_frames: also return the
    (T, H, W, 3) frames (memory: 0.9 MB per 640x480 frame); cache: a folder of rendered
    clips (`_rendered`); prime: False = as live input (no priming).
    """
    cond = condition(cond) if isinstance(cond, str) else cond
    frames, truth, visible = _rendered(
        cond, mocap_dir, seed, encode, None if cache is None else Path(cache)
    )
    n, H, W = truth.shape
    sub = BackgroundSubtractor(cfg)
    if prime:
        prime_like_a_file(sub, frames, cond.config().fps)
    pipeline = np.zeros((n, H, W), bool)
    detected = np.zeros(n, bool)
    spent = 0.0
    for t in range(n):
        t0 = time.process_time()
        sil = sub.apply(frames[t])
        spent += time.process_time() - t0
        detected[t] = sil.present
        pipeline[t] = silhouette_full_mask(sil, (H, W))
    presence = truth.reshape(n, -1).any(1)
    return ConditionClip(
        name=cond.name,
        frames=_images(frames) if keep_frames else None,
        truth=truth,
        pipeline=pipeline,
        presence=presence,
        detected=detected,
        visible=visible,
        scored=presence & (visible >= cond.min_visible),
        ms_per_frame=1000.0 * spent / max(n, 1),
    )


# ---------------------------------------------------------------------- scoring
def silhouette_full_mask(sil: Silhouette, shape: tuple[int, int]) -> NDArray[np.bool_]:
    """The silhouette's mask resampled to full-frame `shape` (H, W); returns bool (H, W)."""
    H, W = shape
    if not sil.present:
        return np.zeros((H, W), bool)
    if sil.mask.shape == (H, W):
        return sil.mask > 127
    return cv2.resize(sil.mask, (W, H), interpolation=cv2.INTER_LINEAR) > 127


def mask_iou(a: NDArray, b: NDArray) -> float:
    """Intersection over union of two boolean-like masks of the same shape (h, w).

    Two empty masks give 1.0.
    """
    if a.shape != b.shape:
        raise ShapeError(f"masks must have the same shape, got {a.shape} and {b.shape}")
    a, b = a.astype(bool), b.astype(bool)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def clip_scores(clip: ConditionClip) -> dict[str, float]:
    """Scores of one condition: mean / 5th percentile / min IoU over the scored frames,
    false-positive rate on empty frames, miss rate on scored frames, frame counts."""
    ious = np.array(
        [mask_iou(clip.pipeline[t], clip.truth[t]) for t in np.flatnonzero(clip.scored)]
    )
    empty = ~clip.presence
    return {
        "mean_iou": float(ious.mean()) if ious.size else float("nan"),
        "iou_p5": float(np.percentile(ious, 5)) if ious.size else float("nan"),
        "min_iou": float(ious.min()) if ious.size else float("nan"),
        "false_positive_rate": float(clip.detected[empty].mean()) if empty.any() else float("nan"),
        "miss_rate": float((~clip.detected[clip.scored]).mean()) if ious.size else float("nan"),
        "n_scored": float(ious.size),
        "n_empty": float(empty.sum()),
        "n_frames": float(len(clip.presence)),
        "ms_per_frame": clip.ms_per_frame,
    }


def _frames(
    video: str | Path | Iterable[np.ndarray | Frame],
) -> Iterable[np.ndarray | Frame]:
    """A video file's `Frame`s (as `run video` reads them), or the given frames / arrays."""
    if isinstance(video, (str, Path)):
        p = Path(video)
        if not p.is_file():
            raise InputError(f"{p}: video file not found")
        from .sources import open_source  # the I/O module owns the decoders

        return iter(open_source("video", p))
    return video


def evaluate_background(
    video: str | Path | Iterable[np.ndarray],
    truth_masks: NDArray,
    presence: NDArray,
    cfg: BackgroundConfig | None = None,
    mask_shape: tuple[int, int] | None = None,
    visible_fraction: NDArray | None = None,
    full_view: float = 0.95,
    prime: Sequence[np.ndarray] | None = None,
) -> dict[str, float]:
    """Score the background stage against ground truth.

    video: a video path (read with `mocapcam.sources.open_source`) or an iterable of BGR
    frames (H, W, 3) uint8 / `Frame`s. truth_masks: (T, H, W) person masks (bool or uint8,
    nonzero = person) at full resolution or at any other (h, w) (predictions are resampled
    to it), or (T, ceil(h*w/8)) `np.packbits` rows with `mask_shape` = (h, w) (the layout
    of `mocapcam synth-video` truth files). presence: (T,) bool, the person is in frame.
    prime: frames to prime the background model with before the run (as `mocapcam run`
    does for a video file), or None.

    visible_fraction: optional (T,) fraction of the person inside the frame; frames with at
    least `full_view` give `mean_iou_full_view` (frames where only a sliver of the person is
    in view at an image border are legitimately hard and are usually reported absent).

    Returns mean_iou (over truth-present frames), mean_iou_full_view, min_iou, iou_p10
    (10th percentile), false_positive_rate (frames absent in truth but reported present),
    miss_rate (present in truth, reported absent), n_present, n_absent, n_frames.
    """
    truth_masks = np.asarray(truth_masks)
    presence = np.asarray(presence).astype(bool)
    if truth_masks.ndim == 2 and mask_shape is not None:  # np.packbits rows (synth truth files)
        h, w = int(mask_shape[0]), int(mask_shape[1])
        bits = np.unpackbits(truth_masks.astype(np.uint8), axis=1, count=h * w)
        truth_masks = bits.reshape(-1, h, w)
    if truth_masks.ndim != 3:
        raise ShapeError(f"truth_masks must have shape (T, H, W), got {truth_masks.shape}")
    if presence.shape != (truth_masks.shape[0],):
        raise ShapeError(
            f"presence must have shape ({truth_masks.shape[0]},), got {presence.shape}"
        )
    full = (
        np.ones_like(presence)
        if visible_fraction is None
        else np.asarray(visible_fraction) >= full_view
    )
    if full.shape != presence.shape:
        raise ShapeError(f"visible_fraction must have shape {presence.shape}, got {full.shape}")
    sub = BackgroundSubtractor(cfg)
    if prime is not None:
        sub.prime(prime)
    ious: list[float] = []
    full_ious: list[float] = []
    fp = miss = 0
    t = 0
    for img in _frames(video):
        if t >= len(presence):
            break
        sil = sub.apply(img)
        if presence[t]:
            iou = mask_iou(silhouette_full_mask(sil, truth_masks.shape[1:]), truth_masks[t] > 0)
            ious.append(iou)
            if full[t]:
                full_ious.append(iou)
            miss += int(not sil.present)
        else:
            fp += int(sil.present)
        t += 1
    if t != len(presence):
        raise InputError(f"video has {t} frames but the ground truth has {len(presence)}")
    n_present, n_absent = int(presence.sum()), int((~presence).sum())
    arr = np.asarray(ious) if ious else np.zeros(0)
    return {
        "mean_iou": float(arr.mean()) if arr.size else float("nan"),
        "mean_iou_full_view": float(np.mean(full_ious)) if full_ious else float("nan"),
        "min_iou": float(arr.min()) if arr.size else float("nan"),
        "iou_p10": float(np.percentile(arr, 10)) if arr.size else float("nan"),
        "false_positive_rate": fp / n_absent if n_absent else float("nan"),
        "miss_rate": miss / n_present if n_present else float("nan"),
        "n_present": float(n_present),
        "n_absent": float(n_absent),
        "n_frames": float(t),
    }


# ---------------------------------------------------------------------- the suite
def evaluate_conditions(
    mocap_dir: str | Path,
    names: Sequence[str] | None = None,
    *,
    cfg: BackgroundConfig | None = None,
    encode: bool = True,
    cache: str | Path | None = None,
    prime: bool = True,
) -> list[tuple[Condition, dict[str, float]]]:
    """Score the background stage on every condition (or the `names` given).

    cache: a folder of rendered clips (rendered once, decoded afterwards); prime: False =
    as live input (no background estimated from the clip before the run).
    """
    conds = CONDITIONS if not names else tuple(condition(n) for n in names)
    return [
        (
            c,
            clip_scores(
                condition_masks(c, mocap_dir, cfg=cfg, encode=encode, cache=cache, prime=prime)
            ),
        )
        for c in conds
    ]


def _table_rows(rows: Sequence[tuple[Condition, dict[str, float]]]) -> list[str]:
    out = []
    for c, r in rows:
        v = c.config()
        out.append(
            f"{c.name:<24} {f'{v.width}x{v.height}':>9} {int(r['n_scored']):>6} "
            f"{r['mean_iou']:>8.3f} {r['iou_p5']:>7.3f} {r['min_iou']:>7.3f} "
            f"{r['miss_rate']:>6.1%} {int(r['n_empty']):>5} {r['false_positive_rate']:>7.1%} "
            f"{r['ms_per_frame']:>8.2f}"
        )
    means = np.array([r["mean_iou"] for _, r in rows])
    mins = np.array([r["min_iou"] for _, r in rows])
    fps = np.array([r["false_positive_rate"] for _, r in rows])
    worst_fp = np.nanmax(fps) if np.isfinite(fps).any() else float("nan")
    out.append(
        f"worst mean IoU {np.nanmin(means):.3f}, worst min IoU {np.nanmin(mins):.3f}; "
        f"mean >= 0.9: {int(np.sum(means >= 0.9))}/{len(rows)}, min >= 0.85: "
        f"{int(np.sum(mins >= 0.85))}/{len(rows)}; worst FP rate {worst_fp:.1%}"
    )
    return out


def format_table(rows: Sequence[tuple[Condition, dict[str, float]]]) -> str:
    """The per-condition table (text): IoU mean / p5 / min, FP rate on empty frames; the
    held-out conditions (not tuned on) in a section of their own."""
    head = (
        f"{'condition':<24} {'size':>9} {'scored':>6} {'mean IoU':>8} {'p5 IoU':>7} "
        f"{'min IoU':>7} {'miss':>6} {'empty':>5} {'FP rate':>7} {'ms/frame':>8}"
    )
    lines = [head, "-" * len(head)]
    for title, part in (
        ("", [(c, r) for c, r in rows if not c.held_out]),
        ("held out (not tuned on)", [(c, r) for c, r in rows if c.held_out]),
    ):
        if not part:
            continue
        if title:
            lines += [f"-- {title} " + "-" * (len(head) - len(title) - 4)]
        body = _table_rows(part)
        lines += body[:-1] + ["-" * len(head), body[-1]]
    return "\n".join(lines)


def eval_background_report(
    mocap_dir: str | Path,
    names: Sequence[str] | None = None,
    cfg: BackgroundConfig | None = None,
    encode: bool = True,
    cache: str | Path | None = None,
    prime: bool = True,
) -> str:
    """The text `mocapcam eval-background` prints: the table, the settings, the load."""
    import os

    t0 = time.perf_counter()
    rows = evaluate_conditions(mocap_dir, names, cfg=cfg, encode=encode, cache=cache, prime=prime)
    load = os.getloadavg()
    return (
        format_table(rows)
        + f"\nframes {'after an H.264 round trip' if encode else 'as rendered (no codec)'}; "
        f"{'primed from the clip (a file)' if prime else 'not primed (as live input)'}; "
        f"ms/frame = CPU time of the background stage alone (apply), one process; "
        f"load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; "
        f"{time.perf_counter() - t0:.0f} s in all"
    )


def time_background(
    frames: NDArray[np.uint8], cfg: BackgroundConfig | None = None, repeat: int = 1
) -> float:
    """Milliseconds per frame of the background stage alone (apply only; priming excluded)
    over (T, H, W, 3) frames, the best of `repeat` runs."""
    best = float("inf")
    for _ in range(repeat):
        sub = BackgroundSubtractor(cfg)
        prime_like_a_file(sub, frames)
        t0 = time.perf_counter()
        for f in frames:
            sub.apply(f)
        best = min(best, (time.perf_counter() - t0) / len(frames))
    return 1000.0 * best
