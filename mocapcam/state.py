"""Fitted state <-> plain arrays: the one persistence helper of the fitted objects.

A fitted object stores its learned attributes (names ending in `_`) under
`prefix + name.rstrip("_")`, and its config as a JSON string under `prefix + "config"`.
Reading back checks that every array is there, that numeric arrays are finite and that the
config fits this version; each failure is a one-line ModelError naming the array.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray

from .errors import ConfigError, ModelError

__all__ = ["config_from_json", "read_state", "write_state"]

T = TypeVar("T")


def write_state(
    obj: object,
    prefix: str,
    names: Iterable[str],
    cfg: object | None = None,
    float32: bool = False,
) -> dict[str, NDArray[Any]]:
    """The attributes `names` of `obj` as arrays keyed `prefix + name.rstrip("_")`, plus the
    dataclass `cfg` as JSON under `prefix + "config"`. float32: store float64 arrays of
    more than one element as float32 (halves the file; scalars stay float64)."""
    out: dict[str, NDArray[Any]] = {}
    for name in names:
        a = np.asarray(getattr(obj, name))
        if float32 and a.dtype == np.float64 and a.ndim > 0:
            a = a.astype(np.float32)
        out[prefix + name.rstrip("_")] = a
    if cfg is not None:
        out[prefix + "config"] = np.asarray(json.dumps(dataclasses.asdict(cfg)))
    return out


def read_state(
    arrays: Mapping[str, NDArray[Any]],
    prefix: str,
    names: Iterable[str],
    what: str,
    may_be_nan: Iterable[str] = (),
) -> dict[str, NDArray[Any]]:
    """{name: array} for the attributes `names` stored under `prefix`. A missing array, or a
    numeric one holding NaN or inf (unless its name is in may_be_nan, where NaN means "not
    set"), is a ModelError naming it ("<what> state: ...")."""
    out = {}
    nan_ok = set(may_be_nan)
    for name in names:
        key = prefix + name.rstrip("_")
        if key not in arrays:
            raise ModelError(f"{what} state: missing array '{key}'")
        a = np.asarray(arrays[key])
        if not np.issubdtype(a.dtype, np.number):
            out[name] = a
            continue
        if np.any(np.isinf(a) if name in nan_ok else ~np.isfinite(a)):
            raise ModelError(f"{what} state: array '{key}' holds NaN or inf values")
        out[name] = a
    return out


def config_from_json(cls: type[T], value: object, what: str) -> T:
    """Rebuild a stored config dataclass; unknown or invalid keys are a ModelError."""
    try:
        mapping = json.loads(str(value))
        if not isinstance(mapping, dict):
            raise TypeError("not a JSON object")
        return cls(**mapping)
    except (TypeError, ValueError, ConfigError) as e:
        raise ModelError(f"{what} state: stored config does not fit this version ({e})") from None
