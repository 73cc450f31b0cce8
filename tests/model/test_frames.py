"""The texels' skinned frames: rotations, the identity at rest, a joint's own rotation where it alone skins,
the body model's own posed normals; a displacement constant in the frames is held exactly by the skinned
mean maps and a skinned network's base in a new pose, not by the root frame's."""

import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from avh.errors import AvhError
from avh.model.data import MapsDataset, average_maps
from avh.model.evaluate import evaluate, mean_maps, nearest_frame
from avh.model.frames import (
    global_rotations,
    rotation_matrices,
    skinning_image,
    texel_frames,
    to_local,
    to_root,
)
from avh.model.network import AVHNet

PARENTS = [-1, 0, 1, 0]  # a root, a chain of two joints, and a second child of the root


def chain_weights(rows: int = 2, outside: int = 2) -> torch.Tensor:
    """(4, R, R), R = 4·rows + outside: ``rows`` rows of the image skinned by each joint alone in turn, the
    last ``outside`` rows by none (outside the layout)."""
    side = 4 * rows + outside
    weights = torch.zeros(4, side, side)
    for joint in range(4):
        weights[joint, rows * joint : rows * (joint + 1)] = 1.0
    return weights


def test_rotation_matrices_are_rodrigues():
    rotvec = torch.randn(50, 3) * 1.5
    expected = Rotation.from_rotvec(rotvec.double().numpy()).as_matrix()
    assert np.abs(rotation_matrices(rotvec).numpy() - expected).max() < 1e-5
    assert torch.equal(rotation_matrices(torch.zeros(2, 3)), torch.eye(3).expand(2, 3, 3))


def test_global_rotations_compose_parent_then_child():
    pose = torch.randn(2, 3, 3)
    local = rotation_matrices(pose.reshape(-1, 3)).reshape(2, 3, 3, 3)
    rotations = global_rotations(pose, PARENTS)
    assert torch.allclose(rotations[:, 0], local[:, 0])
    assert torch.allclose(rotations[:, 1], local[:, 0] @ local[:, 1], atol=1e-6)
    assert torch.allclose(rotations[:, 2], local[:, 2])  # the root's other child: its own


def test_frames_are_rotations_the_identity_at_rest_and_a_joints_own_where_it_alone_skins():
    weights = chain_weights()
    rest = texel_frames(torch.zeros(1, 3, 3), weights, PARENTS)
    assert torch.allclose(rest, torch.eye(3)[None, :, :, None, None].expand_as(rest), atol=1e-6)
    pose = torch.randn(4, 3, 3)
    frames = texel_frames(pose, weights, PARENTS)  # (B, axis, component, R, R)
    matrices = frames.permute(0, 3, 4, 2, 1)  # (B, R, R, component, axis): columns the axes
    gram = matrices.transpose(-1, -2) @ matrices
    assert torch.allclose(gram, torch.eye(3).expand_as(gram), atol=1e-5)
    assert torch.allclose(torch.linalg.det(matrices), torch.ones(4, 10, 10), atol=1e-5)
    rotations = global_rotations(pose, PARENTS)
    for joint in (1, 2, 3):
        rows = slice(2 * joint, 2 * joint + 2)
        assert torch.allclose(
            matrices[:, rows], rotations[:, joint - 1, None, None].expand_as(matrices[:, rows]), atol=1e-5
        )
    assert torch.allclose(matrices[:, :2], torch.eye(3).expand_as(matrices[:, :2]))  # the root's rows
    assert torch.allclose(
        matrices[:, -2:], torch.eye(3).expand_as(matrices[:, -2:])
    )  # outside: the root frame
    d = torch.randn(4, 3, 10, 10)
    assert torch.allclose(to_local(frames, to_root(frames, d)), d, atol=1e-5)


def test_frames_turn_the_bodys_rest_normals_into_its_posed_normals(anny_body):
    """The body model's convention (each joint's rotation about world-aligned axes relative to its parent)
    read right: posed by anny itself, each vertex's normal is its rest normal turned by its frame."""
    pose = torch.as_tensor(np.random.default_rng(0).normal(0, 0.5, (1, 23, 3)), dtype=torch.float32)
    vertices = [anny_body.forward(p).vertices[0].numpy() for p in (torch.zeros(1, 23, 3), pose)]
    rest, posed = (trimesh.Trimesh(v, anny_body.faces, process=False).vertex_normals for v in vertices)
    n = len(rest)
    side = math.isqrt(n - 1) + 1
    weights = np.zeros((side * side, anny_body.skinning_weights.shape[1]), np.float32)
    weights[:n] = anny_body.skinning_weights  # the vertices as the texels of a square image
    weights = torch.from_numpy(weights.T.reshape(-1, side, side).copy())
    frames = texel_frames(pose, weights, list(anny_body.joint_parents)).reshape(3, 3, -1)[..., :n].numpy()
    turned = np.einsum("aiv,va->vi", frames, rest)
    angle = np.degrees(np.arccos(np.clip((turned * posed).sum(1), -1, 1)))
    # exact where one bone skins, a few degrees where bones blend; child @ parent instead: median 33°
    assert np.median(angle) < 0.1 and np.percentile(angle, 75) < 5.0


def test_the_skinning_image_holds_the_bodys_weights_on_its_layout(anny_body):
    weights = skinning_image(anny_body, 32)
    assert weights.shape == (24, 32, 32) and weights.dtype == np.float32
    inside = weights.sum(0) > 0
    assert 0.3 < inside.mean() < 0.9
    assert np.allclose(weights.sum(0)[inside], 1.0, atol=1e-5)


def _standing_off(n: int, seed: int) -> tuple[MapsDataset, torch.Tensor]:
    """Frames whose displacement is the same in the texels' frames (clothes that stand off each limb by a
    fixed offset) in random poses, and that offset."""
    generator = torch.Generator().manual_seed(seed)
    pose = torch.randn(n, 3, 3, generator=generator) * 0.8
    offset = torch.randn(3, 10, 10, generator=torch.Generator().manual_seed(7)) * 0.01
    frames = texel_frames(pose, chain_weights(), PARENTS)
    displacement = to_root(frames, offset.expand(n, -1, -1, -1))
    texture = torch.rand(n, 3, 10, 10, generator=generator)
    ones = torch.ones(n, 1, 10, 10)
    return MapsDataset(pose, texture, displacement, ones, ones, ones.bool()), offset


def test_a_displacement_fixed_in_the_frames_is_held_in_new_poses_by_the_skinned_baselines():
    train, offset = _standing_off(12, seed=0)
    new, _ = _standing_off(6, seed=1)
    frames = chain_weights()

    def skinned(pose: torch.Tensor) -> torch.Tensor:
        return texel_frames(pose, frames, PARENTS)

    assert torch.allclose(average_maps(train, skinned).displacement, offset, atol=1e-6)
    for predictor in (mean_maps, nearest_frame):
        assert evaluate(predictor(train, skinned), new)["displacement_mm"] < 1e-3
        assert evaluate(predictor(train), new)["displacement_mm"] > 3.0  # the root frame's turn away


def test_a_skinned_network_carries_its_base_into_the_pose():
    weights = chain_weights(rows=4, outside=0)
    model = AVHNet(
        n_joints=3, fc=4, latent=16, resolution=16, hidden=16, base="mean", displacement_frame="skinned"
    )
    model.set_skinning(weights, torch.tensor(PARENTS))
    offset = torch.randn(3, 16, 16) * 0.01
    model.set_base(torch.rand(3, 16, 16), offset, torch.ones(1, 16, 16, dtype=torch.bool))
    model.eval()
    pose = torch.randn(2, 3, 3)
    with torch.no_grad():
        _, displacement = model(pose)  # offsets start at zero: the base, turned by the frames
        _, at_rest = model(torch.zeros(1, 3, 3))
    expected = to_root(texel_frames(pose, weights, PARENTS), offset.expand(2, -1, -1, -1))
    assert torch.allclose(displacement, expected, atol=1e-7)
    assert (displacement - offset).abs().max() > 1e-3  # turned
    assert torch.allclose(at_rest[0], offset, atol=1e-7)
    root = AVHNet(n_joints=3, fc=4, latent=16, resolution=16, hidden=16)
    with pytest.raises(AvhError, match="displacement_frame='skinned'"):
        root.set_skinning(weights, torch.tensor(PARENTS))


def test_a_skinned_networks_parents_follow_set_skinning_and_a_loaded_state():
    """The parents are read from the buffer once, not per step; a new skinning or state is read again."""
    weights, pose = chain_weights(rows=4, outside=0), torch.randn(2, 3, 3)
    models = []
    for parents in (PARENTS, [-1, 0, 0, 0]):
        model = AVHNet(n_joints=3, fc=4, latent=16, resolution=16, hidden=16, displacement_frame="skinned")
        model.set_skinning(weights, torch.tensor(parents))
        models.append(model.eval())
    chain, star = (m.frames(pose) for m in models)
    assert (
        chain - star
    ).abs().max() > 0.01  # joint 2's frame hangs from joint 1 in one, the root in the other
    models[0].set_skinning(weights, torch.tensor([-1, 0, 0, 0]))
    assert torch.equal(models[0].frames(pose), star)
    models[0].set_skinning(weights, torch.tensor(PARENTS))
    assert torch.equal(models[0].frames(pose), chain)
    models[0].load_state_dict(models[1].state_dict())
    assert torch.equal(models[0].frames(pose), star)
