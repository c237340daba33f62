"""Configuration: TOML files in `configs/`, read with tomllib into frozen dataclasses.

Every section is a frozen dataclass owned by the module that uses it. Each rule about a
value is declared once (scikit-learn's `_parameter_constraints`):

- its type by the field's annotation (``int``, ``float``, ``bool``, ``str``, a
  ``Literal[...]`` of allowed strings, ``tuple[...]``, ``X | None``, a nested config);
- its range in the class's ``constraints`` mapping, field name -> `Interval`, `Options`,
  `Odd`, `Each` (per element of a tuple) or a tuple of them (any of them may hold);
  an `Interval` bound may name another field (``Interval("r_inner", 50.0, "right")``);

and checked by one function, `validate(obj)`, which every config's ``__post_init__``
calls. Floats must be finite (NaN never; infinity only where an `Interval` bound is
infinite); every integer size has an upper bound. This module builds configs from a
mapping, rejecting unknown keys and bad values with an error that names the key
(``"tracker.n_particles: must be in [1, 100000], got 0"``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar

from .errors import ConfigError

if TYPE_CHECKING:
    from .background import BackgroundConfig
    from .descriptor import DescriptorConfig
    from .dynamics import DynamicsConfig
    from .kpca import KPCAConfig
    from .mixture import MixtureConfig
    from .pipeline import RunConfig
    from .refine import RefineConfig
    from .synth import SynthConfig, SynthVideoConfig
    from .synthesis import SynthesisConfig
    from .tracker import TrackerConfig
    from .train import TrainConfig

T = TypeVar("T")

#: Folder holding default.toml and bodies/*.toml: the repository's top-level configs/,
#: which the package reaches through the link mocapcam/configs (a wheel holds a copy).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
#: Mocap the default dataset is rendered from (the shared Bandai-Namco dataset-1 BVH files).
DEFAULT_MOCAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap" / "bandai-1"


def check(cond: bool, key: str, msg: str, value: Any) -> None:
    """Raise ConfigError("key: msg, got value") unless cond."""
    if not cond:
        raise ConfigError(f"{key}: {msg}, got {value!r}")


# ------------------------------------------------------------------------ value rules
Bound = float | str | None


def _fmt(b: Bound) -> str:
    if isinstance(b, float) and b.is_integer() and abs(b) < 1e15:
        return str(int(b))
    return str(b)


@dataclass(frozen=True)
class Interval:
    """low .. high (None: unbounded; a str: the value of that field); closed: which ends
    belong to it ("both", "left", "right", "neither")."""

    low: Bound = None
    high: Bound = None
    closed: Literal["both", "left", "right", "neither"] = "both"

    def _bound(self, b: Bound, obj: object) -> float | None:
        return getattr(obj, b) if isinstance(b, str) else b

    def holds(self, v: Any, obj: object) -> bool:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
            return False
        lo, hi = self._bound(self.low, obj), self._bound(self.high, obj)
        left, right = self.closed in ("both", "left"), self.closed in ("both", "right")
        if lo is not None and not (v >= lo if left else v > lo):
            return False
        return hi is None or (v <= hi if right else v < hi)

    def allows_infinity(self) -> bool:
        return self.low == -math.inf or self.high == math.inf

    def __str__(self) -> str:
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            left = "[" if self.closed in ("both", "left") else "("
            right = "]" if self.closed in ("both", "right") else ")"
            return f"in {left}{_fmt(lo)}, {_fmt(hi)}{right}"
        if lo is not None:
            return (">= " if self.closed in ("both", "left") else "> ") + _fmt(lo)
        if hi is not None:
            return ("<= " if self.closed in ("both", "right") else "< ") + _fmt(hi)
        return "any number"


@dataclass(frozen=True)
class Options:
    """Particular values besides a range (``Options(0)``: 0 = off)."""

    values: tuple[Any, ...]

    def __init__(self, *values: Any) -> None:
        object.__setattr__(self, "values", values)

    def holds(self, v: Any, obj: object) -> bool:
        return not isinstance(v, bool) and v in self.values

    def allows_infinity(self) -> bool:
        return any(isinstance(x, float) and math.isinf(x) for x in self.values)

    def __str__(self) -> str:
        vals = [_fmt(x) if isinstance(x, (int, float)) else repr(x) for x in self.values]
        return vals[0] if len(vals) == 1 else ", ".join(vals[:-1]) + " or " + vals[-1]


@dataclass(frozen=True)
class Odd:
    """An odd integer in [low, high] (kernel sides)."""

    low: int = 1
    high: int = 99

    def holds(self, v: Any, obj: object) -> bool:
        return isinstance(v, int) and v % 2 == 1 and self.low <= v <= self.high

    def allows_infinity(self) -> bool:
        return False

    def __str__(self) -> str:
        return f"an odd number in [{self.low}, {self.high}]"


@dataclass(frozen=True)
class Each:
    """`rule` for every element of a tuple; increasing: elements in non-decreasing order."""

    rule: Any
    increasing: bool = False

    def holds(self, v: Any, obj: object) -> bool:  # the elements are checked one by one
        return True

    def allows_infinity(self) -> bool:
        return _allows_infinity(self.rule)

    def __str__(self) -> str:
        return f"each {_describe(self.rule)}" + (", in increasing order" if self.increasing else "")


Rule = Interval | Options | Odd | Each | tuple


def _alternatives(rule: Rule) -> tuple[Any, ...]:
    return rule if isinstance(rule, tuple) else (rule,)


def _describe(rule: Rule) -> str:
    return " or ".join(str(r) for r in _alternatives(rule))


def _allows_infinity(rule: Rule | None) -> bool:
    return rule is not None and any(r.allows_infinity() for r in _alternatives(rule))


def _check_value(rule: Rule | None, v: Any, key: str, obj: object) -> None:
    """ConfigError naming `key` unless v is finite (where it must be) and satisfies `rule`."""
    if isinstance(v, float) and not math.isfinite(v) and not _allows_infinity(rule):
        raise ConfigError(f"{key}: must be a finite number, got {v!r}")
    if rule is None:
        return
    alts = _alternatives(rule)
    if isinstance(alts[0], Each):
        each = alts[0]
        for i, x in enumerate(v):
            _check_value(each.rule, x, f"{key}[{i}]", obj)
        if each.increasing and any(b < a for a, b in itertools.pairwise(v)):
            raise ConfigError(f"{key}: must be in increasing order, got {v!r}")
        return
    if not any(r.holds(v, obj) for r in alts):
        refs = [b for r in alts if isinstance(r, Interval) for b in (r.low, r.high)]
        values = ", ".join(f"{b} = {getattr(obj, b)!r}" for b in refs if isinstance(b, str))
        raise ConfigError(
            f"{key}: must be {_describe(rule)}{f' ({values})' if values else ''}, got {v!r}"
        )


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _kind(tp: Any) -> str:
    """How an annotation reads in a message: "a number", "one of ['auto']"."""
    if typing.get_origin(tp) is Literal:
        return f"one of {list(typing.get_args(tp))}"
    names = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
    return names.get(tp, "a list" if typing.get_origin(tp) is tuple else "a table")


def _typed(tp: Any, value: Any, key: str) -> Any:
    """`value` checked against annotation `tp` (ints become floats, lists tuples,
    tables nested configs); ConfigError naming `key` when it does not fit."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: expected a table, got {value!r}")
        return build(tp, value, key)
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(args[0], v, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(f"{key}: expected {len(args)} values, got {value!r}")
        return tuple(_typed(a, v, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in typing.get_args(tp):
            return None
        kinds = [a for a in typing.get_args(tp) if a is not type(None)]
        for a in kinds:
            try:
                return _typed(a, value, key)
            except ConfigError:
                pass
        raise ConfigError(f"{key}: expected {' or '.join(map(_kind, kinds))}, got {value!r}")
    if origin is Literal:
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


def validate(obj: Any) -> None:
    """Check every field of config dataclass `obj` against its annotation and its rule in
    ``type(obj).constraints`` (see the module docstring); called by each ``__post_init__``.
    Normalises in place (ints of float fields to floats, lists to tuples)."""
    cls = type(obj)
    hints = _hints(cls)
    rules: dict[str, Rule] = getattr(cls, "constraints", {})
    names = {f.name for f in dataclasses.fields(obj)}
    stray = sorted(set(rules) - names)
    if stray:
        raise TypeError(f"{cls.__name__}.constraints names no field: {stray}")
    fields = [f.name for f in dataclasses.fields(obj)]
    for name in fields:  # types and finiteness first: rules may refer to other fields
        value = getattr(obj, name)
        typed = _typed(hints[name], value, name)
        if typed is not value:
            object.__setattr__(obj, name, typed)
        finite = not isinstance(typed, float) or math.isfinite(typed)
        if not finite and not _allows_infinity(rules.get(name)):
            raise ConfigError(f"{name}: must be a finite number, got {typed!r}")
    for name in fields:
        value = getattr(obj, name)
        if value is not None:
            _check_value(rules.get(name), value, name, obj)


def _printable(name: object) -> str:
    """A key as it reads in a one-line message (quoted when it holds a newline or such)."""
    s = str(name)
    return s if s.isprintable() and s.strip() == s and s else repr(s)


def build(cls: type[T], mapping: dict[str, Any], where: str = "") -> T:
    """Build dataclass `cls` from `mapping`; unknown keys and bad values raise ConfigError
    naming the key, prefixed with `where` (the section)."""
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    prefix = f"{where}." if where else ""
    unknown = sorted(set(mapping) - fields)
    if unknown:
        known = ", ".join(sorted(fields))
        raise ConfigError(f"{prefix}{_printable(unknown[0])}: unknown key (known: {known})")
    try:
        return cls(**mapping)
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
    "synthesis": ("mocapcam.synthesis", "SynthesisConfig"),
}


def section_class(name: str) -> type:
    import importlib

    module, cls = SECTIONS[name]
    return getattr(importlib.import_module(module), cls)


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole pipeline/training configuration: one frozen dataclass per section."""

    background: BackgroundConfig
    descriptor: DescriptorConfig
    kpca: KPCAConfig
    mixture: MixtureConfig
    refine: RefineConfig
    dynamics: DynamicsConfig
    tracker: TrackerConfig
    synth: SynthConfig
    synth_video: SynthVideoConfig
    train: TrainConfig
    run: RunConfig
    synthesis: SynthesisConfig

    def to_dict(self) -> dict[str, Any]:
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def with_section(self, name: str, **changes: Any) -> Config:
        return dataclasses.replace(self, **{name: replace(getattr(self, name), name, **changes)})

    def with_seed(self, seed: int) -> Config:
        """Every section's `seed` set to `seed` (what `--seed` does)."""
        cfg = self
        for name in SECTIONS:
            if any(f.name == "seed" for f in dataclasses.fields(getattr(self, name))):
                cfg = cfg.with_section(name, seed=int(seed))
        return cfg


def config_from_dict(mapping: dict[str, Any], source: str = "config") -> Config:
    unknown = sorted(set(mapping) - set(SECTIONS))
    if unknown:
        raise ConfigError(
            f"{source}: [{_printable(unknown[0])}]: unknown section (known: {', '.join(SECTIONS)})"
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
        "#   python -c 'from mocapcam.config import write_default_config; "
        "write_default_config()'\n\n" + dump_toml(cfg.to_dict(), doc)
    )
    p = Path(path) if path is not None else CONFIG_DIR / "default.toml"
    p.write_text(text)
    return p
