"""A wheel built by `pip wheel .` is complete: installed into a fresh venv (outside the
repository) it runs `mocapcam synth` with its own body models and default config."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import BANDAI, ROOT

TINY = """
[synth]
max_train = 40
max_test_a = 10
max_test_b = 10
max_test_d = 0
max_test_e = 0
frame_step = 30
views_per_frame = 1
"""


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    r = subprocess.run(
        cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=900, check=False
    )
    assert r.returncode == 0, f"{' '.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
    return r


def test_wheel_runs_synth(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    wheels = tmp_path / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "-w", str(wheels), "-q"],
         tmp_path, env)  # fmt: skip
    (wheel,) = wheels.glob("mocapcam-*.whl")
    venv = tmp_path / "venv"
    # the runtime dependencies come from this environment's site-packages (no downloads)
    _run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], tmp_path, env)
    py = venv / "bin" / "python"
    _run([str(py), "-m", "pip", "install", "--no-deps", "-q", str(wheel)], tmp_path, env)
    where = _run([str(py), "-c", "import mocapcam; print(mocapcam.__file__)"], tmp_path, env)
    assert str(venv) in where.stdout, where.stdout  # the wheel's copy, not the checkout
    probe = "from mocapcam.config import CONFIG_DIR as d, load_config; "
    probe += "load_config(d / 'default.toml'); print(len(list((d / 'bodies').glob('*.toml'))))"
    n_bodies = _run([str(py), "-c", probe], tmp_path, env)
    assert int(n_bodies.stdout) == len(list((ROOT / "configs" / "bodies").glob("*.toml")))
    mocap = tmp_path / "mocap"
    mocap.mkdir()
    for p in sorted(BANDAI.glob("dataset-1_walk*_00[1].bvh"))[:3]:
        (mocap / p.name).symlink_to(p)
    (tmp_path / "tiny.toml").write_text(TINY)
    out = tmp_path / "ds"
    _run(
        [str(venv / "bin" / "mocapcam"), "synth", "--mocap", str(mocap), "--out", str(out)]
        + ["--config", "tiny.toml", "-q"],
        tmp_path,
        env,
    )
    assert (out / "train.npz").is_file() and (out / "test_a.npz").is_file()
