"""Training data for the network: an in-memory dataset of maps, its on-disk layout, and smooth synthetic maps.

Every item is a dict: ``pose`` (J, 3) axis-angle, ``texture`` (3, R, R) in [0, 1], ``displacement``
(3, R, R) metres, ``confidence`` κ and ``visibility`` w (1, R, R) in [0, 1], ``valid`` (1, R, R) bool.

On disk: a dataset folder, ``dataset.json`` (:mod:`avh.dataset.index`) and each frame's maps
(:mod:`avh.bake.maps`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Union

import numpy as np
import torch
from torch.utils.data import Dataset

from avh.bake.maps import frame_dir, read_maps, write_maps
from avh.dataset.index import DatasetIndex, Split, read_index, write_index
from avh.errors import AvhError
from avh.model.frames import to_local
from avh.model.network import DISPLACEMENT_RANGE

KEYS = ("pose", "texture", "displacement", "confidence", "visibility", "valid")
Frames = Union["MapsDataset", "FramesOnDisk"]
"""A dataset's frames: in memory, or read from disk as they are asked for."""


class MapsDataset(Dataset):
    """Frames held in memory as tensors (texture may be kept as uint8, a quarter of float32's memory)."""

    def __init__(
        self,
        pose: np.ndarray | torch.Tensor,
        texture: np.ndarray | torch.Tensor,
        displacement: np.ndarray | torch.Tensor,
        confidence: np.ndarray | torch.Tensor,
        visibility: np.ndarray | torch.Tensor,
        valid: np.ndarray | torch.Tensor,
    ) -> None:
        self.pose = torch.as_tensor(pose, dtype=torch.float32).contiguous()
        texture = torch.as_tensor(texture).contiguous()
        self.texture = texture if texture.dtype == torch.uint8 else texture.float()
        self.displacement = torch.as_tensor(displacement, dtype=torch.float32).contiguous()
        self.confidence = torch.as_tensor(confidence, dtype=torch.float32).contiguous()
        self.visibility = torch.as_tensor(visibility, dtype=torch.float32).contiguous()
        self.valid = torch.as_tensor(valid).bool().contiguous()
        n, r = len(self.pose), self.texture.shape[-1]
        expected = {
            "pose": (n, self.pose.shape[1], 3),
            "texture": (n, 3, r, r),
            "displacement": (n, 3, r, r),
            "confidence": (n, 1, r, r),
            "visibility": (n, 1, r, r),
            "valid": (n, 1, r, r),
        }
        for key, shape in expected.items():
            if tuple(getattr(self, key).shape) != shape:
                raise AvhError(
                    f"maps dataset: {key} has shape {tuple(getattr(self, key).shape)}, expected {shape}"
                )

    @property
    def resolution(self) -> int:
        return self.texture.shape[-1]

    @property
    def n_joints(self) -> int:
        return self.pose.shape[1]

    def __len__(self) -> int:
        return len(self.pose)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {key: value[0] for key, value in self.batch([index]).items()}

    def batch(self, indices: Sequence[int] | torch.Tensor) -> dict[str, torch.Tensor]:
        """The frames ``indices`` stacked, texture as float in [0, 1], on this dataset's device."""
        idx = torch.as_tensor(indices, dtype=torch.long, device=self.pose.device)
        texture = self.texture[idx]
        return {
            "pose": self.pose[idx],
            "texture": texture.float() / 255 if texture.dtype == torch.uint8 else texture,
            "displacement": self.displacement[idx],
            "confidence": self.confidence[idx],
            "visibility": self.visibility[idx],
            "valid": self.valid[idx],
        }

    @property
    def nbytes(self) -> int:
        """Memory the frames take: 24 MiB a frame at 1024² (uint8 texture), 2.6 GiB for 110 frames."""
        return sum(getattr(self, key).nbytes for key in KEYS)

    def subset(self, indices: Sequence[int] | torch.Tensor) -> MapsDataset:
        """The frames ``indices`` as a dataset of their own."""
        idx = torch.as_tensor(indices, dtype=torch.long, device=self.pose.device)
        return MapsDataset(*(getattr(self, key)[idx] for key in KEYS))

    def to(self, device: torch.device | str) -> MapsDataset:
        """A copy with every tensor on ``device`` (a whole dataset fits a GPU: 24 MB a frame at 1024²)."""
        return MapsDataset(*(getattr(self, key).to(device) for key in KEYS))


@dataclass
class MapsSplits:
    """A dataset's training and validation frames."""

    train: MapsDataset
    val: MapsDataset
    train_frames: list[int]
    val_frames: list[int]


def write_dataset(root: str | os.PathLike, splits: MapsSplits) -> None:
    """Write ``splits`` as ``root/dataset.json`` and ``root/frames/NNNNNN/`` (the frames first)."""
    for data, frames in ((splits.train, splits.train_frames), (splits.val, splits.val_frames)):
        for i, frame in enumerate(frames):
            item = {key: np.asarray(getattr(data, key)[i].cpu()) for key in KEYS[1:]}  # uint8 kept
            write_maps(
                frame_dir(root, frame),
                item["texture"].transpose(1, 2, 0),
                item["displacement"].transpose(1, 2, 0),
                item["confidence"][0],
                item["visibility"][0],
                item["valid"][0],
            )
    split = {
        name: Split(list(frames), data.pose.numpy())
        for name, data, frames in (
            ("train", splits.train, splits.train_frames),
            ("val", splits.val, splits.val_frames),
        )
    }
    index = DatasetIndex(splits.train.resolution, splits.train.n_joints, split["train"], split["val"])
    write_index(root, index)


class FramesOnDisk(Dataset):
    """A dataset's frames read from disk when asked for, at ``resolution`` (for more frames than fit
    in memory); items are those of :class:`MapsDataset`."""

    def __init__(
        self, root: Path, frames: list[int], poses: np.ndarray, stored: int, resolution: int
    ) -> None:
        self.root, self.frames, self.poses = root, frames, torch.as_tensor(poses, dtype=torch.float32)
        self.stored, self.resolution = stored, resolution

    @property
    def n_joints(self) -> int:
        return self.poses.shape[1]

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        maps = read_maps(frame_dir(self.root, self.frames[index]), self.stored)
        one = MapsDataset(self.poses[index : index + 1], *(maps[k][None] for k in KEYS[1:]))
        return downsample(one, self.resolution)[0]

    def check(self) -> None:
        """Read every frame once: a missing, unreadable or non-finite map raises :class:`AvhError`
        naming it, before training starts rather than in its middle."""
        for frame in self.frames:
            read_maps(frame_dir(self.root, frame), self.stored)


def open_frames(path: str | os.PathLike, resolution: int | None = None) -> tuple[FramesOnDisk, FramesOnDisk]:
    """A dataset folder's training and validation frames, read from disk on access at ``resolution``
    (default: as stored)."""
    root = Path(path)
    index = read_index(root)
    stored = index.resolution
    return (
        FramesOnDisk(root, index.train.frames, index.train.poses, stored, resolution or stored),
        FramesOnDisk(root, index.val.frames, index.val.poses, stored, resolution or stored),
    )


def open_dataset(path: str | os.PathLike) -> MapsSplits:
    """Read a dataset folder (layout in this module's docstring) into memory."""
    root = Path(path)
    index = read_index(root)
    datasets = {}
    with ThreadPoolExecutor(min(8, os.cpu_count() or 1)) as pool:
        for name, split in (("train", index.train), ("val", index.val)):
            items = list(pool.map(lambda f: read_maps(frame_dir(root, f), index.resolution), split.frames))
            datasets[name] = MapsDataset(split.poses, *(np.stack([it[k] for it in items]) for k in KEYS[1:]))
    return MapsSplits(datasets["train"], datasets["val"], index.train.frames, index.val.frames)


def check_finite(data: Frames, name: str) -> None:
    """Raise :class:`AvhError` if an in-memory dataset holds NaN or infinite values (frames read from
    disk are checked as they are read)."""
    if not isinstance(data, MapsDataset):
        return
    for key in KEYS:
        value = getattr(data, key)
        if value.is_floating_point() and not torch.isfinite(value).all():
            frame = int((~torch.isfinite(value)).flatten(1).any(1).nonzero()[0, 0])
            raise AvhError(f"the {name} frames hold NaN or infinite values: {key} of item {frame}")


class AverageMaps(NamedTuple):
    """What a dataset's frames have in common, per texel."""

    texture: torch.Tensor
    """(3, R, R) mean texture."""
    displacement: torch.Tensor
    """(3, R, R) mean displacement over the texel's valid inliers (zero where it has none)."""
    observed: torch.Tensor
    """(1, R, R) bool: some frame saw the texel confidently (valid, κ ≥ ``OBSERVED``)."""


OBSERVED = 0.5
"""κ at or above which a frame counts as having seen a texel."""


def average_maps(data: Frames, frames: Callable[[torch.Tensor], torch.Tensor] | None = None) -> AverageMaps:
    """The per-texel mean maps of ``data``'s frames and the texels they saw (:class:`AverageMaps`);
    ``frames``: a pose (1, J, 3) → its texels' frames (1, 3, 3, R, R), which the displacement is averaged
    in (:mod:`avh.model.frames`; default the root frame, the maps' own)."""
    if len(data) == 0:
        raise AvhError("cannot average the maps of an empty dataset")
    first = data[0]
    texture_sum, displacement_sum = (
        torch.zeros_like(first["texture"]),
        torch.zeros_like(first["displacement"]),
    )
    count = torch.zeros_like(first["valid"], dtype=torch.float32)
    observed = torch.zeros_like(first["valid"])
    for index in range(len(data)):
        item = data[index]
        valid_inlier = (item["displacement"].abs() <= DISPLACEMENT_RANGE).all(0, keepdim=True) & item["valid"]
        inlier = valid_inlier.float()
        texture_sum += item["texture"]
        displacement = item["displacement"]
        if frames is not None:
            displacement = to_local(frames(item["pose"][None]), displacement[None])[0]
        displacement_sum += displacement * inlier
        count += inlier
        observed |= item["valid"] & (item["confidence"] >= OBSERVED)
    return AverageMaps(texture_sum / len(data), displacement_sum / count.clamp_min(1), observed)


def smooth_maps(
    n: int,
    resolution: int,
    n_joints: int = 23,
    seed: int = 0,
    pose_scale: float = 0.8,
    basis_seed: int = 1234,
) -> MapsDataset:
    """Synthetic frames whose maps are a smooth, known function of the pose: random poses (uniform in
    ±pose_scale rad); texture and displacement a sum of low-frequency sinusoids in UV whose amplitudes are a
    fixed random function of sin(pose); a disc of valid texels; smooth κ and w with some zero texels;
    a few displacement outliers. ``basis_seed`` fixes the function, ``seed`` the poses."""
    fixed = torch.Generator().manual_seed(basis_seed)
    k = 6
    # sin(angle) has variance ≈ pose_scale² / 3; summed over 3·n_joints angles, n_joints · pose_scale²
    mix = torch.randn(3 * n_joints, k, generator=fixed) * 1.5 / (n_joints * pose_scale**2) ** 0.5
    freq = torch.randint(1, 4, (2, k, 2), generator=fixed).float() * torch.pi
    phase = torch.rand(2, k, generator=fixed) * 2 * torch.pi
    colour = torch.rand(2, k, 3, generator=fixed) * 2 - 1
    g = torch.Generator().manual_seed(seed)
    pose = (torch.rand(n, n_joints, 3, generator=g) * 2 - 1) * pose_scale
    coeff = torch.tanh(torch.sin(pose.flatten(1)) @ mix)  # (n, k), each a smooth function of the pose
    t = (torch.arange(resolution) + 0.5) / resolution
    v, u = torch.meshgrid(1 - t, t, indexing="ij")
    waves = torch.sin(freq[..., 0, None, None] * u + freq[..., 1, None, None] * v + phase[..., None, None])
    maps = torch.einsum("nk,mkc,mkhw->mnchw", coeff, colour, waves)  # (2, n, 3, R, R)
    texture = (0.5 + 0.12 * maps[0]).clamp(0, 1)
    displacement = 0.006 * maps[1]
    valid = ((u - 0.5) ** 2 + (v - 0.5) ** 2 < 0.2)[None, None].expand(n, 1, -1, -1)
    confidence = (0.6 + 0.4 * torch.sin(3 * u + 2 * v + pose[:, :1, :1, None].sum(-1, keepdim=True))).clamp(
        0, 1
    )
    confidence = torch.where(torch.rand(n, 1, resolution, resolution, generator=g) < 0.1, 0.0, confidence)
    visibility = (0.8 + 0.2 * torch.cos(2 * u - v)).expand(n, 1, -1, -1).clone()
    outlier = torch.rand(n, 1, resolution, resolution, generator=g) < 0.01
    displacement = torch.where(outlier, torch.full_like(displacement, 0.3), displacement)
    return MapsDataset(pose, texture, displacement, confidence, visibility, valid)


def smooth_splits(n_train: int, n_val: int, resolution: int, n_joints: int = 23, seed: int = 0) -> MapsSplits:
    """Training and validation frames of :func:`smooth_maps` (validation poses drawn apart, same function)."""
    return MapsSplits(
        smooth_maps(n_train, resolution, n_joints, seed),
        smooth_maps(n_val, resolution, n_joints, seed + 1),
        list(range(n_train)),
        list(range(n_train, n_train + n_val)),
    )


def downsample(data: MapsDataset, resolution: int) -> MapsDataset:
    """``data`` at a lower ``resolution`` (R / resolution a whole number): texture, κ and w are block means;
    displacement the mean of the block's valid inliers (so outliers do not leak into it); a texel is valid
    when at least half of its block is."""
    factor = data.resolution // resolution
    if resolution == data.resolution:
        return data
    if resolution > data.resolution or factor * resolution != data.resolution:
        raise AvhError(
            f"cannot resample {data.resolution}² maps to {resolution}²: only whole-number reductions"
        )
    pool = torch.nn.functional.avg_pool2d
    batch = data.batch(range(len(data)))
    inlier = (batch["displacement"].abs() <= DISPLACEMENT_RANGE).all(1, keepdim=True) & batch["valid"]
    weight = pool(inlier.float(), factor)
    mean_inlier = pool(batch["displacement"] * inlier, factor) / weight.clamp_min(1e-12)
    displacement = torch.where(weight > 0, mean_inlier, pool(batch["displacement"], factor))
    texture = pool(batch["texture"], factor)
    if data.texture.dtype == torch.uint8:
        texture = (texture * 255).round().to(torch.uint8)
    confidence, visibility = pool(batch["confidence"], factor), pool(batch["visibility"], factor)
    valid = pool(batch["valid"].float(), factor) >= 0.5
    return MapsDataset(data.pose, texture, displacement, confidence, visibility, valid)
