"""Analysis by synthesis (issue 10.4): check the model's pose hypotheses against the image.

Each of the top-k modes of the per-frame estimate (`PoseEstimate.density`) is rendered with
a neutral body (the mean of the training characters, `neutral_body`) by the silhouette
renderer, placed on the observed silhouette's bounding box (uniform scale + translation:
the pose is camera-relative, the model gives no position) in a small canvas
(`canvas_height` px tall, 4:3), and compared with the observed silhouette (its outer
contour filled into the same canvas) by the intersection over union. The overlaps become a
likelihood that reweights the modes:

    w'_k  proportional to  w_k ** prior_power * exp(iou_gain * IoU_k)

with `prior_power` and `iou_gain` (1 / temperature) fitted by maximum likelihood on
training-like rendered data (`fit_gains`: training characters with their jitter, training
clips, the training cameras and the training silhouette degradation; random frames, new
views and body variants, another seed than the dataset's): the likelihood that the
reweighted probabilities give to the mode closest to the truth. Modes beyond the top-k keep
their share (scaled by the smallest likelihood of the rendered ones).

What it buys (measured, bundled model, 2026-12-18): nothing in top-1 error. The fit raises
the mean log-probability of the closest mode (-1.331 -> -1.288) and the mode it puts on top
overlaps the silhouette better (IoU 0.59 -> 0.65 on set A), but its 3D joint error is
higher (A 129.8 -> 133.3 mm, B 129.2 -> 131.9, D 239.8 -> 243.3, E 130.1 -> 135.0): the
overlap prefers crisp, striding modes (one leg forward) to the model's top mode, an average
of the ambiguous cases (legs together) that is closer in 3D when the silhouette cannot say
which leg is in front. Refining the top mode by local search on the overlap raises the IoU
(0.59 -> 0.77) and the error (119 -> 133 mm). The true pose overlaps its silhouette better
than its depth-mirror twin does in 91% of rows, but the model's top mode only in 55%: the
modes are not precise enough for the overlap to tell front from back. Cost: ~2.7 ms/frame
(CPU, one core, top-4 at 64x48), against a model-stage budget of 0.3. Hence off by default.
With the hook on, `mocapcam eval-directions` (tracker seeds 0-3, overall 3D joint error):
main suite tracker 137.5 -> 135.0 mm, fixed-lag 140.3 -> 137.0, but the held-out suite
tracker 135.8 -> 140.0, fixed-lag 135.3 -> 140.5; the per-frame top mode 153 -> 156 and
156 -> 160 mm in both.

`python -m mocapcam.synthesis` fits the gains and prints the figures: top-1 and best-of-k
3D joint error (mm) before / after on the test splits of a `mocapcam synth` dataset, and
the cost in ms per frame (CPU, one core). `Pipeline.step` calls `Synthesis.reweight`
between the model and the tracker when `[synthesis] enabled`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np
from numpy.typing import NDArray

from .bodies import BUILD_SCALE, BodyModel, load_bodies, select_bodies
from .camera import Camera
from .config import Interval, Rule, validate
from .containers import PoseDensity, PoseEstimate, Silhouette
from .errors import InputError
from .pose import PoseSpace
from .render import RenderConfig, as_layout, contour_canvas, render_silhouettes_canvas

#: Share of the canvas the silhouette's bounding box fills in its limiting dimension (as
#: the training canvases: `render.render_silhouettes_canvas`'s default).
FILL = 0.94


@dataclass(frozen=True)
class SynthesisConfig:
    """[synthesis]: analysis by synthesis (issue 10.4), modes reweighted by silhouette overlap.

    The top-k modes are rendered and compared with the silhouette (mocapcam/synthesis.py).
    Off by default: it did not pay (top-1 joint error +2.7 to +4.9 mm on sets A, B, D, E)
    and costs ~2.7 ms/frame against a model budget of 0.3 (figures in the module docstring).

    enabled: reweight the modes in `mocapcam run` (Pipeline.step, between the model and
    the tracker). top_k: modes rendered per frame. canvas_height: px of the comparison
    canvas (width 3/4 of it). distance: mm from the camera the pose is rendered at (its
    perspective; the placement on the bounding box removes the scale). prior_power,
    iou_gain: w' ~ w ** prior_power * exp(iou_gain * IoU), fitted by `python -m
    mocapcam.synthesis --fit` (maximum likelihood of the mode closest to the truth on
    training-like rendered data; the defaults are its output).
    """

    enabled: bool = False
    top_k: int = 4
    canvas_height: int = 64
    distance: float = 4000.0
    prior_power: float = 0.848
    iou_gain: float = 3.46

    constraints: ClassVar[dict[str, Rule]] = {
        "top_k": Interval(1, 32),
        "canvas_height": Interval(16, 512),
        "distance": Interval(500.0, 100_000.0),
        "prior_power": Interval(0.0, 10.0),
        "iou_gain": Interval(0.0, 1000.0),
    }

    def __post_init__(self) -> None:
        validate(self)


def neutral_body(bodies: Sequence[BodyModel] | None = None) -> BodyModel:
    """The mean of the training characters: every radius times its character's build factor
    averaged (build "average"), height, trousers and hair averaged; no skirt or coat (a
    garment is worn or not: its mean would be half a skirt on everybody)."""
    pool = select_bodies(load_bodies() if bodies is None else bodies, "train")
    if not pool:
        raise InputError('synthesis: no training characters (split = "train") to average')
    mean: dict[str, Any] = {}
    for k in BodyModel._RADII:
        if k == "head_radius":  # the build does not scale the head
            mean[k] = float(np.mean([getattr(b, k) for b in pool]))
        else:
            mean[k] = float(np.mean([getattr(b, k) * BUILD_SCALE[b.build] for b in pool]))
    for k in ("height_scale", "trousers_loose", "hair_length", "hair_volume"):
        mean[k] = float(np.mean([getattr(b, k) for b in pool]))
    return dataclasses.replace(
        BodyModel(name="neutral"), build="average", skirt_length=0.0, coat_length=0.0, **mean
    )


def iou(rendered: NDArray[np.uint8], observed: NDArray[np.uint8]) -> NDArray[np.float64]:
    """Intersection over union of masks (..., h, w) with observed (h, w) or (..., h, w)."""
    a, b = rendered > 0, observed > 0
    inter = np.count_nonzero(a & b, axis=(-2, -1))
    union = np.count_nonzero(a | b, axis=(-2, -1))
    return inter / np.maximum(union, 1)


def mask_outline_canvas(mask: NDArray[np.uint8], canvas: tuple[int, int]) -> NDArray[np.uint8]:
    """A mask's largest outer contour, filled and placed in `canvas` like the pipeline's
    silhouettes (`render.contour_canvas`)."""
    cont, _ = cv2.findContours(
        (np.asarray(mask) > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    if not cont:
        return np.zeros(canvas, np.uint8)
    c = max(cont, key=cv2.contourArea)[:, 0, :].astype(np.float32)
    # pixel centres -> pixel areas: the contour runs through the outer pixels' centres
    return contour_canvas(c, canvas, FILL, pad=0.5)


class Synthesis:
    """Renders pose hypotheses of one pose space and scores them against silhouettes."""

    def __init__(
        self,
        space: PoseSpace,
        cfg: SynthesisConfig = SynthesisConfig(),
        body: BodyModel | None = None,
        render_cfg: RenderConfig | None = None,
    ) -> None:
        self.space = space
        self.cfg = cfg
        self.body = body if body is not None else neutral_body()
        names, parents = space.joint_names, space.parents
        self.layout = as_layout(type("Joints", (), {"names": names, "parents": parents})())
        self.canvas = (cfg.canvas_height, max(1, round(0.75 * cfg.canvas_height)))
        # a reference camera on the optical axis (the principal point is irrelevant: each
        # render is placed on the canvas by its own bounding box)
        self.camera = Camera(1000.0, 1000.0, 0.0, 0.0, 640, 480, np.eye(3), np.zeros(3))
        self.render_cfg = render_cfg or RenderConfig()

    def render(self, x: NDArray[np.float64]) -> NDArray[np.uint8]:
        """Pose vectors (N, P) -> canvases (N, h, w) uint8 person = 255."""
        x = np.atleast_2d(np.asarray(x, np.float64))
        j = self.space.joints_camera(x)
        j[..., 2] += self.cfg.distance
        masks, _ = render_silhouettes_canvas(
            j,
            self.layout,
            self.body,
            self.camera,
            self.canvas,
            world=False,
            fill=FILL,
            cfg=self.render_cfg,
        )
        return masks

    def observed(self, sil: Silhouette) -> NDArray[np.uint8]:
        """The silhouette's outer contour filled into the comparison canvas."""
        return contour_canvas(sil.contour, self.canvas, FILL, pad=0.5 / max(sil.scale, 1e-6))

    def scores(self, x: NDArray[np.float64], observed: NDArray[np.uint8]) -> NDArray[np.float64]:
        """IoU (N,) of each pose (N, P) rendered against one observed canvas (h, w)."""
        return iou(self.render(x), observed)

    def reweight(self, estimate: PoseEstimate, sil: Silhouette) -> PoseEstimate:
        """The estimate with its mode weights multiplied by the silhouette likelihood of
        the top-k modes (re-sorted; means and variances unchanged)."""
        if sil.contour.shape[0] < 3:
            return estimate
        d = estimate.density
        k = min(self.cfg.top_k, len(d.weights))
        s = self.scores(d.means[:k], self.observed(sil))
        w = reweight_weights(d.weights[None], s[None], self.cfg.prior_power, self.cfg.iou_gain)[0]
        order = np.argsort(-w, kind="stable")
        return dataclasses.replace(
            estimate,
            density=PoseDensity(w[order], d.means[order], d.variances[order]),
        )


def reweight_weights(
    W: NDArray[np.float64], S: NDArray[np.float64], prior_power: float, iou_gain: float
) -> NDArray[np.float64]:
    """Mode weights (M, K) and overlaps (M, k <= K) of the first k modes -> reweighted
    (M, K) rows summing to 1. Modes beyond k get the smallest likelihood of the first k."""
    W = np.asarray(W, np.float64)
    k = S.shape[1]
    logw = prior_power * np.log(np.maximum(W, 1e-300))
    ll = iou_gain * S
    ll = ll - ll.max(axis=1, keepdims=True)
    rest = np.broadcast_to(ll.min(axis=1, keepdims=True), (len(W), W.shape[1] - k))
    logit = logw + np.concatenate([ll, rest], axis=1)
    logit -= logit.max(axis=1, keepdims=True)
    p = np.exp(logit) * (W > 0)
    return p / p.sum(axis=1, keepdims=True)


def fit_gains(
    W: NDArray[np.float64], S: NDArray[np.float64], best: NDArray[np.int64]
) -> tuple[float, float, float, float]:
    """Maximum-likelihood (prior_power, iou_gain): the reweighted probability of the mode
    closest to the truth (`best`, (M,) index into the first k), on rows W (M, K), S (M, k).
    Returns (prior_power, iou_gain, mean log-likelihood before, after)."""
    from scipy.optimize import minimize

    rows = np.arange(len(W))

    def nll(theta: NDArray[np.float64]) -> float:
        p = reweight_weights(W, S, float(np.exp(theta[0])), float(np.exp(theta[1])))
        return -float(np.mean(np.log(np.maximum(p[rows, best], 1e-12))))

    res = minimize(nll, np.log([1.0, 5.0]), method="Nelder-Mead", options={"xatol": 1e-3})
    a, g = (float(v) for v in np.exp(res.x))
    before = float(np.mean(np.log(np.maximum(W[rows, best], 1e-12))))
    return a, g, before, -float(res.fun)


# ------------------------------------------------------------------------------ evaluation
def _top_modes(model: Any, Z: NDArray[np.float64], k: int) -> tuple[NDArray, NDArray]:
    """Modes (M, K, P) sorted by weight and their weights (M, K), as the pipeline sees them."""
    batch = model.estimate_batch(Z)
    order = np.argsort(-batch.weights, axis=1, kind="stable")
    W = np.take_along_axis(batch.weights, order, axis=1)
    H = np.take_along_axis(batch.means, order[:, :, None], axis=1)
    return H, W


def _observed_canvases(masks: NDArray[np.uint8], canvas: tuple[int, int]) -> NDArray[np.uint8]:
    return np.stack([mask_outline_canvas(m, canvas) for m in masks])


def _overlaps(syn: Synthesis, H: NDArray, obs: NDArray, k: int) -> NDArray[np.float64]:
    """IoU (M, k) of the first k modes of each row, rendered in blocks."""
    M = len(H)
    S = np.empty((M, k))
    for lo in range(0, M, 256):
        h = H[lo : lo + 256, :k]
        r = syn.render(h.reshape(-1, h.shape[-1])).reshape(len(h), k, *syn.canvas)
        S[lo : lo + 256] = iou(r, obs[lo : lo + 256, None])
    return S


def _joint_errors(space: PoseSpace, H: NDArray, J: NDArray) -> NDArray[np.float64]:
    """Mean 3D joint error (M, K) of each mode against the true joints (M, J, 3)."""
    from .pose import joint_error_mm

    M, K, P = H.shape
    j = space.joints_camera(H.reshape(-1, P)).reshape(M, K, *J.shape[1:])
    return np.stack([joint_error_mm(j[:, i], J) for i in range(K)], axis=1)


def training_like_rows(
    space: PoseSpace, mocap_dir: Path, n_clips: int, frames_per_clip: int, seed: int
) -> dict[str, NDArray]:
    """Rendered rows like the training split (`synth._render_clip` with training=True:
    the training characters jittered, the training cameras, degraded silhouettes) on random
    frames of `n_clips` training clips; a seed the dataset never used."""
    from .motion import list_motion_files
    from .synth import SynthConfig, _load_common, _render_clip, _SplitJob, is_held_out

    cfg = SynthConfig()
    files = [f for f in list_motion_files(mocap_dir) if not is_held_out(f.stem, cfg.held_out_clips)]
    if not files:
        raise InputError(f"{mocap_dir}: no training clips")
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(files), size=min(n_clips, len(files)), replace=False)
    bodies = select_bodies(load_bodies(), "train")
    job = _SplitJob("fit", [], bodies, 0, seed, training=True)
    parts = []
    for i in sorted(pick):
        m = _load_common(files[i], cfg.fps)
        fr = np.sort(rng.choice(m.n_frames, size=min(frames_per_clip, m.n_frames), replace=False))
        parts.append(_render_clip(job, m, fr, space, cfg, rng))
    return {k: np.concatenate([p[k] for p in parts]) for k in ("masks", "x", "joints_cam")}


def _score_rows(
    syn: Synthesis, model: Any, masks: NDArray, joints: NDArray, k: int
) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """(W (M, K), S (M, k), E (M, K) joint errors, H) of rows of canvas masks."""
    Z = model.descriptor.transform_masks(list(masks))
    H, W = _top_modes(model, np.asarray(Z, np.float64), k)
    obs = _observed_canvases(masks, syn.canvas)
    S = _overlaps(syn, H, obs, min(k, H.shape[1]))
    E = _joint_errors(syn.space, H, np.asarray(joints, np.float64))
    return W, S, E, H


def _summary(W: NDArray, E: NDArray, k: int) -> dict[str, float]:
    top = np.argmax(W, axis=1)
    rows = np.arange(len(W))
    return {
        "top1_mm": float(E[rows, top].mean()),
        f"best{k}_mm": float(E[:, :k].min(axis=1).mean()),
        "top_is_best_pct": float(100 * np.mean(top == np.argmin(E[:, :k], axis=1))),
    }


def time_hook(syn: Synthesis, model: Any, masks: NDArray, repeats: int = 3) -> float:
    """CPU ms per frame of `Synthesis.reweight` (pin to one core first), on silhouettes
    made from canvas masks (their contours as the background stage gives them)."""
    from .containers import Silhouette

    sils, ests = [], []
    for m in masks:
        cont, _ = cv2.findContours(
            (m > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
        )
        c = max(cont, key=cv2.contourArea)[:, 0, :].astype(np.float32)
        x, y, w, h = cv2.boundingRect(c)
        sils.append(Silhouette(m, 1.0, c, (x, y, w, h), True))
        ests.append(model.estimate(sils[-1]))
    best = np.inf
    for _ in range(repeats):
        t0 = time.thread_time()
        for e, s in zip(ests, sils, strict=True):
            syn.reweight(e, s)
        best = min(best, (time.thread_time() - t0) / len(ests))
    return 1000.0 * best


def local_search(
    syn: Synthesis,
    mean: NDArray[np.float64],
    var: NDArray[np.float64],
    observed: NDArray[np.uint8],
    rng: np.random.Generator,
    steps: int = 6,
    candidates: int = 12,
    gain: float | None = None,
) -> NDArray[np.float64]:
    """Refine one mode (P,) by random local search: `steps` rounds of `candidates` draws
    around the current pose (the mode's standard deviations times a step that shrinks by
    0.6 on a round without progress), keeping the best of gain * IoU + the mode's Gaussian
    log density per dimension. (Measured by `main`: it does not pay.)"""
    g = syn.cfg.iou_gain if gain is None else gain
    sd = np.sqrt(var)

    def objective(X: NDArray[np.float64]) -> NDArray[np.float64]:
        return g * iou(syn.render(X), observed) - 0.5 * np.mean(((X - mean) / sd) ** 2, axis=-1)

    x, best, step = mean.copy(), float(objective(mean[None])[0]), 0.5
    for _ in range(steps):
        c = x + step * sd * rng.standard_normal((candidates, len(x)))
        v = objective(c)
        j = int(np.argmax(v))
        if v[j] > best:
            x, best = c[j], float(v[j])
        else:
            step *= 0.6
    return x


def _table_row(label: str, W: NDArray, S: NDArray, E: NDArray, pw: float, gain: float) -> str:
    k = S.shape[1]
    W2 = reweight_weights(W, S, pw, gain)
    b, a = _summary(W, E, k), _summary(W2, E, k)
    r = np.arange(len(W))
    alone = E[r, np.argmax(S, axis=1)].mean()
    return (
        f"{label:<6}{len(W):>6}{b['top1_mm']:>10.1f} ->{a['top1_mm']:>6.1f}"
        f"{b[f'best{k}_mm']:>9.1f} ->{a[f'best{k}_mm']:>6.1f}"
        f"{b['top_is_best_pct']:>9.1f} ->{a['top_is_best_pct']:>5.1f}"
        f"{S[r, np.argmax(W, 1)].mean():>8.3f} ->{S[r, np.argmax(W2, 1)].mean():>6.3f}"
        f"{alone:>12.1f}"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Fit the gains, then the figures before -> after per test split, two variants and
    the cost (see the module docstring)."""
    import os

    from .bench import one_core
    from .config import DEFAULT_MOCAP
    from .model import PoseModel
    from .pose import joint_error_mm
    from .synth import SynthConfig, load_dataset

    p = argparse.ArgumentParser(prog="python -m mocapcam.synthesis", description=__doc__)
    p.add_argument("--dataset", type=Path, required=True, help="a `mocapcam synth` folder")
    p.add_argument("--model", type=Path, default=None, help="model .npz (default: bundled)")
    p.add_argument("--mocap", type=Path, default=DEFAULT_MOCAP, help="mocap of the fit rows")
    p.add_argument("--fit-rows", type=int, default=3000, help="training-like rows to fit on")
    p.add_argument("--test-rows", type=int, default=1200, help="rows per test split")
    p.add_argument("--refine-rows", type=int, default=150, help="rows of set B refined")
    p.add_argument("--top-k", type=int, default=SynthesisConfig.top_k)
    p.add_argument("--canvas-height", type=int, default=SynthesisConfig.canvas_height)
    p.add_argument("--seed", type=int, default=2026, help="seed of the fit rows")
    a = p.parse_args(argv)
    one_core()
    model = PoseModel.load(a.model)
    space = model.pose_space
    if space is None or model.descriptor is None:
        raise InputError("synthesis needs a model trained on silhouettes with a skeleton")
    cfg = SynthesisConfig(top_k=a.top_k, canvas_height=a.canvas_height)
    syn = Synthesis(space, cfg)
    clips = 60
    per_clip = max(1, -(-a.fit_rows // (clips * SynthConfig().views_per_frame)))
    fit = training_like_rows(space, a.mocap, clips, per_clip, a.seed)
    W, S, E, _ = _score_rows(syn, model, fit["masks"], fit["joints_cam"], cfg.top_k)
    k = S.shape[1]
    pw, gain, ll0, ll1 = fit_gains(W, S, np.argmin(E[:, :k], axis=1))
    print(
        f"fit on {len(W)} training-like rows: prior_power {pw:.3f}, iou_gain {gain:.2f} "
        f"(temperature {1 / gain:.4f}); mean log p(best mode) {ll0:.3f} -> {ll1:.3f}"
    )
    syn = Synthesis(space, dataclasses.replace(cfg, prior_power=pw, iou_gain=gain))
    print(
        f"\n{'set':<6}{'rows':>6}{'top-1 mm':>18}{f'best-of-{k} mm':>17}{'top=best %':>17}"
        f"{'IoU of top':>16}{'IoU alone':>12}"
    )
    print(_table_row("fit", W, S, E, pw, gain))
    splits = [
        s for s in ("test_a", "test_b", "test_d", "test_e") if (a.dataset / f"{s}.npz").is_file()
    ]
    if not splits:
        raise InputError(f"{a.dataset}: no test splits (test_a.npz, ...)")
    data = {}
    for s in splits:
        d = load_dataset(a.dataset / f"{s}.npz")
        n = min(a.test_rows, len(d))
        data[s] = d
        W_, S_, E_, _ = _score_rows(syn, model, d.masks(np.arange(n)), d.joints_cam[:n], cfg.top_k)
        print(_table_row(s.removeprefix("test_").upper(), W_, S_, E_, pw, gain))
    print(
        "top-1 / best-of-k: mean 3D joint error (mm, pelvis-centred) of the most probable / the "
        "closest of the top-k modes; top=best: the top mode is the closest; IoU alone: top-1 "
        "of the mode of highest overlap, ignoring the model's weights."
    )
    # variant: refine the top mode by local search (set B)
    d = data.get("test_b", data[splits[0]])
    n = min(a.refine_rows, len(d))
    masks, J = d.masks(np.arange(n)), d.joints_cam[:n].astype(np.float64)
    batch = model.estimate_batch(np.asarray(model.descriptor.transform_masks(list(masks))))
    top = np.argmax(batch.weights, axis=1)
    rows = np.arange(n)
    mu, var = batch.means[rows, top], batch.variances[top]
    obs = _observed_canvases(masks, syn.canvas)
    rng = np.random.default_rng(a.seed)
    ref = np.stack([local_search(syn, mu[i], var[i], obs[i], rng) for i in rows])
    e0 = joint_error_mm(space.joints_camera(mu), J)
    e1 = joint_error_mm(space.joints_camera(ref), J)
    print(
        f"\nlocal search on the top mode ({n} rows of {d.split}): top-1 {e0.mean():.1f} -> "
        f"{e1.mean():.1f} mm, better on {100 * np.mean(e1 < e0):.0f}% of rows; IoU "
        f"{iou(syn.render(mu), obs).mean():.3f} -> {iou(syn.render(ref), obs).mean():.3f}"
    )
    # variant: the top mode against its depth-mirror twin
    tw = space.twin(mu)
    s0, s1 = iou(syn.render(mu), obs), iou(syn.render(tw), obs)
    et = joint_error_mm(space.joints_camera(tw), J)
    xt = d.x[:n].astype(np.float64)
    st, stt = iou(syn.render(xt), obs), iou(syn.render(space.twin(xt)), obs)
    print(
        f"twin: the true pose overlaps better than its twin on {100 * np.mean(st > stt):.0f}% "
        f"of rows, the top mode better than its twin on {100 * np.mean(s0 > s1):.0f}%; "
        f"top-1 with the twin taken when it overlaps more: {e0.mean():.1f} -> "
        f"{np.where(s1 > s0, et, e0).mean():.1f} mm"
    )
    d = data.get("test_a", data[splits[0]])
    n = min(200, len(d))
    print(f"\ncost: Synthesis.reweight, ms/frame CPU (one core; {n} frames of {d.split})")
    for top_k, height in ((cfg.top_k, cfg.canvas_height), (2, 32), (1, 32)):
        c = dataclasses.replace(syn.cfg, top_k=top_k, canvas_height=height)
        ms = time_hook(Synthesis(space, c, body=syn.body), model, d.masks(np.arange(n)))
        print(f"  top-{top_k}, canvas {height} px tall: {ms:.3f} (load {os.getloadavg()[0]:.1f})")
    return 0


if __name__ == "__main__":
    from .errors import MocapcamError

    try:
        sys.exit(main())
    except MocapcamError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(getattr(e, "exit_code", 1))
