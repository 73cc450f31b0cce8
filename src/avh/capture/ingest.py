"""``avh capture import``: a capture folder (:mod:`avh.capture.layout`) from a user's scans and SMPL fits.

Scans: a folder of mesh files (``.obj`` with its MTL and texture, ``.glb``, ``.gltf``, ``.ply``) or of
per-frame folders holding one mesh each; a frame's number is the last run of digits in the file's (or
folder's) name, so ``take_000120.obj`` and ``120/mesh.ply`` are both frame 120. Fits: EasyMocap's SMPL
output (a folder of per-frame JSON files numbered the same way, or one file) or an AMASS ``.npz``
(frame i is row i). Frames with both a scan and a fit are imported; the others are listed in
``import.json``.

The capture keeps the body model's axes (anny: Z up; SMPL: Y up). ``world_up`` (and ``world_front``)
name the axes of the scans' and fits' world (default: the fits' format's, AMASS and EasyMocap Z up,
:mod:`avh.body.axes`), and one rotation ``M`` takes that world into the body model's axes, for the scans
and the fits alike; fits whose body does not stand along that up axis are refused (the upright guard).
For anny the SMPL fits are retargeted (:func:`avh.body.retarget.body_motion`: poses, global rotation,
anny's pelvis on SMPL's); its shape starts at anny's default, for ``avh fit`` to estimate. For SMPL the
fits are copied (AMASS's pelvis-centred rotation turned into EasyMocap's origin convention), the shape is
the mean betas.
Scans may be in millimetres, centimetres or metres (``units``; the SMPL fits are in metres): each is
scaled to metres and refused if its size is not a person's (:func:`avh.capture.units.check_size` names
the unit it looks like). Each scan is read, checked (it needs a texture or vertex colours), rotated,
scaled and written as ``scan.obj`` + ``.mtl`` + ``.png`` (textured; several materials packed into one
atlas) or ``scan.ply`` (vertex colours); a rerun skips the frames already written, and ``capture.json``
is written last.
"""

from __future__ import annotations

import re
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avh import checks
from avh.body import BODY_MODELS
from avh.body.axes import AMASS_WORLD, AXES, EASYMOCAP_WORLD, World, declared_world, native_world
from avh.body.axes import world_rotation as axes_rotation
from avh.body.base import BodyModel
from avh.body.fit import FrameFit
from avh.body.motion import Motion, read_amass, read_easymocap
from avh.body.retarget import body_motion
from avh.capture.layout import CAPTURE_FILE, find_scan, frame_name, write_fit, write_shape
from avh.capture.units import UNITS, check_size
from avh.errors import AvhError
from avh.geometry.meshio import SCAN_SUFFIXES, load_scan, write_colored_ply, write_textured_obj
from avh.parallel import map_frames
from avh.resume import open_stage
from avh.storage import atomic_path, write_json

LAST_NUMBER = re.compile(r"(\d+)\D*$")


@dataclass
class ImportConfig:
    """Settings of ``avh capture import``."""

    scans: Path
    """Folder of per-frame meshes, or of per-frame folders with one mesh each."""
    fits: Path
    """EasyMocap SMPL output (folder of per-frame JSON, or one file) or an AMASS ``.npz``."""
    out: Path
    """The capture folder to write."""
    body_model: str = "anny"
    """'anny' (the fits retargeted onto it) or 'smpl' (your model files in AVH_SMPL_MODEL, AVH_SMPL_UV)."""
    world_up: str | None = None
    """Up axis of the scans' and fits' world: x, y, z, -x, -y or -z (default: the fits' format's: AMASS
    and EasyMocap z)."""
    world_front: str | None = None
    """Front axis of that world (default: the format's, or the one that goes with --world-up)."""
    units: str = "m"
    """Length unit of the scans: 'mm', 'cm' or 'm' (the SMPL fits are in metres)."""
    fps: float | None = None
    """Frame rate (default: the AMASS file's, else 25)."""
    person_id: int | None = None
    """EasyMocap person to import (default: the first person of the first frame)."""
    workers: int = 1
    """Scans converted in parallel (processes)."""
    force: bool = False
    """Start over: remove what an earlier import with other settings wrote to the folder."""

    def __post_init__(self) -> None:
        checks.one_of(self, "body_model", BODY_MODELS)
        checks.one_of(self, "world_up", AXES)
        checks.one_of(self, "world_front", AXES)
        checks.one_of(self, "units", tuple(UNITS))
        checks.finite(self)
        checks.positive(self, "fps")
        checks.at_least(self, 0, "person_id")
        checks.at_least(self, 1, "workers")

    def settings(self) -> dict[str, Any]:
        """What determines the capture (a rerun into the folder must match it)."""
        values = asdict(self)
        del values["out"], values["workers"], values["force"]
        return values | {"scans": str(Path(self.scans).resolve()), "fits": str(Path(self.fits).resolve())}


@dataclass
class ImportResult:
    """What ``avh capture import`` wrote (``import.json``)."""

    scans: str
    fits: str
    body_model: str
    world_up: str
    world_to_capture: list[list[float]]
    """The rotation that took the user's world into the capture's axes."""
    frames: list[int]
    scans_without_fit: list[int]
    fits_without_scan: list[int]
    converted: int
    """Scans converted by this run (a rerun skips those already written)."""
    triangles: dict[str, int]
    seconds: float
    units: str = "m"
    """The scans' length unit (they were scaled from it to metres)."""


def frame_number(path: Path) -> int:
    """The last run of digits in ``path``'s name (without its suffix)."""
    match = LAST_NUMBER.search(path.stem if path.is_file() else path.name)
    if match is None:
        raise AvhError(f"{path}: no frame number in the name (expected e.g. frame_000120{path.suffix})")
    return int(match.group(1))


def _numbered(paths: list[Path], what: str) -> dict[int, Path]:
    numbered: dict[int, Path] = {}
    for path in paths:
        number = frame_number(path)
        if number in numbered:
            raise AvhError(f"{path}: frame {number} again (also {numbered[number].name}); one {what} a frame")
        numbered[number] = path
    return numbered


def scan_files(folder: Path) -> dict[int, Path]:
    """Frame number → mesh file of a scans folder (module docstring)."""
    if not folder.is_dir():
        raise AvhError(f"{folder}: scans folder not found")
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SCAN_SUFFIXES)
    if files:
        return _numbered(files, "scan")
    dirs = sorted(p for p in folder.iterdir() if p.is_dir())
    if not dirs:
        raise AvhError(f"{folder}: no scans ({', '.join(SCAN_SUFFIXES)} files, or one folder per frame)")
    return {number: find_scan(d) for number, d in _numbered(dirs, "folder").items()}


def read_fits(
    path: Path, fps: float | None, person_id: int | None, up: str | None = None, front: str | None = None
) -> tuple[Motion, list[int]]:
    """The SMPL motion of a fits path (module docstring), in the world ``up`` and ``front`` declare, and
    each row's frame number."""
    if path.suffix.lower() == ".npz":
        motion = read_amass(path, declared_world(AMASS_WORLD, up, front))
        if fps is not None:
            motion.fps = fps
        return motion, list(range(motion.n_frames))
    world = declared_world(EASYMOCAP_WORLD, up, front)
    motion = read_easymocap(path, person_id, 25.0 if fps is None else fps, world)
    files = sorted(path.glob("*.json")) if path.is_dir() else [path]
    return motion, list(_numbered(files, "fit file"))


def world_rotation(world: World, body_up: str) -> np.ndarray:
    """(3, 3) the rotation taking ``world`` into a ``body_up`` body model's axes."""
    return axes_rotation(world, native_world(body_up))


def convert_scan(task: tuple[Path, Path, np.ndarray, str]) -> int:
    """Read one scan, rotate it into the capture's axes, scale it to metres, check its size and write
    ``folder/scan.obj`` (+ .mtl, .png) or, for vertex colours, ``folder/scan.ply``; returns its triangle
    count."""
    source, folder, rotation, units = task
    mesh = load_scan(source)
    if not mesh.has_texture and not mesh.has_colors:
        raise AvhError(
            f"{source}: the scan has no colour: no texture (OBJ with map_Kd, a textured GLB) and no vertex "
            "colours (PLY red/green/blue, OBJ 'v x y z r g b', glTF COLOR_0)"
        )
    mesh.vertices = (np.asarray(mesh.vertices, np.float64) @ rotation.T * UNITS[units]).astype(np.float32)
    check_size(mesh.vertices, source, units)
    if mesh.has_texture:
        write_textured_obj(folder / "scan.obj", mesh, compression=1)
    else:
        write_colored_ply(folder / "scan.ply", mesh)
    return len(mesh.faces)


def scan_written(folder: Path) -> bool:
    """Whether a frame's scan is written (``convert_scan`` writes the scan file last)."""
    return (folder / "scan.obj").is_file() or (folder / "scan.ply").is_file()


OWNED = ("capture.json", "import.json", "scans", "fits")
"""What ``capture import`` writes into its folder (``--force`` removes it)."""


def run(config: ImportConfig, body: BodyModel | None = None, smpl: BodyModel | None = None) -> ImportResult:
    """Write the capture folder ``config.out`` (module docstring). ``body``: the body model (default:
    ``config.body_model`` loaded); ``smpl``: the user's SMPL model, for the exact pelvis when retargeting
    onto anny."""
    with open_stage(config.out, "capture import", config.settings(), config.force, OWNED):
        return _run(config, body, smpl)


def _run(config: ImportConfig, body: BodyModel | None, smpl: BodyModel | None) -> ImportResult:
    from avh.body import load_body

    start = time.perf_counter()
    out = Path(config.out)
    body = body or load_body(config.body_model)
    scans = scan_files(Path(config.scans))
    motion, numbers = read_fits(
        Path(config.fits), config.fps, config.person_id, config.world_up, config.world_front
    )
    frames = sorted(set(scans) & set(numbers))
    if not frames:
        raise AvhError(
            f"{config.scans} (frames {min(scans)}–{max(scans)}) and {config.fits} (frames "
            f"{min(numbers)}–{max(numbers)}) have no frame number in common"
        )
    rotation = world_rotation(motion.world, body.up_axis)
    fits = body_motion(motion, body, smpl)  # the upright guard, then the body's axes
    row = {n: i for i, n in enumerate(numbers)}
    for f in frames:
        i = row[f]
        write_fit(
            out / "fits" / f"{frame_name(f)}.json",
            FrameFit(fits.poses[i], fits.global_rotation[i], fits.translation[i]),
        )
    shape = body.default_shape() if body.name == "anny" else torch.as_tensor(motion.betas_for(body.shape_dim))
    write_shape(out / "fits" / "shape.json", body.name, shape.detach().numpy())
    if Path(config.fits).is_dir():  # keep EasyMocap's own files beside the converted fits
        for f, path in zip(numbers, sorted(Path(config.fits).glob("*.json")), strict=True):
            if f in scans:
                with atomic_path(out / "fits" / "easymocap" / f"{frame_name(f)}.json") as tmp:
                    shutil.copyfile(path, tmp)
    todo = [
        (scans[f], out / "scans" / frame_name(f), rotation, config.units)
        for f in frames
        if not scan_written(out / "scans" / frame_name(f))
    ]
    triangles = {task[1].name: n for task, n in map_frames(convert_scan, todo, config.workers)}
    result = ImportResult(
        scans=str(Path(config.scans).resolve()),
        fits=str(Path(config.fits).resolve()),
        body_model=body.name,
        world_up=motion.world.up,
        units=config.units,
        world_to_capture=np.round(rotation, 6).tolist(),
        frames=frames,
        scans_without_fit=sorted(set(scans) - set(numbers)),
        fits_without_scan=sorted(set(numbers) - set(scans)),
        converted=len(todo),
        triangles=triangles,
        seconds=round(time.perf_counter() - start, 2),
    )
    write_json(out / "import.json", asdict(result))
    write_json(
        out / CAPTURE_FILE,
        {"format": "avh-capture", "version": 1, "fps": fits.fps, "body_model": body.name, "frames": frames},
    )
    return result
