"""Mixture of linear regressors phi(z) -> x, learned by EM on the joint density (paper §3).

p(x | z) = sum_k p(l=k | z) N(x; A_k phi(z) + b_k, Lambda_k)                      (eq. 2)

Training (``MixtureOfRegressors.fit``):
- initialisation (§3.1): k-means in phi(z), then each cluster split into the connected
  components of an epsilon-neighbourhood graph in pose space x; components smaller than
  ``min_component_size`` are stray points and join the nearest kept component. The §3.1
  ablations (k-means in x, jointly in (phi, x), in phi alone) are config switches.
- EM (§3.2) on (phi, x) ~ sum_k pi_k N(mu_k, Gamma_k) with the constrained covariance of
  eq. 5, i.e. the joint density factorises per class as
  pi_k N(phi; mu_k, Sigma_k) N(x; A_k phi + b_k, Lambda_k), Sigma_k and Lambda_k diagonal.
  The experts' weights A_k carry a ridge penalty, so the objective that EM increases
  monotonically is the penalised log-likelihood (recorded in log_likelihood_history_).

Inference: the gate p(l=k | z) from the input-space Gaussians (eq. 6), each mode's mean
A_k phi + b_k and variance diag(Lambda_k); a human-presence probability from the
input-space mixture density log p(phi), calibrated on the training data.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from .config import Interval, Options, Rule, validate
from .containers import DensityBatch, PoseDensity, PoseEstimate
from .errors import ModelError, NotFittedError, ShapeError
from .kpca import KernelPCA, KPCAConfig
from .numerics import diag_gauss_logpdf, kmeans, logsumexp, sqdist
from .state import config_from_json, read_state, write_state

__all__ = ["ConvergenceWarning", "MixtureConfig", "MixtureOfRegressors", "PaperMixture"]

_LOG2PI = float(np.log(2.0 * np.pi))


class ConvergenceWarning(UserWarning):
    """EM stopped at max_iter before the objective converged."""


@dataclass(frozen=True)
class MixtureConfig:
    """Mixture-of-regressors settings.

    n_clusters: k of the initial k-means (paper: 12).
    init: "connectivity" (paper §3.1: k-means in phi, split by connectivity in x),
      "kmeans_x", "kmeans_joint", "kmeans_phi" (the §3.1 ablations, k = n_clusters).
    neighbour_threshold: edge length of the pose-space neighbourhood graph (units of x), or
      "auto" = neighbour_scale * the neighbour_quantile quantile of each training pose's
      distance to its nearest neighbour within its phi cluster.
    min_component_size: connected components with fewer points are stray points, merged
      into the nearest kept component (nearest centroid in standardised (phi, x)).
    max_iter, tol: EM stops when the penalised log-likelihood per training point rises by
      less than tol.
    ridge: ridge penalty on each A_k, in pseudo-observations on standardised phi:
      0.5 * ridge * sum_j var(phi_j) A_kpj^2 / Lambda_kp.
    lambda_floor, sigma_floor: variance floors, as fractions of the training variance of
      each x / phi dimension.
    min_class_weight: classes whose pi_k falls below this are removed ("die out").
    gate: "generative" = the paper's gate p(l=k | z) from the input-space Gaussians (eq. 6);
      "logistic" = a discriminative gate, multinomial logistic regression on phi fitted
      after EM to gate_target (beyond the paper, issue 7).
    gate_target: "responsibilities" (the EM posteriors p(l=k | phi, x)) or "best_expert"
      (one-hot: the expert whose mean is nearest x in the Lambda_k metric).
    gate_l2: L2 penalty of the logistic gate on standardised phi (per training point).
    gate_temperature: the gate's log-weights are divided by this at inference (1 = eq. 6).
    presence_quantile, presence_at_median: calibration of the presence probability from the
      training log p(phi): presence is 0.5 at the presence_quantile quantile and
      presence_at_median at the median of the training values (logistic in log p(phi)).
    seed: seed of the k-means initialisations.
    """

    n_clusters: int = 12
    init: Literal["connectivity", "kmeans_x", "kmeans_joint", "kmeans_phi"] = "connectivity"
    neighbour_threshold: float | Literal["auto"] = "auto"
    neighbour_quantile: float = 0.9
    neighbour_scale: float = 2.0
    min_component_size: int = 20
    max_iter: int = 100
    tol: float = 1e-3
    ridge: float = 1.0
    lambda_floor: float = 1e-4
    sigma_floor: float = 1e-4
    min_class_weight: float = 5e-3
    gate: Literal["generative", "logistic"] = "generative"
    gate_target: Literal["responsibilities", "best_expert"] = "responsibilities"
    gate_l2: float = 1e-4
    gate_temperature: float = 1.0
    presence_quantile: float = 0.01
    presence_at_median: float = 0.99
    seed: int = 0

    constraints: ClassVar[dict[str, Rule]] = {
        "n_clusters": Interval(1, 10_000),
        "neighbour_threshold": (Interval(0.0, None, "neither"), Options("auto")),
        "neighbour_quantile": Interval(0.0, 1.0, "right"),
        "neighbour_scale": Interval(0.0, None, "neither"),
        "min_component_size": Interval(1, 10_000_000),
        "max_iter": Interval(1, 100_000),
        "tol": Interval(0.0, None, "neither"),
        "ridge": Interval(0.0, None),
        "lambda_floor": Interval(0.0, None, "neither"),
        "sigma_floor": Interval(0.0, None, "neither"),
        "min_class_weight": Interval(0.0, 1.0, "left"),
        "gate_l2": Interval(0.0, None, "neither"),
        "gate_temperature": Interval(0.0, None, "neither"),
        "presence_quantile": Interval(0.0, 0.5, "neither"),
        "presence_at_median": Interval(0.5, 1.0, "neither"),
        "seed": Interval(0, 2**63 - 1),
    }

    def __post_init__(self) -> None:
        validate(self)


# ----------------------------------------------------------------------------------------
# small numeric kernels
# ----------------------------------------------------------------------------------------
def _kmeans_labels(Y: NDArray[np.float64], k: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """k-means labels of Y (N, D), best of 3 runs, compacted to 0..k'-1 (k' <= min(k, N))."""
    labels = kmeans(Y, min(k, Y.shape[0]), rng, n_iter=100, n_init=3)[1]
    return np.unique(labels, return_inverse=True)[1].astype(np.int64)


def _nn_distances(X: NDArray[np.float64], chunk_elems: int = 4_000_000) -> NDArray[np.float64]:
    """Distance of each row of X (n, P) to its nearest other row: (n,) (inf if n == 1)."""
    n = X.shape[0]
    out = np.full(n, np.inf)
    step = max(1, chunk_elems // max(n, 1))
    for s in range(0, n, step):
        D = sqdist(X[s : s + step], X)
        D[np.arange(D.shape[0]), np.arange(s, s + D.shape[0])] = np.inf
        out[s : s + step] = np.sqrt(D.min(axis=1))
    return out


def _radius_components(
    X: NDArray[np.float64], radius: float, chunk_elems: int = 4_000_000
) -> NDArray[np.int64]:
    """Connected components of the graph on rows of X (n, P) with an edge between rows
    closer than `radius` (paper §3.1 neighbourhood graph). Returns labels (n,).

    Built in row chunks; after each chunk the components found so far are carried as
    edges i -> representative(i), so memory stays O(chunk_elems + n).
    """
    # scipy.sparse only for training (~60 ms of imports a run does not need)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = X.shape[0]
    labels = np.arange(n)
    if n <= 1:
        return labels.astype(np.int64)
    step = max(1, chunk_elems // n)
    r2 = radius * radius
    sq = np.sum(X * X, axis=1)
    for s in range(0, n, step):
        blk = X[s : s + step]
        D = sqdist(blk, X, sq)
        i, j = np.nonzero(D <= r2)
        i = i + s
        # carry the current partition: link each node to a representative of its component
        order = np.arange(n)
        rep = np.zeros(labels.max() + 1, dtype=np.int64)
        rep[labels] = order
        first = rep[labels]
        rows = np.concatenate([i, order])
        cols = np.concatenate([j, first])
        g = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n)).tocsr()
        _, labels = connected_components(g, directed=False)
    return labels.astype(np.int64)


def _regression_logpdf(
    Phi1: NDArray[np.float64],
    X: NDArray[np.float64],
    W: NDArray[np.float64],
    Lam: NDArray[np.float64],
) -> NDArray[np.float64]:
    """log N(x_n; W_k^T phi1_n, diag Lam_k) for all n, k (eq. 4): (N, K).

    Phi1 (N, d+1) = [phi, 1]; X (N, P); W (K, d+1, P) = [A_k^T; b_k]; Lam (K, P).
    The squared Mahalanobis residual is expanded so all classes are done by two GEMMs:
    sum_p x^2/L - 2 sum_p x (W^T phi1)/L + phi1^T (W diag(1/L) W^T) phi1.
    """
    n, d1 = Phi1.shape
    K = W.shape[0]
    iv = 1.0 / Lam  # (K, P)
    t1 = (X * X) @ iv.T  # (N, K)
    V = (W * iv[:, None, :]).transpose(2, 0, 1).reshape(X.shape[1], K * d1)  # (P, K(d+1))
    t2 = np.einsum("nki,ni->nk", (X @ V).reshape(n, K, d1), Phi1)
    M = np.einsum("kip,kjp->kij", W * iv[:, None, :], W)  # (K, d+1, d+1)
    U = (Phi1 @ M.transpose(1, 0, 2).reshape(d1, K * d1)).reshape(n, K, d1)
    t3 = np.einsum("nki,ni->nk", U, Phi1)
    q = np.maximum(t1 - 2.0 * t2 + t3, 0.0)
    return -0.5 * (q + np.sum(np.log(Lam), axis=1)[None, :] + X.shape[1] * _LOG2PI)


def _residual_score(r: object, name: str, n: int | None) -> NDArray[np.float64]:
    """-log(residual + tiny) for KPCA residuals r (n,): higher = more human-like."""
    a = np.asarray(r, dtype=np.float64).reshape(-1)
    if (n is not None and a.size != n) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ShapeError(
            f"{name} must be {n if n is not None else 'M'} finite values >= 0, got shape "
            f"{np.shape(r)}"
        )
    return -np.log(a + 1e-12)


def _calibrate_1d(
    pos: NDArray[np.float64], neg: NDArray[np.float64] | None, quantile: float, at_median: float
) -> tuple[float, float]:
    """(loc, slope) of presence = sigmoid(slope * (t - loc)) for a score t, higher = human.

    Without negatives: 0.5 at the `quantile` quantile of the positives' scores and
    `at_median` at their median. With negatives: class-balanced logistic regression of
    human (pos) vs non-human (neg) by Newton's method.
    """
    lo, med = float(np.quantile(pos, quantile)), float(np.median(pos))
    slope = float(np.log(at_median / (1 - at_median))) / max(med - lo, 1e-6)
    if neg is None or neg.size == 0:
        return lo, slope
    t = np.concatenate([pos, neg])
    y = np.concatenate([np.ones(pos.size), np.zeros(neg.size)])
    sw = np.concatenate([np.full(pos.size, 0.5 / pos.size), np.full(neg.size, 0.5 / neg.size)])
    scale = max(float(np.std(t)), 1e-6)
    u = (t - t.mean()) / scale
    beta = np.array([0.0, 1.0])
    for _ in range(100):
        p = expit(beta[0] + beta[1] * u)
        # a small L2 penalty on the slope keeps separable data from a step function
        g = np.array([np.sum(sw * (p - y)), np.sum(sw * (p - y) * u) + 1e-3 * beta[1]])
        h = sw * p * (1 - p)
        H = np.array([[h.sum(), (h * u).sum()], [(h * u).sum(), (h * u * u).sum() + 1e-3]])
        step = np.linalg.solve(H + 1e-9 * np.eye(2), g)
        beta = beta - step
        if np.max(np.abs(step)) < 1e-10:
            break
    if abs(beta[1]) < 1e-12:
        return med, 0.0
    return float(t.mean() - beta[0] * scale / beta[1]), float(beta[1] / scale)


def _fit_softmax(
    Phi: NDArray[np.float64], T: NDArray[np.float64], l2: float
) -> NDArray[np.float64]:
    """Multinomial logistic regression of soft targets T (N, K) on Phi (N, d), L2-penalised
    on standardised inputs (intercepts free); L-BFGS on the mean cross-entropy.

    Returns coefficients (K, d+1) in the original phi units, last column the intercepts.
    """
    from scipy.optimize import minimize

    n, d = Phi.shape
    K = T.shape[1]
    m, sd = Phi.mean(axis=0), np.maximum(Phi.std(axis=0), 1e-12)
    U = np.hstack([(Phi - m) / sd, np.ones((n, 1))])
    pen = np.append(np.full(d, l2), 0.0)[:, None]

    def f(w: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        Wm = w.reshape(d + 1, K)
        z = U @ Wm
        lz = logsumexp(z, axis=1, keepdims=True)
        loss = -np.sum(T * (z - lz)) / n + 0.5 * np.sum(pen * Wm * Wm)
        g = U.T @ (np.exp(z - lz) - T) / n + pen * Wm
        return float(loss), g.ravel()

    res = minimize(f, np.zeros((d + 1) * K), jac=True, method="L-BFGS-B", options={"maxiter": 500})
    Wm = res.x.reshape(d + 1, K)
    coef = Wm[:d] / sd[:, None]
    return np.vstack([coef, (Wm[d] - m @ coef)[None]]).T.copy()


def _check_fit_inputs(Phi: object, X: object) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    Phi = _check_2d("Phi", Phi)
    X = _check_2d("X", X)
    if X.shape[0] != Phi.shape[0]:
        raise ShapeError(f"Phi {Phi.shape} and X {X.shape} must have the same number of rows")
    if Phi.shape[0] < 2:
        raise ShapeError(f"Phi {Phi.shape}: need at least 2 training points")
    return Phi, X


def _check_2d(name: str, a: object, width: int | None = None) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64) if isinstance(a, (np.ndarray, list, tuple)) else None
    if (
        arr is None
        or arr.ndim != 2
        or arr.shape[0] == 0
        or (width is not None and arr.shape[1] != width)
    ):
        want = f"(_, {width})" if width is not None else "(N, _)"
        raise ShapeError(f"{name} must be an array of shape {want}, got {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} {arr.shape} holds NaN or inf entries")
    return arr


class MixtureOfRegressors:
    """Mixture of K linear regressors x = A_k phi + b_k + eps_k with generative gating.

    Fitted state (K classes after dead-class removal, d input dims, P output dims):
    weights_ (K,) pi_k; means_ (K, d) mu_k; covariances_ (K, d) diag Sigma_k;
    coef_ (K, P, d) A_k; intercept_ (K, P) b_k; noise_ (K, P) diag Lambda_k;
    log_likelihood_history_ (T,) penalised log-likelihood after each M-step;
    n_classes_history_ (T,) K at each entry (monotone within runs of equal K);
    converged_, n_iter_, init_labels_ (N,), labels_ (N,) argmax responsibility,
    presence_loc_, presence_slope_ (logistic calibration of log p(phi)).
    """

    def __init__(self, cfg: MixtureConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else MixtureConfig()
        self.weights_: NDArray[np.float64] | None = None

    # ------------------------------------------------------------------ initialisation
    def initial_labels(self, Phi: NDArray[np.float64], X: NDArray[np.float64]) -> NDArray[np.int64]:
        """Hard initial classes (N,) for Phi (N, d), X (N, P) by cfg.init (paper §3.1)."""
        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        sp = np.sqrt(max(float(np.sum(Phi.var(axis=0))), 1e-300))
        sx = np.sqrt(max(float(np.sum(X.var(axis=0))), 1e-300))
        if cfg.init == "kmeans_x":
            return _kmeans_labels(X / sx, cfg.n_clusters, rng)
        if cfg.init == "kmeans_joint":
            return _kmeans_labels(np.hstack([Phi / sp, X / sx]), cfg.n_clusters, rng)
        base = _kmeans_labels(Phi, cfg.n_clusters, rng)
        if cfg.init == "kmeans_phi":
            return base
        members = [np.flatnonzero(base == c) for c in range(base.max() + 1)]
        if cfg.neighbour_threshold == "auto":
            nn = np.concatenate([_nn_distances(X[m]) for m in members])
            nn = nn[np.isfinite(nn)]
            radius = (
                cfg.neighbour_scale * float(np.quantile(nn, cfg.neighbour_quantile))
                if nn.size
                else 1.0
            )
            radius = max(radius, 1e-12)
        else:
            radius = float(cfg.neighbour_threshold)
        self.neighbour_radius_ = radius
        labels = np.empty(Phi.shape[0], dtype=np.int64)
        cluster_of = []  # phi cluster of each component
        nxt = 0
        for c, m in enumerate(members):
            comp = _radius_components(X[m], radius)
            labels[m] = comp + nxt
            cluster_of += [c] * (comp.max() + 1)
            nxt += comp.max() + 1
        return self._merge_strays(labels, np.asarray(cluster_of), np.hstack([Phi / sp, X / sx]))

    def _merge_strays(
        self, labels: NDArray[np.int64], cluster_of: NDArray[np.int64], Y: NDArray[np.float64]
    ) -> NDArray[np.int64]:
        """Merge components smaller than min_component_size (except the largest of each phi
        cluster) into the nearest kept component (by centroid in Y (N, D)), preferring kept
        components of the same phi cluster."""
        counts = np.bincount(labels)
        keep = counts >= self.cfg.min_component_size
        # the largest component of each phi cluster is always kept
        order = np.lexsort((-counts, cluster_of))
        first = np.r_[True, cluster_of[order][1:] != cluster_of[order][:-1]]
        keep[order[first]] = True
        kept = np.flatnonzero(keep)
        sums = np.zeros((counts.size, Y.shape[1]))
        np.add.at(sums, labels, Y)
        centroids = sums[kept] / counts[kept, None]
        stray = ~keep[labels]
        if stray.any():
            D = sqdist(Y[stray], centroids)
            same = cluster_of[labels[stray]][:, None] == cluster_of[kept][None, :]
            has_same = same.any(axis=1)
            D = np.where(same | ~has_same[:, None], D, np.inf)
            labels = labels.copy()
            labels[stray] = kept[np.argmin(D, axis=1)]
        _, compact = np.unique(labels, return_inverse=True)
        return compact.astype(np.int64)

    # ------------------------------------------------------------------ EM
    def fit(
        self,
        Phi: NDArray[np.float64],
        X: NDArray[np.float64],
        Phi_negative: NDArray[np.float64] | None = None,
        residual: NDArray[np.float64] | None = None,
        residual_negative: NDArray[np.float64] | None = None,
    ) -> MixtureOfRegressors:
        """Fit on KPCA features Phi (N, d) and poses X (N, P). Returns self.

        Optional presence calibration (see calibrate_presence): Phi_negative (M, d) features
        of non-human blobs; residual (N,) / residual_negative (M,) the KPCA reconstruction
        errors of the training / non-human descriptors.
        """
        Phi, X = _check_fit_inputs(Phi, X)
        Pc, Phi1, Xc, XX = self._centre(Phi, X)  # centred copies, floors and ridge penalty
        init = self.initial_labels(Phi, X)  # §3.1: hard classes
        self.init_labels_ = init
        R = np.zeros((Phi.shape[0], init.max() + 1))
        R[np.arange(Phi.shape[0]), init] = 1.0
        R = self._em(Pc, Phi1, Xc, XX, R)  # §3.2
        self._store_parameters(R)
        self._prepare()
        if self.cfg.gate == "logistic":
            self.gate_coef_ = _fit_softmax(Phi, self._gate_targets(Phi, X, R), self.cfg.gate_l2)
        self.calibrate_presence(Phi, Phi_negative, residual, residual_negative)
        return self

    def _centre(
        self, Phi: NDArray[np.float64], X: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], ...]:
        """Centre both spaces for conditioning (the fitted parameters are mapped back by
        _store_parameters); set the variance floors and the ridge penalty. Returns the
        centred Pc (N, d), Phi1 = [Pc, 1] (N, d+1), Xc (N, P) and Xc^2."""
        cfg = self.cfg
        self._phi_mean = Phi.mean(axis=0)
        self._x_mean = X.mean(axis=0)
        Pc = Phi - self._phi_mean
        Xc = X - self._x_mean
        phi_var = Pc.var(axis=0)
        x_var = Xc.var(axis=0)
        self._sigma_floor = np.maximum(cfg.sigma_floor * phi_var, 1e-12)
        self._lambda_floor = np.maximum(cfg.lambda_floor * x_var, 1e-12)
        self._pen = np.append(
            max(cfg.ridge, 1e-8) * np.maximum(phi_var, 1e-12), 0.0
        )  # (d+1,) no intercept penalty
        Phi1 = np.hstack([Pc, np.ones((Phi.shape[0], 1))])
        return Pc, Phi1, Xc, Xc * Xc

    def _em(self, Pc, Phi1, Xc, XX, R) -> NDArray[np.float64]:
        """EM from responsibilities R (N, K) until the penalised log-likelihood per point
        rises by less than tol (or max_iter, with a ConvergenceWarning). Records
        log_likelihood_history_, n_classes_history_, n_iter_, converged_; returns the last
        responsibilities (N, K')."""
        cfg, n = self.cfg, Pc.shape[0]
        history: list[float] = []
        ncls: list[int] = []
        self.converged_ = False
        while len(history) < cfg.max_iter:
            self._m_step(Pc, Phi1, Xc, XX, R)  # also removes dead classes
            log_joint = self._log_joint(Pc, Phi1, Xc)
            lse = logsumexp(log_joint, axis=1)
            history.append(float(np.sum(lse)) - self._penalty())
            ncls.append(self._pi.size)
            R = np.exp(log_joint - lse[:, None])  # E-step
            if (
                len(history) >= 2
                and ncls[-1] == ncls[-2]
                and abs(history[-1] - history[-2]) < cfg.tol * n
            ):
                self.converged_ = True
                break
        if not self.converged_:
            last = history[-1] - history[-2] if len(history) > 1 else float("nan")
            warnings.warn(
                f"mixture EM did not converge in {cfg.max_iter} iterations "
                f"(last change {last:.3g}); raise max_iter or tol",
                ConvergenceWarning,
                stacklevel=3,
            )
        self.n_iter_ = len(history)
        self.log_likelihood_history_ = np.asarray(history)
        self.n_classes_history_ = np.asarray(ncls, dtype=np.int64)
        return R

    def _store_parameters(self, R: NDArray[np.float64]) -> None:
        """The fitted attributes in the original (uncentred) units, from the EM state."""
        d = self._mu.shape[1]
        self.labels_ = np.argmax(R, axis=1)
        self.responsibilities_ = R
        # Map centred parameters back: x = A (phi - m_phi) + b_c + m_x.
        A = self._W[:, :d, :].transpose(0, 2, 1)  # (K, P, d)
        self.coef_ = A
        self.intercept_ = self._W[:, d, :] + self._x_mean[None, :] - A @ self._phi_mean
        self.weights_ = self._pi
        self.means_ = self._mu + self._phi_mean[None, :]
        self.covariances_ = self._sigma
        self.noise_ = self._lam
        self.gate_coef_ = np.zeros((0, d + 1))

    def _gate_targets(
        self, Phi: NDArray[np.float64], X: NDArray[np.float64], R: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """Targets (N, K) of the logistic gate: the EM responsibilities, or one-hot on the
        expert whose mean is nearest x in the Lambda_k metric (gate_target)."""
        if self.cfg.gate_target != "best_expert":
            return R
        _, means, _ = self.predict_arrays(Phi)
        dist = np.sum((means - X[:, None, :]) ** 2 / self.noise_[None], axis=2)
        T = np.zeros_like(R)
        T[np.arange(len(X)), np.argmin(dist, axis=1)] = 1.0
        return T

    def _m_step(self, Pc, Phi1, Xc, XX, R) -> None:
        """M-step (§3.2) from responsibilities R (N, K); drops classes with pi_k below
        min_class_weight first. Weighted ridge least squares for W_k = [A_k^T; b_k] (eq. 4),
        Lambda_k from the (penalised) residuals, then mu_k, Sigma_k, pi_k."""
        n, d1 = Phi1.shape
        nk = R.sum(axis=0)
        alive = nk / n >= max(self.cfg.min_class_weight, 1e-12)
        alive &= nk > 1e-9
        if not alive.any():
            alive[np.argmax(nk)] = True
        R, nk = R[:, alive], nk[alive]
        K = nk.size
        self._pi = nk / nk.sum()
        self._mu = (R.T @ Pc) / nk[:, None]
        self._sigma = np.maximum(
            (R.T @ (Pc * Pc)) / nk[:, None] - self._mu**2, self._sigma_floor[None, :]
        )
        RP = (R[:, :, None] * Phi1[:, None, :]).reshape(n, K * d1)  # (N, K(d+1))
        G = (RP.T @ Phi1).reshape(K, d1, d1) + np.diag(self._pen)[None]
        B = (RP.T @ Xc).reshape(K, d1, Xc.shape[1])
        W = np.linalg.solve(G, B)  # (K, d+1, P)
        # RSS + ridge term = Sxx - sum_i W_ip B_ip at the ridge solution (G W = B).
        sxx = R.T @ XX  # (K, P)
        lam = (sxx - np.einsum("kip,kip->kp", W, B)) / nk[:, None]
        self._lam = np.maximum(lam, self._lambda_floor[None, :])
        self._W = W

    def _penalty(self) -> float:
        """0.5 * sum_kp (a_kp^T D a_kp) / Lambda_kp: the ridge prior's negative log (up to a
        constant); EM increases log-likelihood minus this."""
        quad = np.einsum("kip,i,kip->kp", self._W, self._pen, self._W)
        return float(0.5 * np.sum(quad / self._lam))

    def _log_joint(self, Pc, Phi1, Xc) -> NDArray[np.float64]:
        """log pi_k + log N(phi; mu_k, Sigma_k) + log N(x; A_k phi + b_k, Lambda_k): (N, K)."""
        return (
            np.log(self._pi)[None, :]
            + diag_gauss_logpdf(Pc, self._mu, self._sigma)
            + _regression_logpdf(Phi1, Xc, self._W, self._lam)
        )

    # ------------------------------------------------------------------ inference
    def _check_fitted(self) -> None:
        if self.weights_ is None:
            raise NotFittedError("MixtureOfRegressors is not fitted: call fit(Phi, X) first")

    @property
    def n_classes_(self) -> int:
        self._check_fitted()
        return int(self.weights_.size)

    def _phi(self, Phi: object) -> NDArray[np.float64]:
        self._check_fitted()
        a = np.asarray(Phi, dtype=np.float64) if isinstance(Phi, (np.ndarray, list, tuple)) else Phi
        if isinstance(a, np.ndarray) and a.ndim == 1:
            a = a[None, :]
        return _check_2d("Phi", a, self.means_.shape[1])

    def _prepare(self) -> None:
        """Precompute the inference constants (after fit / from_arrays)."""
        K, P, d = self.coef_.shape
        self._A2 = self.coef_.transpose(2, 0, 1).reshape(d, K * P).copy()

    def _input_terms(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        # log pi_k + log N(phi; mu_k, diag Sigma_k): (M, K)
        return diag_gauss_logpdf(Phi, self.means_, self.covariances_, self.weights_)

    def _gate_logdens(
        self, Phi: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        lg = self._input_terms(Phi)
        ll = logsumexp(lg, axis=1, keepdims=True)
        if self.gate_coef_.shape[0]:  # discriminative gate (cfg.gate == "logistic")
            lg = Phi @ self.gate_coef_[:, :-1].T + self.gate_coef_[:, -1]
            ll_gate = logsumexp(lg, axis=1, keepdims=True)
        else:
            ll_gate = ll
        t = self.cfg.gate_temperature
        if t == 1.0:
            w = np.exp(lg - ll_gate)
        else:
            lt = lg / t
            w = np.exp(lt - logsumexp(lt, axis=1, keepdims=True))
        return w, ll[:, 0]

    def input_log_densities(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        """log pi_k + log N(phi; mu_k, Sigma_k) for Phi (M, d): (M, K) (numerator of eq. 6)."""
        return self._input_terms(self._phi(Phi))

    def gate(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        """p(l = k | z) for Phi (M, d): (M, K), rows sum to 1 (eq. 6, tempered by
        gate_temperature)."""
        return self._gate_logdens(self._phi(Phi))[0]

    def _means(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        K, P, _ = self.coef_.shape
        return (Phi @ self._A2).reshape(-1, K, P) + self.intercept_[None]

    def predict_arrays(
        self, Phi: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Vectorised eq. 2 for Phi (M, d) (or one (d,)): returns weights (M, K) (gate,
        rows sum to 1, class order), means (M, K, P) = A_k phi + b_k, variances (K, P)."""
        Phi = self._phi(Phi)
        return self._gate_logdens(Phi)[0], self._means(Phi), self.noise_

    def _densities(
        self, w: NDArray[np.float64], means: NDArray[np.float64], top_k: int | None
    ) -> list[PoseDensity]:
        order = np.argsort(-w, axis=1, kind="stable")
        if top_k is not None:
            if top_k < 1:
                raise ShapeError(f"top_k must be >= 1, got {top_k}")
            order = order[:, :top_k]
        ws = np.take_along_axis(w, order, axis=1)
        ws = ws / ws.sum(axis=1, keepdims=True)
        return [
            PoseDensity(weights=ws[i], means=means[i, order[i]], variances=self.noise_[order[i]])
            for i in range(w.shape[0])
        ]

    def predict_density(
        self, Phi: NDArray[np.float64], top_k: int | None = None
    ) -> list[PoseDensity]:
        """p(x | z) (eq. 2) for each row of Phi (M, d): M PoseDensity with modes sorted by
        probability; with top_k, only the top_k most probable modes, weights renormalised."""
        w, means, _ = self.predict_arrays(Phi)
        return self._densities(w, means, top_k)

    def predict(
        self,
        Phi: NDArray[np.float64],
        top_k: int | None = None,
        residual: NDArray[np.float64] | None = None,
    ) -> list[PoseEstimate]:
        """PoseEstimate (density, presence, phi) for each row of Phi (M, d) (or one (d,));
        residual (M,): KPCA reconstruction errors for presence (see presence())."""
        Phi = self._phi(Phi)
        w, ll = self._gate_logdens(Phi)
        dens = self._densities(w, self._means(Phi), top_k)
        pres = self._presence_from_logdens(ll, residual)
        return [
            PoseEstimate(density=dd, presence=float(p), phi=Phi[i])
            for i, (dd, p) in enumerate(zip(dens, pres))
        ]

    # ------------------------------------------------------------------ presence
    def log_density(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        """log p(phi) = logsumexp_k (log pi_k + log N(phi; mu_k, Sigma_k)) for Phi (M, d): (M,)."""
        return logsumexp(self.input_log_densities(Phi), axis=1)

    def calibrate_presence(
        self,
        Phi: NDArray[np.float64],
        Phi_negative: NDArray[np.float64] | None = None,
        residual: NDArray[np.float64] | None = None,
        residual_negative: NDArray[np.float64] | None = None,
    ) -> MixtureOfRegressors:
        """Calibrate presence() as a logistic in log p(phi), optionally times a logistic in
        -log(KPCA residual).

        Phi (N, d): human (training) features. Without negatives, presence is 0.5 at the
        presence_quantile quantile of the training log p(phi) and presence_at_median at its
        median. With Phi_negative (M, d) (features of non-human blobs): class-balanced 1-D
        logistic regression, human vs non-human. residual (N,) (KernelPCA.
        reconstruction_error of the same descriptors) adds a second factor calibrated the
        same way on -log(residual), with residual_negative (M,) as its negatives. This
        catches descriptors whose projection phi falls inside the training cloud although
        the descriptor itself is unlike any training one.
        """
        q, at = self.cfg.presence_quantile, self.cfg.presence_at_median
        ll = self.log_density(Phi)
        self.train_log_density_quantiles_ = np.quantile(ll, np.linspace(0, 1, 101))
        neg = None if Phi_negative is None else self.log_density(Phi_negative)
        self.presence_loc_, self.presence_slope_ = _calibrate_1d(ll, neg, q, at)
        self.residual_loc_, self.residual_slope_ = np.nan, np.nan
        if residual is not None:
            r = _residual_score(residual, "residual", ll.size)
            rn = None
            if residual_negative is not None:
                rn = _residual_score(residual_negative, "residual_negative", None)
            self.residual_loc_, self.residual_slope_ = _calibrate_1d(r, rn, q, at)
        return self

    def presence(
        self, Phi: NDArray[np.float64], residual: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Probability in [0, 1] that each row of Phi (M, d) is a human descriptor: (M,).

        sigmoid(slope * (log p(phi) - loc)), times sigmoid(slope_r * (-log residual - loc_r))
        when the model was calibrated with residuals and `residual` (M,) is given.
        """
        Phi = self._phi(Phi)
        return self._presence_from_logdens(self.log_density(Phi), residual)

    def _presence_from_logdens(
        self, ll: NDArray[np.float64], residual: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        p = expit(self.presence_slope_ * (ll - self.presence_loc_))
        if residual is not None and np.isfinite(self.residual_slope_):
            r = _residual_score(residual, "residual", ll.size)
            p = p * expit(self.residual_slope_ * (r - self.residual_loc_))
        return p

    # ------------------------------------------------------------------ persistence
    _ARRAYS = (
        "weights_",
        "means_",
        "covariances_",
        "coef_",
        "intercept_",
        "noise_",
        "log_likelihood_history_",
        "n_classes_history_",
        "train_log_density_quantiles_",
        "gate_coef_",
    )
    _SCALARS = (
        "presence_loc_",
        "presence_slope_",
        "residual_loc_",
        "residual_slope_",
        "n_iter_",
        "converged_",
    )

    def to_arrays(self, prefix: str = "mixture.") -> dict[str, np.ndarray]:
        """Fitted state as plain arrays, keys `prefix + name` (config as a JSON string)."""
        self._check_fitted()
        return write_state(self, prefix, self._ARRAYS + self._SCALARS, self.cfg)

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], prefix: str = "mixture."
    ) -> MixtureOfRegressors:
        """Inverse of to_arrays. Missing, non-finite or inconsistent arrays raise ModelError."""
        names = (*cls._ARRAYS, *cls._SCALARS)
        nan_ok = ("residual_loc_", "residual_slope_")  # NaN: calibrated without residuals
        st = read_state(arrays, prefix, (*names, "config"), "mixture", may_be_nan=nan_ok)
        self = cls(config_from_json(MixtureConfig, st.pop("config"), "mixture"))
        for k in cls._ARRAYS:
            setattr(self, k, st[k])
        for k in ("presence_loc_", "presence_slope_", *nan_ok):
            setattr(self, k, float(st[k]))
        self.n_iter_ = int(st["n_iter_"])
        self.converged_ = bool(st["converged_"])
        if self.coef_.ndim != 3:
            raise ModelError(f"mixture state: coef must be (K, P, d), got {self.coef_.shape}")
        K, P, d = self.coef_.shape
        if (
            self.weights_.shape != (K,)
            or self.means_.shape != (K, d)
            or self.covariances_.shape != (K, d)
            or self.intercept_.shape != (K, P)
            or self.noise_.shape != (K, P)
            or self.gate_coef_.shape not in ((0, d + 1), (K, d + 1))
        ):
            raise ModelError(
                f"mixture state: shapes disagree (weights {self.weights_.shape}, means "
                f"{self.means_.shape}, "
                f"coef {self.coef_.shape}, noise {self.noise_.shape})"
            )
        self._prepare()
        return self


# ---------------------------------------------------------------------------- the regressor
class PaperMixture:
    """The paper's regressor as a PoseRegressor (model.py): descriptors z -> KPCA phi(z)
    (kpca.py, §3) -> mixture of regressors on phi (this module, §3.1-3.2); presence from
    log p(phi) and the KPCA reconstruction error.

    fit(Z (N, D), X (N, P), Z_negative=...) ; estimate(Z (M, D)) -> DensityBatch. `groups`
    and `error_fn` are accepted (the protocol's fit hints) and not used: the paper's model
    has no held-out calibration.
    """

    name = "mixture"

    def __init__(self, kpca_cfg: KPCAConfig | None = None, cfg: MixtureConfig | None = None):
        self.kpca = KernelPCA(kpca_cfg)
        self.mixture = MixtureOfRegressors(cfg)

    @classmethod
    def from_config(cls, cfg: Any) -> PaperMixture:
        """From the whole Config ([kpca] and [mixture])."""
        return cls(cfg.kpca, cfg.mixture)

    def fit(
        self,
        Z: NDArray[np.float64],
        X: NDArray[np.float64],
        *,
        groups: NDArray[Any] | None = None,
        error_fn: Any = None,
        Z_negative: NDArray[np.float64] | None = None,
    ) -> PaperMixture:
        """KPCA on histograms Z (N, D), then the mixture on (phi(Z), X (N, P)); presence
        calibrated against Z_negative (descriptors of non-human blobs) when given."""
        Phi, res = self.kpca.fit(Z).project(Z)
        neg = (None, None) if Z_negative is None else self.kpca.project(Z_negative)
        self.mixture.fit(Phi, X, residual=res, Phi_negative=neg[0], residual_negative=neg[1])
        return self

    @property
    def n_modes(self) -> int:
        return self.mixture.n_classes_

    @property
    def n_features(self) -> int:
        return self.kpca.n_features_

    @property
    def pose_dim(self) -> int:
        self.mixture._check_fitted()
        return int(self.mixture.noise_.shape[1])

    def estimate(self, Z: NDArray[np.float64]) -> DensityBatch:
        """p(x | z) (eq. 2) and presence for descriptors Z (M, D): weights in class order."""
        Phi, res = self.kpca.project(Z)
        mix = self.mixture
        w, ll = mix._gate_logdens(mix._phi(Phi))
        return DensityBatch(w, mix._means(Phi), mix.noise_, mix._presence_from_logdens(ll, res))

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {**self.kpca.to_arrays(prefix + "kpca."), **self.mixture.to_arrays(prefix)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str) -> PaperMixture:
        self = cls()
        self.kpca = KernelPCA.from_arrays(arrays, prefix + "kpca.")
        self.mixture = MixtureOfRegressors.from_arrays(arrays, prefix)
        d = self.mixture.means_.shape[1]
        if self.kpca.n_components_ != d:
            raise ModelError(
                f"mixture state: KPCA gives {self.kpca.n_components_} features, the mixture "
                f"takes {d}"
            )
        return self
