"""Tests of mocapcam.background on synthetic frames with known masks (and the real clip)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import ROOT, VIDEO

from mocapcam.background import BackgroundConfig, BackgroundSubtractor
from mocapcam.conditions import evaluate_background, mask_iou, silhouette_full_mask
from mocapcam.config import build
from mocapcam.errors import ConfigError, InputError, ShapeError

H, W = 240, 426


def _background(rng: np.random.Generator, h: int = H, w: int = W) -> np.ndarray:
    """A textured static scene: smooth colour blobs + a gradient + fine texture, BGR uint8."""
    low = rng.uniform(60, 200, (h // 16 + 1, w // 16 + 1, 3)).astype(np.float32)
    img = cv2.resize(low, (w, h), interpolation=cv2.INTER_CUBIC)
    img += np.linspace(-20, 20, w, dtype=np.float32)[None, :, None]
    img += rng.normal(0, 6, (h, w, 3)).astype(np.float32)
    img[int(h * 0.7) :] *= 0.6  # a darker floor
    return np.clip(img, 0, 255).astype(np.uint8)


def _person_mask(cx: float, phase: float, h: int = H, w: int = W) -> np.ndarray:
    """A person-shaped union of ellipses (head, torso, swinging legs and arms); bool (h, w)."""
    m = np.zeros((h, w), np.uint8)
    s = h / 240.0
    top = 40 * s

    def ell(x: float, y: float, a: float, b: float, ang: float = 0.0) -> None:
        cv2.ellipse(m, (round(x), round(y)), (max(1, int(a)), max(1, int(b))), ang, 0, 360, 1, -1)

    ell(cx, top + 12 * s, 9 * s, 11 * s)  # head
    ell(cx, top + 55 * s, 15 * s, 32 * s)  # torso
    swing = 18 * np.sin(phase)
    for sign in (1, -1):
        ell(
            cx + sign * np.sin(np.radians(swing)) * 30 * s,
            top + 118 * s,
            7 * s,
            36 * s,
            -sign * swing,
        )  # leg
        ell(
            cx + sign * np.sin(np.radians(swing)) * 16 * s,
            top + 55 * s,
            5 * s,
            26 * s,
            sign * swing,
        )  # arm
    return m.astype(bool)


def synth_sequence(seed: int = 0, h: int = H, w: int = W):
    """(frames list of (h, w, 3) uint8, truth (T, h, w) bool, presence (T,) bool).

    30 empty frames, walk in from the left (60), stand still (60), walk on and out (70),
    30 empty frames; a person with mildly textured clothes, sensor noise sigma 3.
    """
    rng = np.random.default_rng(seed)
    bg = _background(rng, h, w)
    cloth = np.clip(rng.normal([40, 60, 150], 8, (h, w, 3)), 0, 255).astype(np.uint8)
    xs = np.concatenate(
        [
            np.full(30, -100.0),
            np.linspace(-20, w * 0.45, 60),
            np.full(60, w * 0.45),
            np.linspace(w * 0.45, w + 60, 70),
            np.full(30, -100.0),
        ]
    )
    frames, truth = [], []
    for t, x in enumerate(xs):
        m = _person_mask(x, 0.35 * t, h, w) if x > -90 else np.zeros((h, w), bool)
        img = np.where(m[:, :, None], cloth, bg).astype(np.float32)
        img += rng.normal(0, 3, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        truth.append(m)
    truth = np.stack(truth)
    # present = any person pixel in view (as in `mocapcam synth-video` truth files): a
    # frame with a sliver of the person at the border is not a false positive if found
    presence = truth.reshape(len(truth), -1).any(1)
    return frames, truth, presence


@pytest.fixture(scope="module")
def seq():
    return synth_sequence(0)


def test_synthetic_iou_and_false_positives(seq) -> None:
    frames, truth, presence = seq
    for method in ("mog2", "knn"):
        r = evaluate_background(frames, truth, presence, BackgroundConfig(method=method))
        assert r["mean_iou"] >= 0.9, (method, r)
        assert r["false_positive_rate"] == 0.0, (method, r)
        assert r["miss_rate"] <= 0.05, (method, r)


def test_full_res_refinement_improves_boundary(seq) -> None:
    """The guided-filter boundary refinement beats the upsampled processing-scale mask
    (without the rim test, which tightens the latter); on these razor-sharp edges with no
    codec the rim test costs the refined mask little (0.926 -> 0.922)."""
    frames, truth, presence = seq

    def iou(**kw):
        return evaluate_background(frames, truth, presence, BackgroundConfig(**kw))

    r = {refine: iou(process_width=213, refine=refine, rim_ratio=0.0) for refine in (False, True)}
    assert r[True]["mean_iou"] > r[False]["mean_iou"] + 0.02, r
    assert r[True]["false_positive_rate"] == 0.0
    rim = iou(process_width=213, refine=True)
    assert rim["mean_iou"] > r[True]["mean_iou"] - 0.005 and rim["false_positive_rate"] == 0.0


def test_bridge_joins_parts_but_not_concavities() -> None:
    """The bridging closing joins a limb cut across (two parts) but does not fill the gap
    between the legs of one part (which a plain closing of the same size does)."""
    sub = BackgroundSubtractor(BackgroundConfig(close_kernel=0, bridge_kernel=9))
    cut = np.zeros((60, 40), np.uint8)
    cut[5:30, 15:25] = 255  # body
    cut[34:55, 15:25] = 255  # foot, 4 px below
    joined = sub._bridge(cut)
    assert cv2.connectedComponents(joined)[0] == 2  # background + one part
    assert joined[30:34, 17:23].all() and not joined[:, :12].any()
    legs = np.zeros((60, 40), np.uint8)
    legs[5:30, 12:28] = 255  # hips
    legs[30:55, 12:17] = 255  # two legs 6 px apart
    legs[30:55, 23:28] = 255
    np.testing.assert_array_equal(sub._bridge(legs), legs)
    closed = cv2.morphologyEx(
        legs, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9))
    )
    assert closed[35:55, 17:23].any()  # what the plain closing would have filled


def test_still_person_not_absorbed(seq) -> None:
    """During the 60 still frames the silhouette must stay (selective update)."""
    frames, truth, _ = seq
    sub = BackgroundSubtractor(BackgroundConfig(history=100))  # fast learning elsewhere
    ious = []
    for t, f in enumerate(frames):
        sil = sub.apply(f)
        if 90 <= t < 150:
            ious.append(mask_iou(silhouette_full_mask(sil, truth.shape[1:]), truth[t]))
    assert min(ious) > 0.85, min(ious)
    # without the selective update (factor 1) the still person fades into the background
    # (one threshold: the hysteresis would keep the fading person's remains a while longer)
    cfg = BackgroundConfig(history=100, person_learning_factor=1.0, weak_ratio=0.0)
    sub = BackgroundSubtractor(cfg)
    late = []
    for t, f in enumerate(frames[:150]):
        sil = sub.apply(f)
        if t >= 140:
            late.append(mask_iou(silhouette_full_mask(sil, truth.shape[1:]), truth[t]))
    assert np.mean(late) < min(ious) - 0.1


@pytest.mark.parametrize("refine", [False, True])
def test_silhouette_fields(seq, refine) -> None:
    frames, truth, _ = seq
    sub = BackgroundSubtractor(BackgroundConfig(process_width=213, refine=refine))
    for f in frames[:120]:
        sil = sub.apply(f)
    assert sil.present
    # unrefined: the processing-scale mask; refined: the full-frame mask (scale 1)
    shape, scale = ((H, W), 1.0) if refine else ((120, 213), 213 / W)
    assert sil.mask.shape == shape and sil.mask.dtype == np.uint8
    assert set(np.unique(sil.mask)) <= {0, 255}
    assert sil.scale == pytest.approx(scale)
    if refine:  # contour and bbox come from the refined full-res mask itself
        ys, xs = np.nonzero(sil.mask)
        assert sil.bbox == (xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1)
        inside = np.zeros((H, W), np.uint8)
        cv2.fillPoly(inside, [sil.contour.round().astype(np.int32)], 255)
        assert mask_iou(inside > 0, sil.mask > 0) > 0.97
    assert sil.contour.dtype == np.float32 and sil.contour.shape[1] == 2
    ys, xs = np.nonzero(truth[119])
    x, y, bw, bh = sil.bbox
    # bbox and contour in full-frame coordinates, close to the truth's
    assert abs(x - xs.min()) <= 4 and abs(y - ys.min()) <= 4
    assert abs(x + bw - xs.max() - 1) <= 4 and abs(y + bh - ys.max() - 1) <= 4
    assert sil.contour[:, 0].min() >= x - 1 and sil.contour[:, 0].max() <= x + bw
    assert sil.contour[:, 1].min() >= y - 1 and sil.contour[:, 1].max() <= y + bh


def test_empty_frames_absent(seq) -> None:
    frames, _, _ = seq
    sub = BackgroundSubtractor()
    sils = [sub.apply(f) for f in frames[:30]]
    assert not any(s.present for s in sils)
    s = sils[-1]
    assert s.contour.shape == (0, 2) and s.bbox == (0, 0, 0, 0) and not s.mask.any()
    assert s.mask.shape == (H, W) and s.scale == 1.0  # refined: full-frame masks throughout


def test_all_foreground_frame_is_not_a_person(seq) -> None:
    frames, _, _ = seq
    sub = BackgroundSubtractor()
    for f in frames[:30]:
        sub.apply(f)
    flash = np.full_like(frames[0], 255)  # a light change: everything differs
    assert not sub.apply(flash).present
    inv = 255 - frames[0]
    assert not sub.apply(inv).present


@pytest.mark.parametrize(
    "bad, err",
    [
        (np.zeros((H, W), np.uint8), ShapeError),  # grayscale
        (np.zeros((H, W, 4), np.uint8), ShapeError),  # BGRA
        (np.zeros((H, W, 3), np.float32), ShapeError),  # float
        ([[0, 0, 0]], ShapeError),  # not an array
        (np.zeros((H + 2, W, 3), np.uint8), InputError),  # size change mid-stream
    ],
)
def test_wrong_frames(bad, err) -> None:
    sub = BackgroundSubtractor()
    sub.apply(np.zeros((H, W, 3), np.uint8))
    with pytest.raises(err) as e:
        sub.apply(bad)
    assert "\n" not in str(e.value)


def test_reset_allows_new_size() -> None:
    sub = BackgroundSubtractor()
    sub.apply(np.zeros((H, W, 3), np.uint8))
    sub.reset()
    assert not sub.apply(np.zeros((100, 200, 3), np.uint8)).present


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="process_width"):
        BackgroundConfig(process_width=8)
    with pytest.raises(ConfigError, match="max_area_fraction"):
        BackgroundConfig(min_area_fraction=0.5, max_area_fraction=0.4)
    with pytest.raises(ConfigError, match="close_kernel"):
        BackgroundConfig(close_kernel=4)  # even kernels shift the mask
    with pytest.raises(ConfigError, match="bridge_kernel"):
        BackgroundConfig(bridge_kernel=6)
    with pytest.raises(ConfigError, match="refine_threshold"):
        BackgroundConfig(refine_threshold=1.0)
    with pytest.raises(ConfigError, match="refine_radius"):
        BackgroundConfig(refine_radius=-1)
    with pytest.raises(ConfigError, match="refine_eps"):
        BackgroundConfig(refine_eps=0.0)
    with pytest.raises(ConfigError, match="method"):
        build(BackgroundConfig, {"method": "median"}, "background")
    with pytest.raises(ConfigError, match="unknown key"):
        build(BackgroundConfig, {"lr": 0.1}, "background")


def test_evaluate_checks_shapes(seq) -> None:
    frames, truth, presence = seq
    with pytest.raises(ShapeError, match="presence"):
        evaluate_background(frames, truth, presence[:-1])
    with pytest.raises(InputError, match="frames"):
        evaluate_background(frames[:10], truth, presence)


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_real_video_finds_the_walker() -> None:
    """The real clip: empty first frames, then a person-sized silhouette most of the time."""
    cap = cv2.VideoCapture(str(VIDEO))
    sub = BackgroundSubtractor()
    present, heights = [], []
    for t in range(160):
        ok, f = cap.read()
        if not ok:
            break
        sil = sub.apply(f)
        present.append(sil.present)
        heights.append(sil.bbox[3])
    cap.release()
    assert not any(present[:5])
    # she is fully in view from about frame 60 on, roughly 240 px tall at 720p
    assert np.mean(present[60:160]) > 0.9
    assert np.median(np.asarray(heights[60:160])) > 180


def _ghost_run(cfg: BackgroundConfig) -> tuple[list[float], list[bool]]:
    rng = np.random.default_rng(3)
    bg = _background(rng)
    cloth = np.clip(rng.normal([40, 60, 150], 8, (H, W, 3)), 0, 255).astype(np.uint8)
    xs = np.concatenate(
        [np.full(40, W * 0.3), np.linspace(W * 0.3, W + 60, 60), np.full(80, -100.0)]
    )
    sub = BackgroundSubtractor(cfg)
    walking, late = [], []
    for t, x in enumerate(xs):
        m = _person_mask(x, 0.35 * t) if x > -90 else np.zeros((H, W), bool)
        img = np.where(m[:, :, None], cloth, bg).astype(np.float32) + rng.normal(0, 3, (H, W, 3))
        sil = sub.apply(np.clip(img, 0, 255).astype(np.uint8))
        if 55 <= t < 85:
            walking.append(mask_iou(silhouette_full_mask(sil, (H, W)), m))
        if t >= 130:
            late.append(sil.present)
    return walking, late


def test_person_in_first_frame_leaves_no_ghost() -> None:
    """A person in view from frame 0 is learned as background; when they walk away the
    'ghost' they leave must not be taken for the person (nor frozen into the scene)."""
    walking, late = _ghost_run(BackgroundConfig(learning_rate=0.002))
    assert np.mean(walking) > 0.8, np.round(walking, 2)
    assert not any(late)
    # without the ghost check the frozen ghost is still "a person" long after she left
    _, late = _ghost_run(BackgroundConfig(learning_rate=0.002, ghost_ratio=0.0))
    assert all(late)


DEMO = ROOT / "mocapcam" / "data" / "demo.mp4"
DEMO_TRUTH = ROOT / "mocapcam" / "data" / "demo_truth.npz"


def _demo_ready() -> bool:
    return DEMO.exists() and DEMO_TRUTH.exists() and DEMO.stat().st_size > 10_000


@pytest.mark.skipif(not _demo_ready(), reason="no demo clip (or it is being regenerated)")
def test_demo_clip_against_truth() -> None:
    """The `mocapcam synth-video` demo clip (rendered person, known masks)."""
    with np.load(DEMO_TRUTH, allow_pickle=False) as z:
        if "masks" not in z.files:
            pytest.skip("demo truth without masks")
        r = evaluate_background(
            DEMO,
            z["masks"],
            z["presence"],
            BackgroundConfig(),
            mask_shape=tuple(z["mask_shape"]),
            visible_fraction=z["visible_fraction"],
        )
    assert r["false_positive_rate"] == 0.0, r
    assert r["mean_iou_full_view"] >= 0.93, r
    assert r["mean_iou"] >= 0.9, r


@pytest.mark.parametrize(
    "cfg",
    [
        # the shadow removal's legs' reach (from the top of the blob's bottom band) and
        # shadow ratio see the crop's edge: exactness is claimed without it
        BackgroundConfig(shadow_removal=False),
        BackgroundConfig(method="mog2", shadow_removal=False),
        BackgroundConfig(
            person_learning_factor=0.3, fill_holes="all", process_width=213, shadow_removal=False
        ),
        BackgroundConfig(
            method="mog2",
            ghost_ratio=0.0,
            protect_dilate=0,
            open_kernel=0,
            update_every=1,
            shadow_removal=False,
        ),
    ],
)  # not KNN: OpenCV's KNN draws from cv::theRNG, so two KNN runs differ anyway
def test_crop_processing_matches_whole_image(seq, cfg, monkeypatch) -> None:
    """Components, ghost check, hole filling and the selective update run on a crop around
    the foreground; with a crop margin that covers the whole image they must agree exactly
    (the walker enters and leaves at the image borders, where crops are clipped)."""
    import mocapcam.background as bgmod

    frames, _, _ = seq
    crop = BackgroundSubtractor(cfg)
    got = [crop.apply(f) for f in frames]
    monkeypatch.setattr(bgmod, "_PAD", 10**6)
    whole = BackgroundSubtractor(cfg)
    for t, (f, a) in enumerate(zip(frames, got)):
        b = whole.apply(f)
        assert a.present == b.present and a.bbox == b.bbox, t
        np.testing.assert_array_equal(a.mask, b.mask)
        np.testing.assert_array_equal(a.contour, b.contour)
    assert sum(s.present for s in got) > 100


# ---------------------------------------------------------------- issue 10.1: conditions
def _plain_scene(h: int = H, w: int = W) -> np.ndarray:
    """A plain light grey wall over a darker brownish floor (from row 0.75 h), BGR float."""
    img = np.zeros((h, w, 3), np.float32)
    img[:] = (176, 178, 180)
    img[int(0.75 * h) :] = (70, 90, 110)
    return img


def _same_hue_frames(shadow: bool, seed: int = 0, shadow_dx: float = 45.0):
    """Empty frames, then a person in clothes of the wall's hue 15-40% darker (the lit core
    and the darker rim of each body part) walking across; with `shadow`, a soft cast
    shadow (floor 50% darker) beside the feet (its centre `shadow_dx` pixels to the
    right of the person's: 0 = under the person, between the legs too). Returns (frames,
    person masks, shadow masks)."""
    rng = np.random.default_rng(seed)
    bg = _plain_scene()
    frames, people, shadows = [], [], []
    for t, x in enumerate([-100.0] * 25 + list(np.linspace(60, W - 60, 50))):
        img = bg.copy()
        m = _person_mask(x, 0.35 * t) if x > -90 else np.zeros((H, W), bool)
        s = np.zeros((H, W), np.uint8)
        if shadow and m.any():
            foot = int(np.flatnonzero(m.any(1))[-1])
            cv2.ellipse(s, (round(x + shadow_dx), foot - 4), (55, 7), -8, 0, 360, 255, -1)
            s[m] = 0
            a = cv2.GaussianBlur(s, (0, 0), 1.5).astype(np.float32)[..., None] / 255.0
            img *= 1.0 - 0.5 * a
        core = cv2.erode(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        img[m] = bg[m] * 0.62
        img[core] = bg[core] * 0.85
        img += rng.normal(0, 2.0, img.shape).astype(np.float32)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        people.append(m)
        shadows.append((s > 127) & ~m)
    return frames, people, shadows


def _run(frames, cfg: BackgroundConfig | None = None, prime: bool = True):
    sub = BackgroundSubtractor(cfg)
    if prime:
        sub.prime(frames[::2])
    return [silhouette_full_mask(sub.apply(f), (H, W)) for f in frames]


def test_shadow_removal_keeps_same_hue_clothing() -> None:
    """Clothes of the wall's own hue, darker than it, are the person, not a shadow (MOG2's
    own shadow detector erases them: issue 10, grey coat on a light grey wall)."""
    frames, people, _ = _same_hue_frames(shadow=False)
    got = _run(frames)
    ious = [mask_iou(g, m) for g, m in zip(got[25:], people[25:])]
    assert np.mean(ious) > 0.9 and min(ious) > 0.8, np.round(ious, 2)
    mog2 = _run(frames, BackgroundConfig(method="mog2", detect_shadows=True, shadow_removal=False))
    assert np.mean([mask_iou(g, m) for g, m in zip(mog2[25:], people[25:])]) < 0.5


def test_rendered_cast_shadow_removed_clothing_kept() -> None:
    """Both ways at once: a cast floor shadow beside the feet goes, the same-hue clothes stay."""
    frames, people, shadows = _same_hue_frames(shadow=True)
    got = _run(frames)
    ious = [mask_iou(g, m) for g, m in zip(got[25:], people[25:])]
    in_shadow = [
        np.count_nonzero(g & s) / max(np.count_nonzero(s), 1) for g, s in zip(got, shadows)
    ]
    assert np.mean(ious) > 0.9, np.round(ious, 2)
    assert np.mean(in_shadow[25:]) < 0.1, np.round(in_shadow, 2)
    # without the shadow removal the shadow is kept as part of the person
    kept = _run(frames, BackgroundConfig(shadow_removal=False))
    assert (
        np.mean(
            [np.count_nonzero(g & s) / np.count_nonzero(s) for g, s in zip(kept[25:], shadows[25:])]
        )
        > 0.5
    )


def test_cast_shadow_between_the_legs_removed_same_hue_legs_kept() -> None:
    """A cast shadow centred under the person (between the feet and both sides of them):
    the legs' downward reach covers the part between the legs, the shadow's own ratio
    takes it out; the legs, of the floor's hue and darker than it, stay. (The upright-leg
    test before it kept 24% of this shadow, up to 46% in a frame, IoU 0.896.)"""
    frames, people, shadows = _same_hue_frames(shadow=True, shadow_dx=0.0)
    got = _run(frames)
    ious = [mask_iou(g, m) for g, m in zip(got[25:], people[25:])]
    in_shadow = [
        np.count_nonzero(g & s) / max(np.count_nonzero(s), 1)
        for g, s in zip(got[25:], shadows[25:])
    ]
    assert np.mean(ious) > 0.93 and min(ious) > 0.88, np.round(ious, 2)
    assert np.mean(in_shadow) < 0.05 and max(in_shadow) < 0.15, np.round(in_shadow, 2)
    # the same-ratio step is what takes the part between the legs out
    kept = _run(frames, BackgroundConfig(shadow_same_ratio=0.0))
    assert np.mean([np.count_nonzero(g & s) / max(np.count_nonzero(s), 1)
                    for g, s in zip(kept[25:], shadows[25:])]) > np.mean(in_shadow)  # fmt: skip


def test_priming_finds_a_person_still_from_frame_0() -> None:
    """In view from the first frame, standing nearly still for 60 frames, then walking off:
    the temporal median over the clip is the empty scene, so she is found from frame 0."""
    rng = np.random.default_rng(5)
    bg = _background(rng)
    cloth = np.clip(rng.normal([40, 60, 150], 8, (H, W, 3)), 0, 255).astype(np.uint8)
    xs = np.concatenate(
        [
            W * 0.4 + 2 * np.sin(np.arange(60) / 9),
            np.linspace(W * 0.4, W + 60, 50),
            np.full(70, -100.0),
        ]
    )
    frames, truth = [], []
    for t, x in enumerate(xs):
        m = _person_mask(x, 0.02 * t if t < 60 else 0.35 * t) if x > -90 else np.zeros((H, W), bool)
        img = np.where(m[:, :, None], cloth, bg).astype(np.float32) + rng.normal(0, 3, (H, W, 3))
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        truth.append(m)
    primed = _run(frames, prime=True)
    ious = [mask_iou(primed[t], truth[t]) for t in range(60)]
    assert min(ious) > 0.85, np.round(ious, 2)
    assert not any(p.any() for p in primed[115:])
    # a running model without priming has learned her into the background meanwhile
    live = _run(frames, prime=False)
    assert np.mean([mask_iou(live[t], truth[t]) for t in range(60)]) < 0.5


def test_gain_compensation_follows_lighting_drift(seq) -> None:
    frames, truth, presence = seq
    drift = [
        np.clip(f * (1.0 + 0.2 * np.sin(t / 25.0)), 0, 255).astype(np.uint8)
        for t, f in enumerate(frames)
    ]
    r = evaluate_background(drift, truth, presence, prime=drift[::5])
    assert r["mean_iou"] > 0.9 and r["false_positive_rate"] == 0.0, r


def test_priming_takes_a_long_still_start_out_of_the_background() -> None:
    """Still for 100 of 180 frames: her value lasts longer in the samples than the scene's
    behind her, so the primed model first holds her; the ghost check on the samples (where
    she has gone, the model's edges are not in the image) takes her out again."""
    rng = np.random.default_rng(6)
    bg = _background(rng)
    cloth = np.clip(rng.normal([40, 60, 150], 8, (H, W, 3)), 0, 255).astype(np.uint8)
    xs = np.concatenate(
        [W * 0.4 + 2 * np.sin(np.arange(100) / 9), np.linspace(W * 0.4, W + 60, 30)]
    )
    xs = np.concatenate([xs, np.full(50, -100.0)])
    frames, truth = [], []
    for t, x in enumerate(xs):
        m = (
            _person_mask(x, 0.02 * t if t < 100 else 0.35 * t)
            if x > -90
            else np.zeros((H, W), bool)
        )
        img = np.where(m[:, :, None], cloth, bg).astype(np.float32) + rng.normal(0, 3, (H, W, 3))
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        truth.append(m)
    primed = _run(frames, prime=True)
    assert min(mask_iou(primed[t], truth[t]) for t in range(100)) > 0.85
    assert not any(p.any() for p in primed[135:])
    # without the ghost check the model keeps her where she stood
    kept = _run(frames, BackgroundConfig(ghost_ratio=0.0), prime=True)
    assert np.mean([mask_iou(kept[t], truth[t]) for t in range(100)]) < 0.5


def test_hysteresis_finds_clothing_close_to_the_wall() -> None:
    """A torso only 12 grey levels off the wall (below `min_difference`) is found with the
    rest of the person (head, arms, legs strongly different); the same faint change alone,
    with nobody there, starts no blob."""
    rng = np.random.default_rng(7)
    bg = np.full((H, W, 3), 150, np.uint8)
    frames, people, torsos = [], [], []
    for t in range(60):
        x = 60 + 4 * t
        person = _person_mask(x, 0.35 * t) if t >= 20 else np.zeros((H, W), bool)
        torso = np.zeros((H, W), np.uint8)
        if t >= 20:
            cv2.ellipse(torso, (x, 95), (15, 32), 0, 0, 360, 1, -1)
        img = np.where(person[:, :, None], 40, bg).astype(np.float32)
        img[torso > 0] = 138  # the torso: 12 darker than the wall
        img += rng.normal(0, 2, img.shape)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
        people.append(person)
        torsos.append(torso > 0)
    got = _run(frames)
    found = [np.count_nonzero(g & s) / np.count_nonzero(s) for g, s in zip(got[25:], torsos[25:])]
    assert np.mean(found) > 0.75, np.round(found, 2)  # all but a rim one pixel thin
    one = _run(frames, BackgroundConfig(weak_ratio=0.0))
    assert (
        np.mean(
            [np.count_nonzero(g & s) / np.count_nonzero(s) for g, s in zip(one[25:], torsos[25:])]
        )
        < 0.5
    )
    faint = [
        np.where(s[:, :, None], 138, f).astype(np.uint8)
        for f, s in zip(frames[:20] * 2, torsos[20:60])
    ]
    assert not any(g.any() for g in _run(frames[:20] + faint)[20:])


def _prime_reference(stack: np.ndarray, tol: int = 25) -> tuple[np.ndarray, np.ndarray]:
    """The most lasting value per pixel, written the plain way (int16 broadcasts)."""
    S = stack.astype(np.int16)
    k = len(S)
    best = np.full(S.shape[1:3], -1)
    pick = np.zeros(S.shape[1:3], np.intp)
    idx = np.arange(k)[:, None, None]
    for i in range(k):
        agree = np.abs(S - S[i]).max(axis=3) <= tol
        first = np.where(agree, idx, k).min(axis=0)
        last = np.where(agree, idx, -1).max(axis=0)
        support = agree.sum(axis=0)
        score = (last - first) * (k + 1) + support
        score[2 * support < last - first + 1] = -1
        better = score > best
        best[better], pick[better] = score[better], i
    late = (np.abs(S[k // 2 :] - S[0]).max(axis=3) <= tol).any(axis=0)
    pick[late | (best < 0)] = 0
    mode = np.take_along_axis(S, pick[None, :, :, None], axis=0)[0]
    d = np.abs(S - mode).max(axis=3)
    close = d <= tol
    n = np.maximum(close.sum(axis=0), 1)
    return (S * close[..., None]).sum(axis=0) / n[..., None], (d * close).sum(axis=0) / n


def test_primed_background_equals_the_plain_most_lasting_value():
    from mocapcam.background import _RunningGaussian

    rng = np.random.default_rng(3)
    stack = (rng.integers(0, 256, (12, 17, 23, 3)) // 20 * 20).astype(np.uint8)
    stack[5:9, 4:10, 6:15] = 200  # something standing still for a while
    g = _RunningGaussian(BackgroundConfig())
    g.prime(stack)
    mean, dev = _prime_reference(stack)
    np.testing.assert_allclose(g.mean, mean, atol=1e-4)
    np.testing.assert_allclose(g.dev, dev, atol=1e-4)


# ---------------------------------------------------------------- issue 11.1: speed
def test_shadow_kernels_equal_their_reference_formulation() -> None:
    """The compiled photometry and texture tests of the shadow removal give the same masks
    (and ratios) as their NumPy / OpenCV formulations, borders included."""
    from mocapcam.background import (
        _shadow_photometry,
        _shadow_photometry_numpy,
        _shadow_texture,
        _shadow_texture_numpy,
    )

    rng = np.random.default_rng(3)
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(3, 50, 2))
        bg = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        dark = rng.uniform(0.2, 1.1, (h, w, 1)) * rng.uniform(0.9, 1.1, (h, w, 3))
        img = np.clip(bg * dark, 0, 255).astype(np.uint8)
        fg = (rng.random((h, w)) > 0.3).astype(np.uint8) * 255
        cand, rm = _shadow_photometry(img, bg, fg, 0.25, 0.95, 0.1)
        cand_ref, rm_ref = _shadow_photometry_numpy(img, bg, fg, 0.25, 0.95, 0.1)
        np.testing.assert_array_equal(rm, rm_ref)
        np.testing.assert_array_equal(cand, cand_ref)
        assert cand.any()
        gi = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        gb = cv2.cvtColor(bg, cv2.COLOR_BGR2GRAY)
        ref = _shadow_texture_numpy(gi, gb, rm, cand, 40.0)
        _shadow_texture(gi, gb, rm, cand, 40.0)  # in place
        np.testing.assert_array_equal(cand, ref)


def test_protected_learning_equals_the_masked_update() -> None:
    """The model learns the whole image and puts the protected box back: the values of
    cv2.accumulateWeighted under the complementary mask (to float rounding)."""
    from mocapcam.background import _RunningGaussian

    rng = np.random.default_rng(4)
    frames = rng.integers(0, 256, (3, 60, 80, 3), dtype=np.uint8)
    g = _RunningGaussian(BackgroundConfig())
    g.detect(frames[0])
    mean, dev = g.mean.copy(), g.dev.copy()
    g.detect(frames[1])
    prot = np.zeros((20, 30), np.uint8)
    cv2.circle(prot, (15, 10), 8, 255, -1)
    ys, xs = slice(25, 45), slice(40, 70)
    g.learn(frames[1], 0.2, (prot, ys, xs))
    allow = np.full((60, 80), 255, np.uint8)
    allow[ys, xs] = cv2.bitwise_not(prot)
    cv2.accumulateWeighted(frames[1], mean, 0.2, mask=allow)
    cv2.accumulateWeighted(g._diff, dev, 0.2, mask=allow)
    np.testing.assert_allclose(g.mean, mean, atol=1e-4)
    np.testing.assert_allclose(g.dev, dev, atol=1e-4)
    inside = prot > 0
    assert np.array_equal(g.mean[ys, xs][inside], frames[0][ys, xs][inside].astype(np.float32))


def test_gaussian_learns_every_update_every_frames(seq) -> None:
    """After the warm-up the "gaussian" model learns on every `update_every`-th frame only
    (at that many times the rate); during the warm-up on every frame."""
    frames, _, _ = seq
    sub = BackgroundSubtractor(BackgroundConfig(update_every=3, warmup_frames=4))
    changed = []
    for f in frames[:16]:
        before = sub._gauss.mean.copy() if sub._gauss.mean is not None else None
        sub.apply(f)
        changed.append(before is None or not np.array_equal(before, sub._gauss.mean))
    assert changed[:4] == [True] * 4
    assert changed[4:] == [(k % 3 == 0) for k in range(12)], changed


def test_refine_kernel_equals_its_opencv_formulation() -> None:
    """The compiled full-res refinement (`_refine_mask`: guided-filter coefficients,
    bilinear upsampling, the threshold, box and bbox in one call) gives the mask of its
    OpenCV formulation (boxFilter, warpAffine, cvtColor...) wherever the latter's filter
    output is not within float rounding of the threshold, at a 4x and a 2.67x reduction,
    at the frame's borders too."""
    from mocapcam.background import _refine_mask, _refine_mask_opencv

    rng = np.random.default_rng(5)
    for k in range(30):
        H_, W_ = (720, 1280) if k % 2 == 0 else (480, 854)
        w = 320
        h = round(H_ * w / W_)
        image = cv2.GaussianBlur(rng.integers(0, 256, (H_, W_, 3), dtype=np.uint8), (7, 7), 2)
        small = cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
        ch, cw = (int(v) for v in rng.integers(8, 60, 2))
        ox = int(rng.integers(0, w - cw + 1)) if k % 5 else 0  # at the left border
        oy = int(rng.integers(0, h - ch + 1)) if k % 7 else h - ch  # at the bottom
        crop = np.zeros((ch, cw), np.uint8)
        cv2.ellipse(crop, (cw // 2, ch // 2), (cw // 3, ch // 2), 10, 0, 360, 255, -1)
        crop[rng.random((ch, cw)) > 0.9] ^= 255  # ragged edges and holes
        s = w / W_
        args = (s, 2, 0.003, 0.65)
        lut = np.arange(256, dtype=np.uint8)
        person, X0, Y0, rx, ry, rw, rh, area = _refine_mask(
            crop, ox, oy, small.reshape(h, -1), image.reshape(H_, -1), W_, 3, lut, *args
        )
        # the decoder's luma path (C = 1): luma at both scales (full-res rows wider than
        # the frame), through a table: here the inverted grey frames, inverted back
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        rows = np.zeros((H_, W_ + 64), np.uint8)
        rows[:, :W_] = 255 - grey
        sg = 255 - cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        luma = _refine_mask(crop, ox, oy, sg, rows, W_, 1, lut[::-1].copy(), *args)
        assert np.array_equal(luma[0], person) and luma[1:] == (X0, Y0, rx, ry, rw, rh, area)
        ref, X0r, Y0r, q = _refine_mask_opencv(crop, ox, oy, small, image, *args)
        assert (X0, Y0) == (X0r, Y0r) and person.shape == ref.shape
        differ = person != ref
        assert not (differ & (np.abs(q - 255 * 0.65) > 0.01)).any()
        assert differ.mean() < 1e-3
        assert area == cv2.countNonZero(person) > 0
        assert (rx, ry, rw, rh) == cv2.boundingRect(person)


def test_ghost_kernel_equals_its_opencv_formulation() -> None:
    """The compiled ghost check (`_ghost_energies`: boundary band, gradients of the frame
    and the background at its pixels only, per-label sums) equals its OpenCV formulation
    (morphological gradient, Sobel, dilation, bincount) on crops inside and at the border
    of the image."""
    from mocapcam.background import _ghost_energies, _ghost_energies_opencv

    rng = np.random.default_rng(6)
    for k in range(40):
        h, w = 90, 160
        img = cv2.GaussianBlur(rng.integers(0, 256, (h, w, 3), dtype=np.uint8), (3, 3), 1)
        bg = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        ch, cw = (int(v) for v in rng.integers(5, 60, 2))
        y0 = int(rng.integers(0, h - ch + 1)) if k % 3 else 0
        x0 = int(rng.integers(0, w - cw + 1)) if k % 4 else w - cw
        fg = (rng.random((ch, cw)) > 0.45).astype(np.uint8) * 255
        fg = cv2.morphologyEx(fg, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
        n, labels = cv2.connectedComponents(fg, connectivity=8, ltype=cv2.CV_32S)
        cand = rng.random(n) > 0.3
        cand[0] = False
        roi = (slice(y0, y0 + ch), slice(x0, x0 + cw))
        ef, eb = _ghost_energies(
            img.reshape(h, -1), bg.reshape(h, -1), y0, x0, fg, labels, cand.view(np.uint8)
        )
        ef_ref, eb_ref = _ghost_energies_opencv(img[roi], bg[roi], fg, labels, cand)
        np.testing.assert_array_equal(ef, ef_ref)
        np.testing.assert_array_equal(eb, eb_ref)
        assert k % 3 == 0 or ef[cand].sum() > 0 or not cand.any()


def test_hysteresis_kernel_equals_its_opencv_formulation() -> None:
    """The compiled hysteresis (`_hysteresis`: weak pixels, the flood fill from the
    foreground, the opening of what it adds) equals its OpenCV formulation (blur, compare,
    connectedComponents, a lookup table, morphologyEx) on crops inside and at the border of
    the image, for two ratios."""
    from mocapcam.background import _hysteresis, _hysteresis_opencv

    rng = np.random.default_rng(7)
    grown = 0
    for k in range(40):
        h, w = 90, 160
        diff = cv2.GaussianBlur(rng.integers(0, 60, (h, w), dtype=np.uint8), (5, 5), 2)
        diff = cv2.add(diff, rng.integers(0, 25, (h, w), dtype=np.uint8))
        thresh = rng.integers(18, 41, (h, w), dtype=np.uint8)
        fg = np.zeros((h, w), np.uint8)
        cv2.ellipse(
            fg, (int(rng.integers(0, w)), int(rng.integers(0, h))), (12, 25), 0, 0, 360, 255, -1
        )
        fg[diff > 50] = 255
        ch, cw = (int(v) for v in rng.integers(5, 80, 2))
        y0 = int(rng.integers(0, h - ch + 1)) if k % 3 else 0
        x0 = int(rng.integers(0, w - cw + 1)) if k % 4 else w - cw
        ratio = 0.5 if k % 2 else 0.37
        out = _hysteresis(fg, diff, thresh, y0, x0, ch, cw, ratio)
        roi = (slice(y0, y0 + ch), slice(x0, x0 + cw))
        ref = _hysteresis_opencv(fg[roi], diff[roi], thresh[roi], ratio)
        np.testing.assert_array_equal(out, ref)
        grown += int(np.count_nonzero(out) > np.count_nonzero(fg[roi]))
    assert grown > 10  # the weak pixels did join


def test_detect_kernel_equals_its_opencv_formulation() -> None:
    """The compiled detection (`_detect`: the gain's scaling, the largest channel
    difference from the model's mean, its threshold in one pass) equals its OpenCV
    formulation (convertScaleAbs, absdiff, split, max, compare), scaled or not, and the
    stage's frames come out the same through either."""
    from mocapcam.background import _detect, _detect_opencv

    rng = np.random.default_rng(8)
    for alpha in (1.0, 1.0 / 1.37, 1.0 / 0.81, 0.5, 2.0):
        h, w = int(rng.integers(10, 50)), int(rng.integers(10, 70))
        img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        mean = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        thresh = rng.integers(18, 41, (h, w), dtype=np.uint8)
        got = _detect(img.reshape(h, -1), alpha, mean.reshape(h, -1), thresh)
        ref = _detect_opencv(img, alpha, mean, thresh)
        for a, b in zip(got, ref):
            np.testing.assert_array_equal(a.reshape(b.shape), b)
        assert 0 < np.count_nonzero(ref[2]) < h * w


def test_shadow_kernel_equals_its_opencv_formulation(monkeypatch) -> None:
    """The compiled shadow removal (`_shadows`: the band, the photometry and texture
    kernels, the enclosure flood, the legs' reach, the shadow's ratio and its growth in one
    call) gives the crop of its OpenCV formulation (`_remove_shadows_opencv`) on every
    frame of scenes with a cast shadow beside and between the feet."""
    calls = []
    sub = BackgroundSubtractor()
    new = BackgroundSubtractor._remove_shadows

    def both(self, fg, small, roi):
        out = new(self, fg, small, roi)
        ref = self._remove_shadows_opencv(fg, small[roi], self._background()[roi])
        calls.append((np.array_equal(out, ref), np.count_nonzero(fg) - np.count_nonzero(out)))
        return out

    monkeypatch.setattr(BackgroundSubtractor, "_remove_shadows", both)
    for dx in (45.0, 0.0):
        frames, _, _ = _same_hue_frames(shadow=True, shadow_dx=dx)
        sub.reset()
        for f in frames:
            sub.apply(f)
    assert len(calls) > 40 and all(same for same, _ in calls)
    assert sum(removed > 50 for _, removed in calls) > 20  # shadows were dropped


def test_gain_kernel_equals_its_numpy_formulation() -> None:
    """The compiled gain (`_grid_gain`: the median ratio over the grid of every 8th pixel,
    clipped) is NumPy's median to the bit, at grids of even and odd size, clipped both
    ways."""
    rng = np.random.default_rng(10)
    for h, w, gain in (
        (180, 320, 1.0),
        (181, 330, 0.83),
        (90, 161, 1.2),
        (60, 96, 0.3),
        (60, 96, 3),
    ):
        sub = BackgroundSubtractor()
        ref = rng.integers(20, 200 / max(gain, 1.0), (h, w, 3)).astype(np.uint8)
        sub._alpha(ref)  # the first frame: the reference
        img = np.clip(ref * gain + rng.normal(0, 3, ref.shape), 0, 255).astype(np.uint8)
        sub._alpha(img)
        assert sub.gain == sub._gain_numpy(img)
        assert (sub.gain == 2.0) == (gain == 3) and (sub.gain == 0.5) == (gain == 0.3)
    from mocapcam.background import _select

    for n in (1, 2, 3, 8, 51, 920):  # its selection, with ties
        for v in (rng.random(n), rng.integers(0, 4, n)):
            v = v.astype(np.float32)
            for k in {0, (n - 1) // 2, n - 1}:
                part = v.copy()
                m = _select(part, k)
                assert m == np.sort(v)[k] and (part[:k] <= m).all() and (part[k + 1 :] >= m).all()


def test_bridge_kernel_equals_its_opencv_formulation() -> None:
    """The compiled bridge selection (`_bridges`: the closing's added pieces by a flood
    fill, the parts each touches) gives the masks of its OpenCV / NumPy formulation
    (connectedComponents, shifted label pairs, unique, bincount) on masks of several
    parts, at the crop's borders too."""
    sub = BackgroundSubtractor()
    rng = np.random.default_rng(11)
    changed = 0
    for _ in range(40):
        h, w = (int(v) for v in rng.integers(10, 70, 2))
        fg = np.zeros((h, w), np.uint8)
        for _ in range(int(rng.integers(2, 7))):
            c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.ellipse(
                fg, c, (int(rng.integers(1, 9)), int(rng.integers(1, 15))), 0, 0, 360, 255, -1
            )
        fg[rng.random((h, w)) > 0.97] = 255
        out = sub._bridge(fg)
        np.testing.assert_array_equal(out, sub._bridge_opencv(fg))
        changed += int(not np.array_equal(out, fg))
    assert changed > 10


@pytest.mark.parametrize("process_width", [0, 80])
def test_read_only_and_strided_frames_give_the_same_silhouettes(seq, process_width) -> None:
    """Frames that are read-only (a memory-mapped or cached clip) or strided views reach
    the compiled kernels as copies: the same silhouettes as from plain arrays."""
    frames = seq[0][20:110]
    runs = []
    for kind in ("plain", "read-only", "strided"):
        sub = BackgroundSubtractor(BackgroundConfig(process_width=process_width))
        out = []
        for f in frames:
            if kind == "read-only":
                f = f.copy()
                f.flags.writeable = False
            elif kind == "strided":
                f = np.pad(f, ((0, 0), (0, 0), (0, 1)))[:, :, :3]
            out.append(sub.apply(f))
        runs.append(out)
    assert sum(s.present for s in runs[0]) > 40
    for other in runs[1:]:
        for a, b in zip(runs[0], other, strict=True):
            assert a.present == b.present and a.bbox == b.bbox
            assert np.array_equal(a.mask, b.mask)


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_decoder_frames_give_the_masks_of_bgr_frames_without_converting() -> None:
    """PyAV Frames give the masks of their BGR arrays, primed the same way, and the stage
    never converts them to BGR: through the luma guide alone to rounding (mean IoU
    > 0.995); with the processing-scale frame from the YUV planes too (it differs from the
    resized BGR frame by rounding, mean 0.4 levels) as closely as the BGR frames with
    seeded {0, 1} noise added do (mean IoU 0.977 on this clip: the stage's own
    sensitivity)."""
    from mocapcam.containers import Frame
    from mocapcam.sources import VideoSource

    class LumaOnly:  # the decoder's picture without its small frame
        def __init__(self, f: Frame) -> None:
            self.f, self.shape = f, f.shape

        def bgr(self):
            return self.f.image

        def small(self, size, interpolation):
            return None

        def guide(self, size, interpolation):
            return self.f.guide(size, interpolation)

    frames = list(VideoSource(VIDEO, max_frames=120))
    images = [f.image for f in frames]
    fresh = list(VideoSource(VIDEO, max_frames=120))
    luma = [Frame(f.index, f.time_ns, picture=LumaOnly(f)) for f in frames]

    def masks(seq):
        sub = BackgroundSubtractor()
        sub.prime(seq[::3])
        return [sub.apply(f) for f in seq]

    ref = masks(images)
    for seq, mean, low in ((luma, 0.995, 0.99), (fresh, 0.96, 0.85)):
        out = masks(seq)
        assert [s.present for s in out] == [s.present for s in ref]
        ious = [
            mask_iou(a.mask > 0, b.mask > 0) for a, b in zip(ref, out, strict=True) if a.present
        ]
        assert len(ious) > 60 and np.mean(ious) > mean and min(ious) > low, (
            np.mean(ious),
            min(ious),
        )
    assert all(f._image is None for f in fresh)


def test_lasting_kernel_equals_its_numpy_formulation() -> None:
    """The compiled background of the priming (`_lasting`: each pair's agreement once)
    equals its NumPy formulation (k^2 full-image passes) to the bit: mean and deviation,
    on samples with persistent values, passers-by and noise, ties included."""
    from mocapcam.background import _lasting, _lasting_numpy

    rng = np.random.default_rng(11)
    for k, (h, w) in ((40, (30, 50)), (7, (12, 9)), (1, (4, 4)), (2, (5, 6))):
        scene = rng.integers(0, 256, (h, w, 3))
        stack = np.repeat(scene[None], k, axis=0) + rng.integers(-12, 13, (k, h, w, 3))
        people = rng.random((k, h, w)) < 0.3  # something else passing at random pixels
        stack[people] = rng.integers(0, 256, (int(people.sum()), 3))
        stack = stack.clip(0, 255).astype(np.uint8)
        for tol in (0, 12, 25):
            mean, dev = _lasting(np.ascontiguousarray(stack).reshape(k, h, -1), tol)
            ref_mean, ref_dev = _lasting_numpy(stack, tol)
            assert mean.dtype == dev.dtype == np.float32
            assert np.array_equal(mean.reshape(h, w, 3), ref_mean), (k, tol)
            assert np.array_equal(dev, ref_dev), (k, tol)


@pytest.mark.skipif(not VIDEO.exists(), reason="shared video missing")
def test_priming_on_the_shared_clip_equals_the_numpy_choice() -> None:
    from mocapcam.background import _lasting, _lasting_numpy
    from mocapcam.sources import VideoSource

    sub = BackgroundSubtractor()
    frames = VideoSource(VIDEO).iter_sample_frames(40)
    stack = np.stack([sub._processing_frame(sub._input(f)) for f in frames])
    k, h = stack.shape[:2]
    mean, dev = _lasting(stack.reshape(k, h, -1), 25)
    ref_mean, ref_dev = _lasting_numpy(stack, 25)
    assert np.array_equal(mean.reshape(ref_mean.shape), ref_mean) and np.array_equal(dev, ref_dev)


def test_frames_of_a_small_video_with_padded_rows_prime_and_segment(tmp_path):
    """A video no wider than the processing width (scale 1) whose rows PyAV pads (150 px:
    450 bytes a row): the stage reads the frames' BGR, strided, and must copy it for the
    compiled kernels (it raised numba's "No matching definition" TypeError in priming)."""
    from mocapcam.sources import open_source

    path = tmp_path / "small.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (150, 100))
    for i in range(40):
        img = np.full((100, 150, 3), 200, np.uint8)
        cv2.rectangle(img, (10 + 3 * i, 20), (30 + 3 * i, 90), (30, 30, 30), -1)
        writer.write(img)
    writer.release()
    frames = list(open_source("video", path))
    sub = BackgroundSubtractor(BackgroundConfig())
    sub.prime(frames[::4])
    sils = [sub.apply(f) for f in frames]
    assert sum(s.present for s in sils) >= 30


def test_protect_dilation_kernel_equals_cv2_dilate() -> None:
    """The protected box's dilation by the ellipse (`_dilate_runs`: the crop placed in a
    zero box, rows' maxima on flat padded rows) equals cv2.dilate of that box, for every
    ellipse size, crops of 1 pixel and up, boxes clipped at the image's edges."""
    from mocapcam.background import _dilate_runs, _ellipse, _runs

    rng = np.random.default_rng(7)
    for k in (3, 5, 7, 9, 11, 13, 21):
        se = _ellipse(k)
        half = _runs(se)
        for _ in range(25):
            ch, cw = (int(v) for v in rng.integers(1, 40, 2))
            crop = (rng.random((ch, cw)) > rng.uniform(0.5, 0.995)).astype(np.uint8) * 255
            t, left, b, r = (int(v) for v in rng.integers(0, k // 2 + 1, 4))
            box = np.zeros((ch + t + b, cw + left + r), np.uint8)
            box[t : t + ch, left : left + cw] = crop
            out = _dilate_runs(crop, t, left, box.shape[0], box.shape[1], half)
            np.testing.assert_array_equal(out, cv2.dilate(box, se))
    with pytest.raises(ValueError, match="centred runs"):
        _runs(np.eye(3, dtype=np.uint8))


def test_linear_resize_equals_cv2_resize() -> None:
    """`linear_resize` (the compiled exact 4x reduction, `_quarter`, for single-channel
    planes; OpenCV's otherwise) gives cv2.resize INTER_LINEAR's bytes: every even and odd
    factor, padded rows (a decoder's plane), 1-pixel outputs, colour frames."""
    from mocapcam.background import linear_resize

    rng = np.random.default_rng(5)
    for k in (2, 3, 4, 6):
        for h, w in ((1, 1), (3, 5), (45, 80), (180, 320)):
            for shape in ((k * h, k * w), (k * h, k * w, 3)):
                img = rng.integers(0, 256, shape, dtype=np.uint8)
                pad = ((0, 0), (0, 7)) + ((0, 0),) * (img.ndim - 2)
                for im in (img, np.pad(img, pad)[:, : k * w]):
                    ref = cv2.resize(im, (w, h), interpolation=cv2.INTER_LINEAR)
                    np.testing.assert_array_equal(linear_resize(im, (w, h)), ref)
    odd = rng.integers(0, 256, (480, 854), dtype=np.uint8)  # no exact reduction
    ref = cv2.resize(odd, (320, 180), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_array_equal(linear_resize(odd, (320, 180)), ref)
