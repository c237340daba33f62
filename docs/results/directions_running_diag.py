# ruff: noqa: E501, B023, UP031
"""Per-frame diagnosis of heading flips on a direction suite (issue 10.2, run5).

    python docs/results/directions_running_diag.py FOLDER SUITE SEEDS [v|s] [CLIPS]

FOLDER: a suite's clips with their cached observations (eval-directions --clips), SUITE a
key of directions.SUITES, SEEDS comma-separated tracker seeds; "s": each seed's flip
frames, "v": every frame of the last seed (the modes' heading errors, the outputs', the
causal and the centred travel directions, the ground position and the box); CLIPS:
comma-separated clip names. Per clip (means over the seeds): top = the per-frame top
mode's flip %, any = % of frames with a mode within 90 degrees of the truth, tw4 = % with
both a right and a wrong mode, trk / lag / smo flip %, trv>90 = % of frames whose causal
travel direction (with confidence > 0) is > 90 degrees off the truth's, conf = its mean
confidence; the tracker's flips split by the travel evidence of their frame (none, wrong,
right) and the share of frames without any.
"""

import json
import sys
from pathlib import Path

import numpy as np

from mocapcam import directions as D
from mocapcam import tracker as T
from mocapcam.config import load_config
from mocapcam.model import PoseModel, load_npz
from mocapcam.synth import truth_pose_vectors

folder = Path(sys.argv[1])
suite = sys.argv[2]
seeds = [int(s) for s in sys.argv[3].split(",")]
verbose = sys.argv[4] if len(sys.argv) > 4 else ""
model = PoseModel.load(None)
sp = model.pose_space
cfg = load_config(None) if True else None
clips = [c for c in D.SUITES[suite] if len(sys.argv) < 6 or c.name in sys.argv[5].split(",")]


def wrap(a):
    return np.degrees(np.abs(np.angle(np.exp(1j * a))))


print(
    f"{'clip':<18}{'n':>4}{'top%':>6}{'any':>6}{'tw4':>6}{'trk%':>6}{'lag%':>6}{'smo%':>6}{'trv>90':>7}{'conf':>6}  flips(trk) at pass-frame"
)
tot = {}
for clip in clips:
    mp4 = folder / f"{clip.name}.mp4"
    cache = folder / f"{clip.name}.observations.npz"
    key = json.loads(str(load_npz(cache, "c")["metadata"]))["key"]
    obs = D.load_observations(cache, key)
    truth = load_npz(mp4.with_suffix(".npz"), "t")
    n = len(obs.estimates)
    xt = truth_pose_vectors(truth, sp)[:n]
    pres = np.asarray(truth["presence"], bool)[:n] & np.isfinite(xt[:, 0])
    ht = np.full(n, np.nan)
    ht[pres] = sp.heading(xt[pres])
    # truth travel direction: pelvis_cam velocity on x-z
    pc = np.asarray(truth["pelvis_cam"])[:n]
    v = np.gradient(pc, axis=0)
    trav_t = np.arctan2(v[:, 0], v[:, 2])
    rows = []
    for s in seeds:
        # instrument the tracker: log the causal travel estimate per frame
        trk = T.CondensationTracker(model.dynamics, cfg.tracker, seed=s, space=sp)
        log = {}
        orig = trk._front_back_travel

        def fbt(orig=orig, trk=trk, log=log):
            r = orig()
            log[len(trk._records)] = r
            return r

        trk._front_back_travel = fbt
        tracked = np.zeros(n, bool)
        pose = np.full((n, sp.dim), np.nan)
        for i, (e, si) in enumerate(zip(obs.estimates, obs.silhouettes)):
            st = trk.update(e, si)
            tracked[i] = st.tracked
            if st.tracked:
                pose[i] = st.pose
        smo = np.asarray(trk.smooth())[:n]
        lag = np.asarray(trk.lagged())[:n]
        ok = pres & tracked & np.array([e is not None for e in obs.estimates])
        idx = np.flatnonzero(ok)
        f = lambda x: wrap(sp.heading(x[idx]) - ht[idx]) > 90
        top = np.array([obs.estimates[i].density.means[0] for i in idx])
        allm = [obs.estimates[i].density.means for i in idx]
        topf = wrap(sp.heading(top) - ht[idx]) > 90
        anyright = np.array([np.any(wrap(sp.heading(m) - ht[i]) <= 90) for m, i in zip(allm, idx)])
        allwrong = ~anyright
        tw = np.array(
            [
                np.any(wrap(sp.heading(m) - ht[i]) > 90)
                and np.any(wrap(sp.heading(m) - ht[i]) <= 90)
                for m, i in zip(allm, idx)
            ]
        )
        tr = np.array([log.get(i, (0.0, 0.0)) for i in idx])
        trerr = wrap(tr[:, 0] - trav_t[idx])
        trk_f, lag_f, smo_f = f(pose), f(lag), f(smo)
        noev = tr[:, 1] == 0
        wrong = (trerr > 90) & ~noev
        rows.append(
            (
                len(idx),
                topf.mean(),
                anyright.mean(),
                tw.mean(),
                trk_f.mean(),
                lag_f.mean(),
                smo_f.mean(),
                np.mean((trerr > 90) & (tr[:, 1] > 0)),
                tr[:, 1].mean(),
                np.mean(trk_f & noev),
                np.mean(trk_f & wrong),
                np.mean(trk_f & ~noev & ~wrong),
                np.mean(noev),
            )
        )
        if len(seeds) > 1 and verbose:
            print(
                f"   seed {s}: trk {trk_f.sum()} lag {lag_f.sum()} smo {smo_f.sum()} of {len(idx)}; lag flips at {np.flatnonzero(lag_f).tolist()}; trk at {np.flatnonzero(trk_f).tolist()}"
            )
        if s == seeds[-1]:
            # pass-relative frame of flips
            passi = np.asarray(truth["pass_index"])[:n]
            start = {p: np.flatnonzero(pres & (passi == p))[0] for p in np.unique(passi[pres])}
            at = [f"{passi[i]}:{i - start[passi[i]]}" for i in idx[trk_f]]
            first = " ".join(at[:14])
            if verbose and verbose != "s":
                for k, i in enumerate(idx):
                    m = allm[k]
                    print(
                        f"  f{i:3d} p{passi[i]}:{i - start[passi[i]]:3d} ht {np.degrees(ht[i]):6.0f} modes "
                        + " ".join(f"{wrap(h - ht[i]):4.0f}" for h in sp.heading(m))
                        + f" | trk {wrap(sp.heading(pose[i : i + 1])[0] - ht[i]):4.0f} lag {wrap(sp.heading(lag[i : i + 1])[0] - ht[i]):4.0f} smo {wrap(sp.heading(smo[i : i + 1])[0] - ht[i]):4.0f}"
                        f" | trav {np.degrees(tr[k, 0]):5.0f} c{tr[k, 1]:.2f} smtr {np.degrees(trk._travel_at(i)[0]):5.0f} c{trk._travel_at(i)[1]:.2f} true {np.degrees(trav_t[i]):5.0f} g {trk._records[i].ground[0]:5.2f},{trk._records[i].ground[1]:5.2f} bb {obs.silhouettes[i].bbox if obs.silhouettes[i] is not None else None}"
                    )
    r = np.mean(rows, axis=0)
    print(
        f"{clip.name:<18}{r[0]:4.0f}"
        + "".join(f"{100 * v:6.1f}" for v in r[1:7])
        + f"{100 * r[7]:7.1f}{r[8]:6.2f} | trk flips: no ev {100 * r[9]:4.1f} wrong ev {100 * r[10]:4.1f} right ev {100 * r[11]:4.1f} | frames w/o ev {100 * r[12]:4.1f}  {first}"
    )
    tot.setdefault("n", []).append(r)

R = np.array(tot["n"])
w = R[:, 0] / R[:, 0].sum()
print(
    "overall (frame-weighted): "
    + " ".join(f"{100 * v:.1f}" for v in (w @ R)[1:8])
    + " conf %.2f | trk flips no ev %.1f wrong ev %.1f right ev %.1f | frames w/o ev %.1f"
    % tuple([(w @ R)[8]] + [100 * v for v in (w @ R)[9:13]])
)
