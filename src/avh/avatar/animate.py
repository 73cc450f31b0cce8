"""``avh animate``: a trained run's avatar in new poses, one textured, displaced mesh per pose.

```
OUT/NAME.glb                     the avatar (--format obj: NAME.obj + NAME.mtl + NAME.png)
OUT/maps/NAME/texture.png        the synthesized maps (as a bake's frame folder names them)
OUT/maps/NAME/displacement.exr
OUT/previews/NAME.png            a ray-cast front view (--preview)
OUT/animation.mp4 (or .webm)     every pose in order, one camera for all (--video mp4|webm)
OUT/animate.json                 run, map resolution, subdivision levels, per pose its files, the poses
                                 beyond the training poses' reach
```
NAME is the pose file's name without ``.json`` (a frame's fit: its 6-digit frame index).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avh import checks
from avh.avatar.synthesize import Run, load_run, synthesize
from avh.bake.maps import write_maps
from avh.body.avatar_mesh import AvatarLayout, avatar_layout, build_avatar
from avh.body.base import BodyModel
from avh.body.fit import FrameFit, posed_root
from avh.body.motion import Motion, MotionOptions, read_motion
from avh.capture.layout import frame_name, read_fit
from avh.errors import AvhError
from avh.geometry.gltf import write_glb
from avh.geometry.mesh import Mesh
from avh.geometry.meshio import write_textured_obj
from avh.model.evaluate import farthest_text
from avh.model.reach import farthest_joints, pose_distances, pose_reach
from avh.parallel import ExecutorConfig, map_frames, session
from avh.render.raycast import Camera, framing_camera, render
from avh.render.video import video_writer
from avh.resume import open_output
from avh.storage import write_json, write_png

FORMATS = ("glb", "obj")
DEFAULT_FPS = 25.0
"""A video's frame rate when nothing says otherwise."""
VIDEO_FORMATS = ("mp4", "webm")
MAX_SUBDIVISION = 4
"""The most midpoint subdivisions: 4 turn anny's skin into 3.5 million vertices."""


@dataclass
class AnimateConfig:
    """Settings of ``avh animate``."""

    run: Path
    """The run folder written by avh train."""
    out: Path
    """Folder for the meshes, maps and previews."""
    poses: Path | None = None
    """A fit JSON, or a folder of NNNNNN.json fits (a capture's fits/, avh fit's output)."""
    motion: Path | None = None
    """A motion instead: AMASS .npz, EasyMocap .json or a folder of them, or BVH."""
    motion_options: MotionOptions = field(default_factory=MotionOptions)
    """How the motion is read: its world's axes, EasyMocap's person, a BVH joint map."""
    every: int = 1
    """With a motion: animate every N-th frame."""
    max_frames: int | None = None
    """With a motion: at most this many frames."""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'."""
    subdivide: int | None = None
    """Midpoint subdivisions of the body mesh (default: about as many vertices as the maps have valid
    texels, :func:`avh.body.avatar_mesh.default_levels`)."""
    format: str = "glb"
    """'glb' or 'obj'."""
    preview: bool = False
    """Render a PNG of each avatar."""
    preview_height: int = 384
    """Height of a preview in pixels (width 0.6 × height)."""
    batch_size: int = 8
    """Poses the network runs on at once."""
    video: str | None = None
    """Also render every pose, in order, into ``animation.mp4`` ('mp4') or ``animation.webm`` ('webm')."""
    fps: float | None = None
    """The video's frame rate (default: the motion's / every, else 25)."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """Where the meshes, previews and video frames are made (the network runs here, a batch at a time):
    inline, local processes or a Dask cluster."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 1, "every", "max_frames", "batch_size")
        checks.device(self)
        checks.within(self, 0, MAX_SUBDIVISION, "subdivide")
        checks.one_of(self, "format", FORMATS)
        checks.within(self, 16, 4096, "preview_height")
        checks.one_of(self, "video", VIDEO_FORMATS)
        checks.positive(self, "fps")


@dataclass
class AnimateResult:
    """What ``avh animate`` wrote (``animate.json``)."""

    run: str
    resolution: int
    subdivision_levels: int
    vertices: int
    faces: int
    config: dict[str, Any]
    poses: dict[str, dict[str, str]]
    """Per pose its files: maps, mesh, preview."""
    seconds: float
    video: str | None = None
    beyond_reach: dict[str, Any] = field(default_factory=dict)
    """The poses beyond the training poses' reach, where the maps are the network's guess
    (:func:`beyond_reach`)."""


def run(config: AnimateConfig) -> AnimateResult:
    """Synthesize the maps of the poses (or motion) ``config`` names and write each pose's avatar."""
    from avh.model.distributed import resolve_device

    if (config.poses is None) == (config.motion is None):
        raise AvhError("give either poses (--poses) or a motion (--motion)")
    loaded = load_run(config.run, resolve_device(config.device))
    rate = DEFAULT_FPS
    if config.poses is not None:
        fits = read_poses(config.poses, len(loaded.body.pose_joints))
    else:
        assert config.motion is not None
        clip = read_motion(config.motion, config.motion_options, loaded.body)
        fits, rate = motion_fits(clip, loaded.body, config.every, config.max_frames), clip.fps / config.every
    return animate(loaded, fits, config.out, config, rate if config.fps is None else config.fps)


def beyond_reach(run: Run, poses: dict[str, FrameFit]) -> dict[str, Any]:
    """Which of ``poses`` lie beyond the reach of the poses ``run`` was trained on
    (:func:`~avh.model.reach.pose_reach`): ``reach``, ``poses`` (their names) and ``joints``, the joint
    farthest from the training poses' bends of it, counted (:func:`~avh.model.reach.farthest_joints`)."""
    train = torch.as_tensor(run.train_poses, dtype=torch.float32)
    new = torch.as_tensor(np.stack([fit.pose for fit in poses.values()]), dtype=torch.float32)
    reach = pose_reach(train)
    beyond = pose_distances(train, new) > reach
    return {
        "reach": reach,
        "poses": [name for name, out in zip(poses, beyond.tolist(), strict=True) if out],
        "joints": farthest_joints(train, new[beyond], run.body.pose_joints),
    }


def beyond_text(beyond: dict[str, Any], count: int) -> str:
    """:func:`beyond_reach`'s record of ``count`` poses as a sentence, "" where none is beyond."""
    if not beyond.get("poses"):
        return ""
    return (
        f"{len(beyond['poses'])} of the {count} poses beyond the training poses' reach "
        f"({beyond['reach']:.3f}): there the maps are the network's guess{farthest_text(beyond)}."
    )


def read_poses(path: str | os.PathLike, n_joints: int) -> dict[str, FrameFit]:
    """The fits in ``path``: one fit JSON (a capture's ``fits/NNNNNN.json`` format), or every frame fit
    (``NNNNNN.json``) of a folder such as a capture's ``fits/`` or ``avh fit``'s output. Each pose must
    have ``n_joints`` joints; every problem raises :class:`AvhError` naming the file."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.glob("*.json") if p.stem.isdigit())
        if not files:
            raise AvhError(f"{path}: no fit files (NNNNNN.json) in the folder")
    elif path.is_file():
        files = [path]
    else:
        raise AvhError(f"{path}: pose file or folder not found")
    fits = {}
    for file in files:
        fit = read_fit(file)
        if fit.pose.shape != (n_joints, 3):
            raise AvhError(f"{file}: 'pose' has {len(fit.pose)} joints, the run's body {n_joints}")
        fits[file.stem] = fit
    return fits


def motion_fits(
    motion: Motion, body: BodyModel, every: int = 1, limit: int | None = None
) -> dict[str, FrameFit]:
    """The frames of an SMPL ``motion`` as fits of ``body``, named by their 6-digit frame index, after
    the upright guard: retargeted onto anny, or placed about the model origin for an SMPL body
    (:func:`avh.body.retarget.body_motion`); every ``every``-th frame, at most ``limit`` of them."""
    from avh.body.retarget import body_motion

    if every < 1 or (limit is not None and limit < 1):
        raise AvhError(f"every and limit must be at least 1, got {every} and {limit}")
    motion = body_motion(motion, body)
    frames = range(0, len(motion.poses), every)[:limit]
    return {
        frame_name(f): FrameFit(motion.poses[f], motion.global_rotation[f], motion.translation[f])
        for f in frames
    }


def video_camera(run: Run, fits: Iterable[FrameFit], height: int) -> Camera:
    """One camera that frames the body in every one of ``fits`` (the preview's view), for a video."""
    step = max(1, run.body.n_vertices // 500)
    points = [fit.to_world(posed_root(run.body, run.shape, fit.pose)[::step]) for fit in fits]
    return framing_camera(
        np.concatenate(points),
        run.body.up_axis,
        azimuth=20.0,
        width=int(0.6 * height),
        height=height,
        margin=1.12,
    )


def write_pose(
    out: Path,
    name: str,
    mesh: Mesh,
    texture: np.ndarray,
    displacement: np.ndarray,
    cfg: AnimateConfig,
    up_axis: str,
) -> dict[str, str]:
    """Write one pose's maps, mesh and preview into ``out``; returns their paths."""
    record = {"maps": str(out / "maps" / name), "mesh": str(out / f"{name}.{cfg.format}")}
    write_maps(out / "maps" / name, texture, displacement)
    if cfg.format == "glb":
        write_glb(record["mesh"], mesh, up_axis)
    else:
        write_textured_obj(record["mesh"], mesh, material="avatar")
    if cfg.preview:
        height = cfg.preview_height
        view = framing_camera(mesh.vertices, up_axis, azimuth=20.0, width=int(0.6 * height), height=height)
        record["preview"] = str(out / "previews" / f"{name}.png")
        write_png(record["preview"], render(mesh, view))
    return record


PoseMaps = tuple[str, FrameFit, np.ndarray, np.ndarray]
"""One pose's work: its name, its fit, the texture and displacement the network made for it."""


@dataclass
class PoseWriter:
    """Writes a pose's avatar (:func:`write_pose`) and renders its video frame (with a ``camera``)."""

    body: BodyModel
    shape: np.ndarray
    layout: AvatarLayout
    out: Path
    cfg: AnimateConfig
    camera: Camera | None

    def __call__(self, work: PoseMaps) -> tuple[dict[str, str], np.ndarray | None]:
        name, fit, texture, displacement = work
        mesh = build_avatar(self.body, self.shape, fit, texture, displacement, self.layout)
        record = write_pose(self.out, name, mesh, texture, displacement, self.cfg, self.body.up_axis)
        return record, None if self.camera is None else render(mesh, self.camera)


_worker: dict[str, PoseWriter] = {}


def _init_worker(run_dir: Path, out: Path, cfg: AnimateConfig, camera: Camera | None) -> None:
    run = load_run(run_dir, "cpu")
    layout = avatar_layout(run.body, run.resolution, cfg.subdivide)
    _worker["writer"] = PoseWriter(run.body, run.shape, layout, out, cfg, camera)


def _pose_in_worker(work: PoseMaps) -> tuple[dict[str, str], np.ndarray | None]:
    return _worker["writer"](work)


def animate(
    run: Run, poses: dict[str, FrameFit], out: str | os.PathLike, cfg: AnimateConfig, fps: float = DEFAULT_FPS
) -> AnimateResult:
    """Write the avatar of each of ``poses`` (name → fit) into ``out`` (module docstring), a video at
    ``fps``; ``animate.json`` holds the result."""
    if not poses:
        raise AvhError("no poses to animate")
    n_joints = len(run.body.pose_joints)
    for name, fit in poses.items():
        if np.shape(fit.pose) != (n_joints, 3):
            raise AvhError(f"pose {name!r} has shape {np.shape(fit.pose)}, the body takes ({n_joints}, 3)")
    out = Path(out)
    start = time.perf_counter()
    layout = avatar_layout(run.body, run.resolution, cfg.subdivide)
    names = list(poses)
    records: dict[str, dict[str, str]] = {}
    with contextlib.ExitStack() as stack:
        stack.enter_context(open_output(out))
        video, camera = None, None
        if cfg.video is not None:
            camera = video_camera(run, poses.values(), cfg.preview_height)
            path = out / f"animation.{cfg.video}"
            video = stack.enter_context(video_writer(path, fps, camera.width, camera.height))
        stack.enter_context(session(cfg.executor))
        writer = PoseWriter(run.body, run.shape, layout, out, cfg, camera)
        args = (run.root, out, cfg, camera)
        for first in range(0, len(names), cfg.batch_size):
            batch = names[first : first + cfg.batch_size]
            pose_batch = np.stack([poses[n].pose for n in batch])
            textures, displacements = synthesize(run.model, pose_batch, len(batch))
            work = [(n, poses[n], t, d) for n, t, d in zip(batch, textures, displacements, strict=True)]
            made = {
                w[0]: r
                for w, r in map_frames(_pose_in_worker, work, cfg.executor, _init_worker, args, writer)
            }
            for name in batch:  # in order, for the video
                records[name], picture = made[name]
                if video is not None and picture is not None:
                    video(picture)
    result = AnimateResult(
        run=str(run.root),
        resolution=run.resolution,
        subdivision_levels=layout.levels,
        vertices=int(layout.subdivision.shape[0]),
        faces=len(layout.faces),
        config=asdict(replace(cfg, fps=fps)),
        poses=records,
        seconds=round(time.perf_counter() - start, 3),
        video=None if cfg.video is None else str(out / f"animation.{cfg.video}"),
        beyond_reach=beyond_reach(run, poses),
    )
    write_json(out / "animate.json", asdict(result))
    return result
