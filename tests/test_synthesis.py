"""Analysis by synthesis (mocapcam/synthesis.py): hypotheses rendered and compared with the
silhouette; the reweighting prefers the true pose over a wrong one."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import BANDAI

from mocapcam.bodies import load_bodies
from mocapcam.camera import Camera, camera_from_view
from mocapcam.config import load_config
from mocapcam.containers import PoseDensity, PoseEstimate, Silhouette
from mocapcam.errors import ConfigError
from mocapcam.motion import load_motion
from mocapcam.pose import PoseSpace
from mocapcam.render import contour_canvas, render_silhouette, render_silhouettes_canvas
from mocapcam.synthesis import (
    Synthesis,
    SynthesisConfig,
    fit_gains,
    iou,
    neutral_body,
    reweight_weights,
)

CLIPS = ("dataset-1_walk_normal_001", "dataset-1_bye_normal_001", "dataset-1_guide_normal_001")


@pytest.fixture(scope="module")
def scene() -> tuple[PoseSpace, list, list]:
    """A pose space and, per clip, its frames' world joints and pose vectors seen by a
    camera 4 m away at azimuth 60 degrees (following the pelvis: same rotation)."""
    motions = [load_motion(BANDAI / f"{c}.bvh") for c in CLIPS]
    space = PoseSpace.fit(motions)
    names = motions[0].skeleton.names
    jidx = [names.index(n) for n in space.joint_names]
    views = []
    for m in motions:
        P = m.joint_positions()
        cam = camera_from_view(60.0, 8.0, 4000.0, 50.0, 640, 480, P[0, names.index("Hips")])
        # camera-frame joints, the pelvis 4 m in front of the camera in every frame
        J = np.einsum("ij,fkj->fki", cam.R_cw, P[:, jidx])
        J += np.array([0.0, 0.0, 4000.0]) - J[:, :1]
        views.append((cam, J, space.encode(m, cam.R_cw)))
    return space, motions, views


CAMERA = Camera(500.0, 500.0, 320.0, 240.0, 640, 480, np.eye(3), np.zeros(3))


def _silhouette(joints: np.ndarray, space: PoseSpace, body, cam: Camera | None) -> Silhouette:
    """A full-frame silhouette as the background stage gives it (outer contour, bbox) of
    camera-frame joints."""
    cam = CAMERA if cam is None else cam
    from mocapcam.render import as_layout

    layout = as_layout(type("J", (), {"names": space.joint_names, "parents": space.parents})())
    mask = render_silhouette(joints, layout, body, cam, world=False)
    cont, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    c = max(cont, key=cv2.contourArea)[:, 0, :].astype(np.float32)
    return Silhouette(mask, 1.0, c, cv2.boundingRect(c), True)


def test_reweighting_prefers_the_true_pose(scene) -> None:
    """A test character's rendered silhouette; two modes, the wrong one (another frame of
    the clip, >= 40 mm mean joint error away: other limb positions, another stride) weighted
    higher: after reweighting with the fitted gains (defaults) the true pose is the top mode
    in nearly every pair."""
    from mocapcam.pose import joint_error_mm

    space, _, views = scene
    body = next(b for b in load_bodies() if b.name == "hana")  # a test character (skirt)
    syn = Synthesis(space)
    rng = np.random.default_rng(0)
    wins, trials, gaps = 0, 0, []
    for _, J, X in views:
        pairs = 0
        while pairs < 12:
            f, g = rng.choice(len(X), size=2, replace=False)
            jf, jg = space.joints_camera(X[[f, g]])
            if joint_error_mm(jf[None], jg[None])[0] < 40.0:
                continue
            pairs += 1
            sil = _silhouette(J[f], space, body, None)
            means = np.stack([X[g], X[f]])
            est = PoseEstimate(PoseDensity(np.array([0.55, 0.45]), means, np.ones((2, 96))), 1.0)
            out = syn.reweight(est, sil)
            s = syn.scores(means, syn.observed(sil))
            gaps.append(s[1] - s[0])
            wins += bool(np.allclose(out.density.means[0], X[f]))
            trials += 1
            assert np.isclose(out.density.weights.sum(), 1.0)
            assert np.all(np.diff(out.density.weights) <= 0)
    assert wins >= 0.9 * trials, (wins, trials)
    assert np.median(gaps) > 0.15, np.median(gaps)  # the true pose overlaps clearly better
    # without the overlap term (gain 0) the wrong, more probable mode stays on top
    flat = Synthesis(space, SynthesisConfig(iou_gain=0.0), body=syn.body)
    assert np.allclose(flat.reweight(est, sil).density.means[0], means[0])


def test_observed_canvas_matches_the_rendered_placement(scene) -> None:
    """The observed outline placed by its bounding box lands where the renderer places the
    same body: the true pose with the true body overlaps its own silhouette almost fully."""
    space, _, views = scene
    body = next(b for b in load_bodies() if b.name == "alex")
    cam, J, X = views[0]
    syn = Synthesis(space, body=body)
    scores = []
    for f in range(0, len(X), max(1, len(X) // 10)):
        sil = _silhouette(J[f], space, body, cam)
        scores.append(syn.scores(X[f][None], syn.observed(sil))[0])
    assert min(scores) > 0.8 and np.mean(scores) > 0.88, scores


def test_contour_canvas_places_like_the_renderer(scene) -> None:
    """An outline from a full-frame render lands where `render_silhouettes_canvas` puts the
    same body (world joints, the clip's own skeleton)."""
    from mocapcam.render import as_layout

    _, motions, views = scene
    cam = views[1][0]
    body = load_bodies()[0]
    layout = as_layout(motions[1].skeleton)
    full = motions[1].joint_positions()[0]
    ref, _ = render_silhouettes_canvas(full, layout, body, cam, (64, 48))
    mask = render_silhouette(full, layout, body, cam)
    cont, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    c = max(cont, key=cv2.contourArea)[:, 0, :].astype(np.float32)
    got = contour_canvas(c, (64, 48), 0.94, pad=0.5)
    assert got.shape == (64, 48) and iou(got, ref[0]) > 0.9
    assert not contour_canvas(np.zeros((2, 2), np.float32), (64, 48)).any()


def test_reweight_weights_and_fit() -> None:
    """Rows sum to 1; modes beyond the rendered ones keep their share under the smallest
    likelihood; a gain fitted on rows where the overlap tells the best mode is large."""
    W = np.array([[0.5, 0.3, 0.2], [0.6, 0.4, 0.0]])
    S = np.array([[0.2, 0.9], [0.5, 0.5]])
    out = reweight_weights(W, S, 1.0, 5.0)
    np.testing.assert_allclose(out.sum(1), 1.0)
    assert out[0, 1] > out[0, 0]  # the overlap promoted mode 1
    np.testing.assert_allclose(out[1], [0.6, 0.4, 0.0])  # equal overlaps: unchanged
    assert out[0, 2] / out[0, 0] == pytest.approx(0.2 / 0.5)  # same (smallest) likelihood
    rng = np.random.default_rng(1)
    M = 400
    W = rng.dirichlet(np.ones(3), size=M)
    best = rng.integers(0, 3, size=M)
    S = rng.uniform(0.3, 0.6, size=(M, 3))
    S[np.arange(M), best] += 0.3  # the overlap points at the best mode
    _, g, ll0, ll1 = fit_gains(W, S, best)
    assert g > 5.0 and ll1 > ll0 + 0.3
    S = rng.uniform(0.3, 0.6, size=(M, 3))  # overlaps that say nothing
    assert fit_gains(W, S, best)[1] < g


def test_neutral_body_is_the_training_mean() -> None:
    bodies = load_bodies()
    b = neutral_body(bodies)
    train = [x for x in bodies if x.split == "train"]
    assert b.skirt_length == 0.0 and b.coat_length == 0.0 and b.build == "average"
    assert b.head_radius == pytest.approx(np.mean([x.head_radius for x in train]))
    assert min(x.thigh for x in train) * 0.85 <= b.thigh <= max(x.thigh for x in train) * 1.22


def test_config_section_and_bad_values() -> None:
    cfg = load_config(None)
    assert cfg.synthesis == SynthesisConfig() and not cfg.synthesis.enabled
    with pytest.raises(ConfigError, match="top_k"):
        SynthesisConfig(top_k=0)
    with pytest.raises(ConfigError, match="canvas_height"):
        cfg.with_section("synthesis", canvas_height=4)


def test_pipeline_hook_reweights_between_model_and_tracker() -> None:
    """With [synthesis] enabled the pipeline's estimates are the model's, reweighted by
    the silhouette (same modes, other weights), and the stage is timed."""
    from test_pipeline import demo_frames

    from mocapcam.containers import Frame
    from mocapcam.model import PoseModel
    from mocapcam.pipeline import Pipeline

    model = PoseModel.load()
    cfg = load_config(None).with_section("synthesis", enabled=True)
    pipe = Pipeline(model, cfg, joints=False)
    changed = 0
    for i, img in enumerate(demo_frames(60, step=2)):
        r = pipe.step(Frame(index=i, time_ns=i, image=img))
        if r.estimate is None:
            continue
        plain = model.estimate(r.silhouette)
        ref = pipe.synthesis.reweight(plain, r.silhouette)
        np.testing.assert_allclose(r.estimate.density.weights, ref.density.weights)
        assert {tuple(np.round(m, 9)) for m in r.estimate.density.means} == {
            tuple(np.round(m, 9)) for m in plain.density.means
        }
        changed += not np.allclose(r.estimate.density.weights, plain.density.weights)
    assert changed > 0 and pipe.times.seconds.get("synthesis", 0.0) > 0.0
