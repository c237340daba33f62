"""mocapcam eval-directions: the suite's pieces (the full suite is a command, not a test)."""

from __future__ import annotations

import numpy as np

from mocapcam.containers import PoseDensity, PoseEstimate, Silhouette
from mocapcam.directions import (
    SUITE,
    Observations,
    format_directions,
    heading_error_deg,
    load_observations,
    load_tracker_module,
    pooled,
    save_observations,
)
from mocapcam.model import PoseModel


def test_suite_covers_eight_directions_and_a_turn() -> None:
    dirs = {d for c in SUITE if len(c.directions) == 1 for d in c.directions}
    assert {90.0, -90.0, 45.0, 135.0, -45.0, -135.0, 0.0, 180.0} <= dirs
    assert any("walk-left" in s for c in SUITE for s in c.clips)
    assert {c.character for c in SUITE} == {"gus", "hana"}  # test characters
    assert all("proud" in s for c in SUITE for s in c.clips)  # held out of training


def test_observations_round_trip(tmp_path) -> None:
    rng = np.random.default_rng(0)
    est = [
        PoseEstimate(
            PoseDensity(np.array([0.7, 0.3]), rng.normal(size=(2, 6)), np.ones((2, 6))),
            0.9,
            np.zeros(0),
        ),
        None,
        PoseEstimate(
            PoseDensity(np.array([1.0]), rng.normal(size=(1, 6)), np.ones((1, 6))), 0.4, np.zeros(0)
        ),
    ]
    sil = [
        Silhouette(
            np.zeros((180, 320), np.uint8),
            0.5,
            np.zeros((0, 2), np.float32),
            (10, 20, 30, 90),
            True,
        ),
        None,
        None,
    ]
    save_observations(Observations(est, sil), tmp_path / "o.npz", "k1")
    assert load_observations(tmp_path / "o.npz", "other") is None
    back = load_observations(tmp_path / "o.npz", "k1")
    assert back is not None and back.estimates[1] is None and back.silhouettes[2] is None
    np.testing.assert_allclose(back.estimates[0].density.means, est[0].density.means)
    np.testing.assert_allclose(back.estimates[2].density.weights, [1.0])
    assert back.estimates[2].presence == 0.4
    s = back.silhouettes[0]
    assert s.bbox == (10, 20, 30, 90) and s.mask.shape == (180, 320) and s.scale == 0.5


def test_heading_error_of_a_twin_is_large_and_the_old_tracker_loads() -> None:
    space = PoseModel.load().pose_space
    x = np.load(PoseModel.load.__globals__["BUNDLED_MODEL"].parent / "demo_truth.npz")["x"]
    x = x[np.isfinite(x[:, 0])][::20].astype(float)
    assert np.all(heading_error_deg(space, x, x) < 1e-6)
    tw = heading_error_deg(space, space.twin(x), x)
    # the twin's heading is pi - heading: its error is |pi - 2 heading| (wrapped); small for
    # the demo's sideways walker, 180 degrees facing the camera
    h = space.heading(x)
    np.testing.assert_allclose(
        tw, np.degrees(np.abs(np.angle(np.exp(1j * (np.pi - 2 * h))))), atol=1e-6
    )
    assert load_tracker_module(None).CondensationTracker is not None


def test_table_formats() -> None:
    row = {
        "tracker": {
            "flips": 1,
            "flip_pct": 10.0,
            "err_mm": 90.0,
            "err_sum": 900.0,
            "jumps": 0,
            "stride_ratio": 0.9,
        }
    }
    row["smoothed"] = dict(row["tracker"])
    row["fixed_lag"] = dict(row["tracker"], flips=0, flip_pct=0.0)
    row["top_mode"] = dict(row["tracker"], flips=5, flip_pct=50.0)
    rows = {"towards": {"frames": 12, "present": 10, "scored": 10, "switches": 2, **row}}
    rep = {"tracker": "t", "folder": "f", "clips": rows, "overall": pooled(rows)}
    text = format_directions(rep)
    assert "towards" in text and "overall" in text and "lag" in text
    assert rep["overall"]["top_mode"]["flip_pct"] == 50.0
    assert rep["overall"]["fixed_lag"]["flip_pct"] == 0.0
    assert rep["overall"]["tracker"]["stride_ratio"] == 0.9


def test_suites_are_disjoint_in_what_they_hold_out() -> None:
    """The held-out suite shares no (direction, character) with the main one and uses the
    holdout characters, other camera heights, a running clip (contract 4)."""
    from mocapcam.directions import HELDOUT, SUITE, SUITES

    assert SUITES["main"] is SUITE and SUITES["heldout"] is HELDOUT
    main = {(d, c.character) for c in SUITE for d in c.directions}
    held = {(d, c.character) for c in HELDOUT for d in c.directions}
    assert not main & held
    assert {c.character for c in HELDOUT} == {"olga", "pete"}
    assert any("run" in s for c in HELDOUT for s in c.clips)
    assert any(c.elevation != 4.0 for c in HELDOUT)


def test_observation_key_follows_what_the_observations_depend_on(tmp_path) -> None:
    """The cache key changes with the background's configuration, not with the tracker's,
    the training sections or a disabled [synthesis] section."""
    from mocapcam.config import load_config
    from mocapcam.directions import _observation_key

    mp4 = tmp_path / "clip.mp4"
    mp4.write_bytes(b"x")
    cfg = load_config(None)
    key = _observation_key(None, cfg, mp4)
    for same in (
        cfg.with_section("tracker", heading_kappa=9.0),
        cfg.with_section("train", seed=7),
        cfg.with_section("synthesis", iou_gain=1.0),
    ):
        assert _observation_key(None, same, mp4) == key
    for other in (
        cfg.with_section("background", min_difference=19.0),
        cfg.with_section("synthesis", enabled=True),
    ):
        assert _observation_key(None, other, mp4) != key


def test_observe_primes_the_background_like_run_video(monkeypatch) -> None:
    """eval-directions observes a clip as `mocapcam run video` runs it: primed first."""
    from mocapcam import directions
    from mocapcam.commands import DEMO_VIDEO
    from mocapcam.config import load_config
    from mocapcam.pipeline import Pipeline

    primed = []
    orig = Pipeline.prime
    monkeypatch.setattr(Pipeline, "prime", lambda self, src: primed.append(1) or orig(self, src))
    obs = directions.observe(DEMO_VIDEO, PoseModel.load(), load_config(None), 5)
    assert primed == [1] and len(obs.estimates) == 5
