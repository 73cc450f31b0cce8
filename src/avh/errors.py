"""The one error type that the CLI reports as a single line, without a traceback, and a check that
raises it."""

from __future__ import annotations

import numpy as np


class AvhError(Exception):
    """A problem with the user's input or environment, worded for the user: what file, what is wrong."""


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
