"""`mocapcam eval` (paper Fig. 4 + baselines + §3.1 ablations + calibration) and
`mocapcam eval-track` (paper Fig. 8 analogue on a synth-video clip).

Every method is reduced to per-frame hypotheses (N, K, P) with probabilities (N, K) in the
model's pose space, then scored the same way:
- solutions: % of frames with m = 1, 2, >= 3 modes of probability > 0.1 (probabilistic methods);
- RMS joint-angle error (degrees, wrapped differences) of the top hypothesis and of the best
  of the top 4 (closest to the truth), the mean per-joint geodesic rotation error and the
  mean 3D joint error (mm, camera frame, pelvis-relative) of the same two hypotheses;
- calibration: for every reported mode of probability p (p > 0.1), is it the best of the
  top 4? Reliability in 5 bins and the expected calibration error (ECE).
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .atomic import write_atomically
from .config import Config, replace
from .containers import DensityBatch
from .errors import InputError
from .model import PoseModel
from .refine import FALLBACK_OFF

SPLIT_LABELS = {"test_a": "A", "test_b": "B", "c": "C", "test_d": "D", "test_e": "E"}
#: table names of the model.REGRESSORS entries
REGRESSOR_LABELS = {"refined": "refined", "mixture": "paper mixture"}
#: [refine] settings of issue 10.6 (per-frame accuracy: the point answer below kernel ridge on
#: every set), not the default: on the direction suites the tracker does worse on the modes
#: of this fit, and it costs +0.16 ms per frame (see refine.RefineConfig)
REFINE_PER_FRAME = {"max_basis": 6000, "alpha": 2e-3, "fallback": "auto", "correction": "auto"}
_REFINE_PER_FRAME_TEXT = "max_basis 6000, alpha 2e-3, fallback auto"
PAPER = {"A": (62, 28, 10, 6.14, 4.84), "B": (65, 28, 6, 7.40, 5.37), "C": (72, 23, 5, 6.14, 4.55)}


@dataclass
class Scorer:
    """Scores hypotheses against the truth in one pose space (None: raw-vector RMS)."""

    space: Any

    def angles(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.space.euler(x) if self.space is not None else x

    def feet_apart(self, x: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """Distance (N,) in mm between the two feet (the first foot joint with a mirrored
        twin and its twin) of poses x (N, P); None without such feet. The stride figure:
        its mean over the top answers / over the truth (issue 10.2: a mean of both leg
        orders puts the feet together)."""
        from .tracker import _foot_joints

        feet = _foot_joints(self.space) if self.space is not None else None
        if feet is None:
            return None
        j = self.space.joints_camera(x)
        return np.linalg.norm(j[:, feet[0]] - j[:, feet[1]], axis=1)

    def leg_order_right(
        self, x: NDArray[np.float64], x_true: NDArray[np.float64], apart_mm: float = 100.0
    ) -> dict[str, float]:
        """{"order_top": % of the frames whose true feet are more than apart_mm apart along
        the pelvis's forward axis where the answers x (N, P) put the same foot ahead}
        (refine.leg_offsets; {} without such frames): whether a stride is the right one,
        not just as long (a side view does not tell the leg orders apart)."""
        from .refine import leg_offsets

        t = leg_offsets(self.space, x_true)
        clear = np.abs(t) > apart_mm
        if not clear.any():
            return {}
        same = np.sign(leg_offsets(self.space, x[clear])) == np.sign(t[clear])
        return {"order_top": float(100 * same.mean())}

    def score(
        self,
        H: NDArray[np.float64],
        W: NDArray[np.float64],
        x_true: NDArray[np.float64],
        j_true: NDArray[np.float64] | None,
        probabilistic: bool,
        best_of: int = 4,
    ) -> dict[str, Any]:
        from .pose import geodesic_error_deg, joint_error_mm, rms_angle_error_deg

        N, K, _ = H.shape
        k = min(best_of, K)
        valid = np.isfinite(H[:, :k, 0])  # (N, k)
        e_true = self.angles(x_true)
        err = np.full((N, k), np.inf)
        for i in range(k):
            ok = valid[:, i]
            if ok.any():
                err[ok, i] = (
                    rms_angle_error_deg(self.angles(H[ok, i]), e_true[ok])
                    if self.space is not None
                    else np.sqrt(np.mean((H[ok, i] - x_true[ok]) ** 2, axis=1))
                )
        best = np.argmin(err, axis=1)
        rows = np.arange(N)
        x_top, x_best = H[:, 0], H[rows, best]
        out: dict[str, Any] = {
            "n": int(N),
            "rms_top": float(np.mean(err[:, 0])),
            "rms_best": float(np.mean(err[rows, best])),
        }
        if self.space is not None:
            # The paper's averaging: RMS over frames of each angle, then the mean over angles.
            def per_angle(x: NDArray[np.float64]) -> float:
                d = (self.angles(x) - e_true + 180.0) % 360.0 - 180.0
                return float(np.mean(np.sqrt(np.mean(d * d, axis=0))))

            out["pa_top"] = per_angle(x_top)
            out["pa_best"] = per_angle(x_best)
        if self.space is not None:
            out["geo_top"] = float(np.mean(geodesic_error_deg(self.space, x_top, x_true)))
            out["geo_best"] = float(np.mean(geodesic_error_deg(self.space, x_best, x_true)))
            if j_true is not None:
                out["mm_top"] = float(
                    np.mean(joint_error_mm(self.space.joints_camera(x_top), j_true))
                )
                out["mm_best"] = float(
                    np.mean(joint_error_mm(self.space.joints_camera(x_best), j_true))
                )
            truth = self.feet_apart(x_true)
            if truth is not None and truth.mean() > 0:
                out["stride_top"] = float(self.feet_apart(x_top).mean() / truth.mean())
                out.update(self.leg_order_right(x_top, x_true))
        if probabilistic:
            m = np.sum(W > 0.1, axis=1)
            out["m1"] = float(100 * np.mean(m <= 1))
            out["m2"] = float(100 * np.mean(m == 2))
            out["m3"] = float(100 * np.mean(m >= 3))
            out["gate_picks_best"] = float(100 * np.mean(best == 0))
            out.update(calibration(W[:, :k], best))
        return out


def calibration(
    W: NDArray[np.float64], best: NDArray[np.int64], bins: int = 5, min_p: float = 0.1
) -> dict[str, Any]:
    """Reliability of reported mode probabilities: a mode of probability p should be the best
    of the reported modes about p of the time. Returns ECE and the per-bin table."""
    _, k = W.shape
    p = W.ravel()
    correct = (np.arange(k)[None, :] == best[:, None]).ravel()
    keep = p > min_p
    p, correct = p[keep], correct[keep]
    edges = np.linspace(min_p, 1.0, bins + 1)
    idx = np.clip(np.digitize(p, edges) - 1, 0, bins - 1)
    table, ece = [], 0.0
    for b in range(bins):
        sel = idx == b
        if sel.any():
            conf, acc = float(p[sel].mean()), float(correct[sel].mean())
            ece += sel.mean() * abs(acc - conf)
            table.append(
                {
                    "bin": [float(edges[b]), float(edges[b + 1])],
                    "n": int(sel.sum()),
                    "mean_p": conf,
                    "frac_correct": acc,
                }
            )
    return {"ece": float(ece), "reliability": table}


def _single(x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    return x[:, None, :], np.ones((len(x), 1))


def _top_hyps(batch: DensityBatch, k: int = 4) -> tuple[NDArray, NDArray]:
    """The k most probable modes of each row of a regressor's answer: hypotheses (N, k, P)
    and probabilities (N, k), padded with NaN / 0 when it has fewer modes."""
    w, means = batch.weights, batch.means
    order = np.argsort(-w, axis=1)[:, :k]
    Wk = np.take_along_axis(w, order, axis=1)
    Hk = np.take_along_axis(means, order[:, :, None], axis=1)
    if Hk.shape[1] < k:
        pad = k - Hk.shape[1]
        Hk = np.concatenate([Hk, np.full((len(Hk), pad, Hk.shape[2]), np.nan)], axis=1)
        Wk = np.concatenate([Wk, np.zeros((len(Wk), pad))], axis=1)
    return Hk, Wk


def _answer_hyps(regressor: Any, Z: NDArray[np.float64], k: int = 4) -> tuple[NDArray, NDArray]:
    """_top_hyps of regressor.estimate(Z) with the first hypothesis the regressor's point
    answer where it has one (`estimate_and_point`: the refined model's top mode after its
    fallback toward the regression, issue 10.6), then the density's modes 2..k."""
    both = getattr(regressor, "estimate_and_point", None)
    if both is None:
        return _top_hyps(regressor.estimate(Z), k)
    batch, point = both(Z)
    H, W = _top_hyps(batch, k)
    H[:, 0] = point
    return H, W


def _mixture_hyps(mixture: Any, Phi: NDArray[np.float64], k: int = 4) -> tuple[NDArray, NDArray]:
    """_top_hyps of a MixtureOfRegressors on KPCA features Phi (the ablations)."""
    w, means, var = mixture.predict_arrays(Phi)
    return _top_hyps(DensityBatch(w, means, var, np.ones(len(w))), k)


def dataset_splits(dataset_dir: Path) -> dict[str, str]:
    """{split file stem: table label} of the test sets present in a dataset folder, in
    table order (A, B, C, then D, E... when present)."""
    found = {p.stem for p in Path(dataset_dir).glob("*.npz")}
    known = {s: lab for s, lab in SPLIT_LABELS.items() if s in found}
    extra = sorted(s for s in found if s.startswith("test_") and s not in SPLIT_LABELS)
    return known | {s: s.removeprefix("test_").upper() for s in extra}


def default_dataset(cfg: Config, seed: int, mocap_dir: Path, progress: bool = True) -> Path:
    """The default dataset (same config and seed as the bundled model's training), rendered
    once into .cache/ of the repository (git-ignored)."""
    import hashlib

    from .synth import build_dataset

    key = hashlib.sha1(
        json.dumps(
            {
                "synth": cfg.to_dict()["synth"],
                "seed": seed,
                "mocap": str(Path(mocap_dir).resolve()),
            },
            sort_keys=True,
        ).encode()
    ).hexdigest()[:10]
    out = Path(__file__).resolve().parent.parent / ".cache" / f"dataset-{seed}-{key}"
    if not (out / "train.npz").is_file():
        build_dataset(mocap_dir, out, cfg=cfg.synth, seed=seed, progress=progress)
    return out


def evaluate_model(
    model_path: Path | None,
    dataset_dir: Path | None,
    cfg: Config,
    seed: int = 0,
    mocap_dir: Path | None = None,
    ablations: bool = True,
    progress: bool = True,
    small_sets: bool = True,
) -> dict[str, Any]:
    """The full evaluation report (a JSON-able dict); `format_table` prints it."""
    from .baselines import KernelRidge, NearestNeighbour, RidgeRegressor
    from .kpca import KernelPCA
    from .mixture import MixtureOfRegressors
    from .model import REGRESSORS, make_regressor
    from .synth import load_dataset
    from .train import angle_error_fn, describe_dataset, descriptor_cache

    model = PoseModel.load(model_path)
    if model.descriptor is None or model.pose_space is None:
        raise InputError("mocapcam eval needs a model trained on silhouettes (not --descriptors)")
    if dataset_dir is None:
        if mocap_dir is None:
            raise InputError("give --dataset or --mocap")
        dataset_dir = default_dataset(cfg, seed, Path(mocap_dir), progress)
    dataset_dir = Path(dataset_dir)
    labels = dataset_splits(dataset_dir)
    splits = {s: load_dataset(dataset_dir / f"{s}.npz") for s in ("train", *labels)}
    Z = {
        s: describe_dataset(
            model.descriptor,
            d.masks,
            len(d),
            progress=progress,
            desc=f"eval: descriptors {s}",
            cache=descriptor_cache(model.descriptor, dataset_dir / f"{s}.npz"),
        )
        for s, d in splits.items()
    }
    first = splits[next(iter(labels))]
    t0 = time.perf_counter()  # descriptor speed on 200 silhouettes (the rest may be cached)
    model.descriptor.transform_masks(first.masks(slice(0, min(200, len(first)))))
    t_desc = (time.perf_counter() - t0) / min(200, len(first))
    kpca = KernelPCA(cfg.kpca).fit(Z["train"])
    Phi = {s: kpca.transform(z) for s, z in Z.items()}
    tr = splits["train"]
    Xtr = tr.x.astype(np.float64)
    scorer = Scorer(model.pose_space)
    methods: dict[str, Any] = {}

    def run(name: str, fn, probabilistic: bool) -> None:
        methods[name] = {}
        for s, lab in labels.items():
            d = splits[s]
            t = time.perf_counter()
            H, W = fn(s)
            dt = (time.perf_counter() - t) / max(len(d), 1)
            r = scorer.score(
                H, W, d.x.astype(np.float64), d.joints_cam.astype(np.float64), probabilistic
            )
            r["ms_per_frame"] = 1000 * dt
            methods[name][lab] = r

    name = model.regressor.name
    label = REGRESSOR_LABELS.get(name, name)
    run(
        f"{label} (model)",
        lambda s: _answer_hyps(model.regressor, model.check_descriptors(Z[s])),
        True,
    )
    fallback = _fallback_name(getattr(model.regressor, "fallback_", FALLBACK_OFF))
    if fallback != NO_FALLBACK or getattr(model.regressor, "has_leg_orders", False):
        # the density as the tracker gets it: top = its most probable mode (the point
        # answer differs: its fallback, or its step toward both leg orders' median)
        run(f"{label} (model), modes", lambda s: _top_hyps(model.estimate_batch(Z[s])), True)
    # The other regressors, fitted here on the same training descriptors, so that the
    # paper's model and the new default always stand in one table.
    for other in REGRESSORS:
        if other != name:
            reg = make_regressor(other, cfg).fit(
                Z["train"], Xtr, groups=tr.clip, error_fn=angle_error_fn(model.pose_space)
            )
            run(
                f"{REGRESSOR_LABELS.get(other, other)} (fitted)",
                lambda s, reg=reg: _answer_hyps(reg, Z[s]),
                True,
            )
    nn = NearestNeighbour(n_neighbors=4).fit(Z["train"], Xtr)
    run("nearest neighbour", lambda s: _single(nn.predict(Z[s])), False)

    def nn4(s):
        poses = nn.kneighbors(Z[s], 4)[0]
        return poses, np.full(poses.shape[:2], 0.25)

    run("4 nearest neighbours", nn4, False)
    ridge = RidgeRegressor(alpha=1.0).fit(Phi["train"], Xtr)
    run("ridge on phi(z)", lambda s: _single(ridge.predict(Phi[s])), False)
    kr = KernelRidge().fit(Z["train"], Xtr)
    run("kernel ridge", lambda s: _single(kr.predict(Z[s])), False)
    if ablations:
        for init in ("kmeans_x", "kmeans_joint", "kmeans_phi"):
            abl = MixtureOfRegressors(replace(cfg.mixture, "mixture", init=init)).fit(
                Phi["train"], Xtr
            )
            run(f"paper mixture, init {init}", lambda s, abl=abl: _mixture_hyps(abl, Phi[s]), True)
    first_test = next(s for s in labels if s != "c")
    presence = presence_roc(model, splits[first_test].masks(slice(0, 400)), seed)
    small = evaluate_small_sets(splits, Z, labels, cfg, seed=seed) if small_sets else None
    return {
        "presence": presence,
        "presence_masks": f"rendered masks of set {labels[first_test]}",
        "small_sets": small,
        "dataset": str(dataset_dir),
        "model": str(model_path or "bundled"),
        "sizes": {labels.get(s, s): len(d) for s, d in splits.items()},
        "kpca_dims": int(kpca.n_components_),
        "regressor": name,
        "modes": int(model.regressor.n_modes),
        "descriptor_ms": 1000 * t_desc,
        "methods": methods,
    }


def evaluate_small_sets(
    splits: dict[str, Any],
    Z: dict[str, NDArray[np.float64]],
    labels: dict[str, str],
    cfg: Config,
    n_train: int = 2000,
    n_test: int = 418,
    seed: int = 0,
) -> dict[str, Any]:
    """Trained from descriptors alone on a small set, as on the authors' data (`train
    --descriptors`: ~2,000 rows of 100-D histograms, 3D joint positions as targets): rows
    drawn from the training split, targets the pelvis-relative camera-frame joints (J*3,
    mm); tested on n_test rows of each test split. Mean 3D joint error (mm) of the top (point) and
    best-of-4 answers for the refined model (cross-validated correction, the old fixed 0.7,
    and REFINE_PER_FRAME: the point answer's fallback toward the regression), the paper's
    mixture, nearest neighbours and kernel ridge."""
    from .baselines import KernelRidge, NearestNeighbour
    from .model import make_regressor

    rng = np.random.default_rng(seed)
    tr = splits["train"]
    rows = np.sort(rng.choice(len(tr), size=min(n_train, len(tr)), replace=False))
    J = tr.joints_cam.shape[1]
    Xs = tr.joints_cam[rows].reshape(len(rows), -1).astype(np.float64)
    Zs = Z["train"][rows]
    fitted = {
        "refined, correction auto": make_regressor(
            "refined", cfg.with_section("refine", correction="auto")
        ),
        "refined, correction 0.7": make_regressor(
            "refined", cfg.with_section("refine", correction=0.7)
        ),
        "refined, 10.6 config": make_regressor(
            "refined", cfg.with_section("refine", **REFINE_PER_FRAME)
        ),
        "paper mixture": make_regressor("mixture", cfg),
    }
    fitted = {k: r.fit(Zs, Xs) for k, r in fitted.items()}
    nn = NearestNeighbour(n_neighbors=4).fit(Zs, Xs)
    kr = KernelRidge().fit(Zs, Xs)

    def err(H: NDArray[np.float64], X: NDArray[np.float64]) -> NDArray[np.float64]:
        d = (H.reshape(len(H), -1, J, 3) - X.reshape(len(X), 1, J, 3)) ** 2
        return np.sqrt(d.sum(axis=3)).mean(axis=2)  # (N, k) mean joint error per hypothesis

    out: dict[str, Any] = {"n_train": len(rows), "n_test": n_test, "sets": {}}
    for s, lab in labels.items():
        d = splits[s]
        t = np.sort(rng.choice(len(d), size=min(n_test, len(d)), replace=False))
        Xt = d.joints_cam[t].reshape(len(t), -1).astype(np.float64)
        res = {}
        for name, reg in fitted.items():
            H, _ = _answer_hyps(reg, Z[s][t])
            e = err(np.nan_to_num(H, nan=1e9), Xt)
            res[name] = (float(e[:, 0].mean()), float(e.min(axis=1).mean()))
        e = err(nn.kneighbors(Z[s][t], 4)[0], Xt)
        res["nearest neighbour"] = (float(e[:, 0].mean()), float(e[:, 0].mean()))
        res["4 nearest neighbours"] = (float(e[:, 0].mean()), float(e.min(axis=1).mean()))
        e = err(kr.predict(Z[s][t])[:, None], Xt)[:, 0]
        res["kernel ridge"] = (float(e.mean()), float(e.mean()))
        out["sets"][lab] = res
    auto = fitted["refined, correction auto"]
    out["correction_chosen"] = float(auto.correction_)
    out["fallback_chosen"] = _fallback_name(fitted["refined, 10.6 config"].fallback_)
    return out


#: _fallback_name of a point answer that is the top mode itself
NO_FALLBACK = "none (the mode)"


def _fallback_name(coef: NDArray[np.float64]) -> str:
    """The refined model's fitted point-answer fallback in words."""
    from .refine import FALLBACK_REGRESSION

    if tuple(coef) == FALLBACK_OFF:
        return NO_FALLBACK
    if tuple(coef) == FALLBACK_REGRESSION:
        return "the regression"
    return f"beta = sigmoid({coef[0]:.2f} + {coef[1]:.2f} log(d1 / d_ref))"


def presence_roc(model: PoseModel, masks: NDArray[np.uint8], seed: int = 0) -> dict[str, Any]:
    """ROC of p(human) on masks of whole people (as rendered, and cut by an image border)
    against fragments of them (head and arms, torso piece, legs, side, head) and non-human
    blobs: AUC, TPR at FPR 5 %, mean p(human) per kind."""
    from .train import border_cut_masks, fragment_masks, negative_masks

    rng = np.random.default_rng(seed)
    whole = list(masks)
    groups: dict[str, list[NDArray[np.uint8]]] = {
        "whole": whole,
        "cut by a border": border_cut_masks(whole, rng),
    }
    frags, kinds = fragment_masks(whole, rng)
    for f, k in zip(frags, kinds):
        groups.setdefault(f"fragment: {k}", []).append(f)
    groups["non-human blobs"] = negative_masks(rng, len(whole) // 2, whole[0].shape)
    p = {
        k: model.estimate_batch(model.descriptor.transform_masks(v)).presence
        for k, v in groups.items()
    }
    pos = np.concatenate([p["whole"], p["cut by a border"]])
    neg = np.concatenate([v for k, v in p.items() if k not in ("whole", "cut by a border")])
    auc = float(np.mean(pos[:, None] > neg[None, :]) + 0.5 * np.mean(pos[:, None] == neg[None, :]))
    thr = float(np.quantile(neg, 0.95))
    return {
        "auc": auc,
        "tpr_at_fpr5": float(np.mean(pos > thr)),
        "threshold_at_fpr5": thr,
        "mean_presence": {k: float(v.mean()) for k, v in p.items()},
        "counts": {k: len(v) for k, v in p.items()},
    }


def format_table(report: dict[str, Any]) -> str:
    lines = [
        (
            f"mocapcam eval — dataset {report['dataset']} (sizes {report['sizes']}), "
            f"model {report['model']}"
        ),
        (
            f"regressor {report['regressor']}, KPCA dims {report['kpca_dims']}, classes/modes "
            f"{report['modes']}, "
            f"descriptor {report['descriptor_ms']:.2f} ms/silhouette"
        ),
        "",
        (
            "RMS = per-frame RMS joint-angle error (deg), averaged over frames; pa = the paper's "
            "averaging "
            "(per-angle RMS over frames, averaged over angles); geo = mean per-joint geodesic "
            "error (deg); "
            "mm = mean 3D joint error; top = the point answer (refined: its top mode's fallback "
            "toward the regression and, with leg orders, its step toward both orders' median; "
            "`, modes`: the density's most probable mode, what the "
            "tracker weighs) / most probable / first answer, b4 = best of the top 4; "
            "stride = mean distance between the feet of top / the truth's; order = % of the "
            "frames with the true feet > 100 mm apart along the walk where top has the same "
            "foot ahead; "
            "ECE = expected calibration error of the mode probabilities; ms = inference per "
            "silhouette."
        ),
        "",
    ]
    hdr = (
        f"{'method':<32}{'set':>4}{'m=1':>6}{'m=2':>6}{'m>=3':>6}{'RMS top':>9}{'RMS best4':>10}"
        f"{'pa top':>8}{'pa b4':>8}"
        f"{'geo top':>8}{'geo b4':>8}{'mm top':>8}{'mm b4':>8}{'stride':>7}{'order':>6}"
        f"{'ECE':>6}{'ms':>7}"
    )
    lines += [hdr, "-" * len(hdr)]
    for lab, row in PAPER.items():
        lines.append(
            f"{'paper (its own data)':<32}{lab:>4}{row[0]:>6}{row[1]:>6}{row[2]:>6}"
            f"{row[3]:>9.2f}{row[4]:>10.2f}"
        )
    for name, per in report["methods"].items():
        for lab, r in per.items():

            def f(key, fmt="{:.1f}", w=8, r=r):
                return (fmt.format(r[key]) if key in r else "-").rjust(w)

            lines.append(
                f"{name:<32}{lab:>4}"
                f"{f('m1', '{:.0f}', 6)}{f('m2', '{:.0f}', 6)}{f('m3', '{:.0f}', 6)}"
                f"{f('rms_top', '{:.2f}', 9)}{f('rms_best', '{:.2f}', 10)}"
                f"{f('pa_top')}{f('pa_best')}"
                f"{f('geo_top')}{f('geo_best')}"
                f"{f('mm_top', '{:.0f}')}{f('mm_best', '{:.0f}')}"
                f"{f('stride_top', '{:.2f}', 7)}{f('order_top', '{:.0f}', 6)}"
                f"{f('ece', '{:.2f}', 6)}"
                f"{f('ms_per_frame', '{:.3f}', 7)}"
            )
    lines += _format_presence(report.get("presence"), report.get("presence_masks", ""))
    lines += _format_small(report.get("small_sets"))
    return "\n".join(lines)


def _format_presence(pr: dict[str, Any] | None, what: str) -> list[str]:
    if not pr:
        return []
    out = [
        "",
        (
            f"presence p(human) on {what}: ROC AUC {pr['auc']:.3f}, TPR {pr['tpr_at_fpr5']:.3f} at "
            f"FPR 5% (threshold {pr['threshold_at_fpr5']:.2f}); mean p(human) per kind:"
        ),
    ]
    for k, v in pr["mean_presence"].items():
        out.append(f"  {k:<24}{pr['counts'][k]:>6}{v:>8.3f}")
    return out


def _format_small(sm: dict[str, Any] | None) -> list[str]:
    if not sm:
        return []
    out = [
        "",
        (
            f"small sets, trained from descriptors alone ({sm['n_train']} training rows, 3D joint "
            f"targets; {sm['n_test']} test rows per set): mean 3D joint error (mm) top / best of "
            "4; "
            f"cross-validated correction chosen: {sm['correction_chosen']:.2f}; 10.6 config "
            f"(refine {_REFINE_PER_FRAME_TEXT}) point answer's fallback: "
            f"{sm.get('fallback_chosen', '-')}"
        ),
    ]
    sets = list(sm["sets"])
    out.append(f"{'method':<28}" + "".join(f"{s:>14}" for s in sets))
    for m in next(iter(sm["sets"].values())):
        cells = "".join(f"{sm['sets'][s][m][0]:>7.0f}{sm['sets'][s][m][1]:>7.0f}" for s in sets)
        out.append(f"{m:<28}{cells}")
    return out


# ------------------------------------------------------------------------------ eval-track
def evaluate_tracking(
    video: Path,
    truth_path: Path,
    model_path: Path | None,
    cfg: Config,
    seed: int | None = None,
    out_prefix: Path = Path("recordings/eval-track"),
    threshold_deg: float = 15.0,
) -> dict[str, Any]:
    """Run the pipeline on a synth-video clip; per-frame errors of the tracker (-1 when off),
    the per-frame top mode and the smoothed trajectory; CSV + PNG; summary figures."""
    from .pipeline import Pipeline
    from .sources import open_source
    from .tracker import count_mode_flips
    from .truth import GroundTruth

    model = PoseModel.load(model_path)
    sp = model.pose_space
    if sp is None or model.dynamics is None:
        raise InputError("eval-track needs a model with a skeleton and tracker dynamics")
    gt = GroundTruth.load(truth_path, sp)
    present = gt.presence
    pipe = Pipeline(model, cfg, seed=seed, joints=False)
    F = len(present)
    track = np.full((F, sp.dim), np.nan)
    top = np.full((F, sp.dim), np.nan)
    tracked = np.zeros(F, bool)
    reinit = np.zeros(F, bool)
    t0 = time.perf_counter()
    n = 0
    for r in pipe.process(open_source("video", str(video))):
        i = r.frame.index
        if i >= F:
            break
        n += 1
        if r.estimate is not None:
            top[i] = r.estimate.density.means[0]
        if r.track is not None and r.track.tracked:
            tracked[i] = True
            track[i] = r.track.pose
        reinit[i] = bool(r.track is not None and r.track.reinitialised)
    fps = n / (time.perf_counter() - t0)
    smooth = np.asarray(pipe.tracker.smooth(), dtype=np.float64)[:F]
    if len(smooth) < F:
        smooth = np.concatenate([smooth, np.full((F - len(smooth), sp.dim), np.nan)])

    def errors(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return gt.errors_deg(x, np.arange(F))  # -1 where unknown (truth.py, shared with run)

    e_track, e_top, e_smooth = errors(track), errors(top), errors(smooth)
    # Recovery: frames from each re-appearance until the tracker's error is below threshold.
    onsets = np.flatnonzero(present & ~np.r_[False, present[:-1]])
    recover: list[int | None] = []
    switch_on: list[int | None] = []
    for o in onsets:
        seg_end = o
        while seg_end < F and present[seg_end]:
            seg_end += 1
        good = np.flatnonzero((e_track[o:seg_end] >= 0) & (e_track[o:seg_end] < threshold_deg))
        recover.append(int(good[0]) if len(good) else None)
        on = np.flatnonzero(tracked[o:seg_end])
        switch_on.append(int(on[0]) if len(on) else None)

    def flips(x: NDArray[np.float64]) -> int:
        total = 0
        for seg in np.split(
            np.arange(F), np.flatnonzero(np.diff(np.all(np.isfinite(x), axis=1) & present)) + 1
        ):
            if len(seg) > 1 and np.all(np.isfinite(x[seg])) and present[seg].all():
                total += count_mode_flips(x[seg], threshold=flip_threshold(sp))
        return total

    def summary(e: NDArray[np.float64], x: NDArray[np.float64]) -> dict[str, Any]:
        on = e >= 0
        return {
            "frames_with_estimate_while_present": int(np.sum(on)),
            "mean_error_deg": float(e[on].mean()) if on.any() else None,
            "median_error_deg": float(np.median(e[on])) if on.any() else None,
            "mode_flips": flips(x),
        }

    out_prefix = Path(out_prefix)
    # CSV and PNG: written under a partial name and renamed (mocapcam.atomic)
    write_atomically(
        out_prefix.with_suffix(".csv"),
        lambda p: _write_track_csv(p, present, tracked, reinit, e_track, e_top, e_smooth),
        "--out",
    )
    if _can_plot(out_prefix.with_suffix(".png")):
        write_atomically(
            out_prefix.with_suffix(".png"),
            lambda p: _plot(p, present, e_track, e_top, e_smooth, reinit),
            "--out",
        )
    return {
        "video": str(video),
        "frames": F,
        "present": int(present.sum()),
        "pipeline_fps": fps,
        "tracked_while_present": int(np.sum(tracked & present)),
        "false_detections_while_absent": int(np.sum(tracked & ~present)),
        "reinitialisations": int(reinit.sum()),
        "recovery_frames": recover,
        "recovery_threshold_deg": threshold_deg,
        "switch_on_frames": switch_on,
        "tracker": summary(e_track, track),
        "top_mode": summary(e_top, top),
        "top_mode_on_tracked_frames": summary(
            np.where(e_track >= 0, e_top, -1.0), np.where(tracked[:, None], top, np.nan)
        ),
        "smoothed": summary(e_smooth, smooth),
        "csv": str(out_prefix.with_suffix(".csv")),
        "png": str(out_prefix.with_suffix(".png")),
    }


def _write_track_csv(path: Path, present, tracked, reinit, e_track, e_top, e_smooth) -> None:
    """eval-track's per-frame CSV."""
    F = len(present)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "frame",
                "present",
                "tracked",
                "reinitialised",
                "tracker_err_deg",
                "top_mode_err_deg",
                "smoothed_err_deg",
            ]
        )
        for i in range(F):
            w.writerow(
                [
                    i,
                    int(present[i]),
                    int(tracked[i]),
                    int(reinit[i]),
                    f"{e_track[i]:.3f}",
                    f"{e_top[i]:.3f}",
                    f"{e_smooth[i]:.3f}",
                ]
            )


def flip_threshold(space: Any) -> float:
    """A pose-vector jump between consecutive frames this large (Euclidean, 6-D rotation
    units) is a mode flip: about a 60-degree change of the pelvis or of two limbs."""
    return 1.2


def _can_plot(path: Path) -> bool:
    """matplotlib is there (an optional extra: without it the CSV is written, the picture
    is not, and a warning says so)."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is not None:
        return True
    import logging

    logging.getLogger("mocapcam").warning(
        "mocapcam: %s not drawn: the plot needs matplotlib (pip install 'mocapcam[plots]')",
        path,
    )
    return False


def _plot(path: Path, present, e_track, e_top, e_smooth, reinit) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(len(present))
    fig, ax = plt.subplots(figsize=(11, 4), dpi=100)
    ax.plot(t, e_top, ".", ms=2, color="0.6", label="per-frame top mode")
    ax.plot(t, e_track, "-", lw=1.2, color="tab:blue", label="tracker (-1 = off)")
    ax.plot(t, e_smooth, "-", lw=1.0, color="tab:green", alpha=0.8, label="smoothed")
    for i in np.flatnonzero(reinit):
        ax.axvline(i, color="tab:red", lw=0.6, alpha=0.6)
    ax.fill_between(t, -1, 0, where=~present, color="0.9", step="mid", label="person absent")
    ax.set_xlabel("frame")
    ax.set_ylabel("RMS joint-angle error (deg)")
    ax.set_title("mocapcam eval-track (red lines: re-initialisations)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def format_tracking(r: dict[str, Any]) -> str:
    rows = [
        (
            f"mocapcam eval-track — {r['video']}: {r['frames']} frames, person present in "
            f"{r['present']}, "
            f"pipeline {r['pipeline_fps']:.0f} frames/s"
        ),
        (
            f"tracked while present: {r['tracked_while_present']}/{r['present']}; false "
            "detections while "
            f"absent: {r['false_detections_while_absent']}; re-initialisations: "
            f"{r['reinitialisations']}"
        ),
        (
            f"frames from each re-appearance to tracker on: {r['switch_on_frames']}; "
            f"to error < {r['recovery_threshold_deg']:.0f} deg: {r['recovery_frames']}"
        ),
        "",
        f"{'estimate':<28}{'frames':>8}{'mean err':>10}{'median':>8}{'flips':>7}",
    ]
    for k in ("tracker", "top_mode", "top_mode_on_tracked_frames", "smoothed"):
        s = r[k]
        me = f"{s['mean_error_deg']:.2f}" if s["mean_error_deg"] is not None else "-"
        md = f"{s['median_error_deg']:.2f}" if s["median_error_deg"] is not None else "-"
        rows.append(
            f"{k:<28}{s['frames_with_estimate_while_present']:>8}{me:>10}{md:>8}{s['mode_flips']:>7}"
        )
    rows.append(f"\nper-frame CSV {r['csv']}, plot {r['png']}")
    return "\n".join(rows)
