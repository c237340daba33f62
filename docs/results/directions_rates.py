"""The rates suite's per-rate table for tracker variants on the same observations.

    python docs/results/directions_rates.py --clips /work/cache/fps5/rates --seeds 0 1 2 3

The observations are made first by `mocapcam eval-directions --suite rates --clips DIR`
(which prints the per-clip table and the per-rate table of the default). Each variant
tracks every clip's cached observations once per seed:

* simulate (the default, `mocapcam run`): the dynamics resampled to the clip's rate by
  simulation (`Dynamics.at_fps`), only travel_window (and fixed_lag's floor, half of it)
  converted to the rate by the tracker;
* power: the exact AR(1) at the clip's rate (`Dynamics.at_fps(method="power")`);
* +rate: every other frame count (fixed_lag, off_frames, lost_frames, history_frames)
  scaled by fps / 30 and each per-frame hazard (presence_switch, flip_probability,
  heading_jump, jump_probability) at the same rate per second, 1 - (1 - p)^(30 / fps);
* +temper: and likelihood_power x 30 / fps (at most 1): the same evidence per second;
* +smooth: and smooth_noise_scale x 30 / fps.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import warnings
from pathlib import Path

import numpy as np

from mocapcam import tracker as trk
from mocapcam.config import Config, load_config
from mocapcam.directions import (
    SUITES,
    by_rate,
    format_rates,
    load_observations,
    mean_over_seeds,
    pooled,
    score_clip,
    track,
)
from mocapcam.model import PoseModel, load_npz


def rate_config(cfg: Config, fps: float, variant: str) -> Config:
    """cfg with the variant's tracker constants at fps (travel_window stays at its 30 fps
    value: the tracker converts it itself)."""
    t, k = cfg.tracker, fps / trk.TRAVEL_FPS
    if "+rate" in variant and k != 1.0:

        def frames(n: int, least: int = 1) -> int:
            return max(least, round(n * k))

        def hazard(p: float) -> float:
            return float(-np.expm1(np.log1p(-p) / k))

        t = dataclasses.replace(
            t,
            fixed_lag=t.fixed_lag and frames(t.fixed_lag),
            off_frames=frames(t.off_frames),
            lost_frames=frames(t.lost_frames),
            history_frames=frames(t.history_frames, 0),
            presence_switch=hazard(t.presence_switch),
            flip_probability=hazard(t.flip_probability),
            heading_jump=hazard(t.heading_jump),
            jump_probability=hazard(t.jump_probability),
        )
    if "+temper" in variant:
        t = dataclasses.replace(t, likelihood_power=min(1.0, t.likelihood_power / k))
    if "+smooth" in variant:
        t = dataclasses.replace(t, smooth_noise_scale=t.smooth_noise_scale / k)
    return dataclasses.replace(cfg, tracker=t)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clips", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument(
        "--variants", nargs="+", default=["simulate", "power", "simulate+rate", "power+rate"]
    )
    args = ap.parse_args()
    model, cfg = PoseModel.load(None), load_config(None)
    clips = SUITES["rates"]
    obs = {}
    for c in clips:
        cache = args.clips / f"{c.name}.observations.npz"
        key = json.loads(str(load_npz(cache, "observation cache")["metadata"]))["key"]
        obs[c.name] = load_observations(cache, key)
    rates = sorted({c.fps for c in clips})
    for variant in args.variants:
        method = "power" if variant.startswith("power") else "simulate"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            dyn = {r: model.dynamics.at_fps(r, method=method) for r in rates}
        cfgs = {r: rate_config(cfg, r, variant) for r in rates}
        reports = []
        for s in args.seeds:
            rows = {}
            for c in clips:
                res = track(obs[c.name], model, cfgs[c.fps], trk, s, dyn[c.fps])
                truth = args.clips / f"{c.name}.npz"
                rows[c.name] = score_clip(truth, res, obs[c.name], model.pose_space)
            reports.append(
                {"clips": rows, "overall": pooled(rows, clips), "rates": by_rate(rows, clips)}
            )
        m = mean_over_seeds(reports)
        print(f"== {variant} (means over tracker seeds {' '.join(map(str, args.seeds))})")
        print(format_rates(m["rates"]))
        per = {k: [r["rates"][k]["tracker"]["flip_pct"] for r in reports] for k in m["rates"]}
        print(
            "tracker flip% per seed: "
            + "; ".join(f"{k}: " + " ".join(f"{v:.1f}" for v in vs) for k, vs in per.items())
        )
        print()


if __name__ == "__main__":
    main()
