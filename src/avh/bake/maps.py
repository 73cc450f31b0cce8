"""A frame's maps on disk: the one writer and reader of a frame folder (a bake's ``frames/NNNNNN/``, a
dataset's, ``avh animate``'s ``maps/NAME/``).

```
texture.png         (R, R, 3) 8-bit sRGB
displacement.exr    (R, R, 3) float32 x − s, metres, posed root frame
confidence.exr      (R, R) float32 κ in [0, 1]
visibility_w.exr    (R, R) float32 w, the registered body's visibility
valid.png           (R, R) 255 inside the UV layout
stats.json          a bake's statistics, written last: it marks the frame done
truth_error.exr     (R, R, 3) float32 a bake's error against a synthetic capture's truth, mm, in each
                    texel's surface frame (t_u, t_v, n); NaN where not measured (avh.bake.metrics)
```
Images have row 0 at the top (texel (i, j) at u = (j + ½)/R, v = 1 − (i + ½)/R).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avh.errors import AvhError
from avh.storage import read_exr, read_png, write_exr, write_json, write_png

FILES = {
    "texture": "texture.png",
    "displacement": "displacement.exr",
    "confidence": "confidence.exr",
    "visibility": "visibility_w.exr",
    "valid": "valid.png",
}
"""Each map's file in a frame folder."""
STATS = "stats.json"
TRUTH_ERROR = "truth_error.exr"


@dataclass
class FrameMaps:
    """One frame's maps (R × R, row 0 at the top) and statistics."""

    texture: np.ndarray
    """(R, R, 3) uint8 sRGB."""
    displacement: np.ndarray
    """(R, R, 3) float32 x − s, metres, root frame."""
    confidence: np.ndarray
    """(R, R) float32 κ in [0, 1]; 0 without a match and outside the layout."""
    visibility_w: np.ndarray
    """(R, R) float32 w, visibility of M^R; 0 outside the layout."""
    valid: np.ndarray
    """(R, R) bool texels inside the layout."""
    stats: dict[str, Any]
    """mean κ, coverage, match counts by case, registration distances, seconds per step."""


def frame_dir(root: str | os.PathLike, frame: int) -> Path:
    """The folder of one frame's maps in a bake or dataset folder: ``ROOT/frames/NNNNNN``."""
    return Path(root) / "frames" / f"{frame:06d}"


def to_uint8(texture: np.ndarray) -> np.ndarray:
    """A texture as 8-bit values: uint8 as it is, floats in [0, 1] rounded."""
    texture = np.asarray(texture)
    return texture if texture.dtype == np.uint8 else np.clip(np.rint(texture * 255), 0, 255).astype(np.uint8)


def write_maps(
    folder: str | os.PathLike,
    texture: np.ndarray,
    displacement: np.ndarray,
    confidence: np.ndarray | None = None,
    visibility: np.ndarray | None = None,
    valid: np.ndarray | None = None,
) -> None:
    """Write the maps given (images, row 0 at the top; ``texture`` uint8 or float in [0, 1]) to
    ``folder``, each atomically."""
    folder = Path(folder)
    write_png(folder / FILES["texture"], to_uint8(texture))
    write_exr(folder / FILES["displacement"], displacement)
    if confidence is not None:
        write_exr(folder / FILES["confidence"], confidence)
    if visibility is not None:
        write_exr(folder / FILES["visibility"], visibility)
    if valid is not None:
        write_png(folder / FILES["valid"], np.asarray(valid, bool).astype(np.uint8) * 255)


def write_frame(folder: str | os.PathLike, maps: FrameMaps, config: dict[str, Any] | None = None) -> None:
    """Write a baked frame: every map, then ``stats.json`` (with ``config``, the bake's settings), which
    marks the frame complete."""
    write_maps(folder, maps.texture, maps.displacement, maps.confidence, maps.visibility_w, maps.valid)
    stats = dict(maps.stats)
    if config is not None:
        stats["config"] = config
    write_json(Path(folder) / STATS, stats)


def remove_maps(folder: str | os.PathLike) -> None:
    """Remove every map file of a frame folder (a frame that failed keeps none of an earlier bake's)."""
    for name in (*FILES.values(), TRUTH_ERROR):
        (Path(folder) / name).unlink(missing_ok=True)


def write_truth_error(folder: str | os.PathLike, local_mm: np.ndarray) -> None:
    """Write a frame's local error map against the truth (:func:`avh.bake.metrics.local_error`)."""
    write_exr(Path(folder) / TRUTH_ERROR, np.asarray(local_mm, np.float32))


def read_truth_error(folder: str | os.PathLike) -> np.ndarray | None:
    """A frame's local error map against the truth, None if the frame has none."""
    path = Path(folder) / TRUTH_ERROR
    return read_exr(path) if path.is_file() else None


def read_maps(folder: str | os.PathLike, resolution: int) -> dict[str, np.ndarray]:
    """Read every map of a frame folder as (C, R, R) arrays (texture uint8, ``valid`` bool); a missing or
    unreadable file, a map of another size, or one holding NaN or infinite values raises
    :class:`AvhError` naming it."""
    folder = Path(folder)
    maps = {}
    for key, name in FILES.items():
        array = read_png(folder / name) if name.endswith(".png") else read_exr(folder / name)
        shape = (resolution, resolution, 3)[: 3 if key in ("texture", "displacement") else 2]
        if array.shape != shape:
            raise AvhError(f"{folder / name}: shape {array.shape}, expected {shape}")
        if not np.isfinite(array).all():
            raise AvhError(f"{folder / name}: holds NaN or infinite values")
        maps[key] = array.transpose(2, 0, 1) if array.ndim == 3 else array[None]
    maps["valid"] = maps["valid"] > 0
    return maps
