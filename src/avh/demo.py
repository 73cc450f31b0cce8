"""``avh demo``: the whole pipeline on the embedded synthetic performer, with no data at all.

```
OUT/capture/    the synthetic capture (scans, fits, ground truth)        avh capture synth
OUT/fits/       the refined fits of the frames baked, the shared shape    avh fit (on demand)
OUT/bake/       maps of the selected frames, selection, dataset, metrics  avh bake --frames selected
OUT/run/        the trained network, logs, metrics against baselines     avh train, avh evaluate
OUT/avatar/     the real-time package: network (ONNX), skinned body (GLB),  avh export-avatar --motion
                the capture's fits as a clip (avh view OUT/avatar plays it)
OUT/animation/  GLB avatars and previews of a few held-out poses          avh animate
OUT/figures/    the selected poses, and how they cover the pose space
OUT/report.html all of it on one page, with the avatar against the truth   avh report
```
Every step resumes: a rerun skips what is finished.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from avh import checks
from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig, read_unaligned
from avh.capture.layout import Capture, frame_name, read_capture
from avh.clock import Laps
from avh.config import PRESETS, stage_config
from avh.dataset.build import DatasetResult
from avh.dataset.figures import selection_figures
from avh.dataset.select import SelectConfig
from avh.errors import AvhError
from avh.fit.refine import FitConfig
from avh.fit.stage import RefinedFits, frame_records, truth_means
from avh.model.train import TrainResult
from avh.model.truth import held_out_frames, true_poses
from avh.parallel import ExecutorConfig
from avh.storage import write_json

ANIMATED = 3
"""Held-out poses the demo animates: frames away from training, in poses no training frame has."""

log = logging.getLogger("avh.demo")


@dataclass
class DemoConfig:
    """Settings of ``avh demo``."""

    out: Path = Path("out/demo")
    """Folder for everything the demo makes; a rerun resumes."""
    preset: str = "cpu"
    """'cpu' (minutes on 2 cores) or 'paper' (GPU hours)."""
    frames: int | None = None
    """Frames of the synthetic capture (default: the preset's)."""
    workers: int = 2
    """Frames fitted and baked in parallel (processes)."""
    seed: int = 0
    """Seed of the capture, selection and training."""
    range_of_motion: bool = True
    """Open the capture with a range-of-motion sequence (``avh capture synth --range-of-motion``), as the
    README's capture protocol advises; the novel poses of the evaluation never include it."""
    align: str = "pose"
    """'pose': the bake aligns each chosen frame's pose to the frames' mean texture (photometric) and bakes
    it again; 'none': the paper's bake (the ablation)."""

    def __post_init__(self) -> None:
        checks.one_of(self, "preset", PRESETS)
        checks.one_of(self, "align", ("none", "pose"))
        checks.at_least(self, 1, "frames", "workers")
        checks.at_least(self, 0, "seed")


@dataclass
class DemoResult:
    """``OUT/demo.json``: what every stage made, its figures, and the seconds each took."""

    preset: str
    frames: int
    bake: dict[str, Any]
    fit: dict[str, Any]
    bake_metrics: dict[str, float]
    bake_metrics_unaligned: dict[str, float] | None
    """With the alignment: the bake's figures before it (``OUT/bake/unaligned``)."""
    train: dict[str, Any]
    evaluation: dict[str, dict[str, float]]
    evaluation_truth: dict[str, dict[str, float]] | None
    evaluation_novel: dict[str, dict[str, float]]
    animation: dict[str, Any]
    report: str
    seconds: dict[str, float] = field(default_factory=dict)


def run(config: DemoConfig) -> DemoResult:
    """Run every stage on a synthetic capture into ``config.out``; ``OUT/demo.json`` holds the result."""
    from avh.avatar import animate, package
    from avh.model import evaluate
    from avh.report import page

    out, preset = Path(config.out), config.preset
    clock = Laps()
    capture, dataset, select = _capture_and_dataset(config, clock)
    result = _train(config)
    clock.lap("train")

    log.info("4/5 evaluation and the avatar package (ONNX, skinned GLB)")
    evaluation = evaluate.run(stage_config(evaluate.EvaluateConfig, "evaluate", preset, run=out / "run"))
    package.run(package.PackageConfig(out / "run", out / "avatar", motion=capture.root / "fits"))
    clock.lap("evaluate_export")
    log.info("%s", evaluate.report(evaluation))

    held_out = _held_out(capture, dataset.selection.train, select.gap)
    log.info("5/5 animation of held-out frames %s", held_out)
    poses = {frame_name(f): capture.fits[f] for f in held_out}
    animation = animate.animate(
        animate.load_run(out / "run"),
        poses,
        out / "animation",
        animate.AnimateConfig(out / "run", out / "animation", preview=True),
    )
    clock.lap("animate")
    report = page.run(
        page.ReportConfig(
            out / "run", out / "report.html", out / "figures", out / "animation", out / "avatar"
        )
    )
    clock.lap("report")

    bake, fit_truth = dataset.bake, truth_means(frame_records(out / "fits").values())
    summary = DemoResult(
        preset=preset,
        frames=len(capture.frames),
        bake={"frames": len(bake.frames), "failed": bake.failed, "mean_confidence": bake.mean_confidence},
        fit={"frames": len(frame_records(out / "fits")), "truth": fit_truth},
        bake_metrics=bake.truth,
        bake_metrics_unaligned=unaligned.truth if (unaligned := read_unaligned(out / "bake")) else None,
        train={"epochs": result.epochs, "best_val_loss": result.best_val_loss},
        evaluation=evaluation.metrics,
        evaluation_truth=evaluation.truth.get("metrics"),
        evaluation_novel=evaluation.novel["metrics"],
        animation={
            "frames": held_out,
            "meshes": [p["mesh"] for p in animation.poses.values()],
            "previews": [p["preview"] for p in animation.poses.values()],
        },
        report=str(report),
        seconds=clock.laps,
    )
    write_json(out / "demo.json", asdict(summary))
    return summary


def _capture_and_dataset(config: DemoConfig, clock: Laps) -> tuple[Capture, DatasetResult, SelectConfig]:
    """Steps 1 and 2: the synthetic capture, then the pose selection with fits refined and frames baked
    on demand, and the selection's figures."""
    from avh.dataset import build
    from avh.synthetic import capture as synthetic

    out, preset = Path(config.out), config.preset
    bake_config = stage_config(BakeConfig, "bake", preset)
    synth = stage_config(
        synthetic.SynthConfig,
        "capture",
        preset,
        out=out / "capture",
        frames=config.frames,
        seed=config.seed,
        range_of_motion=config.range_of_motion,
        gt_res=bake_config.resolution,
    )
    select = stage_config(SelectConfig, "select", preset, seed=config.seed)
    if synth.frames < select.train + select.val:
        raise AvhError(
            f"--frames {synth.frames}: the {preset} preset selects {select.train} training and {select.val} "
            f"validation frames, so the capture needs at least {select.train + select.val}"
        )
    log.info("1/5 synthetic capture: %d frames in %s", synth.frames, synth.out)
    synthetic.run(synth)
    clock.lap("capture")

    log.info(
        "2/5 pose selection; fits refined and frames baked on demand at %d² (alignment: %s)",
        bake_config.resolution,
        config.align,
    )
    fits = RefinedFits(synth.out, out / "fits", stage_config(FitConfig, "fit", preset))
    executor = ExecutorConfig(workers=config.workers)
    stage = BakeStageConfig(synth.out, out / "bake", executor=executor, bake=bake_config, align=config.align)
    dataset = build.run(build.DatasetStageConfig(stage, select), fits)
    clock.lap("fit_bake")
    fit_truth = truth_means(frame_records(out / "fits").values())
    if fit_truth:
        before, after = fit_truth["vertex_error_mean_mm_before"], fit_truth["vertex_error_mean_mm_after"]
        log.info("fits refined: vertex error %.1f -> %.1f mm (truth)", before, after)
    capture = read_capture(synth.out)
    selection_figures(capture, dataset.selection.train, select.features, out / "figures")
    return capture, dataset, select


def _train(config: DemoConfig) -> TrainResult:
    """Step 3: the network, with the preset's settings (a rerun resumes it)."""
    from avh.model import train
    from avh.model.network import ModelConfig

    out, preset = Path(config.out), config.preset
    model_config = stage_config(ModelConfig, "model", preset)
    train_config = stage_config(train.TrainConfig, "train", preset, seed=config.seed)
    log.info(
        "3/5 training (%s preset: %d², fc %d, latent %d, %d epochs)",
        preset,
        model_config.resolution,
        model_config.fc,
        model_config.latent,
        train_config.epochs,
    )
    resume = train.has_checkpoint(out / "run")
    return train.run(
        train.TrainStageConfig(out / "bake", out / "run", model_config, train_config, resume=resume)
    )


def _held_out(capture: Capture, train: list[int], gap: int) -> list[int]:
    """The frames the demo animates: unbroken, away from training, in poses no training frame has."""
    unbroken = [f for f in capture.frames if f not in capture.broken_frames]
    return held_out_frames(unbroken, train, gap, ANIMATED, true_poses(capture)) or (
        held_out_frames(unbroken, train, gap, ANIMATED)
    )
