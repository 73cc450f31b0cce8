"""The body-model interface that every stage uses.

A body model has a fixed mesh (faces), a UV layout with seams (per-face UV indices into ``uv``), a
skeleton whose non-root joints are the *pose joints*, and a differentiable, batched forward pass.

Conventions (docs/design.md §1): metres and radians; each model keeps its native axes (``up_axis``). A pose
is an axis-angle 3-vector per pose joint, relative to the model's rest pose. The global transform is
kept apart from the pose: ``world = scale · R(global_rotation) · local + translation``, the rotation
being about the model's origin (the *root frame*), as in EasyMocap's Rh/Th.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import roma
import torch

from avh.errors import AvhError


@dataclass
class BodyOutput:
    """Posed vertices (B, V, 3) and joints (B, J, 3), J = len(joint_names), in world coordinates."""

    vertices: torch.Tensor
    joints: torch.Tensor


@runtime_checkable
class BodyModel(Protocol):
    """What every body model provides. Arrays are numpy; ``forward`` is torch and differentiable."""

    name: str
    up_axis: str
    """'y' (SMPL) or 'z' (anny)."""
    faces: np.ndarray
    """(F, 3) int64 vertex indices of the triangles."""
    uv: np.ndarray
    """(T, 2) float32 texture coordinates, (0, 0) at the image's bottom-left."""
    uv_faces: np.ndarray
    """(F, 3) int64 indices into ``uv`` per face corner (seams split UVs, not vertices)."""
    joint_names: list[str]
    """Root first, then the pose joints."""
    joint_parents: np.ndarray
    """(J,) index of each joint's parent in ``joint_names``, -1 for the root."""
    smpl_names: list[str]
    """SMPL's name for each joint of ``joint_names``."""
    skinning_weights: np.ndarray
    """(V, J) linear-blend-skinning weights over ``joint_names``; rows sum to 1."""
    valid_faces: np.ndarray
    """(F,) bool: faces whose UV islands are valid texels (the skin; not e.g. eyeballs or tongue)."""
    shape_dim: int

    @property
    def pose_joints(self) -> list[str]:
        """The non-root joints a pose rotates, in order."""
        ...

    @property
    def n_vertices(self) -> int: ...

    def default_shape(self) -> torch.Tensor:
        """(shape_dim,) the model's neutral shape."""
        ...

    def forward(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        global_rotation: torch.Tensor | None = None,
        translation: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
    ) -> BodyOutput:
        """Pose (B, J-1, 3) axis-angle; shape (shape_dim,) or (B, shape_dim); rotation and translation
        (B, 3); scale a float or (B,). Returns world-space vertices and joints."""
        ...


@runtime_checkable
class PoseJacobian(Protocol):
    """A body model that gives the exact Jacobian of its root-frame vertices in the pose (else the fit
    and the alignment difference the forward pass)."""

    def pose_jacobian(
        self, pose: torch.Tensor, shape: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """For one (J-1, 3) pose: the root-frame vertices (V, 3) and their Jacobian (V, 3, 3·(J-1))."""
        ...


def check_pose(
    pose: torch.Tensor,
    n_pose_joints: int,
    global_rotation: torch.Tensor | None,
    translation: torch.Tensor | None,
    scale: torch.Tensor | float | None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Validate the shapes of forward's arguments and fill defaults; returns (pose, R, t, s) batched."""
    pose = torch.as_tensor(pose)
    if pose.ndim != 3 or pose.shape[1:] != (n_pose_joints, 3):
        raise AvhError(f"pose must have shape (B, {n_pose_joints}, 3), got {tuple(pose.shape)}")
    batch = pose.shape[0]
    global_rotation = _batched_vec3(global_rotation, batch, "global_rotation", pose)
    translation = _batched_vec3(translation, batch, "translation", pose)
    if scale is None:
        scale = 1.0
    scale = torch.as_tensor(scale, dtype=pose.dtype, device=pose.device)
    if scale.ndim == 0:
        scale = scale.expand(batch)
    if scale.shape != (batch,):
        raise AvhError(f"scale must be a number or have shape ({batch},), got {tuple(scale.shape)}")
    return pose, global_rotation, translation, scale


def _batched_vec3(value: torch.Tensor | None, batch: int, name: str, like: torch.Tensor) -> torch.Tensor:
    if value is None:
        return like.new_zeros(batch, 3)
    value = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if value.shape != (batch, 3):
        raise AvhError(f"{name} must have shape ({batch}, 3), got {tuple(value.shape)}")
    return value


def apply_global(
    points: torch.Tensor, global_rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor
) -> torch.Tensor:
    """Root frame to world: ``s · R · p + t`` for points (B, N, 3)."""
    rot = roma.rotvec_to_rotmat(global_rotation)
    return scale[:, None, None] * torch.einsum("bij,bnj->bni", rot, points) + translation[:, None, :]


def remove_global(
    points: torch.Tensor, global_rotation: torch.Tensor, translation: torch.Tensor, scale: torch.Tensor
) -> torch.Tensor:
    """World to root frame, the inverse of :func:`apply_global`."""
    rot = roma.rotvec_to_rotmat(global_rotation)
    local = points - translation[:, None, :]
    return torch.einsum("bji,bnj->bni", rot, local) / scale[:, None, None]
