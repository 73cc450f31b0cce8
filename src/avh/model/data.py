"""Training data for the network: an in-memory dataset of maps, its on-disk layout, and smooth synthetic maps.

Every item is a dict: ``pose`` (J, 3) axis-angle, ``texture`` (3, R, R) in [0, 1], ``displacement``
(3, R, R) metres, ``confidence`` κ and ``visibility`` w (1, R, R) in [0, 1], ``valid`` (1, R, R) bool.

On disk (DESIGN.md §2)::

    DATASET/dataset.json   {"format": "avh-maps", "version": 1, "resolution": R, "n_joints": J,
                            "train": [{"frame": 12, "pose": [[x, y, z], ...]}, ...], "val": [...],
                            optional: "capture": its folder, "gap": validation frames' distance
                            (frames) from training frames, "body_model" and "shape": the body
                            the displacements are offsets from}
    DATASET/frames/000012/texture.png        8-bit sRGB
                          displacement.exr   float32 RGB = xyz, metres, root frame
                          confidence.exr     float32 Y, κ
                          visibility_w.exr   float32 Y, w
                          valid.png          8-bit gray, nonzero = inside the UV layout
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.utils.data import Dataset

from avh.errors import AvhError
from avh.model.network import DISPLACEMENT_RANGE
from avh.storage import read_exr, read_json, read_png, write_exr, write_json, write_png

FORMAT = "avh-maps"
KEYS = ("pose", "texture", "displacement", "confidence", "visibility", "valid")
FILES = {
    "texture": "texture.png",
    "displacement": "displacement.exr",
    "confidence": "confidence.exr",
    "visibility": "visibility_w.exr",
    "valid": "valid.png",
}
"""Each map's file in a frame folder."""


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

    def batch(self, indices: list[int] | torch.Tensor) -> dict[str, torch.Tensor]:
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

    def subset(self, indices: list[int] | torch.Tensor) -> MapsDataset:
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


def frame_dir(root: str | os.PathLike, frame: int) -> Path:
    return Path(root) / "frames" / f"{frame:06d}"


def write_frame(folder: str | os.PathLike, item: dict[str, Any]) -> None:
    """Write one frame's maps (a dict as :class:`MapsDataset` yields) in the on-disk layout."""
    folder = Path(folder)
    arrays = {key: np.asarray(torch.as_tensor(value).cpu()) for key, value in item.items()}
    texture = arrays["texture"]
    if texture.dtype != np.uint8:
        texture = np.round(np.clip(texture, 0, 1) * 255).astype(np.uint8)
    write_png(folder / FILES["texture"], texture.transpose(1, 2, 0))
    write_exr(folder / FILES["displacement"], arrays["displacement"].transpose(1, 2, 0))
    write_exr(folder / FILES["confidence"], arrays["confidence"][0])
    write_exr(folder / FILES["visibility"], arrays["visibility"][0])
    write_png(folder / FILES["valid"], arrays["valid"][0].astype(np.uint8) * 255)


def write_dataset(root: str | os.PathLike, splits: MapsSplits) -> None:
    """Write ``splits`` as ``root/dataset.json`` and ``root/frames/NNNNNN/`` (the frames first)."""
    entries: dict[str, list[dict[str, Any]]] = {}
    for name, data, frames in (
        ("train", splits.train, splits.train_frames),
        ("val", splits.val, splits.val_frames),
    ):
        entries[name] = []
        for i, frame in enumerate(frames):
            write_frame(frame_dir(root, frame), {key: getattr(data, key)[i] for key in KEYS})  # uint8 kept
            entries[name].append({"frame": int(frame), "pose": data.pose[i].tolist()})
    write_json(
        Path(root) / "dataset.json",
        {
            "format": FORMAT,
            "version": 1,
            "resolution": splits.train.resolution,
            "n_joints": splits.train.n_joints,
            **entries,
        },
    )


def read_frame(folder: Path, resolution: int) -> dict[str, np.ndarray]:
    """Read one frame folder as (C, R, R) arrays; a missing file or a map of the wrong size raises
    :class:`AvhError`."""
    maps = {}
    for key, name in FILES.items():
        array = read_png(folder / name) if name.endswith(".png") else read_exr(folder / name)
        shape = (
            (resolution, resolution, 3) if key in ("texture", "displacement") else (resolution, resolution)
        )
        if array.shape != shape:
            raise AvhError(f"{folder / name}: shape {array.shape}, expected {shape}")
        maps[key] = array.transpose(2, 0, 1) if array.ndim == 3 else array[None]
    maps["valid"] = maps["valid"] > 0
    return maps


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
        maps = read_frame(frame_dir(self.root, self.frames[index]), self.stored)
        one = MapsDataset(self.poses[index : index + 1], *(maps[k][None] for k in KEYS[1:]))
        return downsample(one, self.resolution)[0]


def _read_index(root: Path) -> tuple[int, dict[str, tuple[list[int], np.ndarray]]]:
    """``dataset.json``: the stored resolution and, per split, its frames and poses."""
    meta = read_json(root / "dataset.json")
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise AvhError(f"{root / 'dataset.json'}: not an avh maps dataset (format must be {FORMAT!r})")
    try:
        resolution, n_joints = int(meta["resolution"]), int(meta["n_joints"])
        splits = {
            name: (
                [int(e["frame"]) for e in meta[name]],
                np.asarray([e["pose"] for e in meta[name]], np.float32).reshape(-1, n_joints, 3),
            )
            for name in ("train", "val")
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise AvhError(f"{root / 'dataset.json'}: malformed ({type(exc).__name__}: {exc})") from None
    for name, (frames, _) in splits.items():
        if not frames:
            raise AvhError(f"{root / 'dataset.json'}: no {name} frames")
    return resolution, splits


def open_frames(path: str | os.PathLike, resolution: int | None = None) -> tuple[FramesOnDisk, FramesOnDisk]:
    """A dataset folder's training and validation frames, read from disk on access at ``resolution``
    (default: as stored)."""
    root = Path(path)
    stored, splits = _read_index(root)
    return tuple(
        FramesOnDisk(root, frames, poses, stored, resolution or stored)  # type: ignore[return-value]
        for frames, poses in (splits["train"], splits["val"])
    )


def open_dataset(path: str | os.PathLike) -> MapsSplits:
    """Read a dataset folder (layout in this module's docstring) into memory."""
    root = Path(path)
    resolution, splits = _read_index(root)
    datasets = {}
    with ThreadPoolExecutor(min(8, os.cpu_count() or 1)) as pool:
        for name, (frames, poses) in splits.items():
            items = list(pool.map(lambda f: read_frame(frame_dir(root, f), resolution), frames))
            datasets[name] = MapsDataset(poses, *(np.stack([it[k] for it in items]) for k in KEYS[1:]))
    return MapsSplits(datasets["train"], datasets["val"], splits["train"][0], splits["val"][0])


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


def average_maps(data: Dataset) -> AverageMaps:
    """The per-texel mean maps of ``data``'s frames and the texels they saw (:class:`AverageMaps`)."""
    texture_sum = displacement_sum = count = observed = None
    for index in range(len(data)):
        item = data[index]
        valid_inlier = (item["displacement"].abs() <= DISPLACEMENT_RANGE).all(0, keepdim=True) & item["valid"]
        inlier = valid_inlier.float()
        seen = item["valid"] & (item["confidence"] >= OBSERVED)
        if texture_sum is None:
            texture_sum = torch.zeros_like(item["texture"])
            displacement_sum, count = torch.zeros_like(item["displacement"]), torch.zeros_like(inlier)
            observed = torch.zeros_like(seen)
        texture_sum += item["texture"]
        displacement_sum += item["displacement"] * inlier
        count += inlier
        observed |= seen
    if texture_sum is None:
        raise AvhError("cannot average the maps of an empty dataset")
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
