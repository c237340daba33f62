"""One small error hierarchy. The CLI prints these as one line and exits non-zero."""

from __future__ import annotations


class MocapcamError(Exception):
    """Base class of every error mocapcam raises on purpose."""

    exit_code = 2


class ConfigError(MocapcamError):
    """A configuration file or value is wrong (the message names the key)."""


class InputError(MocapcamError):
    """An input file or stream is missing, unreadable, truncated or of the wrong kind."""


class MotionFormatError(InputError):
    """A BVH / ASF / AMC file cannot be parsed."""


class ModelError(MocapcamError):
    """A model file is missing arrays, of another format version, or used before fitting."""


class ShapeError(MocapcamError, ValueError):
    """An array argument has the wrong shape, dtype or values."""


class NotFittedError(ModelError):
    """An estimator was used before `fit`."""
