"""The bake stage: frames of a capture folder into UV maps on disk.

```
OUT/bake.json                 config, capture, fits, frames baked, failures, mean statistics
OUT/metrics.json              against the ground truth, when the capture has it: per frame, overall, and
                              over the frames the quality filter keeps ("kept")
OUT/frames/NNNNNN/            the frame's maps (avh.bake.maps); stats.json last, {"ok": false,
                              "reason"} if the frame failed
```

Each frame poses the body in its fit (the shadow mesh M^S, root frame), brings the scan into the same
root frame (global rotation, translation and scale removed) and bakes it (:func:`bake_frame`). The fits
come from a :class:`~avh.capture.fits.FitSource`: the capture's own, the true ones of a synthetic
capture, a folder of refined fits, or one that refines each frame on demand (:mod:`avh.fit.stage`). A
frame whose ``stats.json`` holds the digest of its present inputs is skipped, so a killed run resumes
and a frame whose scan or fit changed is baked again; a broken frame is recorded and the run goes on
(``retry_failed`` bakes it again). The folder is held and keeps its settings (:mod:`avh.resume`).
Which frames to bake is the caller's: pose selection with bake on demand composes this stage with
:mod:`avh.dataset.select` (:mod:`avh.dataset.build`).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avh import checks
from avh.bake.align import AlignConfig
from avh.bake.confidence import QUALITY_THRESHOLD
from avh.bake.frame import BakeConfig, BakeError, BakeLayout, bake_frame, prepare_layout
from avh.bake.maps import (
    FILES,
    STATS,
    frame_dir,
    read_truth_error,
    remove_maps,
    write_frame,
    write_truth_error,
)
from avh.bake.metrics import common_offset, frame_agreement, frame_metrics, summarize, surface_frames
from avh.body import BodyModel, load_body
from avh.body.fit import posed_root
from avh.body.regions import NAMES as REGION_NAMES
from avh.body.regions import vertex_regions
from avh.capture.fits import FitSource, TrueFits, fit_source
from avh.capture.layout import Capture, fit_record, frame_name, read_capture
from avh.capture.truth import load_truth
from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.meshio import load_scan
from avh.parallel import ExecutorConfig, map_frames
from avh.resume import digest, files_digest, frame_done, open_stage, read_record
from avh.storage import read_exr, read_json, read_png, read_result, write_json

log = logging.getLogger("avh.bake")


@dataclass
class BakeStageConfig:
    """Settings of ``avh bake``."""

    capture: Path
    """The capture folder to bake."""
    out: Path
    """The bake folder; a rerun skips finished frames."""
    frames: list[int] | None = None
    """Frames to bake (default: all)."""
    fits: str = "provided"
    """The fits to bake with: 'provided' (the capture's), 'true' (a synthetic capture's true fits), or a
    folder of fits and their shape (avh fit's output)."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """Where the frames are baked: local processes or a Dask cluster."""
    bake: BakeConfig = field(default_factory=BakeConfig)
    """The per-frame bake's settings."""
    retry_failed: bool = False
    """Bake again the frames that failed (a frame whose inputs changed is baked again anyway)."""
    force: bool = False
    """Start over: remove what an earlier bake with other settings wrote to the folder."""
    align: str = "none"
    """'none': the paper's bake; 'pose': bake, align each frame's pose to the frames' mean texture
    (photometric, avh.bake.align) and bake again with the aligned fits."""
    alignment: AlignConfig = field(default_factory=AlignConfig)
    """The alignment's settings (with align 'pose')."""

    def __post_init__(self) -> None:
        checks.one_of(self, "align", ("none", "pose"))


def bake_settings(capture: str | Path, fits: FitSource, config: BakeConfig) -> dict[str, Any]:
    """What a bake folder's maps depend on besides each frame's inputs: capture, fits, bake settings."""
    return {"capture": str(Path(capture).resolve()), "fits": fits.name, "bake": asdict(config)}


@dataclass
class BakeResult:
    """What a bake did (``bake.json``)."""

    capture: str
    body_model: str
    config: dict[str, Any]
    fits: str
    """'provided', 'true' or the folder of the fits used."""
    frames: list[int]
    failed: dict[int, str]
    """Frames that failed, with the reason."""
    mean_confidence: float | None
    mean_seconds: float | None
    truth: dict[str, float] = field(default_factory=dict)
    """Means over the frames of the figures against the ground truth (synthetic captures; per frame in
    ``metrics.json``), and the split of the surface error into what every frame shares and the rest
    (``common_*``, ``per_frame_*``: :func:`~avh.bake.metrics.common_offset`)."""
    truth_kept: dict[str, float] = field(default_factory=dict)
    """The same figures over the frames that pass the paper's quality filter (mean κ ≥
    :data:`~avh.bake.confidence.QUALITY_THRESHOLD`): the frames a dataset can train on."""
    frame_agreement_db: float | None = None
    """How well those frames' textures agree with each other (:func:`~avh.bake.metrics.frame_agreement`;
    no ground truth needed)."""


class FrameBaker:
    """What every frame of a capture shares: the capture index, its fits, the body model and its UV
    layout. A frame counts as baked while the digest of its inputs (settings, fit, scan, truth) is the
    one its ``stats.json`` holds (:mod:`avh.resume`); a failed one is baked again with
    ``retry_failed``."""

    def __init__(
        self, capture_dir: Path, out: Path, config: BakeConfig, fits: FitSource, retry_failed: bool = False
    ) -> None:
        self.capture: Capture = read_capture(capture_dir)
        self.out = out
        self.config = config
        self.fits = fits
        self.retry_failed = retry_failed
        self.body: BodyModel = load_body(self.capture.body_model)
        self.capture.check(self.body)
        shape = fits.shape()
        if shape.shape != (self.body.shape_dim,):
            raise AvhError(
                f"{fits.path()}: 'shape' has {shape.size} values, the {self.body.name} body takes "
                f"{self.body.shape_dim}"
            )
        self.shape = torch.as_tensor(shape, dtype=torch.float32)
        self.settings = digest(bake_settings(capture_dir, fits, config))
        truth = self.capture.ground_truth_dir() / "fits"
        self.true_fits = TrueFits(truth) if self.capture.has_ground_truth else None
        self.regions = vertex_regions(self.body)
        rest = posed_root(self.body, self.shape, np.zeros((len(self.body.pose_joints), 3), np.float32))
        self.layout: BakeLayout = prepare_layout(
            Mesh(rest, self.body.faces, self.body.uv, self.body.uv_faces), config, self.body.valid_faces
        )

    def frame_dir(self, frame: int) -> Path:
        return frame_dir(self.out, frame)

    def inputs(self, frame: int) -> str:
        """The digest of what a frame's maps depend on: settings, shape, fit (or why it cannot be
        read), scan files, and the truth files they are measured against."""
        try:
            fit: Any = fit_record(self.fits.fit(frame))
        except AvhError as exc:
            fit = f"unreadable: {exc}"
        files = [self.capture.scans[frame].parent]
        if self.true_fits is not None:
            truth = self.capture.ground_truth_dir()
            files += [truth / frame_name(frame), truth / "valid.png", self.true_fits.path(frame)]
        return digest([self.settings, self.shape.tolist(), fit, files_digest(files)])

    def done(self, frame: int) -> bool:
        """Whether the frame is baked (or failed) for its present inputs."""
        record = read_record(self.frame_dir(frame) / STATS)
        return record is not None and frame_done(record, self.inputs(frame), self.retry_failed)

    def bake(self, frame: int) -> dict[str, Any]:
        """Bake one frame (or read its finished stats); never raises for a broken frame: its stats say why
        (and its folder keeps no maps)."""
        stats_path = self.frame_dir(frame) / STATS
        if self.done(frame):
            return read_json(stats_path)
        start = time.perf_counter()
        inputs = self.inputs(frame)
        try:
            stats = self._bake(frame, inputs)
        except AvhError as exc:  # BakeError included
            remove_maps(self.frame_dir(frame))
            stats = {"ok": False, "reason": str(exc), "seconds": {"total": time.perf_counter() - start}}
            write_json(stats_path, stats | {"inputs": inputs})
        return stats

    def _bake(self, frame: int, inputs: str) -> dict[str, Any]:
        fit = self.fits.fit(frame)
        if fit.pose.shape != (len(self.body.pose_joints), 3):
            raise BakeError(
                f"{self.fits.path(frame)}: 'pose' has {len(fit.pose)} joints, the {self.body.name} body "
                f"{len(self.body.pose_joints)}"
            )
        shadow = posed_root(self.body, self.shape, fit.pose)
        scan = load_scan(self.capture.scans[frame])
        scan.vertices = fit.to_root(scan.vertices)
        maps = bake_frame(
            Mesh(shadow, self.body.faces, self.body.uv, self.body.uv_faces), scan, self.layout, self.config
        )
        if self.true_fits is not None:
            truth = load_truth(
                self.capture.ground_truth_dir(frame),
                self.capture.ground_truth_dir() / "valid.png",
                self.config.resolution,
            )
            if self.fits.name != "true":  # the truth is in the true root frame: bring it into the fit's
                truth.position = fit.to_root(self.true_fits.fit(frame).to_world(truth.position))
            tm = self.layout.texels
            shadow_points = tm.image(tm.sample(shadow))
            axes = surface_frames(
                shadow, self.body.faces, self.body.uv, self.body.uv_faces, tm, self.regions, REGION_NAMES
            )
            maps.stats["truth"], local = frame_metrics(
                maps.texture, maps.displacement, maps.confidence, maps.valid, shadow_points, truth, axes
            )
            assert local is not None  # with the surface frames
            write_truth_error(self.frame_dir(frame), local)
        maps.stats["inputs"] = inputs
        write_frame(self.frame_dir(frame), maps, asdict(self.config))
        return maps.stats


_worker: dict[str, FrameBaker] = {}


def init_worker(capture_dir: Path, out: Path, config: BakeConfig, fits: FitSource, retry: bool) -> None:
    """A frame worker's start (:func:`~avh.parallel.map_frames`): its baker, for every frame it runs."""
    _worker["baker"] = FrameBaker(capture_dir, out, config, fits, retry)


def worker_baker() -> FrameBaker:
    """The baker :func:`init_worker` built in this worker."""
    return _worker["baker"]


def _bake_in_worker(frame: int) -> dict[str, Any]:
    return worker_baker().bake(frame)


def bake_frames(
    baker: FrameBaker, frames: Sequence[int], executor: ExecutorConfig | int = 1
) -> dict[int, dict[str, Any]]:
    """Bake ``frames`` (on ``executor``'s workers), skipping finished ones; every frame's stats."""
    todo = [f for f in frames if not baker.done(f)]
    args = (baker.capture.root, baker.out, baker.config, baker.fits, baker.retry_failed)
    done = dict(map_frames(_bake_in_worker, todo, executor, init_worker, args, inline=baker.bake))
    for f in todo:
        stats = done[f]
        status = f"{stats['seconds']['total']:.1f} s" if stats.get("ok") else f"failed: {stats['reason']}"
        log.info("frame %d: %s", f, status)
    return {f: done[f] if f in done else baker.bake(f) for f in frames}  # the rest: their stats.json


def write_summary(baker: FrameBaker, stats: dict[int, dict[str, Any]]) -> BakeResult:
    """The result of baking the frames of ``stats``, written to ``bake.json`` (and ``metrics.json`` with
    the per-frame figures against the truth, when there is one)."""
    good = [s for s in stats.values() if s.get("ok")]
    truth = {f: s["truth"] for f, s in stats.items() if "truth" in s}
    kept = [f for f, s in stats.items() if s.get("ok") and s["mean_confidence"] >= QUALITY_THRESHOLD]

    def textures() -> Iterator[tuple[np.ndarray, np.ndarray]]:
        for f in kept:
            folder = baker.frame_dir(f)
            yield read_png(folder / FILES["texture"]), read_exr(folder / FILES["confidence"])

    def figures(frames: dict[int, dict[str, float]]) -> dict[str, float]:
        def local_maps() -> Iterator[np.ndarray]:
            for f in frames:
                local = read_truth_error(baker.frame_dir(f))
                if local is not None:
                    yield local

        return summarize(frames) | common_offset(local_maps) if frames else {}

    result = BakeResult(
        capture=str(baker.capture.root.resolve()),
        body_model=baker.capture.body_model,
        config=asdict(baker.config),
        fits=baker.fits.name,
        frames=list(stats),
        failed={f: s["reason"] for f, s in stats.items() if not s.get("ok")},
        mean_confidence=float(np.mean([s["mean_confidence"] for s in good])) if good else None,
        mean_seconds=float(np.mean([s["seconds"]["total"] for s in good])) if good else None,
        truth=figures(truth),
        truth_kept=figures({f: truth[f] for f in kept if f in truth}),
        frame_agreement_db=frame_agreement(textures),
    )
    write_json(baker.out / "bake.json", asdict(result))
    if truth:
        write_json(
            baker.out / "metrics.json",
            {"overall": result.truth, "kept": result.truth_kept, "kept_frames": kept, "frames": truth},
        )
    return result


UNALIGNED = "unaligned"
"""With ``--align pose``: the subfolder of the bake with the fits given, before the alignment."""
ALIGNED_FITS = "aligned_fits"
"""With ``--align pose``: the subfolder of the aligned fits (a fits folder)."""
OWNED = ("frames", "bake.json", "metrics.json", "selection.json", "dataset.json", UNALIGNED, ALIGNED_FITS)
"""What a bake (and a dataset build) writes into its folder (``--force`` removes it)."""


def read_unaligned(out: str | Path) -> BakeResult | None:
    """The result of the bake before the alignment in a bake folder made with ``--align pose``, if it is
    one."""
    record = Path(out) / UNALIGNED / "bake.json"
    return read_result(record, BakeResult) if record.is_file() else None


@contextlib.contextmanager
def open_bake(config: BakeStageConfig, fits: FitSource | None = None) -> Iterator[FrameBaker]:
    """The baker of ``config`` with ``fits`` (default: the source ``config.fits`` names), its folder and
    the fits' folder held inside the block; a folder baked with other settings is refused (unless
    ``config.force``: it starts over)."""
    source = fits if fits is not None else fit_source(config.capture, config.fits)
    settings = bake_settings(config.capture, source, config.bake)
    with source.session(), open_stage(config.out, "bake", settings, config.force, OWNED):
        yield FrameBaker(Path(config.capture), Path(config.out), config.bake, source, config.retry_failed)


def run(config: BakeStageConfig, fits: FitSource | None = None) -> BakeResult:
    """Bake ``config.frames`` of the capture into ``config.out`` (layout in the module docstring), with
    ``fits`` (default: the source ``config.fits`` names)."""
    capture = read_capture(config.capture)
    frames = list(capture.frames) if config.frames is None else [int(f) for f in config.frames]
    unknown = sorted(set(frames) - set(capture.frames))
    if unknown:
        raise AvhError(f"{capture.root}: no frame(s) {unknown} in the capture")
    if not frames:
        raise AvhError("no frames to bake")
    if config.align == "pose":
        from avh.bake import aligned

        return aligned.run(config, fits)
    with open_bake(config, fits) as baker:
        return write_summary(baker, bake_frames(baker, frames, config.executor))
