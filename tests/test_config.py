from __future__ import annotations

import tomllib

import pytest

from mocapcam.config import CONFIG_DIR, config_from_dict, load_config
from mocapcam.errors import ConfigError


def test_default_toml_matches_built_in_defaults():
    on_disk = load_config(CONFIG_DIR / "default.toml")
    assert on_disk == config_from_dict({}), (
        "configs/default.toml is out of date: regenerate it with "
        "`python -c 'from mocapcam.config import write_default_config; write_default_config()'`"
    )


@pytest.mark.parametrize(
    "mapping, message",
    [
        ({"tracker": {"n_particles": 0}}, "n_particles"),
        ({"tracker": {"n_particle": 10}}, "tracker.n_particle: unknown key"),
        ({"background": {"method": "median"}}, "method"),
        ({"kpca": {"degree": "six"}}, "kpca.degree"),
        ({"trackr": {}}, "[trackr]: unknown section"),
        ({"synth": {"camera": {"fov_min": 1e9}}}, "fov_min"),
        ({"mixture": {"init": "random"}}, "init"),
    ],
)
def test_bad_values_name_the_key(mapping, message):
    with pytest.raises(ConfigError) as e:
        config_from_dict(mapping, "test.toml")
    assert message in str(e.value)
    assert "\n" not in str(e.value)


def test_partial_file_overrides_one_key(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[tracker]\nn_particles = 200\n")
    cfg = load_config(p)
    assert cfg.tracker.n_particles == 200
    assert cfg.background == config_from_dict({}).background


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[tracker\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def test_body_model_files_parse():
    for p in sorted((CONFIG_DIR / "bodies").glob("*.toml")):
        with p.open("rb") as f:
            assert tomllib.load(f)


# ------------------------------------------------------------------ rules declared once
def _sections():
    """(section path, config class) of every section and nested table."""
    import dataclasses
    import typing

    from mocapcam.config import SECTIONS, section_class

    out = []

    def walk(path, cls):
        out.append((path, cls))
        for name, tp in typing.get_type_hints(cls).items():
            if dataclasses.is_dataclass(tp):
                walk(f"{path}.{name}", tp)

    for name in SECTIONS:
        walk(name, section_class(name))
    return out


def _numeric_fields():
    import dataclasses
    import typing

    for path, cls in _sections():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if hints[f.name] in (int, float):
                yield path, cls, f.name, hints[f.name]


def test_config_fields_are_typed():
    import typing

    from mocapcam.config import SECTIONS, Config, section_class

    classes = {section_class(n).__name__: section_class(n) for n in SECTIONS}
    for name, tp in typing.get_type_hints(Config, localns=classes).items():
        assert tp in classes.values(), name  # the section's own dataclass, not Any
    for path, cls in _sections():
        for name, tp in typing.get_type_hints(cls).items():
            assert tp is not typing.Any, f"{path}.{name}"


def test_every_number_has_a_declared_range():
    """Sizes bounded: every int key has a rule with an upper bound; every float a rule."""
    from mocapcam.config import Interval, Options

    for path, cls, name, tp in _numeric_fields():
        rule = cls.constraints.get(name)
        assert rule is not None, f"{path}.{name}: no rule in constraints"
        if tp is int:
            alts = rule if isinstance(rule, tuple) else (rule,)
            bounded = all(
                isinstance(r, Options) or not isinstance(r, Interval) or r.high is not None
                for r in alts
            )
            assert bounded, f"{path}.{name}: an integer size needs an upper bound"


@pytest.mark.parametrize("value", [float("inf"), float("-inf"), float("nan")])
def test_non_finite_floats_are_rejected_everywhere(value):
    n = 0
    for path, _cls, name, tp in _numeric_fields():
        if tp is not float:
            continue
        mapping: dict = {}
        d = mapping
        for part in path.split("."):
            d = d.setdefault(part, {})
        d[name] = value
        with pytest.raises(ConfigError) as e:
            config_from_dict(mapping, "t.toml")
        assert f"{path}.{name}" in str(e.value), str(e.value)
        n += 1
    assert n > 100  # every float key of every section, nested tables included


def test_huge_sizes_name_the_key():
    with pytest.raises(ConfigError, match=r"tracker\.n_particles: must be in \[2, 100000\]"):
        config_from_dict({"tracker": {"n_particles": 10**9}})
    with pytest.raises(ConfigError, match="history_particles . history_frames"):
        config_from_dict(
            {"tracker": {"n_particles": 500, "history_particles": 500, "history_frames": 1_000_000}}
        )


def test_cross_field_rule_shows_the_other_value():
    with pytest.raises(ConfigError, match=r"presence_on: must be in \(presence_off, 1\) "):
        config_from_dict({"tracker": {"presence_on": 0.3}})
    with pytest.raises(ConfigError, match="presence_off = 0.4"):
        config_from_dict({"tracker": {"presence_on": 0.3}})


def test_direct_construction_is_checked_too():
    from mocapcam.background import BackgroundConfig

    with pytest.raises(ConfigError, match="var_threshold"):
        BackgroundConfig(var_threshold=float("inf"))
    assert BackgroundConfig(history=100).history == 100
    assert isinstance(BackgroundConfig(var_threshold=16).var_threshold, float)


# ------------------------------------------------------------------ seeds take effect
def test_seed_option_sets_every_section_seed():
    cfg = config_from_dict({}).with_seed(11)
    for name in ("descriptor", "kpca", "mixture", "refine", "tracker", "train"):
        assert getattr(cfg, name).seed == 11, name


def _tiny_descriptors(tmp_path):
    import numpy as np

    rng = np.random.default_rng(0)
    Z = rng.gamma(1.0, size=(240, 100))
    Z /= Z.sum(axis=1, keepdims=True)
    X = Z[:, :6] * 10 + 0.01 * rng.normal(size=(240, 6))
    path = tmp_path / "d.npz"
    np.savez(path, descriptors=Z, poses=X)
    return path


@pytest.mark.parametrize("section", ["kpca", "mixture", "refine"])
def test_stage_seed_keys_take_effect_in_training(tmp_path, section):
    """Each stage's `seed` key is the seed it trains with (not overridden by [train] seed)."""
    import numpy as np

    from mocapcam.train import train_from_descriptors

    path = _tiny_descriptors(tmp_path)
    base = (
        config_from_dict({})
        .with_section("kpca", max_basis=60, n_components=8)
        .with_section("mixture", n_clusters=3, min_component_size=5)
        .with_section("refine", max_basis=60, max_memory=100, max_calibration=40)
        .with_section("train", regressor="refined" if section == "refine" else "mixture")
    )

    def arrays(cfg):
        out = tmp_path / "m.npz"
        train_from_descriptors(path, cfg).save(out)
        with np.load(out) as f:
            return {k: f[k] for k in f.files if f[k].dtype.kind == "f"}

    a = arrays(base)
    same = arrays(base.with_section("train", seed=5))  # [train] seed: not these stages'
    other = arrays(base.with_section(section, seed=5))
    assert all(np.array_equal(a[k], same[k]) for k in a)
    assert any(a[k].shape != other[k].shape or not np.array_equal(a[k], other[k]) for k in a)


def test_tracker_seed_key_takes_effect(small_model_path):
    from mocapcam.model import PoseModel
    from mocapcam.pipeline import Pipeline

    model = PoseModel.load(small_model_path)
    cfg = config_from_dict({}).with_section("tracker", seed=7)
    assert Pipeline(model, cfg).tracker.seed == 7
    assert Pipeline(model, cfg, seed=3).tracker.seed == 3  # an explicit seed still wins
