import math

import torch

from avh.model.reach import farthest_joints, joint_distances, pose_distances, pose_reach


def _poses(angles: list[float]) -> torch.Tensor:
    """One-joint poses turned by ``angles`` about x."""
    pose = torch.zeros(len(angles), 1, 3)
    pose[:, 0, 0] = torch.tensor(angles)
    return pose


def test_pose_reach_and_distances_split_novel_poses():
    train = _poses([0.0, 0.1, 0.3])  # neighbours 0.1, 0.1 and 0.2 apart
    step = 2 * math.sin(0.05)  # the sin/cos codes of angles 0.1 apart
    assert math.isclose(pose_reach(train), 2 * math.sin(0.1), rel_tol=1e-5)  # 0.1 → 0.3
    novel = _poses([0.2, 0.8])  # 0.1 from a training pose; 0.5 from the nearest
    torch.testing.assert_close(pose_distances(train, novel), torch.tensor([step, 2 * math.sin(0.25)]))


def test_a_single_pose_reaches_everywhere():
    assert pose_reach(_poses([0.4])) == math.inf


def test_joint_distances_are_each_joints_part_of_the_pose_distance():
    train = torch.zeros(1, 2, 3)
    poses = torch.tensor([[[0.4, 0.0, 0.0], [0.0, 0.2, -0.1]]])
    per_joint = joint_distances(train, poses)
    expected = [2 * math.sin(0.2), math.hypot(2 * math.sin(0.1), 2 * math.sin(0.05))]
    torch.testing.assert_close(per_joint, torch.tensor([expected]))
    torch.testing.assert_close(per_joint.square().sum(1).sqrt(), pose_distances(train, poses))


def test_joint_distances_take_each_joints_nearest_training_pose_on_its_own():
    # No training pose has both joints bent, but each joint's bend is in one of them.
    train = torch.tensor([[[0.5, 0.0, 0.0], [0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]])
    both = torch.tensor([[[0.5, 0.0, 0.0], [0.5, 0.0, 0.0]]])
    torch.testing.assert_close(joint_distances(train, both), torch.zeros(1, 2))
    assert pose_distances(train, both).item() > 0.45


def test_farthest_joints_count_what_takes_each_pose_beyond_the_reach():
    train = torch.zeros(2, 3, 3)
    train[1, 0, 0] = 0.5
    poses = torch.zeros(3, 3, 3)
    poses[0, 1, 2] = 0.9  # joint b, never turned in training
    poses[1, 0, 0], poses[1, 2, 1] = 0.6, 0.3  # joint a lies 0.1 from training, c 0.3
    poses[2, 1, 0] = -0.4
    counts = farthest_joints(train, poses, ["a", "b", "c"])
    assert counts == {"b": 2, "c": 1} and list(counts) == ["b", "c"]  # most first
