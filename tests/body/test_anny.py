import numpy as np
import pytest
import roma
import torch
from differences import central_pose_jacobian

from avh.body import BodyModel
from avh.body.anny import cache_dir
from avh.body.smpl import SMPL_JOINT_NAMES as SMPL_JOINTS
from avh.errors import AvhError


def test_interface_and_mesh(anny_body):
    body = anny_body
    assert isinstance(body, BodyModel)
    assert body.n_vertices == 13718 and body.faces.shape == (27420, 3)
    assert body.uv_faces.shape == body.faces.shape and body.uv.shape[1] == 2
    assert 0.0 < body.uv.min() and body.uv.max() < 1.0
    assert len(body.pose_joints) == 23 and body.smpl_names == SMPL_JOINTS
    assert body.joint_parents[0] == -1 and all(body.joint_parents[1:] < np.arange(1, 24))
    np.testing.assert_allclose(body.skinning_weights.sum(axis=1), 1.0, atol=1e-5)
    # the skin is one component of 13,348 vertices; tongue and eyeballs are not valid texels
    assert len(np.unique(body.faces[body.valid_faces])) == 13348


def test_rest_pose_is_upright_a_pose(anny_body):
    out = anny_body.forward(torch.zeros(1, 23, 3))
    v = out.vertices[0].numpy()
    assert abs(v[:, 2].min()) < 0.01  # feet on the ground, Z up
    assert 1.4 < v[:, 2].max() < 2.0
    joints = dict(zip(anny_body.joint_names, out.joints[0].numpy(), strict=True))
    assert joints["head"][2] > joints["pelvis"][2] > joints["calf_l"][2]
    assert joints["upperarm_l"][0] > 0 > joints["upperarm_r"][0]  # left is +X
    drop = joints["upperarm_l"][2] - joints["lowerarm_l"][2]
    assert drop > 0.1  # arms hang in an A-pose


def test_elbow_rotation_is_world_aligned_about_the_joint(anny_body):
    """An elbow rotation about world Z turns the forearm about the elbow's head and nothing above it."""
    rest = anny_body.forward(torch.zeros(1, 23, 3))
    pose = torch.zeros(1, 23, 3)
    elbow = anny_body.pose_joints.index("lowerarm_l")
    pose[0, elbow] = torch.tensor([0.0, 0.0, np.pi / 2])
    posed = anny_body.forward(pose)
    j = {n: i for i, n in enumerate(anny_body.joint_names)}
    r = roma.rotvec_to_rotmat(torch.tensor([0.0, 0.0, np.pi / 2]))
    e0, w0 = rest.joints[0, j["lowerarm_l"]], rest.joints[0, j["hand_l"]]
    expected = e0 + r @ (w0 - e0)
    torch.testing.assert_close(posed.joints[0, j["hand_l"]], expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(posed.joints[0, j["upperarm_l"]], rest.joints[0, j["upperarm_l"]])


def test_child_rotation_composes_in_parent_frame(anny_body):
    """SMPL semantics: a child's rotation is applied in its parent's rotated frame (G_c = G_p R_c)."""
    j = {n: i for i, n in enumerate(anny_body.joint_names)}
    rest = anny_body.forward(torch.zeros(1, 23, 3)).joints[0]
    r_shoulder = torch.tensor([0.3, -0.2, 0.5])
    r_elbow = torch.tensor([0.0, 0.0, 1.0])
    pose = torch.zeros(1, 23, 3)
    pose[0, j["upperarm_l"] - 1] = r_shoulder
    pose[0, j["lowerarm_l"] - 1] = r_elbow
    posed = anny_body.forward(pose).joints[0]
    g_s = roma.rotvec_to_rotmat(r_shoulder)
    g_e = g_s @ roma.rotvec_to_rotmat(r_elbow)
    s0, e0, w0 = rest[j["upperarm_l"]], rest[j["lowerarm_l"]], rest[j["hand_l"]]
    e1 = s0 + g_s @ (e0 - s0)
    w1 = e1 + g_e @ (w0 - e0)
    torch.testing.assert_close(posed[j["lowerarm_l"]], e1, atol=1e-5, rtol=0)
    torch.testing.assert_close(posed[j["hand_l"]], w1, atol=1e-5, rtol=0)


def test_global_transform_and_batching(anny_body):
    pose = torch.randn(3, 23, 3) * 0.2
    local = anny_body.forward(pose)
    rot = torch.randn(3, 3)
    trans = torch.randn(3, 3)
    scale = torch.tensor([1.0, 0.9, 1.1])
    world = anny_body.forward(pose, global_rotation=rot, translation=trans, scale=scale)
    rotated = local.vertices @ roma.rotvec_to_rotmat(rot).transpose(1, 2)
    expected = scale[:, None, None] * rotated + trans[:, None]
    torch.testing.assert_close(world.vertices, expected, atol=1e-5, rtol=0)


def test_shape_changes_body_and_is_differentiable(anny_body):
    shape = anny_body.default_shape().clone()
    shape[4] = 0.9  # height
    tall = anny_body.forward(torch.zeros(1, 23, 3), shape).vertices[0, :, 2].max()
    avg = anny_body.forward(torch.zeros(1, 23, 3)).vertices[0, :, 2].max()
    assert tall > avg + 0.05
    pose = torch.zeros(1, 23, 3, requires_grad=True)
    shape = anny_body.default_shape().requires_grad_(True)
    anny_body.forward(pose + 0.1, shape).vertices.square().sum().backward()
    assert pose.grad.abs().sum() > 0 and shape.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"pose": torch.zeros(1, 22, 3)},
        {"pose": torch.zeros(23, 3)},
        {"pose": torch.zeros(2, 23, 3), "global_rotation": torch.zeros(1, 3)},
        {"pose": torch.zeros(1, 23, 3), "shape": torch.zeros(5)},
        {"pose": torch.zeros(2, 23, 3), "scale": torch.ones(3)},
    ],
)
def test_bad_shapes_give_clear_errors(anny_body, kwargs):
    with pytest.raises(AvhError, match="shape"):
        anny_body.forward(**kwargs)


def test_cache_is_pruned_to_the_compact_file(anny_body):
    files = [p.name for p in cache_dir().glob("v*/*.safetensors")]
    assert files and all(name.startswith("build_compact_model_data_") for name in files)


def test_pose_jacobian_is_the_skinnings_derivative(anny_body):
    """The exact Jacobian against central differences of the forward pass (float64), at a random pose
    and a non-default shape; its vertices are the forward pass's."""
    from avh.body.anny import AnnyBody

    body64 = AnnyBody(torch.float64)
    g = torch.Generator().manual_seed(3)
    pose = torch.randn(23, 3, generator=g, dtype=torch.float64) * 0.4
    shape = torch.linspace(0.3, 0.7, body64.shape_dim, dtype=torch.float64)
    vertices, jacobian = body64.pose_jacobian(pose, shape)
    assert jacobian.shape == (body64.n_vertices, 3, 69)
    central = central_pose_jacobian(body64, pose, shape)
    assert torch.allclose(vertices, body64.forward(pose[None], shape).vertices[0], atol=1e-10)
    assert (jacobian - central).abs().max() < 1e-6
    assert central.abs().max() > 0.5  # the test has something to compare
    with pytest.raises(AvhError, match="pose must have shape"):
        body64.pose_jacobian(pose[:5], shape)
