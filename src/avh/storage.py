"""Files on disk: atomic writes, JSON, PNG and EXR maps.

Every file a stage writes goes to a temporary name in the same folder and is renamed into place, so a
killed run never leaves a half-written file under the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        tmp_path.unlink(missing_ok=True)


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, default=_json_default) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON file; a missing or malformed file raises :class:`AvhError` naming it."""
    from avh.errors import AvhError

    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise AvhError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise AvhError(f"{path}: not valid JSON ({exc})") from None


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def write_exr(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write an (H, W) or (H, W, 3) float32 map as ZIP-compressed EXR ("Y" or "RGB" channels)."""
    import OpenEXR

    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim == 3 and array.shape[2] == 1:
        array = array[:, :, 0]
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3):
        raise ValueError(f"EXR maps are (H, W) or (H, W, 3), got {array.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp, OpenEXR.File(header, {"Y" if array.ndim == 2 else "RGB": array}) as exr:
        exr.write(str(tmp))


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read a map written by :func:`write_exr`: (H, W) or (H, W, 3) float32."""
    import OpenEXR

    from avh.errors import AvhError

    try:
        with OpenEXR.File(str(path)) as exr:
            channels = exr.channels()
            name = "RGB" if "RGB" in channels else "Y" if "Y" in channels else None
            if name is None:
                raise AvhError(f"{path}: EXR has channels {sorted(channels)}, expected RGB or Y")
            return np.asarray(channels[name].pixels, dtype=np.float32)
    except (OSError, RuntimeError) as exc:
        raise AvhError(f"{path}: cannot read EXR ({exc})") from None


def write_png(path: str | os.PathLike, array: np.ndarray, compression: int = 3) -> None:
    """Write an (H, W) or (H, W, 3) uint8 image (RGB order) as PNG (zlib ``compression`` 0–9)."""
    import cv2

    array = np.asarray(array)
    if array.dtype != np.uint8:
        raise ValueError(f"PNG images are uint8, got {array.dtype}")
    bgr = array[:, :, ::-1] if array.ndim == 3 else array
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(bgr), [cv2.IMWRITE_PNG_COMPRESSION, compression]):
            raise OSError(f"{path}: cannot write PNG")


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read an 8-bit image (PNG or JPEG) as (H, W) gray or (H, W, 3) RGB uint8."""
    import cv2

    from avh.errors import AvhError

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise AvhError(f"{path}: missing or not a readable image")
    if image.dtype != np.uint8:
        raise AvhError(f"{path}: expected an 8-bit image, got {image.dtype}")
    if image.ndim == 3:
        image = image[:, :, 2::-1] if image.shape[2] >= 3 else image[:, :, 0]
    return np.ascontiguousarray(image)
