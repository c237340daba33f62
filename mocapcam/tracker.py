"""Self-(re)initialising Condensation tracker over the multimodal pose density (paper §5).

Each frame: the particles (poses in the learning representation) are propagated with the
learned AR dynamics (:mod:`mocapcam.dynamics`), weighted by the mixture-of-regressors
observation density p(x | z) evaluated at each particle (paper eq. 2, treated as the
observation likelihood as in §5), summarised (best pose, weighted modes) and resampled
(systematic, :mod:`mocapcam.resampling`). Isard & Blake 1998 (Condensation).

Self-(re)initialisation:
- presence: a two-state (person absent / present) HMM filters the model's presence
  probability with a per-frame switching probability, and the tracker switches on when the
  posterior rises above ``presence_on`` and off when it falls below ``presence_off``
  (hysteresis on a filtered quantity, so single-frame glitches neither start nor stop it).
- lost track: the particles' mean likelihood is compared with what the density's own
  samples give, E_p[p(x)] = integral p(x)^2 dx (closed form for a Gaussian mixture); when
  the per-dimension log ratio stays below ``-lost_log_ratio`` for ``lost_frames`` frames,
  the particles are drawn afresh from the current mixture.
- probabilistic re-initialisation: every frame a fraction ``reinit_fraction`` of the
  particles is replaced by fresh draws from the current mixture, importance weighted
  against a small per-frame jump probability (so they take over only from a poor track).

Proposal: plain Condensation ("prior": propagate, weight by p(z | x)) or, the default, the
"optimal" proposal for a Gaussian-mixture observation (each particle drawn from its
dynamics prior times the mixture, weighted by the predictive likelihood), which keeps 500
particles accurate in ~100 dimensions where plain Condensation lags the observations.

:meth:`CondensationTracker.smooth` runs Viterbi over a stored subset of the particles
(Godsill, Doucet & West 2001, "Maximum a posteriori sequence estimation using Monte Carlo
particle filters"), per tracked segment.
"""

from __future__ import annotations

import itertools
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from .config import check
from .containers import PoseDensity, PoseEstimate, TrackState
from .dynamics import Dynamics
from .errors import ShapeError
from .numerics import diag_gauss_logpdf, logsumexp
from .resampling import resample, systematic_resample


@dataclass(frozen=True)
class TrackerConfig:
    """Condensation tracker settings.

    n_particles: particle count. presence_on / presence_off: hysteresis thresholds on the
    HMM-filtered presence probability (on > off). presence_switch: the HMM's per-frame
    probability that the person appears / leaves. lost_log_ratio: lost track when
    (log mean particle likelihood - log E_p[p]) / P < -lost_log_ratio for lost_frames
    consecutive frames. reinit_fraction: fraction of particles drawn afresh from the
    density each frame (the proposal). jump_probability: the model's per-frame probability
    that the pose jumps anywhere (a draw from the training pose prior); fresh particles are
    importance weighted accordingly, so they take over only when the track is poor. likelihood_power: exponent on p(x | z) in the weights (1 = plain
    Condensation; < 1 tempers a very peaked density). n_modes: modes reported per frame.
    pose_from: "mode" (weighted mean of the top mode), "particle" (most likely
    particle) or "observation" (the mean of the observation density's component that holds
    most particle mass: the tracker picks among the per-frame solutions). history_particles / history_frames: particles stored per frame for smooth()
    and how many recent frames keep them. smooth_noise_scale: standard-deviation multiplier
    of Q in the smoother's transition (the stored subset is sparser than the filter's
    particle cloud). resampler: resampling scheme. proposal: "prior" (plain Condensation:
    propagate with the dynamics, weight by p(z | x)) or "optimal" (draw each particle from
    its dynamics prior times the observation mixture, weight by the predictive likelihood;
    far better in ~100 dimensions with 500 particles; the proposal uses diag(Q)).
    smooth_output: what smooth() returns per frame: "particle" (the Viterbi particle) or
    "mode" (mean of the stored particles in the Viterbi particle's density component).
    seed: default seed.
    """

    n_particles: int = 500
    presence_on: float = 0.6
    presence_off: float = 0.4
    presence_switch: float = 0.1
    lost_log_ratio: float = 2.0
    lost_frames: int = 2
    reinit_fraction: float = 0.05
    jump_probability: float = 1e-3
    likelihood_power: float = 1.0
    n_modes: int = 4
    pose_from: Literal["mode", "particle", "observation"] = "mode"
    history_particles: int = 64
    history_frames: int = 3000
    smooth_noise_scale: float = 3.0
    resampler: Literal["systematic", "stratified", "residual", "multinomial"] = "systematic"
    proposal: Literal["prior", "optimal"] = "optimal"
    smooth_output: Literal["mode", "particle"] = "mode"
    seed: int = 0

    def __post_init__(self) -> None:
        check(self.n_particles >= 2, "n_particles", "must be >= 2", self.n_particles)
        check(
            0 < self.presence_off < self.presence_on < 1,
            "presence_on",
            "must satisfy 0 < presence_off < presence_on < 1",
            (self.presence_off, self.presence_on),
        )
        check(
            0 < self.presence_switch < 0.5,
            "presence_switch",
            "must be in (0, 0.5)",
            self.presence_switch,
        )
        check(self.lost_log_ratio > 0, "lost_log_ratio", "must be > 0", self.lost_log_ratio)
        check(self.lost_frames >= 1, "lost_frames", "must be >= 1", self.lost_frames)
        check(
            0 <= self.reinit_fraction < 1,
            "reinit_fraction",
            "must be in [0, 1)",
            self.reinit_fraction,
        )
        check(
            0 < self.jump_probability < 1,
            "jump_probability",
            "must be in (0, 1)",
            self.jump_probability,
        )
        check(
            0 < self.likelihood_power <= 1,
            "likelihood_power",
            "must be in (0, 1]",
            self.likelihood_power,
        )
        check(self.n_modes >= 1, "n_modes", "must be >= 1", self.n_modes)
        check(
            self.pose_from in ("mode", "particle", "observation"),
            "pose_from",
            "must be 'mode', 'particle' or 'observation'",
            self.pose_from,
        )
        check(
            1 <= self.history_particles <= self.n_particles,
            "history_particles",
            "must be in [1, n_particles]",
            self.history_particles,
        )
        check(self.history_frames >= 0, "history_frames", "must be >= 0", self.history_frames)
        check(
            self.smooth_noise_scale > 0,
            "smooth_noise_scale",
            "must be > 0",
            self.smooth_noise_scale,
        )
        check(
            self.smooth_output in ("mode", "particle"),
            "smooth_output",
            "must be 'mode' or 'particle'",
            self.smooth_output,
        )
        check(
            self.proposal in ("prior", "optimal"),
            "proposal",
            "must be 'prior' or 'optimal'",
            self.proposal,
        )
        check(
            self.resampler in ("systematic", "stratified", "residual", "multinomial"),
            "resampler",
            "must be systematic, stratified, residual or multinomial",
            self.resampler,
        )


# --------------------------------------------------------------------- kernels
def component_log_likelihoods(density: PoseDensity, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """log(w_k N(x_i; mu_k, diag(v_k))) for particles x (N, P) -> (N, K) (paper eq. 2).

    Expanded into matrix products: sum_p (x - mu)^2 / v = x^2 @ (1/v)^T - 2 x @ (mu/v)^T
    + sum mu^2 / v, O(N K P) flops in BLAS instead of an (N, K, P) temporary.
    """
    return diag_gauss_logpdf(x, density.means, density.variances, density.weights)


def optimal_proposal(
    prior_mean: NDArray[np.float64],
    noise_var: NDArray[np.float64],
    density: PoseDensity,
    rng: np.random.Generator,
    parents: NDArray[np.intp] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Draw x_i from p(x | x_{t-1}^i, z_t) and return the predictive log-likelihoods.

    With a diagonal transition N(x; m_i, diag(q)) (q = noise_var (P,), prior means m_i
    (N, P)) and the observation mixture sum_k w_k N(x; mu_k, diag(V_k)) (paper eq. 2), the
    per-particle posterior is a mixture: component k with probability
    proportional to w_k N(mu_k; m_i, diag(q + V_k)), then x ~ N((m_i / q + mu_k / V_k) s_k,
    s_k) with s_k = 1 / (1 / q + 1 / V_k). The importance weight of such a draw is the
    predictive likelihood log p(z | x_{t-1}^i) = log sum_k w_k N(mu_k; m_i, q + V_k)
    (Doucet, Godsill & Andrieu 2000, "optimal" proposal). Returns x (N, P), log_pred (N,).

    parents: optional (N,) indices into the rows of prior_mean (then (U, P), the distinct
    prior means after resampling): particle i has prior mean prior_mean[parents[i]]; the
    predictive likelihoods are computed once per distinct row.
    """
    var_k = density.variances
    pred = diag_gauss_logpdf(prior_mean, density.means, noise_var[None, :] + var_k, density.weights)
    log_pred = logsumexp(pred, axis=1)
    resp = np.exp(pred - log_pred[:, None])
    if parents is not None:
        prior_mean, resp, log_pred = prior_mean[parents], resp[parents], log_pred[parents]
    cum = np.cumsum(resp, axis=1)
    u = rng.random(prior_mean.shape[0])
    k = np.minimum(np.sum(cum < u[:, None] * cum[:, -1:], axis=1), var_k.shape[0] - 1)
    # per-component pieces (K, P): x = (s_k / q) m + s_k mu_k / V_k + sqrt(s_k) e
    inv_q = 1.0 / noise_var
    s = 1.0 / (inv_q[None, :] + 1.0 / var_k)
    gain, offset, sd = s * inv_q[None, :], s * density.means / var_k, np.sqrt(s)
    x = gain[k]
    x *= prior_mean
    x += offset[k]
    e = rng.standard_normal(x.shape)
    e *= sd[k]
    x += e
    return x, log_pred


def log_expected_density(density: PoseDensity) -> float:
    """log E_{x~p}[p(x)] = log integral p(x)^2 dx for the diagonal Gaussian mixture:
    sum_jk w_j w_k N(mu_j; mu_k, V_j + V_k). The typical mean likelihood of particles that
    are distributed like the density itself."""
    v = density.variances[:, None, :] + density.variances[None, :, :]  # (K, K, P)
    d = density.means[:, None, :] - density.means[None, :, :]
    lg = -0.5 * np.sum(d * d / v + np.log(2 * np.pi * v), axis=2)
    lw = np.log(np.maximum(density.weights, 1e-300))
    return float(logsumexp((lg + lw[:, None] + lw[None, :]).ravel(), axis=0))


def count_mode_flips(poses: NDArray[np.float64], threshold: float) -> int:
    """Number of large jumps ||x_t - x_{t-1}|| > threshold between consecutive frames of
    poses (T, P); pairs involving a NaN row (tracker off) are not counted. Left/right and
    front/back swaps show up as such jumps in the pose vector."""
    return int(np.count_nonzero(mode_flip_frames(poses, threshold)))


def mode_flip_frames(poses: NDArray[np.float64], threshold: float) -> NDArray[np.bool_]:
    """(T,) boolean: frame t jumps by more than `threshold` from frame t-1 (see count_mode_flips)."""
    x = np.asarray(poses, dtype=np.float64)
    if x.ndim != 2:
        raise ShapeError(f"poses must have shape (T, P), got {x.shape}")
    out = np.zeros(x.shape[0], dtype=bool)
    if x.shape[0] > 1:
        jump = np.linalg.norm(x[1:] - x[:-1], axis=1)
        out[1:] = np.isfinite(jump) & (jump > threshold)
    return out


@dataclass(frozen=True)
class TrackRecord:
    """One frame of history. states (M, order, P) float32, emission (M,) float32 (log p(z | x))
    and labels (M,) (each particle's most responsible density component) are None for
    frames whose particles fell out of the history window or were not tracked."""

    tracked: bool
    new_segment: bool
    pose: NDArray[np.float64]
    states: NDArray[np.float32] | None
    emission: NDArray[np.float32] | None
    labels: NDArray[np.int16] | None = None


class CondensationTracker:
    """Self-(re)initialising Condensation tracker (one verb: :meth:`update`).

    dynamics: a fitted :class:`Dynamics` over pose vectors of dimension P.
    cfg: :class:`TrackerConfig`. seed: overrides cfg.seed (same seed -> same output).
    """

    def __init__(
        self, dynamics: Dynamics, cfg: TrackerConfig | None = None, seed: int | None = None
    ) -> None:
        self.dynamics = dynamics
        self.cfg = cfg if cfg is not None else TrackerConfig()
        self.seed = self.cfg.seed if seed is None else int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.reset()

    def reset(self) -> None:
        """Forget particles and history; keep the random stream."""
        self.particles: NDArray[np.float64] | None = None  # (N, order, P)
        # the distinct particles behind self.particles: (U, order, P) and (N,) indices with
        # particles = distinct[parents] (resampling duplicates; dynamics run once per row)
        self._distinct: NDArray[np.float64] | None = None
        self._parents: NDArray[np.intp] | None = None
        self.presence_posterior = 0.0
        self.tracking = False
        self._lost_count = 0
        self._records: list[TrackRecord] = []
        self._stored: deque[int] = deque()  # frame numbers whose records hold particles

    # ----------------------------------------------------------------- update
    def _presence_step(self, presence: float) -> float:
        """Two-state HMM forward step; returns the posterior probability of 'present'."""
        s = self.cfg.presence_switch
        b = self.presence_posterior
        prior = b * (1 - s) + (1 - b) * s
        p = float(np.clip(presence, 1e-3, 1 - 1e-3))
        post = prior * p / (prior * p + (1 - prior) * (1 - p))
        self.presence_posterior = post
        return post

    def _fresh(self, density: PoseDensity, n: int) -> NDArray[np.float64]:
        return self.dynamics.init_states(density.sample(n, self.rng), self.rng)

    def update(self, estimate: PoseEstimate | None) -> TrackState:
        """Advance one frame with the model's estimate (None: no silhouette found)."""
        cfg, dyn = self.cfg, self.dynamics
        p_dim = dyn.dim
        if estimate is not None and estimate.density.means.shape[1] != p_dim:
            raise ShapeError(
                f"estimate density must have P={p_dim} like the dynamics, got {estimate.density.means.shape[1]}"
            )
        post = self._presence_step(estimate.presence if estimate is not None else 0.0)
        was_on = self.tracking
        if estimate is None or (self.tracking and post < cfg.presence_off):
            self.tracking = False  # no silhouette at all: nothing to track or weight with
        elif not self.tracking and post >= cfg.presence_on:
            self.tracking = True

        if not self.tracking:
            self.particles = self._distinct = self._parents = None
            self._lost_count = 0
            nan = np.full(p_dim, np.nan)
            self._append(TrackRecord(False, False, nan, None, None))
            return TrackState(False, False, nan, np.zeros((0, p_dim)), np.zeros(0), float("nan"))

        density = estimate.density  # type: ignore[union-attr]
        n = cfg.n_particles
        reinit = not was_on or self.particles is None
        m = 0
        if reinit:
            states = self._fresh(density, n)
        else:
            parents = self._parents
            prior_mean = dyn.mean(self._distinct)  # (U, P), one row per distinct particle
            if cfg.proposal == "optimal":
                x, log_pred = optimal_proposal(
                    prior_mean, dyn.noise_var, density, self.rng, parents
                )
                states = dyn.advance(self.particles, x)
            else:
                states = dyn.step_from_mean(self.particles, prior_mean[parents], self.rng)
            m = round(cfg.reinit_fraction * n)
            if m:
                where = self.rng.choice(n, size=m, replace=False)
                states[where] = self._fresh(density, m)

        comp = component_log_likelihoods(density, states[:, 0])
        lpdf = logsumexp(comp, axis=1)
        # per-particle observation term: p(z | x_i), or p(z | x_{t-1}^i) for optimal draws
        lobs = lpdf if reinit or cfg.proposal == "prior" else log_pred
        log_corr = np.zeros(n)
        if not reinit and m:
            lobs = lobs.copy()
            lobs[where] = lpdf[where]
            log_corr[where] = self._fresh_correction(
                prior_mean, states[where, 0], lpdf[where], np.bincount(parents)
            )
        log_lik = float(logsumexp(lobs, axis=0) - np.log(n))
        if not reinit:
            ratio = (log_lik - log_expected_density(density)) / p_dim
            self._lost_count = self._lost_count + 1 if ratio < -cfg.lost_log_ratio else 0
            if self._lost_count >= cfg.lost_frames:
                reinit = True
                states = self._fresh(density, n)
                comp = component_log_likelihoods(density, states[:, 0])
                lpdf = lobs = logsumexp(comp, axis=1)
                log_corr = np.zeros(n)
                log_lik = float(logsumexp(lpdf, axis=0) - np.log(n))
        if reinit:
            self._lost_count = 0

        logw = cfg.likelihood_power * lobs + log_corr
        w = np.exp(logw - logw.max())
        w /= w.sum()
        modes, mode_w, mode_comp = self._modes(states[:, 0], w, comp)
        if cfg.pose_from == "mode":
            pose = modes[0].copy()
        elif cfg.pose_from == "observation":
            # The tracker as a selector among the observation's own hypotheses: the mean of
            # the density component that holds most of the particle mass (time decides which
            # solution; the current silhouette decides the pose).
            pose = density.means[mode_comp[0]].copy()
        else:
            pose = states[int(np.argmax(w)), 0].copy()

        # history: a systematic subset of the weighted particles (equally weighted posterior draws)
        if cfg.history_frames > 0:
            sub = systematic_resample(w, self.rng, n=cfg.history_particles)
            rec = TrackRecord(
                True,
                reinit,
                pose,
                states[sub].astype(np.float32),
                lpdf[sub].astype(np.float32),
                np.argmax(comp[sub], axis=1).astype(np.int16),
            )
        else:
            rec = TrackRecord(True, reinit, pose, None, None)
        self._append(rec)

        self._set_particles(states, resample(w, self.rng, cfg.resampler))
        return TrackState(True, reinit, pose, modes, mode_w, log_lik)

    def _set_particles(self, states: NDArray[np.float64], idx: NDArray[np.intp]) -> None:
        """particles = states[idx] (N, order, P), with the distinct rows and their parents."""
        idx = np.asarray(idx)
        if idx.size > 1 and np.all(idx[1:] >= idx[:-1]):  # sorted (all but multinomial)
            new = np.empty(idx.shape, bool)
            new[0] = True
            np.not_equal(idx[1:], idx[:-1], out=new[1:])
            distinct, parents = idx[new], np.cumsum(new) - 1
        else:
            distinct, parents = np.unique(idx, return_inverse=True)
        self._distinct = states[distinct]
        self._parents = parents
        self.particles = self._distinct[parents]

    def _fresh_correction(
        self,
        prior_mean: NDArray[np.float64],
        x: NDArray[np.float64],
        log_q: NDArray[np.float64],
        counts: NDArray[np.intp] | None = None,
    ) -> NDArray[np.float64]:
        """Defensive-mixture importance correction for fresh particles x (m, P).

        Model prior: pi'(x) = (1 - eps) pi(x) + eps J(x): with probability eps =
        jump_probability the pose jumps to a draw from J, the broad data-independent pose
        prior of the training set (Dynamics.log_pose_prior). Proposal q(x) = (1 - f) pi(x)
        + f p(x | z) (f = reinit_fraction). Tracked particles get the constant
        (1 - eps) / (1 - f) (dropped); fresh ones get pi'(x) / q(x) relative to it, with
        pi(x) = mean_i N(x; prior_mean_i, Q) over the previous particles (prior_mean (N, P),
        or its U distinct rows with their multiplicities counts (U,)).
        Fresh draws land on the density's peaks, so without the J / p(x | z) factor they
        would beat tracked particles by ~exp(P / 2) whenever the observation jitters.
        log_q: (m,) log p(x | z).
        """
        eps, f = self.cfg.jump_probability, self.cfg.reinit_fraction
        lt = self.dynamics.log_transition_from_mean(prior_mean, x)  # (U, m)
        if counts is None:
            log_pi = logsumexp(lt, axis=0) - np.log(lt.shape[0])
        else:
            log_pi = logsumexp(lt + np.log(counts)[:, None], axis=0) - np.log(counts.sum())
        num = np.logaddexp(np.log1p(-eps) + log_pi, np.log(eps) + self.dynamics.log_pose_prior(x))
        den = np.logaddexp(np.log1p(-f) + log_pi, np.log(f) + log_q)
        return num - den - (np.log1p(-eps) - np.log1p(-f))

    def _modes(
        self, x: NDArray[np.float64], w: NDArray[np.float64], comp: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Cluster particles x (N, P) with weights w (N,) by their most responsible density
        component (argmax of comp (N, K)); weighted mean per cluster; top n_modes by weight,
        renormalised. Returns modes (M, P), weights (M,), and each mode's component index (M,)."""
        k = comp.shape[1]
        lab = np.argmax(comp, axis=1)
        mass = np.bincount(lab, weights=w, minlength=k)
        onehot = np.zeros((x.shape[0], k))
        onehot[np.arange(x.shape[0]), lab] = w
        sums = onehot.T @ x
        order = np.argsort(-mass, kind="stable")
        order = order[mass[order] > 0][: self.cfg.n_modes]
        mw = mass[order]
        return sums[order] / mw[:, None], mw / mw.sum(), order

    def _append(self, rec: TrackRecord) -> None:
        self._records.append(rec)
        if rec.states is not None:
            t = len(self._records) - 1
            self._stored.append(t)
            while len(self._stored) > self.cfg.history_frames:
                old = self._stored.popleft()
                r = self._records[old]
                self._records[old] = TrackRecord(r.tracked, r.new_segment, r.pose, None, None)

    # ------------------------------------------------------------------ output
    @property
    def n_frames(self) -> int:
        return len(self._records)

    @property
    def history(self) -> list[TrackRecord]:
        """Per-frame TrackRecords (tracked, new_segment, pose (P,), states (M, order, P)
        float32, emission (M,), labels (M,); the last three None when off or when the
        frame's particles left the window). Particle subsets are kept for the last
        history_frames tracked frames only (M = history_particles): about
        M * order * P * 4 bytes per frame, 51 kB for 64 x 2 x 100."""
        return list(self._records)

    def filtered(self) -> NDArray[np.float64]:
        """(T, P) per-frame poses as returned by update (NaN rows where off)."""
        if not self._records:
            return np.zeros((0, self.dynamics.dim))
        return np.stack([r.pose for r in self._records])

    def smooth(self) -> NDArray[np.float64]:
        """(T, P) smoothed trajectory over all frames so far: per tracked segment (split at
        re-initialisations), Viterbi over the stored particle subsets with transition
        N(x_t; mean(x_{t-1}, x_{t-2}), (smooth_noise_scale^2) Q) and emission
        likelihood_power * log p(x_t | z_t). NaN rows where the tracker was off; frames
        whose particles left the history window keep their filtered pose."""
        out = self.filtered().copy()
        seg: list[int] = []
        for t, r in enumerate(self._records):
            if r.tracked and r.states is not None and not r.new_segment and seg:
                seg.append(t)
                continue
            if seg:
                self._viterbi(seg, out)
            seg = [t] if (r.tracked and r.states is not None) else []
        if seg:
            self._viterbi(seg, out)
        return out

    def _viterbi(self, frames: list[int], out: NDArray[np.float64]) -> None:
        """Max-product over the stored subsets of consecutive frames; writes rows of out."""
        dyn, power, scale = self.dynamics, self.cfg.likelihood_power, self.cfg.smooth_noise_scale
        recs = [self._records[t] for t in frames]
        delta = power * recs[0].emission.astype(np.float64)  # type: ignore[union-attr]
        back = []
        for prev, cur in itertools.pairwise(recs):
            trans = dyn.log_transition(
                prev.states.astype(np.float64), cur.states[:, 0].astype(np.float64), scale
            )  # type: ignore[union-attr]
            score = delta[:, None] + trans
            arg = np.argmax(score, axis=0)
            back.append(arg)
            delta = score[arg, np.arange(score.shape[1])] + power * cur.emission  # type: ignore[operator]
        j = int(np.argmax(delta))
        for i in range(len(frames) - 1, -1, -1):
            st = recs[i].states
            if self.cfg.smooth_output == "mode":
                # the mean of the stored particles in the Viterbi particle's density component
                same = recs[i].labels == recs[i].labels[j]  # type: ignore[index]
                out[frames[i]] = st[same, 0].astype(np.float64).mean(axis=0)  # type: ignore[index]
            else:
                out[frames[i]] = st[j, 0]  # type: ignore[index]
            if i:
                j = int(back[i - 1][j])


def stack_states(states: Sequence[TrackState], n_modes: int) -> dict[str, NDArray]:
    """Per-frame TrackStates -> arrays for writers: tracked (N,) bool, reinitialised (N,)
    bool, pose (N, P) (NaN when off), modes (N, n_modes, P) NaN-padded, mode_weights
    (N, n_modes) zero-padded, log_likelihood (N,) (NaN when off)."""
    if not states:
        raise ShapeError("states must hold at least one TrackState, got none")
    p = states[0].pose.shape[0]
    n = len(states)
    modes = np.full((n, n_modes, p), np.nan)
    mw = np.zeros((n, n_modes))
    for i, s in enumerate(states):
        m = min(len(s.mode_weights), n_modes)
        modes[i, :m] = s.modes[:m]
        mw[i, :m] = s.mode_weights[:m]
    return {
        "tracked": np.array([s.tracked for s in states], dtype=bool),
        "reinitialised": np.array([s.reinitialised for s in states], dtype=bool),
        "pose": np.stack([s.pose for s in states]),
        "modes": modes,
        "mode_weights": mw,
        "log_likelihood": np.array([s.log_likelihood for s in states], dtype=np.float64),
    }


def bench_step(
    dynamics: Dynamics | None = None,
    n_particles: int = 500,
    dim: int = 100,
    n_components: int = 10,
    n_steps: int = 200,
    seed: int = 0,
    cfg: TrackerConfig | None = None,
) -> float:
    """Milliseconds per tracker step (median over n_steps) for n_particles, pose dimension
    `dim` and a density with n_components components; a random stable AR(1) when no
    dynamics is given. cfg overrides TrackerConfig(n_particles=n_particles). Pin BLAS to
    one thread (OPENBLAS_NUM_THREADS=1) for a one-core figure."""
    rng = np.random.default_rng(seed)
    if dynamics is None:
        walk = np.cumsum(rng.normal(0, 0.02, (4000, dim)), axis=0)
        dynamics = Dynamics.fit([walk], order=1)
    dim = dynamics.dim
    cfg = TrackerConfig(n_particles=n_particles) if cfg is None else cfg
    tracker = CondensationTracker(dynamics, cfg, seed=seed)
    w = rng.random(n_components) + 0.1
    w = np.sort(w / w.sum())[::-1]
    estimates = []
    for _ in range(16):
        dens = PoseDensity(
            w, rng.normal(0, 0.3, (n_components, dim)), np.full((n_components, dim), 0.01)
        )
        estimates.append(PoseEstimate(dens, 0.95, np.zeros(3)))
    tracker.update(estimates[0])
    times = []
    for i in range(n_steps):
        t0 = time.perf_counter()
        tracker.update(estimates[i % len(estimates)])
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)
