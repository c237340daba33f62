from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
DATA = SHARED / "data"
BANDAI = DATA / "mocap" / "bandai-1"
CMU = DATA / "mocap" / "cmu"
VIDEO = DATA / "video" / "walk-side-wall.mp4"

#: The Bandai-Namco dataset-1 skeleton's joints, in file order.
BANDAI_JOINTS = (
    "joint_Root", "Hips", "Spine", "Chest", "Neck", "Head",
    "Shoulder_L", "UpperArm_L", "LowerArm_L", "Hand_L",
    "Shoulder_R", "UpperArm_R", "LowerArm_R", "Hand_R",
    "UpperLeg_L", "LowerLeg_L", "Foot_L", "Toes_L", "UpperLeg_R", "LowerLeg_R", "Foot_R", "Toes_R",
)  # fmt: skip


@pytest.fixture(scope="session", autouse=True)
def _rerun_analytics_off(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Rerun collects usage data by default: switch it off under a test-local config dir.

    The `analytics disable` call itself queues an event under XDG_DATA_HOME, so both point
    at test-local folders: the tests never touch the user's real Rerun config or data."""
    os.environ["XDG_CONFIG_HOME"] = str(tmp_path_factory.mktemp("xdg_config"))
    os.environ["XDG_DATA_HOME"] = str(tmp_path_factory.mktemp("xdg_data"))
    rerun = Path(sys.executable).with_name("rerun")
    cmd = [str(rerun)] if rerun.exists() else [sys.executable, "-m", "rerun"]
    subprocess.run([*cmd, "analytics", "disable"], capture_output=True, check=False)


@pytest.fixture(scope="session")
def small_config():
    """The default config with a small synthetic dataset (fast to render and train)."""
    from mocapcam.config import load_config

    cfg = load_config()
    return cfg.with_section(
        "synth", max_train=1500, max_test_a=150, max_test_b=150, frame_step=8, views_per_frame=1
    ).with_section("train", codebook_silhouettes=300, dynamics_views=1)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory, small_config) -> Path:
    """A small dataset rendered once per session from a subset of the Bandai clips."""
    from mocapcam.synth import build_dataset

    src = tmp_path_factory.mktemp("mocap")
    for p in sorted(BANDAI.glob("dataset-1_*_00[1].bvh")):
        if any(k in p.name for k in ("walk_", "walk-back", "bye_", "guide_")):
            (src / p.name).symlink_to(p)
    out = tmp_path_factory.mktemp("dataset")
    build_dataset(src, out, cfg=small_config.synth, seed=0, progress=False)
    return out


@pytest.fixture(scope="session")
def small_model_path(tmp_path_factory: pytest.TempPathFactory, small_dataset, small_config) -> Path:
    """A model trained once per session on `small_dataset`."""
    from mocapcam.train import train_from_dataset

    model = train_from_dataset(small_dataset, small_config, seed=0, progress=False)
    path = tmp_path_factory.mktemp("model") / "small_model.npz"
    model.save(path)
    return path
