"""Configuration: TOML files in `configs/`, read with tomllib into frozen dataclasses.

Every section is a frozen dataclass owned by the module that uses it; this module only
knows how to build them from a mapping, rejecting unknown keys and bad values with an error
that names the key (``"[tracker] n_particles: must be >= 1, got 0"``).
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError

T = TypeVar("T")

#: Folder holding default.toml and bodies/*.toml (the repository's top-level configs/).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
#: Mocap the default dataset is rendered from (the shared Bandai-Namco dataset-1 BVH files).
DEFAULT_MOCAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "bandai-1"


def check(cond: bool, key: str, msg: str, value: Any) -> None:
    """Raise ConfigError("key: msg, got value") unless cond."""
    if not cond:
        raise ConfigError(f"{key}: {msg}, got {value!r}")


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return build(tp, value, key)
    if origin in (tuple,):
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {value!r}")
        return tuple(_coerce(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        errors = []
        for a in args:
            try:
                return _coerce(a, value, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0])
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(f"{key}: must be one of {list(allowed)}, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def build(cls: type[T], mapping: dict[str, Any], where: str = "") -> T:
    """Build dataclass `cls` from `mapping`; unknown keys and bad values raise ConfigError.

    The dataclass's own ``__post_init__`` validates ranges and may raise ConfigError or
    ValueError; a ValueError is re-raised as ConfigError prefixed with the section name.
    """
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(f"{prefix}{unknown[0]}: unknown key (known: {', '.join(sorted(fields))})")
    kwargs = {k: _coerce(hints[k], v, f"{prefix}{k}") for k, v in mapping.items()}
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(f"{prefix}{e}" if where and not str(e).startswith(prefix) else str(e))
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{prefix}{e}") from None


def replace(obj: T, where: str = "", **changes: Any) -> T:
    """dataclasses.replace with the same validation and key naming as `build`."""
    mapping = {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}  # type: ignore[arg-type]
    mapping.update({k: v for k, v in changes.items() if v is not None})
    return build(type(obj), mapping, where)


def to_dict(obj: Any) -> dict[str, Any]:
    """A dataclass config as plain JSON/TOML-able data."""
    return dataclasses.asdict(obj)


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: config file not found")
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: not valid TOML ({e})") from None


# ------------------------------------------------------------------------ the whole config
#: section name -> (module, class). Each section's dataclass lives with the stage using it.
SECTIONS: dict[str, tuple[str, str]] = {
    "background": ("mocapcam.background", "BackgroundConfig"),
    "descriptor": ("mocapcam.descriptor", "DescriptorConfig"),
    "kpca": ("mocapcam.kpca", "KPCAConfig"),
    "mixture": ("mocapcam.mixture", "MixtureConfig"),
    "refine": ("mocapcam.refine", "RefineConfig"),
    "dynamics": ("mocapcam.dynamics", "DynamicsConfig"),
    "tracker": ("mocapcam.tracker", "TrackerConfig"),
    "synth": ("mocapcam.synth", "SynthConfig"),
    "synth_video": ("mocapcam.synth", "SynthVideoConfig"),
    "train": ("mocapcam.train", "TrainConfig"),
    "run": ("mocapcam.pipeline", "RunConfig"),
}


def section_class(name: str) -> type:
    import importlib

    module, cls = SECTIONS[name]
    return getattr(importlib.import_module(module), cls)


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole pipeline/training configuration: one frozen dataclass per section."""

    background: Any
    descriptor: Any
    kpca: Any
    mixture: Any
    refine: Any
    dynamics: Any
    tracker: Any
    synth: Any
    synth_video: Any
    train: Any
    run: Any

    def to_dict(self) -> dict[str, Any]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def with_section(self, name: str, **changes: Any) -> Config:
        return dataclasses.replace(self, **{name: replace(getattr(self, name), name, **changes)})


def config_from_dict(mapping: dict[str, Any], source: str = "config") -> Config:
    unknown = sorted(set(mapping) - set(SECTIONS))
    if unknown:
        raise ConfigError(
            f"{source}: [{unknown[0]}]: unknown section (known: {', '.join(SECTIONS)})"
        )
    sections = {}
    for name in SECTIONS:
        table = mapping.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {name}: expected a table, got {table!r}")
        try:
            sections[name] = build(section_class(name), table, name)
        except ConfigError as e:
            raise ConfigError(f"{source}: {e}") from None
    return Config(**sections)


def load_config(path: str | Path | None = None) -> Config:
    """Read a config TOML (default: configs/default.toml, or the built-in defaults)."""
    if path is None:
        default = CONFIG_DIR / "default.toml"
        if not default.is_file():
            return config_from_dict({}, "defaults")
        path = default
    return config_from_dict(read_toml(path), str(path))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def dump_toml(mapping: dict[str, Any], comments: dict[str, str] | None = None) -> str:
    """Nested dict of tables -> TOML text (what `mocapcam` writes as configs/default.toml)."""
    out: list[str] = []

    def table(name: str, d: dict[str, Any]) -> None:
        out.append(f"[{name}]")
        if comments and name in comments:
            out.extend(f"# {line}" for line in comments[name].splitlines())
        subs = {}
        for k, v in d.items():
            if isinstance(v, dict):
                subs[k] = v
            elif v is not None:
                out.append(f"{k} = {_toml_value(v)}")
        out.append("")
        for k, v in subs.items():
            table(f"{name}.{k}", v)

    for name, d in mapping.items():
        table(name, d)
    return "\n".join(out)


def write_default_config(path: str | Path | None = None) -> Path:
    """Write the built-in defaults as configs/default.toml (keeps file and code in step)."""
    cfg = config_from_dict({}, "defaults")
    doc = {name: (section_class(name).__doc__ or name).strip().splitlines()[0] for name in SECTIONS}
    text = (
        "# mocapcam default pipeline / training configuration.\n"
        "# Every key is optional: a missing key takes the built-in default; an unknown key or a\n"
        "# bad value is an error naming the key. Each [table] is the config dataclass of one\n"
        "# stage (its docstring documents every field). Regenerate with\n"
        "#   python -c 'from mocapcam.config import write_default_config; write_default_config()'\n\n"
        + dump_toml(cfg.to_dict(), doc)
    )
    p = Path(path) if path is not None else CONFIG_DIR / "default.toml"
    p.write_text(text)
    return p
