"""McapSource against MCAP logs written by independent tools (tests/fixtures_mcap.py)."""

from __future__ import annotations

from functools import partial
from pathlib import Path

import cv2
import numpy as np
import pytest
from fixtures_mcap import (
    DT_NS,
    T0,
    bitflipped_copy,
    make_images,
    truncated_copy,
    write_foxglove_sdk,
    write_json_foxglove,
    write_no_images,
    write_ros2,
    write_rosbag2,
)

from mocapcam.errors import InputError
from mocapcam.sources import McapSource, open_source

N = 6
IMAGES = make_images(N)


def _ros2_raw(d: Path, encoding: str) -> Path:
    return write_ros2(d / "a.mcap", IMAGES, encoding=encoding)


def _expected(encoding: str) -> list[np.ndarray]:
    if encoding.startswith("mono"):
        return [
            cv2.cvtColor(cv2.cvtColor(im, cv2.COLOR_BGR2GRAY), cv2.COLOR_GRAY2BGR) for im in IMAGES
        ]
    return IMAGES


def _read_all(path: Path, topic: str | None = None) -> tuple[McapSource, list]:
    src = McapSource(path, topic)
    return src, list(src)


def _check(frames: list, expected: list[np.ndarray], tol: int = 0) -> None:
    assert len(frames) == len(expected)
    assert [f.index for f in frames] == list(range(len(expected)))
    assert [f.time_ns for f in frames] == [
        T0 + i * DT_NS for i in range(len(expected))
    ]  # log time is the clock
    for f, im in zip(frames, expected):
        assert f.image.shape == im.shape and f.image.dtype == np.uint8
        err = np.abs(f.image.astype(int) - im.astype(int))
        assert err.max() == 0 if tol == 0 else err.mean() <= tol


CASES = [
    (
        "foxglove-sdk CompressedImage protobuf",
        lambda d: write_foxglove_sdk(d / "a.mcap", IMAGES),
        "bgr8",
        0,
    ),
    (
        "foxglove-sdk RawImage protobuf",
        lambda d: write_foxglove_sdk(d / "a.mcap", IMAGES, kind="raw"),
        "bgr8",
        0,
    ),
    (
        "ros2 CompressedImage jpeg",
        lambda d: write_ros2(d / "a.mcap", IMAGES, kind="compressed"),
        "bgr8",
        3,
    ),
    *[
        (
            f"ros2 Image {e}",
            partial(_ros2_raw, encoding=e),
            e,
            1,
        )
        for e in ("rgb8", "bgr8", "mono8", "rgba8", "bgra8", "mono16")
    ],
    ("rosbags rosbag2 folder", lambda d: write_rosbag2(d / "bag", IMAGES), "bgr8", 0),
    ("json CompressedImage", lambda d: write_json_foxglove(d / "a.mcap", IMAGES), "bgr8", 0),
    (
        "json RawImage rgb8 + other topic",
        lambda d: write_json_foxglove(d / "a.mcap", IMAGES, kind="raw", other_topic=True),
        "rgb8",
        0,
    ),
    (
        "json no summary (chunked)",
        lambda d: write_json_foxglove(d / "a.mcap", IMAGES, summary=False),
        "bgr8",
        0,
    ),
    (
        "json no summary, no chunks",
        lambda d: write_json_foxglove(d / "a.mcap", IMAGES, summary=False, chunked=False),
        "bgr8",
        0,
    ),
]


@pytest.mark.parametrize(("name", "write", "encoding", "tol"), CASES, ids=[c[0] for c in CASES])
def test_reads_images_from_independent_writers(
    tmp_path: Path, name, write, encoding: str, tol: int
) -> None:
    path = write(tmp_path)
    src, frames = _read_all(path)
    _check(frames, _expected(encoding), tol)
    assert src.skipped == 0 and src.size == (64, 48)


def test_no_summary_file_really_has_none(tmp_path: Path) -> None:
    from mcap.reader import make_reader

    p = write_json_foxglove(tmp_path / "a.mcap", IMAGES, summary=False)
    with p.open("rb") as f:
        assert make_reader(f).get_summary() is None


def test_rosbag2_folder_has_metadata(tmp_path: Path) -> None:
    bag = write_rosbag2(tmp_path / "bag", IMAGES)
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))
    src = open_source("mcap", bag)
    assert src.topic == "/camera/image_raw" and src.frame_count == N


def test_topic_choice(tmp_path: Path) -> None:
    p = write_foxglove_sdk(tmp_path / "a.mcap", IMAGES, topic="/a", extra_topics=("/b",))
    with pytest.raises(
        InputError, match=r"several image topics in .*: /a, /b; choose one with --topic"
    ):
        McapSource(p)
    src, frames = _read_all(p, "/b")
    assert src.topic == "/b"
    _check(frames, IMAGES)
    with pytest.raises(InputError, match=r"no image topic '/c' .*image topics: /a, /b"):
        McapSource(p, "/c")


def test_max_frames(tmp_path: Path) -> None:
    p = write_ros2(tmp_path / "a.mcap", IMAGES)
    assert len(list(McapSource(p, max_frames=2))) == 2


def test_no_image_topic(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no image topic in"):
        McapSource(write_no_images(tmp_path / "a.mcap"))


def test_unknown_encoding(tmp_path: Path) -> None:
    src = McapSource(write_ros2(tmp_path / "a.mcap", IMAGES, encoding="xyz"))
    with pytest.raises(InputError, match=r"^unknown image encoding 'xyz' on topic /cam"):
        list(src)


def test_size_change_mid_stream(tmp_path: Path) -> None:
    ims = IMAGES[:3] + make_images(2, 80, 48)
    with pytest.raises(InputError, match=r"frame 3 is 80x48, but the stream started at 64x48"):
        list(McapSource(write_ros2(tmp_path / "a.mcap", ims)))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda d: d / "none.mcap", "MCAP file not found"),
        (
            lambda d: (d / "t.mcap").write_text("hello, not mcap") and d / "t.mcap",
            "corrupt MCAP file",
        ),
        (lambda d: (d / "e.mcap").write_bytes(b"") or d / "e.mcap", "corrupt MCAP file"),
        (lambda d: (d / "bag").mkdir() or d / "bag", "no .mcap files in folder"),
    ],
    ids=["missing", "text", "empty", "empty-folder"],
)
def test_bad_files(tmp_path: Path, make, message: str) -> None:
    with pytest.raises(InputError, match=message) as e:
        list(McapSource(make(tmp_path)))
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("writer", ["foxglove-sdk", "ros2"])
@pytest.mark.parametrize("damage", ["truncated", "bitflip"])
def test_damaged_file_yields_frames_before_the_damage(
    tmp_path: Path, writer: str, damage: str
) -> None:
    ims = make_images(10)
    src = (
        write_foxglove_sdk(tmp_path / "a.mcap", ims, kind="raw", chunk_size=2000)
        if writer == "foxglove-sdk"
        else write_ros2(tmp_path / "a.mcap", ims, chunk_size=2000)
    )  # about one message per chunk
    fn = truncated_copy if damage == "truncated" else bitflipped_copy
    bad = fn(src, tmp_path / "bad.mcap", 0.55)
    got = []
    with pytest.raises(
        InputError, match=r"^corrupt MCAP file .*bad\.mcap: .* after \d+ frames$"
    ) as e:
        for f in McapSource(bad):
            got.append(f)  # noqa: PERF402 - keep what came before the error
    assert 3 <= len(got) <= 6 and f"after {len(got)} frames" in str(e.value)
    for f, im in zip(got, ims):
        assert np.array_equal(f.image, im)


def test_truncated_before_any_channel(tmp_path: Path) -> None:
    src = write_foxglove_sdk(tmp_path / "a.mcap", IMAGES)  # one chunk: channels are inside it
    with pytest.raises(InputError, match=r"corrupt MCAP file .*truncated"):
        McapSource(truncated_copy(src, tmp_path / "t.mcap", 0.5))


def test_bitflip_in_unchunked_json_skips_the_bad_message(tmp_path: Path) -> None:
    src = write_json_foxglove(tmp_path / "a.mcap", IMAGES, summary=False, chunked=False)
    # flip bytes in the middle of a message's JSON text: that message is skipped and counted
    data = bytearray(src.read_bytes())
    at = data.index(b'"data": "', len(data) // 2)
    data[at + 1 : at + 5] = b"\xff\xff\xff\xff"
    (tmp_path / "b.mcap").write_bytes(bytes(data))
    s = McapSource(tmp_path / "b.mcap")
    frames = list(s)
    assert s.skipped == 1 and len(frames) == N - 1


def test_large_file_is_streamed(tmp_path: Path) -> None:
    """55 MB of pixels (a ~39 MB zstd file) are read with far less memory (chunk by chunk)."""
    import tracemalloc

    ims = make_images(60, 640, 480)
    p = write_ros2(tmp_path / "big.mcap", ims, encoding="bgr8", chunk_size=4 << 20)
    assert p.stat().st_size > 30e6
    tracemalloc.start()
    n = 0
    for f in McapSource(p):
        n += 1
        del f
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == 60
    assert peak < 25e6, peak


FLOW_METADATA = """rosbag2_bagfile_information:
  version: 5
  relative_file_paths: [bag_2.mcap, bag_10.mcap, bag_1.mcap]
"""
BLOCK_METADATA = """rosbag2_bagfile_information:
  relative_file_paths:
    - bag_2.mcap
    - 'bag_10.mcap'
    - "bag_1.mcap"
  files: []
"""


@pytest.mark.parametrize("metadata", [FLOW_METADATA, BLOCK_METADATA], ids=["flow", "block"])
def test_rosbag2_metadata_order_is_kept(tmp_path: Path, metadata: str) -> None:
    from mocapcam.sources import _mcap_files

    for name in ("bag_1.mcap", "bag_2.mcap", "bag_10.mcap"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "metadata.yaml").write_text(metadata)
    assert [f.name for f in _mcap_files(tmp_path)] == ["bag_2.mcap", "bag_10.mcap", "bag_1.mcap"]


def test_rosbag2_without_metadata_sorts_numbers_as_numbers(tmp_path: Path) -> None:
    from mocapcam.sources import _mcap_files

    for name in ("bag_10.mcap", "bag_2.mcap", "bag_1.mcap"):
        (tmp_path / name).write_bytes(b"")
    assert [f.name for f in _mcap_files(tmp_path)] == ["bag_1.mcap", "bag_2.mcap", "bag_10.mcap"]


def test_rosbag2_metadata_that_is_not_yaml(tmp_path: Path) -> None:
    (tmp_path / "bag_0.mcap").write_bytes(b"")
    (tmp_path / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    with pytest.raises(InputError, match=r"metadata.yaml is not valid YAML"):
        open_source("mcap", tmp_path)
