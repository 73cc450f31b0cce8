"""The pose-to-maps network: sin/cos pose encoding, MLP, a learned feature cuboid gated by the latent
pose, and two convolutional decoders (texture, displacement) that upsample it to the map resolution.
Beyond the paper, ``pose="local"`` gives each cell of the cuboid its own latent code, from the joints near
its part of the body only (:mod:`avh.model.locality`); the parameters are the same. And
``displacement_frame="skinned"`` predicts each texel's displacement in its skinned frame, turned into the
root frame at the output (:mod:`avh.model.frames`).

The reading of the paper that reproduces every parameter count of its Table 1 (docs/design.md §3):
``z = MLP(sin θ, cos θ)``; cuboid ``z[:, :, None, None] · F`` with F learned, (latent, fc, fc); each decoder
runs log2(R / fc) stages of [upsample ×2 halving the channels, (Conv 3×3 no bias → BatchNorm → ReLU) × 2],
then Conv 1×1 to 3 channels and tanh.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from avh import checks
from avh.errors import AvhError, OptionError
from avh.model.frames import texel_frames, to_root

DISPLACEMENT_RANGE = 0.05
"""Metres: tanh's ±1 maps to ±5 cm, the paper's outlier limit."""

Upsample = Literal["transpose", "bilinear"]
Base = Literal["constant", "mean"]
PoseConditioning = Literal["global", "local"]
DisplacementFrame = Literal["root", "skinned"]
UPSAMPLE: tuple[Upsample, ...] = ("transpose", "bilinear")
BASES: tuple[Base, ...] = ("constant", "mean")
POSE_CONDITIONING: tuple[PoseConditioning, ...] = ("global", "local")
DISPLACEMENT_FRAMES: tuple[DisplacementFrame, ...] = ("root", "skinned")


@dataclass
class ModelConfig:
    """Network size (defaults: the paper's configuration)."""

    fc: int = 32
    """Side of the learned feature cuboid, in texels."""
    latent: int = 1024
    """Size of the latent pose code = number of feature layers of the cuboid."""
    resolution: int = 1024
    """Side of the output maps; resolution / fc must be a power of two."""
    hidden: int = 256
    """Hidden layer size of the pose MLP."""
    n_joints: int = 23
    """Pose joints (SMPL: 23 non-root joints)."""
    upsample: Upsample = "transpose"
    """'transpose' (ConvTranspose 2×2, stride 2) or 'bilinear' (bilinear ×2, then Conv 1×1)."""
    base: Base = "constant"
    """What the decoders' outputs are offsets from: 'constant' (the paper: mid-grey texture, zero
    displacement) or 'mean' (the training frames' mean maps, stored in the model as constants; texels
    that no training frame saw keep the mean)."""
    pose: PoseConditioning = "global"
    """'global' (the paper: one latent code from the whole pose for every cell of the cuboid) or 'local'
    (each cell's code sees only the joints near the bones that skin it, :mod:`avh.model.locality`)."""
    pose_rings: int = 3
    """With pose 'local': how many edges of the kinematic tree a cell's joints reach from its bones."""
    displacement_frame: DisplacementFrame = "root"
    """Where the decoder's displacement is: 'root' (the paper: the body's root frame, as the maps are)
    or 'skinned' (each texel's skinned frame, which moves with the bones, :mod:`avh.model.frames`); the
    output is in the root frame either way."""

    def __post_init__(self) -> None:
        checks.at_least(self, 1, "fc", "latent", "hidden", "n_joints")
        checks.at_least(self, 2, "resolution")
        checks.at_least(self, 0, "pose_rings")
        checks.one_of(self, "upsample", UPSAMPLE)
        checks.one_of(self, "base", BASES)
        checks.one_of(self, "pose", POSE_CONDITIONING)
        checks.one_of(self, "displacement_frame", DISPLACEMENT_FRAMES)

    def check_sizes(self) -> int:
        """The decoders' upsampling stages (:func:`decoder_stages`): fc, latent and resolution checked
        together, which a sweep over (fc, latent) cannot do field by field."""
        return decoder_stages(self.fc, self.latent, self.resolution)


def decoder_stages(fc: int, latent: int, resolution: int) -> int:
    """The decoders' upsampling stages from the cuboid's side ``fc`` to ``resolution``: log2 of their
    ratio, a power of two of at least 2, each halving ``latent``; else :class:`OptionError`."""
    stages = round(math.log2(resolution / fc)) if resolution >= fc > 0 else -1
    if stages < 1 or fc * 2**stages != resolution:
        raise OptionError("resolution", f"{resolution} must be --fc {fc} times a power of two (at least 2)")
    if latent % 2**stages:
        raise OptionError(
            "latent",
            f"{latent} must be divisible by 2^{stages} (halved at each of {stages} upsampling stages from fc "
            f"{fc} to resolution {resolution})",
        )
    return stages


def encode_pose(pose: torch.Tensor) -> torch.Tensor:
    """(B, J, 3) axis-angle -> (B, 6J) features: sin of every angle value, then cos."""
    flat = pose.flatten(1)
    return torch.cat([torch.sin(flat), torch.cos(flat)], dim=1)


def feature_mask(joint_mask: torch.Tensor) -> torch.Tensor:
    """(C, J) per-joint mask -> (C, 6J) mask of :func:`encode_pose`'s features."""
    per_value = joint_mask.repeat_interleave(3, dim=1)
    return torch.cat([per_value, per_value], dim=1)


def _conv_block(channels: int) -> list[nn.Module]:
    return [
        nn.Conv2d(channels, channels, 3, padding=1, bias=False),
        nn.BatchNorm2d(channels),
        nn.ReLU(inplace=True),
    ]


class Decoder(nn.Sequential):
    """Cuboid (B, latent, fc, fc) -> tanh output (B, 3, R, R)."""

    def __init__(self, latent: int, stages: int, upsample: Upsample) -> None:
        layers: list[nn.Module] = []
        channels = latent
        for _ in range(stages):
            half = channels // 2
            if upsample == "transpose":
                layers.append(nn.ConvTranspose2d(channels, half, 2, stride=2))
            else:
                layers += [
                    nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                    nn.Conv2d(channels, half, 1),
                ]
            layers += _conv_block(half) + _conv_block(half)
            channels = half
        layers += [nn.Conv2d(channels, 3, 1), nn.Tanh()]
        super().__init__(*layers)


class AVHNet(nn.Module):
    """Pose (B, n_joints, 3) axis-angle -> texture (B, 3, R, R) in [0, 1], displacement (B, 3, R, R) m."""

    texture_base: torch.Tensor
    displacement_base: torch.Tensor
    observed: torch.Tensor
    pose_features: torch.Tensor
    skinning: torch.Tensor
    joint_parents: torch.Tensor

    def __init__(
        self,
        n_joints: int = 23,
        fc: int = 32,
        latent: int = 1024,
        resolution: int = 1024,
        hidden: int = 256,
        upsample: Upsample = "transpose",
        base: Base = "constant",
        pose: PoseConditioning = "global",
        displacement_frame: DisplacementFrame = "root",
    ) -> None:
        super().__init__()
        stages = decoder_stages(fc, latent, resolution)
        if upsample not in UPSAMPLE:
            raise AvhError(f"upsample must be 'transpose' or 'bilinear', got {upsample!r}")
        if base not in BASES:
            raise AvhError(f"base must be 'constant' or 'mean', got {base!r}")
        if pose not in POSE_CONDITIONING:
            raise AvhError(f"pose must be 'global' or 'local', got {pose!r}")
        if displacement_frame not in DISPLACEMENT_FRAMES:
            raise AvhError(f"displacement_frame must be 'root' or 'skinned', got {displacement_frame!r}")
        self.n_joints, self.fc, self.latent, self.resolution = n_joints, fc, latent, resolution
        self.mlp = nn.Sequential(
            nn.Linear(6 * n_joints, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, latent)
        )
        self.features = nn.Parameter(torch.randn(latent, fc, fc))
        self.texture = Decoder(latent, stages, upsample)
        self.displacement = Decoder(latent, stages, upsample)
        self.base = base
        if base == "mean":  # buffers, not parameters: set once from the data (set_base), never trained
            self.register_buffer("texture_base", torch.full((3, resolution, resolution), 0.5))
            self.register_buffer("displacement_base", torch.zeros(3, resolution, resolution))
            self.register_buffer("observed", torch.ones(1, resolution, resolution))
            for decoder in (self.texture, self.displacement):  # start at the base: offsets of zero
                last = decoder[-2]
                assert isinstance(last, nn.Conv2d) and last.bias is not None
                nn.init.zeros_(last.weight)
                nn.init.zeros_(last.bias)
        self.pose = pose
        if pose == "local":  # a buffer set once from the body model (set_pose_mask); all joints until then
            self.register_buffer("pose_features", torch.ones(fc * fc, 6 * n_joints))
        self.displacement_frame = displacement_frame
        if displacement_frame == "skinned":  # buffers set once from the body model (set_skinning)
            self.register_buffer("skinning", torch.zeros(n_joints + 1, resolution, resolution))
            self.register_buffer("joint_parents", torch.arange(-1, n_joints))
        self._parents: list[int] | None = None  # joint_parents as a list, read once: no device sync per step
        self.register_load_state_dict_post_hook(lambda module, _keys: setattr(module, "_parents", None))

    @classmethod
    def from_config(cls, config: ModelConfig) -> AVHNet:
        return cls(
            config.n_joints,
            config.fc,
            config.latent,
            config.resolution,
            config.hidden,
            config.upsample,
            config.base,
            config.pose,
            config.displacement_frame,
        )

    def set_base(self, texture: torch.Tensor, displacement: torch.Tensor, observed: torch.Tensor) -> None:
        """Set what a ``base="mean"`` network predicts offsets from: the mean texture and displacement
        (3, R, R), a skinned network's in its texels' frames (:func:`avh.model.data.average_maps`);
        ``observed`` (1, R, R) bool marks the texels that the training data saw, the only ones whose
        offsets the data can teach (elsewhere the output is the base)."""
        if self.base != "mean":
            raise AvhError("only a network with base='mean' has base maps")
        self.texture_base.copy_(texture)
        self.displacement_base.copy_(displacement)
        self.observed.copy_(observed)

    def set_pose_mask(self, joint_mask: torch.Tensor) -> None:
        """Set which joints each cuboid cell of a ``pose="local"`` network sees: (fc·fc, n_joints), 1 where
        the cell (row-major) listens to the joint (:func:`avh.model.locality.pose_mask`)."""
        if self.pose != "local":
            raise AvhError("only a network with pose='local' has a pose mask")
        expected = (self.fc * self.fc, self.n_joints)
        if tuple(joint_mask.shape) != expected:
            raise AvhError(f"pose mask has shape {tuple(joint_mask.shape)}, expected {expected}")
        self.pose_features.copy_(feature_mask(joint_mask))

    def set_skinning(self, weights: torch.Tensor, parents: torch.Tensor) -> None:
        """Set a ``displacement_frame="skinned"`` network's texels' skinning weights (n_joints + 1, R, R),
        over the body's joints with the root first (:func:`avh.model.frames.skinning_image`), and each
        joint's parent (n_joints + 1,), -1 for the root."""
        if self.displacement_frame != "skinned":
            raise AvhError("only a network with displacement_frame='skinned' has skinning weights")
        if tuple(weights.shape) != tuple(self.skinning.shape) or tuple(parents.shape) != (self.n_joints + 1,):
            raise AvhError(
                f"skinning weights {tuple(weights.shape)} and parents {tuple(parents.shape)}, expected "
                f"{tuple(self.skinning.shape)} and ({self.n_joints + 1},)"
            )
        self.skinning.copy_(weights)
        self.joint_parents.copy_(parents)
        self._parents = None

    def frames(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 3, 3, R, R) a ``displacement_frame="skinned"`` network's texels' frames for ``pose``."""
        if self.displacement_frame != "skinned":
            raise AvhError("only a network with displacement_frame='skinned' has skinned frames")
        if self._parents is None:
            self._parents = self.joint_parents.tolist()
        return texel_frames(pose, self.skinning, self._parents)

    def cuboid(self, pose: torch.Tensor) -> torch.Tensor:
        """The feature cuboid (B, latent, fc, fc) that both decoders start from."""
        features = encode_pose(pose)
        if self.pose == "global":
            return self.mlp(features)[:, :, None, None] * self.features
        # one code per cell, from the joints it sees: (B, C, 6J) -> (B, C, latent) -> (B, latent, fc, fc)
        z = self.mlp(features[:, None, :] * self.pose_features)
        return z.transpose(1, 2).reshape(-1, self.latent, self.fc, self.fc) * self.features

    def forward(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        cuboid = self.cuboid(pose)
        texture, displacement = self.texture(cuboid), self.displacement(cuboid) * DISPLACEMENT_RANGE
        if self.base == "constant":
            texture = (texture + 1) * 0.5
        else:
            texture = (self.texture_base + 0.5 * self.observed * texture).clamp(0, 1)
            displacement = self.displacement_base + self.observed * displacement
        if self.displacement_frame == "skinned":
            displacement = to_root(self.frames(pose), displacement)
        return texture, displacement


def count_parameters(model: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)
