"""Which joints each cell of the network's feature cuboid listens to (``--pose local``).

The paper's network codes the whole pose into one latent vector, so a new pose is new everywhere on the
body, even where only a far-away joint moved. With local pose conditioning each cell of the cuboid sees
only the joints that move its part of the body: the joints within ``rings`` edges, in the kinematic tree,
of the bones that skin the cell's texels. A new combination of known local poses is then known pose at
every cell (docs/design.md §3).
"""

from __future__ import annotations

import numpy as np

from avh.body.base import BodyModel
from avh.errors import AvhError
from avh.geometry.uv import texel_map

TEXELS_PER_CELL = 8
"""The cells' skinning weights are averaged over this many texels a side."""
MIN_WEIGHT = 0.05
"""A bone takes part in a cell whose texels it skins with at least this mean weight."""


def tree_neighbours(parents: np.ndarray, rings: int) -> np.ndarray:
    """(J, J) bool: the joints at most ``rings`` edges apart in the tree of ``parents`` (-1: the root)."""
    n = len(parents)
    edges = np.eye(n, dtype=np.int64)
    for joint, parent in enumerate(np.asarray(parents)):
        if parent >= 0:
            edges[joint, parent] = edges[parent, joint] = 1
    near = np.eye(n, dtype=np.int64)
    for _ in range(rings):
        near = np.minimum(near @ edges, 1)
    return near.astype(bool)


def cell_weights(body: BodyModel, fc: int) -> np.ndarray:
    """(fc·fc, J) the body's skinning weights averaged over each cell of an fc × fc grid on its UV layout
    (row-major, row 0 at the top, as the maps); zero in cells the layout does not reach."""
    side = fc * TEXELS_PER_CELL
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, side, body.valid_faces)
    weights = texels.image(texels.sample(body.skinning_weights))
    n_joints = weights.shape[-1]
    sums = weights.reshape(fc, TEXELS_PER_CELL, fc, TEXELS_PER_CELL, n_joints).sum((1, 3))
    counts = texels.valid.reshape(fc, TEXELS_PER_CELL, fc, TEXELS_PER_CELL).sum((1, 3))
    return (sums / np.maximum(counts, 1)[..., None]).reshape(fc * fc, n_joints)


def pose_mask(body: BodyModel, fc: int, rings: int) -> np.ndarray:
    """(fc·fc, J − 1) float32, 1 where a cell listens to a pose joint (``body.pose_joints``' order): the
    joint is within ``rings`` edges of a bone that skins the cell with mean weight ≥ :data:`MIN_WEIGHT`."""
    if rings < 0:
        raise AvhError(f"pose rings must be at least 0, got {rings}")
    bones = cell_weights(body, fc) >= MIN_WEIGHT
    near = tree_neighbours(body.joint_parents, rings)
    listens = (bones.astype(np.int64) @ near.astype(np.int64)) > 0
    return listens[:, 1:].astype(np.float32)  # the root's rotation is not part of the pose
