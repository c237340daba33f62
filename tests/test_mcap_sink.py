"""McapSink: write hand-built FrameResults, read back with mcap's reader + the protobuf decoder."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from test_rerun_sink import JOINTS, PARENTS, synthetic_frames, synthetic_results, with_lagged

from mocapcam.errors import InputError
from mocapcam.sinks import Sink, place_skeleton
from mocapcam.sinks.mcap_sink import (
    CAMERA_IN_WORLD_XYZW,
    TOPIC_CALIBRATION,
    TOPIC_CONTOUR,
    TOPIC_IMAGE,
    TOPIC_MASK,
    TOPIC_SKELETONS,
    TOPIC_SMOOTHED,
    TOPIC_STATUS,
    TOPIC_TF,
    McapSink,
)
from mocapcam.sources import McapSource


def _read(path: Path) -> list:
    with path.open("rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        out = []
        for schema, channel, message in r.iter_messages(log_time_order=True):
            if channel.message_encoding == "json":
                out.append((channel.topic, schema.name, message.log_time, json.loads(message.data)))
            else:
                dec = DecoderFactory().decoder_for(channel.message_encoding, schema)
                out.append((channel.topic, schema.name, message.log_time, dec(message.data)))
        return out


def test_round_trip(tmp_path: Path) -> None:
    n = 6
    results = synthetic_results(synthetic_frames(n, t0=5_000_000_000))
    out = tmp_path / "res.mcap"
    with McapSink(out, joint_names=JOINTS, parents=PARENTS, solution_probability=0.3) as sink:
        assert isinstance(sink, Sink)
        for r in results:
            sink.log(r)
    msgs = _read(out)
    assert Counter(m[0] for m in msgs) == {
        TOPIC_IMAGE: n,
        TOPIC_CALIBRATION: n,
        TOPIC_TF: n,
        TOPIC_SKELETONS: n,
        TOPIC_MASK: n,
        TOPIC_CONTOUR: n,
        TOPIC_STATUS: n,
    }
    schemas = {m[0]: m[1] for m in msgs}
    assert (
        schemas[TOPIC_SKELETONS] == "foxglove.SceneUpdate"
        and schemas[TOPIC_MASK] == "foxglove.RawImage"
    )
    assert schemas[TOPIC_CONTOUR] == "foxglove.ImageAnnotations"
    assert sorted({m[2] for m in msgs}) == [r.frame.time_ns for r in results]  # the source's clock
    scenes = [m[3] for m in msgs if m[0] == TOPIC_SKELETONS]
    for r, sc in zip(results, scenes):
        ids = sorted(e.id for e in sc.entities)
        k = r.hypotheses_joints.shape[0]
        assert ids == sorted(
            [f"hypothesis_{i}" for i in range(k)] + (["track"] if r.track.tracked else [])
        )
        for e in sc.entities:
            assert len(e.spheres) == len(JOINTS) and len(e.lines[0].points) == 2 * (len(JOINTS) - 1)
        hyp0 = next(e for e in sc.entities if e.id == "hypothesis_0")
        pos = np.array(
            [[s.pose.position.x, s.pose.position.y, s.pose.position.z] for s in hyp0.spheres]
        )
        ref = r.track_joints if r.track.tracked else r.hypotheses_joints[0]
        off = place_skeleton(ref, r.silhouette.bbox, sink._focal_px, (80.0, 60.0))
        # mm -> m, placed in front of the camera, shifted beside the tracked pose
        assert np.allclose(pos, (r.hypotheses_joints[0] + off) * 1e-3 + [0.9, 0, 0])
        assert hyp0.texts[0].text == f"0: p={r.probabilities[0]:.2f}" and hyp0.texts[0].billboard
        right = hyp0.spheres[JOINTS.index("Hand_R")].color
        left = hyp0.spheres[JOINTS.index("Hand_L")].color
        assert right.r > right.b and left.b > left.r
    # entities that disappear are deleted (k cycles 1, 2, 3, 1, ...)
    assert [d.id for d in scenes[3].deletions] == ["hypothesis_1", "hypothesis_2"]
    masks = [m[3] for m in msgs if m[0] == TOPIC_MASK]
    m0 = np.frombuffer(masks[0].data, np.uint8).reshape(masks[0].height, masks[0].width)
    assert masks[0].encoding == "mono8" and np.array_equal(m0 > 0, results[0].silhouette.mask > 0)
    status = [m[3] for m in msgs if m[0] == TOPIC_STATUS]
    assert [s["frame"] for s in status] == list(range(n)) and status[0]["tracked"] is False
    assert [s["solutions"] for s in status] == [r.estimate.solutions(0.3) for r in results]
    assert status[2]["truth_error_deg"] == pytest.approx(results[2].truth_error_deg)
    # the camera image: JPEG, with a calibration of its size and the world -> camera transform
    img = next(m[3] for m in msgs if m[0] == TOPIC_IMAGE)
    cal = next(m[3] for m in msgs if m[0] == TOPIC_CALIBRATION)
    tf = next(m[3] for m in msgs if m[0] == TOPIC_TF)
    assert img.format == "jpeg" and img.frame_id == cal.frame_id == tf.child_frame_id == "camera"
    assert (cal.width, cal.height) == (160, 120) and cal.K[2] == 80.0 and cal.K[5] == 60.0
    q = [tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w]
    assert tf.parent_frame_id == "world" and np.allclose(q, CAMERA_IN_WORLD_XYZW)
    from scipy.spatial.transform import Rotation

    # the camera's forward axis (z) is the world's x, its down axis (y) the world's -z
    rot = Rotation.from_quat(q)
    assert np.allclose(rot.apply([0, 0, 1]), [1, 0, 0]) and np.allclose(
        rot.apply([0, 1, 0]), [0, 0, -1]
    )
    # the image topic and the mask topic are readable image topics for McapSource
    src = McapSource(out, topic=TOPIC_IMAGE)
    frames = list(src)
    assert len(frames) == n and frames[0].image.shape == results[0].frame.image.shape
    assert len(list(McapSource(out, topic=TOPIC_MASK))) == n


def test_exception_leaves_a_valid_partial_file(tmp_path: Path) -> None:
    out = tmp_path / "res.mcap"
    results = synthetic_results(synthetic_frames(3))
    with (
        pytest.raises(KeyboardInterrupt),
        McapSink(out, joint_names=JOINTS, parents=PARENTS) as sink,
    ):
        sink.log(results[0])
        sink.log(results[1])
        raise KeyboardInterrupt
    # the sink writes exactly the path it was given (the caller renames); the file is valid
    assert Counter(m[0] for m in _read(out))[TOPIC_STATUS] == 2
    assert not list(tmp_path.glob("*.part"))


def test_smoothed_topic(tmp_path: Path) -> None:
    from mocapcam.containers import SmoothedTrack

    n = 5
    results = synthetic_results(synthetic_frames(n))
    out = tmp_path / "s.mcap"
    with McapSink(out, joint_names=JOINTS, parents=PARENTS, image=False) as sink:
        for r in results:
            sink.log(r)
        joints = np.stack([r.hypotheses_joints[0] for r in results])
        sink.log_smoothed(
            SmoothedTrack(np.arange(n), np.array([r.frame.time_ns for r in results]),
                          np.zeros((n, 3)), joints)
        )  # fmt: skip
    msgs = _read(out)
    smoothed = [m for m in msgs if m[0] == TOPIC_SMOOTHED]
    tracked = [r.frame.time_ns for r in results if r.track.tracked]
    assert [m[2] for m in smoothed] == tracked and TOPIC_IMAGE not in {m[0] for m in msgs}


def test_without_skeleton_and_bad_args(tmp_path: Path) -> None:
    r = synthetic_results(synthetic_frames(1))[0]
    with McapSink(tmp_path / "a.mcap") as sink:
        sink.log(r)
    scene = next(m[3] for m in _read(tmp_path / "a.mcap") if m[0] == TOPIC_SKELETONS)
    assert all(not e.lines for e in scene.entities) and scene.entities
    with pytest.raises(InputError, match="parents must have shape"):
        McapSink(tmp_path / "b.mcap", joint_names=JOINTS, parents=PARENTS[:3])
    with pytest.raises(InputError, match="is a folder"):
        McapSink(tmp_path)
    with pytest.raises(InputError, match="is closed"):
        sink.log(r)


def test_lagged_topic_at_the_frames_it_belongs_to(tmp_path: Path) -> None:
    """A fixed-lag pose arriving with a later frame is written at its own frame's time,
    placed like that frame's skeletons; the file stays readable in log-time order."""
    from mocapcam.sinks.mcap_sink import TOPIC_LAGGED

    n, lag = 9, 3
    results = synthetic_results(synthetic_frames(n))
    with_lag = with_lagged(results, lag, lambda f: results[f].track_joints)
    out = tmp_path / "lag.mcap"
    with McapSink(out, joint_names=JOINTS, parents=PARENTS, image=False) as sink:
        for r in with_lag:
            sink.log(r)
    msgs = _read(out)
    lagged = [m for m in msgs if m[0] == TOPIC_LAGGED]
    assert [m[2] for m in lagged] == [results[f].frame.time_ns for f in range(2, n - lag)]
    track = {m[2]: m[3] for m in msgs if m[0] == TOPIC_SKELETONS}
    for _, _, t, upd in lagged:
        (e,) = upd.entities
        ref = next(x for x in track[t].entities if x.id == "track")
        got = [(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in e.spheres]
        want = [(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in ref.spheres]
        np.testing.assert_allclose(got, want)


def test_display_contour_stays_on_the_silhouette_boundary() -> None:
    """The drawn contour keeps every boundary pixel within CONTOUR_TOLERANCE_PX of it, with
    far fewer points than the pixel contour of a person-sized blob."""
    import cv2

    from mocapcam.sinks.mcap_sink import CONTOUR_TOLERANCE_PX, display_contour

    mask = np.zeros((720, 400), np.uint8)
    cv2.ellipse(mask, (200, 360), (60, 300), 0, 0, 360, 255, -1)
    cv2.rectangle(mask, (90, 200), (310, 230), 255, -1)  # arms
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    xy = cs[0][:, 0, :].astype(np.float32)
    poly = display_contour(xy)
    assert len(poly) < len(xy) / 5
    dist = [abs(cv2.pointPolygonTest(poly.astype(np.float32), (float(x), float(y)), True))
            for x, y in xy]  # fmt: skip
    assert max(dist) <= CONTOUR_TOLERANCE_PX + 1e-3
    assert display_contour(xy[:2]).shape == (2, 2)


def test_camera_image_of_decoder_frames_from_their_planes(tmp_path: Path, monkeypatch) -> None:
    """A PyAV Frame's camera image (the shared 720p clip -> image_max_width 640) comes from
    its YUV planes (`Frame.small`), without the full BGR conversion (only run.py's first
    frame is converted), and is the resized BGR frame to JPEG accuracy."""
    import cv2
    from conftest import VIDEO

    from mocapcam.config import load_config
    from mocapcam.run import RunOutputs, run_stream
    from mocapcam.sources import VideoSource, _AvPicture

    if not VIDEO.exists():
        pytest.skip("shared video missing")
    converted = []
    bgr = _AvPicture.bgr

    def counted(self):
        converted.append(1)
        return bgr(self)

    monkeypatch.setattr(_AvPicture, "bgr", counted)
    out = tmp_path / "v.mcap"
    cfg = load_config(None)
    s = run_stream("video", VIDEO, model=None, cfg=cfg, seed=0, max_frames=4,
                   outputs=RunOutputs(mcap=out, rerun=False))  # fmt: skip
    assert s.frames == 4 and len(converted) <= 1
    got = [f.image for f in McapSource(out, topic=TOPIC_IMAGE)]
    want = [f.image for f in VideoSource(VIDEO, max_frames=4)]
    assert len(got) == 4
    for g, w in zip(got, want, strict=True):
        ref = cv2.resize(w, (640, 360), interpolation=cv2.INTER_AREA).astype(int)
        assert g.shape == (360, 640, 3) and np.abs(g.astype(int) - ref).mean() < 3.0
