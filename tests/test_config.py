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
        config_from_dict({"tracker": {"history_particles": 500, "history_frames": 1_000_000}})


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
