"""Outputs that are never lost: every output file is written under a temporary name beside
its target and renamed into place only when the run succeeds.

- `check_outputs(outputs, inputs)` refuses, before anything is opened, an output that is
  also an input (it would be overwritten while being read), two outputs on one path, and
  an output that is an existing folder.
- `OutputFile(target)` is a context manager: it takes a lock file beside the target (a
  second run on the same output is refused with a clear line; the lock is an advisory
  `flock`, released by the kernel if the process dies), gives the writer the partial path
  (`walk.rrd` -> `walk.partial.rrd`: the suffix is kept so that viewers still open it), and
  on a clean exit renames it onto the target. On an error or an interrupt the previous
  target is untouched and the partial file stays under its `.partial` name.
- `hold_locks({label: target})` takes only the locks, for a command that writes outputs at
  its end (exports after a run, eval-track's CSV and plot): a second run on the same
  output is refused at the start, not after the work; the command's own `OutputFile` /
  `write_atomically` of those targets (same thread) then write under the held lock.

Every failure is an `OutputError` naming the path and the reason (exit code 4).
"""

from __future__ import annotations

import errno
import fcntl
import logging
import os
from collections.abc import Callable, Iterable, Mapping
from contextlib import ExitStack
from pathlib import Path
from types import TracebackType
from typing import Self

from .errors import OutputError

log = logging.getLogger("mocapcam")

__all__ = [
    "OutputFile",
    "OutputLock",
    "check_outputs",
    "hold_locks",
    "os_error_reason",
    "partial_path",
    "write_atomically",
]

#: Lock files held by this process: (resolved lock path, thread id) -> [fd, holders].
_HELD: dict[tuple[Path, int], list[int]] = {}


def partial_path(target: str | Path) -> Path:
    """Where an output is written while the run goes: `a/walk.rrd` -> `a/walk.partial.rrd`."""
    t = Path(target)
    return t.with_name(f"{t.stem}.partial{t.suffix}")


def lock_path(target: str | Path) -> Path:
    t = Path(target)
    return t.with_name(f".{t.name}.lock")


def os_error_reason(e: OSError) -> str:
    """Short reason of an OSError for a one-line message ("disk full", "permission denied")."""
    reasons = {
        errno.ENOSPC: "no space left on the device (disk full)",
        errno.EDQUOT: "disk quota exceeded",
        errno.EFBIG: "file too large for this file system or limit",
        errno.EROFS: "read-only file system",
        errno.EACCES: "permission denied",
        errno.EPERM: "operation not permitted",
        errno.EISDIR: "is a folder",
        errno.ENOTDIR: "a parent is not a folder",
        errno.ENOENT: "no such file or folder",
    }
    return reasons.get(e.errno or -1, e.strerror or str(e))


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_outputs(
    outputs: Mapping[str, str | Path | None], inputs: Iterable[str | Path | None] = ()
) -> dict[str, Path]:
    """Refuse clashing outputs before anything is opened; returns {label: path} of the given ones.

    outputs: label (e.g. "--out") -> path or None. inputs: the run's input paths (video,
    model, ground truth...). Raises OutputError naming the labels and the path when an
    output is an input, when two outputs share a path, or when an output is a folder.
    """
    given = {k: Path(v) for k, v in outputs.items() if v is not None}
    ins = [Path(p) for p in inputs if p is not None]
    seen: dict[Path, str] = {}
    for label, path in given.items():
        for src in ins:
            if _same_file(path, src):
                raise OutputError(
                    f"{label} {path}: is also an input of this run (it would be overwritten "
                    "while it is read); choose another output path"
                )
        key = path.resolve()
        if key in seen:
            raise OutputError(f"{label} {path}: the same file as {seen[key]}; give distinct paths")
        seen[key] = label
        if path.is_dir():
            raise OutputError(f"{label} {path}: is a folder (expected a file path)")
    return given


class OutputLock:
    """The lock file beside an output target (`.walk.rrd.lock`): an advisory `flock`, so a
    second mocapcam run on the same target is refused with one line (naming the holder's
    pid); the kernel releases it if the process dies. share: writers of the same target
    in this thread while it is held (`OutputFile`, `write_atomically`) write under it
    instead of being refused (`hold_locks` around a command that writes at its end)."""

    def __init__(self, target: str | Path, label: str = "output", share: bool = False) -> None:
        self.target = Path(target)
        self.label = label
        self.lock = lock_path(self.target)
        self.share = share
        self._key: tuple[Path, int] | None = None
        self._fd: int | None = None

    def describe(self, reason: str) -> str:
        return f"{self.label} {self.target}: {reason}"

    def __enter__(self) -> Self:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> None:
        if self.target.is_dir():
            raise OutputError(self.describe("is a folder (expected a file path)"))
        try:
            self.target.parent.mkdir(parents=True, exist_ok=True)
        except FileExistsError:
            raise OutputError(self.describe("a parent of it is a file, not a folder")) from None
        except OSError as e:
            raise OutputError(
                self.describe(f"cannot create its folder ({os_error_reason(e)})")
            ) from None
        import threading

        key = (self.lock.resolve(), threading.get_ident())
        held = _HELD.get(key)
        if held is not None:  # shared by a hold_locks of this thread around the command
            held[1] += 1
            self._key = key
        elif self.share:
            _HELD[key] = [self._take(), 1]
            self._key = key
        else:
            self._fd = self._take()

    def _take(self) -> int:
        """The lock file's descriptor, flock'ed (OutputError when another run holds it)."""
        for _ in range(10):
            try:
                fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise OutputError(
                    self.describe(f"cannot write there ({os_error_reason(e)})")
                ) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
                os.close(fd)
                owner = f" (pid {pid})" if pid else ""
                raise OutputError(
                    self.describe(
                        f"is being written by another mocapcam run{owner}; lock file {self.lock}"
                    )
                ) from None
            try:  # the lock file may have been removed by its last owner meanwhile: retry
                same = os.fstat(fd).st_ino == os.stat(self.lock).st_ino
            except FileNotFoundError:
                same = False
            if same:
                try:
                    os.ftruncate(fd, 0)
                    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                except OSError:
                    pass  # the pid is only for the message; a full disk must not stop us here
                return fd
            os.close(fd)
        raise OutputError(self.describe(f"cannot take the lock file {self.lock}"))

    def release(self) -> None:
        key, self._key = self._key, None
        fd, self._fd = self._fd, None
        held = _HELD.get(key) if key is not None else None
        if held is not None:
            held[1] -= 1
            if held[1] > 0:
                return
            del _HELD[key]  # type: ignore[arg-type]
            fd = held[0]
        if fd is None:
            return
        try:
            self.lock.unlink(missing_ok=True)
        finally:
            os.close(fd)


def hold_locks(outputs: Mapping[str, str | Path | None]) -> ExitStack:
    """An ExitStack holding the `OutputLock` of every given output ({label: path or None})."""
    stack = ExitStack()
    try:
        for label, path in outputs.items():
            if path is not None:
                stack.enter_context(OutputLock(path, label, share=True))
    except BaseException:
        stack.close()
        raise
    return stack


class OutputFile:
    """One output file written atomically (see the module docstring).

    `path` is where the writer writes (the partial name); `target` the final name.
    """

    def __init__(self, target: str | Path, label: str = "output") -> None:
        self.target = Path(target)
        self.label = label
        self.path = partial_path(self.target)
        self._lock = OutputLock(self.target, label)
        self.lock = self._lock.lock
        self.committed = False

    def describe(self, reason: str) -> str:
        return f"{self.label} {self.target}: {reason}"

    # ------------------------------------------------------------------ life cycle
    def __enter__(self) -> Self:
        self._lock.acquire()
        try:
            self.path.unlink(missing_ok=True)  # a partial file of an earlier failed run
        except OSError as e:
            self._lock.release()
            raise OutputError(
                self.describe(f"cannot replace {self.path} ({os_error_reason(e)})")
            ) from None
        return self

    def commit(self) -> None:
        """Rename the finished partial file onto the target."""
        if not self.path.exists():
            raise OutputError(self.describe(f"the writer left no file at {self.path}"))
        try:
            os.replace(self.path, self.target)
        except OSError as e:
            raise OutputError(
                self.describe(f"cannot rename {self.path} ({os_error_reason(e)})")
            ) from None
        self.committed = True

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if exc_type is None:
                self.commit()
            elif self.path.exists():
                if self.path.stat().st_size > 0:
                    log.warning("mocapcam: partial output kept at %s", self.path)
                else:
                    self.path.unlink(missing_ok=True)
        finally:
            self._lock.release()


def write_atomically(
    target: str | Path, write: Callable[[Path], object], label: str = "--out"
) -> Path:
    """`write(path)` into the partial name of `target` under its lock, renamed on success;
    an OSError on the way becomes an OutputError naming `label`, the path and the reason."""
    out = OutputFile(target, label)
    with out:
        try:
            write(out.path)
        except OSError as e:
            raise OutputError(out.describe(f"cannot write ({os_error_reason(e)})")) from None
    return out.target
