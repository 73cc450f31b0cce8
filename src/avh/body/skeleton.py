"""Joint trees in numpy: forward kinematics batched over frames (BVH files, the upright guard) and the
smallest rotation between two bone directions (rest-pose alignment)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation


def forward_kinematics(
    offsets: np.ndarray, parents: Sequence[int] | np.ndarray, local: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Global rotations (T, J, 3, 3) and positions (T, J, 3) of a tree posed by ``local`` (T, J, 3, 3)
    rotations, each about its joint in its parent's frame; ``offsets`` (J, 3), or (T, J, 3) per frame,
    each joint's position relative to its parent in the parent's frame (the root's: its own position);
    parents come before their children (−1: root).
    """
    frames, n = local.shape[:2]
    offsets = np.broadcast_to(offsets, (frames, n, 3))
    rotations = np.empty((frames, n, 3, 3))
    positions = np.empty((frames, n, 3))
    for joint, parent in enumerate(parents):
        if parent < 0:
            rotations[:, joint] = local[:, joint]
            positions[:, joint] = offsets[:, joint]
            continue
        rotations[:, joint] = rotations[:, parent] @ local[:, joint]
        positions[:, joint] = positions[:, parent] + np.einsum(
            "tij,tj->ti", rotations[:, parent], offsets[:, joint]
        )
    return rotations, positions


def relative_offsets(positions: np.ndarray, parents: Sequence[int] | np.ndarray) -> np.ndarray:
    """(J, 3) each joint's rest position minus its parent's (the root keeps its own)."""
    positions = np.asarray(positions, dtype=np.float64)
    offsets = positions.copy()
    for joint, parent in enumerate(parents):
        if parent >= 0:
            offsets[joint] = positions[joint] - positions[parent]
    return offsets


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``a`` to ``b`` (a half turn about a perpendicular axis when
    they are opposite)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    sin, cos = float(np.linalg.norm(axis)), float(a @ b)
    if sin < 1e-9:
        if cos > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.pi).as_matrix()
    return Rotation.from_rotvec(axis / sin * np.arctan2(sin, cos)).as_matrix()
