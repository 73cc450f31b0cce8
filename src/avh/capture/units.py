"""Length units of a studio's files, and the check that a body's size is a person's, in metres.

Scans come in metres, centimetres or millimetres; avh works in metres. A size outside
:data:`PLAUSIBLE_M` in metres is refused with the unit that would make it a person's size, so a scan in
millimetres read as metres (a 1750 m tall body) says "looks like millimetres: --units mm"."""

from __future__ import annotations

import math
import os

import numpy as np

from avh.errors import AvhError

UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}
"""Metres per unit."""
UNIT_NAMES = {"mm": "millimetres", "cm": "centimetres", "m": "metres"}
PLAUSIBLE_M = (0.3, 3.0)
"""The longest side (metres) of a person's bounding box, standing, crouching or with arms raised."""


def likely_unit(size_m: float, units: str) -> str | None:
    """The unit in which ``size_m`` (read in ``units``) would be a person's size, if any."""
    raw = size_m / UNITS[units]
    fits = [u for u, s in UNITS.items() if PLAUSIBLE_M[0] <= raw * s <= PLAUSIBLE_M[1]]
    return min(fits, key=lambda u: abs(math.log(raw * UNITS[u] / 1.7)), default=None)


def check_size(
    vertices: np.ndarray, what: str | os.PathLike, units: str = "m", option: str = "--units"
) -> float:
    """The longest side (metres) of ``vertices``' bounding box; :class:`AvhError` naming ``what`` if it is
    not a person's size, with the unit that would make it one."""
    v = np.asarray(vertices, np.float64)
    size = float((v.max(axis=0) - v.min(axis=0)).max()) if len(v) else 0.0
    if PLAUSIBLE_M[0] <= size <= PLAUSIBLE_M[1]:
        return size
    unit = likely_unit(size, units) if size > 0 else None
    lo, hi = PLAUSIBLE_M
    measured = f"{what}: the body measures {size:.4g} m along its longest side (read in {UNIT_NAMES[units]})"
    if unit is None:
        raise AvhError(f"{measured}, not a person's {lo:g}–{hi:g} m in mm, cm or m")
    raise AvhError(f"{measured}: looks like {UNIT_NAMES[unit]}: {option} {unit}")
