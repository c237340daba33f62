"""Batch runs: input expansion, output names that cannot collide, skip / --force, one bad
file failing alone, --jobs 2 and a local Dask cluster giving the sequential run's outputs,
and parallel_map (the training steps' hook)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from mocapcam.api import DEMO_VIDEO
from mocapcam.batch import (
    exit_code,
    expand_inputs,
    output_names,
    parallel_map,
    plan,
    run_batch,
    use_engine,
)
from mocapcam.cli import main
from mocapcam.errors import EXIT_INPUT, InputError, UsageError

FRAMES = 45  # the person walks in at frame 34: a few tracked frames per clip


@pytest.mark.parametrize(
    ("files", "names"),
    [
        (["/d/a/walk.mp4", "/d/b/walk.mp4", "/d/a/run.mp4"], ["a_walk", "b_walk", "run"]),
        (["/x/a/walk.mp4", "/y/a/walk.mp4"], ["x_a_walk", "y_a_walk"]),
        (["/x/a/walk.mp4", "/x/a/walk.avi"], ["walk_mp4", "walk_avi"]),
        (["/x/Walk.mp4", "/y/walk.mp4"], ["x_Walk", "y_walk"]),  # case-insensitive disks
        (["/x/a_b/walk.mp4", "/x/a/b_walk.mp4"], ["walk", "b_walk"]),
    ],
)
def test_output_names_do_not_collide(files: list[str], names: list[str]) -> None:
    assert output_names([Path(f) for f in files]) == names


def test_expand_inputs(tmp_path: Path) -> None:
    (tmp_path / "d" / "sub").mkdir(parents=True)
    for f in ("d/b.mp4", "d/sub/a.MOV", "d/notes.txt", "c.mp4"):
        (tmp_path / f).write_bytes(b"x")
    got = expand_inputs([tmp_path / "d", tmp_path / "c.mp4", tmp_path / "d" / "b.mp4"])
    assert [p.relative_to(tmp_path).as_posix() for p in got] == ["c.mp4", "d/b.mp4", "d/sub/a.MOV"]
    with pytest.raises(InputError, match="no such file"):
        expand_inputs([tmp_path / "missing.mp4"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no video files"):
        expand_inputs([tmp_path / "empty"])
    with pytest.raises(UsageError):
        expand_inputs([tmp_path / "c.mp4"], kind="camera")


@pytest.fixture(scope="module")
def clips(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two `walk.mp4` in different folders (the demo clip) and a broken one."""
    d = tmp_path_factory.mktemp("clips")
    for sub in ("a", "b"):
        (d / sub).mkdir()
        shutil.copy(DEMO_VIDEO, d / sub / "walk.mp4")
    (d / "broken.mp4").write_bytes(b"this is not a video")
    return d


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def test_batch_command(clips: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    args = ["run", "video", str(clips), "--out-dir", str(out), "--max-frames", str(FRAMES)]
    args += ["--formats", "npz,bvh"]
    code = main(args)
    err = capsys.readouterr().err
    assert code == EXIT_INPUT, err  # the broken file fails alone...
    assert sorted(p.name for p in out.iterdir()) == [
        "a_walk.bvh",
        "a_walk.npz",
        "b_walk.bvh",
        "b_walk.npz",
    ]
    table = err[err.index("input") :]
    assert "2 done, 0 skipped, 1 failed" in table and "broken.mp4" in table
    assert len(_arrays(out / "a_walk.npz")["frame"]) == FRAMES  # ...the others complete
    mtime = (out / "a_walk.npz").stat().st_mtime_ns
    # again: the finished ones are skipped, the broken one fails again
    assert main(args) == EXIT_INPUT
    assert "0 done, 2 skipped, 1 failed" in capsys.readouterr().err
    assert (out / "a_walk.npz").stat().st_mtime_ns == mtime
    # --force redoes them; without the broken file the exit code is 0
    ok = [str(clips / "a" / "walk.mp4"), str(clips / "b" / "walk.mp4")]
    assert main(["run", "video", *ok, *args[3:], "--force"]) == 0
    assert "2 done, 0 skipped, 0 failed" in capsys.readouterr().err
    assert (out / "a_walk.npz").stat().st_mtime_ns != mtime


@pytest.fixture(scope="module")
def sequential(clips: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict]:
    inputs = expand_inputs([clips / "a", clips / "b"])
    out = tmp_path_factory.mktemp("seq")
    results = run_batch(plan(inputs, out, ("npz",), max_frames=FRAMES))
    assert [r.status for r in results] == ["done", "done"]
    return {r.name: _arrays(r.outputs["npz"]) for r in results}


def _same(a: dict[str, dict], b: dict[str, dict]) -> None:
    assert a.keys() == b.keys()
    for name, arrays in a.items():
        for k, v in arrays.items():
            if np.asarray(v).dtype.kind == "f":
                # worker processes may run BLAS with another thread count than the parent:
                # float32 outputs agree to rounding, not bit for bit
                np.testing.assert_allclose(
                    v, b[name][k], rtol=1e-5, atol=1e-6, equal_nan=True, err_msg=f"{name}: {k}"
                )
            else:
                np.testing.assert_array_equal(v, b[name][k], err_msg=f"{name}: {k}")


def test_two_local_processes_equal_the_sequential_run(
    sequential, clips: Path, tmp_path: Path
) -> None:
    inputs = expand_inputs([clips / "a", clips / "b"])
    results = run_batch(plan(inputs, tmp_path, ("npz",), max_frames=FRAMES), "local", 2)
    assert exit_code(results) == 0
    _same(sequential, {r.name: _arrays(r.outputs["npz"]) for r in results})


def test_dask_cluster_equals_the_sequential_run(sequential, clips: Path, tmp_path: Path) -> None:
    """--engine dask --cluster ADDRESS: a running scheduler with 2 workers."""
    distributed = pytest.importorskip("distributed")
    inputs = expand_inputs([clips / "a", clips / "b"])
    jobs = plan(inputs, tmp_path, ("npz",), max_frames=FRAMES)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as c:
        results = run_batch(jobs, "dask", 2, cluster=c.scheduler_address)
    assert [r.status for r in results] == ["done", "done"]
    _same(sequential, {r.name: _arrays(r.outputs["npz"]) for r in results})


def test_dask_engine_starts_a_local_cluster() -> None:
    """--engine dask without --cluster: a local cluster of --jobs workers for the run."""
    pytest.importorskip("distributed")
    with use_engine("dask", 2) as eng:
        assert eng.workers == 2
        assert (
            parallel_map(output_names, [[Path("/a/w.mp4"), Path("/b/w.mp4")]] * 3)
            == [["a_w", "b_w"]] * 3
        )


def _square(x: int) -> int:
    if x < 0:
        raise ValueError(f"negative: {x}")
    return x * x


def test_parallel_map_keeps_order_and_raises() -> None:
    items = list(range(7))
    assert parallel_map(_square, items) == [x * x for x in items]
    with use_engine("local", 2) as eng:
        assert eng.workers == 2
        assert parallel_map(_square, items) == [x * x for x in items]
        with pytest.raises(ValueError, match="negative: -1"):
            parallel_map(_square, [1, -1, 2])
    with pytest.raises(UsageError, match="--jobs"):
        run_batch(plan([Path("x.mp4")], "out", ("npz",)), "local", 0)
    with pytest.raises(UsageError, match="--engine"):
        use_engine("spark").__enter__()


def test_parallel_training_steps_give_the_same_data(tmp_path: Path) -> None:
    """`train --jobs 2`: splits rendered in parallel and descriptors in chunks across
    workers give exactly the serial rows."""
    from conftest import BANDAI

    from mocapcam.config import load_config
    from mocapcam.model import PoseModel
    from mocapcam.synth import build_dataset, load_dataset
    from mocapcam.train import describe_dataset

    src = tmp_path / "mocap"
    src.mkdir()
    for name in ("walk_normal_001", "walk_proud_001", "bye_normal_001", "guide_normal_001"):
        (src / f"dataset-1_{name}.bvh").symlink_to(BANDAI / f"dataset-1_{name}.bvh")
    cfg = load_config().with_section(
        "synth", max_train=120, max_test_a=30, max_test_b=30, frame_step=8, views_per_frame=1
    )
    descriptor = PoseModel.load(None).descriptor
    out = {}
    for jobs in (1, 2):
        with use_engine("local", jobs):
            build_dataset(src, tmp_path / f"ds{jobs}", cfg=cfg.synth, seed=0, progress=False)
            ds = load_dataset(tmp_path / f"ds{jobs}" / "train.npz")
            out[jobs] = (
                _arrays(tmp_path / f"ds{jobs}" / "train.npz"),
                describe_dataset(descriptor, ds.masks, len(ds), chunk=10),
            )
    (a, za), (b, zb) = out[1], out[2]
    assert sorted(a) == sorted(b) and len(za) == 50
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    np.testing.assert_array_equal(za, zb)


def test_ray_engine_runs_tasks() -> None:
    """Ray workers import tasks from the package (not from the tests folder)."""
    pytest.importorskip("ray")
    pairs = [[Path("/a/w.mp4"), Path("/b/w.mp4")], [Path("/a/x.mp4")]]
    with use_engine("ray", 2) as eng:
        assert eng.workers >= 1
        assert parallel_map(output_names, pairs) == [["a_w", "b_w"], ["x"]]
        with pytest.raises(Exception, match="no such file"):
            parallel_map(expand_inputs, [["/nonexistent/a.mp4"], ["/nonexistent/b.mp4"]])
