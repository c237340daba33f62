"""mocapcam eval-directions: the suite's pieces (the full suite is a command, not a test)."""

from __future__ import annotations

from dataclasses import replace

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


def test_tilt_suite_is_main_under_a_tilted_camera() -> None:
    """The tilt suite (tuned on) shares main's directions, mocap clips and characters on
    purpose: it is main's walks seen by a camera tilted 15 degrees down (issue 10.2, cause
    1). So it shares no (direction, character) with the held-out suite either."""
    from mocapcam.directions import HELDOUT, SUITES, TILT

    assert SUITES["tilt"] is TILT
    for c in TILT:
        twin = next(m for m in SUITE if m.name == c.name.removesuffix("-tilt"))
        assert (c.directions, c.clips, c.character) == (twin.directions, twin.clips, twin.character)
        assert c.elevation == 15.0 and twin.elevation == 4.0
    held = {(d, c.character) for c in HELDOUT for d in c.directions}
    assert not {(d, c.character) for c in TILT for d in c.directions} & held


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


def test_fresh_suite_uses_nothing_the_other_suites_use() -> None:
    """The third suite (--suite fresh): at least 8 clips with towards, away, diagonals,
    sideways and turning walks; its directions, camera placements, characters and mocap
    clips appear in neither other suite, its characters in no configs/bodies split."""
    from mocapcam.bodies import load_bodies
    from mocapcam.directions import FRESH, FRESH_BODIES, HELDOUT, SUITES

    assert SUITES["fresh"] is FRESH and len(FRESH) >= 8
    others = (*SUITE, *HELDOUT)
    assert not {d for c in FRESH for d in c.directions} & {d for c in others for d in c.directions}
    assert not {s for c in FRESH for s in c.clips} & {s for c in others for s in c.clips}
    assert not {(c.elevation, c.distance) for c in FRESH} & {
        (c.elevation, c.distance) for c in others
    }
    names = {b.name for b in FRESH_BODIES}
    assert {c.character for c in FRESH} == names
    assert not names & {b.name for b in load_bodies()} and not names & {c.character for c in others}
    azimuths = [d for c in FRESH for d in c.directions]
    for lo, hi in ((60, 120), (-120, -60), (100, 160), (-160, -20), (-30, 30)):
        assert any(lo <= d <= hi for d in azimuths), (lo, hi)  # towards, away, diagonals, sideways
    assert any(c.bends for c in FRESH)  # turning


def test_bend_motion_turns_a_walk_through_the_angle() -> None:
    """A straight walk bent through 100 degrees: the pelvis heading and its direction of
    travel turn by 100 degrees over the clip, the path length is kept."""
    from mocapcam.config import DEFAULT_MOCAP
    from mocapcam.directions import bend_motion
    from mocapcam.motion import load_motion, resample

    space = PoseModel.load().pose_space
    m = resample(load_motion(DEFAULT_MOCAP / "dataset-1_walk_proud_001.bvh"), 30.0).slice(0, 120)
    b = bend_motion(m, 100.0, space.pelvis)
    pel = m.skeleton.names.index(space.pelvis)

    def travel(x):  # ground-plane direction of the pelvis over a second, degrees
        d = x[30:, pel] - x[:-30, pel]
        return np.degrees(np.unwrap(np.arctan2(d[:, 0], d[:, 2])))

    p0, p1 = m.joint_positions(), b.joint_positions()
    turned = travel(p1) - travel(p0)
    assert abs((turned[-1] - turned[0]) - 100.0 * 89 / 119) < 10.0  # frames 15 -> 104
    steps = lambda p: np.linalg.norm(np.diff(p[:, pel], axis=0), axis=1)
    np.testing.assert_allclose(steps(p1), steps(p0), atol=1e-6)


def test_fresh_clip_render_is_deterministic(tmp_path) -> None:
    """A fresh-suite clip (CMU walk retargeted and bent) renders the same twice."""
    from mocapcam.config import DEFAULT_MOCAP
    from mocapcam.directions import FRESH, _clip_path, _make_from_motions
    from mocapcam.synth import SynthVideoConfig

    space = PoseModel.load().pose_space
    clip = next(c for c in FRESH if c.bends)
    paths = [_clip_path(DEFAULT_MOCAP, s) for s in clip.clips[:1]]
    clip = replace(clip, clips=clip.clips[:1])
    cfg = SynthVideoConfig(
        character=clip.character, width=160, height=96, directions=clip.directions,
        start_empty=True, elevation=clip.elevation, distance=clip.distance, store_masks=False,
    )  # fmt: skip
    truths = []
    for k in range(2):
        mp4, npz = tmp_path / f"{k}.mp4", tmp_path / f"{k}.npz"
        _make_from_motions(clip, paths, mp4, npz, cfg, 5, space)
        truths.append(np.load(npz))
    assert truths[0]["presence"].sum() > 20
    assert (tmp_path / "0.mp4").read_bytes() == (tmp_path / "1.mp4").read_bytes()
    for key in ("channels", "presence", "visible_fraction", "pelvis_cam"):
        np.testing.assert_array_equal(truths[0][key], truths[1][key])


def test_means_over_tracker_seeds() -> None:
    """--seeds: the figures of the seeds' reports averaged per clip and overall; counts
    that agree stay counts; each seed's overall tracker flip % listed under the table."""
    from mocapcam.directions import mean_over_seeds

    def report(flip: float, jumps: int) -> dict:
        out = {"flips": round(flip / 10), "flip_pct": flip, "err_mm": 90.0, "err_sum": 900.0}
        out |= {"jumps": jumps, "stride_ratio": 0.9}
        row = {n: dict(out) for n in ("tracker", "fixed_lag", "smoothed", "top_mode")}
        rows = {"towards": {"frames": 12, "present": 10, "scored": 10, "switches": 2, **row}}
        return {
            "tracker": "t",
            "suite": "main",
            "folder": "f",
            "clips": rows,
            "overall": pooled(rows),
        }

    m = mean_over_seeds([report(10.0, 3), report(20.0, 4)])
    assert m["clips"]["towards"]["tracker"]["flip_pct"] == 15.0
    assert m["clips"]["towards"]["tracker"]["jumps"] == 3.5
    assert m["clips"]["towards"]["frames"] == 12 and isinstance(m["overall"]["passes"], int)
    assert m["per_seed"] == [10.0, 20.0]
    text = format_directions(m | {"seeds": [0, 1]})
    assert "per seed: 10.0 20.0" in text and "15.0" in text


def test_rates_suite_is_one_scene_per_clip_at_every_rate() -> None:
    """The rates suite (tuned on for the frame-rate question): each base clip at 24, 25,
    30, 50 and 60 fps with one render seed, so rates differ by the rate alone; none of its
    (direction, character) pairs or render seeds is held out's, fresh's or main's."""
    from mocapcam.directions import FRESH, HELDOUT, RATES, SUITES

    rates = SUITES["rates"]
    assert RATES == (24.0, 25.0, 30.0, 50.0, 60.0)
    base = {c.name.split("@")[0] for c in rates}
    for name in base:
        same = [c for c in rates if c.name.split("@")[0] == name]
        assert sorted(c.fps for c in same) == list(RATES)
        assert len({(c.seed, c.directions, c.clips, c.character) for c in same}) == 1
        assert all(c.name == f"{name}@{c.fps:g}" for c in same)
    pairs = {(d, c.character) for c in rates for d in c.directions}
    for other in (SUITE, HELDOUT, FRESH):
        assert not pairs & {(d, c.character) for c in other for d in c.directions}
    assert min(c.seed for c in rates) >= len(max(SUITES.values(), key=len))
    assert all(c.fps == 30.0 for s in ("main", "tilt", "heldout", "fresh") for c in SUITES[s])


def test_rate_table_counts_jumps_per_minute_and_at_one_speed() -> None:
    """by_rate pools each rate's clips; jumps per minute of scored time, and `fast`
    jumps (> 200 mm per 30 fps frame: the same speed at every rate)."""
    from mocapcam.directions import DirectionClip, by_rate, format_rates

    def row(fps: float, scored: int, jumps: int, fast: int) -> dict:
        out = {"flips": 0, "flip_pct": 0.0, "err_mm": 90.0, "err_sum": 90.0 * scored}
        out |= {"jumps": jumps, "fast": fast, "stride_ratio": 0.9}
        r = {n: dict(out) for n in ("tracker", "fixed_lag", "smoothed", "top_mode")}
        base = {"frames": scored, "present": scored, "scored": scored, "switches": 2}
        return base | {"fps": fps, "seconds": scored / fps, **r}

    suite = (
        DirectionClip("a@30", (0.0,), ("x",), "gus", fps=30.0),
        DirectionClip("a@60", (0.0,), ("x",), "gus", fps=60.0),
    )
    rows = {"a@30": row(30.0, 600, 2, 2), "a@60": row(60.0, 1200, 2, 6)}
    r = by_rate(rows, suite)
    assert list(r) == ["30", "60"] and r["60"]["passes"] == 1
    assert r["30"]["tracker"]["jumps_per_min"] == 6.0  # 2 in 20 s
    assert r["60"]["tracker"]["jumps_per_min"] == 6.0 and r["60"]["tracker"]["fast_per_min"] == 18.0
    text = format_rates(r)
    assert "60 fps" in text and "fast/min" in text and "18.0" in text
