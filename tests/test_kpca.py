from __future__ import annotations

import numpy as np
import pytest

from mocapcam.config import build
from mocapcam.errors import ConfigError, ModelError, NotFittedError, ShapeError
from mocapcam.kpca import KernelPCA, KPCAConfig, bhattacharyya_kernel, sqrt_histograms


def histograms(n: int, seed: int = 0, width: int = 100) -> np.ndarray:
    """Structured random histograms (n, width) from a 3-D latent (unit sum rows)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(-1, 1, (n, 3))
    C = np.random.default_rng(123).standard_normal((3, width)) * 1.5
    Z = np.exp(2 * np.sin(t @ C) + 0.1 * rng.standard_normal((n, width)))
    return Z / Z.sum(axis=1, keepdims=True)


def reference_centred_gram(Z: np.ndarray, p: int) -> np.ndarray:
    """The centred Gram matrix written out from the definition, pair by pair."""
    n = len(Z)
    Zn = Z / Z.sum(axis=1, keepdims=True)
    K = np.array(
        [[np.sum(np.sqrt(Zn[i]) * np.sqrt(Zn[j])) ** p for j in range(n)] for i in range(n)]
    )
    H = np.eye(n) - np.full((n, n), 1.0 / n)
    return H @ K @ H


def test_eigenvalues_reproduce_centred_gram() -> None:
    Z = histograms(40)
    kp = KernelPCA(KPCAConfig(n_components=10)).fit(Z)
    ev = np.sort(np.linalg.eigvalsh(reference_centred_gram(Z, 6)))[::-1]
    np.testing.assert_allclose(kp.eigenvalues_ * 40, ev[:10], rtol=1e-8)
    np.testing.assert_allclose(kp.explained_variance_ratio_, ev[:10] / ev[ev > 0].sum(), rtol=1e-8)
    assert kp.n_components_ == 10


def test_full_rank_features_reproduce_gram_and_training_statistics() -> None:
    Z = histograms(30, seed=1)
    kp = KernelPCA(KPCAConfig(n_components=29)).fit(Z)
    Phi = kp.transform(Z)
    Kc = reference_centred_gram(Z, 6)
    # all non-null components kept: inner products of phi are the centred kernel
    np.testing.assert_allclose(Phi @ Phi.T, Kc, atol=1e-9 * np.abs(Kc).max())
    # training features are centred, uncorrelated, with the eigenvalues as variances
    np.testing.assert_allclose(Phi.mean(axis=0), 0, atol=1e-9)
    np.testing.assert_allclose(
        Phi.T @ Phi / 30, np.diag(kp.eigenvalues_), atol=1e-9 * kp.eigenvalues_[0]
    )
    assert np.all(kp.reconstruction_error(Z) < 1e-9 * kp.eigenvalues_[0] * 30)


def test_degree_one_is_linear_pca_of_sqrt_histograms() -> None:
    Z = histograms(200, seed=2)
    Phi = KernelPCA(KPCAConfig(degree=1, n_components=5)).fit(Z).transform(Z)
    S = sqrt_histograms(Z)
    Sc = S - S.mean(axis=0)
    _, _, Vt = np.linalg.svd(Sc, full_matrices=False)
    ref = Sc @ Vt[:5].T
    for i in range(5):  # equal up to the sign of each component
        assert min(np.abs(Phi[:, i] - ref[:, i]).max(), np.abs(Phi[:, i] + ref[:, i]).max()) < 1e-8


def test_new_points_project_consistently_with_training() -> None:
    Z = histograms(300, seed=3)
    kp = KernelPCA().fit(Z)
    Phi = kp.transform(Z)
    assert Phi.shape == (300, 23)
    # one row at a time gives the same answer as the batch; a 1-D histogram is accepted
    np.testing.assert_allclose(kp.transform(Z[7]), Phi[7:8], atol=1e-12)
    # scale invariance of the unit-sum normalisation
    np.testing.assert_allclose(kp.transform(5.0 * Z[:10]), Phi[:10], atol=1e-10)
    # far-away histograms are badly reconstructed compared with training ones
    far = np.zeros((5, 100))
    far[:, :3] = 1.0
    assert kp.reconstruction_error(far).min() > 2 * np.quantile(kp.reconstruction_error(Z), 0.99)


def test_basis_subsample_keeps_leading_subspace() -> None:
    Z = histograms(1200, seed=4)
    full = KernelPCA(KPCAConfig(n_components=5, max_basis=1200)).fit(Z)
    sub = KernelPCA(KPCAConfig(n_components=5, max_basis=300, seed=1)).fit(Z)
    assert sub.basis_.shape[0] == 300 and full.basis_.shape[0] == 1200
    a, b = full.transform(Z), sub.transform(Z)
    # the leading 3-D subspace of the full basis is reproduced by the subsampled one
    b1 = np.hstack([b, np.ones((len(b), 1))])
    for i in range(3):
        res = a[:, i] - b1 @ np.linalg.lstsq(b1, a[:, i], rcond=None)[0]
        r2 = 1 - res.var() / a[:, i].var()
        assert r2 > 0.97, (i, r2)


def test_retained_variance_picks_fewest_components() -> None:
    Z = histograms(150, seed=5)
    kp = KernelPCA(KPCAConfig(retained_variance=0.8)).fit(Z)
    cum = np.cumsum(kp.explained_variance_ratio_)
    assert cum[-1] >= 0.8 - 1e-12
    assert kp.n_components_ == 1 or cum[-2] < 0.8


def test_kernel_formula() -> None:
    Z = histograms(5, seed=6)
    S = sqrt_histograms(Z)
    K = bhattacharyya_kernel(S, S, 6)
    assert K.shape == (5, 5)
    np.testing.assert_allclose(np.diag(K), 1.0)
    np.testing.assert_allclose(K[0, 1], np.sum(np.sqrt(Z[0] * Z[1])) ** 6)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (np.ones((4, 99)), r"Z must be an array of shape \(_, 100\), got \(4, 99\)"),
        (np.ones((2, 4, 100)), r"Z must be an array of shape \(_, 100\), got \(2, 4, 100\)"),
        (-np.ones((3, 100)), r"Z \(3, 100\) must be non-negative"),
        (np.full((2, 100), np.nan), r"Z \(2, 100\) holds NaN"),
    ],
)
def test_bad_descriptors_rejected(bad: np.ndarray, match: str) -> None:
    kp = KernelPCA().fit(histograms(50))
    with pytest.raises(ShapeError, match=match):
        kp.transform(bad)


def test_fit_rejects_negative_and_unfitted_use() -> None:
    Z = histograms(20)
    Z[3, 5] = -0.1
    with pytest.raises(ShapeError, match="non-negative"):
        KernelPCA().fit(Z)
    with pytest.raises(NotFittedError):
        KernelPCA().transform(histograms(2))


def test_round_trip(tmp_path) -> None:
    Z = histograms(100, seed=7)
    kp = KernelPCA(KPCAConfig(n_components=7, max_basis=60)).fit(Z)
    np.savez(tmp_path / "k.npz", **kp.to_arrays("kpca."))
    with np.load(tmp_path / "k.npz", allow_pickle=False) as f:
        back = KernelPCA.from_arrays(dict(f), "kpca.")
    assert back.cfg == kp.cfg
    np.testing.assert_array_equal(back.transform(Z), kp.transform(Z))
    arrays = kp.to_arrays("kpca.")
    del arrays["kpca.alphas"]
    with pytest.raises(ModelError, match="kpca.alphas"):
        KernelPCA.from_arrays(arrays, "kpca.")


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="degree"):
        KPCAConfig(degree=0)
    with pytest.raises(ConfigError, match=r"kpca\.retained_variance"):
        build(KPCAConfig, {"retained_variance": 1.5}, "kpca")
    assert build(KPCAConfig, {"n_components": 30}, "kpca").n_components == 30
