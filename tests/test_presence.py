"""Tests of mocapcam.presence (issue 10.5: the ROC of p(human) per source) and of the
out-of-distribution presence negatives of training."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mocapcam.model import PoseModel
from mocapcam.presence import auc, condition_groups, format_report
from mocapcam.train import ood_histograms


def test_auc_is_the_pairwise_definition() -> None:
    rng = np.random.default_rng(0)
    pos, neg = rng.normal(1, 1, 40), rng.normal(0, 1, 30)
    pos[:3] = neg[:3]  # ties count half
    direct = np.mean(pos[:, None] > neg[None]) + 0.5 * np.mean(pos[:, None] == neg[None])
    assert abs(auc(pos, neg) - direct) < 1e-12
    assert auc(np.array([2.0]), np.array([1.0])) == 1.0
    assert np.isnan(auc(np.zeros(0), neg))


def _person(h: int = 120, w: int = 160) -> np.ndarray:
    m = np.zeros((h, w), bool)
    m[20:100, 70:90] = True  # torso and legs
    m[10:22, 74:86] = True  # head
    m[30:36, 55:105] = True  # arms
    return m


def test_condition_groups_sorts_pipeline_masks_by_iou_with_the_truth() -> None:
    truth = np.stack([_person()] * 4)
    pipe = truth.copy()
    pipe[1, 60:] = False  # the legs lost: IoU ~0.6, ambiguous
    pipe[2, 40:] = False  # head and arms only: a fragment
    pipe[3] = False  # nothing detected
    clip = SimpleNamespace(
        truth=truth,
        pipeline=pipe,
        detected=np.array([True, True, True, False]),
        presence=np.ones(4, bool),
        visible=np.ones(4),
    )
    g = condition_groups(clip, np.random.default_rng(0), step=1)
    assert len(g["clean render"]) == 4
    assert len(g["pipeline: whole"]) == 1
    assert len(g["pipeline: ambiguous"]) == 1
    assert len(g["pipeline: fragment"]) == 1
    assert len(g["pipeline, cut by a border"]) == 1
    assert any(k.startswith("pipeline fragment:") for k in g)
    assert all(m.dtype == np.uint8 and m.max() == 255 for v in g.values() for m in v)


def test_ood_histograms_are_histograms() -> None:
    Z = ood_histograms(np.random.default_rng(0), 10, 100)
    assert Z.shape == (31, 100)
    np.testing.assert_allclose(Z.sum(axis=1), 1.0)
    np.testing.assert_allclose(Z[0], 0.01)


def test_report_formats_every_source() -> None:
    p = {k: np.array([0.9, 0.8]) for k in ("clean render", "pipeline: whole")}
    p["pipeline fragment: torso"] = np.array([0.1, 0.7])
    rep = {
        "threshold": 0.6,
        "conditions": {"a": p, "b": p},
        "held_out": ["b"],
        "blobs": np.array([0.0, 0.2]),
        "ood": np.array([0.1, 0.3]),
        "uniform": 0.1,
    }
    text = format_report(rep)
    assert "held out" in text and "uniform p = 0.100" in text
    assert text.count("all of the above") == 2


def test_bundled_model_gives_low_presence_to_histograms_no_silhouette_makes() -> None:
    model = PoseModel.load(None)
    Z = ood_histograms(np.random.default_rng(1), 30, model.descriptor_dim)
    p = model.estimate_batch(Z).presence
    assert p[0] < 0.5  # the uniform histogram (0.996 before the OOD negatives)
    assert np.mean(p >= 0.6) < 0.05
