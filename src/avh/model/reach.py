"""Distances in pose space, as the nearest-frame baseline measures them (between the poses' codes,
:func:`~avh.model.network.encode_pose`): how far a pose lies from a set of training poses, how far
those poses reach, and how far each joint of a pose lies from the training poses' rotations of it."""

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


def joint_distances(train_poses: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """(N, J) distance of each joint of each pose (N, J, 3) to the nearest of the training poses' (M, J, 3)
    rotations of that joint, in the same code as :func:`pose_distances` (whose squares add over the
    joints; for differences under a radian it is about the length of the axis-angles' difference, in
    radians). A pose with one joint farther than the reach from them is beyond the reach, whatever its
    other joints do."""

    def per_joint(p: torch.Tensor) -> torch.Tensor:  # (J, N, 6): each joint's sines and cosines
        return encode_pose(p).reshape(len(p), 2, p.shape[1], 3).permute(2, 0, 1, 3).flatten(2)

    return torch.cdist(per_joint(poses), per_joint(train_poses)).min(2).values.T


def farthest_joints(train_poses: torch.Tensor, poses: torch.Tensor, names: list[str]) -> dict[str, int]:
    """How many of ``poses`` have each joint as the one farthest from the training poses' rotations of it
    (:func:`joint_distances`), most first: what takes poses beyond the reach."""
    farthest = joint_distances(train_poses, poses).argmax(1).tolist()
    counts = {names[j]: farthest.count(j) for j in set(farthest)}
    return dict(sorted(counts.items(), key=lambda item: -item[1]))
