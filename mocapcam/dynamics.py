"""Stochastic autoregressive pose dynamics learned from motion capture (paper §5).

x_t = A x_{t-1} (+ B x_{t-2}) + c + w_t,   w_t ~ N(0, Q)

fitted by ridge regression on motion-capture sequences at the video's frame rate (the
caller resamples the mocap to that rate). Q is estimated from the residuals as a low-rank
plus diagonal (probabilistic-PCA style) covariance, Q = L L^T + diag(d), so that sampling
noise for N particles costs O(N P r) and its log-density O(P r^2) (Woodbury).
The fit is damped so that the process is stable: the spectral radius of the companion
matrix is at most ``max_radius``.

States for :meth:`Dynamics.predict` have shape (N, order, P): states[:, 0] is x_{t-1},
states[:, 1] (order 2) is x_{t-2}.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from . import kernels
from .config import Interval, Options, Rule, check, replace, validate
from .errors import ModelError, ShapeError
from .numerics import diag_gauss_logpdf

FORMAT_VERSION = 1


class ResampleWarning(UserWarning):
    """Dynamics resampled to a frame rate they cannot represent faithfully."""


@dataclass(frozen=True)
class DynamicsConfig:
    """order: 1 or 2. noise_scale: multiplies the noise standard deviation sqrt(Q).
    ridge: regularisation, relative to the mean feature variance. rank: rank of the
    low-rank part of Q (0 = diagonal). max_radius: bound on the companion spectral radius.
    min_variance: floor of the diagonal noise variance."""

    order: int = 1
    noise_scale: float = 1.0
    ridge: float = 1e-3
    rank: int = 8
    max_radius: float = 0.999
    min_variance: float = 1e-8

    constraints: ClassVar[dict[str, Rule]] = {
        "order": Options(1, 2),
        "noise_scale": Interval(0.0, None, "neither"),
        "ridge": Interval(0.0, None),
        "rank": Interval(0, 1000),
        "max_radius": Interval(0.0, 1.0, "right"),
        "min_variance": Interval(0.0, None, "neither"),
    }

    def __post_init__(self) -> None:
        validate(self)


def _as_sequences(sequences: Sequence[NDArray[np.float64]], order: int) -> list[np.ndarray]:
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        sequences = [sequences]
    seqs = [np.asarray(s, dtype=np.float64) for s in sequences]
    if not seqs:
        raise ShapeError("sequences must hold at least one (T, P) array, got none")
    p = seqs[0].shape[-1] if seqs[0].ndim == 2 else -1
    for i, s in enumerate(seqs):
        if s.ndim != 2 or s.shape[1] != p:
            raise ShapeError(f"sequences[{i}] must have shape (T, {p}), got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ShapeError(f"sequences[{i}] holds non-finite values")
    seqs = [s for s in seqs if s.shape[0] > order]
    if not seqs:
        raise ShapeError(f"sequences must have more than order={order} frames, all are shorter")
    return seqs


def _lagged(seqs: list[np.ndarray], order: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack (features (n, order*P) = [x_{t-1}, x_{t-2}], targets (n, P) = x_t)."""
    feats, targets = [], []
    for s in seqs:
        t = s.shape[0]
        feats.append(np.concatenate([s[order - 1 - k : t - 1 - k] for k in range(order)], axis=1))
        targets.append(s[order:])
    return np.concatenate(feats), np.concatenate(targets)


class Dynamics:
    """A fitted AR(1) / AR(2) process. Build with :meth:`fit` or :meth:`from_arrays`.

    Learned state (plain arrays): ``coefs_`` (order, P, P) with coefs_[k] the matrix
    applied to x_{t-1-k}; ``offset_`` (P,) = c; ``noise_factor_`` (P, r) = L;
    ``noise_diag_`` (P,) = d (both already include noise_scale^2); ``velocity_var_`` (P,)
    the training data's per-frame velocity variance (initialises order-2 states);
    ``pose_mean_``, ``pose_var_`` (P,) the training poses' mean and variance (a broad,
    data-independent pose prior, :meth:`log_pose_prior`); ``fps``.
    """

    def __init__(
        self,
        coefs: NDArray[np.float64],
        offset: NDArray[np.float64],
        noise_factor: NDArray[np.float64],
        noise_diag: NDArray[np.float64],
        fps: float,
        cfg: DynamicsConfig | None = None,
        n_train: int = 0,
        velocity_var: NDArray[np.float64] | None = None,
        pose_mean: NDArray[np.float64] | None = None,
        pose_var: NDArray[np.float64] | None = None,
    ) -> None:
        coefs = np.asarray(coefs, dtype=np.float64)
        if coefs.ndim != 3 or coefs.shape[1] != coefs.shape[2] or coefs.shape[0] not in (1, 2):
            raise ShapeError(
                f"coefs must have shape (order, P, P), order 1 or 2, got {coefs.shape}"
            )
        p = coefs.shape[1]
        offset = np.asarray(offset, dtype=np.float64)
        noise_factor = np.asarray(noise_factor, dtype=np.float64)
        noise_diag = np.asarray(noise_diag, dtype=np.float64)
        if offset.shape != (p,) or noise_diag.shape != (p,):
            raise ShapeError(
                f"offset and noise_diag must have shape ({p},), got {offset.shape}, "
                f"{noise_diag.shape}"
            )
        if noise_factor.ndim != 2 or noise_factor.shape[0] != p:
            raise ShapeError(f"noise_factor must have shape ({p}, r), got {noise_factor.shape}")
        if np.any(noise_diag <= 0):
            raise ShapeError("noise_diag must be > 0")
        self.coefs_ = coefs
        self.offset_ = offset
        self.noise_factor_ = noise_factor
        self.noise_diag_ = noise_diag
        self.fps = float(fps)
        self.cfg = cfg if cfg is not None else DynamicsConfig(order=coefs.shape[0])
        self.n_train = int(n_train)
        vv = np.zeros(p) if velocity_var is None else np.asarray(velocity_var, dtype=np.float64)
        if vv.shape != (p,) or np.any(vv < 0):
            raise ShapeError(f"velocity_var must have shape ({p},) and be >= 0, got {vv.shape}")
        self.velocity_var_ = vv
        self.pose_mean_ = (
            np.zeros(p) if pose_mean is None else np.asarray(pose_mean, dtype=np.float64)
        )
        self.pose_var_ = (
            np.ones(p)
            if pose_var is None
            else np.maximum(np.asarray(pose_var, dtype=np.float64), 1e-12)
        )
        if self.pose_mean_.shape != (p,) or self.pose_var_.shape != (p,):
            raise ShapeError(
                f"pose_mean and pose_var must have shape ({p},), got {self.pose_mean_.shape}, "
                f"{self.pose_var_.shape}"
            )
        self._prepare()

    # ------------------------------------------------------------------ fitting
    @classmethod
    def fit(
        cls,
        sequences: Sequence[NDArray[np.float64]],
        order: int | None = None,
        fps: float = 30.0,
        cfg: DynamicsConfig | None = None,
    ) -> Dynamics:
        """Fit x_t = sum_k A_k x_{t-1-k} + c + w on sequences of shape (T_i, P) at `fps`.

        Ridge regression on centred lagged features (penalty ridge * mean feature variance
        * n), then damping: if the companion spectral radius rho exceeds max_radius, A_k is
        scaled by s^(k+1) with s = max_radius / rho (this scales every eigenvalue by s).
        Q from the residuals: top-`rank` principal directions as L (variance above the
        mean remaining variance), the remaining per-dimension variance as d.
        `order` overrides cfg.order.
        """
        cfg = cfg if cfg is not None else DynamicsConfig()
        if order is not None:
            cfg = replace(cfg, "dynamics", order=order)
        check(fps > 0, "fps", "must be > 0", fps)
        k = cfg.order
        seqs = _as_sequences(sequences, k)
        feats, y = _lagged(seqs, k)
        n, p = y.shape
        fm, ym = feats.mean(0), y.mean(0)
        fc, yc = feats - fm, y - ym
        gram = fc.T @ fc
        lam = cfg.ridge * max(np.trace(gram) / gram.shape[0], 1e-12)
        w = np.linalg.solve(gram + lam * np.eye(gram.shape[0]), fc.T @ yc)  # (k P, P)
        coefs = w.T.reshape(p, k, p).transpose(1, 0, 2).copy()  # coefs[j] (P, P)
        rho = _spectral_radius(coefs)
        if rho > cfg.max_radius:
            s = cfg.max_radius / rho
            coefs = coefs * (s ** np.arange(1, k + 1))[:, None, None]
        # offset keeps the process mean at the data mean: c = mean(x) - sum_k A_k mean(x)
        offset = ym - sum(coefs[j] @ fm[j * p : (j + 1) * p] for j in range(k))
        resid = y - np.einsum("jpq,njq->np", coefs, feats.reshape(n, k, p)) - offset
        factor, diag = _lowrank_plus_diag(resid, cfg.rank, cfg.min_variance)
        s2 = cfg.noise_scale**2
        vel = np.concatenate([np.diff(q, axis=0) for q in seqs])
        allx = np.concatenate(seqs)
        return cls(
            coefs,
            offset,
            factor * cfg.noise_scale,
            diag * s2,
            fps,
            cfg,
            n_train=n,
            velocity_var=np.var(vel, axis=0),
            pose_mean=allx.mean(0),
            pose_var=allx.var(0),
        )

    def at_fps(
        self, fps: float, n_frames: int = 20000, seed: int = 0, method: str = "simulate"
    ) -> Dynamics:
        """These dynamics resampled to another frame rate `fps` (contract 5: a source at
        25 fps tracked with dynamics learned at 30 fps).

        method "simulate" (the default; order 2 has no exact counterpart at another rate):
        the process is simulated (`n_frames` steps at self.fps from its stationary regime,
        seeded; noise without noise_scale), the trajectory is resampled at 1 / fps (the
        nearest frame; linear interpolation above the learned rate) and the same model is
        refitted at `fps` (same config); the pose prior is kept. Above the learned rate the
        interpolated motion is smoother than real motion (at 60 fps the noise variance is
        0.26 of the learned one; an AR(1) fitted on 120 Hz CMU mocap sampled at 60 fps has
        0.46 of its 30 fps fit's), and the tracker gains from that: on the rates suite
        (`mocapcam eval-directions --suite rates`, tracker seeds 0-3) the simulated
        dynamics track 50 and 60 fps as well as 30 (flips 1.3 / 1.8 %, 3D 119 / 116 mm
        against 2.2 %, 123 mm) with fewer fast joint moves than "power" (45.6 against 61.2
        per minute at 60 fps, tracker), so they are not warned about.
        method "power" (order 1): the exact AR(1) at the other rate, the same process seen
        every r = self.fps / fps of its steps (`_power_resampled`): A_r = A^r, the same
        process mean and stationary covariance (so Q_r = Sigma - A_r Sigma A_r^T); at 60
        fps two steps compose to one learned step, A_r^2 = A and Q_r + A_r Q_r A_r^T = Q.
        It needs a real A^r (no eigenvalue of A on the negative real axis): a ModelError
        otherwise. Warns (:class:`ResampleWarning`) under a tenth of the learned rate (a
        step longer than the dynamics' memory: little more than the pose prior). Returns
        self when fps equals self.fps.
        """
        check(bool(np.isfinite(fps)) and fps > 0, "fps", "must be a finite number > 0", fps)
        check(method in ("power", "simulate"), "method", "must be power or simulate", method)
        if abs(fps - self.fps) < 1e-9 * self.fps:
            return self
        if fps < self.fps / 10:
            warnings.warn(
                f"dynamics learned at {self.fps:g} fps cannot be resampled faithfully to "
                f"{fps:g} fps (under a tenth of it): tracking will be less reliable; train "
                "the dynamics at the source's rate",
                ResampleWarning,
                stacklevel=2,
            )
        if method == "power":
            exact = self._power_resampled(fps) if self.order == 1 else None
            if exact is None:
                raise ModelError(
                    f"dynamics at {fps:g} fps: no exact resampling of order-{self.order} "
                    "dynamics (order 1 without eigenvalues on the negative real axis only)"
                )
            return exact
        ratio = self.fps / fps
        rng = np.random.default_rng(seed)
        path = self._simulate(int(n_frames + 200), rng)[200:]
        t = np.arange(0.0, len(path) - 1, ratio)
        lo = np.floor(t).astype(np.int64)
        if ratio >= 1:  # downsampling: the nearest simulated frame (interpolating would
            seq = path[np.rint(t).astype(np.int64)]  # average the noise away)
        else:
            frac = (t - lo)[:, None]
            seq = path[lo] * (1 - frac) + path[lo + 1] * frac
        refit = Dynamics.fit([seq], order=self.order, fps=fps, cfg=self.cfg)
        vel = np.diff(seq, axis=0)
        return Dynamics(
            refit.coefs_,
            refit.offset_,
            refit.noise_factor_,
            refit.noise_diag_,
            fps,
            self.cfg,
            n_train=self.n_train,
            velocity_var=np.var(vel, axis=0),
            pose_mean=self.pose_mean_,
            pose_var=self.pose_var_,
        )

    def _power_resampled(self, fps: float) -> Dynamics | None:
        """The exact AR(1) at `fps` (see :meth:`at_fps`, method "power"), None when A^r is
        not real (an eigenvalue of A on the negative real axis has no real fractional
        power). Q_r is fitted as low rank plus diagonal like Q (cfg.rank), its marginal
        variances exact; velocity_var scales by the process's own step variance ratio."""
        from scipy.linalg import fractional_matrix_power, solve_discrete_lyapunov

        a = self.coefs_[0]
        ev = np.linalg.eigvals(a)
        if np.any((ev.real < 0) & (np.abs(ev.imag) <= 1e-12 * np.maximum(np.abs(ev), 1e-300))):
            return None
        r = self.fps / fps
        a_r = np.asarray(fractional_matrix_power(a, r))
        if np.iscomplexobj(a_r):
            if np.max(np.abs(a_r.imag)) > 1e-8 * max(np.max(np.abs(a_r.real)), 1e-12):
                return None
            a_r = a_r.real
        eye = np.eye(self.dim)
        mu = np.linalg.solve(eye - a, self.offset_)  # the process mean, kept
        q = self.noise_cov / self.cfg.noise_scale**2  # the fitted Q, before inflation
        sigma = solve_discrete_lyapunov(a, q)  # stationary covariance, kept
        sigma = 0.5 * (sigma + sigma.T)
        q_r = sigma - a_r @ sigma @ a_r.T
        q_r = 0.5 * (q_r + q_r.T)
        factor, diag = _lowrank_plus_diag_cov(q_r, self.cfg.rank, self.cfg.min_variance)

        def step_var(m: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.maximum(2.0 * np.diag(sigma) - 2.0 * np.diag(m @ sigma), 1e-300)

        s2 = self.cfg.noise_scale**2
        return Dynamics(
            a_r[None],
            (eye - a_r) @ mu,
            factor * self.cfg.noise_scale,
            diag * s2,
            fps,
            self.cfg,
            n_train=self.n_train,
            velocity_var=self.velocity_var_ * step_var(a_r) / step_var(a),
            pose_mean=self.pose_mean_,
            pose_var=self.pose_var_,
        )

    def _simulate(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """(n, P) one trajectory from the process mean, noise w / noise_scale (the fitted
        residual noise before the configured inflation)."""
        states = self.init_states(self.pose_mean_[None])
        out = np.empty((n, self.dim))
        noise = self.sample_noise(n, rng) / self.cfg.noise_scale
        for i in range(n):
            x = self.mean(states)[0] + noise[i]
            out[i] = x
            states = self.advance(states, x[None])
        return out

    def _prepare(self) -> None:
        """Cache Woodbury pieces for log_transition: Q^-1 = D^-1 - U U^T, log det Q."""
        d, lf = self.noise_diag_, self.noise_factor_
        self._sqrt_d = np.sqrt(d)
        dinv = 1.0 / d
        r = lf.shape[1]
        if r:
            core = np.eye(r) + (lf.T * dinv) @ lf
            chol = np.linalg.cholesky(core)
            self._u = (dinv[:, None] * lf) @ np.linalg.inv(chol).T  # (P, r)
            logdet_core = 2.0 * np.sum(np.log(np.diag(chol)))
        else:
            self._u = np.zeros((d.shape[0], 0))
            logdet_core = 0.0
        self._dinv = dinv
        self._logdet = float(np.sum(np.log(d)) + logdet_core)
        self._noise_var = np.sum(lf**2, axis=1) + d
        self._noise_var.flags.writeable = False
        # mean_f32's coefficients (A and B side by side, (P, order P), float32), centre
        # (the training poses' mean, each time slice) and offset c + (A + B) centre
        self._coefs32 = np.ascontiguousarray(np.concatenate(list(self.coefs_), axis=1), np.float32)
        self._centre32 = np.tile(self.pose_mean_, self.coefs_.shape[0])
        self._offset32 = self.offset_ + self.coefs_.sum(axis=0) @ self.pose_mean_
        # log_pose_prior's kernel arguments: the prior as a one-component mixture
        self._prior_args = (
            np.array(self.pose_mean_[None], dtype=np.float64),
            np.array(self.pose_var_[None], dtype=np.float64),
            np.ones(1),
        )

    # ----------------------------------------------------------------- use
    @property
    def order(self) -> int:
        return int(self.coefs_.shape[0])

    @property
    def dim(self) -> int:
        return int(self.coefs_.shape[1])

    @property
    def noise_var(self) -> NDArray[np.float64]:
        """diag(Q), shape (P,): the marginal noise variances (cached, read-only)."""
        return self._noise_var

    @property
    def noise_cov(self) -> NDArray[np.float64]:
        """Q = L L^T + diag(d), shape (P, P)."""
        return self.noise_factor_ @ self.noise_factor_.T + np.diag(self.noise_diag_)

    def _check_states(self, states: NDArray[np.float64]) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        if s.ndim != 3 or s.shape[1] != self.order or s.shape[2] != self.dim:
            raise ShapeError(f"states must have shape (N, {self.order}, {self.dim}), got {s.shape}")
        return s

    def mean(
        self, states: NDArray[np.float64], out: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Deterministic part A x_{t-1} (+ B x_{t-2}) + c for states (N, order, P) -> (N, P)
        (into out (N, P) when given: the same products, no allocation)."""
        s = self._check_states(states)
        out = np.matmul(s[:, 0], self.coefs_[0].T, out=out)
        out += self.offset_
        if self.order == 2:
            out += s[:, 1] @ self.coefs_[1].T
        return out

    def mean_f32(
        self, states: NDArray[np.float64], out: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """:meth:`mean` with the products in float32 (one compiled call,
        kernels.ar_mean_f32): the tracker's per-frame predictions (~100, ~8 and ~16-32
        rows, P ~ 96), where OpenBLAS's float64 products cost ~1.5x (~3x for 8 rows).
        The products are of the states' offsets from the training poses' mean (A (x - m)
        + (c + A m), the latter in float64), so the float32 error scales with |x - m|: on
        the tracker's particles (main/turning) at most 3.4e-7, 1.5e-5 of the noise's
        standard deviation in any coordinate. Not bit for bit with :meth:`mean`; into out
        (N, P) when given."""
        s = self._check_states(states)
        n = s.shape[0]
        if out is None or not (out.flags.c_contiguous and out.dtype == np.float64):
            res = np.empty((n, self.dim))
            if out is None:
                out = res
        else:
            res = out
        x = kernels.arg(s.reshape(n, self.order * self.dim), np.float64)
        kernels.ar_mean_f32(x, self._centre32, self._coefs32, self._offset32, res)
        if res is not out:
            out[...] = res
        return out

    def sample_noise(self, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """n draws of w ~ N(0, Q), shape (n, P): L z1 + sqrt(d) * z2."""
        r = self.noise_factor_.shape[1]
        z = rng.standard_normal((n, r + self.dim))
        w = z[:, r:] * self._sqrt_d
        if r:
            w += z[:, :r] @ self.noise_factor_.T
        return w

    def predict(self, states: NDArray[np.float64], rng: np.random.Generator) -> NDArray[np.float64]:
        """Propagate states (N, order, P) one frame; returns the new states (N, order, P)
        with [:, 0] = x_t = mean + w and [:, 1] = the old x_{t-1} (order 2)."""
        s = self._check_states(states)
        return self.step_from_mean(s, self.mean(s), rng)

    def step_from_mean(
        self, states: NDArray[np.float64], mu: NDArray[np.float64], rng: np.random.Generator
    ) -> NDArray[np.float64]:
        """New states (N, order, P) from states (N, order, P) and their means mu (N, P)."""
        return self.advance(states, mu + self.sample_noise(states.shape[0], rng))

    def advance(self, states: NDArray[np.float64], x: NDArray[np.float64]) -> NDArray[np.float64]:
        """New states (N, order, P) with x_t = x (N, P) after states (N, order, P)."""
        if self.order == 1:
            return x[:, None, :]
        return np.stack([x, states[:, 0]], axis=1)

    def init_states(
        self, x: NDArray[np.float64], rng: np.random.Generator | None = None
    ) -> NDArray[np.float64]:
        """States (N, order, P) for poses x (N, P). Order 2: x_{t-2} = x_{t-1} - v with
        v ~ N(0, diag(velocity_var_)) (the training data's frame-to-frame velocity spread)
        when rng is given, so that the particles explore velocities; zero velocity without."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if self.order == 1:
            return x[:, None, :].copy()
        prev = x.copy()
        if rng is not None:
            prev -= rng.standard_normal(x.shape) * np.sqrt(self.velocity_var_)
        return np.stack([x, prev], axis=1)

    def log_transition(
        self, prev_states: NDArray[np.float64], x_next: NDArray[np.float64], scale: float = 1.0
    ) -> NDArray[np.float64]:
        """log N(x_next_j; mean(prev_i), scale^2 Q) for all pairs: prev (M, order, P),
        x_next (N, P) -> (M, N). Woodbury form, O((M + N) P r + M N P)."""
        return self.log_transition_from_mean(self.mean(prev_states), x_next, scale)

    def log_transition_from_mean(
        self, mu: NDArray[np.float64], x_next: NDArray[np.float64], scale: float = 1.0
    ) -> NDArray[np.float64]:
        """As :meth:`log_transition` with the predicted means mu (M, P) given -> (M, N).
        One compiled call (kernels.log_transition: BLAS products, fused element-wise
        steps; `log_transition_from_mean_numpy` is the NumPy formulation)."""
        x = np.asarray(x_next, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ShapeError(f"x_next must have shape (N, {self.dim}), got {x.shape}")
        return kernels.log_transition(
            kernels.arg(mu, np.float64),
            kernels.arg(x, np.float64),
            kernels.arg(self._dinv, np.float64),
            kernels.arg(self._u, np.float64),
            self._logdet,
            float(scale),
        )

    def log_transition_from_mean_numpy(
        self, mu: NDArray[np.float64], x_next: NDArray[np.float64], scale: float = 1.0
    ) -> NDArray[np.float64]:
        """`log_transition_from_mean` by NumPy array operations: the reference formulation."""
        x = np.asarray(x_next, dtype=np.float64)
        dinv, u = self._dinv, self._u
        mu_w, x_w = mu * dinv, x * dinv
        mu_u, x_u = mu @ u, x @ u  # (M, r), (N, r)
        qa = np.einsum("ip,ip->i", mu_w, mu) - np.einsum("ir,ir->i", mu_u, mu_u)
        qb = np.einsum("jp,jp->j", x_w, x) - np.einsum("jr,jr->j", x_u, x_u)
        cross = mu_w @ x.T - mu_u @ x_u.T
        maha = np.maximum(qa[:, None] + qb[None, :] - 2.0 * cross, 0.0)
        s2 = float(scale) ** 2
        return -0.5 * (maha / s2 + self._logdet + self.dim * np.log(2 * np.pi * s2))

    def one_step_rmse(self, sequences: Sequence[NDArray[np.float64]]) -> float:
        """RMS (over frames and dimensions) of x_t - mean(x_{t-1}, x_{t-2}) on sequences
        (T_i, P)."""
        seqs = _as_sequences(sequences, self.order)
        feats, y = _lagged(seqs, self.order)
        if y.shape[1] != self.dim:
            raise ShapeError(f"sequences must have P={self.dim}, got {y.shape[1]}")
        pred = self.mean(feats.reshape(len(y), self.order, self.dim))
        return float(np.sqrt(np.mean((y - pred) ** 2)))

    def log_pose_prior(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """log N(x; pose_mean_, diag(pose_var_)) for x (N, P) -> (N,): the broad pose prior.
        One compiled call (kernels.diag_gauss_mixture, summed directly; the NumPy
        formulation is `log_pose_prior_numpy`)."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return kernels.diag_gauss_mixture(kernels.arg(x, np.float64), *self._prior_args)[:, 0]

    def log_pose_prior_numpy(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """`log_pose_prior` by NumPy array operations (matrix products): the reference."""
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return diag_gauss_logpdf(x, self.pose_mean_[None], self.pose_var_[None])[:, 0]

    def spectral_radius(self) -> float:
        """Spectral radius of the companion matrix of the fitted process."""
        return _spectral_radius(self.coefs_)

    # ------------------------------------------------------------- persistence
    def to_arrays(self, prefix: str = "dynamics/") -> dict[str, np.ndarray]:
        """Plain arrays (no pickle); the metadata is a JSON unicode array."""
        meta = {
            "format_version": FORMAT_VERSION,
            "fps": self.fps,
            "n_train": self.n_train,
            "config": asdict(self.cfg),
        }
        return {
            f"{prefix}coefs": self.coefs_,
            f"{prefix}offset": self.offset_,
            f"{prefix}noise_factor": self.noise_factor_,
            f"{prefix}noise_diag": self.noise_diag_,
            f"{prefix}velocity_var": self.velocity_var_,
            f"{prefix}pose_mean": self.pose_mean_,
            f"{prefix}pose_var": self.pose_var_,
            f"{prefix}metadata": np.array(json.dumps(meta)),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "dynamics/") -> Dynamics:
        keys = [
            "coefs",
            "offset",
            "noise_factor",
            "noise_diag",
            "velocity_var",
            "pose_mean",
            "pose_var",
            "metadata",
        ]
        missing = [k for k in keys if f"{prefix}{k}" not in arrays]
        if missing:
            raise ModelError(f"dynamics arrays missing {', '.join(prefix + k for k in missing)}")
        meta = json.loads(str(np.asarray(arrays[f"{prefix}metadata"])))
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelError(
                f"{prefix}metadata: format_version must be {FORMAT_VERSION}, "
                f"got {meta.get('format_version')!r}"
            )
        return cls(
            arrays[f"{prefix}coefs"],
            arrays[f"{prefix}offset"],
            arrays[f"{prefix}noise_factor"],
            arrays[f"{prefix}noise_diag"],
            meta["fps"],
            DynamicsConfig(**meta["config"]),
            n_train=meta.get("n_train", 0),
            velocity_var=arrays[f"{prefix}velocity_var"],
            pose_mean=arrays[f"{prefix}pose_mean"],
            pose_var=arrays[f"{prefix}pose_var"],
        )


def _spectral_radius(coefs: np.ndarray) -> float:
    """rho of the companion matrix [[A_1, A_2], [I, 0]] of coefs (order, P, P)."""
    k, p, _ = coefs.shape
    if k == 1:
        comp = coefs[0]
    else:
        comp = np.zeros((k * p, k * p))
        comp[:p] = np.concatenate(list(coefs), axis=1)
        comp[p:, :-p] = np.eye((k - 1) * p)
    return float(np.max(np.abs(np.linalg.eigvals(comp))))


def _lowrank_plus_diag(resid: np.ndarray, rank: int, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Residual covariance S (P, P) ~ L L^T + diag(d) (PPCA-like): L from the top `rank`
    eigenpairs with eigenvalue minus the mean discarded eigenvalue; d = diag(S - L L^T)
    so that the marginal variances are exact. Returns L (P, r), d (P,)."""
    n, _ = resid.shape
    return _lowrank_plus_diag_cov(resid.T @ resid / max(n - 1, 1), rank, floor)


def _lowrank_plus_diag_cov(s: np.ndarray, rank: int, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """`_lowrank_plus_diag` of a covariance S (P, P) itself."""
    p = s.shape[0]
    rank = min(rank, p - 1) if p > 1 else 0
    if rank == 0:
        return np.zeros((p, 0)), np.maximum(np.diag(s).copy(), floor)
    evals, evecs = np.linalg.eigh(s)
    evals, evecs = evals[::-1], evecs[:, ::-1]
    sigma2 = max(float(np.mean(evals[rank:])), 0.0)
    lf = evecs[:, :rank] * np.sqrt(np.maximum(evals[:rank] - sigma2, 0.0))
    d = np.maximum(np.diag(s) - np.sum(lf * lf, axis=1), floor)
    return lf, d
