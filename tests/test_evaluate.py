"""`mocapcam eval` and `mocapcam eval-track` end to end (small data, bundled demo)."""

from __future__ import annotations

import numpy as np

from mocapcam.commands import DEMO_TRUTH, DEMO_VIDEO
from mocapcam.config import load_config
from mocapcam.evaluate import (
    calibration,
    dataset_splits,
    evaluate_model,
    evaluate_tracking,
    format_table,
    format_tracking,
)


def test_calibration_of_perfect_and_overconfident_probabilities():
    rng = np.random.default_rng(0)
    n = 4000
    p = rng.uniform(0.1, 1.0, n)
    correct_first = rng.uniform(size=n) < p  # mode 0 is right with probability p
    W = np.stack([p, 1 - p], 1)
    best = np.where(correct_first, 0, 1)
    assert calibration(W, best)["ece"] < 0.05
    over = np.stack([np.full(n, 0.95), np.full(n, 0.05)], 1)
    assert calibration(over, best)["ece"] > 0.2


def test_eval_table_on_a_small_dataset(small_model_path, small_dataset, small_config):
    report = evaluate_model(
        small_model_path, small_dataset, small_config, seed=0, ablations=False, progress=False
    )
    methods = report["methods"]
    assert {"nearest neighbour", "4 nearest neighbours", "ridge on phi(z)", "kernel ridge"} <= set(
        methods
    )
    assert any("paper mixture" in m for m in methods) and any("refined" in m for m in methods)
    labels = set(dataset_splits(small_dataset).values())
    assert {"A", "B", "C"} <= labels
    for per in methods.values():
        assert set(per) == labels  # every test set of the dataset
        for r in per.values():
            assert 0 <= r["rms_best"] <= r["rms_top"] + 1e-9
            assert r["mm_best"] <= r["mm_top"] + 1e-9
    nn = methods["nearest neighbour"]["C"]  # C is a subset of train: NN finds itself
    assert nn["rms_top"] < 1e-6
    assert abs(nn["stride_top"] - 1.0) < 1e-6  # its feet as far apart as the truth's
    assert nn["order_top"] == 100.0  # and the same foot ahead
    assert all(0.0 <= r["order_top"] <= 100.0 for per in methods.values() for r in per.values())
    assert all(0.0 < r["stride_top"] < 3.0 for per in methods.values() for r in per.values())
    text = format_table(report)
    assert "paper (its own data)" in text and "kernel ridge" in text and "stride" in text
    pr = report["presence"]
    assert 0.0 <= pr["auc"] <= 1.0 and 0.0 <= pr["tpr_at_fpr5"] <= 1.0
    assert {"whole", "cut by a border", "non-human blobs"} <= set(pr["mean_presence"])
    assert "presence p(human)" in text and "small sets" in text
    small = report["small_sets"]["sets"]
    assert set(small) == labels
    assert all("refined, 10.6 config" in res for res in small.values())
    assert "point answer's fallback: " + report["small_sets"]["fallback_chosen"] in text
    for res in small.values():
        for top, best in res.values():
            assert 0 <= best <= top + 1e-9


def test_eval_track_on_the_demo(tmp_path):
    r = evaluate_tracking(
        DEMO_VIDEO, DEMO_TRUTH, None, load_config(), seed=0, out_prefix=tmp_path / "et"
    )
    assert r["frames"] == 360 and r["false_detections_while_absent"] == 0
    assert r["tracked_while_present"] > 0.7 * r["present"]
    # the smoothed trajectory is the steady one; the causal tracker may hop between a pose and
    # its depth-mirror twin (they share the silhouette) until the evidence arrives
    assert r["smoothed"]["mode_flips"] <= r["top_mode"]["mode_flips"]
    assert r["tracker"]["mode_flips"] <= 3 * max(r["top_mode"]["mode_flips"], 2)
    assert all(s is not None for s in r["switch_on_frames"])
    assert (tmp_path / "et.csv").stat().st_size > 1000 and (
        tmp_path / "et.png"
    ).stat().st_size > 1000
    rows = (tmp_path / "et.csv").read_text().splitlines()
    assert len(rows) == 361 and rows[0].startswith("frame,present,tracked")
    assert "tracker" in format_tracking(r)
