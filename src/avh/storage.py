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
    """Write an (H, W) or (H, W, 3) float map as a ZIP-compressed float32 EXR ("Y" or "RGB"), atomically."""
    import OpenEXR

    array = np.ascontiguousarray(array, dtype=np.float32)
    channels = {"Y": array} if array.ndim == 2 else {"RGB": array}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        OpenEXR.File(header, channels).write(str(tmp))


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR written by :func:`write_exr`: (H, W) or (H, W, 3) float32."""
    import OpenEXR

    channels = OpenEXR.File(str(path)).channels()
    name = "Y" if "Y" in channels else "RGB"
    return np.asarray(channels[name].pixels, dtype=np.float32)


def write_png(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write a uint8 (H, W) gray or (H, W, 3) RGB image as PNG, atomically."""
    import cv2

    array = np.asarray(array, np.uint8)
    image = cv2.cvtColor(array, cv2.COLOR_RGB2BGR) if array.ndim == 3 else array
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise OSError(f"{path}: could not write PNG")


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG as uint8 (H, W) gray or (H, W, 3) RGB."""
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        from avh.errors import AvhError

        raise AvhError(f"{path}: not a readable PNG")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image
