"""The fit stage: refine a capture's provided body fits to its scans, with one shape for the sequence.

```
OUT/shape.json             the shared shape (as a capture's fits/shape.json)
OUT/NNNNNN.json            per frame: the refined fit (as a capture's fits/NNNNNN.json)
OUT/stats/shape.json       the shape step: its frames, residuals, the shared pose offset, seconds (written
                           with shape.json)
OUT/stats/NNNNNN.json      per frame: residual before/after, iterations, seconds, whether the refinement
                           was kept, ground-truth errors (written last: marks the frame done)
OUT/fit.json               config, per-frame records, means
```

First the shape: ``shape_frames`` frames spread over the capture (not known-broken ones) refine their
poses, one shape and (``pose_offset``) one pose offset that every provided fit shares, jointly. Then every
frame's pose, global rotation and translation are refined with that shape fixed, starting from the
provided fit with the offset taken out. A frame whose refinement fails or does not lower its data
residual keeps that start (with the new shape) and says so. A rerun skips finished work. With ground
truth (synthetic captures) each frame also records the mean and p95 vertex error (mm) of the posed body
against the true posed body and the mean joint-angle error, for the provided fit (with the provided
shape) and for the written one; ``fit.json`` also holds the joints' error that the frames share.

:class:`RefinedFits` is the same refinement as a :class:`~avh.capture.fits.FitSource`: a frame is refined
into OUT the first time a stage asks for its fit (bake on demand).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from avh.body import BodyModel, load_body
from avh.body.axes import native_world
from avh.body.fit import FrameFit, posed_world
from avh.body.motion import Motion
from avh.body.retarget import check_fits_upright
from avh.capture.layout import (
    Capture,
    fit_record,
    frame_name,
    read_capture,
    read_fit,
    read_shape,
    write_fit,
    write_shape,
)
from avh.capture.units import check_size
from avh.errors import AvhError
from avh.fit.refine import (
    FitConfig,
    ScanTarget,
    joint_angle_error_deg,
    refine,
    shared_pose_error_deg,
    with_offset,
)
from avh.geometry.meshio import load_scan
from avh.parallel import ExecutorConfig, map_frames, one_thread
from avh.resume import digest, files_digest, frame_done, open_stage, read_record
from avh.storage import read_json, write_json

log = logging.getLogger("avh.fit")


@dataclass
class FitStageConfig:
    """Settings of ``avh fit``."""

    capture: Path
    """The capture folder whose fits are refined."""
    out: Path
    """Folder for the refined fits; a rerun skips finished frames."""
    frames: list[int] | None = None
    """Frames to refine (default: all; the shape always draws on the whole capture)."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """Where the frames are refined: local processes or a Dask cluster."""
    fit: FitConfig = field(default_factory=FitConfig)
    """The refinement's settings."""
    retry_failed: bool = False
    """Refine again the frames whose refinement failed (a frame whose inputs changed is redone anyway)."""
    force: bool = False
    """Start over: remove what an earlier run with other settings wrote to the folder."""


@dataclass
class FitResult:
    """What ``avh fit`` did (``fit.json``)."""

    capture: str
    body_model: str
    config: dict[str, Any]
    shape: dict[str, Any]
    """The shape step's record (``stats/shape.json``)."""
    frames: list[int]
    refined: list[int]
    kept_provided: dict[int, str]
    """Frames that kept their provided fit, with the reason."""
    mean_seconds: float
    per_frame: dict[str, dict[str, Any]]
    truth: dict[str, float] = field(default_factory=dict)
    """Means of the per-frame ground-truth errors (synthetic captures only)."""


OWNED = ("shape.json", "fit.json", "stats", "[0-9]*.json")
"""What the fit stage writes into its folder (``--force`` removes it)."""


def fit_settings(capture: Path, config: FitConfig) -> dict[str, Any]:
    """What a folder of refined fits depends on besides each frame's inputs: the capture and the
    refinement's settings."""
    return {"capture": str(Path(capture).resolve()), "fit": asdict(config)}


class Fitter:
    """What every frame shares: the capture, the body model, the shared shape (refined on first use, or
    read from OUT), and the truth if there is one. A frame (the shape too) counts as refined while the
    digest of its inputs is the one its record holds (:mod:`avh.resume`)."""

    def __init__(self, capture_dir: Path, out: Path, config: FitConfig, retry_failed: bool = False) -> None:
        self.capture: Capture = read_capture(capture_dir)
        self.out = out
        self.config = config
        self.retry_failed = retry_failed
        self.body: BodyModel = load_body(self.capture.body_model)
        self.capture.check(self.body)
        self.settings = digest(fit_settings(capture_dir, config))
        self._inputs: dict[int, str] = {}
        gt = self.capture.ground_truth_dir() / "fits"
        self.true_shape = read_shape(gt / "shape.json") if self.capture.has_ground_truth else None

    @functools.cached_property
    def _shared(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The shared shape and pose offset: read back if a run made them from these inputs, else
        refined now (:func:`fit_shape`)."""
        path, record = self.out / "shape.json", read_record(self.out / "stats" / "shape.json")
        done = path.is_file() and record is not None and record.get("inputs") == self.shape_inputs()
        if not done:
            return fit_shape(self)
        assert record is not None
        offset = record.get("pose_offset")
        return read_shape(path), None if offset is None else np.asarray(offset, np.float32)

    @property
    def shape(self) -> np.ndarray:
        """The shared shape (``OUT/shape.json``)."""
        return self._shared[0]

    @property
    def offset(self) -> np.ndarray | None:
        """The pose offset that the provided fits share, (J, 3) axis-angle, if the shape step found one."""
        return self._shared[1]

    def start(self, frame: int) -> FrameFit:
        """Where a frame's refinement starts, and what its pose prior holds it to: the provided fit with
        the shared pose offset taken out."""
        provided = self.capture.fits[frame]
        return provided if self.offset is None else with_offset(provided, self.offset)

    def shape_inputs(self) -> str:
        """The digest of what the shared shape depends on: settings, provided shape, the shape frames'
        fits and scans."""
        frames = shape_frames(self.capture, self.config.shape_frames)
        fits = {str(f): fit_record(self.capture.fits[f]) for f in frames}
        scans = files_digest(self.capture.scans[f].parent for f in frames)
        return digest([self.settings, self.capture.shape, fits, scans])

    def inputs(self, frame: int) -> str:
        """The digest of what a frame's refinement depends on: settings, shape, provided fit, its scan
        (and the truth it is measured against)."""
        if frame not in self._inputs:
            files = [self.capture.scans[frame].parent]
            if self.true_shape is not None:
                files += [self.capture.ground_truth_dir() / "fits" / f"{frame_name(frame)}.json"]
            start = fit_record(self.start(frame))
            self._inputs[frame] = digest([self.settings, self.shape, start, files_digest(files)])
        return self._inputs[frame]

    def stats_path(self, frame: int) -> Path:
        return self.out / "stats" / f"{frame_name(frame)}.json"

    def done(self, frame: int) -> bool:
        """Whether the frame's refinement is finished for its present inputs."""
        record = read_record(self.stats_path(frame))
        if record is None or not (self.out / f"{frame_name(frame)}.json").is_file():
            return False
        return frame_done(record, self.inputs(frame), self.retry_failed)

    def target(self, frame: int) -> ScanTarget:
        scan = load_scan(self.capture.scans[frame])
        return ScanTarget.from_mesh(scan, self.config.scan_samples, seed=frame)

    def fit(self, frame: int) -> dict[str, Any]:
        """Refine one frame (or read its finished record); a failure keeps the provided fit (with the
        shared pose offset taken out)."""
        if self.done(frame):
            return read_json(self.stats_path(frame))
        start = time.perf_counter()
        provided, start_fit = self.capture.fits[frame], self.start(frame)
        record: dict[str, Any] = {"frame": frame, "inputs": self.inputs(frame)}
        try:
            result = refine(self.body, [start_fit], [self.target(frame)], self.shape, self.config)
            before, after = result.residual_before[0], result.residual_after[0]
            kept = after < before
            record.update(
                ok=True,
                refined=kept,
                residual_before=before,
                residual_after=after,
                iterations=result.iterations,
            )
            if not kept:
                record["reason"] = "the refinement did not lower the data residual"
            fit = result.fits[0] if kept else start_fit
            if self.true_shape is not None:
                record["truth"] = self._truth(frame, provided, fit)
        except AvhError as exc:  # FitError included
            record.update(ok=False, refined=False, reason=str(exc))
            fit = start_fit
        write_fit(self.out / f"{frame_name(frame)}.json", fit)
        record["seconds"] = time.perf_counter() - start
        write_json(self.stats_path(frame), record)
        return record

    def _truth(self, frame: int, provided: FrameFit, fit: FrameFit) -> dict[str, float]:
        assert self.true_shape is not None
        true_fit = read_fit(self.capture.ground_truth_dir() / "fits" / f"{frame_name(frame)}.json")
        truth = posed_world(self.body, self.true_shape, true_fit)
        out = {}
        for name, f, shape in (("before", provided, self.capture.shape), ("after", fit, self.shape)):
            error = np.linalg.norm(posed_world(self.body, shape, f) - truth, axis=1) * 1000
            out[f"vertex_error_mean_mm_{name}"] = float(error.mean())
            out[f"vertex_error_p95_mm_{name}"] = float(np.percentile(error, 95))
            out[f"joint_angle_error_deg_{name}"] = joint_angle_error_deg(f.pose, true_fit.pose)
        return out


def shape_frames(capture: Capture, count: int) -> list[int]:
    """``count`` frames spread evenly over the capture, skipping known-broken ones."""
    good = [f for f in capture.frames if f not in set(capture.broken_frames)]
    if count <= 0 or not good:
        return []
    picks = np.linspace(0, len(good) - 1, min(count, len(good))).round().astype(int)
    return [good[i] for i in sorted(set(picks.tolist()))]


UNITS_HINT = "import the scans again with avh capture import --units"


def fit_shape(fitter: Fitter) -> tuple[np.ndarray, np.ndarray | None]:
    """Refine the shared shape and (``pose_offset``) the provided fits' shared pose offset on a few frames
    (with their poses), write them to OUT and return them. A scan or a fitted body that is not a person's
    size in metres is refused (:func:`avh.capture.units.check_size`)."""
    capture, config, out = fitter.capture, fitter.config, fitter.out
    frames = shape_frames(capture, config.shape_frames)
    first = (frames or capture.frames)[0]
    check_size(load_scan(capture.scans[first]).vertices, capture.scans[first], option=UNITS_HINT)
    record: dict[str, Any] = {"frames": frames, "provided": capture.shape, "inputs": fitter.shape_inputs()}
    start = time.perf_counter()
    shape, offset = capture.shape, None
    if not frames:
        record.update(refined=False, reason="no shape frames: kept the provided shape")
    else:
        fits = [capture.fits[f] for f in frames]
        try:
            wide = replace(config, clothes_tolerance=config.shape_clothes_tolerance)
            targets = [fitter.target(f) for f in frames]
            result = refine(fitter.body, fits, targets, shape, wide, True, config.pose_offset)
        except AvhError as exc:  # FitError included
            record.update(refined=False, reason=f"{exc}: kept the provided shape")
        else:
            before, after = float(np.mean(result.residual_before)), float(np.mean(result.residual_after))
            kept = after < before
            record.update(
                refined=kept, residual_before=before, residual_after=after, iterations=result.iterations
            )
            if kept:
                shape, offset = result.shape, result.offset
            else:
                record["reason"] = "the shared shape did not lower the data residual: kept the provided shape"
    fitted = posed_world(fitter.body, shape, capture.fits[first])
    check_size(fitted, f"{capture.root}: frame {first}'s fitted body", option=UNITS_HINT)
    record.update(shape=shape, seconds=time.perf_counter() - start)
    if offset is not None:
        record["pose_offset"] = offset
        record["pose_offset_mean_deg"] = float(np.degrees(np.linalg.norm(offset, axis=1)).mean())
    if fitter.true_shape is not None:
        record["truth"] = _shape_truth(fitter.body, fitter.true_shape, capture.shape, shape)
    write_json(out / "stats" / "shape.json", record)
    write_shape(out / "shape.json", capture.body_model, shape)
    return read_shape(out / "shape.json"), offset  # the shape as a rerun reads it back


def _shape_truth(
    body: BodyModel, truth: np.ndarray, provided: np.ndarray, shape: np.ndarray
) -> dict[str, float]:
    """Mean rest-pose vertex distance (mm) of the provided and the refined shape from the true one."""
    rest = FrameFit(np.zeros((len(body.pose_joints), 3), np.float32), np.zeros(3), np.zeros(3))
    true_rest = posed_world(body, truth, rest)
    out = {}
    for name, s in (("before", provided), ("after", shape)):
        error = np.linalg.norm(posed_world(body, s, rest) - true_rest, axis=1)
        out[f"rest_vertex_error_mm_{name}"] = float(error.mean() * 1000)
    return out


@dataclass(frozen=True)
class RefinedFits:
    """A :class:`~avh.capture.fits.FitSource` that refines each frame into ``folder`` the first time it
    is asked for (and the shared shape before the first frame); frames already there are read."""

    capture: Path
    folder: Path
    config: FitConfig = field(default_factory=FitConfig)

    @property
    def name(self) -> str:
        return str(self.folder)

    def session(self) -> contextlib.AbstractContextManager[object]:
        """The folder held, and refused if an earlier run refined into it with other settings."""
        return open_stage(self.folder, "fit", fit_settings(self.capture, self.config), False, OWNED)

    @functools.cached_property
    def _fitter(self) -> Fitter:
        return Fitter(self.capture, self.folder, self.config)

    def __getstate__(self) -> dict[str, Any]:  # worker processes open their own fitter
        return {k: v for k, v in self.__dict__.items() if k != "_fitter"}

    def shape(self) -> np.ndarray:
        """The shared shape as written to ``shape.json`` (refined first if need be): what every stage
        that reads the folder, in any process, takes."""
        with one_thread():
            self._fitter.shape  # noqa: B018 - refined and written once
        return read_shape(self.folder / "shape.json")

    def fit(self, frame: int) -> FrameFit:
        with one_thread():
            if not self._fitter.done(frame):
                self._fitter.fit(frame)
        return read_fit(self.path(frame))

    def path(self, frame: int | None = None) -> Path:
        return self.folder / ("shape.json" if frame is None else f"{frame_name(frame)}.json")

    def selection_pose(self, frame: int) -> np.ndarray:
        """The provided pose: refining every frame to select a few would defeat the purpose."""
        return self._fitter.capture.fits[frame].pose


_worker: dict[str, Fitter] = {}


def _init_worker(capture_dir: Path, out: Path, config: FitConfig, retry_failed: bool) -> None:
    _worker["fitter"] = Fitter(capture_dir, out, config, retry_failed)


def _fit_in_worker(frame: int) -> dict[str, Any]:
    return _worker["fitter"].fit(frame)


def run(config: FitStageConfig) -> FitResult:
    """Refine a capture's fits into ``config.out`` (layout in the module docstring); ``fit.json`` holds
    the result."""
    out = Path(config.out)
    fitter = Fitter(Path(config.capture), out, config.fit, config.retry_failed)
    capture = fitter.capture
    chosen = list(capture.frames) if config.frames is None else [int(f) for f in config.frames]
    unknown = sorted(set(chosen) - set(capture.frames))
    if unknown:
        raise AvhError(f"{capture.root}: no frame(s) {unknown} in the capture")
    if not chosen:
        raise AvhError("no frames to refine")
    if out.resolve() == (capture.root / "fits").resolve():
        raise AvhError(f"{out}: is the capture's own fits folder; write the refined fits elsewhere")
    check_capture_upright(capture, fitter.body)
    settings = fit_settings(capture.root, config.fit)
    with open_stage(out, "fit", settings, config.force, OWNED), one_thread():
        return _run(config, fitter, chosen)


def _run(config: FitStageConfig, fitter: Fitter, chosen: list[int]) -> FitResult:
    out, capture = Path(config.out), fitter.capture
    fitter.shape  # noqa: B018 - the shape first, before the frames that use it (and their workers)
    todo = [f for f in chosen if not fitter.done(f)]
    args = (capture.root, out, config.fit, config.retry_failed)
    records = dict(map_frames(_fit_in_worker, todo, config.executor, _init_worker, args, inline=fitter.fit))
    for f in todo:
        r = records[f]
        status = "refined" if r["refined"] else f"kept the provided fit: {r['reason']}"
        log.info("frame %d: %s, %.1f s", f, status, r["seconds"])
    records = {f: records[f] if f in records else fitter.fit(f) for f in chosen}
    result = FitResult(
        capture=str(capture.root),
        body_model=capture.body_model,
        config=asdict(config.fit),
        shape=read_json(out / "stats" / "shape.json"),
        frames=chosen,
        refined=[f for f, r in records.items() if r["refined"]],
        kept_provided={f: r["reason"] for f, r in records.items() if not r["refined"]},
        mean_seconds=float(np.mean([r["seconds"] for r in records.values()])) if records else 0.0,
        per_frame={str(f): r for f, r in records.items()},
        truth=truth_means(records.values()) | shared_truth(fitter, chosen),
    )
    write_json(out / "fit.json", asdict(result))
    return result


def check_capture_upright(capture: Capture, body: BodyModel) -> None:
    """Refuse a capture whose provided fits do not stand along the body model's up axis (the capture
    folder keeps the body's axes; ``avh capture import --world-up`` turns a studio's world into them)."""
    fits = [capture.fits[f] for f in capture.frames]
    motion = Motion(
        poses=np.stack([f.pose for f in fits]),
        global_rotation=np.stack([f.global_rotation for f in fits]),
        translation=np.stack([f.translation for f in fits]),
        betas=None,
        fps=capture.fps,
        rotation_center="origin",
        source=capture.root / "fits",
        world=native_world(body.up_axis),
    )
    check_fits_upright(motion, body, "import the capture again with avh capture import --world-up {axis}")


def shared_truth(fitter: Fitter, frames: list[int]) -> dict[str, float]:
    """The shared and the per-frame part of the joints' error against the truth (degrees,
    :func:`~avh.fit.refine.shared_pose_error_deg`), provided and written, over the frames not known to be
    broken (empty without ground truth)."""
    capture = fitter.capture
    good = [f for f in frames if f not in set(capture.broken_frames)]
    if fitter.true_shape is None or not good:
        return {}
    truth = np.stack(
        [read_fit(capture.ground_truth_dir() / "fits" / f"{frame_name(f)}.json").pose for f in good]
    )
    out = {}
    for name, poses in (
        ("before", [capture.fits[f].pose for f in good]),
        ("after", [read_fit(fitter.out / f"{frame_name(f)}.json").pose for f in good]),
    ):
        shared, left = shared_pose_error_deg(np.stack(poses), truth)
        out[f"shared_joint_error_deg_{name}"] = shared
        out[f"per_frame_joint_error_deg_{name}"] = left
    return out


def truth_means(records: Iterable[dict[str, Any]]) -> dict[str, float]:
    """The mean of each ground-truth figure over frame records (empty without ground truth)."""
    truth = [r["truth"] for r in records if "truth" in r]
    return {k: float(np.mean([t[k] for t in truth])) for k in truth[0]} if truth else {}


def frame_records(out: str | Path) -> dict[int, dict[str, Any]]:
    """The per-frame records of the frames refined into ``out`` so far."""
    return {int(p.stem): read_json(p) for p in sorted((Path(out) / "stats").glob("[0-9]*.json"))}
