from __future__ import annotations

from pathlib import Path

import pytest
from conftest import BANDAI_JOINTS

from mocapcam.bodies import BodyModel, body_layout, load_bodies, select_bodies, split_side
from mocapcam.errors import ConfigError, InputError

BANDAI_NAMES = BANDAI_JOINTS
BANDAI_PARENTS = (-1, 0, 1, 2, 3, 4, 3, 6, 7, 8, 3, 10, 11, 12, 1, 14, 15, 16, 1, 18, 19, 20)
CMU_NAMES = (
    "root",
    "lhipjoint",
    "lfemur",
    "ltibia",
    "lfoot",
    "ltoes",
    "rhipjoint",
    "rfemur",
    "rtibia",
    "rfoot",
    "rtoes",
    "lowerback",
    "upperback",
    "thorax",
    "lowerneck",
    "upperneck",
    "head",
    "lclavicle",
    "lhumerus",
    "lradius",
    "lwrist",
    "lhand",
    "lfingers",
    "lthumb",
    "rclavicle",
    "rhumerus",
    "rradius",
    "rwrist",
    "rhand",
    "rfingers",
    "rthumb",
)
CMU_PARENTS = (
    -1,
    0,
    1,
    2,
    3,
    4,
    0,
    6,
    7,
    8,
    9,
    0,
    11,
    12,
    13,
    14,
    15,
    13,
    17,
    18,
    19,
    20,
    21,
    20,
    13,
    24,
    25,
    26,
    27,
    28,
    27,
)


def test_eight_characters_two_for_testing() -> None:
    bodies = load_bodies()
    assert len(bodies) >= 8
    assert len({b.name for b in bodies}) == len(bodies)
    assert len(select_bodies(bodies, "test")) == 2
    # they differ the way people do: height, build, clothing, hair
    assert len({b.height_scale for b in bodies}) >= 6
    assert {b.build for b in bodies} == {"slim", "average", "heavy"}
    assert any(b.skirt_length > 0 for b in bodies) and any(b.coat_length > 0 for b in bodies)
    assert any(b.trousers_loose > 0 for b in bodies) and any(b.hair_length > 0 for b in bodies)


@pytest.mark.parametrize(
    "text, key",
    [
        ("thigh = -5.0", "thigh"),
        ("split = 'dev'", "split"),
        ("wings = 2.0", "wings"),
        ("height_scale = 3.0", "height_scale"),
        ("build = 'huge'", "build"),
        ("skirt_length = 0.5\ncoat_length = 0.5", "coat_length"),
        ("top_colour = [300, 0, 0]", "top_colour"),
        ("head_radius = 'big'", "head_radius"),
    ],
)
def test_bad_body_toml_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "zed.toml"
    p.write_text(text + "\n")
    with pytest.raises(ConfigError, match=key):
        BodyModel.from_toml(p)


def test_name_defaults_to_file_stem(tmp_path: Path) -> None:
    p = tmp_path / "zoe.toml"
    p.write_text("split = 'test'\n")
    b = BodyModel.from_toml(p)
    assert b.name == "zoe" and b.split == "test"


def test_unknown_character_selection_is_an_error() -> None:
    with pytest.raises(ConfigError, match="nobody"):
        select_bodies(load_bodies(), names=["nobody"])


@pytest.mark.parametrize(
    "name, side, rest",
    [
        ("UpperLeg_L", "L", "upperleg"),
        ("lfemur", "L", "femur"),
        ("rclavicle", "R", "clavicle"),
        ("LeftUpLeg", "L", "upleg"),
        ("mixamorig:RightForeArm", "R", "forearm"),
        ("lowerback", None, "lowerback"),
        ("lowerneck", None, "lowerneck"),
        ("Hips", None, "hips"),
        ("joint_Root", None, "joint_root"),
        ("hand.r", "R", "hand"),
    ],
)
def test_split_side(name: str, side: str | None, rest: str) -> None:
    assert split_side(name) == (side, rest)


def test_layout_bandai_and_cmu() -> None:
    lb = body_layout(BANDAI_NAMES, BANDAI_PARENTS)
    assert BANDAI_NAMES[lb.pelvis] == "Hips" and BANDAI_NAMES[lb.head] == "Head"
    assert [BANDAI_NAMES[j] for j in lb.spine] == ["Hips", "Spine", "Chest", "Neck"]
    assert BANDAI_NAMES[lb.limbs["L"]["knee"]] == "LowerLeg_L"
    assert BANDAI_NAMES[lb.limbs["R"]["wrist"]] == "Hand_R"
    lc = body_layout(CMU_NAMES, CMU_PARENTS)
    assert CMU_NAMES[lc.pelvis] == "root" and CMU_NAMES[lc.neck] == "lowerneck"
    assert CMU_NAMES[lc.limbs["L"]["hip"]] == "lfemur"
    assert CMU_NAMES[lc.limbs["R"]["wrist"]] == "rwrist"
    assert CMU_NAMES[lc.limbs["L"]["clavicle"]] == "lclavicle"
    assert [CMU_NAMES[j] for j in lc.spine] == [
        "root",
        "lowerback",
        "upperback",
        "thorax",
        "lowerneck",
    ]


def test_layout_missing_landmark_is_an_error() -> None:
    names = tuple(n for n in BANDAI_NAMES if n != "Head")
    with pytest.raises(InputError, match="head"):
        body_layout(names, BANDAI_PARENTS[:-1])
