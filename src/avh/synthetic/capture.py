"""``avh capture synth``: the synthetic performer's capture folder, which also knows its truth.

The performer (:mod:`avh.synthetic.performer`: an anny body in clothes that deform with the pose)
moves through everyday actions (:mod:`avh.synthetic.motion`) or a given SMPL motion; its scans change
topology every ``segment_length`` frames (:mod:`avh.synthetic.scans`) and carry sub-millimetre vertex
noise; a few broken frames lose the geometry beyond a vertical plane (the performer leaving the capture
volume). The fits are the truth perturbed as a scan-fitting pipeline's are. Ground truth per frame and
texel of the body's UV layout at ``gt_res``: true surface point (posed root frame) and colour.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import roma
import torch

from avh import checks
from avh.body import load_body
from avh.body.anny import AnnyBody
from avh.body.fit import FrameFit
from avh.body.motion import Motion, MotionOptions, read_motion, write_easymocap
from avh.capture.layout import (
    CAPTURE_FILE,
    FORMAT,
    VERSION,
    frame_name,
    write_fit,
    write_shape,
)
from avh.clock import Laps
from avh.errors import AvhError
from avh.geometry.meshio import obj_faces_text, write_obj
from avh.parallel import ExecutorConfig, map_frames
from avh.resume import open_stage
from avh.storage import write_exr, write_json, write_png
from avh.synthetic.motion import ACTIONS, FPS, SynthMotion, synthesize_motion
from avh.synthetic.performer import GroundTruth, Performer
from avh.synthetic.scans import Remesh, Remesher, Segment, remesh, segment_maps

log = logging.getLogger("avh")

SCAN_NOISE = 0.0003
"""Standard deviation (metres, per axis) of the scans' vertex noise."""
FIT_ROTATION_NOISE_DEG = 0.5
"""Default per-frame and per-joint-bias standard deviation (degrees) of the provided fits' joint
rotations. Errors add up along the kinematic chains: at 0.5° the fitted body lies a median ~10 mm from the
scan (4.7 mm with the true fit, the clothes' offset), as a fit with a scan-distance term does; 1.5° gave
20–50 mm (``--fit-noise 1.5``: a harder, realistic performer)."""
FIT_GLOBAL_NOISE = np.radians(0.3)
FIT_TRANSLATION_NOISE = 0.002
FIT_SHAPE_NOISE = 0.003
MIN_TRIANGLES = 1000
"""The fewest triangles a segment's scan may have (a coarser one is no scan of a person)."""


@dataclass
class SynthConfig:
    """Settings of ``avh capture synth``."""

    out: Path
    """The capture folder to write (a rerun resumes it)."""
    frames: int = 250
    """Number of frames (25 fps)."""
    seed: int = 0
    """Seed of everything random: motion, remeshing, holes, noise, broken frames, fit errors."""
    fit_noise: float = FIT_ROTATION_NOISE_DEG
    """Standard deviation (degrees) of the provided fits' joint rotation errors, per frame and as a
    per-joint bias (real fits are often worse than the default)."""
    motion: Path | None = None
    """A motion (AMASS .npz, EasyMocap JSON or BVH) to retarget instead of the built-in actions."""
    range_of_motion: bool = False
    """Open the take with a range-of-motion sequence (20.6 s: each joint group bent to its range's ends,
    both sides alike), as a capture protocol asks; the actions fill the rest of the frames."""
    motion_options: MotionOptions = field(default_factory=MotionOptions)
    """How the motion is read: its world's axes, EasyMocap's person, a BVH joint map."""
    gt_res: int = 512
    """Resolution of the ground-truth maps."""
    atlas_res: int = 2048
    """Resolution of each scan's texture atlas."""
    triangles: int = 60_000
    """Triangles of each segment's scan mesh (before holes)."""
    segment_length: int = 25
    """Frames per topology segment."""
    subdivision: int = 1
    """Midpoint subdivisions of the body's skin mesh that make the dense (true) surface: 1 gives 107 k
    triangles, 2 gives 427 k (a finer truth, ~2× the time per frame)."""
    broken_every: int = 60
    """About one broken frame per this many frames (at least one in a capture of 4 frames or more)."""
    contact_sheet: bool = True
    """Render ``contact_sheet.png`` of a few frames at the end."""
    parallel: bool = False
    """Remesh the next segment in a worker process while this one's frames are written (a gain only
    with a spare core: on the shared 2-core dev machine inline was as fast, benchmarks/RESULTS.md)."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """Where the topology segments (remeshing and their frames) are made: inline, local processes or a
    Dask cluster (each worker a segment at a time; --parallel counts inline only)."""
    force: bool = False
    """Start over: remove a capture that an earlier run with other settings wrote to the folder."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 1, "frames", "segment_length", "broken_every")
        checks.at_least(self, 0, "seed", "fit_noise")
        checks.at_least(self, 8, "gt_res")
        checks.within(self, 64, 16384, "atlas_res")
        checks.at_least(self, MIN_TRIANGLES, "triangles")
        checks.within(self, 0, 2, "subdivision")
        if self.range_of_motion and self.motion is not None:
            raise AvhError(f"{self.motion}: --range-of-motion opens the built-in actions, not a motion file")

    def settings(self) -> dict:
        """What determines the capture's content (a resumed run must match it)."""
        values = asdict(self)
        for name in ("out", "contact_sheet", "parallel", "force", "executor"):
            del values[name]
        values["motion"] = None if self.motion is None else str(self.motion)
        if self.fit_noise == FIT_ROTATION_NOISE_DEG:  # a capture made before --fit-noise resumes
            del values["fit_noise"]
        if not self.range_of_motion:  # nor one made before --range-of-motion
            del values["range_of_motion"]
        options = {k: None if v is None else str(v) for k, v in values.pop("motion_options").items()}
        if self.motion is not None and any(v is not None for v in options.values()):
            values["motion_options"] = options
        return values


@dataclass
class Plan:
    """What the whole capture will be: motion, fits, segments, broken frames."""

    motion: SynthMotion
    truth_fits: list[FrameFit]
    fits: list[FrameFit]
    fit_shape: np.ndarray
    segments: list[tuple[int, int]]
    broken: dict[int, dict]
    """Per broken frame: the cut plane (horizontal unit ``direction``, ``keep`` fraction of the scan)."""


def plan_capture(body: AnnyBody, performer: Performer, config: SynthConfig, smpl: Motion | None) -> Plan:
    """Motion (``smpl``: the SMPL motion of ``config.motion``, read), true and perturbed fits, segments
    and broken frames, all from the seed."""
    shape = performer.wardrobe.shape
    if smpl is not None:
        motion = _motion_from_file(body, smpl, Path(str(config.motion)).name, config.frames)
    else:
        motion = synthesize_motion(body, shape, config.frames, config.seed, config.range_of_motion)
        if config.range_of_motion and not {name for name, _, _ in motion.timeline} & set(ACTIONS):
            log.warning(
                "%s: --frames %d holds the range of motion only, up to its %s; no actions follow",
                config.out,
                config.frames,
                motion.timeline[-1][0],
            )
    n = len(motion.poses)
    truth = [
        FrameFit(motion.poses[f], motion.global_rotation[f], motion.translation[f], 1.0) for f in range(n)
    ]
    rng = np.random.default_rng([config.seed, 2])
    sigma = np.radians(config.fit_noise)
    bias = rng.normal(0.0, sigma, (23, 3))
    fits = []
    for fit in truth:
        noise = bias + rng.normal(0.0, sigma, (23, 3))
        pose = roma.rotmat_to_rotvec(
            roma.rotvec_to_rotmat(torch.as_tensor(noise))
            @ roma.rotvec_to_rotmat(torch.as_tensor(fit.pose, dtype=torch.float64))
        )
        glob = roma.rotmat_to_rotvec(
            roma.rotvec_to_rotmat(torch.as_tensor(rng.normal(0, FIT_GLOBAL_NOISE, 3)))
            @ roma.rotvec_to_rotmat(torch.as_tensor(fit.global_rotation, dtype=torch.float64))
        )
        trans = fit.translation + rng.normal(0.0, FIT_TRANSLATION_NOISE, 3)
        fits.append(
            FrameFit(
                pose.numpy().astype(np.float32),
                glob.numpy().astype(np.float32),
                trans.astype(np.float32),
                1.0,
            )
        )
    fit_shape = np.clip(shape.numpy() + rng.normal(0.0, FIT_SHAPE_NOISE, 6), 0.0, 1.0).astype(np.float32)
    segments = [(s, min(s + config.segment_length, n)) for s in range(0, n, config.segment_length)]
    rng = np.random.default_rng([config.seed, 5])
    count = max(1, round(n / config.broken_every)) if n >= 4 else 0
    broken = {}
    for f in sorted(rng.choice(np.arange(1, n), size=count, replace=False).tolist()) if count else []:
        angle = rng.uniform(0, 2 * np.pi)
        broken[int(f)] = {
            "direction": [float(np.cos(angle)), float(np.sin(angle)), 0.0],
            "keep": float(rng.uniform(0.45, 0.65)),
        }
    return Plan(motion, truth, fits, fit_shape, segments, broken)


def _motion_from_file(body: AnnyBody, smpl: Motion, name: str, frames: int) -> SynthMotion:
    """An SMPL motion (of the file ``name``) retargeted onto anny and resampled (nearest frame) to 25
    fps."""
    from avh.body.retarget import body_motion

    motion = body_motion(smpl, body)
    available = int(np.floor((motion.n_frames - 1) * FPS / motion.fps)) + 1
    n = min(frames, available)
    index = np.minimum(np.round(np.arange(n) * motion.fps / FPS).astype(int), motion.n_frames - 1)
    return SynthMotion(
        motion.poses[index],
        motion.global_rotation[index],
        motion.translation[index],
        [(f"motion {name}", 0, n)],
    )


def _frame_files(out: Path, frame: int) -> list[Path]:
    scan = out / "scans" / frame_name(frame)
    truth = out / "ground_truth" / frame_name(frame)
    return [
        scan / "scan.png",
        scan / "scan.mtl",
        scan / "scan.obj",
        truth / "position.exr",
        truth / "texture.png",
    ]


@dataclass
class SynthResult:
    """What ``avh capture synth`` wrote."""

    out: Path
    frames: int
    broken_frames: list[int]
    timings: dict[str, float]
    """Seconds per step (summed over frames and segments), and ``total``."""


OWNED = ("capture.json", "scans", "fits", "ground_truth", "contact_sheet.png")
"""What ``capture synth`` writes into its folder (``--force`` removes it)."""


def run(config: SynthConfig) -> SynthResult:
    """Write (or resume) the synthetic capture of ``config``."""
    body = cast(AnnyBody, load_body("anny")) if config.motion is not None else None
    smpl = None if config.motion is None else read_motion(config.motion, config.motion_options, body)
    with open_stage(config.out, "capture synth", config.settings(), config.force, OWNED):
        return _run(config, smpl)


def _run(config: SynthConfig, smpl: Motion | None) -> SynthResult:
    out = Path(config.out)
    timings: dict[str, float] = {}
    start = time.perf_counter()
    body = cast(AnnyBody, load_body("anny"))
    performer = Performer(body, config.subdivision)
    plan = plan_capture(body, performer, config, smpl)
    gt = GroundTruth(performer, config.gt_res)
    timings["setup"] = time.perf_counter() - start
    _write_index(out, config, plan, performer, gt)
    if config.executor.serial:
        _write_segments(out, config, plan, performer, gt, timings)
    else:
        _map_segments(out, config, smpl, plan, timings)
    if config.contact_sheet:
        from avh.capture.contact_sheet import write_contact_sheet

        step = time.perf_counter()
        actions = [(start + end) // 2 for name, start, end in plan.motion.timeline if name != "idle"]
        actions = [f + 2 if f in plan.broken else f for f in actions]  # show actions whole
        write_contact_sheet(out, sorted(plan.broken)[:1] + actions)
        timings["contact_sheet"] = time.perf_counter() - step
    timings["total"] = time.perf_counter() - start
    return SynthResult(out, len(plan.truth_fits), sorted(plan.broken), timings)


def _write_index(out: Path, config: SynthConfig, plan: Plan, performer: Performer, gt: GroundTruth) -> None:
    """Everything but the frames: the ground truth's index and valid texels, the true and the provided
    fits (also as EasyMocap output), ``capture.json``."""
    truth_dir = out / "ground_truth"
    write_json(
        truth_dir / "ground_truth.json",
        {
            "generator": "avh capture synth",
            "settings": config.settings(),
            "broken_frames": sorted(plan.broken),
            "broken_cuts": {frame_name(f): cut for f, cut in plan.broken.items()},
            "segments": plan.segments,
            "timeline": [list(t) for t in plan.motion.timeline],
            "position_frame": "posed root frame (global rotation, translation and scale removed), metres",
        },
    )
    write_png(truth_dir / "valid.png", (gt.valid * 255).astype(np.uint8))
    name = performer.body.name
    for folder, fits, shape in (
        ("fits", plan.fits, plan.fit_shape),
        ("ground_truth/fits", plan.truth_fits, performer.wardrobe.shape.numpy()),
    ):
        write_shape(out / folder / "shape.json", name, shape)
        for f, fit in enumerate(fits):
            write_fit(out / folder / f"{frame_name(f)}.json", fit)
    fitted = Motion(
        poses=np.stack([fit.pose for fit in plan.fits]),
        global_rotation=np.stack([fit.global_rotation for fit in plan.fits]),
        translation=np.stack([fit.translation for fit in plan.fits]),
        betas=plan.fit_shape,
        fps=FPS,
        rotation_center="origin",
    )
    write_easymocap(out / "fits" / "easymocap", fitted)
    frames = list(range(len(plan.truth_fits)))
    write_json(
        out / CAPTURE_FILE,
        {"format": FORMAT, "version": VERSION, "fps": FPS, "body_model": name, "frames": frames},
    )


def _unfinished(out: Path, plan: Plan) -> list[tuple[int, list[int]]]:
    """Each topology segment with unfinished frames, and those frames."""
    work = []
    for k, (first, end) in enumerate(plan.segments):
        todo = [f for f in range(first, end) if not all(p.is_file() for p in _frame_files(out, f))]
        if todo:
            work.append((k, todo))
    return work


def _add(timings: dict[str, float], more: dict[str, float]) -> None:
    for name, value in more.items():
        timings[name] = timings.get(name, 0.0) + value


def _write_segment_frames(
    out: Path,
    mesh: Remesh,
    todo: list[int],
    performer: Performer,
    gt: GroundTruth,
    plan: Plan,
    config: SynthConfig,
) -> dict[str, float]:
    """Write the frames ``todo`` of the segment remeshed as ``mesh``; the seconds of each step."""
    timings = dict(mesh.timings)
    segment = segment_maps(performer, mesh, config.atlas_res)
    for f in todo:
        step = time.perf_counter()
        _add(timings, write_frame(out, f, segment, performer, gt, plan, config))
        _add(timings, {"frames": time.perf_counter() - step})
    return timings


_worker: dict[str, Any] = {}


def _init_worker(config: SynthConfig, smpl: Motion | None) -> None:
    body = cast(AnnyBody, load_body("anny"))
    performer = Performer(body, config.subdivision)
    plan = plan_capture(body, performer, config, smpl)
    _worker.update(performer=performer, plan=plan, gt=GroundTruth(performer, config.gt_res), config=config)


def _segment_in_worker(work: tuple[int, list[int]]) -> dict[str, float]:
    """Remesh segment ``k`` and write its frames ``todo`` (``work``) with the worker's performer."""
    k, todo = work
    performer, plan, config = _worker["performer"], _worker["plan"], _worker["config"]
    cloth = performer.truth(plan.motion.poses[plan.segments[k][0]]).cloth
    mesh = remesh(cloth, performer.dense_faces, config.triangles, config.atlas_res, [config.seed, 4, k])
    return _write_segment_frames(Path(config.out), mesh, todo, performer, _worker["gt"], plan, config)


def _map_segments(
    out: Path, config: SynthConfig, smpl: Motion | None, plan: Plan, timings: dict[str, float]
) -> None:
    """Make each unfinished segment on ``config.executor``'s workers (each builds the performer and the
    plan, from ``smpl`` as read here, once); adds to ``timings``."""
    work = _unfinished(out, plan)
    timings["segments_built"] = len(work)
    for (k, _), seconds in map_frames(
        _segment_in_worker, work, config.executor, _init_worker, (config, smpl)
    ):
        _add(timings, seconds)
        log.info("segment %d/%d written", k + 1, len(plan.segments))


def _write_segments(
    out: Path,
    config: SynthConfig,
    plan: Plan,
    performer: Performer,
    gt: GroundTruth,
    timings: dict[str, float],
) -> None:
    """Remesh each topology segment with unfinished frames (the next one in a worker while this one's
    frames are written, with ``config.parallel``) and write those frames; adds to ``timings``."""
    work = _unfinished(out, plan)
    timings["segments_built"] = len(work)
    with Remesher(performer.dense_faces, config.parallel) as remesher:

        def submit(i: int) -> Future:
            k = work[i][0]
            cloth = performer.truth(plan.motion.poses[plan.segments[k][0]]).cloth
            return remesher.submit(cloth, config.triangles, config.atlas_res, [config.seed, 4, k])

        pending = submit(0) if work else None
        for i, (k, todo) in enumerate(work):
            step = time.perf_counter()
            assert pending is not None
            mesh = pending.result()
            _add(timings, {"wait": time.perf_counter() - step})
            pending = submit(i + 1) if i + 1 < len(work) else None  # remesh the next while writing these
            _add(timings, _write_segment_frames(out, mesh, todo, performer, gt, plan, config))
            log.info("segment %d/%d written", k + 1, len(plan.segments))


def write_frame(
    out: Path,
    frame: int,
    segment: Segment,
    performer: Performer,
    gt: GroundTruth,
    plan: Plan,
    config: SynthConfig,
) -> dict[str, float]:
    """Write one frame's scan (OBJ + MTL + PNG) and ground truth (texture.png, position.exr); returns
    the seconds spent on each step."""
    clock = Laps()
    truth = performer.truth(plan.motion.poses[frame])
    clock.lap("truth")
    rng = np.random.default_rng([config.seed, 3, frame])
    noise = rng.normal(0.0, SCAN_NOISE, (segment.attach.shape[0], 3))
    vertices = plan.truth_fits[frame].to_world(np.asarray(segment.attach @ truth.cloth) + noise, precise=True)
    faces_text = segment.faces_text
    if frame in plan.broken:
        cut = plan.broken[frame]
        reach = vertices @ np.asarray(cut["direction"], dtype=np.float32)
        inside = reach <= np.quantile(reach, cut["keep"])
        keep = inside[segment.mesh.faces].all(axis=1)
        faces_text = obj_faces_text(segment.mesh.faces[keep], segment.mesh.uv_faces[keep])
    folder = out / "scans" / frame_name(frame)
    texture = segment.texture(truth.bend)
    clock.lap("scan_texture")
    with ThreadPoolExecutor(1) as writer:  # encode the 2048² PNG while the ground truth is computed
        png = writer.submit(write_png, folder / "scan.png", texture, compression=1)
        write_obj(folder / "scan.obj", vertices, segment.uv_text, faces_text, "scan.png")
        clock.lap("scan_obj")
        position, texture = gt.maps(truth)
        clock.lap("truth_maps")
        write_exr(out / "ground_truth" / frame_name(frame) / "position.exr", position)
        write_png(out / "ground_truth" / frame_name(frame) / "texture.png", texture)
        clock.lap("truth_write")
        png.result()
        clock.lap("scan_png_wait")
    return clock.laps
