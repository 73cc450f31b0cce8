"""The report's figures: training curves, and the avatar against the truth and both baselines."""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from avh.avatar.synthesize import Run
from avh.body.avatar_mesh import avatar_layout, build_avatar
from avh.body.fit import FrameFit
from avh.model.data import MapsDataset
from avh.model.evaluate import Predictor, evaluate
from avh.model.train import read_log
from avh.render.raycast import framing_camera, render

ERROR_SCALE_MM = 5.0
"""Displacement error shown at full colour in the error maps."""


def training_curves(log_csv: str | os.PathLike) -> bytes:
    """PNG of the texture and displacement losses per epoch (training and validation, log scale), the
    epoch of the best validation loss marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_log(log_csv)
    column = {key: np.array([r[key] for r in rows]) for key in rows[0]}
    best = int(column["epoch"][column["val_loss"].argmin()])
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
    for ax, key in zip(axes, ("texture", "displacement"), strict=True):
        ax.semilogy(column["epoch"], column[key], c="tab:blue", label="training")
        ax.semilogy(column["epoch"], column[f"val_{key}"], c="tab:red", label="validation")
        ax.axvline(best, c="0.6", ls="--", lw=1, label=f"best epoch {best}")
        ax.set(title=f"{key} loss", xlabel="epoch")
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = io.BytesIO()
    fig.savefig(out, dpi=100, format="png")
    plt.close(fig)
    return out.getvalue()


@dataclass
class Panel:
    """One image of the comparison and what it shows."""

    image: np.ndarray
    """(H, W, 3) uint8."""
    label: str
    psnr_db: float | None = None
    displacement_mm: float | None = None

    @property
    def caption(self) -> str:
        scores = "" if self.psnr_db is None else f": {self.psnr_db:.2f} dB, {self.displacement_mm:.2f} mm"
        return self.label + scores


def error_map(error_mm: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(R, R, 3) uint8: per-texel error in mm, 0 → black to ``ERROR_SCALE_MM`` → white through magma;
    texels outside the layout white."""
    import matplotlib

    colours = matplotlib.colormaps["magma"](np.clip(error_mm / ERROR_SCALE_MM, 0, 1))[..., :3]
    return np.where(valid[..., None], np.rint(colours * 255), 255).astype(np.uint8)


def _image(tensor: torch.Tensor) -> np.ndarray:
    """(1, 3, R, R) → (R, R, 3) float32 numpy."""
    return tensor[0].permute(1, 2, 0).float().cpu().numpy()


def comparison(
    run: Run, predictors: dict[str, Predictor], truth: MapsDataset, height: int = 320
) -> list[tuple[list[Panel], list[Panel]]]:
    """For each pose of ``truth`` (true maps, e.g. :func:`avh.model.truth.novel_dataset`): renders of the
    avatar with the true maps and with each predictor's maps (the body in the pose, root frame, so only
    the maps differ), each predictor's with its PSNR and mm against the truth; and the true texture map
    beside each predictor's displacement error map."""
    layout = avatar_layout(run.body, run.resolution)
    rows = []
    for i in range(len(truth)):
        one = truth.subset([i])
        fit = FrameFit(one.pose[0].cpu().numpy(), np.zeros(3, np.float32), np.zeros(3, np.float32))
        true_mesh = build_avatar(
            run.body, run.shape, fit, _image(one.texture), _image(one.displacement), layout
        )
        camera = framing_camera(
            true_mesh.vertices, run.body.up_axis, azimuth=20.0, width=int(0.6 * height), height=height
        )
        valid = one.valid[0, 0].cpu().numpy()
        renders = [Panel(render(true_mesh, camera), "truth")]
        maps = [Panel(np.clip(np.rint(_image(one.texture) * 255), 0, 255).astype(np.uint8), "true texture")]
        for name, predict in predictors.items():
            texture, displacement = predict(one.pose)
            scores = evaluate(_constant(texture, displacement), one)  # the maps just made
            mesh = build_avatar(run.body, run.shape, fit, _image(texture), _image(displacement), layout)
            renders.append(Panel(render(mesh, camera), name, scores["psnr_db"], scores["displacement_mm"]))
            error = np.linalg.norm(_image(displacement) - _image(one.displacement), axis=-1) * 1000
            maps.append(Panel(error_map(error, valid), f"{name}: displacement error"))
        rows.append((renders, maps))
    return rows


def _constant(
    texture: torch.Tensor, displacement: torch.Tensor
) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]:
    """A predictor that answers every pose with the same maps."""

    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return texture, displacement

    return predict
