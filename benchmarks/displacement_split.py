"""Where a run's displacement misses on new poses: along the body's normal, or along its surface (issue 17).

The silhouettes of the rendered avatar follow the displacement's component along the posed body's
normal; its tangential component slides the surface along itself (and holds any offset every frame
shares, which only the truth's parametrisation sees). For each predictor of ``avh evaluate`` (model,
nearest frame, mean maps) on the run's novel poses (``avh.model.truth.novel_dataset``, split by the
training poses' reach), the mean error against the true displacement (mm) over the texels that
``avh evaluate``'s millimetres count (valid, seen with visibility ≥ 0.5, not outliers), pooled over the
poses: whole (``avh evaluate``'s figure) / along the normal / tangential, and along the normal per body
region. The normal is the posed body's interpolated vertex normal at each texel.

What the data allows: on the training frames (all, or as many evenly spread), the same split for the
bake's own maps (what the network learns from) against the truth of the frame, beside each predictor in
the frame's fitted pose. A network whose error there is the bake's has learnt what its data can teach.

    PYTHONPATH=src python benchmarks/displacement_split.py RUN [--poses 48] [--train-frames N]
"""

import argparse
from pathlib import Path

import numpy as np
import torch

from avh.bake.metrics import SurfaceFrames, surface_frames
from avh.body import load_body
from avh.body.base import BodyModel
from avh.body.regions import NAMES, vertex_regions
from avh.capture.layout import read_capture
from avh.dataset.index import read_index
from avh.geometry.uv import TexelMap, texel_map
from avh.model.data import downsample, open_dataset
from avh.model.evaluate import CONFIDENT, predictors
from avh.model.network import DISPLACEMENT_RANGE
from avh.model.reach import pose_distances, pose_reach
from avh.model.train import load_model, run_dataset
from avh.model.truth import novel_dataset, truth_dataset


def split_sums(displacement: np.ndarray, truth: dict[str, torch.Tensor], normal: np.ndarray) -> np.ndarray:
    """Per texel, the error of ``displacement`` (3, R, R) against ``truth`` (a batch of one) in mm: whole,
    along ``normal`` (3, R, R) and tangential, as (4, R, R) with a last plane marking the counted texels."""
    target = truth["displacement"][0].numpy()
    error = (displacement - target) * 1000.0
    seen = (truth["valid"][0, 0].numpy() > 0) & (truth["visibility"][0, 0].numpy() >= CONFIDENT)
    seen &= (np.abs(target) <= DISPLACEMENT_RANGE).all(0)
    along = (error * normal).sum(0)
    across = np.linalg.norm(error - along[None] * normal, axis=0)
    return np.stack([np.linalg.norm(error, axis=0), np.abs(along), across, np.ones_like(along)]) * seen


def posed_frames(body: BodyModel, texels: TexelMap, shape: np.ndarray, pose: torch.Tensor) -> SurfaceFrames:
    """The texels' surface frames and regions on the body in ``pose`` (J, 3)."""
    vertices = body.forward(pose[None], torch.as_tensor(shape)).vertices[0].detach().numpy()
    return surface_frames(vertices, body.faces, body.uv, body.uv_faces, texels, vertex_regions(body), NAMES)


def texel_normals(body: BodyModel, texels: TexelMap, shape: np.ndarray, pose: torch.Tensor) -> np.ndarray:
    """(3, R, R) the body's interpolated vertex normals at the texels, in ``pose``."""
    return posed_frames(body, texels, shape, pose).axes[:, :, 2].transpose(2, 0, 1)


def cells(sums: np.ndarray) -> str:
    """(4,) pooled sums → the table's three means."""
    return " | ".join(f"{sums[k] / max(sums[3], 1):.3f}" for k in range(3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--poses", type=int, default=48)
    parser.add_argument("--train-frames", type=int, default=0, help="default: all")
    args = parser.parse_args()
    model, dataset = load_model(args.run / "best.pt"), run_dataset(args.run)
    index = read_index(dataset)
    capture, shape = read_capture(index.capture), index.shape
    body = load_body(capture.body_model)
    train = downsample(open_dataset(dataset).train, model.resolution)
    named = predictors(model, train)
    truth = novel_dataset(capture, args.poses, model.resolution, shape)[0]
    resolution = model.resolution
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution, body.valid_faces)
    region = posed_frames(body, texels, shape, truth.pose[0]).region  # a texel's region is the pose's any
    near = (pose_distances(train.pose, truth.pose) <= pose_reach(train.pose)).numpy()
    sets = {"novel": np.ones_like(near), "within the reach": near, "beyond it": ~near}
    print(f"run {args.run}: {len(near)} novel poses, {int(near.sum())} within the training poses' reach")
    print("\n| predictor | poses | whole (mm) | along the normal | tangential |\n|---|---|---|---|---|")
    per_region: dict[str, list[str]] = {}
    normals = [texel_normals(body, texels, shape, pose).astype(np.float32) for pose in truth.pose]
    for name, predict in named.items():
        per_pose, regions = np.zeros((len(near), 4)), np.zeros((len(NAMES), 2))
        for i, pose in enumerate(truth.pose):
            with torch.no_grad():
                displacement = predict(pose[None])[1][0].float().numpy()
            texel = split_sums(displacement, truth.batch(torch.tensor([i])), normals[i])
            per_pose[i] = texel.reshape(4, -1).sum(1)
            for k in range(len(NAMES)):
                regions[k] += texel[1][region == k].sum(), texel[3][region == k].sum()
        for label, chosen in sets.items():
            if chosen.any():
                print(f"| {name} | {label} ({int(chosen.sum())}) | {cells(per_pose[chosen].sum(0))} |")
        per_region[name] = [f"{s / max(n, 1):.2f}" for s, n in regions]
    print("\nalong the normal per region, novel poses (mm)")
    print("\n| predictor | " + " | ".join(NAMES) + " |\n|---|" + "---|" * len(NAMES))
    for name, row in per_region.items():
        print(f"| {name} | " + " | ".join(row) + " |")
    count = min(args.train_frames or len(train), len(train))
    chosen = np.linspace(0, len(train) - 1, count).round().astype(int)
    frames = [index.train.frames[i] for i in chosen]
    truths = truth_dataset(capture, frames, resolution, shape)
    totals: dict[str, np.ndarray] = {}
    for j, i in enumerate(chosen):
        fitted, true = train.batch([int(i)]), truths.batch(torch.tensor([j]))
        normal = texel_normals(body, texels, shape, true["pose"][0])
        own = {"the bake's own maps": fitted["displacement"][0].numpy()}
        with torch.no_grad():
            own |= {name: predict(fitted["pose"])[1][0].float().numpy() for name, predict in named.items()}
        for name, displacement in own.items():
            sums = split_sums(displacement, true, normal).reshape(4, -1).sum(1)
            totals[name] = totals.get(name, 0) + sums
    print(f"\nthe training frames ({len(frames)}), against their truth (mm)")
    print("\n| maps | whole (mm) | along the normal | tangential |\n|---|---|---|---|")
    for name, sums in totals.items():
        print(f"| {name} | {cells(sums)} |")


if __name__ == "__main__":
    main()
