"""Evaluation of a trained run on held-out frames, against two baselines.

Metrics, pooled over all evaluated frames: the training losses (masked MSE), texture PSNR over valid
texels with κ ≥ 0.5, and the mean displacement error (Euclidean, mm) over valid texels with w ≥ 0.5 whose
target is no outlier. Baselines: the maps of the training frame nearest in pose (Euclidean distance of the
sin/cos encodings) and the per-texel mean of the training maps (displacement: mean of valid inliers),
their displacement carried in the model's frames (a skinned network's: :mod:`avh.model.frames`).
On a synthetic capture the same metrics are also taken against the true maps of held-out frames and of
novel poses (:mod:`avh.model.truth`). On any capture, image-space metrics (:mod:`avh.model.images`) compare
renders of each predictor's avatar with renders of the truth: on a synthetic capture its true surface in
held-out frames and novel poses, on a real one the scans of held-out frames in their fitted poses.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avh import checks
from avh.bake.stage import BakeResult
from avh.body import BodyModel, load_body
from avh.body.fit import posed_root
from avh.body.motion import Motion, MotionOptions, read_motion
from avh.capture.fits import fit_source
from avh.capture.layout import Capture, read_capture
from avh.dataset.index import DatasetIndex, read_index
from avh.dataset.select import SelectConfig
from avh.errors import AvhError
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import diagonal
from avh.geometry.meshio import load_scan
from avh.model.data import MapsDataset, average_maps, downsample, open_dataset
from avh.model.frames import to_local, to_root
from avh.model.images import ImageEvaluation, ImageJudge
from avh.model.losses import avh_loss
from avh.model.network import DISPLACEMENT_RANGE, AVHNet, encode_pose
from avh.model.reach import farthest_joints, pose_distances, pose_reach
from avh.model.truth import held_out_frames, novel_dataset, novel_poses, true_poses, truth_dataset
from avh.parallel import ExecutorConfig
from avh.render.raycast import Surface, textured
from avh.storage import output_file, read_result, write_json, write_png
from avh.synthetic.oracle import TruthOracle

log = logging.getLogger("avh.evaluate")

Predictor = Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
METRICS = ("loss", "texture_loss", "displacement_loss", "psnr_db", "displacement_mm")
CONFIDENT = 0.5


TexelFrames = Callable[[torch.Tensor], torch.Tensor]
"""A pose (B, J, 3) → its texels' frames (B, 3, 3, R, R) that a baseline carries its displacement in, as
the model does (:meth:`AVHNet.frames`)."""


def nearest_frame(train: MapsDataset, frames: TexelFrames | None = None) -> Predictor:
    """Predict the maps of the training frame whose encoded pose is nearest; with ``frames``, its
    displacement carried in them from that frame's pose to the new one."""
    codes = encode_pose(train.pose)

    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        nearest = torch.cdist(encode_pose(pose), codes).argmin(1)
        batch = train.batch(nearest)
        if frames is None:
            return batch["texture"], batch["displacement"]
        return batch["texture"], to_root(frames(pose), to_local(frames(batch["pose"]), batch["displacement"]))

    return predict


def mean_maps(train: MapsDataset, frames: TexelFrames | None = None) -> Predictor:
    """Predict the same maps for every pose: the per-texel mean of the training maps; with ``frames``,
    the displacement's taken in them (the same in every pose there, as a skinned static avatar's)."""
    texture, displacement, _ = average_maps(train, frames)

    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = len(pose)
        mean = displacement.expand(n, -1, -1, -1)
        return texture.expand(n, -1, -1, -1), mean if frames is None else to_root(frames(pose), mean)

    return predict


def model_predictor(model: AVHNet) -> Predictor:
    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with torch.no_grad():
            return model(pose)

    return predict


def evaluate(predict: Predictor, data: MapsDataset, batch_size: int = 8) -> dict[str, float]:
    """The metrics of ``predict`` on every frame of ``data``."""
    sums = dict.fromkeys(("loss", "texture_loss", "displacement_loss", "sq", "n_tex", "mm", "n_disp"), 0.0)
    for start in range(0, len(data), batch_size):
        batch = data.batch(list(range(start, min(start + batch_size, len(data)))))
        texture, displacement = predict(batch["pose"])
        losses = avh_loss(texture, displacement, batch)
        n = len(batch["pose"])
        for key, name in (
            ("loss", "total"),
            ("texture_loss", "texture"),
            ("displacement_loss", "displacement"),
        ):
            sums[key] += losses[name].item() * n
        confident = batch["valid"] & (batch["confidence"] >= CONFIDENT)
        sums["sq"] += ((texture - batch["texture"]).square() * confident).sum().item()
        sums["n_tex"] += confident.sum().item() * 3
        target = batch["displacement"]
        seen = (
            batch["valid"]
            & (batch["visibility"] >= CONFIDENT)
            & (target.abs() <= DISPLACEMENT_RANGE).all(1, keepdim=True)
        )[:, 0]
        sums["mm"] += ((displacement - target).norm(dim=1)[seen]).sum().item() * 1000
        sums["n_disp"] += seen.sum().item()
    mse = sums["sq"] / max(sums["n_tex"], 1)
    return {
        "loss": sums["loss"] / len(data),
        "texture_loss": sums["texture_loss"] / len(data),
        "displacement_loss": sums["displacement_loss"] / len(data),
        "psnr_db": 10 * math.log10(1 / mse) if mse > 0 else math.inf,
        "displacement_mm": sums["mm"] / max(sums["n_disp"], 1),
    }


def predictors(model: AVHNet, train: MapsDataset) -> dict[str, Predictor]:
    """The model and both baselines, which carry their displacement in the model's frames."""
    model.eval()
    frames = model.frames if model.displacement_frame == "skinned" else None
    return {
        "model": model_predictor(model),
        "nearest_frame": nearest_frame(train, frames),
        "mean_maps": mean_maps(train, frames),
    }


def compare(model: AVHNet, train: MapsDataset, held_out: MapsDataset) -> dict[str, dict[str, float]]:
    """Metrics of the model and of both baselines on ``held_out``."""
    return {name: evaluate(predict, held_out) for name, predict in predictors(model, train).items()}


@dataclass
class EvaluateConfig:
    """Settings of ``avh evaluate``."""

    run: Path
    """The run folder written by avh train."""
    dataset: Path | None = None
    """The dataset to evaluate on (default: the training one)."""
    device: str = "auto"
    """'auto', 'cpu' or 'cuda'."""
    truth_frames: int = 48
    """Synthetic captures: held-out frames to compare with the truth (0: none)."""
    novel_poses: int = 48
    """Synthetic captures: poses of a fresh motion to compare with the truth (0: none)."""
    novel_motion: Path | None = None
    """Synthetic captures: draw the novel poses from this motion (AMASS .npz, EasyMocap .json or a folder
    of them, or BVH; put on the body as ``avh animate`` puts it) instead of a fresh motion of the
    performer's built-in actions."""
    motion_options: MotionOptions = field(default_factory=MotionOptions)
    """How the novel poses' motion is read: its world's axes, EasyMocap's person, a BVH joint map."""
    image_poses: int = 16
    """Image-space metrics: held-out frames, and on a synthetic capture novel poses, rendered (each at
    most; 0: none)."""
    image_cameras: int = 8
    """Image-space metrics: cameras of the ring around the body (0: none)."""
    image_size: int = 256
    """Image-space metrics: the images' height in pixels (their width 3/4 of it)."""
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    """Where the novel poses' truth is made: inline, local processes or a Dask cluster."""

    def __post_init__(self) -> None:
        checks.device(self)
        checks.at_least(self, 0, "truth_frames", "novel_poses", "image_poses", "image_cameras")
        checks.at_least(self, 16, "image_size")


@dataclass
class EvaluateResult:
    """``RUN/metrics.json``: each predictor's metrics on the validation frames, and on a synthetic
    capture against the truth."""

    dataset: str
    frames: list[int]
    """The validation frames."""
    resolution: int
    metrics: dict[str, dict[str, float]]
    """Predictor → metric → value, on the validation frames (baked maps)."""
    truth: dict[str, Any] = field(default_factory=dict)
    """Held-out frames against the truth: capture, gap, frames, metrics."""
    novel: dict[str, Any] = field(default_factory=dict)
    """Novel poses against the truth: capture, seed (None for those of a motion file), poses, reach,
    metrics, within_reach, beyond_reach; for a motion file also motion and motion_options."""
    images: dict[str, Any] = field(default_factory=dict)
    """Image-space metrics: an :class:`~avh.model.images.ImageEvaluation` record (``from_record``)."""


def run(config: EvaluateConfig) -> EvaluateResult:
    """Evaluate the run's best model on the validation frames of the dataset and write
    ``RUN/metrics.json``.

    When the dataset names a capture with ground truth (a synthetic one), the model and the baselines are
    also measured against the true maps (:mod:`avh.model.truth`) of up to ``truth_frames`` held-out
    frames (more than the dataset's ``gap`` frames from every training frame, in a pose no training frame
    has) and of ``novel_poses`` poses of a fresh motion."""
    from avh.model.distributed import resolve_device
    from avh.model.train import load_model, run_dataset

    run_dir = Path(config.run)
    where = resolve_device(config.device)
    model = load_model(run_dir / "best.pt", where)
    output_file(run_dir / "metrics.json")
    dataset = Path(config.dataset) if config.dataset is not None else run_dataset(run_dir)
    index = read_index(dataset)
    if index.resolution % model.resolution:
        raise AvhError(
            f"{dataset / 'dataset.json'}: {index.resolution}² maps, the model's are {model.resolution}²"
        )
    splits = open_dataset(dataset)
    train, val = (downsample(d, model.resolution).to(where) for d in (splits.train, splits.val))
    result = EvaluateResult(str(dataset), splits.val_frames, model.resolution, compare(model, train, val))
    capture = read_capture(index.capture) if index.capture and Path(index.capture).is_dir() else None
    gap = SelectConfig.gap if index.gap is None else index.gap
    motion = novel_motion(config, capture)
    if capture is not None and capture.has_ground_truth and max(config.truth_frames, config.novel_poses) > 0:
        result.truth, result.novel = against_truth(
            model,
            train,
            splits.train_frames,
            capture,
            index.shape,
            gap,
            config.truth_frames,
            config.novel_poses,
            config.executor,
            motion,
        )
        if motion is not None and result.novel:
            result.novel |= novel_motion_record(config)
    if capture is not None and min(config.image_poses, config.image_cameras) > 0:
        judge = ImageJudge(
            load_body(capture.body_model),
            capture.shape if index.shape is None else index.shape,
            model.resolution,
            predictors(model, train),
            config.image_cameras,
            config.image_size,
            where,
        )
        images = image_quality(judge, train, capture, dataset, index, gap, config.image_poses, motion)
        if judge.picture is not None:
            write_png(run_dir / "images.png", judge.picture)
            images.picture = "images.png"
        result.images = asdict(images)
    write_json(run_dir / "metrics.json", asdict(result))
    return result


def novel_motion(config: EvaluateConfig, capture: Capture | None) -> Motion | None:
    """The motion ``config`` draws the novel poses from, read for the capture's body; None for a fresh
    motion of the built-in actions. A motion is refused for a capture without ground truth."""
    if config.novel_motion is None:
        return None
    if capture is None or not capture.has_ground_truth:
        raise AvhError(
            f"{config.novel_motion}: novel poses are judged against the truth, which only a synthetic "
            "capture has"
        )
    return read_motion(config.novel_motion, config.motion_options, load_body(capture.body_model))


def novel_motion_record(config: EvaluateConfig) -> dict[str, Any]:
    """The novel poses' motion file and how it was read, its paths absolute (the report reads it again)."""
    assert config.novel_motion is not None
    options = config.motion_options
    if options.joint_map is not None:
        options = dataclasses.replace(options, joint_map=Path(options.joint_map).resolve())
    return {"motion": str(Path(config.novel_motion).resolve()), "motion_options": asdict(options)}


def image_quality(
    judge: ImageJudge,
    train: MapsDataset,
    capture: Capture,
    dataset: Path,
    index: DatasetIndex,
    gap: int,
    count: int,
    motion: Motion | None = None,
) -> ImageEvaluation:
    """The image-space metrics (:mod:`avh.model.images`) of ``judge``'s predictors on up to ``count``
    held-out frames (more than ``gap`` frames from every training frame, in a pose no training frame has)
    and, on a synthetic capture, as many novel poses (those of the map metrics: a fresh motion, or
    ``motion``), those also split by the training poses' reach (:func:`pose_reach`); the novel poses are
    judged first."""
    sets = {}
    if capture.has_ground_truth:
        oracle = TruthOracle(capture)
        poses, _ = novel_poses(oracle, capture, count, motion=motion)
        for pose in poses:
            judge.judge(pose, oracle.surface(pose))
        poses_at = torch.as_tensor(poses, device=train.pose.device)
        near = pose_distances(train.pose, poses_at) <= pose_reach(train.pose)
        sets["novel"] = judge.scores()
        for name, chosen in (("within_reach", near), ("beyond_reach", ~near)):
            if chosen.any():
                sets[name] = judge.scores(chosen.nonzero()[:, 0].tolist())
        known = true_poses(capture)
        truths: Iterator[tuple[np.ndarray, Surface]] = (
            (known[f], oracle.surface(known[f]))
            for f in held_out_frames(capture.frames, index.train.frames, gap, count, known)
        )
    else:
        truths = scan_truths(capture, dataset, index, gap, count, judge.body, judge.shape)
    first = len(judge.sums)
    for pose, truth in truths:
        judge.judge(pose, truth)
    if len(judge.sums) > first:
        sets["held_out"] = judge.scores(range(first, len(judge.sums)))
    return ImageEvaluation(
        "true surface" if capture.has_ground_truth else "scans",
        judge.cameras,
        judge.height,
        judge.width,
        judge.seconds / max(len(judge.sums), 1),
        sets,
    )


SCAN_COVER = 0.9
"""A held-out scan that comes within :data:`COVER_DISTANCE` of less than this share of its fitted body's
vertices is left out of the images: a scan cut short (the performer half out of the volume, a lost
camera) would be judged as the avatar's error."""
COVER_DISTANCE = 0.08
"""As a share of the fitted body's bounding-box diagonal (about 15 cm for a 1.8 m body): beyond loose
clothes and a fit 1.5° per joint off, and a scan cut in half still misses a quarter of its body."""


def scan_truths(
    capture: Capture,
    dataset: Path,
    index: DatasetIndex,
    gap: int,
    count: int,
    body: BodyModel,
    shape: np.ndarray,
) -> Iterator[tuple[np.ndarray, Surface]]:
    """(fitted pose, scan in that pose's root frame) of up to ``count`` held-out frames of a capture
    without ground truth (chosen as :func:`held_out_frames` chooses), placed by the fits the dataset was
    baked with (its ``bake.json``; without one, the capture's own); frames without such a fit, and scans
    that do not cover their fitted body (:data:`SCAN_COVER`), are left out."""
    bake = dataset / "bake.json"
    source = fit_source(capture.root, read_result(bake, BakeResult).fits if bake.is_file() else "provided")
    fitted = {
        f: source.fit(f)
        for f in capture.frames
        if f in capture.scans and f not in capture.broken_frames and source.path(f).is_file()
    }
    poses = {f: fit.pose for f, fit in fitted.items()}
    poses |= dict(zip(index.train.frames, np.asarray(index.train.poses), strict=True))
    for frame in held_out_frames(sorted(fitted), index.train.frames, gap, count, poses):
        fit, scan = fitted[frame], load_scan(capture.scans[frame])
        scan = dataclasses.replace(scan, vertices=fit.to_root(scan.vertices))
        posed = posed_root(body, shape, fit.pose)
        near = RayEngine(scan.vertices, scan.faces).closest(posed).t <= COVER_DISTANCE * diagonal(posed)
        if near.mean() < SCAN_COVER:
            log.warning(
                "%s: left out of the image metrics: the scan comes near only %.0f%% of its fitted body",
                capture.scans[frame],
                100 * near.mean(),
            )
            continue
        yield fit.pose, textured(scan)


def against_truth(
    model: AVHNet,
    train: MapsDataset,
    train_frames: list[int],
    capture: Capture,
    shape: np.ndarray | None,
    gap: int,
    truth_frames: int,
    novel_poses: int,
    executor: ExecutorConfig | int = 1,
    motion: Motion | None = None,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The model and the baselines against the true maps of a synthetic ``capture``: ``truth`` on up to
    ``truth_frames`` held-out frames, ``novel`` on ``novel_poses`` poses of a fresh motion or of
    ``motion`` (their truth made on ``executor``), those also split by the training poses' reach
    (:func:`pose_reach`)."""
    where = train.pose.device
    truth: dict[str, Any] = {}
    novel: dict[str, Any] = {}
    if truth_frames > 0:
        frames = held_out_frames(capture.frames, train_frames, gap, truth_frames, true_poses(capture))
        truth = {"capture": str(capture.root), "gap": gap, "frames": frames}
        if frames:
            truth["metrics"] = compare(
                model, train, truth_dataset(capture, frames, model.resolution, shape).to(where)
            )
    if novel_poses > 0:
        poses, seed = novel_dataset(
            capture, novel_poses, model.resolution, shape, executor=executor, motion=motion
        )
        poses = poses.to(where)
        reach = pose_reach(train.pose)
        near = pose_distances(train.pose, poses.pose) <= reach
        novel = {
            "capture": str(capture.root),
            "seed": seed,
            "poses": len(poses),
            "reach": reach,
            "metrics": compare(model, train, poses),
        }
        for name, chosen in (("within_reach", near), ("beyond_reach", ~near)):
            if chosen.any():
                part = poses.subset(chosen.nonzero()[:, 0])
                novel[name] = {"poses": len(part), "metrics": compare(model, train, part)}
        if "beyond_reach" in novel:
            names = load_body(capture.body_model).pose_joints
            novel["beyond_reach"]["joints"] = farthest_joints(train.pose, poses.pose[~near], names)
    return truth, novel


def markdown_table(metrics: dict[str, dict[str, float]]) -> str:
    """The metrics of each predictor as a Markdown table."""
    lines = [
        "| predictor | loss | texture loss | displacement loss | PSNR (dB) | displacement (mm) |",
        "|---|---|---|---|---|---|",
    ]
    for name, m in metrics.items():
        lines.append(
            f"| {name} | {m['loss']:.3e} | {m['texture_loss']:.3e} | {m['displacement_loss']:.3e} "
            f"| {m['psnr_db']:.2f} | {m['displacement_mm']:.2f} |"
        )
    return "\n".join(lines)


def images_markdown(images: ImageEvaluation) -> str:
    """The image-space metrics as a Markdown table: sets of poses × predictors."""
    names = list(next(iter(images.sets.values())).scores) if images.sets else []
    lines = [
        f"image space against the {'true surface' if images.truth == 'true surface' else 'scans'}: "
        f"{images.cameras} cameras, {images.width}×{images.height}, {images.seconds_per_pose:.1f} s per "
        "pose; PSNR (dB) / SSIM inside the union of the silhouettes / silhouette IoU / PSNR (dB) inside "
        "their intersection",
        "",
        "| poses | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for key, s in images.sets.items():
        scores = s.scores.values()
        cells = [f"{m.psnr_db:.2f} / {m.ssim:.4f} / {m.iou:.4f} / {m.psnr_inside_db:.2f}" for m in scores]
        lines.append(f"| {key} ({s.poses}) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def farthest_text(part: dict[str, Any]) -> str:
    """A set of novel poses' :func:`farthest_joints` (``part["joints"]``) as text, "" without them:
    "; the joint farthest from the training poses' bends of it: upperarm_l (8), fingers_r (2)"."""
    if "joints" not in part:
        return ""
    counts = ", ".join(f"{name} ({count})" for name, count in part["joints"].items())
    return f"; the joint farthest from the training poses' bends of it: {counts}"


def novel_source(novel: dict[str, Any]) -> str:
    """Where an evaluation's novel poses (its ``novel`` record) came from, as text."""
    return (
        f"of the motion {novel['motion']}" if "motion" in novel else f"a fresh motion, seed {novel['seed']}"
    )


def report(result: EvaluateResult) -> str:
    """The evaluation as Markdown: validation frames, then the truth when there is one."""
    text = f"validation frames {result.frames} (baked maps)\n\n{markdown_table(result.metrics)}"
    if "metrics" in result.truth:
        truth = result.truth
        text += (
            f"\n\n{len(truth['frames'])} held-out frames (> {truth['gap']} frames from training, in poses "
            f"no training frame has), against the ground truth\n\n{markdown_table(truth['metrics'])}"
        )
    if result.novel:
        novel = result.novel
        text += (
            f"\n\n{novel['poses']} novel poses ({novel_source(novel)}), against the ground truth\n\n"
            f"{markdown_table(novel['metrics'])}"
        )
        for name, where in (("within_reach", "within"), ("beyond_reach", "beyond")):
            if name in novel:
                text += (
                    f"\n\n{novel[name]['poses']} of them {where} the training poses' reach "
                    f"({novel['reach']:.3f}: the farthest any training pose is from its nearest other)"
                    f"{farthest_text(novel[name])}\n\n{markdown_table(novel[name]['metrics'])}"
                )
    if result.images:
        text += "\n\n" + images_markdown(ImageEvaluation.from_record(result.images))
    return text
