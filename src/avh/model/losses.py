"""The paper's training loss: texture MSE weighted by the confidence κ, displacement MSE weighted by the
registered mesh's visibility w without outliers (target more than 5 cm off in any axis), and their sum.

Both weights are also restricted to valid texels (inside the UV layout). Each frame's loss is the weighted
mean over its texels and channels; a batch's loss is the mean over its frames, so that splitting a batch
over processes (DDP) and averaging gives the same value and gradients.
"""

from __future__ import annotations

import torch

from avh.model.network import DISPLACEMENT_RANGE


def texture_weight(confidence: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """(B, 1, R, R) per-texel weight of the texture loss: κ on valid texels, else 0."""
    return confidence * valid.to(confidence.dtype)


def displacement_weight(visibility: torch.Tensor, valid: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, 1, R, R) per-texel weight of the displacement loss: w on valid, non-outlier texels, else 0."""
    inlier = (target.abs() <= DISPLACEMENT_RANGE).all(dim=1, keepdim=True)
    return visibility * (valid.bool() & inlier).to(visibility.dtype)


def masked_mse(prediction: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean over frames of the weight-averaged squared error; texels of weight 0 never contribute (not even
    a NaN in their target)."""
    squared = (prediction.float() - target.float()).square()
    weighted = torch.where(weight > 0, weight * squared, torch.zeros((), device=squared.device))
    mass = weight.flatten(1).sum(1) * prediction.shape[1]
    return (weighted.flatten(1).sum(1) / mass.clamp_min(1e-12)).mean()


def avh_loss(
    texture: torch.Tensor, displacement: torch.Tensor, batch: dict[str, torch.Tensor]
) -> dict[str, torch.Tensor]:
    """The masked texture and displacement losses of a prediction against a batch, and their sum."""
    tex = masked_mse(texture, batch["texture"], texture_weight(batch["confidence"], batch["valid"]))
    disp_weight = displacement_weight(batch["visibility"], batch["valid"], batch["displacement"])
    disp = masked_mse(displacement, batch["displacement"], disp_weight)
    return {"texture": tex, "displacement": disp, "total": tex + disp}
