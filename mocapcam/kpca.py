"""Kernel PCA of shape-context histograms with the Bhattacharyya polynomial kernel.

Paper §3: K(z1, z2) = <sqrt z1, sqrt z2>^p with p = 6 reduces the 100-D histograms z to
~23-D features phi(z). The kernel is centred in feature space and the centred Gram matrix of
a (sub-sampled) training basis is eigen-decomposed (Schölkopf, Smola & Müller 1998,
"Nonlinear component analysis as a kernel eigenvalue problem", eq. 14 and appendix A).

Projecting one descriptor costs one (basis x 100) mat-vec, an elementwise power and one
(basis x d) mat-vec.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from .config import Interval, Rule, validate
from .errors import ModelError, NotFittedError, ShapeError
from .state import config_from_json, read_state, write_state

__all__ = [
    "KPCAConfig",
    "KernelPCA",
    "bhattacharyya_kernel",
    "check_histograms",
    "sqrt_histograms",
]


def check_histograms(Z: object, name: str = "Z", width: int | None = None) -> NDArray[np.float64]:
    """Validate an array of non-negative histograms and return it as float64 (N, D).

    A single histogram of shape (D,) is accepted and returned as (1, D). Raises ShapeError
    naming `name` for a wrong ndim or width, NaN/inf or negative entries.
    """
    arr = np.asarray(Z)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[0] == 0:
        want = f"(_, {width})" if width is not None else "(_, D)"
        raise ShapeError(f"{name} must be an array of shape {want}, got {np.shape(Z)}")
    if width is not None and arr.shape[1] != width:
        raise ShapeError(f"{name} must be an array of shape (_, {width}), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise ShapeError(f"{name} must hold real numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float64, copy=False)
    if not np.all(np.isfinite(arr)):
        raise ShapeError(f"{name} {arr.shape} holds NaN or inf entries")
    if np.any(arr < 0):
        raise ShapeError(
            f"{name} {arr.shape} must be non-negative histograms, min entry {arr.min():.3g}"
        )
    return arr


def sqrt_histograms(Z: NDArray[np.float64], normalize: bool = True) -> NDArray[np.float64]:
    """sqrt of each histogram row of Z (N, D), after scaling each row to unit sum if
    `normalize` (rows summing to 0 stay 0). Returns (N, D); rows have unit norm when
    normalized, so <sqrt z1, sqrt z2> is the Bhattacharyya coefficient in [0, 1]."""
    if normalize:
        s = Z.sum(axis=1, keepdims=True)
        Z = Z / np.where(s > 0, s, 1.0)
    return np.sqrt(Z)


def bhattacharyya_kernel(
    S1: NDArray[np.float64], S2: NDArray[np.float64], degree: int
) -> NDArray[np.float64]:
    """K = (S1 S2^T)^p for square-rooted histograms S1 (N, D), S2 (M, D): returns (N, M).

    Paper §3: K(z1, z2) = <sqrt z1, sqrt z2>^p.
    """
    G = S1 @ S2.T
    return _ipow(G, degree)


def _ipow(G: NDArray[np.float64], p: int) -> NDArray[np.float64]:
    """G**p elementwise for an integer p >= 1 by repeated squaring (faster than np.power)."""
    out = None
    base = G
    while True:
        if p & 1:
            out = base.copy() if out is None else out * base
        p >>= 1
        if not p:
            return out
        base = base * base


@dataclass(frozen=True)
class KPCAConfig:
    """Kernel PCA settings.

    degree: exponent p of the Bhattacharyya polynomial kernel (paper: 6).
    n_components: number of kernel principal components kept (paper: 23); used unless
      retained_variance > 0.
    retained_variance: if > 0, keep the fewest components whose share of the centred
      kernel variance (of the basis) reaches this fraction (overrides n_components).
    max_basis: training points kept as the kernel basis (a seeded random subset when the
      training set is larger); projection cost is O(max_basis * D).
    normalize: scale each histogram to unit sum before the kernel.
    seed: seed of the basis subsample.
    """

    degree: int = 6
    n_components: int = 23
    retained_variance: float = 0.0
    max_basis: int = 2000
    normalize: bool = True
    seed: int = 0

    constraints: ClassVar[dict[str, Rule]] = {
        "degree": Interval(1, 64),
        "n_components": Interval(1, 10_000),
        "retained_variance": Interval(0.0, 1.0),  # 0 = use n_components
        "max_basis": Interval(2, 100_000),
        "seed": Interval(0, 2**63 - 1),
    }

    def __post_init__(self) -> None:
        validate(self)


class KernelPCA:
    """Kernel PCA z (N, D) -> phi(z) (N, d) with the Bhattacharyya polynomial kernel.

    Fitted state: basis_ (B, D) square-rooted basis histograms, alphas_ (B, d) expansion
    coefficients (eigenvectors / sqrt(eigenvalue)), eigenvalues_ (d,) of the centred Gram
    matrix divided by B (the feature-space variances of the components),
    explained_variance_ratio_ (d,), and the centring terms gram_col_mean_ (B,),
    gram_mean_ (scalar).
    """

    def __init__(self, cfg: KPCAConfig | None = None) -> None:
        self.cfg = cfg if cfg is not None else KPCAConfig()
        self.basis_: NDArray[np.float64] | None = None

    # -- fitting ---------------------------------------------------------------------
    def fit(self, Z: NDArray[np.float64]) -> KernelPCA:
        """Fit on histograms Z of shape (N, D), N >= 2. Returns self.

        Centred Gram matrix Kc = (I - 1/B) K (I - 1/B) of the basis (Schölkopf et al. 1998,
        eq. 49); Kc = U diag(l) U^T; component i of phi(z) = sum_j alpha_ji kc(z, z_j) with
        alpha_i = u_i / sqrt(l_i) (unit-norm feature-space eigenvectors, eq. 16).
        """
        Z = check_histograms(Z, "Z")
        n = Z.shape[0]
        if n < 2:
            raise ShapeError(f"Z must hold at least 2 histograms to fit kernel PCA, got {Z.shape}")
        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        idx = (
            np.sort(rng.choice(n, size=cfg.max_basis, replace=False))
            if n > cfg.max_basis
            else np.arange(n)
        )
        S = sqrt_histograms(Z[idx], cfg.normalize)
        b = S.shape[0]
        K = bhattacharyya_kernel(S, S, cfg.degree)
        col = K.mean(axis=0)
        tot = col.mean()
        Kc = K - col[None, :] - col[:, None] + tot
        Kc = 0.5 * (Kc + Kc.T)
        evals, evecs = np.linalg.eigh(Kc)
        evals, evecs = evals[::-1], evecs[:, ::-1]
        total = float(np.sum(np.clip(evals, 0.0, None)))
        if total <= 0:
            raise ShapeError(f"Z {Z.shape}: all histograms are identical, kernel PCA is degenerate")
        tol = max(evals[0], 0.0) * 1e-10 * b
        rank = int(np.sum(evals > tol))
        ratio = np.clip(evals, 0.0, None) / total
        if cfg.retained_variance > 0:
            d = int(np.searchsorted(np.cumsum(ratio), cfg.retained_variance - 1e-12) + 1)
        else:
            d = cfg.n_components
        d = max(1, min(d, rank))
        lam = evals[:d]
        self.basis_ = S
        self.alphas_ = evecs[:, :d] / np.sqrt(lam)[None, :]
        self.eigenvalues_ = lam / b
        self.explained_variance_ratio_ = ratio[:d]
        self.gram_col_mean_ = col
        self.gram_mean_ = float(tot)
        self.basis_index_ = idx
        self._prepare()
        return self

    def _prepare(self) -> None:
        # Centring folded into the projection (Schölkopf et al. 1998, eq. 51):
        # kc(z) = k(z) - mean(k(z)) - col + tot;  phi = kc @ alpha
        #       = k @ alpha - mean(k) * sum(alpha) + (tot * sum(alpha) - col @ alpha).
        self._alpha_sum = self.alphas_.sum(axis=0)
        self._offset = self.gram_mean_ * self._alpha_sum - self.gram_col_mean_ @ self.alphas_

    def _check_fitted(self) -> None:
        if self.basis_ is None:
            raise NotFittedError("KernelPCA is not fitted: call fit(Z) first")

    @property
    def n_components_(self) -> int:
        self._check_fitted()
        return int(self.alphas_.shape[1])

    @property
    def n_features_(self) -> int:
        self._check_fitted()
        return int(self.basis_.shape[1])

    # -- projection ------------------------------------------------------------------
    def kernel(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Uncentred kernel values k(z, basis) for Z (M, D): returns (M, B)."""
        self._check_fitted()
        Z = check_histograms(Z, "Z", self.basis_.shape[1])
        return bhattacharyya_kernel(
            sqrt_histograms(Z, self.cfg.normalize), self.basis_, self.cfg.degree
        )

    def transform(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """phi(z) for histograms Z of shape (M, D) (or one (D,)): returns (M, d)."""
        k = self.kernel(Z)
        return (
            k @ self.alphas_
            - k.mean(axis=1, keepdims=True) * self._alpha_sum[None, :]
            + self._offset
        )

    def fit_transform(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """fit(Z) then transform(Z): returns (N, d)."""
        return self.fit(Z).transform(Z)

    def reconstruction_error(self, Z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Squared feature-space distance of Phi(z) from the kept principal subspace, (M,).

        ||Phi(z) - mean||^2 - ||phi(z)||^2 with ||Phi(z) - mean||^2 = k(z, z) - 2 mean_j
        k(z, z_j) + mean(K). Large for descriptors unlike the training set even when their
        projection phi(z) falls inside the training cloud (a complement to presence).
        """
        return self.project(Z)[1]

    def project(self, Z: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(transform(Z) (M, d), reconstruction_error(Z) (M,)) from one kernel evaluation."""
        self._check_fitted()
        Z = check_histograms(Z, "Z", self.basis_.shape[1])
        S = sqrt_histograms(Z, self.cfg.normalize)
        k = bhattacharyya_kernel(S, self.basis_, self.cfg.degree)
        kzz = _ipow(np.sum(S * S, axis=1), self.cfg.degree)
        phi = (
            k @ self.alphas_
            - k.mean(axis=1, keepdims=True) * self._alpha_sum[None, :]
            + self._offset
        )
        dist2 = kzz - 2.0 * k.mean(axis=1) + self.gram_mean_
        return phi, np.maximum(dist2 - np.sum(phi * phi, axis=1), 0.0)

    # -- persistence -----------------------------------------------------------------
    _ARRAYS = (
        "basis_",
        "alphas_",
        "eigenvalues_",
        "explained_variance_ratio_",
        "gram_col_mean_",
        "basis_index_",
    )

    def to_arrays(self, prefix: str = "kpca.") -> dict[str, np.ndarray]:
        """Fitted state as plain arrays, keys `prefix + name` (config as a JSON string)."""
        self._check_fitted()
        return write_state(self, prefix, (*self._ARRAYS, "gram_mean_"), self.cfg)

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], prefix: str = "kpca.") -> KernelPCA:
        """Inverse of to_arrays. Missing, non-finite or inconsistent arrays raise ModelError."""
        st = read_state(arrays, prefix, (*cls._ARRAYS, "gram_mean_", "config"), "kernel PCA")
        self = cls(config_from_json(KPCAConfig, st.pop("config"), "kernel PCA"))
        for name, a in st.items():
            setattr(self, name, a)
        self.gram_mean_ = float(self.gram_mean_)
        b = self.basis_.shape[0] if self.basis_.ndim == 2 else -1
        d = self.alphas_.shape[1] if self.alphas_.ndim == 2 else -1
        if (
            self.alphas_.shape != (b, d)
            or self.gram_col_mean_.shape != (b,)
            or self.eigenvalues_.shape != (d,)
        ):
            raise ModelError(
                f"kernel PCA state: basis {self.basis_.shape}, alphas {self.alphas_.shape}, "
                f"gram_col_mean {self.gram_col_mean_.shape} and eigenvalues "
                f"{self.eigenvalues_.shape} disagree"
            )
        self._prepare()
        return self
