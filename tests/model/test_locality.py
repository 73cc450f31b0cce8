import numpy as np
import pytest

from avh.body import load_body
from avh.errors import AvhError
from avh.model.locality import cell_weights, pose_mask, tree_neighbours


def test_tree_neighbours_of_a_chain_with_a_branch():
    parents = np.array([-1, 0, 1, 2, 1])  # 0 - 1 - 2 - 3, and 4 on 1
    assert tree_neighbours(parents, 0).tolist() == np.eye(5, dtype=bool).tolist()
    one = tree_neighbours(parents, 1)
    assert np.flatnonzero(one[1]).tolist() == [0, 1, 2, 4]
    assert np.flatnonzero(one[3]).tolist() == [2, 3]
    assert np.flatnonzero(tree_neighbours(parents, 2)[3]).tolist() == [1, 2, 3]
    assert (one == one.T).all()


@pytest.fixture(scope="module")
def anny():
    return load_body("anny")


def test_cell_weights_are_the_skinning_weights_on_the_layout(anny):
    weights = cell_weights(anny, 8)
    covered = weights.sum(1) > 0
    np.testing.assert_allclose(weights[covered].sum(1), 1.0, atol=1e-5)  # rows of the skinning weights
    assert 0.5 < covered.mean() < 1


def test_the_pose_mask_keeps_far_joints_out(anny):
    joints = anny.pose_joints
    weights = cell_weights(anny, 16)
    masks = {rings: pose_mask(anny, 16, rings) for rings in (0, 1, 2)}
    assert masks[0].shape == (256, len(joints))
    assert (masks[0] <= masks[1]).all() and (masks[1] <= masks[2]).all()
    forearm = np.flatnonzero(weights[:, anny.joint_names.index("lowerarm_l")] > 0.9)
    assert len(forearm)
    for rings, mask in masks.items():
        seen = {joints[j] for j in np.flatnonzero(mask[forearm].max(0))}
        assert "lowerarm_l" in seen and not seen & {"calf_r", "lowerarm_r", "head"}, (rings, seen)
    seen = {joints[j] for j in np.flatnonzero(masks[1][forearm].max(0))}
    assert {"upperarm_l", "hand_l"} <= seen  # the elbow's and the wrist's neighbours
    with pytest.raises(AvhError, match="rings"):
        pose_mask(anny, 16, -1)
