"""One small error hierarchy. The CLI prints these as one line and exits non-zero.

Exit codes of the `mocapcam` command (README "Exit codes"): each error class carries its
own, so a script can tell a mistake on the command line from a file it could not write.

====  ==========================================================================
code  meaning
====  ==========================================================================
0     success
1     internal error (a bug: the traceback is printed; please report it)
2     usage: bad command line or configuration (`UsageError`, `ConfigError`)
3     input: a file, stream or model missing, unreadable or invalid (`InputError`,
      `ModelError`, `ShapeError`)
4     output: an output cannot be written (a folder, no permission, disk full, the
      same file as an input or another output, in use by another run) (`OutputError`)
5     viewer: a Rerun viewer could not be reached or started (`ViewerError`)
130   interrupted (Ctrl-C or SIGTERM); finished outputs are kept, partial ones are
      left under their `.partial` name
====  ==========================================================================
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_INPUT = 3
EXIT_OUTPUT = 4
EXIT_VIEWER = 5
EXIT_INTERRUPTED = 130


class MocapcamError(Exception):
    """Base class of every error mocapcam raises on purpose."""

    exit_code = EXIT_USAGE


class UsageError(MocapcamError):
    """Options that do not fit together or do not fit the input (not caught by argparse)."""


class ConfigError(MocapcamError):
    """A configuration file or value is wrong (the message names the key)."""


class InputError(MocapcamError):
    """An input file or stream is missing, unreadable, truncated or of the wrong kind."""

    exit_code = EXIT_INPUT


class MotionFormatError(InputError):
    """A BVH / ASF / AMC file cannot be parsed."""


class ModelError(MocapcamError):
    """A model file is missing arrays, of another format version, or used before fitting."""

    exit_code = EXIT_INPUT


class ShapeError(MocapcamError, ValueError):
    """An array argument has the wrong shape, dtype or values."""

    exit_code = EXIT_INPUT


class NotFittedError(ModelError):
    """An estimator was used before `fit`."""


class OutputError(MocapcamError):
    """An output cannot be written: the message names the path and the reason."""

    exit_code = EXIT_OUTPUT


class ViewerError(MocapcamError):
    """A Rerun viewer could not be reached (`--connect`) or started (`--spawn`)."""

    exit_code = EXIT_VIEWER


def first_line(error: BaseException) -> str:
    """The first line of an exception's message (a library's multi-line error as one line),
    or its type's name when the message is empty."""
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__
