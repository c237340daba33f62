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


@pytest.fixture(scope="session", autouse=True)
def _rerun_analytics_off(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Rerun collects usage data by default: switch it off under a test-local config dir."""
    cfg = tmp_path_factory.mktemp("xdg_config")
    os.environ["XDG_CONFIG_HOME"] = str(cfg)
    rerun = Path(sys.executable).with_name("rerun")
    cmd = [str(rerun)] if rerun.exists() else [sys.executable, "-m", "rerun"]
    subprocess.run([*cmd, "analytics", "disable"], capture_output=True, check=False)
