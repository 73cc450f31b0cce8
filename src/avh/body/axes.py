"""A motion's world: its up axis and front, the rotation between two worlds, and the upright guard.

A world is named by two signed axes, ``up`` and ``front`` (``"x"``, ``"-y"``, ...); its left is
``up × front``. The formats' own worlds (docs/design.md §1):

- SMPL's native frame, and BVH: Y up, front +Z (``SMPL_WORLD``).
- AMASS: Z up (all of AMASS; its bodies stand on z = 0), front −Y: the SMPL frame turned +90° about X.
- EasyMocap's SMPL output: the calibration's world, whose Z axis EasyMocap sets up (the chessboard on
  the floor, ``easymocap/annotator/chessboard.py``: "z axis up"); front −Y. Its monocular demos write
  the camera's frame (Y down) instead: declare that with ``world_up="-y"``.
- anny: Z up, front −Y (``ANNY_WORLD``).

The **upright guard** compares a declared up axis with the body itself: over a sequence the feet-to-head
direction of a standing, walking or dancing body points up, so when its mean points along another axis,
the declared world is wrong, and the data is refused with the axis it looks like.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avh.errors import AvhError

AXES = ("x", "y", "z", "-x", "-y", "-z")
"""The signed axes a world's up and front may be."""
DEFAULT_FRONT = {"x": "z", "-x": "z", "y": "z", "-y": "-z", "z": "-y", "-z": "y"}
"""The front that goes with an up axis when none is given (Y up: +Z as SMPL; Z up: −Y as AMASS, anny)."""


def axis_vector(name: str) -> np.ndarray:
    """The unit vector of a signed axis name (``"-z"`` → (0, 0, −1))."""
    if name not in AXES:
        raise AvhError(f"an axis must be one of {', '.join(AXES)}, got {name!r}")
    vector = np.zeros(3)
    vector["xyz".index(name[-1])] = -1.0 if name.startswith("-") else 1.0
    return vector


@dataclass(frozen=True)
class World:
    """A right-handed world frame by its up axis and front (signed axis names)."""

    up: str
    front: str

    def __post_init__(self) -> None:
        up, front = axis_vector(self.up), axis_vector(self.front)
        if abs(up @ front) > 0.5:
            raise AvhError(f"the world's front ({self.front}) must be perpendicular to its up ({self.up})")

    def basis(self) -> np.ndarray:
        """(3, 3) columns front, left, up."""
        up, front = axis_vector(self.up), axis_vector(self.front)
        return np.stack([front, np.cross(up, front), up], axis=1)


SMPL_WORLD = World("y", "z")
BVH_WORLD = World("y", "z")
AMASS_WORLD = World("z", "-y")
EASYMOCAP_WORLD = World("z", "-y")
ANNY_WORLD = World("z", "-y")


def native_world(up_axis: str) -> World:
    """A body model's own axes by its ``up_axis`` ('y': SMPL's, 'z': anny's)."""
    return World(up_axis, DEFAULT_FRONT[up_axis])


def declared_world(default: World, up: str | None, front: str | None) -> World:
    """The world a user declares (``up``, ``front``; None keeps the format's ``default``)."""
    if up is None and front is None:
        return default
    up = default.up if up is None else up
    if front is None:
        keeps = abs(axis_vector(default.front) @ axis_vector(up)) < 0.5
        front = default.front if keeps else DEFAULT_FRONT[up]
    return World(up, front)


def world_rotation(source: World, target: World) -> np.ndarray:
    """(3, 3) the rotation taking coordinates in ``source`` to ``target``: up to up, front to front."""
    return target.basis() @ source.basis().T


def looks_up(feet_to_head: np.ndarray) -> str:
    """The signed axis the mean of the (T, 3) feet-to-head directions points along."""
    directions = feet_to_head / np.maximum(np.linalg.norm(feet_to_head, axis=1, keepdims=True), 1e-12)
    mean = directions.mean(axis=0)
    axis = int(np.argmax(np.abs(mean)))
    return ("-" if mean[axis] < 0 else "") + "xyz"[axis]


def check_upright(
    feet_to_head: np.ndarray, world: World, source: Path | str | None, hint: str = "give --world-up {axis}"
) -> None:
    """Refuse a motion whose body, over the sequence, does not stand along ``world.up``: (T, 3)
    feet-to-head directions in the motion's world coordinates; ``hint`` says what to change (``{axis}``:
    the axis the data looks like)."""
    seen = looks_up(np.asarray(feet_to_head, dtype=np.float64))
    if seen != world.up:
        where = f"{source}: " if source is not None else ""
        raise AvhError(
            f"{where}the body's feet-to-head direction is {seen}, but the motion's world is read as "
            f"{world.up} up: the data looks {seen}-up; {hint.format(axis=seen)}"
        )
