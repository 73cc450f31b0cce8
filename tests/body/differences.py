"""Central differences of a body model's posed vertices, the reference for its exact pose Jacobian."""

import torch


def central_pose_jacobian(body, pose: torch.Tensor, shape: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """(V, 3, P) ∂(root-frame vertices)/∂(pose values) of ``body`` (float64) at a (J-1, 3) ``pose``."""
    n = pose.numel()
    values = pose.reshape(-1).repeat(2 * n, 1)
    values[0::2] += eps * torch.eye(n, dtype=pose.dtype)
    values[1::2] -= eps * torch.eye(n, dtype=pose.dtype)
    posed = body.forward(values.reshape(2 * n, -1, 3), shape).vertices
    return ((posed[0::2] - posed[1::2]) / (2 * eps)).permute(1, 2, 0)
