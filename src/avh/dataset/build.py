"""A training dataset from a capture: pose selection whose quality filter bakes each frame it asks about
(bake on demand), composed from :mod:`avh.dataset.select` and :mod:`avh.bake.stage`.

```
OUT/frames/NNNNNN/   the maps of every frame the selection asked about (the bake stage's layout)
OUT/bake.json        OUT/metrics.json   the bake's summary and figures against the truth
OUT/selection.json   the chosen frames, clusters, distances, rejections
OUT/dataset.json     the training and validation index (avh.dataset.index)
OUT/unaligned/       with ``--align pose``: the selection's bake with the fits given (a dataset of
                     its own: the paper's), before the chosen frames' fits are aligned
OUT/aligned_fits/    (avh.bake.aligned) and baked again into OUT
```
With fits refined on demand (:class:`avh.fit.stage.RefinedFits`) only the frames the selection asks
about are refined; the selection clusters the provided poses then.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from avh import checks
from avh.bake.aligned import aligned_stage, write_aligned_fits
from avh.bake.stage import BakeResult, BakeStageConfig, FrameBaker, bake_frames, open_bake, write_summary
from avh.capture.fits import FitSource
from avh.dataset.index import DatasetIndex, Split, write_index
from avh.dataset.select import SelectConfig, Selection, select_frames
from avh.errors import AvhError
from avh.parallel import session
from avh.storage import write_json


@dataclass
class DatasetStageConfig:
    """Settings of ``avh bake --frames selected``: the bake's, and the selection's."""

    bake: BakeStageConfig
    select: SelectConfig = field(default_factory=SelectConfig)

    def __post_init__(self) -> None:
        checks.at_least(self.select, 1, "val")  # a training dataset validates on some frames


@dataclass
class DatasetResult:
    """The selection and the bake of the frames it asked about."""

    selection: Selection
    bake: BakeResult


def run(config: DatasetStageConfig, fits: FitSource | None = None) -> DatasetResult:
    """Select the training and validation frames of ``config.bake.capture``, baking each frame the
    selection asks about into ``config.bake.out`` (layout in the module docstring)."""
    if config.bake.align == "pose":
        return _run_aligned(config, fits)
    with open_bake(config.bake, fits) as baker, session(config.bake.executor):
        selection, bake = _select(baker, config)
        _write_index(baker, config, selection)
        return DatasetResult(selection, bake)


def _run_aligned(config: DatasetStageConfig, fits: FitSource | None) -> DatasetResult:
    """The selection with bake on demand in ``OUT/unaligned``, the chosen frames' fits aligned
    (:mod:`avh.bake.aligned`) and baked again into ``OUT``: the dataset's maps and poses are the
    aligned ones."""
    with aligned_stage(config.bake) as (first, last), session(config.bake.executor):
        with open_bake(first, fits) as baker:
            selection, initial = _select(baker, dataclasses.replace(config, bake=first))
            _write_index(baker, config, selection)  # the paper's dataset, for the ablation
            good = selection.train + selection.val
            write_aligned_fits(
                baker, initial.frames, good, config.bake.alignment, Path(last.fits), config.bake.executor
            )
        with open_bake(last) as baker:
            bake = _bake_selected(baker, config, selection)
            _write_index(baker, config, selection)
            return DatasetResult(selection, bake)


def _select(baker: FrameBaker, config: DatasetStageConfig) -> tuple[Selection, BakeResult]:
    """The selection, its frames baked (on demand) by ``baker``."""
    stage, select, source = config.bake, config.select, baker.fits
    frames = baker.capture.frames
    poses = np.stack([source.selection_pose(f) for f in frames])

    def prefetch(candidates: list[int]) -> None:
        bake_frames(baker, candidates, stage.executor)

    def is_good(frame: int) -> bool:
        stats = baker.bake(frame)
        return bool(stats.get("ok")) and stats["mean_confidence"] >= select.min_confidence

    selection = select_frames(poses, frames, select, is_good, prefetch)
    return selection, _bake_selected(baker, config, selection)


def _bake_selected(baker: FrameBaker, config: DatasetStageConfig, selection: Selection) -> BakeResult:
    """The selection's frames baked by ``baker`` (finished ones kept), its summary and
    ``selection.json``; an error if no training or validation frame passed."""
    select = config.select
    chosen = sorted(set(selection.train) | set(selection.val) | set(selection.rejected))
    bake = write_summary(baker, bake_frames(baker, chosen, config.bake.executor))
    write_json(baker.out / "selection.json", selection.to_json())
    for name, picked, wanted in (
        ("training", selection.train, select.train),
        ("validation", selection.val, select.val),
    ):
        if wanted and not picked:
            raise AvhError(
                f"{baker.out / 'selection.json'}: no {name} frame passed the quality filter (mean confidence "
                f"≥ {select.min_confidence:.3f}; the bake's failures are in bake.json)"
            )
    return bake


def _write_index(baker: FrameBaker, config: DatasetStageConfig, selection: Selection) -> None:
    """``dataset.json``: the selection's frames with the poses of ``baker``'s fits."""
    n_joints = len(baker.body.pose_joints)

    def split(frames: list[int]) -> Split:
        poses = np.array([baker.fits.fit(f).pose for f in frames], np.float32).reshape(-1, n_joints, 3)
        return Split(frames, poses)

    index = DatasetIndex(
        resolution=config.bake.bake.resolution,
        n_joints=n_joints,
        train=split(selection.train),
        val=split(selection.val),
        capture=str(baker.capture.root.resolve()),
        gap=config.select.gap,
        body_model=baker.capture.body_model,
        shape=baker.shape.numpy(),
    )
    write_index(baker.out, index)
