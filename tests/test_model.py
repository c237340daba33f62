"""PoseModel: training from arrays, persistence, predict outputs."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from mocapcam.cli import main
from mocapcam.config import load_config
from mocapcam.errors import InputError, ModelError, ShapeError
from mocapcam.model import PoseModel
from mocapcam.synth import load_dataset
from mocapcam.train import train_from_descriptors


def _two_valued(n: int, rng: np.random.Generator):
    """Histograms on a 1-D manifold t in [0,1]; poses x = +-(t, 2t) (a mirror ambiguity)."""
    t = rng.uniform(0, 1, n)
    centres = np.linspace(0, 1, 20)
    Z = np.exp(-((t[:, None] - centres[None]) ** 2) / 0.01) + 1e-3
    Z /= Z.sum(1, keepdims=True)
    sign = rng.choice([-1.0, 1.0], n)
    X = sign[:, None] * np.stack([1 + t, 2 + 2 * t], 1)
    return Z, X, t


@pytest.fixture(scope="module")
def array_model(tmp_path_factory):
    rng = np.random.default_rng(0)
    Z, X, _ = _two_valued(1500, rng)
    path = tmp_path_factory.mktemp("arr") / "train.npz"
    np.savez(path, descriptors=Z, poses=X, pose_names=np.array(["a", "b"]))
    cfg = (
        load_config()
        .with_section("kpca", n_components=6, max_basis=500)
        .with_section("mixture", n_clusters=2, ridge=1e-3)
        .with_section("train", regressor="mixture")
    )
    return train_from_descriptors(path, cfg, seed=0), path


def test_refined_array_model_finds_both_branches(tmp_path):
    rng = np.random.default_rng(0)
    Z, X, _ = _two_valued(1500, rng)
    np.savez(tmp_path / "t.npz", descriptors=Z, poses=X)
    cfg = load_config().with_section("refine", alpha=1e-2, median_step=0.0)
    model = train_from_descriptors(tmp_path / "t.npz", cfg, seed=0)
    assert model.regressor.name == "refined"
    model.save(tmp_path / "m.npz")
    model = PoseModel.load(tmp_path / "m.npz")
    Zt, _, t = _two_valued(100, np.random.default_rng(1))
    both = 0
    for e, ti in zip(model.estimate_descriptors(Zt), t):
        top2 = e.density.means[:2]
        if (
            np.sign(top2[0, 0]) != np.sign(top2[1, 0])
            and np.abs(np.abs(top2[:, 0]) - (1 + ti)).max() < 0.25
        ):
            both += 1
            assert 0.25 < e.density.weights[0] < 0.75  # a 50/50 ambiguity stays 50/50
    assert both >= 0.8 * len(t)


def test_array_model_finds_both_branches(array_model):
    model, _ = array_model
    Z, _X, t = _two_valued(200, np.random.default_rng(1))
    est = model.estimate_descriptors(Z)
    both = 0
    for e, ti in zip(est, t):
        top2 = e.density.means[:2]
        assert e.density.weights[:2].sum() > 0.8
        # one mode on each branch, each near its true value
        if (
            np.sign(top2[0, 0]) != np.sign(top2[1, 0])
            and np.abs(np.abs(top2[:, 0]) - (1 + ti)).max() < 0.25
        ):
            both += 1
    assert both >= 0.8 * len(est)
    assert model.pose_names == ("a", "b")


def test_save_load_round_trip(array_model, tmp_path):
    model, _ = array_model
    model.save(tmp_path / "m.npz")
    again = PoseModel.load(tmp_path / "m.npz")
    Z, _, _ = _two_valued(20, np.random.default_rng(2))
    a, b = model.estimate_descriptors(Z), again.estimate_descriptors(Z)
    for ea, eb in zip(a, b):
        np.testing.assert_allclose(ea.density.means, eb.density.means)
        np.testing.assert_allclose(ea.density.weights, eb.density.weights)
        assert ea.presence == pytest.approx(eb.presence)
    assert not list(tmp_path.glob("*.tmp*"))


def test_load_errors(tmp_path, array_model):
    with pytest.raises(InputError, match="not found"):
        PoseModel.load(tmp_path / "none.npz")
    np.savez(tmp_path / "plain.npz", x=np.zeros(3))
    with pytest.raises(ModelError, match="not a mocapcam model"):
        PoseModel.load(tmp_path / "plain.npz")
    model, _ = array_model
    model.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as f:
        arrays = {k: f[k] for k in f.files}
    cut = {k: v for k, v in arrays.items() if k != "regressor.weights"}
    np.savez(tmp_path / "cut.npz", **cut)
    with pytest.raises(ModelError, match="missing array 'regressor.weights'"):
        PoseModel.load(tmp_path / "cut.npz")


def _resave(tmp_path, arrays, **changes):
    """A copy of a model file's arrays with some replaced (metadata: a dict of changes)."""
    out = dict(arrays)
    meta = json.loads(str(out["metadata"]))
    meta.update(changes.pop("metadata", {}))
    out["metadata"] = np.array(json.dumps(meta))
    out.update(changes)
    path = tmp_path / "bad.npz"
    np.savez(path, **out)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"metadata": {"format_version": 1}}, "wrong model version: format version 1"),
        ({"metadata": {"format": "other"}}, "not a mocapcam model"),
        ({"metadata": {"regressor": "magic"}}, "unknown regressor 'magic'"),
        ({"metadata": {"pose_names": ["a"]}}, "pose_names is 1, the regressor has 2"),
        ({"metadata": {"has_dynamics": "yes"}}, "'has_dynamics' must be a bool"),
        ({"regressor.noise": np.full((2, 2), np.nan)}, "'regressor.noise' holds NaN or inf"),
        ({"regressor.kpca.alphas": np.zeros((3, 3))}, "kernel PCA state: basis"),
        ({"regressor.coef": np.zeros((2, 2, 3))}, "shapes disagree"),
        ({"regressor.kpca.config": np.array("[1, 2]")}, "stored config does not fit"),
    ],
)
def test_load_validates_every_part(array_model, tmp_path, change, message):
    model, _ = array_model
    model.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as f:
        arrays = {k: f[k] for k in f.files}
    with pytest.raises(ModelError, match=message) as e:
        PoseModel.load(_resave(tmp_path, arrays, **change))
    assert "\n" not in str(e.value)
    assert str(tmp_path / "bad.npz") in str(e.value)


def test_metadata_must_be_a_json_object(array_model, tmp_path):
    model, _ = array_model
    model.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as f:
        arrays = {k: f[k] for k in f.files}
    arrays["metadata"] = np.array("[1, 2, 3]")
    np.savez(tmp_path / "list.npz", **arrays)
    with pytest.raises(ModelError, match="must be a JSON object"):
        PoseModel.load(tmp_path / "list.npz")


def test_regressors_follow_the_protocol(array_model):
    from mocapcam.model import REGRESSORS, PoseRegressor, regressor_class

    members = ("from_config", "fit", "estimate", "n_modes", "n_features", "pose_dim")
    for name in REGRESSORS:
        cls = regressor_class(name)
        assert cls.name == name
        assert all(hasattr(cls, m) for m in (*members, "to_arrays", "from_arrays"))
    model, _ = array_model
    assert isinstance(model.regressor, PoseRegressor)
    b = model.estimate_batch(_two_valued(5, np.random.default_rng(4))[0])
    assert b.weights.shape == (5, model.regressor.n_modes) and b.presence.shape == (5,)


def test_bad_training_arrays(tmp_path):
    cfg = load_config()
    p = tmp_path / "t.npz"
    np.savez(p, descriptors=-np.ones((10, 5)), poses=np.zeros((10, 2)))
    with pytest.raises(ShapeError, match="non-negative"):
        train_from_descriptors(p, cfg)
    np.savez(p, descriptors=np.ones((10, 5)), poses=np.zeros((9, 2)))
    with pytest.raises(ShapeError, match="poses"):
        train_from_descriptors(p, cfg)
    np.savez(p, descriptors=np.ones((10, 5)))
    with pytest.raises(InputError, match="poses"):
        train_from_descriptors(p, cfg)


def test_predict_command_on_descriptors(array_model, tmp_path):
    model, _ = array_model
    model.save(tmp_path / "m.npz")
    Z, _, _ = _two_valued(7, np.random.default_rng(3))
    np.savez(tmp_path / "q.npz", descriptors=Z)
    assert (
        main(
            [
                "predict",
                "--model",
                str(tmp_path / "m.npz"),
                "--descriptors",
                str(tmp_path / "q.npz"),
                "--out",
                str(tmp_path / "pred.npz"),
            ]
        )
        == 0
    )
    with np.load(tmp_path / "pred.npz") as f:
        assert f["hypotheses"].shape == (7, 4, 2)
        assert f["probabilities"].shape == (7, 4)
        assert np.all(np.diff(f["probabilities"], axis=1) <= 1e-12)  # sorted by probability
        assert f["presence"].shape == (7,)
        assert list(f["pose_names"]) == ["a", "b"]
        assert "joints" not in f.files


def test_predict_command_on_masks(small_dataset, tmp_path):
    """The bundled model on silhouettes of the unseen test characters, saved as PNG files."""
    ds = load_dataset(small_dataset / "test_a.npz")
    masks = ds.masks(slice(0, 5))
    folder = tmp_path / "masks"
    folder.mkdir()
    for i, m in enumerate(masks):
        big = cv2.resize(m, (m.shape[1] * 3, m.shape[0] * 3), interpolation=cv2.INTER_NEAREST)
        cv2.imwrite(str(folder / f"{i:03d}.png"), big)
    cv2.imwrite(str(folder / "999_empty.png"), np.zeros((50, 40), np.uint8))
    out = tmp_path / "pred.npz"
    assert main(["predict", "--input", str(folder), "--out", str(out), "-k", "3"]) == 0
    model = PoseModel.load()
    with np.load(out) as f:
        assert list(f["names"]) == [f"{i:03d}.png" for i in range(5)] + ["999_empty.png"]
        J = len(model.pose_space.joint_names)
        assert f["joints"].shape == (6, 3, J, 3)
        assert list(f["joint_names"]) == list(model.pose_space.joint_names)
        assert f["presence"][-1] == 0 and np.all(np.isnan(f["hypotheses"][-1]))
        assert f["presence"][:5].mean() > 0.6
        pel = list(f["joint_names"]).index(model.pose_space.pelvis)
        np.testing.assert_allclose(f["joints"][:5, :, pel], 0, atol=1e-6)  # pelvis-relative


def test_fragments_and_border_cuts_of_rendered_masks(small_dataset):
    from mocapcam.train import FRAGMENTS, border_cut_masks, fragment_masks

    masks = list(load_dataset(small_dataset / "test_a.npz").masks(slice(0, 10)))
    rng = np.random.default_rng(0)
    frags, kinds = fragment_masks(masks, rng)
    assert len(frags) >= 8 and set(kinds) <= set(FRAGMENTS)
    area = np.mean([np.count_nonzero(m) for m in masks])
    assert max(np.count_nonzero(f) for f in frags) < 0.75 * area
    cuts = border_cut_masks(masks, rng)
    assert len(cuts) == len(masks)
    for c, m in zip(cuts, masks):
        assert 0.6 * np.count_nonzero(m) < np.count_nonzero(c) <= np.count_nonzero(m)
