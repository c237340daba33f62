"""Single-valued and example-based pose estimators the paper argues against (for `mocapcam eval`).

- NearestNeighbour: example-based lookup on the descriptors z with the Hellinger distance
  ||sqrt z1 - sqrt z2|| (Euclidean on square-rooted, unit-sum histograms); returns the k
  nearest training poses so "best of the 4 nearest" can be scored.
- RidgeRegressor: one linear map phi(z) -> x (the single-valued regressor that averages
  across ambiguities).
- KernelRidge: kernel ridge regression z -> x with the Bhattacharyya polynomial kernel of
  kpca.py on a random subsample basis (subset-of-regressors / Nyström form: all training
  points in the loss, the basis spans the solution).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .config import Interval, Rule, check, validate
from .errors import ModelError, NotFittedError, ShapeError
from .kpca import bhattacharyya_kernel, check_histograms, sqrt_histograms
from .numerics import knn
from .state import config_from_json

__all__ = ["KernelRidge", "KernelRidgeConfig", "NearestNeighbour", "RidgeRegressor"]


def _check_targets(X: object, n: int) -> NDArray[np.float64]:
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[0] != n:
        raise ShapeError(f"X must be an array of shape ({n}, P), got {np.shape(X)}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"X {arr.shape} holds NaN or inf entries")
    return arr


def _check_features(name: str, Phi: object, width: int | None = None) -> NDArray[np.float64]:
    arr = np.asarray(Phi, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0 or (width is not None and arr.shape[1] != width):
        want = f"(_, {width})" if width is not None else "(N, d)"
        raise ShapeError(f"{name} must be an array of shape {want}, got {np.shape(Phi)}")
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} {arr.shape} holds NaN or inf entries")
    return arr


class NearestNeighbour:
    """k-nearest-neighbour lookup on descriptors with the Hellinger distance.

    fit(Z (N, D) histograms, X (N, P) poses); predict(Z (M, D)) -> (M, P) the nearest pose;
    kneighbors(Z (M, D), k) -> poses (M, k, P), distances (M, k), indices (M, k), nearest
    first.
    """

    def __init__(
        self, n_neighbors: int = 4, normalize: bool = True, chunk_elems: int = 8_000_000
    ) -> None:
        check(n_neighbors >= 1, "n_neighbors", "must be >= 1", n_neighbors)
        self.n_neighbors = n_neighbors
        self.normalize = normalize
        self.chunk_elems = chunk_elems
        self.S_: NDArray[np.float64] | None = None

    def fit(self, Z: NDArray[np.float64], X: NDArray[np.float64]) -> NearestNeighbour:
        """Store sqrt of the unit-sum histograms Z (N, D) and poses X (N, P). Returns self."""
        Z = check_histograms(Z, "Z")
        self.X_ = _check_targets(X, Z.shape[0])
        self.S_ = sqrt_histograms(Z, self.normalize)
        self._sq = np.sum(self.S_ * self.S_, axis=1)
        return self

    def kneighbors(
        self, Z: NDArray[np.float64], k: int | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        """The k nearest training examples of each row of Z (M, D): poses (M, k, P),
        Hellinger distances (M, k), training indices (M, k); nearest first."""
        if self.S_ is None:
            raise NotFittedError("NearestNeighbour is not fitted: call fit(Z, X) first")
        Z = check_histograms(Z, "Z", self.S_.shape[1])
        k = min(k or self.n_neighbors, self.S_.shape[0])
        Q = sqrt_histograms(Z, self.normalize)
        dist, idx = knn(Q, self.S_, k, self._sq, chunk_elems=self.chunk_elems)
        return self.X_[idx], dist, idx

    def predict(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """The nearest training pose for each row of Z (M, D): (M, P)."""
        return self.kneighbors(Z, 1)[0][:, 0]


class RidgeRegressor:
    """x = W phi + c by ridge regression (intercept not penalised).

    fit(Phi (N, d), X (N, P)); predict(Phi (M, d)) -> (M, P). alpha is in units of
    pseudo-observations on standardised features: penalty alpha * sum_j var(phi_j) W_pj^2.
    """

    def __init__(self, alpha: float = 1.0) -> None:
        check(alpha >= 0, "alpha", "must be >= 0", alpha)
        self.alpha = alpha
        self.coef_: NDArray[np.float64] | None = None

    def fit(self, Phi: NDArray[np.float64], X: NDArray[np.float64]) -> RidgeRegressor:
        """Fit on Phi (N, d), X (N, P). Returns self."""
        Phi = _check_features("Phi", Phi)
        X = _check_targets(X, Phi.shape[0])
        pm, xm = Phi.mean(axis=0), X.mean(axis=0)
        Pc = Phi - pm
        G = Pc.T @ Pc + np.diag(max(self.alpha, 1e-10) * np.maximum(Pc.var(axis=0), 1e-12))
        W = np.linalg.solve(G, Pc.T @ (X - xm))  # (d, P)
        self.coef_ = W.T
        self.intercept_ = xm - W.T @ pm
        return self

    def predict(self, Phi: NDArray[np.float64]) -> NDArray[np.float64]:
        """Predicted poses (M, P) for Phi (M, d)."""
        if self.coef_ is None:
            raise NotFittedError("RidgeRegressor is not fitted: call fit(Phi, X) first")
        Phi = _check_features("Phi", Phi, self.coef_.shape[1])
        return Phi @ self.coef_.T + self.intercept_


@dataclass(frozen=True)
class KernelRidgeConfig:
    """Kernel ridge settings.

    degree: Bhattacharyya polynomial kernel exponent p (as kpca). alpha: ridge weight,
    scale-free: lam = alpha * tr(K_nb^T K_nb / N) / tr(K_bb). max_basis: basis size
    (random subset of the training set, seeded). normalize: unit-sum histograms.
    """

    degree: int = 6
    alpha: float = 1e-3
    max_basis: int = 2000
    normalize: bool = True
    seed: int = 0

    constraints: ClassVar[dict[str, Rule]] = {
        "degree": Interval(1, 64),
        "alpha": Interval(0.0, None, "neither"),
        "max_basis": Interval(1, 100_000),
        "seed": Interval(0, 2**63 - 1),
    }

    def __post_init__(self) -> None:
        validate(self)


class KernelRidge:
    """Kernel ridge regression z -> x, Bhattacharyya kernel, subset-of-regressors basis.

    x(z) = k(z, basis) c + x_mean with c = (K_nb^T K_nb + lam K_bb)^-1 K_nb^T (X - x_mean)
    (Rasmussen & Williams 2006, §8.3.1 "subset of regressors"). fit(Z (N, D), X (N, P));
    predict(Z (M, D)) -> (M, P).
    """

    def __init__(self, cfg: KernelRidgeConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else KernelRidgeConfig()
        self.basis_: NDArray[np.float64] | None = None

    def fit(self, Z: NDArray[np.float64], X: NDArray[np.float64]) -> KernelRidge:
        """Fit on histograms Z (N, D) and poses X (N, P). Returns self."""
        cfg = self.cfg
        Z = check_histograms(Z, "Z")
        X = _check_targets(X, Z.shape[0])
        n = Z.shape[0]
        rng = np.random.default_rng(cfg.seed)
        idx = (
            np.sort(rng.choice(n, cfg.max_basis, replace=False))
            if n > cfg.max_basis
            else np.arange(n)
        )
        S = sqrt_histograms(Z, cfg.normalize)
        B = S[idx]
        Knb = bhattacharyya_kernel(S, B, cfg.degree)  # (N, B)
        Kbb = bhattacharyya_kernel(B, B, cfg.degree)
        xm = X.mean(axis=0)
        H = Knb.T @ Knb
        lam = cfg.alpha * float(np.trace(H)) / (n * max(float(np.trace(Kbb)), 1e-300))
        A = H + lam * n * Kbb + 1e-10 * float(np.trace(H)) / B.shape[0] * np.eye(B.shape[0])
        self.dual_coef_ = np.linalg.solve(A, Knb.T @ (X - xm))  # (B, P)
        self.basis_ = B
        self.x_mean_ = xm
        return self

    def predict(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Predicted poses (M, P) for histograms Z (M, D)."""
        if self.basis_ is None:
            raise NotFittedError("KernelRidge is not fitted: call fit(Z, X) first")
        Z = check_histograms(Z, "Z", self.basis_.shape[1])
        k = bhattacharyya_kernel(
            sqrt_histograms(Z, self.cfg.normalize), self.basis_, self.cfg.degree
        )
        return k @ self.dual_coef_ + self.x_mean_

    def to_arrays(self, prefix: str = "kernel_ridge.") -> dict[str, np.ndarray]:
        """Fitted state as plain arrays, keys `prefix + name`."""
        if self.basis_ is None:
            raise NotFittedError("KernelRidge is not fitted: call fit(Z, X) first")
        return {
            prefix + "basis": self.basis_,
            prefix + "dual_coef": self.dual_coef_,
            prefix + "x_mean": self.x_mean_,
            prefix + "config": np.asarray(json.dumps(asdict(self.cfg))),
        }

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], prefix: str = "kernel_ridge."
    ) -> KernelRidge:
        """Inverse of to_arrays; a missing key raises ModelError."""
        for k in ("basis", "dual_coef", "x_mean", "config"):
            if prefix + k not in arrays:
                raise ModelError(f"kernel ridge state: missing array '{prefix + k}'")
        self = cls(config_from_json(KernelRidgeConfig, arrays[prefix + "config"], "kernel ridge"))
        self.basis_ = np.asarray(arrays[prefix + "basis"])
        self.dual_coef_ = np.asarray(arrays[prefix + "dual_coef"])
        self.x_mean_ = np.asarray(arrays[prefix + "x_mean"])
        return self
