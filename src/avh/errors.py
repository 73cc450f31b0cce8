"""The error types that the CLI reports as a single line, without a traceback, and checks that raise
them."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import numpy as np


class AvhError(Exception):
    """A problem with the user's input or environment, worded for the user: what file, what is wrong."""


class OptionError(AvhError):
    """A setting with a value its stage cannot use; ``field`` is the config field, which the command line
    turns into the option's name."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field = field
        self.problem = problem

    def __reduce__(self) -> tuple[type[OptionError], tuple[str, str]]:
        """Pickled by its fields, so that it crosses from a worker process as itself."""
        return OptionError, (self.field, self.problem)


def finite_array(value: object, what: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float32 array, or an :class:`AvhError` saying that ``what`` (e.g. "FILE: 'pose'")
    is not numeric, has the wrong shape, or holds NaN or infinite values."""
    try:
        array = np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError):
        raise AvhError(f"{what} is not numeric") from None
    if shape is not None and array.shape != shape:
        raise AvhError(f"{what} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise AvhError(f"{what} contains NaN or infinite values")
    return array


_PROBLEMS = {
    errno.EISDIR: "is a folder, not a file",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.ENOENT: "not found",
    errno.ENAMETOOLONG: "name too long",
    errno.ELOOP: "too many levels of symbolic links",
}


def os_error_message(exc: OSError) -> str:
    """One line naming the path and the problem of an OS error (the destination of a failed rename; a
    file in the way where a folder is needed)."""
    name = exc.filename2 if exc.filename2 is not None else exc.filename
    if name is None:
        return exc.strerror or str(exc)
    path = Path(os.fsdecode(name))
    if exc.errno in (errno.ENOTDIR, errno.EEXIST):
        blocking = next((p for p in (path, *path.parents) if p.is_file()), None)
        if blocking is not None:
            return f"{blocking}: is a file, not a folder"
    return f"{path}: {os_problem(exc)}"


def os_problem(exc: OSError) -> str:
    """What went wrong in an OS error, in words, without the path."""
    return _PROBLEMS.get(exc.errno or 0, exc.strerror or str(exc))
