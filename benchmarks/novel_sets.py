"""Trained runs side by side on the same novel poses, each baseline in the root frame and in the skinned
frames (issue 17).

The novel poses are ``avh evaluate``'s 48 of a fresh motion, split by the FIRST run's reach (so that every
run is judged on the same poses), and those of each motion file given (``avh evaluate --novel-motion``).
Each run's truth is made in its own shape. Per run and set of poses: texture PSNR (dB) / displacement (mm)
of the model, the mean maps and the nearest frame, the baselines in the root frame (the paper's) and in
the texels' skinned frames (:mod:`avh.model.frames`, those of a skinned run's own baselines).

    PYTHONPATH=src python benchmarks/novel_sets.py RUN [RUN ...] [--motion FILE ...] [--poses 48]
"""

import argparse
import functools
from pathlib import Path

from avh.body import load_body
from avh.body.motion import MotionOptions, read_motion
from avh.capture.layout import read_capture
from avh.dataset.index import read_index
from avh.model.data import MapsDataset, downsample, open_dataset
from avh.model.evaluate import Predictor, evaluate, mean_maps, model_predictor, nearest_frame
from avh.model.frames import texel_frames
from avh.model.network import AVHNet, ModelConfig
from avh.model.reach import pose_distances, pose_reach
from avh.model.train import dataset_skinning, load_model, run_dataset
from avh.model.truth import novel_dataset


def pose_sets(
    dataset: Path, resolution: int, reach_of: MapsDataset, motions: list[Path], count: int
) -> dict[str, MapsDataset]:
    """The truth of the novel poses of ``dataset``'s capture (all, and within and beyond the reach of
    ``reach_of``'s poses) and of each motion's, at ``resolution`` for the dataset's shape."""
    index = read_index(dataset)
    capture = read_capture(index.capture)
    truth, _ = novel_dataset(capture, count, resolution, index.shape)
    within = pose_distances(reach_of.pose, truth.pose) <= pose_reach(reach_of.pose)
    sets = {f"novel ({len(truth)})": truth}
    for name, chosen in (("within", within), ("beyond", ~within)):
        if chosen.any():
            sets[f"{name} ({int(chosen.sum())})"] = truth.subset(chosen.nonzero()[:, 0])
    body = load_body(capture.body_model)
    for motion in motions:
        clip = read_motion(motion, MotionOptions(), body)
        sets[motion.name], _ = novel_dataset(capture, count, resolution, index.shape, motion=clip)
    return sets


def predictors(model: AVHNet, dataset: Path, train: MapsDataset) -> dict[str, Predictor]:
    """The model and both baselines in the root and in the skinned frames."""
    config = ModelConfig(resolution=model.resolution, n_joints=model.n_joints)
    weights, parents = dataset_skinning(dataset, config)
    frames = functools.partial(texel_frames, weights=weights, parents=parents.tolist())
    return {
        "model": model_predictor(model),
        "mean, root": mean_maps(train),
        "mean, skinned": mean_maps(train, frames),
        "nearest, root": nearest_frame(train),
        "nearest, skinned": nearest_frame(train, frames),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", type=Path, nargs="+")
    parser.add_argument("--motion", type=Path, action="append", default=[])
    parser.add_argument("--poses", type=int, default=48)
    args = parser.parse_args()
    first = None
    names = ["model", "mean, root", "mean, skinned", "nearest, root", "nearest, skinned"]
    print("| run | poses | " + " | ".join(names) + " |\n|---|---|" + "---|" * len(names))
    for run in args.runs:
        model, dataset = load_model(run / "best.pt"), run_dataset(run)
        train = downsample(open_dataset(dataset).train, model.resolution)
        first = train if first is None else first
        predict = predictors(model, dataset, train)
        for name, data in pose_sets(dataset, model.resolution, first, args.motion, args.poses).items():
            cells = [evaluate(predict[p], data) for p in names]
            row = " | ".join(f"{c['psnr_db']:.2f} / {c['displacement_mm']:.2f}" for c in cells)
            print(f"| {run} | {name} | {row} |", flush=True)


if __name__ == "__main__":
    main()
