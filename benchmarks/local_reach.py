"""How far ``avh evaluate``'s novel poses are from the training poses, joint group by joint group (issue 17).

A pose beyond the training poses' reach (the nearest-frame metric on the whole pose) can still be made of
local poses that training saw; then a network with local pose conditioning (``--pose local``) sees known
inputs at every cell. This counts, for the novel poses within and beyond the reach, the (pose, joint
group) pairs whose group (a joint and its neighbours within ``--rings`` edges) is farther from every
training pose than that group's own reach (the largest distance of a training pose's group to its
nearest other's), on the sin/cos pose codes.

    PYTHONPATH=src python benchmarks/local_reach.py --capture DEMO/capture --dataset DEMO/bake [--rings 1]
"""

import argparse

import numpy as np

from avh.body import load_body
from avh.capture.layout import read_capture
from avh.dataset.index import read_index
from avh.model.locality import tree_neighbours
from avh.model.truth import novel_poses
from avh.synthetic.oracle import TruthOracle


def codes(poses: np.ndarray) -> np.ndarray:
    """(N, J, 3) axis-angle -> (N, J, 6) sin/cos codes."""
    return np.concatenate([np.sin(poses), np.cos(poses)], -1)


def nearest(query: np.ndarray, train: np.ndarray, same: bool) -> np.ndarray:
    """(N,) distance of each code (N, G, 6) to the nearest training code (M, G, 6), itself excluded."""
    distances = np.linalg.norm((query[:, None] - train[None]).reshape(len(query), len(train), -1), axis=-1)
    if same:
        np.fill_diagonal(distances, np.inf)
    return distances.min(1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capture", required=True, help="the synthetic capture")
    parser.add_argument("--dataset", required=True, help="the dataset the network was trained on")
    parser.add_argument("--poses", type=int, default=48, help="novel poses (avh evaluate's default)")
    parser.add_argument("--rings", type=int, default=1, help="a joint group: a joint and its neighbours")
    args = parser.parse_args()

    capture = read_capture(args.capture)
    novel = codes(novel_poses(TruthOracle(capture), capture, args.poses)[0])
    train = codes(read_index(args.dataset).train.poses)
    body = load_body(capture.body_model)
    reach = nearest(train.reshape(len(train), 1, -1), train.reshape(len(train), 1, -1), True).max()
    beyond = nearest(novel.reshape(len(novel), 1, -1), train.reshape(len(train), 1, -1), False) > reach
    groups = tree_neighbours(body.joint_parents, args.rings)[1:, 1:]  # the pose joints
    outside = np.stack(
        [
            nearest(novel[:, g], train[:, g], False) > nearest(train[:, g], train[:, g], True).max()
            for g in groups
        ],
        1,
    )
    print(
        f"{len(novel)} novel poses, {beyond.sum()} beyond the reach ({reach:.3f}); {args.rings}-ring groups"
    )
    for name, rows in (("within", ~beyond), ("beyond", beyond)):
        print(
            f"poses {name} the reach: {outside[rows].mean():.0%} of (pose, group) pairs beyond their group's"
        )
    shares = outside[beyond].mean(0)
    per_group = ", ".join(f"{j} {s:.0%}" for j, s in zip(body.pose_joints, shares, strict=True))
    print(f"beyond-reach poses, per group: {per_group}")


if __name__ == "__main__":
    main()
