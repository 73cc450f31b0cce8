"""Distances in pose space, as the nearest-frame baseline measures them (between the poses' codes,
:func:`~avh.model.network.encode_pose`): how far a pose lies from a set of training poses, and how far
those poses reach."""

from __future__ import annotations

import math

import torch

from avh.model.network import encode_pose


def pose_distances(train_poses: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """(N,) distance of each pose (N, J, 3) to the nearest of the training poses (M, J, 3)."""
    return torch.cdist(encode_pose(poses), encode_pose(train_poses)).min(1).values


def pose_reach(train_poses: torch.Tensor) -> float:
    """How far the training poses (M, J, 3) reach: the largest distance of one to its nearest other
    (infinite for a single pose)."""
    codes = encode_pose(train_poses)
    distances = torch.cdist(codes, codes)
    distances.fill_diagonal_(math.inf)
    return distances.min(1).values.max().item() if len(train_poses) > 1 else math.inf
