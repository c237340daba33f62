"""Fuzzing the readers (issue 11.4): BVH, ASF/AMC, model files, configs and MCAP logs.

Seeded random mutations of real files (the shared mocap, a trained model, MCAP logs made
by tests/fixtures_mcap.py) and hypothesis-generated configs. Each case must end in a
result or in one of the project's own errors (`MocapcamError`), never in another
exception. A result must also be usable (forward kinematics of a motion, an estimate from
a model), so a reader cannot pass garbage on to fail later. Every case is seeded: a
failure names the seed that reproduces it. All fuzzers together take well under a minute.
"""

from __future__ import annotations

import functools
import json
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import BANDAI, CMU
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mocapcam.errors import MocapcamError

#: Tokens a mutation writes into a text file: numbers out of range, words, structure.
NASTY = ["nan", "inf", "-inf", "1e309", "-1", "0", "1e-320", "99999999999999999999", "abc", "",
         "{", "}", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:",
         "Frame Time:", "9", "Xrotation", ":bonedata", "begin", "end", "dof", "rx", "limits",
         "(-inf inf)", "root", ":hierarchy", "\x00", "\u00e9"]  # fmt: skip


def mutate_text(text: str, rng: np.random.Generator) -> str:
    """One to three random edits: a token replaced / deleted / duplicated, a line dropped /
    swapped / duplicated, the file cut short, or bytes flipped."""
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 8))
        if op <= 2:  # token edits
            toks = re.split(r"(\s+)", text)
            words = [i for i, t in enumerate(toks) if t.strip()]
            if not words:
                continue
            i = words[int(rng.integers(len(words)))]
            if op == 0:
                toks[i] = NASTY[int(rng.integers(len(NASTY)))]
            elif op == 1:
                toks[i] = ""
            else:
                toks[i] = toks[i] + " " + toks[i]
            text = "".join(toks)
        elif op <= 5:  # line edits
            lines = text.split("\n")
            i, j = (int(x) for x in rng.integers(0, len(lines), size=2))
            if op == 3:
                del lines[i]
            elif op == 4:
                lines[i], lines[j] = lines[j], lines[i]
            else:
                lines.insert(i, lines[j])
            text = "\n".join(lines)
        elif op == 6:
            text = text[: int(rng.integers(0, len(text) + 1))]
        else:
            b = bytearray(text.encode())
            for k in rng.integers(0, max(len(b), 1), size=4):
                if k < len(b):
                    b[k] ^= int(rng.integers(1, 256))
            text = b.decode(errors="replace")
    return text


def mutate_bytes(data: bytes, rng: np.random.Generator) -> bytes:
    """Bytes flipped, a block zeroed or repeated, or the file cut short."""
    b = bytearray(data)
    op = int(rng.integers(0, 4))
    at = int(rng.integers(0, len(b)))
    if op == 0:
        for k in rng.integers(0, len(b), size=int(rng.integers(1, 16))):
            b[k] ^= int(rng.integers(1, 256))
    elif op == 1:
        n = int(rng.integers(1, 256))
        b[at : at + n] = bytes(len(b[at : at + n]))
    elif op == 2:
        b[at:at] = b[at : at + int(rng.integers(1, 512))]
    else:
        del b[at:]
    return bytes(b)


def expect_result_or_own_error(fn: Callable[[], object], what: str) -> object | None:
    try:
        return fn()
    except MocapcamError as e:
        assert "\n" not in str(e), f"{what}: a multi-line error message: {e}"
        return None
    except Exception as e:
        raise AssertionError(f"{what}: {type(e).__name__}: {e}") from e


def _small_bvh(n_frames: int = 12) -> str:
    """The smallest Bandai clip cut to its hierarchy and first frames (fast to parse)."""
    src = min(BANDAI.glob("*.bvh"), key=lambda p: p.stat().st_size)
    head, _, motion = src.read_text().partition("MOTION")
    lines = motion.strip().splitlines()
    frame_time = lines[1]
    return (
        head
        + "MOTION\n"
        + f"Frames: {n_frames}\n{frame_time}\n"
        + "\n".join(lines[2 : 2 + n_frames])
        + "\n"
    )


def _small_amc(n_frames: int = 6) -> str:
    lines = (CMU / "35_01.amc").read_text().splitlines()
    starts = [k for k, ln in enumerate(lines) if ln.strip().isdigit()]
    return "\n".join(lines[: starts[n_frames]]) + "\n"


def _use_motion(m) -> None:
    """A motion a reader returns must be usable: forward kinematics of its frames."""
    m.joint_positions()


N_TEXT = 250  # mutated files per text reader


# ------------------------------------------------------------------ BVH
def test_fuzz_bvh(tmp_path):
    from mocapcam.motion import read_bvh

    seed_text = _small_bvh()
    path = tmp_path / "m.bvh"
    _use_motion(read_bvh_ok := read_bvh(_write(path, seed_text)))
    assert read_bvh_ok.n_frames == 12
    for seed in range(N_TEXT):
        text = mutate_text(seed_text, np.random.default_rng(seed))
        _write(path, text)
        m = expect_result_or_own_error(lambda: read_bvh(path), f"BVH mutation seed {seed}")
        if m is not None:
            expect_result_or_own_error(lambda m=m: _use_motion(m), f"BVH seed {seed}: FK")


# ------------------------------------------------------------------ ASF / AMC
def test_fuzz_asf(tmp_path):
    from mocapcam.motion import read_amc, read_asf

    asf_text = (CMU / "35.asf").read_text()
    amc_text = _small_amc()
    asf, amc = tmp_path / "35.asf", tmp_path / "35_01.amc"
    _write(amc, amc_text)
    for seed in range(N_TEXT):
        _write(asf, mutate_text(asf_text, np.random.default_rng(seed)))
        sk = expect_result_or_own_error(lambda: read_asf(asf), f"ASF mutation seed {seed}")
        if sk is not None:
            m = expect_result_or_own_error(lambda sk=sk: read_amc(amc, sk), f"ASF seed {seed}: AMC")
            if m is not None:
                expect_result_or_own_error(lambda m=m: _use_motion(m), f"ASF seed {seed}: FK")


def test_fuzz_amc(tmp_path):
    from mocapcam.motion import read_amc, read_asf

    skeleton = read_asf(CMU / "35.asf")
    amc_text = _small_amc()
    amc = tmp_path / "35_01.amc"
    for seed in range(N_TEXT):
        _write(amc, mutate_text(amc_text, np.random.default_rng(seed)))
        m = expect_result_or_own_error(lambda: read_amc(amc, skeleton), f"AMC mutation seed {seed}")
        if m is not None:
            expect_result_or_own_error(lambda m=m: _use_motion(m), f"AMC seed {seed}: FK")


def _write(path: Path, text: str) -> Path:
    path.write_text(text, errors="surrogateescape")
    return path


# ------------------------------------------------------------------ configs
@functools.cache
def _section_keys() -> dict[str, list[str]]:
    import dataclasses

    from mocapcam.config import SECTIONS, section_class

    return {s: [f.name for f in dataclasses.fields(section_class(s))] for s in SECTIONS}


VALUES = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=12),
    st.lists(st.one_of(st.integers(-5, 300), st.floats(), st.text(max_size=3)), max_size=4),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=2),
    st.none(),
)


@st.composite
def config_mappings(draw):
    keys = _section_keys()
    out: dict = {}
    for section in draw(st.lists(st.sampled_from(sorted(keys)), max_size=3, unique=True)):
        names = keys[section] + ["not_a_key"]
        table = draw(st.dictionaries(st.sampled_from(names), VALUES, max_size=4))
        out[section] = table
    if draw(st.booleans()):
        out[draw(st.text(max_size=6))] = draw(VALUES)
    return out


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config_mappings())
def test_fuzz_config_values(mapping):
    from mocapcam.config import config_from_dict

    expect_result_or_own_error(lambda: config_from_dict(mapping, "fuzz.toml"), repr(mapping))


def test_fuzz_config_files(tmp_path):
    from mocapcam.config import CONFIG_DIR, load_config

    text = (CONFIG_DIR / "default.toml").read_text()
    path = tmp_path / "c.toml"
    for seed in range(150):
        _write(path, mutate_text(text, np.random.default_rng(seed)))
        expect_result_or_own_error(lambda: load_config(path), f"TOML mutation seed {seed}")


# ------------------------------------------------------------------ model files
def _model_arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _mutate_model(arrays: dict[str, np.ndarray], rng: np.random.Generator) -> dict:
    """One array spoiled (NaN, inf, wrong shape, dtype, missing) or the metadata changed."""
    out = dict(arrays)
    keys = sorted(out)
    k = keys[int(rng.integers(len(keys)))]
    a = out[k]
    op = int(rng.integers(0, 8))
    if k == "metadata" or op == 7:
        meta = json.loads(str(arrays["metadata"]))
        choice = int(rng.integers(0, 5))
        if choice == 0:
            out["metadata"] = np.array(json.dumps(list(meta)))  # a list, not an object
        elif choice == 1:
            del meta[sorted(meta)[int(rng.integers(len(meta)))]]
            out["metadata"] = np.array(json.dumps(meta))
        elif choice == 2:
            key = sorted(meta)[int(rng.integers(len(meta)))]
            meta[key] = [None, "x", -1, 1e308][int(rng.integers(4))]
            out["metadata"] = np.array(json.dumps(meta))
        elif choice == 3:
            out["metadata"] = np.array("{not json")
        else:
            out["metadata"] = np.arange(3)
    elif op == 0 and a.dtype.kind == "f" and a.size:
        b = a.copy()
        b.flat[int(rng.integers(b.size))] = [np.nan, np.inf, -np.inf][int(rng.integers(3))]
        out[k] = b
    elif op == 1 and a.ndim >= 1 and a.shape[0] > 1:
        out[k] = a[: a.shape[0] - 1]
    elif op == 2 and a.ndim >= 1:
        out[k] = a.reshape(-1)[:-1] if a.size > 1 else a.reshape(-1)
    elif op == 3:
        out[k] = np.array(["x"] * max(a.size, 1))
    elif op == 4:
        del out[k]
    elif op == 5 and a.ndim == 2:
        out[k] = a.T
    else:
        out[k] = np.zeros((0,) + a.shape[1:], a.dtype) if a.ndim else a
    return out


def test_fuzz_model_files(tmp_path, small_model_path):
    from mocapcam.model import PoseModel

    arrays = _model_arrays(small_model_path)
    good = PoseModel.load(small_model_path)
    rng0 = np.random.default_rng(0)
    Z = rng0.gamma(1.0, size=(3, good.descriptor_dim))
    path = tmp_path / "m.npz"
    for seed in range(60):
        rng = np.random.default_rng(seed)
        if seed % 5 == 4:  # the file's bytes themselves damaged
            path.write_bytes(mutate_bytes(small_model_path.read_bytes(), rng))
        else:
            np.savez(path, **_mutate_model(arrays, rng))
        m = expect_result_or_own_error(lambda: PoseModel.load(path), f"model mutation seed {seed}")
        if m is not None:  # a model that loads must work
            expect_result_or_own_error(
                lambda m=m: m.estimate_descriptors(Z), f"model seed {seed}: estimate"
            )


def test_fuzz_npz_container(tmp_path):
    """Not a zip, an empty zip, a zip of junk: the .npz reader's own errors."""
    from mocapcam.model import PoseModel

    p = tmp_path / "m.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("metadata.npy", b"\x93NUMPY junk")
    for data in (None, b"", b"PK\x05\x06" + bytes(18)):
        if data is not None:
            p.write_bytes(data)
        expect_result_or_own_error(lambda: PoseModel.load(p), f"npz {data!r}")


# ------------------------------------------------------------------ MCAP
@pytest.fixture(scope="module")
def mcap_logs(tmp_path_factory):
    from fixtures_mcap import make_images, write_foxglove_sdk, write_json_foxglove, write_ros2

    d = tmp_path_factory.mktemp("mcap")
    ims = make_images(6)
    return [
        write_foxglove_sdk(d / "pb.mcap", ims, kind="compressed", chunk_size=4000),
        write_foxglove_sdk(d / "raw.mcap", ims, kind="raw"),
        write_ros2(d / "ros.mcap", ims),
        write_json_foxglove(d / "json.mcap", ims),
    ]


def test_fuzz_mcap(tmp_path, mcap_logs):
    from mocapcam.sources import McapSource

    def read(p: Path) -> int:
        return sum(1 for _ in McapSource(p))

    for log in mcap_logs:
        assert read(log) == 6
    path = tmp_path / "m.mcap"
    for seed in range(160):
        rng = np.random.default_rng(seed)
        src = mcap_logs[seed % len(mcap_logs)]
        path.write_bytes(mutate_bytes(src.read_bytes(), rng))
        expect_result_or_own_error(lambda: read(path), f"MCAP mutation seed {seed} of {src.name}")
