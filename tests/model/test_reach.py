import math

import torch

from avh.model.reach import pose_distances, pose_reach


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
