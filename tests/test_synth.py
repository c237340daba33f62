from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.augment import AugmentConfig
from mocapcam.bodies import load_bodies, select_bodies
from mocapcam.camera import CameraConfig
from mocapcam.config import CONFIG_DIR
from mocapcam.errors import ConfigError, InputError
from mocapcam.motion import load_motion
from mocapcam.synth import (
    DEMO_DIR,
    SynthConfig,
    SynthVideoConfig,
    build_dataset,
    load_dataset,
    make_synth_video,
    pack_masks,
    plan_passes,
    truth_pose_vectors,
    unpack_masks,
    video_camera,
)

CLIPS = ("dataset-1_walk_normal_001", "dataset-1_bow_happy_001", "dataset-1_walk_proud_001")
CFG = SynthConfig(
    frame_step=15,
    views_per_frame=2,
    c_fraction=0.2,
    canvas=(64, 48),
    camera=CameraConfig(width=320, height=240),
    augment=AugmentConfig(enabled=True),
)


@pytest.fixture(scope="module")
def mocap_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("mocap")
    for c in CLIPS:
        (d / f"{c}.bvh").symlink_to(BANDAI / f"{c}.bvh")
    return d


@pytest.fixture(scope="module")
def dataset(mocap_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return build_dataset(mocap_dir, tmp_path_factory.mktemp("ds"), cfg=CFG, seed=3, progress=False)


def test_pack_round_trip() -> None:
    rng = np.random.default_rng(0)
    m = (rng.random((5, 13, 7)) > 0.5).astype(np.uint8) * 255
    assert np.array_equal(unpack_masks(pack_masks(m), (13, 7)), m)


def test_dataset_files_and_documented_keys(dataset: dict[str, Path]) -> None:
    assert set(dataset) == {"train", "test_a", "test_b", "c", "test_e"}  # no cross corpus here
    with np.load(dataset["train"], allow_pickle=False) as z:
        for key in (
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
        ):
            assert key in z.files, key
        meta = json.loads(str(z["metadata"][()]))
    assert meta["format_version"] == 1 and meta["split"] == "train" and meta["seed"] == 3
    tr = load_dataset(dataset["train"])
    n = len(tr)
    frames = [load_motion(BANDAI / f"{c}.bvh").n_frames for c in CLIPS[:2]]  # 30 fps files
    assert n == 2 * sum(len(range(0, f, 15)) for f in frames)
    assert set(tr.frame[tr.clip == CLIPS[0]]) == set(range(0, frames[0], 15))
    assert tr.masks().shape == (n, 64, 48) and tr.x.shape == (n, tr.pose_space.dim)
    assert tr.joints_cam.shape == (n, len(tr.pose_space.joint_names), 3)
    assert np.allclose(tr.joints_cam[:, 0], 0)  # pelvis-relative
    assert tr.euler.shape == (n, len(tr.pose_space.euler_names))
    assert tr.masks().reshape(n, -1).any(1).all()
    assert tr.camera(0).width == 320


def test_splits_follow_the_paper(dataset: dict[str, Path]) -> None:
    tr, a, b, c = (load_dataset(dataset[s]) for s in ("train", "test_a", "test_b", "c"))
    assert set(tr.clip) == {CLIPS[0], CLIPS[1]} and set(b.clip) == {CLIPS[2]}
    assert set(a.character) == {"gus", "hana"} and set(a.clip) <= set(tr.clip)
    assert not set(tr.character) & {"gus", "hana"} and set(b.character) <= set(tr.character)
    assert len(set(tr.character)) >= 4
    idx = np.load(dataset["c"])["train_index"]
    assert len(c) == round(0.2 * len(tr)) and np.array_equal(c.masks_packed, tr.masks_packed[idx])


def test_pose_vectors_agree_with_the_joints(dataset: dict[str, Path]) -> None:
    tr = load_dataset(dataset["train"])
    j = tr.pose_space.joints_camera(tr.x.astype(float))
    err = np.linalg.norm(j - tr.joints_cam, axis=2)
    assert np.median(err) < 5.0  # same pose, same camera: only non-body joints (toes) differ


def test_whole_silhouettes_inside_the_image(dataset: dict[str, Path]) -> None:
    for split in ("train", "test_a", "test_b"):
        d = load_dataset(dataset[split])
        x, y, w, h = d.bbox.T
        assert (x > 0).all() and (y > 0).all() and (x + w < 320).all() and (y + h < 240).all()
        assert (h > 40).all()  # person height in the 320x240 image, px


def test_same_seed_same_dataset(mocap_dir: Path, dataset: dict[str, Path], tmp_path: Path) -> None:
    again = build_dataset(mocap_dir, tmp_path / "a", cfg=CFG, seed=3, progress=False)
    other = build_dataset(mocap_dir, tmp_path / "b", cfg=CFG, seed=4, progress=False)
    for split in ("train", "test_b"):
        d0, d1, d2 = (load_dataset(x[split]) for x in (dataset, again, other))
        assert np.array_equal(d0.masks_packed, d1.masks_packed) and np.array_equal(d0.x, d1.x)
        assert np.array_equal(d0.character, d1.character) and np.array_equal(d0.K, d1.K)
        assert not np.array_equal(d0.R_cw, d2.R_cw)


def test_training_rows_are_degraded_like_the_background_stage(dataset: dict[str, Path]) -> None:
    with np.load(dataset["train"], allow_pickle=False) as z:
        aug = z["augmented"]
    assert 0.5 < aug.mean() < 1.0  # probability 0.8: some rows stay clean
    for split in ("test_a", "test_b", "test_e"):
        with np.load(dataset[split], allow_pickle=False) as z:
            assert not z["augmented"].any()
    # training cameras roll a little (the image x axis leaves the ground plane), tests do not
    roll = lambda d: np.abs(load_dataset(d).R_cw[:, 0, 1])
    assert roll(dataset["train"]).max() > 0.02 and roll(dataset["test_a"]).max() < 1e-6


def test_holdout_characters_only_in_set_e(dataset: dict[str, Path]) -> None:
    e = load_dataset(dataset["test_e"])
    holdout = set(e.metadata["holdout_characters"])
    assert holdout and set(e.character) == holdout
    for split in ("train", "test_a", "test_b", "c"):
        assert not set(load_dataset(dataset[split]).character) & holdout


def test_cross_corpus_set_d(mocap_dir: Path, tmp_path: Path) -> None:
    cmu = tmp_path / "cmu"
    cmu.mkdir()
    for f in ("35.asf", "35_01.amc"):
        (cmu / f).symlink_to(BANDAI.parent / "cmu" / f)
    cfg = SynthConfig(
        frame_step=15,
        cross_frame_step=10,
        canvas=(64, 48),
        camera=CameraConfig(width=320, height=240),
        cross_corpus_dir=str(cmu),
    )
    out = build_dataset(mocap_dir, tmp_path / "ds", cfg=cfg, seed=1, progress=False)
    d, tr = load_dataset(out["test_d"]), load_dataset(out["train"])
    assert set(d.clip) == {"35_01"} and set(d.character) == {"gus", "hana"}
    assert d.metadata["cross_corpus_clips"] == ["35_01"]
    # the training skeleton and pose space: D's targets are comparable with the model's
    assert d.pose_space.joint_names == tr.pose_space.joint_names and d.x.shape[1] == tr.x.shape[1]
    err = np.linalg.norm(d.pose_space.joints_camera(d.x.astype(float)) - d.joints_cam, axis=2)
    assert np.median(err) < 5.0
    assert len(d) == 2 * len(range(0, 90, 10))  # 358 frames at 120 Hz -> 90 at 30 fps
    with pytest.raises(InputError, match="training mocap folder"):
        build_dataset(
            mocap_dir,
            tmp_path / "bad",
            cfg=SynthConfig(cross_corpus_dir=str(mocap_dir)),
            progress=False,
        )


def test_bad_synth_config_names_the_key() -> None:
    with pytest.raises(ConfigError, match="frame_step"):
        SynthConfig(frame_step=0)
    with pytest.raises(ConfigError, match="noise_sigma"):
        SynthVideoConfig(noise_sigma=-1.0)


def test_synth_video_truth(tmp_path: Path) -> None:
    paths = [BANDAI / f"{CLIPS[0]}.bvh", BANDAI / f"{CLIPS[2]}.bvh"]
    cfg = SynthVideoConfig(
        width=160,
        height=96,
        duration_s=6.0,
        gap_s=0.5,
        start_empty=True,
        distance=2500.0,
        margin=200.0,
    )
    info = make_synth_video(paths, tmp_path / "v.mp4", tmp_path / "t.npz", cfg=cfg, seed=1)
    t = np.load(tmp_path / "t.npz", allow_pickle=False)
    F = info["frames"]
    assert F == 180 and len(t["presence"]) == F
    masks = unpack_masks(t["masks"], t["mask_shape"])
    assert np.array_equal(t["presence"], masks.reshape(F, -1).any(1))
    pres = t["presence"]
    assert not pres[:15].any() and pres.any()  # starts empty, then the person walks in
    # leaves the picture and comes back at least once: absent -> present transitions
    assert np.count_nonzero(np.diff(pres.astype(int)) == 1) >= 2
    assert np.isnan(t["x"][~t["in_scene"]]).all() and np.isfinite(t["x"][t["in_scene"]]).all()
    assert np.all(t["visible_fraction"][pres] > 0) and t["visible_fraction"].max() == pytest.approx(
        1, abs=0.01
    )
    from mocapcam.pose import PoseSpace

    space = PoseSpace.from_arrays(t, "")
    assert np.allclose(
        truth_pose_vectors(t, space)[t["in_scene"]], t["x"][t["in_scene"]], atol=1e-5
    )
    cap = cv2.VideoCapture(str(tmp_path / "v.mp4"))
    n, frames = 0, []
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        frames.append(fr.astype(float))
        n += 1
    assert n == F and frames[0].shape == (96, 160, 3)
    # the person is visible in the video where the truth says so (and the empty scene is static)
    i = int(np.flatnonzero(pres)[len(np.flatnonzero(pres)) // 2])
    diff = np.abs(frames[i] - frames[2]).mean(2)
    m = masks[i] > 0
    assert diff[m].mean() > 3 * diff[~m].mean()


def test_embedded_demo_is_present_and_consistent() -> None:
    mp4, truth = DEMO_DIR / "demo.mp4", DEMO_DIR / "demo_truth.npz"
    assert mp4.stat().st_size < 1.5e6
    t = np.load(truth, allow_pickle=False)
    cap = cv2.VideoCapture(str(mp4))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(t["presence"])
    assert 8 <= len(t["presence"]) / float(t["fps"]) <= 12.5
    assert (~t["presence"]).sum() > 15 and t["presence"].sum() > 200
    assert str(t["character"]) == "hana"


def _facing(t) -> np.ndarray:
    """(F, 3) unit ground-plane facing of the truth's pelvis in camera coordinates (y down)."""
    names = list(t["joint_names"])
    J = t["joints_cam"]
    left = J[:, names.index("UpperLeg_L")] - J[:, names.index("UpperLeg_R")]
    f = np.cross(left, np.array([0.0, -1.0, 0.0]))
    f[:, 1] = 0.0
    return f / np.linalg.norm(f, axis=1, keepdims=True)


def test_towards_camera_pass(tmp_path: Path) -> None:
    """directions = (90,): the person walks towards the camera, facing it, fully in view."""
    cfg = SynthVideoConfig(width=128, height=96, directions=(90.0,), character="gus")
    paths = [BANDAI / "dataset-1_walk_normal_001.bvh"]
    make_synth_video(paths, tmp_path / "v.mp4", tmp_path / "t.npz", cfg=cfg, seed=0)
    t = np.load(tmp_path / "t.npz", allow_pickle=False)
    s = t["in_scene"]
    assert s.sum() > 30 and np.all(t["direction_deg"][s] == 90.0)
    z = t["pelvis_cam"][s, 2]
    assert z[0] - z[-1] > 1500.0 and np.mean(np.diff(z) < 0) > 0.95  # closer every frame
    assert z.min() > 1500.0 and z.max() < cfg.distance + cfg.wall_distance  # a sensible depth
    assert np.median(t["visible_fraction"][s]) > 0.99  # cut to frames with the body in view
    # the truth heading faces the camera (-z) in every frame: consistent with the travel
    assert np.all(_facing(t)[s] @ np.array([0.0, 0.0, -1.0]) > 0.7)


def test_directions_cycle_over_passes() -> None:
    """Each pass's net travel (camera frame) follows its azimuth: 0 = +x, 90 = -z (towards)."""
    body = select_bodies(load_bodies(CONFIG_DIR / "bodies"), names=["hana"])[0]
    dirs = (0.0, 90.0, -90.0, 45.0, 135.0, -45.0, -135.0, 180.0)
    cfg = SynthVideoConfig(width=128, height=96, directions=dirs, character="hana")
    m = load_motion(BANDAI / "dataset-1_walk_normal_001.bvh")
    cam = video_camera(cfg, body)
    plan = plan_passes(
        [m] * 9, cfg, cam, body, m.skeleton.names.index("Hips"), np.random.default_rng(0)
    )
    pel = cam.to_camera(plan.pos[:, m.skeleton.names.index("Hips")])
    assert plan.pass_index.max() == 8 and np.all(np.isnan(plan.direction[~plan.valid]))
    for k in range(9):
        s = plan.pass_index == k
        a = np.radians(dirs[k % 8])
        assert plan.direction[s][0] == dirs[k % 8]
        travel = (pel[s][-1] - pel[s][0])[[0, 2]]
        expect = np.array([np.cos(a), -np.sin(a)])
        assert travel @ expect / np.linalg.norm(travel) > 0.95, (k, travel)


def test_bad_directions() -> None:
    with pytest.raises(ConfigError, match="directions"):
        SynthVideoConfig(directions=())
