"""Pose → maps: a trained run's network, with the body it was trained for, run on new poses.

A run folder (``avh train``) names its dataset in ``config.json``; a dataset baked from a capture holds
the body model and the shared shape that the displacements are offsets from (``dataset.json``'s
``body_model`` and ``shape``). The avatar of a pose is that body in that shape, so a run is loaded with
both.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from avh.body import BODY_MODELS, BodyModel, load_body
from avh.dataset.index import INDEX, read_index
from avh.errors import AvhError, finite_array
from avh.model.network import AVHNet


@dataclass
class Run:
    """A trained network and the body its maps belong to."""

    root: Path
    model: AVHNet
    body: BodyModel
    shape: np.ndarray
    """(shape_dim,) the avatar's body shape."""
    train_poses: np.ndarray
    """(N, J, 3) the poses of the frames it was trained on."""

    @property
    def resolution(self) -> int:
        return self.model.resolution


def load_run(
    run: str | os.PathLike, device: str | torch.device = "cpu", body: BodyModel | None = None
) -> Run:
    """Load ``run/best.pt`` and the body model and shape of the dataset it was trained on (``body``: an
    already constructed body model of that name, e.g. an SMPL model with its files)."""
    from avh.model.train import load_model, run_dataset

    root = Path(run)
    if not root.is_dir():
        raise AvhError(f"{root}: run folder not found")
    dataset = run_dataset(root)
    index, index_path = read_index(dataset), dataset / INDEX
    if index.body_model is None or index.shape is None:
        raise AvhError(f"{index_path}: no 'body_model' and 'shape' (a dataset baked from a capture has them)")
    name = index.body_model
    if name not in BODY_MODELS:
        raise AvhError(f"{index_path}: unknown body_model {name!r} (one of {', '.join(BODY_MODELS)})")
    if body is None:
        body = load_body(name)
    elif body.name != name:
        raise AvhError(f"{index_path}: the run's body model is {name!r}, not {body.name!r}")
    shape = finite_array(index.shape, f"{index_path}: 'shape'", (body.shape_dim,))
    model = load_model(root / "best.pt", device)
    if model.n_joints != len(body.pose_joints):
        raise AvhError(
            f"{root / 'best.pt'}: the network takes {model.n_joints} joints, the {name} body "
            f"{len(body.pose_joints)}"
        )
    return Run(root, model, body, shape, index.train.poses)


def synthesize(model: AVHNet, poses: np.ndarray, batch_size: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The maps of ``poses`` (N, J, 3): texture (N, R, R, 3) in [0, 1] and displacement (N, R, R, 3)
    metres in the posed root frame, as float32 images (row 0 at the top), in batches, without grad."""
    poses = np.asarray(poses, np.float32)
    if poses.ndim != 3 or poses.shape[1:] != (model.n_joints, 3) or len(poses) == 0:
        raise AvhError(f"poses must have shape (N ≥ 1, {model.n_joints}, 3), got {poses.shape}")
    device = next(model.parameters()).device
    textures, displacements = [], []
    model.eval()
    with torch.no_grad():
        for start in range(0, len(poses), batch_size):
            texture, displacement = model(torch.from_numpy(poses[start : start + batch_size]).to(device))
            textures.append(texture.permute(0, 2, 3, 1).float().cpu().numpy())
            displacements.append(displacement.permute(0, 2, 3, 1).float().cpu().numpy())
    return np.concatenate(textures), np.concatenate(displacements)
