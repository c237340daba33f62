"""Exports: BVH / CSV / TRC / C3D round trips (own reader, bvhio, ezc3d), the world frame,
the root trajectory from silhouette boxes, gap filling / splitting, bad inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.camera import Camera, look_at
from mocapcam.errors import InputError
from mocapcam.export import (
    ExportOptions,
    PoseTrack,
    camera_from_fov,
    estimate_trajectory,
    export_track,
    read_trc,
    world_pose,
)
from mocapcam.motion import Motion, load_motion, read_bvh
from mocapcam.pose import PoseSpace

W, H, FOV = 640, 360, 50.0
GAP = slice(40, 50)  # the tracker is off here


def _camera(eye: np.ndarray, target: np.ndarray) -> Camera:
    k = camera_from_fov((W, H), FOV)
    R = look_at(eye, target)
    return Camera(k.fx, k.fy, k.cx, k.cy, W, H, R, -R @ eye)


def _track(motion: Motion, space: PoseSpace, cam: Camera, n: int) -> tuple[PoseTrack, np.ndarray]:
    """A PoseTrack whose silhouette boxes are the projections of the true body (joints plus
    a head top 120 mm above the head joint and soles 30 mm below the feet) -> (track,
    true pelvis in camera coordinates)."""
    m = motion.slice(0, n)
    x = space.encode(m, cam.R_cw)
    world = m.joint_positions()
    s = m.skeleton
    pelvis_cam = cam.to_camera(world[:, s.index(space.pelvis)])
    j = space.joints_camera(x) + pelvis_cam[:, None]
    up = cam.R_cw @ np.array([0.0, 1.0, 0.0])  # world up in camera axes
    head = j[:, [space.joint_names.index("Head")]] + 120.0 * up
    soles = j[:, [space.joint_names.index(k) for k in ("Toes_L", "Toes_R", "Foot_L", "Foot_R")]]
    pts = np.concatenate([j, head, soles - 30.0 * up], axis=1)
    uv = cam.project_camera(pts)
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    bbox = np.concatenate([lo, hi - lo], axis=1)
    low = np.argmax(uv[:, :, 1], axis=1)
    foot = uv[np.arange(n), low]
    smoothed = x.copy()
    smoothed[GAP] = np.nan
    tracked = np.all(np.isfinite(smoothed), axis=1)
    track = PoseTrack(
        frame=np.arange(n),
        time=np.arange(n) / 30.0,
        tracked=tracked,
        presence=np.full(n, 0.9),
        probability=np.where(tracked, 0.8, 0.0),
        smoothed=smoothed,
        bbox=bbox,
        foot=foot,
        image_size=(W, H),
        fps=30.0,
        space=space,
    )
    return track, pelvis_cam


@pytest.fixture(scope="module")
def walk() -> tuple[Motion, PoseSpace]:
    m = load_motion(BANDAI / "dataset-1_walk-back_active_001.bvh")
    return m, PoseSpace.fit([m])


@pytest.fixture(scope="module")
def side(walk) -> tuple[PoseTrack, np.ndarray]:
    """The walk (along world -Z) seen from the side: across the image, one depth."""
    m, space = walk
    cam = _camera(np.array([4500.0, 1200.0, 1500.0]), np.array([0.0, 900.0, 1500.0]))
    return _track(m, space, cam, 90)


@pytest.fixture(scope="module")
def exported(side, tmp_path_factory) -> dict:
    track, _ = side
    d = tmp_path_factory.mktemp("export")
    out = {k: d / f"walk.{k}" for k in ("bvh", "csv", "trc")}
    summary = export_track(track, **out)
    return {"summary": summary, **out}


def _csv_joints(path: Path, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True)
    joints = np.stack([[data[f"{n}x"], data[f"{n}y"], data[f"{n}z"]] for n in names], -1)
    return data, np.transpose(joints, (1, 2, 0))  # (N, J, 3)


def test_trajectory_from_boxes_recovers_the_pelvis(side) -> None:
    track, pelvis_true = side
    traj = estimate_trajectory(track, camera_from_fov(track.image_size, FOV))
    ok = np.all(np.isfinite(traj.pelvis_cam), axis=1)
    assert not ok[GAP].any() and ok.sum() == 80
    err = np.abs(traj.pelvis_cam[ok] - pelvis_true[ok])
    depth_ratio = traj.pelvis_cam[ok, 2] / pelvis_true[ok, 2]
    assert np.median(np.abs(depth_ratio - 1.0)) < 0.05, np.median(depth_ratio)
    assert np.median(err[:, 0]) < 100.0 and np.median(err[:, 1]) < 100.0, np.median(err, 0)


def test_world_frame_is_y_up_on_the_ground(side) -> None:
    track, _ = side
    traj = estimate_trajectory(track, camera_from_fov(track.image_size, FOV))
    pose = world_pose(track, traj)
    ok = pose.valid
    names = track.space.joint_names
    y = pose.joints[ok][..., 1]
    head, hips = y[:, names.index("Head")], y[:, names.index("Hips")]
    feet = y[:, [names.index("Toes_L"), names.index("Toes_R")]].min(axis=1)
    assert np.all(head > hips) and np.all(hips > feet + 500.0)
    assert np.median(np.abs(feet)) < 80.0  # the feet are on the ground plane (Y = 0)
    # the person walks along world -Z, seen from +X (image right = world -Z): left to right
    root = pose.root[ok]
    assert root[-1, 0] - root[0, 0] > 1000.0
    assert abs(root[-1, 1] - root[0, 1]) < 100.0  # walking on the level
    np.testing.assert_allclose(root[0, [0, 2]], 0.0, atol=1e-6)  # origin below the start


def test_pitch_is_estimated_from_a_walk_in_depth(walk) -> None:
    m, space = walk
    # camera 12 degrees down, looking along the walk (the person walks away from it)
    eye = np.array([0.0, 2200.0, 6500.0])
    target = eye + np.array([0.0, -np.tan(np.radians(12.0)), -1.0])
    track, _ = _track(m, space, _camera(eye, target), 150)
    traj = estimate_trajectory(track, camera_from_fov(track.image_size, FOV))
    assert traj.tilt_estimated
    assert abs(traj.pitch_deg - 12.0) < 2.0, traj.pitch_deg
    assert abs(traj.ground_height_mm - 2200.0) < 250.0, traj.ground_height_mm


def test_bvh_reads_back_with_the_projects_reader(exported, side) -> None:
    track, _ = side
    _, joints = _csv_joints(exported["csv"], track.space.joint_names)
    motion = read_bvh(exported["bvh"])
    assert motion.frame_rate == 30.0
    assert motion.skeleton.names == track.space.joint_names
    ((start, stop),) = exported["summary"]["takes"]
    assert (start, stop) == (0, 90) and motion.n_frames == 90
    np.testing.assert_allclose(motion.joint_positions(), joints[start:stop], atol=1.0)


def test_bvh_reads_back_with_bvhio(exported, side) -> None:
    bvhio = pytest.importorskip("bvhio")
    track, _ = side
    _, joints = _csv_joints(exported["csv"], track.space.joint_names)
    root = bvhio.readAsHierarchy(str(exported["bvh"]))
    layout = root.layout()
    by_name = {j.Name: j for j, _, _ in layout}
    assert set(by_name) == set(track.space.joint_names)
    for f in (0, 45, 89):  # a tracked frame, a filled one, the last
        root.loadPose(f, recursive=True)
        got = np.array([list(by_name[n].PositionWorld) for n in track.space.joint_names])
        np.testing.assert_allclose(got * 10.0, joints[f], atol=1.0)  # BVH in cm


def test_gap_filled_and_marked(exported, side) -> None:
    track, _ = side
    data, joints = _csv_joints(exported["csv"], track.space.joint_names)
    filled = data["filled"].astype(bool)
    assert np.array_equal(np.flatnonzero(filled), np.arange(40, 50))
    assert not data["tracked"][GAP].any() and data["tracked"][:40].all()
    assert np.all(np.isfinite(joints))
    # the filled root moves smoothly between the frames on either side of the gap
    step = np.linalg.norm(np.diff(joints[38:52, 0], axis=0), axis=1)
    assert step.max() < 3.0 * np.median(np.linalg.norm(np.diff(joints[:38, 0], axis=0), axis=1))
    assert exported["summary"]["filled"] == 10


def test_split_writes_one_take_per_tracked_stretch(side, tmp_path: Path) -> None:
    track, _ = side
    s = export_track(
        track, bvh=tmp_path / "w.bvh", csv=tmp_path / "w.csv", options=ExportOptions(gaps="split")
    )
    assert s["takes"] == [(0, 40), (50, 90)] and s["filled"] == 0
    a = read_bvh(tmp_path / "w-take01.bvh")
    b = read_bvh(tmp_path / "w-take02.bvh")
    assert (a.n_frames, b.n_frames) == (40, 40)
    _, joints = _csv_joints(tmp_path / "w.csv", track.space.joint_names)
    assert np.all(np.isnan(joints[GAP]))
    np.testing.assert_allclose(b.joint_positions(), joints[50:90], atol=1.0)


def test_trc_round_trip(exported, side) -> None:
    track, _ = side
    _, joints = _csv_joints(exported["csv"], track.space.joint_names)
    names, times, markers = read_trc(exported["trc"])
    assert tuple(names) == track.space.joint_names
    np.testing.assert_allclose(times, np.arange(90) / 30.0, atol=1e-6)
    np.testing.assert_allclose(markers, joints, atol=1e-3)
    head = exported["trc"].read_text().splitlines()[2].split("\t")
    assert head[4] == "mm" and head[2] == "90" and head[3] == str(len(names))


def test_c3d_round_trip(side, tmp_path: Path) -> None:
    ezc3d = pytest.importorskip("ezc3d")
    track, _ = side
    export_track(track, c3d=tmp_path / "w.c3d", csv=tmp_path / "w.csv")
    _, joints = _csv_joints(tmp_path / "w.csv", track.space.joint_names)
    c = ezc3d.c3d(str(tmp_path / "w.c3d"))
    assert c["parameters"]["POINT"]["LABELS"]["value"] == list(track.space.joint_names)
    assert c["parameters"]["POINT"]["RATE"]["value"][0] == 30.0
    pts = np.transpose(c["data"]["points"][:3], (2, 1, 0))
    np.testing.assert_allclose(pts, joints, atol=1e-2)


def test_poses_file_errors(side, tmp_path: Path) -> None:
    track, _ = side
    base = {
        "frame": track.frame,
        "time": track.time,
        "tracked": track.tracked,
        "presence": track.presence,
        "probabilities": track.probability[:, None],
        "smoothed": track.smoothed,
    }
    with pytest.raises(InputError, match="no skeleton"):
        PoseTrack.from_arrays(base)
    with pytest.raises(InputError, match="re-run"):
        PoseTrack.from_arrays(base, space=track.space)
    with pytest.raises(InputError, match="lacks smoothed"):
        PoseTrack.from_arrays({k: v for k, v in base.items() if k != "smoothed"})
    never = PoseTrack(**{**track.__dict__, "smoothed": np.full_like(track.smoothed, np.nan)})
    with pytest.raises(InputError, match="never on"):
        export_track(never, bvh=tmp_path / "x.bvh")
    assert not (tmp_path / "x.bvh").exists()


def _poses_npz(track: PoseTrack, path: Path) -> Path:
    """The arrays of a `run --poses-out` file for `track`."""
    np.savez(
        path,
        frame=track.frame,
        time=track.time,
        tracked=track.tracked,
        presence=track.presence,
        probabilities=np.stack([track.probability, 1.0 - track.probability], axis=1),
        smoothed=track.smoothed,
        pose=track.smoothed,
        bbox=track.bbox,
        foot=track.foot,
        image_size=np.array(track.image_size),
        fps=np.array(track.fps),
        **track.space.to_arrays(""),
    )
    return path


def test_export_command(side, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from mocapcam.cli import main

    track, _ = side
    npz = _poses_npz(track, tmp_path / "walk.npz")
    bvh, trc = tmp_path / "out" / "walk.bvh", tmp_path / "out" / "walk.trc"
    code = main(
        ["export", str(npz), "--bvh-out", str(bvh), "--trc-out", str(trc), "--gaps", "fill"]
    )
    assert code == 0
    assert "80/90 tracked frames (10 filled, 1 take)" in capsys.readouterr().err
    assert read_bvh(bvh).n_frames == 90 and read_trc(trc)[2].shape == (90, 21, 3)
    assert main(["export", str(npz)]) != 0
    assert "nothing to export" in capsys.readouterr().err
    assert main(["export", str(npz), "--bvh-out", str(bvh), "--fov", "500"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fov" in err[0]


def test_run_writes_exports(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`mocapcam run video --bvh-out --csv-out` in one go, without a --poses-out file."""
    from mocapcam.api import DEMO_VIDEO
    from mocapcam.cli import main

    bvh, csv = tmp_path / "d.bvh", tmp_path / "d.csv"
    args = ["run", "video", str(DEMO_VIDEO), "--no-rerun", "--max-frames", "50"]
    assert main([*args, "--bvh-out", str(bvh), "--csv-out", str(csv)]) == 0
    assert "exported" in capsys.readouterr().err
    motion = read_bvh(bvh)
    data = np.genfromtxt(csv, delimiter=",", names=True)
    assert len(data) == 50 and motion.frame_rate == 30.0
    first = int(np.flatnonzero(data["tracked"])[0])
    assert motion.n_frames == 50 - first
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.bvh", "d.csv"]  # nothing else
    # an export path that is also the input is refused before anything runs
    assert main([*args, "--csv-out", str(DEMO_VIDEO)]) != 0
    assert "--csv-out" in capsys.readouterr().err
