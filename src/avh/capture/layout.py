"""The capture folder layout (README "Capture folder layout") and its reader.

```
DIR/capture.json                  fps, body model, frame list
DIR/scans/NNNNNN/scan.obj|.glb|.ply   one mesh per frame in metres: textured (OBJ with its .mtl and
                                  texture) or with vertex colours (PLY)
DIR/fits/shape.json               the shape shared by all frames
DIR/fits/NNNNNN.json              per frame: pose, global rotation, translation, scale
DIR/fits/easymocap/NNNNNN.json    the same fits as EasyMocap SMPL output (optional)
DIR/ground_truth/...              only for synthetic captures: true fits, broken frames, per-frame maps
```
Frame folders and files are named by the zero-padded (6-digit) frame index.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avh.body import BODY_MODELS, BodyModel
from avh.body.fit import FrameFit
from avh.errors import AvhError, finite_array
from avh.storage import read_json, write_json

FORMAT = "avh-capture"
VERSION = 1
CAPTURE_FILE = "capture.json"
SCAN_NAMES = ("scan.obj", "scan.glb", "scan.gltf", "scan.ply")


def frame_name(frame: int) -> str:
    """The 6-digit zero-padded name of a frame's folder or file."""
    return f"{frame:06d}"


@dataclass
class Capture:
    """A capture folder, read: what every later stage needs to find its inputs."""

    root: Path
    fps: float
    body_model: str
    frames: list[int]
    shape: np.ndarray
    """The fitted shape shared by all frames."""
    fits: dict[int, FrameFit]
    scans: dict[int, Path]
    broken_frames: list[int] = field(default_factory=list)
    """Frames known to be broken (only a synthetic capture's ground truth knows them)."""
    has_ground_truth: bool = False

    def ground_truth_dir(self, frame: int | None = None) -> Path:
        """``ground_truth/`` or, for a frame, ``ground_truth/NNNNNN/``."""
        base = self.root / "ground_truth"
        return base if frame is None else base / frame_name(frame)

    def check(self, body: BodyModel) -> None:
        """Raise :class:`AvhError` naming the file unless the shape and every fit suit ``body``."""
        if self.shape.shape != (body.shape_dim,):
            raise AvhError(
                f"{self.root / 'fits' / 'shape.json'}: 'shape' has {self.shape.size} values, the "
                f"{body.name} body takes {body.shape_dim}"
            )
        joints = len(body.pose_joints)
        for frame, fit in self.fits.items():
            if len(fit.pose) != joints:
                raise AvhError(
                    f"{self.root / 'fits' / f'{frame_name(frame)}.json'}: 'pose' has {len(fit.pose)} joints, "
                    f"the {body.name} body {joints}"
                )


def fit_record(fit: FrameFit) -> dict[str, Any]:
    """A fit as its file holds it (values rounded to 1e-7)."""
    return {
        "pose": np.asarray(fit.pose, dtype=np.float64).round(7),
        "scale": float(fit.scale),
        "global_rotation": np.asarray(fit.global_rotation, dtype=np.float64).round(7),
        "translation": np.asarray(fit.translation, dtype=np.float64).round(7),
    }


def write_fit(path: str | os.PathLike, fit: FrameFit) -> None:
    write_json(path, fit_record(fit))


def read_fit(path: Path) -> FrameFit:
    """Read a per-frame fit file; a missing key or a wrong shape raises :class:`AvhError` naming it."""
    data = read_json(path)
    if not isinstance(data, dict):
        raise AvhError(f"{path}: expected a JSON object with pose, global_rotation, translation, scale")
    pose = _array(data, "pose", path, None)
    if pose.ndim != 2 or pose.shape[1] != 3:
        raise AvhError(f"{path}: 'pose' must be a list of 3-vectors (axis-angle per joint), got {pose.shape}")
    scale = _array(data, "scale", path, ()) if "scale" in data else np.array(1.0)
    if not scale > 0:
        raise AvhError(f"{path}: 'scale' must be positive")
    rotation = _array(data, "global_rotation", path, (3,))
    return FrameFit(pose, rotation, _array(data, "translation", path, (3,)), float(scale))


def write_shape(path: str | os.PathLike, body_model: str, shape: np.ndarray) -> None:
    write_json(path, {"body_model": body_model, "shape": np.asarray(shape, dtype=np.float64).round(7)})


def read_shape(path: Path) -> np.ndarray:
    data = read_json(path)
    if not isinstance(data, dict):
        raise AvhError(f"{path}: expected a JSON object with 'shape'")
    shape = _array(data, "shape", path, None)
    if shape.ndim != 1 or not shape.size:
        raise AvhError(f"{path}: 'shape' must be a list of numbers, got shape {shape.shape}")
    return shape


def _array(data: dict, key: str, path: Path, shape: tuple[int, ...] | None) -> np.ndarray:
    if key not in data:
        raise AvhError(f"{path}: missing '{key}'")
    return finite_array(data[key], f"{path}: '{key}'", shape)


def find_scan(folder: Path) -> Path:
    """The mesh file of a frame folder: ``scan.*``, else the folder's only mesh file."""
    for name in SCAN_NAMES:
        if (folder / name).is_file():
            return folder / name
    meshes = sorted(p for p in folder.glob("*") if p.suffix.lower() in (".obj", ".glb", ".gltf", ".ply"))
    if len(meshes) != 1:
        found = "no mesh file" if not meshes else f"{len(meshes)} mesh files"
        raise AvhError(f"{folder}: expected one scan mesh (.obj, .glb, .gltf or .ply), found {found}")
    return meshes[0]


def read_capture(path: str | os.PathLike) -> Capture:
    """Read a capture folder's index, fits and scan paths (the scans themselves load with
    :func:`avh.geometry.meshio.load_scan`). Every problem raises :class:`AvhError` naming the file."""
    root = Path(path)
    if not root.is_dir():
        raise AvhError(f"{root}: capture folder not found")
    index_path = root / CAPTURE_FILE
    index = read_json(index_path)
    if not isinstance(index, dict):
        raise AvhError(f"{index_path}: expected a JSON object")
    for key in ("fps", "body_model", "frames"):
        if key not in index:
            raise AvhError(f"{index_path}: missing '{key}'")
    if index["body_model"] not in BODY_MODELS:
        raise AvhError(
            f"{index_path}: unknown body_model {index['body_model']!r} (one of {', '.join(BODY_MODELS)})"
        )
    frames = index["frames"]
    if not isinstance(frames, list) or not all(isinstance(f, int) and f >= 0 for f in frames) or not frames:
        raise AvhError(f"{index_path}: 'frames' must be a non-empty list of frame indices")
    if len(set(frames)) != len(frames):
        raise AvhError(f"{index_path}: 'frames' lists a frame twice")
    fps = index["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps) or fps <= 0:
        raise AvhError(f"{index_path}: 'fps' must be a positive number")
    shape = read_shape(root / "fits" / "shape.json")
    fits = {f: read_fit(root / "fits" / f"{frame_name(f)}.json") for f in frames}
    joints = len(fits[frames[0]].pose)
    for f in frames:
        if len(fits[f].pose) != joints:
            raise AvhError(
                f"{root / 'fits' / f'{frame_name(f)}.json'}: 'pose' has {len(fits[f].pose)} joints, frame "
                f"{frames[0]}'s {joints}"
            )
    scans = {}
    for f in frames:
        folder = root / "scans" / frame_name(f)
        if not folder.is_dir():
            raise AvhError(f"{folder}: scan folder of frame {f} not found")
        scans[f] = find_scan(folder)
    truth_path = root / "ground_truth" / "ground_truth.json"
    broken: list[int] = []
    if truth_path.is_file():
        truth = read_json(truth_path)
        found = truth.get("broken_frames", []) if isinstance(truth, dict) else None
        if not isinstance(found, list) or not all(isinstance(f, int) for f in found):
            raise AvhError(f"{truth_path}: 'broken_frames' must be a list of frame indices")
        broken = found
    return Capture(
        root,
        float(fps),
        str(index["body_model"]),
        list(frames),
        shape,
        fits,
        scans,
        broken,
        truth_path.is_file(),
    )
