from __future__ import annotations

from mocapcam.config import load_config
from mocapcam.gap import format_gap, variant_config


def test_variants_differ_only_in_the_training_data() -> None:
    cfg = load_config()
    before = variant_config(cfg, "before", 500, ["alex", "gus"]).synth
    after = variant_config(cfg, "after", 500, ["alex", "gus"]).synth
    assert not before.augment.enabled and after.augment.enabled
    assert before.train_camera == before.camera and after.train_camera != after.camera
    assert before.body_girth_jitter == 0 and after.body_girth_jitter > 0
    for s in (before, after):
        assert s.max_train == 500 and s.characters == ("alex", "gus")
        assert s.max_test_a == s.max_test_d == s.max_test_e == 0 and s.cross_corpus_dir == ""
        assert s.camera == cfg.synth.camera and s.frame_step == cfg.synth.frame_step


def test_gap_table() -> None:
    def r(mm: float, deg: float) -> dict:
        return {"n": 10, "mm_top": mm, "mm_best": mm - 10, "rms_top": deg, "rms_best": deg - 2}

    rep = {"max_train": 500, "characters": ["gus"]}
    rep["before"] = {
        "scores": {"frames": 12, "stage_missed": 2, "clean": r(100, 20), "pipeline": r(130, 26)}
    }
    rep["after"] = {
        "scores": {"frames": 12, "stage_missed": 2, "clean": r(101, 20), "pipeline": r(110, 22)}
    }
    lines = format_gap(rep).splitlines()
    assert len(lines) == 2 + 2 * 3
    assert lines[4].split()[-2:] == ["30.0", "6.00"] and lines[7].split()[-2:] == ["9.0", "2.00"]
