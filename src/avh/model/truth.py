"""Held-out frames of a synthetic capture as a maps dataset of their ground truth.

The avatar a trained model makes for a pose is the capture's body (its fitted shape) in that pose plus
the predicted displacement, coloured by the predicted texture. For a synthetic capture the truth of every
frame is known: the true surface point and colour per texel of the body's UV layout, in the true pose's
root frame. A frame's *true maps* are therefore the true texture and ``true point − body(true pose)``,
defined wherever the truth is; predicting them at the true pose measures the avatar itself, free of the
noise the provided fits leave in the baked maps.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch

from avh.bake.metrics import load_truth
from avh.body import load_body
from avh.capture.layout import Capture, frame_name, read_capture, read_fit
from avh.errors import AvhError
from avh.geometry.uv import texel_map
from avh.model.data import MapsDataset


def held_out_frames(frames: Sequence[int], train: Sequence[int], gap: int, limit: int) -> list[int]:
    """Frames more than ``gap`` frames from every training frame, thinned evenly to at most ``limit``."""
    train_array = np.asarray(sorted(train))
    far = [f for f in frames if train_array.size == 0 or np.abs(train_array - f).min() > gap]
    if len(far) <= limit:
        return far
    return [far[i] for i in np.linspace(0, len(far) - 1, limit).round().astype(int)]


def truth_dataset(
    capture: str | os.PathLike | Capture,
    frames: Sequence[int],
    resolution: int,
    shape: np.ndarray | None = None,
) -> MapsDataset:
    """The true maps of ``frames`` at ``resolution`` (module docstring), posed by the true fits, for the
    body of ``shape`` (default: the capture's fitted shape, the avatar's).

    κ and w are 1 wherever the truth is defined, so every defined texel counts in the losses and metrics."""
    capture = capture if isinstance(capture, Capture) else read_capture(capture)
    if not capture.has_ground_truth:
        raise AvhError(f"{capture.root}: no ground truth (only synthetic captures have one)")
    body = load_body(capture.body_model)
    shape = torch.as_tensor(capture.shape if shape is None else shape, dtype=torch.float32)
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution,
                       body.valid_faces)  # fmt: skip
    valid_path = capture.ground_truth_dir() / "valid.png"
    poses, textures, displacements, valids = [], [], [], []
    for frame in frames:
        truth = load_truth(capture.ground_truth_dir(frame), valid_path, resolution)
        pose = read_fit(capture.ground_truth_dir() / "fits" / f"{frame_name(frame)}.json").pose
        with torch.no_grad():
            vertices = body.forward(torch.as_tensor(pose, dtype=torch.float32)[None], shape).vertices[0]
        body_points = texels.image(texels.sample(vertices.numpy()))
        valid = truth.valid & texels.valid
        poses.append(pose)
        textures.append(truth.texture.transpose(2, 0, 1))
        displacements.append(np.where(valid[..., None], truth.position - body_points, 0.0).transpose(2, 0, 1))
        valids.append(valid[None])
    valid = np.stack(valids)
    ones = valid.astype(np.float32)
    return MapsDataset(np.stack(poses), np.stack(textures), np.stack(displacements), ones, ones, valid)
