"""Bake quality against a synthetic capture's ground truth (texture PSNR, surface error, coverage)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from avh.storage import read_exr, read_png

CONFIDENT = 0.5
"""κ at or above this counts as a confident texel (the issue's and the paper's figures)."""


@dataclass
class Truth:
    """One frame's true maps at the bake's resolution; ``valid`` where the truth is defined."""

    texture: np.ndarray
    """(R, R, 3) float32 in [0, 1]."""
    position: np.ndarray
    """(R, R, 3) float32, posed root frame."""
    valid: np.ndarray
    """(R, R) bool."""


def load_truth(frame_dir: Path, valid_path: Path, resolution: int) -> Truth:
    """Read ``texture.png`` and ``position.exr`` of a ground-truth frame, resampled to ``resolution``."""
    texture = read_png(frame_dir / "texture.png").astype(np.float32) / 255.0
    position = read_exr(frame_dir / "position.exr")
    return resample_truth(texture, position, read_png(valid_path) > 0, resolution)


def resample_truth(texture: np.ndarray, position: np.ndarray, valid: np.ndarray, resolution: int) -> Truth:
    """True maps (texture in [0, 1], position NaN where undefined, ``valid`` texels of the UV layout) at
    ``resolution``.

    Resampling is a normalised area/bilinear filter over the defined texels only, so island borders do
    not blend in undefined values; a texel counts as defined where all its sources were."""
    defined = valid & np.isfinite(position).all(axis=2)
    if texture.shape[0] == resolution:
        return Truth(texture, np.where(defined[..., None], position, 0.0), defined)
    interp = cv2.INTER_AREA if texture.shape[0] > resolution else cv2.INTER_LINEAR
    size = (resolution, resolution)
    weight = cv2.resize(defined.astype(np.float32), size, interpolation=interp)
    ok = weight > 0.999
    safe = np.maximum(weight, 1e-6)[..., None]
    tex = cv2.resize(texture * defined[..., None], size, interpolation=interp) / safe
    pos = cv2.resize(np.where(defined[..., None], position, 0.0), size, interpolation=interp) / safe
    return Truth(tex.astype(np.float32), pos.astype(np.float32), ok)


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB) of two [0, 1] images over ``mask``; inf if they agree exactly, nan if the mask is empty."""
    if not mask.any():
        return float("nan")
    mse = float(np.mean((a[mask] - b[mask]) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def frame_metrics(
    texture: np.ndarray,
    displacement: np.ndarray,
    confidence: np.ndarray,
    valid: np.ndarray,
    shadow_points: np.ndarray,
    truth: Truth,
) -> dict[str, float]:
    """The issue's per-frame figures: texture PSNR over κ ≥ 0.5 and over all valid texels, the surface
    point error |s + d − true| (mean and 95th percentile, mm) over κ ≥ 0.5, and the coverage (share of
    valid texels with κ ≥ 0.5). ``texture`` is uint8; ``shadow_points`` is s, (R, R, 3)."""
    valid = valid & truth.valid
    confident = valid & (confidence >= CONFIDENT)
    tex = texture.astype(np.float32) / 255.0
    error_mm = np.linalg.norm(shadow_points + displacement - truth.position, axis=2)[confident] * 1000.0
    return {
        "psnr_confident_db": psnr(tex, truth.texture, confident),
        "psnr_valid_db": psnr(tex, truth.texture, valid),
        "surface_error_mean_mm": float(error_mm.mean()) if error_mm.size else float("nan"),
        "surface_error_p95_mm": float(np.percentile(error_mm, 95)) if error_mm.size else float("nan"),
        "coverage": float(confident.sum() / max(valid.sum(), 1)),
    }


def summarize(per_frame: dict[int, dict[str, float]]) -> dict[str, float]:
    """Mean of each figure over the frames that have it (finite values only)."""
    keys = sorted({k for m in per_frame.values() for k in m})
    out = {}
    for key in keys:
        values = np.array([m[key] for m in per_frame.values() if key in m], dtype=np.float64)
        values = values[np.isfinite(values)]
        out[key] = float(values.mean()) if values.size else float("nan")
    return out
