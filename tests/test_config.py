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
