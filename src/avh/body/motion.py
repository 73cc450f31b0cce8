"""SMPL motions from AMASS ``.npz`` files and EasyMocap JSON, in one :class:`Motion` type.

Two conventions place the body in the world, and a :class:`Motion` says which one it uses:

- ``rotation_center="origin"`` (EasyMocap's Rh/Th, and :mod:`avh.body.base`): world = R · v + t, with v
  the body posed at the model origin and R rotating about that origin.
- ``rotation_center="pelvis"`` (SMPL-native ``root_orient`` + ``trans``, as AMASS stores them): R rotates
  about the shaped rest pelvis J0, then ``trans`` is added. :meth:`Motion.to_origin` converts it with
  :meth:`avh.body.smpl.SMPLBody.origin_translation` (t = trans + J0 − R J0).
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import torch

from avh import checks
from avh.body.axes import AMASS_WORLD, AXES, EASYMOCAP_WORLD, SMPL_WORLD, World, declared_world
from avh.errors import AvhError, finite_array
from avh.storage import read_json, write_json

if TYPE_CHECKING:
    from avh.body.base import BodyModel
    from avh.body.smpl import SMPLBody

N_POSE_JOINTS = 23
N_SMPLH_BODY_JOINTS = 21
"""SMPL-H and SMPL-X number joints 1-21 as SMPL does; SMPL's hand joints 22-23 have no counterpart there."""
AMASS_DEFAULT_FPS = 30.0
AMASS_KEYS = ("poses", "root_orient", "pose_body", "trans", "betas", "mocap_framerate", "mocap_frame_rate")
EASYMOCAP_DEFAULT_FPS = 30.0
EASYMOCAP_POSES = {72: (True, N_POSE_JOINTS), 69: (False, N_POSE_JOINTS), 66: (True, 21), 63: (False, 21)}
"""EasyMocap's ``poses`` lengths (easymocap/bodymodel/smpl.py, smplx.py): whether they start with the root
(3 zeros; the global rotation is ``Rh``), and the body joints that follow. 72/69: SMPL with or without
the root; 66/63: the body of SMPL-H/X (their hands in ``handl``/``handr``, the face in ``expression``).
The older ``smplmodel`` writes SMPL-H as 78 (66 + 2 × 6 hand PCA) and SMPL-X as 87 (+ jaw, eyes): their
first 66 are the same body."""


@dataclass
class MotionOptions:
    """How to read a motion file (``--motion``): its world and, per format, what to take from it."""

    world_up: str | None = None
    """The motion's up axis: x, y, z, -x, -y or -z (default: the format's: AMASS z, EasyMocap z, BVH y)."""
    world_front: str | None = None
    """The motion's front axis (default: the format's, or the one that goes with --world-up)."""
    person_id: int | None = None
    """EasyMocap: the person to read (default: the first person of the first frame)."""
    joint_map: Path | None = None
    """BVH: a JSON object of SMPL joint name → the file's joint name (default: CMU, Mixamo and SMPL names
    are recognised)."""

    def __post_init__(self) -> None:
        checks.one_of(self, "world_up", AXES)
        checks.one_of(self, "world_front", AXES)
        checks.at_least(self, 0, "person_id")

    def world(self, default: World) -> World:
        """The declared world, the format's ``default`` where nothing is given."""
        return declared_world(default, self.world_up, self.world_front)


@dataclass
class Motion:
    """A sequence of T SMPL poses with its global placement.

    ``poses`` (T, 23, 3) axis-angle of SMPL's non-root joints; ``global_rotation`` and ``translation``
    (T, 3), placed as ``rotation_center`` says (see the module docstring); ``betas`` (n,) or None;
    ``fps`` frames per second; ``source`` the file or folder read, for messages; ``world`` the axes of
    the world that the global placement is in (:mod:`avh.body.axes`; SMPL's own by default).
    """

    poses: np.ndarray
    global_rotation: np.ndarray
    translation: np.ndarray
    betas: np.ndarray | None
    fps: float
    rotation_center: Literal["origin", "pelvis"]
    source: Path | None = None
    world: World = SMPL_WORLD

    def __post_init__(self) -> None:
        where = f"{self.source}: " if self.source is not None else ""
        self.poses = _float_array(self.poses, "poses", where)
        if self.poses.ndim != 3 or self.poses.shape[1:] != (N_POSE_JOINTS, 3):
            raise AvhError(f"{where}poses must have shape (T, {N_POSE_JOINTS}, 3), got {self.poses.shape}")
        frames = self.poses.shape[0]
        if frames == 0:
            raise AvhError(f"{where}the motion has no frames")
        self.global_rotation = _float_array(self.global_rotation, "global rotation", where, (frames, 3))
        self.translation = _float_array(self.translation, "translation", where, (frames, 3))
        if self.betas is not None:
            self.betas = _float_array(self.betas, "betas", where)
            if self.betas.ndim != 1:
                raise AvhError(f"{where}betas must have shape (n,), got {self.betas.shape}")
        try:
            fps = float(self.fps)
        except (TypeError, ValueError):
            fps = float("nan")
        if not (np.isfinite(fps) and fps > 0):
            raise AvhError(f"{where}the frame rate must be a positive number, got {self.fps!r}")
        self.fps = fps
        if self.rotation_center not in ("origin", "pelvis"):
            raise AvhError(
                f"{where}rotation_center must be 'origin' or 'pelvis', got {self.rotation_center!r}"
            )

    @property
    def n_frames(self) -> int:
        return self.poses.shape[0]

    def betas_for(self, shape_dim: int) -> np.ndarray:
        """This motion's betas cut or zero-padded to ``shape_dim`` (zeros when there are none)."""
        betas = np.zeros(shape_dim, dtype=np.float32)
        if self.betas is not None:
            n = min(len(self.betas), shape_dim)
            betas[:n] = self.betas[:n]
        return betas

    def to_origin(self, body: SMPLBody) -> Motion:
        """This motion with ``rotation_center="origin"``, the same world placement for ``body``.

        The pelvis J0 is ``body``'s for this motion's betas, cut or zero-padded to ``body.shape_dim``
        (zero betas when there are none).
        """
        if self.rotation_center == "origin":
            return self
        translation = body.origin_translation(
            torch.as_tensor(self.betas_for(body.shape_dim)),
            torch.as_tensor(self.global_rotation),
            torch.as_tensor(self.translation),
        )
        return replace(self, translation=translation.detach().numpy(), rotation_center="origin")


def _float_array(value: object, name: str, where: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    return finite_array(value, f"{where}{name}", shape)


def read_motion(
    path: str | os.PathLike, options: MotionOptions | None = None, body: BodyModel | None = None
) -> Motion:
    """Read a motion by its kind: an AMASS ``.npz``, EasyMocap JSON (a ``.json`` file or a folder) or a
    ``.bvh`` (retargeted onto SMPL's joints for ``body``'s rest skeleton: :mod:`avh.body.bvh`)."""
    path = Path(path)
    options = options or MotionOptions()
    if path.is_dir() or path.suffix.lower() == ".json":
        return read_easymocap(path, options.person_id, world=options.world(EASYMOCAP_WORLD))
    if path.suffix.lower() == ".npz":
        return read_amass(path, options.world(AMASS_WORLD))
    if path.suffix.lower() == ".bvh":
        from avh.body.bvh import read_bvh_motion

        return read_bvh_motion(path, body, options)
    raise AvhError(
        f"{path}: not a motion: expected an AMASS .npz, an EasyMocap .json or a folder of them, or a .bvh"
    )


def read_amass(path: str | os.PathLike, world: World = AMASS_WORLD) -> Motion:
    """Read an AMASS-style ``.npz``: ``poses`` (T, 72) SMPL, or (T, 156) SMPL-H / (T, 165) SMPL-X
    (or ``root_orient`` (T, 3) with ``pose_body`` (T, 63)), ``trans`` (T, 3), optional ``betas`` and
    ``mocap_framerate`` / ``mocap_frame_rate`` (30 fps when absent). ``world``: AMASS's Z up unless the
    file is known to be in another (SMPL's native Y up: ``World("y", "z")``).

    SMPL-H and SMPL-X number their body joints 1-21 as SMPL does, then the hands' fingers; SMPL's hand
    joints 22 and 23 (left_hand, right_hand) have no counterpart there and are set to zero. The global
    rotation is ``root_orient`` about the pelvis: ``rotation_center="pelvis"``.
    """
    path = Path(path)
    if not path.is_file():
        raise AvhError(f"{path}: motion file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            data = {key: npz[key] for key in AMASS_KEYS if key in npz.files}
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        raise AvhError(f"{path}: not a readable AMASS .npz ({exc})") from None
    if "poses" in data:
        poses = np.asarray(data["poses"])
        if poses.ndim != 2 or poses.shape[1] not in (72, 156, 165):
            raise AvhError(
                f"{path}: poses must have shape (T, 72) for SMPL, (T, 156) for SMPL-H or (T, 165) for "
                f"SMPL-X, got {poses.shape}"
            )
        n_body = N_POSE_JOINTS if poses.shape[1] == 72 else N_SMPLH_BODY_JOINTS
        root, body = poses[:, :3], poses[:, 3 : 3 + 3 * n_body]
    elif "root_orient" in data and "pose_body" in data:
        root, body = np.asarray(data["root_orient"]), np.asarray(data["pose_body"])
        if body.ndim != 2 or body.shape[1] != 3 * N_SMPLH_BODY_JOINTS:
            raise AvhError(f"{path}: pose_body must have shape (T, 63), got {body.shape}")
    else:
        raise AvhError(f"{path}: not an AMASS motion: missing 'poses' (or 'root_orient' and 'pose_body')")
    if "trans" not in data:
        raise AvhError(f"{path}: not an AMASS motion: missing 'trans'")
    body = body.reshape(len(body), body.shape[1] // 3, 3)
    if body.shape[1] < N_POSE_JOINTS:
        body = np.concatenate([body, np.zeros((len(body), N_POSE_JOINTS - body.shape[1], 3))], axis=1)
    fps = np.asarray(data.get("mocap_framerate", data.get("mocap_frame_rate", AMASS_DEFAULT_FPS)))
    if fps.size != 1 or fps.dtype.kind not in "iuf":
        raise AvhError(f"{path}: the frame rate must be a number, got {fps!r}")
    betas = data.get("betas")
    return Motion(
        poses=body,
        global_rotation=root,
        translation=data["trans"],
        betas=None if betas is None else np.asarray(betas).reshape(-1),
        fps=fps.item(),
        rotation_center="pelvis",
        source=path,
        world=world,
    )


def read_easymocap(
    path: str | os.PathLike,
    person_id: int | None = None,
    fps: float = EASYMOCAP_DEFAULT_FPS,
    world: World = EASYMOCAP_WORLD,
) -> Motion:
    """Read EasyMocap's SMPL output: a folder of per-frame JSON files (sorted by name), or one file.

    Each file holds a list of people ``{"id", "Rh": [[3]], "Th": [[3]], "poses": [[n]], "shapes":
    [[m]]}`` (or ``{"annots": [...]}``); ``person_id`` picks one (default: the first person of the first
    frame), who must be in every frame. ``poses`` is any of ``EASYMOCAP_POSES`` (78 and 87: their first
    66); SMPL joints that SMPL-H/X lack (the hand joints 22, 23) are zero, and ``handl``, ``handr`` and
    ``expression`` are not used (the avatar's fingers follow no hand pose). EasyMocap keeps the global
    rotation in Rh, applied about the model origin, then adds Th: ``rotation_center="origin"``; a root in
    ``poses`` must therefore be zero. ``betas`` are the shapes' mean over frames (EasyMocap shares them).
    JSON has no frame rate: ``fps`` gives it. Its ``keypoints3d`` output (joint positions) is refused.
    """
    path = Path(path)
    if path.is_dir():
        files = sorted(path.glob("*.json"))
        if not files:
            raise AvhError(f"{path}: no EasyMocap .json files in this folder")
    elif path.is_file():
        files = [path]
    else:
        raise AvhError(f"{path}: motion file or folder not found")
    if person_id is None:
        person_id = _person(files[0], None).get("id")
    people = [_person(file, person_id) for file in files]
    poses, rotations, translations, shapes = [], [], [], []
    for file, person in zip(files, people, strict=True):
        pose = _field(person, "poses", file, *[(1, n) for n in (*EASYMOCAP_POSES, 78, 87)])[0]
        has_root, n_body = EASYMOCAP_POSES.get(len(pose), (True, 21))
        if has_root and np.abs(pose[:3]).max() > 1e-6:
            raise AvhError(
                f"{file}: poses[:, :3] (a root rotation about the pelvis) is not zero; avh reads "
                "EasyMocap's convention, with the global rotation in Rh"
            )
        body = pose[3 * has_root : 3 * (has_root + n_body)].reshape(-1, 3)
        poses.append(np.concatenate([body, np.zeros((N_POSE_JOINTS - len(body), 3))]))
        rotations.append(_field(person, "Rh", file, (1, 3))[0])
        translations.append(_field(person, "Th", file, (1, 3))[0])
        if "shapes" in person:
            shapes.append(_field(person, "shapes", file, (1, None))[0])
    if shapes and (len(shapes) != len(files) or len({len(s) for s in shapes}) != 1):
        raise AvhError(f"{path}: the person's 'shapes' are missing in some frames or differ in length")
    return Motion(
        poses=np.stack(poses),
        global_rotation=np.stack(rotations),
        translation=np.stack(translations),
        betas=np.mean(shapes, axis=0) if shapes else None,
        fps=fps,
        rotation_center="origin",
        source=path,
        world=world,
    )


def _person(file: Path, person_id: int | None) -> dict:
    """The person dict with ``person_id`` (the first one if None) in one EasyMocap frame file."""
    data = read_json(file)
    if isinstance(data, dict):
        data = data.get("annots", [data])
    if not isinstance(data, list) or not data or not all(isinstance(p, dict) for p in data):
        raise AvhError(f"{file}: not EasyMocap SMPL output: expected a list of people (dicts)")
    if all("keypoints3d" in p and "poses" not in p for p in data):
        raise AvhError(
            f"{file}: EasyMocap keypoints3d output (3D joint positions), not SMPL fits: avh needs "
            "EasyMocap's SMPL fitting output (its smpl/ folder: poses, Rh, Th, shapes)"
        )
    if person_id is None:
        return data[0]
    for person in data:
        if person.get("id") == person_id:
            return person
    ids = [person.get("id") for person in data]
    raise AvhError(f"{file}: no person with id {person_id} (ids here: {ids})")


def _field(person: dict, key: str, file: Path, *shapes: tuple[int | None, ...]) -> np.ndarray:
    if key not in person:
        raise AvhError(f"{file}: the person has no '{key}'")
    try:
        value = np.asarray(person[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise AvhError(f"{file}: '{key}' is not numeric") from None
    if value.ndim == 1:  # a flat list for one person, as some EasyMocap versions write
        value = value[None]
    if not any(
        value.ndim == len(s) and all(m is None or n == m for n, m in zip(value.shape, s, strict=True))
        for s in shapes
    ):
        wanted = " or ".join(str(s).replace("None", "n") for s in shapes)
        raise AvhError(f"{file}: '{key}' must have shape {wanted}, got {value.shape}")
    if not np.isfinite(value).all():
        raise AvhError(f"{file}: '{key}' contains NaN or infinite values")
    return value


def write_easymocap(folder: str | os.PathLike, motion: Motion, person_id: int = 0) -> list[Path]:
    """Write ``motion`` as EasyMocap SMPL output: ``folder/000000.json`` ... one person per frame.

    Each file is written atomically. The motion must use ``rotation_center="origin"`` (convert AMASS
    motions with :meth:`Motion.to_origin`); betas default to zeros (10). Returns the files written.
    """
    if motion.rotation_center != "origin":
        raise AvhError(
            "EasyMocap rotates about the model origin: convert the motion with Motion.to_origin(body) first"
        )
    folder = Path(folder)
    shapes = motion.betas if motion.betas is not None else np.zeros(10, dtype=np.float32)
    files = []
    for frame in range(motion.n_frames):
        poses = np.concatenate([np.zeros(3, dtype=np.float32), motion.poses[frame].reshape(-1)])
        person = {
            "id": person_id,
            "Rh": [motion.global_rotation[frame].tolist()],
            "Th": [motion.translation[frame].tolist()],
            "poses": [poses.tolist()],
            "shapes": [shapes.tolist()],
        }
        file = folder / f"{frame:06d}.json"
        write_json(file, [person])
        files.append(file)
    return files
