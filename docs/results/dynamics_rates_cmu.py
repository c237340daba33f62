"""AR(1) dynamics fitted on mocap that really has each rate: the CMU clips (120 Hz, so 60 and
30 fps are real samples), retargeted to the model's skeleton, encoded from 8 random views
(half to fit, half to score). Prints, per rate, the fit's noise variance over the 30 fps
fit's (a Brownian process: 30 / fps; smooth motion: (30 / fps)^2) and the held-out views'
transition log-density per frame under the fit at that rate and under the 30 fps fit
resampled by simulation (`Dynamics.at_fps`, the default). The exact AR(1) resampling
(method "power") needs a 30 fps matrix without eigenvalues on the negative real axis,
which the CMU fit does not have (printed).

    python docs/results/dynamics_rates_cmu.py
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from mocapcam.camera import camera_from_view
from mocapcam.dynamics import Dynamics
from mocapcam.model import PoseModel
from mocapcam.motion import load_motion, resample
from mocapcam.retarget import retarget

CMU = Path(__file__).resolve().parents[3] / "shared" / "data" / "mocap" / "cmu"


def main() -> None:
    space = PoseModel.load(None).pose_space
    names = ("49_18", "49_19", "49_20", "35_01")
    motions = [retarget(load_motion(CMU / f"{n}.amc"), space, name=n) for n in names]
    rng = np.random.default_rng(0)
    views = [
        camera_from_view(
            float(rng.uniform(0, 360)),
            float(rng.uniform(-5, 25)),
            4000.0,
            50.0,
            640,
            480,
            np.zeros(3),
        ).R_cw
        for _ in range(8)
    ]

    def seqs(fps: float, half: int) -> list[np.ndarray]:
        out = []
        for m in motions:
            r = resample(m, fps)
            out += [space.encode(r, v) for k, v in enumerate(views) if k % 2 == half]
        return out

    def score(d: Dynamics, data: list[np.ndarray]) -> float:
        tot = sum(
            float(np.sum(np.diag(d.log_transition_from_mean(d.mean(s[:-1, None]), s[1:]))))
            for s in data
        )
        return tot / sum(len(s) - 1 for s in data)

    d30 = Dynamics.fit(seqs(30.0, 0), order=1, fps=30.0)
    ev = np.linalg.eigvals(d30.coefs_[0])
    neg = ev[(ev.real < -1e-9) & (np.abs(ev.imag) < 1e-9)].real
    print(f"CMU clips {', '.join(names)} at 120 Hz; 30 fps fit: negative real eigenvalues {neg}")
    print(f"30 fps: held-out log p(x_t | x_t-1) per frame {score(d30, seqs(30.0, 1)):.1f}")
    for fps in (24.0, 25.0, 50.0, 60.0):
        ref = Dynamics.fit(seqs(fps, 0), order=1, fps=fps)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sim = d30.at_fps(fps)
        test = seqs(fps, 1)
        ratio = ref.noise_var.mean() / d30.noise_var.mean()
        print(
            f"{fps:g} fps: fit's noise var / 30 fps fit's {ratio:.3f} "
            f"(Brownian {30 / fps:.3f}, smooth {(30 / fps) ** 2:.3f}); simulated from 30: "
            f"{sim.noise_var.mean() / ref.noise_var.mean():.2f} of the fit's; held-out log p per "
            f"frame: fit {score(ref, test):.1f}, simulated from 30 {score(sim, test):.1f}"
        )


if __name__ == "__main__":
    main()
