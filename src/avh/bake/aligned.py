"""The bake with photometric pose alignment (``avh bake --align pose``): bake → align → bake again.

```
OUT/unaligned/      the bake with the fits given (a bake folder of its own)
OUT/aligned_fits/   the fits aligned to the frames' reference texture, the shape (a fits folder)
OUT/                the bake with the aligned fits (as ``avh bake`` writes it)
```

The first bake gives each frame's confidence and displacement; the reference texture is the κ-weighted
mean of the frames' colours seen at the body's texels, and each frame's reference thickness that of the
offsets of the frames of the closest poses (``neighbours``), estimated again after each round of
alignment (:mod:`avh.bake.align`); the last bake uses the aligned fits, a fits folder like any other. The
alignment is deterministic, so a rerun finds the same fits and the second bake's finished frames are
kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import logging
import shutil
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from avh.bake.align import (
    AlignConfig,
    Seen,
    align_frame,
    pose_neighbours,
    reference,
    sample,
    thickness_reference,
)
from avh.bake.maps import read_maps
from avh.bake.stage import (
    ALIGNED_FITS,
    OWNED,
    UNALIGNED,
    BakeResult,
    BakeStageConfig,
    FrameBaker,
    bake_settings,
    init_worker,
    open_bake,
    worker_baker,
)
from avh.bake.stage import run as bake
from avh.body.fit import FrameFit
from avh.capture.fits import FitSource, FolderFits
from avh.capture.layout import frame_name, write_fit
from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.meshio import load_scan
from avh.parallel import ExecutorConfig, map_frames, one_thread, session
from avh.resume import open_stage
from avh.storage import write_json

log = logging.getLogger("avh.bake")


def run(config: BakeStageConfig, fits: FitSource | None = None) -> BakeResult:
    """Bake ``config.frames`` with ``fits``, align every good frame's fit, and bake them again into
    ``config.out`` (layout in the module docstring)."""
    with aligned_stage(config) as (first, last), session(config.executor):
        initial = bake(first, fits)
        with open_bake(first, fits) as baker:
            good = [f for f in initial.frames if f not in initial.failed]
            write_aligned_fits(
                baker, initial.frames, good, config.alignment, Path(last.fits), config.executor
            )
        return bake(last)


@contextlib.contextmanager
def aligned_stage(config: BakeStageConfig) -> Iterator[tuple[BakeStageConfig, BakeStageConfig]]:
    """The settings of the first bake (``OUT/unaligned``, with the fits given) and of the last (``OUT``,
    with the aligned fits' folder), ``OUT`` held inside the block."""
    out = Path(config.out)
    first = replace(config, out=out / UNALIGNED, align="none")
    last = replace(config, align="none", fits=str(out / ALIGNED_FITS))
    settings = bake_settings(config.capture, FolderFits(out / ALIGNED_FITS), config.bake)
    with open_stage(out, "bake", settings, config.force, OWNED):
        yield first, last


def write_aligned_fits(
    baker: FrameBaker,
    frames: list[int],
    good: list[int],
    config: AlignConfig,
    folder: Path,
    executor: ExecutorConfig | int = 1,
) -> None:
    """A fits folder of ``frames`` (baked by ``baker``): the ``good`` ones aligned (on ``executor``'s
    workers), the others and the shape as they were."""
    fits_of = {f: baker.fits.fit(f) for f in frames}
    fits_of |= align_frames(baker, good, config, folder, executor)
    for f, fit in fits_of.items():
        write_fit(folder / f"{frame_name(f)}.json", fit)
    shutil.copyfile(baker.fits.path(), folder / "shape.json")


class ScanStore:
    """The frames' scans (world frame), each read once and kept while all that is kept fits in
    ``budget`` bytes; the others are read again each time they are asked for."""

    def __init__(self, paths: Mapping[int, Path], budget: float) -> None:
        self.paths, self.budget, self.used = paths, budget, 0
        self.kept: dict[int, Mesh] = {}

    def get(self, frame: int) -> Mesh:
        if frame in self.kept:
            return self.kept[frame]
        scan = load_scan(self.paths[frame])
        parts = (scan.vertices, scan.faces, scan.uv, scan.uv_faces, scan.texture, scan.colors)
        size = sum(a.nbytes for a in parts if a is not None)
        if self.used + size <= self.budget:
            self.kept[frame], self.used = scan, self.used + size
        return scan


@dataclass
class _Task:
    """One frame's alignment in a round: all a worker needs beyond its baker."""

    frame: int
    fit: FrameFit
    seen: Seen
    rows: np.ndarray
    reference: np.ndarray
    config: AlignConfig
    thickness: np.ndarray | None


def align_frames(
    baker: FrameBaker,
    frames: list[int],
    config: AlignConfig,
    folder: Path,
    executor: ExecutorConfig | int = 1,
) -> dict[int, FrameFit]:
    """The fits of ``frames`` (baked by ``baker``) aligned; their statistics in ``folder/align.json``.
    Each round's frames run on ``executor``'s workers (inline: each scan is read once for every round
    while they fit in ``config.scan_memory_mb``; a worker reads its frame's scan each round)."""
    texels = baker.layout.texels
    rows = sample(texels, config.texels)
    # only the sample of each frame's maps is kept
    seen = {f: Seen.of(texels, rows, read_maps(baker.frame_dir(f), baker.config.resolution)) for f in frames}
    fits = {f: baker.fits.fit(f) for f in frames}
    weights = [seen[f].kappa for f in frames]
    colours = {f: seen[f].colour for f in frames}
    offsets: dict[int, np.ndarray] = {}
    stats: dict[str, dict[str, float]] = {}
    # a scan is kept only for a later round
    scans = ScanStore(baker.capture.scans, config.scan_memory_mb * 1e6 if config.rounds > 1 else 0)
    args = (baker.capture.root, baker.out, baker.config, baker.fits, baker.retry_failed)
    # each frame's thickness reference: the frames of the closest poses (in frame order, as the sums go)
    poses = np.stack([fits[f].pose for f in frames]) if frames else np.zeros((0, 0, 3))
    groups = [sorted(near) for near in pose_neighbours(poses, config.neighbours)]
    for k in range(config.rounds if frames else 0):  # no good frame: nothing to align
        ref = reference([colours[f] for f in frames], weights)
        thickness = [
            thickness_reference([offsets[frames[i]] for i in g], [weights[i] for i in g]) if offsets else None
            for g in groups
        ]
        tasks = [
            _Task(f, fits[f], seen[f], rows, ref, config, t) for f, t in zip(frames, thickness, strict=True)
        ]
        inline = functools.partial(_align, baker, scans)
        for task, (fit, colour, offset, frame_stats) in map_frames(
            _align_in_worker, tasks, executor, init_worker, args, inline=inline
        ):
            fits[task.frame], colours[task.frame], offsets[task.frame] = fit, colour, offset
            stats[frame_name(task.frame)] = frame_stats
        changes = [s["pose_change_deg"] for s in stats.values()]
        log.info(
            "alignment round %d: mean joint change %.2f°", k + 1, float(np.mean(changes)) if changes else 0
        )
    stats = {frame_name(f): stats[frame_name(f)] for f in frames}  # in frame order, however they finished
    write_json(folder / "align.json", {"config": asdict(config), "frames": stats})
    return fits


def _align(
    baker: FrameBaker, scans: ScanStore, task: _Task
) -> tuple[FrameFit, np.ndarray, np.ndarray, dict[str, float]]:
    """:func:`~avh.bake.align.align_frame` of one task, its scan from ``scans``."""
    f = task.frame
    scan = scans.get(f)
    scan = dataclasses.replace(scan, vertices=task.fit.to_root(scan.vertices))
    try:
        with one_thread(blas=True):  # inline as in a worker, to the bit
            return align_frame(
                baker.body,
                baker.shape.numpy(),
                task.fit,
                scan,
                baker.layout.texels,
                task.rows,
                task.seen,
                task.reference,
                task.config,
                task.thickness,
            )
    except AvhError as exc:
        raise AvhError(f"{baker.capture.scans[f]}: {exc}") from exc


def _align_in_worker(task: _Task) -> tuple[FrameFit, np.ndarray, np.ndarray, dict[str, float]]:
    baker = worker_baker()
    return _align(baker, ScanStore(baker.capture.scans, 0), task)
