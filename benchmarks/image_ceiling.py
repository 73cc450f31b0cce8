"""What the images can show at each map resolution: a run's predictors beside the true maps (issue 17).

The true maps of the novel poses (``avh.model.truth``: the performer's own texture and displacement,
sampled at each resolution given) are rendered as every predictor is (``avh.model.images``, the same
cameras and truth), so their scores are the most a predictor at that resolution could reach in images.
The run's predictors (model, nearest frame, mean maps) are judged at the run's resolution, the poses split
by its training poses' reach as ``avh evaluate`` splits them. Which of its maps limits a predictor's
images shows in two mixes per predictor (model, mean maps), rendered alike: its texture on the true
displacement, and the true texture on its displacement. PSNR over the union of the silhouettes (dB) /
PSNR inside their intersection (dB) / SSIM / silhouette IoU. Above the capture's ``--gt-res`` the true
maps are its truth resampled, not finer: make the capture with a finer one first.

    PYTHONPATH=src python benchmarks/image_ceiling.py RUN [--resolutions 128,256] [--poses 16]
        [--cameras 8] [--height 256]
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from avh.body import load_body
from avh.capture.layout import read_capture
from avh.dataset.index import read_index
from avh.model.data import MapsDataset, downsample, open_dataset
from avh.model.evaluate import Predictor, predictors
from avh.model.images import ImageJudge
from avh.model.reach import pose_distances, pose_reach
from avh.model.train import load_model, run_dataset
from avh.model.truth import novel_dataset
from avh.synthetic.oracle import TruthOracle


def true_maps(truth: MapsDataset) -> Predictor:
    """The true maps of whichever of ``truth``'s poses is asked for."""

    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        nearest = torch.cdist(pose.flatten(1), truth.pose.flatten(1)).argmin(1)
        batch = truth.batch(nearest)
        return batch["texture"], batch["displacement"]

    return predict


def mixed(texture_from: Predictor, displacement_from: Predictor) -> Predictor:
    """One predictor's texture with another's displacement."""

    def predict(pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return texture_from(pose)[0], displacement_from(pose)[1]

    return predict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--resolutions", default="", help="of the true maps (default: the run's, its bake's)")
    parser.add_argument("--poses", type=int, default=16)
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--height", type=int, default=256)
    args = parser.parse_args()
    model, dataset = load_model(args.run / "best.pt"), run_dataset(args.run)
    index = read_index(dataset)
    capture, shape = read_capture(index.capture), index.shape
    body, oracle = load_body(capture.body_model), TruthOracle(capture)
    train = downsample(open_dataset(dataset).train, model.resolution)
    chosen = args.resolutions.split(",") if args.resolutions else [model.resolution, index.resolution]
    resolutions = sorted({int(r) for r in chosen})
    truths = {r: novel_dataset(capture, args.poses, r, shape)[0] for r in resolutions}
    named: dict[int, dict[str, Predictor]] = {model.resolution: predictors(model, train)}
    for r, truth in truths.items():
        named.setdefault(r, {})[f"true maps, {r}²"] = true_maps(truth)
    if model.resolution in truths:  # which map limits the images: each one swapped for the truth's
        own, true = named[model.resolution], true_maps(truths[model.resolution])
        for name in ("model", "mean_maps"):
            own[f"{name} texture, true displacement"] = mixed(own[name], true)
            own[f"true texture, {name} displacement"] = mixed(true, own[name])
    poses = truths[resolutions[0]].pose
    judges = {r: ImageJudge(body, shape, r, p, args.cameras, args.height) for r, p in named.items()}
    for pose in poses.numpy():
        surface = oracle.surface(pose)
        for judge in judges.values():
            judge.judge(pose, surface)
    near = (pose_distances(train.pose, poses) <= pose_reach(train.pose)).numpy()
    sets = {f"novel ({len(near)})": np.arange(len(near))}
    for name, where in (("within", near), ("beyond", ~near)):
        if where.any():
            sets[f"{name} ({int(where.sum())})"] = np.flatnonzero(where)
    print(f"run {args.run}: {model.resolution}² maps; {args.cameras} cameras, {args.height} px high")
    print("\n| predictor | " + " | ".join(sets) + " |\n|---|" + "---|" * len(sets))
    rows: dict[str, list[str]] = {}
    for r, judge in judges.items():
        for part in sets.values():
            for name, s in judge.scores(part.tolist()).scores.items():
                label = name if name.startswith("true maps") else f"{name}, {r}²"
                cell = f"{s.psnr_db:.2f} / {s.psnr_inside_db:.2f} / {s.ssim:.4f} / {s.iou:.4f}"
                rows.setdefault(label, []).append(cell)
    for label, cells in rows.items():
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
