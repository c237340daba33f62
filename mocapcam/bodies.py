"""Body models ("characters") for the synthetic silhouette factory (paper §1, Fig. 1).

A :class:`BodyModel` is a set of body-part radii plus clothing and hair features that change
the outline the way people differ: height, build, limb and torso thickness, head size, loose
trousers, a skirt or dress, a long coat, long hair. One TOML file per character lives in
``configs/bodies/``; ``split = "test"`` characters are never used for training.

:func:`body_layout` maps any skeleton's joint names (Bandai BVH ``UpperLeg_L``, CMU ASF
``lfemur``, Mixamo ``LeftUpLeg``, ...) to the landmarks the renderer dresses, so any BVH/ASF
skeleton can be rendered.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
from numpy.typing import NDArray

from .config import CONFIG_DIR, Each, Interval, Options, Rule, build, check, read_toml, validate
from .errors import ConfigError, InputError

#: Radius multiplier of each build (applied to all body radii, not to the head).
BUILD_SCALE = {"slim": 0.85, "average": 1.0, "heavy": 1.22}


@dataclass(frozen=True)
class BodyModel:
    """One character. Lengths are radii / half-widths in mm at height_scale = 1.

    Torso cross-sections are ellipses (half-width along the body's left-right axis,
    half-depth front-back) at the hips, waist, chest and shoulders. Limb radii are at the
    proximal joint of each segment; segments taper towards the next joint.
    Clothing: ``trousers_loose`` adds mm to leg radii (more at the ankle: flared);
    ``skirt_length`` is the hem position as a fraction of hip-to-ankle length (0 = none,
    0.45 = knee, 0.75 = calf) with hem half-width ``skirt_flare`` beyond the legs;
    ``coat_length`` likewise for a long coat that also thickens torso and arms by
    ``coat_thickness``; ``hair_length`` mm of hair hanging below the skull behind the head
    (0 = short hair) with ``hair_volume`` mm of extra thickness around the skull.
    Colours are (B, G, R) for :func:`mocapcam.render.render_person`.
    """

    name: str
    split: Literal["train", "test", "holdout"] = "train"
    height_scale: float = 1.0
    build: Literal["slim", "average", "heavy"] = "average"
    pelvis_width: float = 165.0
    pelvis_depth: float = 110.0
    waist_width: float = 140.0
    waist_depth: float = 100.0
    chest_width: float = 160.0
    chest_depth: float = 110.0
    shoulder_width: float = 120.0
    neck: float = 55.0
    head_radius: float = 100.0
    upper_arm: float = 50.0
    forearm: float = 40.0
    hand: float = 42.0
    thigh: float = 80.0
    shin: float = 55.0
    foot: float = 45.0
    trousers_loose: float = 0.0
    skirt_length: float = 0.0
    skirt_flare: float = 60.0
    coat_length: float = 0.0
    coat_thickness: float = 25.0
    hair_length: float = 0.0
    hair_volume: float = 10.0
    skin_colour: tuple[int, int, int] = (140, 170, 210)
    top_colour: tuple[int, int, int] = (150, 90, 60)
    bottom_colour: tuple[int, int, int] = (70, 60, 50)
    shoe_colour: tuple[int, int, int] = (30, 30, 30)
    hair_colour: tuple[int, int, int] = (30, 40, 60)

    _RADII = ("pelvis_width", "pelvis_depth", "waist_width", "waist_depth", "chest_width",
              "chest_depth", "shoulder_width", "neck", "head_radius", "upper_arm", "forearm",
              "hand", "thigh", "shin", "foot")  # fmt: skip
    _COLOURS = ("skin_colour", "top_colour", "bottom_colour", "shoe_colour", "hair_colour")
    constraints: ClassVar[dict[str, Rule]] = {
        "height_scale": Interval(0.5, 1.5),
        **dict.fromkeys(_RADII, Interval(10.0, 400.0)),  # mm
        "trousers_loose": Interval(0.0, 150.0),
        # 0 = none, else a fraction of hip-to-ankle length
        "skirt_length": (Options(0.0), Interval(0.15, 1.0)),
        "coat_length": (Options(0.0), Interval(0.15, 1.0)),
        "skirt_flare": Interval(0.0, 400.0),
        "coat_thickness": Interval(0.0, 150.0),
        "hair_length": Interval(0.0, 600.0),
        "hair_volume": Interval(0.0, 100.0),
        **dict.fromkeys(_COLOURS, Each(Interval(0, 255))),  # (B, G, R)
    }

    def __post_init__(self) -> None:
        validate(self)
        check(
            bool(re.fullmatch(r"[A-Za-z0-9_-]+", self.name)),
            "name",
            "must be a non-empty word (letters, digits, _ or -)",
            self.name,
        )
        check(
            not (self.skirt_length > 0 and self.coat_length > 0),
            "coat_length",
            "a character wears a skirt or a long coat, not both (skirt_length is set)",
            self.coat_length,
        )

    @property
    def radius_scale(self) -> float:
        """Multiplier applied to body radii: build x height_scale."""
        return BUILD_SCALE[self.build] * self.height_scale

    @classmethod
    def from_toml(cls, path: str | Path) -> BodyModel:
        """Load one character; unknown keys and bad values are ConfigError naming the key."""
        p = Path(path)
        data = read_toml(p)
        data.setdefault("name", p.stem)
        return build(cls, data, f"{p.name}")


_TORSO = ("pelvis_width", "pelvis_depth", "waist_width", "waist_depth", "chest_width",
          "chest_depth", "shoulder_width")  # fmt: skip
_LIMBS = ("neck", "upper_arm", "forearm", "hand", "thigh", "shin", "foot")


def jitter_body(
    body: BodyModel, rng: np.random.Generator, height: float = 0.0, girth: float = 0.0
) -> BodyModel:
    """A random variant of `body` (training data only): height_scale times U(1 +- height),
    torso and limb radii each times their own U(1 +- girth), clothing kept; same name."""
    if height == 0.0 and girth == 0.0:
        return body
    hs = float(np.clip(body.height_scale * rng.uniform(1 - height, 1 + height), 0.5, 1.5))
    ft, fl = rng.uniform(1 - girth, 1 + girth, size=2)
    changes: dict[str, float] = {"height_scale": hs}
    for keys, f in ((_TORSO, ft), (_LIMBS, fl)):
        for k in keys:
            changes[k] = float(np.clip(getattr(body, k) * f, 10.0, 400.0))
    return dataclasses.replace(body, **changes)


def load_bodies(folder: str | Path = CONFIG_DIR / "bodies") -> list[BodyModel]:
    """All ``*.toml`` characters in `folder`, sorted by name; names must be unique."""
    folder = Path(folder)
    files = sorted(folder.glob("*.toml"))
    if not files:
        raise InputError(f"{folder}: no body model *.toml files found")
    bodies = [BodyModel.from_toml(f) for f in files]
    names = [b.name for b in bodies]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"{folder}: body model name {dup[0]!r} is used by more than one file")
    return sorted(bodies, key=lambda b: b.name)


def select_bodies(
    bodies: Sequence[BodyModel], split: str | None = None, names: Sequence[str] | None = None
) -> list[BodyModel]:
    """Bodies of one split and/or with the given names (unknown names are an error)."""
    out = list(bodies)
    if names:
        known = {b.name for b in bodies}
        missing = [n for n in names if n not in known]
        if missing:
            raise ConfigError(
                f"characters: unknown body model {missing[0]!r} (known: {', '.join(sorted(known))})"
            )
        out = [b for b in out if b.name in names]
    if split is not None:
        out = [b for b in out if b.split == split]
    return out


# --------------------------------------------------------------------------------------
# Generic joint-name -> body landmark mapping
# --------------------------------------------------------------------------------------

_CMU_SIDED = r"(hipjoint|femur|tibia|foot|toes|clavicle|humerus|radius|wrist|hand|fingers|thumb)"

#: Patterns on the side-stripped, lower-cased joint name, in priority order per landmark.
_LIMB_PATTERNS: dict[str, tuple[str, ...]] = {
    "hip": (r"upperleg|upleg|femur|thigh|^hip$|^leg_?upper",),
    "knee": (r"lowerleg|tibia|shin|knee|calf|^leg$",),
    "ankle": (r"foot|ankle",),
    "toe": (r"toe",),
    "clavicle": (r"clavicle|collar|shoulder",),
    "shoulder": (r"upperarm|humerus|uparm|^arm$|arm_?upper",),
    "elbow": (r"lowerarm|forearm|radius|elbow|arm_?lower",),
    "wrist": (r"wrist", r"hand"),
}
_CENTRE_PATTERNS: dict[str, tuple[str, ...]] = {
    "pelvis": (r"hips|pelvis",),
    "neck": (r"neck",),
    "head": (r"head",),
}


def split_side(name: str) -> tuple[str | None, str]:
    """('L' | 'R' | None, side-stripped lower-case name) for one joint name."""
    n = name.lower().split(":")[-1]
    if re.search(r"(hips|pelvis|lowerback|lowerneck|^root$)", n):
        return None, n
    m = re.fullmatch(r"([lr])" + _CMU_SIDED, n)
    if m:
        return m.group(1).upper(), m.group(2)
    for word, side in (("left", "L"), ("right", "R")):
        if word in n:
            return side, re.sub(r"[_.\s-]*" + word + r"[_.\s-]*", "", n)
    m = re.fullmatch(r"(.*?)[_.\s-]([lr])", n) or re.fullmatch(r"([lr])[_.\s-](.*)", n)
    if m:
        a, b = m.groups()
        return (b.upper(), a) if len(b) == 1 else (a.upper(), b)
    return None, n


@dataclass(frozen=True)
class BodyLayout:
    """Where each body landmark is in a skeleton's joint array (indices into (J,)).

    spine: joint indices from the pelvis up to the neck base (inclusive), following the
    skeleton tree. Per side ('L', 'R'): hip, knee, ankle, toe, shoulder, elbow, wrist;
    clavicle may be -1 (then the shoulder hangs off the top of the spine).
    """

    pelvis: int
    neck: int
    head: int
    spine: tuple[int, ...]
    limbs: dict[str, dict[str, int]]


def _find(cands: list[tuple[int, str]], patterns: tuple[str, ...]) -> int:
    for pat in patterns:
        hits = [j for j, n in cands if re.search(pat, n)]
        if hits:
            return hits[0]
    return -1


def body_layout(names: Sequence[str], parents: Sequence[int] | NDArray[np.int_]) -> BodyLayout:
    """Map skeleton joint names (Bandai, CMU ASF, Mixamo-like patterns) to body landmarks.

    names: (J,) joint names. parents: (J,) parent index, -1 for the root.
    Raises InputError naming the first landmark that no joint name matches.
    """
    parents = np.asarray(parents, dtype=int)
    if len(names) != len(parents):
        raise InputError(f"skeleton: {len(names)} joint names but {len(parents)} parents")
    sided = [split_side(n) for n in names]
    centre = [(j, n) for j, (s, n) in enumerate(sided) if s is None]
    found: dict[str, int] = {}
    for key, pats in _CENTRE_PATTERNS.items():
        found[key] = _find(centre, pats)
    if found["pelvis"] < 0:
        roots = np.flatnonzero(parents < 0)
        found["pelvis"] = int(roots[0]) if len(roots) else -1
    limbs: dict[str, dict[str, int]] = {}
    for side in ("L", "R"):
        cands = [(j, n) for j, (s, n) in enumerate(sided) if s == side]
        limbs[side] = {key: _find(cands, pats) for key, pats in _LIMB_PATTERNS.items()}
    for key, j in found.items():
        if j < 0:
            raise InputError(f"skeleton: no joint looks like the {key} (names: {', '.join(names)})")
    for side, d in limbs.items():
        for key, j in d.items():
            if j < 0 and key not in ("clavicle", "toe"):
                raise InputError(
                    f"skeleton: no joint looks like the {key} on side {side} "
                    f"(names: {', '.join(names)})"
                )
    # spine: tree path pelvis -> neck
    path = [found["neck"]]
    while path[-1] != found["pelvis"] and parents[path[-1]] >= 0:
        path.append(int(parents[path[-1]]))
    if path[-1] != found["pelvis"]:
        # pelvis is not an ancestor of the neck (e.g. CMU root): climb from the neck to the root
        path.append(found["pelvis"])
    spine = tuple(dict.fromkeys(reversed(path)))
    return BodyLayout(
        pelvis=found["pelvis"], neck=found["neck"], head=found["head"], spine=spine, limbs=limbs
    )
