"""Each texel's skinned frame: displacement that moves with the bones (``--displacement-frame skinned``).

The bake stores a texel's displacement ``x − s`` in the body's root frame. Clothes that stand off a limb
keep their offset in the limb's frame, so in the root frame the same offset turns with the limb: a pose
that turns an arm farther than any training pose asks the network for offsets it never saw, and the
mean maps of the training frames point them the wrong way. In a texel's *skinned frame* the offset stays
put. The frame is the body's linear-blend skinning at the texel: the texel's skinning weights blend the
joints' global rotations (forward kinematics of the pose's rotations, the root's the identity in the root
frame), and Gram–Schmidt makes the blend a rotation. A skinned static avatar moves its displacement
this way; the network predicts it in that frame and turns it into the root frame, so every map it
outputs, its ONNX graph's included, is in the root frame as before (docs/design.md §3).
"""

from __future__ import annotations

import numpy as np
import torch

from avh.body.base import BodyModel
from avh.geometry.uv import texel_map

EPSILON = 1e-12

Skinning = tuple[torch.Tensor, torch.Tensor]
"""A body's skinning at the texels: the weights (J, R, R) of :func:`skinning_image` and each joint's
parent (J,), -1 for the root."""


def skinning_image(body: BodyModel, resolution: int) -> np.ndarray:
    """(J, R, R) float32: the body's skinning weights (over ``body.joint_names``, the root first) at each
    texel of its UV layout (row 0 at the top, as the maps); zero outside the layout."""
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution, body.valid_faces)
    return texels.image(texels.sample(body.skinning_weights)).transpose(2, 0, 1).astype(np.float32)


def rotation_matrices(rotvec: torch.Tensor) -> torch.Tensor:
    """(N, 3) axis-angle → (N, 3, 3) rotations: Rodrigues' formula, the cross-product matrix made by a
    product with a constant (operations every ONNX runtime has)."""
    cross = (rotvec @ _LEVI_CIVITA.to(rotvec)).reshape(-1, 3, 3)
    angle_sq = (rotvec * rotvec).sum(-1, keepdim=True).unsqueeze(-1)  # (N, 1, 1)
    angle = torch.sqrt(angle_sq + EPSILON)
    eye = torch.eye(3).to(rotvec)
    return (
        eye
        + torch.sin(angle) / angle * cross
        + (1 - torch.cos(angle)) / (angle_sq + EPSILON) * (cross @ cross)
    )


def global_rotations(pose: torch.Tensor, parents: list[int]) -> torch.Tensor:
    """(B, J − 1, 3, 3) each pose joint's rotation in the root frame, for ``pose`` (B, J − 1, 3) whose
    rotations are each relative to the joint's parent, about world-aligned axes (both body models'
    convention): G_joint = G_parent · R_joint. ``parents``: each joint's parent index, -1
    for the root (first), whose rotation is the identity."""
    local = rotation_matrices(pose.reshape(-1, 3)).reshape(-1, len(parents) - 1, 3, 3)
    rotations: list[torch.Tensor] = []
    for joint in range(1, len(parents)):
        parent = parents[joint]
        own = local[:, joint - 1]
        rotations.append(own if parent == 0 else rotations[parent - 1] @ own)
    return torch.stack(rotations, 1)


def texel_frames(pose: torch.Tensor, weights: torch.Tensor, parents: list[int]) -> torch.Tensor:
    """(B, 3, 3, R, R) each texel's skinned frame (module docstring) for ``pose`` (B, J − 1, 3), from the
    texels' skinning weights (J, R, R): ``[:, a, i]`` is component i of axis a in the root frame. The
    root's weight, and outside the layout the missing weight, keep the root frame's axes."""
    n, side = weights.shape[0] - 1, weights.shape[-1]
    turned = (global_rotations(pose, parents) - torch.eye(3).to(pose)).reshape(-1, n, 9).transpose(1, 2)
    blend = (turned @ weights[1:].reshape(n, side * side)).reshape(-1, 3, 3, side, side)
    blend = blend + torch.eye(3).to(pose)[:, :, None, None]  # [:, i, a]: component i of axis a
    a, b = blend[:, :, 0], blend[:, :, 1]
    first = a / torch.sqrt((a * a).sum(1, keepdim=True) + EPSILON)
    b = b - (first * b).sum(1, keepdim=True) * first
    second = b / torch.sqrt((b * b).sum(1, keepdim=True) + EPSILON)
    third = first[:, _NEXT] * second[:, _AFTER] - first[:, _AFTER] * second[:, _NEXT]
    return torch.stack([first, second, third], 1)


def to_root(frames: torch.Tensor, displacement: torch.Tensor) -> torch.Tensor:
    """(B, 3, R, R) displacement in the texels' ``frames`` (B, 3, 3, R, R) → in the root frame."""
    return (frames * displacement[:, :, None]).sum(1)


def to_local(frames: torch.Tensor, displacement: torch.Tensor) -> torch.Tensor:
    """(B, 3, R, R) displacement in the root frame → in the texels' ``frames`` (B, 3, 3, R, R)."""
    return (frames * displacement[:, None]).sum(2)


def _levi_civita() -> torch.Tensor:
    """(3, 9): v @ it, reshaped (3, 3), is v's cross-product matrix [v]×."""
    tensor = torch.zeros(3, 3, 3)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        tensor[k, i, j], tensor[k, j, i] = -1.0, 1.0  # [v]×[i, j] = −ε_ijk v_k
    return tensor.reshape(3, 9)


_LEVI_CIVITA = _levi_civita()
_NEXT, _AFTER = [1, 2, 0], [2, 0, 1]  # cross(u, v) = u[next]·v[after] − u[after]·v[next]
