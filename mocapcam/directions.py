"""`mocapcam eval-directions`: front/back over a suite of walking directions (issue 10.2).

A `synth-video` clip per walking direction (towards, away, the four diagonals, both ways
sideways, and a turning walk), with test characters (gus, hana) and held-out clips (the
"proud" style is held out of training), is run through the pipeline with a model; per
direction and overall it prints, on the frames where the person is in the picture and the
tracker is on:

* heading flips: pelvis heading more than 90 degrees wrong (% of those frames), for the
  tracker, the smoothed trajectory and the per-frame top mode;
* 3D joint error (mm, pelvis-centred, camera frame) of the same three on the same frames;
* on/off switches of the tracker per clip (an ideal clip has 2 per pass: on, then off);
* jumps: consecutive frames whose joints move by more than 200 mm (any joint);
* stride: the mean distance between the feet relative to the truth's.

Phases: build the clips (cached in a folder, reused when present), observe each clip once
(background -> descriptor -> model, the pipeline without its tracker), track the stored
observations (so that another tracker implementation, e.g. the tracker of an earlier
commit, is compared on exactly the same observations), score.
"""

from __future__ import annotations

import importlib.util
import inspect
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .bodies import BodyModel
from .config import Config
from .containers import PoseEstimate, Silhouette
from .errors import InputError
from .model import PoseModel, load_npz
from .motion import Motion, forward_kinematics
from .pose import PoseSpace, joint_error_mm, mirror_name


@dataclass(frozen=True)
class DirectionClip:
    """One clip of the suite: name, walking azimuths (SynthVideoConfig.directions), mocap
    clip stems (one pass each: a Bandai BVH stem, or "cmu:NAME" for a CMU ASF/AMC clip
    retargeted to the model's skeleton) and character. bends: degrees each pass is turned
    through over its length (pass i: bends[i % len]; `bend_motion`), empty = none.
    fps: the video's frame rate (the mocap is resampled to it in time: slerp, `resample`).
    seed: the clip's render seed offset (None: its index in the suite), so that one clip
    rendered at several rates shows the same scene and passes."""

    name: str
    directions: tuple[float, ...]
    clips: tuple[str, ...]
    character: str
    elevation: float = 4.0
    distance: float = 3300.0
    bends: tuple[float, ...] = ()
    fps: float = 30.0
    seed: int | None = None


_WALKS = ("dataset-1_walk_proud_001", "dataset-1_walk_proud_002")
_TURNS = ("dataset-1_walk-left_proud_001", "dataset-1_walk-right_proud_001")

#: The suite: 8 straight directions and a turning walk; gus and hana are test characters,
#: the "proud" clips are held out of training.
SUITE: tuple[DirectionClip, ...] = (
    DirectionClip("towards", (90.0,), _WALKS, "hana"),
    DirectionClip("away", (-90.0,), _WALKS, "gus"),
    DirectionClip("diag-towards-right", (45.0,), _WALKS, "gus"),
    DirectionClip("diag-towards-left", (135.0,), _WALKS, "hana"),
    DirectionClip("diag-away-right", (-45.0,), _WALKS, "hana"),
    DirectionClip("diag-away-left", (-135.0,), _WALKS, "gus"),
    DirectionClip("sideways-right", (0.0,), _WALKS, "hana"),
    DirectionClip("sideways-left", (180.0,), _WALKS, "gus"),
    DirectionClip("turning", (0.0, 180.0), _TURNS, "hana"),
)

#: The held-out suite (contract 4: never looked at while tuning the tracker): other
#: directions (+-30, +-150, 60, -120), the held-out characters olga and pete (split
#: "holdout", seen by neither the model nor the main suite), a held-out running clip, and a
#: higher / farther camera (elevation 12-15 deg instead of 4, distance 4 m instead of 3.3).
HELDOUT: tuple[DirectionClip, ...] = (
    DirectionClip("towards-right-30", (30.0,), _WALKS, "olga"),
    DirectionClip("towards-left-150", (150.0,), _WALKS, "pete"),
    DirectionClip("away-right-30", (-30.0,), _WALKS, "pete", 12.0, 4000.0),
    DirectionClip("away-left-150", (-150.0,), _WALKS, "olga", 12.0, 4000.0),
    DirectionClip("towards-60", (60.0,), _WALKS, "pete", 15.0),
    DirectionClip("away-120", (-120.0,), _WALKS, "olga", 15.0),
    DirectionClip("run-towards", (80.0,), ("dataset-1_run_proud_001",), "olga", 12.0, 4000.0),
    DirectionClip("run-away", (-100.0,), ("dataset-1_run_proud_001",), "pete"),
    DirectionClip("turning-high", (90.0, -90.0), _TURNS, "pete", 15.0, 4000.0),
)

#: Characters of the fresh suite only (not in configs/bodies: no training set, test set or
#: other suite renders them).
FRESH_BODIES: tuple[BodyModel, ...] = (
    # tall slim man, knee-length coat, short hair
    BodyModel(
        "quinn",
        split="holdout",
        height_scale=1.1,
        build="slim",
        shoulder_width=130.0,
        coat_length=0.45,
        coat_thickness=30.0,
        top_colour=(60, 140, 150),
        bottom_colour=(40, 50, 90),
        hair_colour=(50, 70, 100),
    ),
    # short heavy woman, loose flared trousers, hair in a bun (volume, no length)
    BodyModel(
        "rosa",
        split="holdout",
        height_scale=0.86,
        build="heavy",
        pelvis_width=180.0,
        waist_width=150.0,
        trousers_loose=40.0,
        hair_volume=45.0,
        top_colour=(200, 200, 210),
        bottom_colour=(150, 60, 40),
        hair_colour=(30, 50, 80),
    ),
)

_CMU_WALK = ("cmu:35_01",) * 3
_DASH = ("dataset-1_dash_proud_001",)

#: The fresh suite (looked at once, after the tracker change was chosen): directions,
#: camera heights and distances, characters (FRESH_BODIES) and mocap clips that neither
#: other suite uses: the CMU walk 35_01 (another actor and mocap corpus, retargeted; three
#: passes per clip, it is 3 s long), the held-out Bandai dash (a sprint), and turning walks
#: made by bending the CMU walk through +-100 degrees.
FRESH: tuple[DirectionClip, ...] = (
    DirectionClip("towards-75", (75.0,), _CMU_WALK, "quinn", 8.0, 3600.0),
    DirectionClip("away-95", (-95.0,), _CMU_WALK, "rosa", 20.0, 3000.0),
    DirectionClip("diag-towards-115", (115.0,), _CMU_WALK, "rosa", 0.0, 3300.0),
    DirectionClip("diag-away-60", (-60.0,), _CMU_WALK, "quinn", 25.0, 3800.0),
    DirectionClip("diag-away-140", (-140.0,), _CMU_WALK, "rosa", 8.0, 4500.0),
    DirectionClip("sideways-10", (10.0,), _CMU_WALK, "quinn", 20.0, 3000.0),
    DirectionClip("sideways-170", (170.0,), _CMU_WALK, "rosa", 0.0, 3800.0),
    DirectionClip("dash-towards-100", (100.0, -80.0), _DASH * 2, "quinn", 8.0, 4500.0),
    DirectionClip(
        "turning-bent", (20.0, 160.0), ("cmu:35_01",) * 2, "quinn", 20.0, 3600.0, (100.0, -100.0)
    ),
)

#: The tilt suite (tuned on, like main): five of the main suite's clips (the same
#: directions, mocap clips and characters, deliberately) under a camera tilted 15 degrees
#: down instead of 4. A heading jump that turns the body about the camera's vertical leans
#: it by up to 2 tau sin(delta / 2) under a camera tilted tau (issue 10.2, cause 1): main's
#: 4 degrees barely show it, held out's 12-15 degree clips are not to be tuned on. (The
#: cached clips were rendered with --seed 1.)
TILT: tuple[DirectionClip, ...] = (
    DirectionClip("turning-tilt", (0.0, 180.0), _TURNS, "hana", 15.0),
    DirectionClip("away-tilt", (-90.0,), _WALKS, "gus", 15.0),
    DirectionClip("towards-tilt", (90.0,), _WALKS, "hana", 15.0),
    DirectionClip("diag-towards-right-tilt", (45.0,), _WALKS, "gus", 15.0),
    DirectionClip("diag-away-left-tilt", (-135.0,), _WALKS, "gus", 15.0),
)

#: The frame rates of the rates suite: PAL and film, the learned rate (the reference),
#: phones and action cameras.
RATES: tuple[float, ...] = (24.0, 25.0, 30.0, 50.0, 60.0)

_RATE_BASE: tuple[DirectionClip, ...] = (
    DirectionClip("towards-105", (105.0,), _WALKS, "hana", seed=40),
    DirectionClip("away-70", (-70.0,), _WALKS, "gus", seed=41),
    DirectionClip("away-165", (-165.0,), _WALKS, "hana", seed=42),
    DirectionClip("turning-15", (15.0, -165.0), _TURNS, "gus", seed=43),
    # the CMU walk (120 Hz: at 60 and 30 fps real samples, not interpolated motion)
    DirectionClip("cmu-towards-110", (110.0,), _CMU_WALK, "hana", seed=44),
    DirectionClip("cmu-away-55", (-55.0,), _CMU_WALK, "gus", seed=45),
)

#: The rates suite (tuned on, for the frame rate question only): six main-like clips
#: (directions, render seeds 40-45 that no other suite uses; test characters) each
#: rendered at every rate of RATES with the same scene and passes, so that a rate's
#: figures differ from the 30 fps reference's by the rate alone (and the noise the
#: renderer draws per frame). Clip names end in the rate: "away-70@60". The Bandai clips
#: are 30 fps mocap (at 50 and 60 fps the motion is interpolated: smoother than real
#: motion at that rate); the two CMU walk clips (the fresh suite's mocap walk, with other
#: characters, directions and seeds) are 120 Hz mocap: real motion at every rate.
RATES_SUITE: tuple[DirectionClip, ...] = tuple(
    replace(c, name=f"{c.name}@{r:g}", fps=r) for r in RATES for c in _RATE_BASE
)

#: The running suite (issue 10.2's failure mode: the clips over 5% flips were the held-out
#: run towards / away and the fresh dash; tuned on): Bandai runs and dashes in other styles
#: than the held-out "proud" (those styles' motions are in training, on other characters),
#: the test characters gus and hana, directions near towards / away (+-70, +-90, +-110:
#: neither held out's 80 / -100 nor fresh's 100 / -80) and two camera heights (elevation 4
#: at 3.3 m, 10 at 4.2 m: neither held out's 12-15 at 4 m nor fresh's 8 at 4.5 m). A run's
#: flight phases lift the box off the ground and its bob is bigger than a walk's.
_RUN_ELEV, _RUN_DIST = 10.0, 4200.0
RUNNING: tuple[DirectionClip, ...] = (
    DirectionClip("run-towards-70", (70.0,), ("dataset-1_run_happy_001",), "hana"),
    DirectionClip("run-away-110", (-110.0,), ("dataset-1_run_tired_001",), "gus"),
    DirectionClip(
        "run-towards-110", (110.0,), ("dataset-1_run_active_001",), "gus", _RUN_ELEV, _RUN_DIST
    ),
    DirectionClip(
        "run-away-70", (-70.0,), ("dataset-1_run_masculinity_001",), "hana", _RUN_ELEV, _RUN_DIST
    ),
    DirectionClip("run-towards-90", (90.0,), ("dataset-1_run_tired_001",), "gus", _RUN_ELEV),
    DirectionClip("dash-towards-90", (90.0,), ("dataset-1_dash_active_001",), "hana"),
    DirectionClip(
        "dash-away-90", (-90.0,), ("dataset-1_dash_tired_001",), "gus", _RUN_ELEV, _RUN_DIST
    ),
    DirectionClip(
        "dash-there-back",
        (70.0, -110.0),
        ("dataset-1_dash_angry_001", "dataset-1_run_happy_001"),
        "hana",
        _RUN_ELEV,
        _RUN_DIST,
    ),
)

#: The suites by name (`mocapcam eval-directions --suite`).
SUITES: dict[str, tuple[DirectionClip, ...]] = {
    "main": SUITE,
    "tilt": TILT,
    "heldout": HELDOUT,
    "fresh": FRESH,
    "rates": RATES_SUITE,
    "running": RUNNING,
}

#: A joint moving more than this between consecutive frames is a jump (mm).
JUMP_MM = 200.0

#: Part of the observation cache key: how `observe` runs the pipeline ("primed": the
#: background estimated from the clip before the stream, as `mocapcam run video` does).
OBSERVE_VERSION = "primed"


# ------------------------------------------------------------------------------ 1. clips
def build_suite(
    folder: Path,
    mocap_dir: Path,
    space: PoseSpace,
    seed: int = 0,
    suite: Sequence[DirectionClip] = SUITE,
) -> list[Path]:
    """Render the suite's clips into folder (NAME.mp4 + NAME.npz), reusing existing ones.
    Returns the mp4 paths in suite order. CMU stems are read from mocap_dir/../cmu."""
    from .synth import SynthVideoConfig, make_synth_video

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i, clip in enumerate(suite):
        mp4, npz = folder / f"{clip.name}.mp4", folder / f"{clip.name}.npz"
        if not (mp4.exists() and npz.exists()):
            paths = [_clip_path(mocap_dir, stem) for stem in clip.clips]
            missing = [str(p) for p in paths if not p.exists()]
            if missing:
                raise InputError(f"eval-directions: mocap clip not found: {missing[0]}")
            cfg = SynthVideoConfig(
                character=clip.character,
                directions=clip.directions,
                start_empty=True,
                elevation=clip.elevation,
                distance=clip.distance,
                fps=clip.fps,
            )
            k = seed + (i if clip.seed is None else clip.seed)
            if any(s.startswith("cmu:") for s in clip.clips) or clip.bends:
                _make_from_motions(clip, paths, mp4, npz, cfg, k, space)
            else:
                bodies = _all_bodies() if clip.character in _fresh_names() else None
                make_synth_video(paths, mp4, npz, cfg=cfg, seed=k, pose_space=space, bodies=bodies)
        out.append(mp4)
    return out


def _fresh_names() -> set[str]:
    return {b.name for b in FRESH_BODIES}


def _all_bodies() -> list[BodyModel]:
    from .bodies import load_bodies

    return [*load_bodies(), *FRESH_BODIES]


def _clip_path(mocap_dir: Path, stem: str) -> Path:
    if stem.startswith("cmu:"):
        return mocap_dir.parent / "cmu" / f"{stem[4:]}.amc"
    return mocap_dir / f"{stem}.bvh"


def bend_motion(motion: Motion, degrees: float, pelvis: str) -> Motion:
    """The motion turned through `degrees` about the vertical (Y up) at a constant rate over
    its length: each frame's body is yawed by the angle reached so far and the pelvis's
    step from the previous frame is turned by it too, so a straight walk becomes an arc
    (the feet slide by a few mm per frame at 100 degrees over 3 s). pelvis: the joint
    that travels (its translation is set; joint 0, the root, takes the yaw)."""
    sk = motion.skeleton
    local = sk.local_rotations_from_channels(motion.channels)
    trans = sk.translations_from_channels(motion.channels)
    pos = motion.joint_positions()
    F = len(local)
    top, pel = 0, sk.names.index(pelvis)
    theta = np.radians(degrees) * np.arange(F) / max(F - 1, 1)
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros((F, 3, 3))
    R[:, 0, 0], R[:, 0, 2], R[:, 1, 1], R[:, 2, 0], R[:, 2, 2] = c, s, 1.0, -s, c
    step = np.diff(pos[:, pel], axis=0, prepend=pos[:1, pel])
    new_pel = pos[0, pel] + np.cumsum(np.einsum("fij,fj->fi", R, step), axis=0)
    local = local.copy()
    # yaw the whole body about the top joint's origin, then put the pelvis on the arc
    local[:, top] = R @ local[:, top]
    parent = sk.parents[pel]
    if parent < 0:
        trans[:, pel] = new_pel
    else:  # the pelvis's translation in its parent's frame that puts it on the arc
        ppos, glob = forward_kinematics(sk, local, trans[:, 0], trans)
        d = new_pel - ppos[:, parent]
        trans[:, pel] = np.einsum("fji,fj->fi", glob[:, parent], d)
    ch = sk.channels_from_local_rotations(local, trans)
    return Motion(sk, ch, motion.frame_rate, f"{motion.name}-bent{degrees:+.0f}")


def _make_from_motions(
    clip: DirectionClip,
    paths: Sequence[Path],
    mp4: Path,
    npz: Path,
    cfg: Any,
    seed: int,
    space: PoseSpace,
) -> None:
    """`make_synth_video`'s phases on motions read here: CMU clips retargeted to the model's
    skeleton (`retarget.retarget`), passes bent by clip.bends."""
    from .bodies import select_bodies
    from .motion import load_motion, resample
    from .render import as_layout
    from .retarget import retarget
    from .synth import build_scene, plan_passes, video_camera, write_video

    motions = []
    for k, (stem, p) in enumerate(zip(clip.clips, paths, strict=True)):
        m = load_motion(p)
        m = m if abs(m.frame_rate - cfg.fps) < 1e-6 else resample(m, cfg.fps)
        if stem.startswith("cmu:"):
            m = retarget(m, space, name=stem[4:])
        if clip.bends:
            m = bend_motion(m, clip.bends[k % len(clip.bends)], space.pelvis)
        motions.append(m)
    sk = motions[0].skeleton
    if any(m.skeleton.names != sk.names for m in motions):
        raise InputError(f"eval-directions: the clips of {clip.name} have different skeletons")
    body = select_bodies(_all_bodies(), names=[cfg.character])[0]
    rng = np.random.default_rng(seed)
    cam = video_camera(cfg, body)
    plan = plan_passes(motions, cfg, cam, body, sk.names.index(space.pelvis), rng)
    scene = build_scene(cfg, cam, body, as_layout(sk), rng)
    meta = {"seed": seed, "mocap": [str(p) for p in paths], "bends": list(clip.bends)}
    write_video(plan, scene, space, sk, cfg, rng, Path(mp4), Path(npz), meta)


# ------------------------------------------------------------------------------ 2. observe
@dataclass
class Observations:
    """One clip's per-frame model outputs: estimates (None: no silhouette), silhouettes
    (None when not present; masks dropped, shapes kept for the image size)."""

    estimates: list[PoseEstimate | None]
    silhouettes: list[Silhouette | None]


def observe(video: Path, model: PoseModel, cfg: Config, n_frames: int) -> Observations:
    """The pipeline without its tracker over the first n_frames of video."""
    from .pipeline import Pipeline
    from .sources import open_source

    no_track = replace(cfg, run=replace(cfg.run, track=False))
    pipe = Pipeline(model, no_track, joints=False)
    est: list[PoseEstimate | None] = []
    sil: list[Silhouette | None] = []
    source = open_source("video", str(video))
    pipe.prime(source)  # a file: the background estimated from the clip, as `run video` does
    for r in pipe.process(source):
        if r.frame.index >= n_frames:
            break
        est.append(r.estimate)
        s = r.silhouette
        small = np.zeros((1, 1), np.uint8)
        sil.append(
            Silhouette(np.broadcast_to(small, s.shape), s.scale, s.contour, s.bbox, s.present)
            if s.present
            else None
        )
    return Observations(est, sil)


def save_observations(obs: Observations, path: Path, key: str) -> None:
    """Observations -> .npz (padded arrays + JSON metadata holding `key`), atomically."""
    from .model import atomic_savez

    n = len(obs.estimates)
    ests = [e for e in obs.estimates if e is not None]
    k = max((len(e.density.weights) for e in ests), default=1)
    p = ests[0].density.means.shape[1] if ests else 1
    w, mu, var = np.zeros((n, k)), np.zeros((n, k, p)), np.ones((n, k, p))
    pres, has = np.zeros(n), np.zeros(n, bool)
    bbox, shape, scale = np.zeros((n, 4), np.int64), np.zeros((n, 2), np.int64), np.ones(n)
    for i, (e, s) in enumerate(zip(obs.estimates, obs.silhouettes, strict=True)):
        if e is not None:
            m = len(e.density.weights)
            w[i, :m], mu[i, :m], var[i, :m] = (
                e.density.weights,
                e.density.means,
                e.density.variances,
            )
            pres[i], has[i] = e.presence, True
        if s is not None:
            bbox[i], shape[i], scale[i] = s.bbox, s.shape, s.scale
    meta = np.array(json.dumps({"key": key}))
    atomic_savez(
        path,
        {
            "weights": w,
            "means": mu,
            "variances": var,
            "presence": pres,
            "has": has,
            "bbox": bbox,
            "shape": shape,
            "scale": scale,
            "metadata": meta,
        },
    )


def load_observations(path: Path, key: str) -> Observations | None:
    """The cached observations of `path` if they were made with `key`, else None."""
    from .containers import PoseDensity

    if not path.exists():
        return None
    a = load_npz(path, "observation cache")
    if json.loads(str(a["metadata"])).get("key") != key:
        return None
    est: list[PoseEstimate | None] = []
    sil: list[Silhouette | None] = []
    for i in range(len(a["has"])):
        ok = a["weights"][i] > 0
        est.append(
            PoseEstimate(
                PoseDensity(a["weights"][i, ok], a["means"][i, ok], a["variances"][i, ok]),
                float(a["presence"][i]),
                np.zeros(0),
            )
            if a["has"][i]
            else None
        )
        present = bool(a["shape"][i, 0])
        sil.append(
            Silhouette(
                np.broadcast_to(np.zeros((1, 1), np.uint8), tuple(a["shape"][i])),
                float(a["scale"][i]),
                np.zeros((0, 2), np.float32),
                tuple(int(v) for v in a["bbox"][i]),
                True,
            )
            if present
            else None
        )
    return Observations(est, sil)


# ------------------------------------------------------------------------------ 3. track
def load_tracker_module(path: Path | None) -> ModuleType:
    """mocapcam.tracker, or a tracker.py from elsewhere (e.g. `git show REV:mocapcam/
    tracker.py`) loaded inside the mocapcam package, so that its relative imports resolve."""
    if path is None:
        from . import tracker

        return tracker
    if not Path(path).is_file():
        raise InputError(f"--tracker-from: no such file: {path}")
    spec = importlib.util.spec_from_file_location("mocapcam._tracker_under_test", path)
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules[spec.name] = mod  # type: ignore[union-attr]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


@dataclass
class Tracked:
    """Per-frame outputs: tracked (F,), tracker, fixed-lag and smoothed poses (F, P) NaN
    when off (fixed-lag: each frame as output `fixed_lag` frames later, the live output;
    a tracker without one: its causal poses)."""

    tracked: NDArray[np.bool_]
    track: NDArray[np.float64]
    smooth: NDArray[np.float64]
    lagged: NDArray[np.float64] | None = None


def track(
    obs: Observations,
    model: PoseModel,
    cfg: Config,
    mod: ModuleType,
    seed: int,
    dynamics: Any = None,
) -> Tracked:
    """Run a tracker implementation over stored observations. dynamics: the tracker's
    dynamics (None: the model's; a clip at another frame rate takes them resampled to its
    rate, `api.model_at_fps`, as `mocapcam run` does)."""
    cls = mod.CondensationTracker
    kw = {"space": model.pose_space} if "space" in inspect.signature(cls).parameters else {}
    dyn = model.dynamics if dynamics is None else dynamics
    tracker = cls(dyn, _tracker_config(mod, cfg), seed=seed, **kw)
    with_sil = "silhouette" in inspect.signature(tracker.update).parameters
    n, p = len(obs.estimates), model.dynamics.dim  # type: ignore[union-attr]
    tracked, poses = np.zeros(n, bool), np.full((n, p), np.nan)
    for i, (e, s) in enumerate(zip(obs.estimates, obs.silhouettes, strict=True)):
        st = tracker.update(e, s) if with_sil else tracker.update(e)
        tracked[i] = st.tracked
        if st.tracked:
            poses[i] = st.pose
    smooth = np.asarray(tracker.smooth(), dtype=np.float64)[:n]
    lagged = np.asarray(tracker.lagged(), np.float64)[:n] if hasattr(tracker, "lagged") else poses
    return Tracked(tracked, poses, smooth, np.where(tracked[:, None], lagged, np.nan))


def _tracker_config(mod: ModuleType, cfg: Config) -> Any:
    """cfg.tracker for this implementation (fields it does not know are dropped)."""
    if isinstance(cfg.tracker, mod.TrackerConfig):
        return cfg.tracker
    names = set(inspect.signature(mod.TrackerConfig).parameters)
    return mod.TrackerConfig(**{k: v for k, v in vars(cfg.tracker).items() if k in names})


# ------------------------------------------------------------------------------ 4. score
def heading_error_deg(
    space: PoseSpace, x: NDArray[np.float64], x_true: NDArray[np.float64]
) -> NDArray[np.float64]:
    """|heading(x) - heading(x_true)| wrapped to [0, 180] degrees, (N,)."""
    d = space.heading(x) - space.heading(x_true)
    return np.degrees(np.abs(np.angle(np.exp(1j * d))))


def _jumps(j: NDArray[np.float64], ok: NDArray[np.bool_], mm: float = JUMP_MM) -> int:
    """Consecutive frames (both ok) where some joint moves more than mm (JUMP_MM)."""
    both = ok[1:] & ok[:-1]
    move = np.linalg.norm(j[1:] - j[:-1], axis=-1).max(axis=-1)
    return int(np.sum(both & (move > mm)))


def _feet(space: PoseSpace) -> tuple[int, int]:
    names = list(space.joint_names)
    left = next(
        i for i, n in enumerate(names) if "foot" in n.lower() and mirror_name(n, names) != n
    )
    return left, names.index(mirror_name(names[left], names))


def score_clip(
    truth_path: Path, res: Tracked, obs: Observations, space: PoseSpace
) -> dict[str, Any]:
    """Figures of one clip (see the module docstring); also per-frame sums for pooling."""
    from .synth import truth_pose_vectors

    truth = load_npz(truth_path, "ground-truth file")
    n = len(res.tracked)
    x_true = truth_pose_vectors(truth, space)[:n]
    present = np.asarray(truth["presence"], bool)[:n] & np.isfinite(x_true[:, 0])
    top = np.full_like(res.track, np.nan)
    for i, e in enumerate(obs.estimates):
        if e is not None:
            top[i] = e.density.means[0]
    ok = present & res.tracked & np.isfinite(top[:, 0]) & np.isfinite(res.smooth[:, 0])
    out: dict[str, Any] = {"frames": n, "present": int(present.sum()), "scored": int(ok.sum())}
    out["fps"] = float(truth["fps"]) if "fps" in truth else 30.0
    out["tracked_while_present"] = int(np.sum(res.tracked & present))
    out["switches"] = int(np.sum(res.tracked[1:] != res.tracked[:-1]) + res.tracked[0])
    fl, fr = _feet(space)
    lagged = res.track if res.lagged is None else res.lagged
    ok &= np.isfinite(lagged[:, 0])
    out["scored"] = int(ok.sum())
    out["seconds"] = out["scored"] / out["fps"]
    jt = space.joints_camera(x_true[ok]) if ok.any() else None
    outputs = (("tracker", res.track), ("fixed_lag", lagged), ("smoothed", res.smooth))
    for name, x in (*outputs, ("top_mode", top)):
        if not ok.any():
            out[name] = {"flips": 0, "flip_pct": None, "err_mm": None, "err_sum": 0.0}
            continue
        j = space.joints_camera(x[ok])
        flips = heading_error_deg(space, x[ok], x_true[ok]) > 90.0
        err = joint_error_mm(j, jt)
        stride = np.linalg.norm(j[:, fl] - j[:, fr], axis=-1).mean()
        out[name] = {
            "flips": int(flips.sum()),
            "flip_pct": 100.0 * float(flips.mean()),
            "err_mm": float(err.mean()),
            "err_sum": float(err.sum()),
            "jumps": _jumps(j, np.ones(len(j), bool)) if len(j) > 1 else 0,
            # the same speed at every rate: JUMP_MM per 30 fps frame (6 m/s)
            "fast": _jumps(j, np.ones(len(j), bool), JUMP_MM * 30.0 / out["fps"])
            if len(j) > 1
            else 0,
            "stride_ratio": float(stride / np.linalg.norm(jt[:, fl] - jt[:, fr], axis=-1).mean()),
        }
    if jt is not None and len(jt) > 1:
        out["truth_jumps"] = _jumps(jt, np.ones(len(jt), bool))
        out["truth_fast"] = _jumps(jt, np.ones(len(jt), bool), JUMP_MM * 30.0 / out["fps"])
    return out


def pooled(
    rows: dict[str, dict[str, Any]], suite: Sequence[DirectionClip] = SUITE
) -> dict[str, Any]:
    """Overall figures: frame-weighted over the clips."""
    scored = sum(r["scored"] for r in rows.values())
    out: dict[str, Any] = {"scored": scored, "switches": sum(r["switches"] for r in rows.values())}
    out["passes"] = sum(len(c.clips) for c in suite if c.name in rows)
    seconds = sum(r.get("seconds", r["scored"] / 30.0) for r in rows.values())
    fast = sum(r.get("truth_fast", 0) for r in rows.values())
    out["truth_fast_per_min"] = 60.0 * fast / seconds if seconds else None
    for name in ("tracker", "fixed_lag", "smoothed", "top_mode"):
        flips = sum(r[name]["flips"] for r in rows.values())
        err = sum(r[name]["err_sum"] for r in rows.values())
        jumps = sum(r[name].get("jumps", 0) for r in rows.values())
        fast = sum(r[name].get("fast", 0) for r in rows.values())
        stride = [
            (r[name]["stride_ratio"], r["scored"])
            for r in rows.values()
            if "stride_ratio" in r[name]
        ]
        out[name] = {
            "flip_pct": 100.0 * flips / scored if scored else None,
            "err_mm": err / scored if scored else None,
            "jumps": jumps,
            "jumps_per_min": 60.0 * jumps / seconds if seconds else None,
            "fast_per_min": 60.0 * fast / seconds if seconds else None,
            "stride_ratio": (
                sum(v * n for v, n in stride) / sum(n for _, n in stride) if stride else None
            ),
        }
    return out


def evaluate_directions(
    folder: Path,
    mocap_dir: Path,
    model_path: Path | None,
    cfg: Config,
    seed: int = 0,
    tracker_from: Path | None = None,
    only: Sequence[str] = (),
    reuse_observations: bool | str = True,
    suite: str = "main",
    tracker_seeds: Sequence[int] = (),
) -> dict[str, Any]:
    """Build (or reuse) the suite in `folder`, observe (or reuse the observations cached
    beside the clips by an earlier run with the same model, configuration and clip; "any":
    whatever is cached, e.g. to compare trackers on the same observations after the
    pipeline changed), track, score. only: clip names. suite: a key of SUITES.
    tracker_seeds: track each clip's observations once per seed and report the figures'
    means over the seeds (`mean_over_seeds`; empty: the tracker seed is `seed`, the seed
    the clips are rendered with)."""
    model = PoseModel.load(model_path)
    space = model.pose_space
    if space is None or model.dynamics is None:
        raise InputError("eval-directions needs a model with a skeleton and tracker dynamics")
    mod = load_tracker_module(tracker_from)
    if suite not in SUITES:
        raise InputError(f"eval-directions: unknown suite {suite!r} (one of {sorted(SUITES)})")
    clips = SUITES[suite]
    unknown = [n for n in only if n not in {c.name for c in clips}]
    if unknown:
        raise InputError(
            f"eval-directions: unknown clip {unknown[0]!r} in suite {suite!r} "
            "(see mocapcam.directions.SUITES)"
        )
    videos = build_suite(folder, mocap_dir, space, seed, clips)
    per_seed: dict[int, dict[str, dict[str, Any]]] = {}
    dynamics: dict[float, Any] = {}  # the model's dynamics at each clip rate
    for clip, mp4 in zip(clips, videos, strict=True):
        if only and clip.name not in only:
            continue
        n = len(np.asarray(load_npz(mp4.with_suffix(".npz"), "ground-truth file")["presence"]))
        cache = folder / f"{clip.name}.observations.npz"
        key = _observation_key(model_path, cfg, mp4)
        if reuse_observations == "any" and cache.exists():
            key = json.loads(str(load_npz(cache, "observation cache")["metadata"]))["key"]
        obs = load_observations(cache, key) if reuse_observations else None
        if obs is None:
            obs = observe(mp4, model, cfg, n)
            save_observations(obs, cache, key)
        if clip.fps not in dynamics:
            from .api import model_at_fps

            dynamics[clip.fps] = model_at_fps(model, clip.fps).dynamics
        for s in tracker_seeds or (seed,):
            res = track(obs, model, cfg, mod, s, dynamics[clip.fps])
            per_seed.setdefault(s, {})[clip.name] = score_clip(
                mp4.with_suffix(".npz"), res, obs, space
            )
    reports = [
        {
            "tracker": str(tracker_from) if tracker_from else "mocapcam.tracker",
            "suite": suite,
            "folder": str(folder),
            "clips": rows,
            "overall": pooled(rows, clips),
            **({"rates": by_rate(rows, clips)} if len({c.fps for c in clips}) > 1 else {}),
        }
        for rows in per_seed.values()
    ]
    if not tracker_seeds:
        return reports[0]
    out = mean_over_seeds(reports)
    out["seeds"] = list(per_seed)
    return out


def by_rate(
    rows: dict[str, dict[str, Any]], suite: Sequence[DirectionClip]
) -> dict[str, dict[str, Any]]:
    """`pooled` figures per frame rate of the suite's clips ("24": the 24 fps clips')."""
    rates = sorted({c.fps for c in suite if c.name in rows})
    return {
        f"{r:g}": pooled({c.name: rows[c.name] for c in suite if c.fps == r and c.name in rows})
        | {"passes": sum(len(c.clips) for c in suite if c.fps == r and c.name in rows)}
        for r in rates
    }


def mean_over_seeds(reports: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The reports of one suite tracked with several seeds -> one report whose numbers
    (per clip and overall) are the means over the seeds (None where a seed has none), and
    "per_seed": each seed's overall tracker flip %."""

    def mean(values: list[Any]) -> Any:
        if isinstance(values[0], dict):
            return {k: mean([v.get(k) for v in values]) for k in values[0]}
        if all(v == values[0] for v in values):
            return values[0]  # the same in every seed (frames, passes, ...): kept as is
        nums = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
        return float(np.mean(nums)) if len(nums) == len(values) else None

    out = dict(reports[0])
    out["clips"] = mean([r["clips"] for r in reports])
    out["overall"] = mean([r["overall"] for r in reports])
    if "rates" in reports[0]:
        out["rates"] = mean([r["rates"] for r in reports])
    out["per_seed"] = [r["overall"]["tracker"]["flip_pct"] for r in reports]
    return out


def _observation_key(model_path: Path | None, cfg: Config, mp4: Path) -> str:
    """What the observations depend on: the model file, the configuration (without the
    tracker's and the training-only sections, and without [synthesis] while it is off), the
    clip, and how `observe` runs the pipeline (OBSERVE_VERSION)."""
    from .model import BUNDLED_MODEL

    m = Path(model_path) if model_path is not None else BUNDLED_MODEL
    parts = [str(m.resolve()), str(m.stat().st_mtime_ns), str(mp4.stat().st_mtime_ns)]
    parts.append(OBSERVE_VERSION)
    skip = {"tracker", "synth", "synth_video", "train"}
    if not getattr(cfg.synthesis, "enabled", False):
        skip.add("synthesis")
    d = {k: v for k, v in cfg.to_dict().items() if k not in skip}
    parts.append(json.dumps(d, default=str, sort_keys=True))
    return "|".join(parts)


def format_directions(r: dict[str, Any]) -> str:
    """The table: per clip and overall; trk = causal tracker, lag = fixed-lag smoother (the
    live output), smo = offline smoother, top = per-frame top mode."""

    def f(v: Any, fmt: str = "{:.1f}") -> str:  # counts as they are, means as fmt
        return "-" if v is None else str(v) if isinstance(v, int) else fmt.format(v)

    names = ("tracker", "fixed_lag", "smoothed", "top_mode")
    w = max([20] + [len(n) + 1 for n in r["clips"]])  # the label column
    head = (
        f"{'direction':<{w}}{'frames':>7}{'scored':>7}"
        f"{'flip% trk':>10}{'lag':>6}{'smo':>6}{'top':>6}"
        f"{'err mm trk':>11}{'lag':>5}{'smo':>5}{'top':>5}"
        f"{'on/off':>7}{'jumps trk':>10}{'lag':>5}{'smo':>5}{'top':>5}"
        f"{'stride trk':>11}{'lag':>5}{'smo':>5}{'top':>5}"
    )
    title = (
        f"mocapcam eval-directions — suite {r.get('suite', 'main')}, tracker {r['tracker']}, "
        f"clips in {r['folder']}"
    )
    lines = [title, "", head]

    def row(label: str, frames: str, c: dict[str, Any]) -> str:
        d = [c.get(n, {}) for n in names]
        return (
            f"{label:<{w}}{frames:>7}{c['scored']:>7}"
            f"{f(d[0].get('flip_pct')):>10}"
            + "".join(f"{f(x.get('flip_pct')):>6}" for x in d[1:])
            + f"{f(d[0].get('err_mm'), '{:.0f}'):>11}"
            + "".join(f"{f(x.get('err_mm'), '{:.0f}'):>5}" for x in d[1:])
            + f"{f(c['switches'], '{:.1f}'):>7}{f(d[0].get('jumps', 0), '{:.0f}'):>10}"
            + "".join(f"{f(x.get('jumps', 0), '{:.0f}'):>5}" for x in d[1:])
            + f"{f(d[0].get('stride_ratio'), '{:.2f}'):>11}"
            + "".join(f"{f(x.get('stride_ratio'), '{:.2f}'):>5}" for x in d[1:])
        )

    for name, c in r["clips"].items():
        lines.append(row(name, str(c["frames"]), c))
    o = r["overall"]
    lines.append(row("overall", "", o))
    if "per_seed" in r:
        lines.append(
            f"means over tracker seeds {' '.join(str(s) for s in r.get('seeds', []))}; overall "
            "flip% trk per seed: " + " ".join(f(v) for v in r["per_seed"])
        )
    if "rates" in r:
        lines += ["", format_rates(r["rates"])]
    lines += [
        "",
        (
            f"scored = frames with the person in the picture and the tracker on; trk = causal "
            f"tracker, lag = fixed-lag smoother (live output), smo = offline smoother, top = "
            f"per-frame top mode; flip% = pelvis "
            f"heading > 90 deg wrong; err = mean 3D joint error (pelvis-centred); on/off = "
            f"tracker switches per clip (ideal: 2 per pass, {o['passes']} passes in all); jumps = "
            f"consecutive scored frames with a joint moving > {JUMP_MM:.0f} mm; stride = mean "
            f"distance between the feet / the truth's."
        ),
    ]
    return "\n".join(lines)


def format_rates(rates: dict[str, dict[str, Any]]) -> str:
    """The per-rate table (`by_rate`): the overall figures of each frame rate's clips, with
    the jumps per minute of scored time (jumps/min: > JUMP_MM between frames; a per-frame
    threshold means another speed at another rate, so also fast/min: faster than JUMP_MM
    per 30 fps frame, 6 m/s, at every rate; truth: the true poses' fast moves) and the
    on/off switches per pass."""

    def f(v: Any, fmt: str = "{:.1f}") -> str:
        return "-" if v is None else fmt.format(v)

    names = ("tracker", "fixed_lag", "smoothed", "top_mode")
    head = (
        f"{'rate':<8}{'scored':>7}{'flip% trk':>10}{'lag':>6}{'smo':>6}{'top':>6}"
        f"{'err mm trk':>11}{'lag':>5}{'smo':>5}{'top':>5}{'on/off/pass':>12}"
        f"{'jumps/min trk':>14}{'lag':>6}{'smo':>6}{'top':>7}"
        f"{'fast/min trk':>13}{'lag':>6}{'smo':>6}{'top':>7}"
        f"{'truth':>6}{'stride trk':>11}{'lag':>5}{'smo':>5}{'top':>5}"
    )
    lines = ["per frame rate (the 30 fps clips are the reference):", head]
    for rate, o in rates.items():
        d = [o[n] for n in names]
        lines.append(
            f"{rate + ' fps':<8}{f(o['scored'], '{:.0f}'):>7}{f(d[0]['flip_pct']):>10}"
            + "".join(f"{f(x['flip_pct']):>6}" for x in d[1:])
            + f"{f(d[0]['err_mm'], '{:.0f}'):>11}"
            + "".join(f"{f(x['err_mm'], '{:.0f}'):>5}" for x in d[1:])
            + f"{f(o['switches'] / max(o['passes'], 1), '{:.2f}'):>12}"
            + f"{f(d[0]['jumps_per_min']):>14}"
            + "".join(f"{f(x['jumps_per_min']):>{6 + (x is d[3])}}" for x in d[1:])
            + f"{f(d[0]['fast_per_min']):>13}"
            + "".join(f"{f(x['fast_per_min']):>{6 + (x is d[3])}}" for x in d[1:])
            + f"{f(o.get('truth_fast_per_min')):>6}"
            + f"{f(d[0]['stride_ratio'], '{:.2f}'):>11}"
            + "".join(f"{f(x['stride_ratio'], '{:.2f}'):>5}" for x in d[1:])
        )
    return "\n".join(lines)


def write_json(r: dict[str, Any], path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(r, indent=1))
