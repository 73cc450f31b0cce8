"""Forward kinematics of a joint tree in numpy, batched over frames (BVH files, the upright guard)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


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
