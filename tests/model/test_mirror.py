import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from typer.testing import CliRunner

import avh.model.mirror as mirror_module
from avh.body import load_body
from avh.body.anny import SMPL_JOINTS
from avh.body.base import BodyOutput
from avh.body.fit import posed_root
from avh.cli import app
from avh.errors import AvhError
from avh.geometry.uv import texel_map
from avh.model.data import (
    MapsDataset,
    average_maps,
    downsample,
    open_dataset,
    open_frames,
    smooth_splits,
    write_dataset,
)
from avh.model.mirror import (
    body_mirror,
    lateral_axis,
    mirror_batch,
    twin_joints,
    with_mirrored,
    worth_mirroring,
)
from avh.model.train import load_model

RES = 64


@pytest.fixture(scope="module")
def anny():
    return load_body("anny")


@pytest.fixture(scope="module")
def mirror(anny):
    return body_mirror(anny, anny.default_shape(), RES)


def test_twins_swap_the_sides_and_keep_the_median_joints(anny):
    twins = twin_joints(anny)
    names = anny.pose_joints
    assert names[twins[names.index("lowerarm_l")]] == "lowerarm_r"
    assert names[twins[names.index("thigh_r")]] == "thigh_l"
    assert names[twins[names.index("spine_02")]] == "spine_02"
    assert (twins[twins] == np.arange(len(names))).all()


def test_a_mirrored_pose_poses_the_mirror_image_of_the_body(anny, mirror):
    shape = anny.default_shape()
    rest = posed_root(anny, shape, np.zeros((23, 3), np.float32))
    flip = np.array([-1.0, 1.0, 1.0], np.float32)
    assert mirror.axis == 0  # anny's left is +X
    distance, twin = cKDTree(rest).query(rest * flip)
    assert distance.max() < 1e-4  # the rest body is symmetric: each vertex has a twin
    pose = torch.from_numpy(np.random.default_rng(3).normal(0, 0.4, (1, 23, 3)).astype(np.float32))
    posed = posed_root(anny, shape, pose.numpy()[0])
    mirrored = posed_root(anny, shape, mirror.pose(pose).numpy()[0])
    error = np.linalg.norm(mirrored[twin] - posed * flip, axis=1)  # anny's skinning is nearly symmetric
    assert np.median(error) < 1e-5 and error.mean() < 5e-4 and np.percentile(error, 99) < 0.005
    asymmetry = np.linalg.norm(posed[twin] - posed * flip, axis=1)  # the pose itself is far from symmetric
    assert asymmetry.mean() > 0.05
    assert torch.equal(mirror.pose(mirror.pose(pose)), pose)


def test_each_texel_has_its_mirror_texel_and_the_mirror_of_that_is_itself(anny, mirror):
    found = mirror.found[0].flatten()
    source = mirror.source
    layout = texel_map(anny.uv, anny.uv_faces, anny.faces, anny.n_vertices, RES, anny.valid_faces).valid
    assert found.numpy().reshape(RES, RES)[layout].mean() > 0.95 and not found.numpy()[~layout.ravel()].any()
    back = source[source[found]]
    here = torch.nonzero(found)[:, 0]
    rows, cols = (back // RES - here // RES).abs(), (back % RES - here % RES).abs()
    assert ((rows <= 1) & (cols <= 1)).float().mean() > 0.97


def _performer_frame(anny, texels, rest, pose):
    """Maps of a left–right symmetric performer whose shirt carries a one-sided print: the pose changes
    texture and displacement by the skinning-weighted bend of the texel's joints; the print (on the body's
    left only) and a lateral displacement odd in x do not depend on the pose."""
    weights = texels.image(texels.sample(anny.skinning_weights[:, 1:]))
    points = texels.image(texels.sample(rest))
    bend = (weights * np.linalg.norm(pose, axis=1)).sum(-1)
    valid = texels.valid
    printed = (points[..., 0] > 0.05) & (points[..., 2] > 0.3)  # the body's left, above the hips
    texture = np.stack([0.3 + 0.2 * printed + 0.3 * bend, 0.5 - 0.2 * bend, 0.4 + 0.1 * printed], 0)
    displacement = np.stack([0.02 * bend * points[..., 0], 0.003 * bend, 0.002 * printed], 0)
    keep = valid[None].astype(np.float32)
    return texture * keep, displacement * keep, valid


def test_a_mirrored_frame_is_the_symmetric_performers_frame_in_the_mirrored_pose(anny, mirror):
    texels = texel_map(anny.uv, anny.uv_faces, anny.faces, anny.n_vertices, RES, anny.valid_faces)
    rest = posed_root(anny, anny.default_shape(), np.zeros((23, 3), np.float32))
    rng = np.random.default_rng(7)
    poses = torch.from_numpy(rng.normal(0, 0.5, (2, 23, 3)).astype(np.float32))
    poses = torch.cat([poses, mirror.pose(poses)])  # frames in mirrored pairs: a symmetric mean change
    maps = [_performer_frame(anny, texels, rest, p.numpy()) for p in poses]
    data = MapsDataset(
        poses,
        np.stack([m[0] for m in maps]),
        np.stack([m[1] for m in maps]),
        np.stack([m[2][None] for m in maps]).astype(np.float32),
        np.stack([m[2][None] for m in maps]).astype(np.float32),
        np.stack([m[2][None] for m in maps]),
    )
    mirrored = mirror_batch(data.batch([0, 1]), average_maps(data), mirror)
    assert torch.equal(mirrored["pose"], poses[2:])
    judged = mirrored["valid"][:, 0]
    assert judged.float().mean() > 0.5
    for key, scale in (("texture", 1.0), ("displacement", 1e3)):
        truth = getattr(data, key)[2:]
        error = (mirrored[key] - truth).abs().mean(1) * scale
        change = (truth - getattr(data, key)[:2]).abs().mean(1) * scale  # how far the pose moved it
        assert error[judged].mean() < 0.1 * change[judged].mean(), key
    flipped = mirrored["displacement"][:, 0] + data.displacement[2:, 0]  # the lateral component, negated
    assert (flipped.abs() < data.displacement[2:, 0].abs())[judged].float().mean() < 0.3


def test_frames_on_disk_are_mirrored_as_those_in_memory(tmp_path, anny, monkeypatch):
    monkeypatch.setattr(mirror_module, "CHUNK", 2)  # frames in memory are mirrored two at a time
    small = body_mirror(anny, anny.default_shape(), 16)
    splits = smooth_splits(4, 1, resolution=16, n_joints=23)
    splits.train.pose[1] = (splits.train.pose[1] + small.pose(splits.train.pose[1:2])[0]) / 2  # not mirrored
    write_dataset(tmp_path, splits)
    in_memory = with_mirrored(open_dataset(tmp_path).train, small)
    on_disk = with_mirrored(open_frames(tmp_path, 16)[0], small)
    assert len(in_memory) == len(on_disk) == 7
    torch.testing.assert_close(on_disk[4]["pose"], small.pose(splits.train.pose[[0]])[0])
    torch.testing.assert_close(on_disk[5]["pose"], small.pose(splits.train.pose[[2]])[0])
    for index in (0, 4, 5, 6):
        for key, value in on_disk[index].items():
            torch.testing.assert_close(in_memory[index][key], value, atol=1 / 255, rtol=0, msg=key)


def test_a_frame_is_mirrored_only_where_its_mirrored_pose_is_new(mirror):
    rng = np.random.default_rng(5)
    waving, pointing = torch.from_numpy(rng.normal(0, 0.5, (2, 1, 23, 3)).astype(np.float32))
    both_alike = (pointing + mirror.pose(pointing)) / 2  # its own mirror image
    waving_left = mirror.pose(waving) + torch.from_numpy(rng.normal(0, 0.01, (1, 23, 3)).astype(np.float32))
    poses = torch.cat([waving, waving_left, pointing, both_alike])
    ones = torch.ones(4, 1, RES, RES)
    maps = torch.rand(4, 3, RES, RES)
    data = MapsDataset(poses, maps, maps * 0.01, ones, ones, ones.bool())
    assert worth_mirroring(poses, mirror).tolist() == [2]  # the others' mirror images: near training poses
    mirrored = with_mirrored(data, mirror)
    assert len(mirrored) == 5
    torch.testing.assert_close(mirrored.pose[4:], mirror.pose(pointing))


def test_training_on_mirrored_frames_keeps_the_real_frames_mean_as_base(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, smooth_splits(4, 2, resolution=16, n_joints=23))
    index = json.loads((root / "dataset.json").read_text())
    sizes = ["--fc", "4", "--latent", "16", "--resolution", "8", "--device", "cpu", "--epochs", "1"]
    args = ["train", str(root), "--out", str(tmp_path / "run"), "--base", "mean", "--mirror", *sizes]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and "names no body model, which training on mirrored frames" in result.output
    (root / "dataset.json").write_text(json.dumps(index | {"body_model": "anny"}))
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0, result.output
    assert "with 4 mirrored frames" in result.output
    model = load_model(tmp_path / "run" / "best.pt")
    mean = average_maps(downsample(open_dataset(root).train, 8))
    torch.testing.assert_close(model.texture_base, mean.texture)
    log = (tmp_path / "run" / "log.csv").read_text()
    assert len(log.splitlines()) == 2


def test_smpl_joints_have_their_twins_across_its_lateral_axis(anny):
    """SMPL's names, and its axes (Y up, front +Z, the body's left +X): anny's rest joints turned into
    them, the body moved 0.3 m to its left."""
    smpl = SimpleNamespace(name="smpl", smpl_names=list(SMPL_JOINTS))
    twins = twin_joints(smpl)
    names = SMPL_JOINTS[1:]
    assert names[twins[names.index("left_elbow")]] == "right_elbow"
    assert names[twins[names.index("neck")]] == "neck"
    with torch.no_grad():
        x, y, z = anny.forward(torch.zeros(1, 23, 3)).joints[0, 1:].numpy().T
    axis, centre = lateral_axis(np.stack([x + 0.3, z, -y], 1), twins)
    assert axis == 0 and centre == pytest.approx(0.3, abs=1e-4)
    one_sided = SimpleNamespace(name="odd", smpl_names=["pelvis", "left_hip", "spine1"])
    with pytest.raises(AvhError, match="odd body: joint 'left_hip' has no mirror twin 'right_hip'"):
        twin_joints(one_sided)


class _Lopsided:
    """anny with its left side pushed 3 cm further left: no longer symmetric."""

    def __init__(self, body):
        self._body = body

    def __getattr__(self, name):
        return getattr(self._body, name)

    def forward(self, pose, shape=None, **kwargs):
        out = self._body.forward(pose, shape, **kwargs)
        vertices = out.vertices + 0.03 * (out.vertices[..., :1] > 0) * torch.tensor([1.0, 0.0, 0.0])
        return BodyOutput(vertices, out.joints)


def test_a_body_that_is_not_symmetric_is_refused(anny):
    with pytest.raises(AvhError, match=r"anny body: only \d+% of its texels have a mirror texel"):
        body_mirror(_Lopsided(anny), anny.default_shape(), 32)
