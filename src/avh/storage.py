"""Files on disk: atomic writes, JSON, PNG and EXR maps.

Every file a stage writes goes to a temporary name in the same folder and is renamed into place, so a
killed run never leaves a half-written file under the final name.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar, cast

import numpy as np

T = TypeVar("T")

_UMASK = os.umask(0)
os.umask(_UMASK)


TEMP_NAME = re.compile(r"\.(?P<stem>.+)\.[a-z0-9_]{8}(?P<suffix>\.[^.]*)?")
"""The name of :func:`atomic_path`'s temporary files: ``.{stem}.<8 random characters>{suffix}``."""


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds. An OS error
    names ``path``, not the temporary file."""
    path = Path(path)
    try:
        output_folder(path.parent)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes files private; give them the usual permissions
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except OSError as exc:
        if exc.filename in (tmp, str(tmp_path)) or exc.filename2 == str(path):
            raise OSError(exc.errno, exc.strerror, str(path)) from None
        raise
    finally:
        tmp_path.unlink(missing_ok=True)


def existing_file(path: str | os.PathLike) -> Path:
    """``path``, a file to read; :class:`AvhError` if it is missing or a folder."""
    from avh.errors import AvhError

    path = Path(path)
    if path.is_dir():
        raise AvhError(f"{path}: is a folder, not a file")
    if not path.is_file():
        raise AvhError(f"{path}: file not found")
    return path


def output_folder(path: str | os.PathLike) -> Path:
    """``path`` as a folder to write into, made if missing; a file in the way raises :class:`AvhError`."""
    from avh.errors import AvhError, os_error_message

    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AvhError(os_error_message(exc)) from None
    if not path.is_dir():
        raise AvhError(f"{path}: is a file, not a folder")
    return path


def output_file(path: str | os.PathLike) -> Path:
    """``path`` as a file to write, checked before any work: not a folder, in a folder (made if missing)
    that can be written; else :class:`AvhError`."""
    from avh.errors import AvhError

    path = Path(path)
    if path.is_dir():
        raise AvhError(f"{path}: is a folder, not a file")
    folder = output_folder(path.parent)
    if not os.access(folder, os.W_OK):
        raise AvhError(f"{path}: its folder {folder} cannot be written (read-only or no permission)")
    return path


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


def write_exr(path: str | os.PathLike, array: np.ndarray) -> None:
    """Write an HxW (channel "Y") or HxWx3 (channel "RGB") float map as float32 EXR, ZIP, atomically."""
    import OpenEXR

    array = np.ascontiguousarray(array, dtype=np.float32)
    if array.ndim == 2:
        name = "Y"
    elif array.ndim == 3 and array.shape[2] == 3:
        name = "RGB"
    else:
        raise ValueError(f"{path}: EXR maps are HxW or HxWx3, got shape {array.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp:
        OpenEXR.File(header, {name: array}).write(str(tmp))


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR map written by :func:`write_exr`: HxW or HxWx3 float32."""
    import OpenEXR

    from avh.errors import AvhError

    path = existing_file(path)
    try:
        with native_output_hidden():  # OpenEXR prints about a damaged file before it raises
            channels = OpenEXR.File(str(path)).channels()
    except (RuntimeError, ValueError, TypeError) as exc:
        raise AvhError(f"{path}: not a readable EXR file ({' '.join(str(exc).split())})") from None
    for name in ("RGB", "Y"):
        if name in channels:
            return np.ascontiguousarray(channels[name].pixels, dtype=np.float32)
    raise AvhError(f"{path}: EXR has channels {', '.join(channels)}, expected RGB or Y")


def write_png(path: str | os.PathLike, array: np.ndarray, compression: int = 3) -> None:
    """Write a uint8 HxW (gray) or HxWx3 (RGB) image as PNG (zlib ``compression`` 0–9), atomically."""
    import cv2

    if array.dtype != np.uint8 or not (array.ndim == 2 or (array.ndim == 3 and array.shape[2] == 3)):
        raise ValueError(f"{path}: PNG images are uint8 HxW or HxWx3, got {array.dtype} {array.shape}")
    image = array if array.ndim == 2 else cv2.cvtColor(array, cv2.COLOR_RGB2BGR)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image, [cv2.IMWRITE_PNG_COMPRESSION, compression]):
            raise OSError(f"{path}: could not write PNG")


def read_png(path: str | os.PathLike) -> np.ndarray:
    """Read a PNG as uint8: HxW for gray, HxWx3 RGB for color (an alpha channel is dropped)."""
    import cv2

    from avh.errors import AvhError

    path = existing_file(path)
    with native_output_hidden():  # OpenCV logs about a damaged file before it gives up
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise AvhError(f"{path}: not a readable PNG image")
    if image.dtype != np.uint8:
        raise AvhError(f"{path}: expected an 8-bit PNG, got {image.dtype}")
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return image


_hidden = {"depth": 0}
_hidden_saved: list[int] = []
_hidden_lock = threading.Lock()


@contextlib.contextmanager
def native_output_hidden() -> Iterator[None]:
    """Inside the block, what C libraries print to the process's stdout and stderr (file descriptors 1
    and 2) is dropped, so that a damaged file becomes the one line of its :class:`AvhError`. Nests and
    works across threads: the descriptors come back when the last block ends."""
    with _hidden_lock:
        if _hidden["depth"] == 0:
            sys.stdout.flush()
            sys.stderr.flush()
            _hidden_saved[:] = [os.dup(1), os.dup(2)]
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            os.close(null)
        _hidden["depth"] += 1
    try:
        yield
    finally:
        with _hidden_lock:
            _hidden["depth"] -= 1
            if _hidden["depth"] == 0:
                for fd, saved in zip((1, 2), _hidden_saved, strict=True):
                    os.dup2(saved, fd)
                    os.close(saved)


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")


def read_result(path: str | os.PathLike, cls: type[T]) -> T:
    """A stage's result dataclass ``cls`` read back from the JSON file it wrote (``asdict``); a missing
    file or a record of another shape raises :class:`AvhError` naming it. Nested values stay as JSON has
    them (dicts, lists; keys as strings)."""
    from avh.errors import AvhError

    data = read_json(path)
    names = {f.name for f in dataclasses.fields(cast(Any, cls))}
    if not isinstance(data, dict) or not names >= set(data):
        raise AvhError(f"{path}: not a {cls.__name__} record")
    try:
        return cls(**data)
    except TypeError as exc:
        raise AvhError(f"{path}: not a {cls.__name__} record ({exc})") from None
