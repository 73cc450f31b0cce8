"""Real motion files animate a run into a standing avatar: the two real BVH files of bvhtoolbox (Mixamo and a
studio rig) and a motion in AMASS's conventions (Z up, SMPL-H poses (N, 156), trans, mocap_framerate,
gender, betas; no real AMASS file is obtainable here). Each GLB's height along glTF's Y is within 5% of
the body's standing height, its lowest vertex within 5 cm of the floor of the motion's first frame."""

from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from typer.testing import CliRunner

from avh.cli import app

from .conftest import SHAPE

DATA = Path(__file__).resolve().parents[1] / "data" / "bvhtoolbox"


def _amass_walk(path: Path, frames: int = 48) -> Path:
    """Two steps in AMASS's conventions: the SMPL-H body stood up in a Z-up world (root +90° about X,
    then turning about Z), hips and knees swinging, the pelvis 0.93 m above z = 0, 120 fps."""
    t = np.linspace(0, 2 * np.pi, frames)
    poses = np.zeros((frames, 156))
    swing = 0.4 * np.sin(t)
    poses[:, 3:6] = np.stack([-swing, 0 * t, 0 * t], 1)  # left hip (joint 1) about X
    poses[:, 6:9] = np.stack([swing, 0 * t, 0 * t], 1)  # right hip
    poses[:, 12:15] = np.stack([0.5 * np.maximum(np.sin(t), 0), 0 * t, 0 * t], 1)  # left knee
    poses[:, 15:18] = np.stack([0.5 * np.maximum(-np.sin(t), 0), 0 * t, 0 * t], 1)  # right knee
    from scipy.spatial.transform import Rotation

    heading = Rotation.from_euler("z", np.linspace(0, 0.6, frames)[:, None])
    poses[:, :3] = (heading * Rotation.from_euler("x", 90, degrees=True)).as_rotvec()
    trans = np.stack([np.linspace(0, 1.2, frames), np.zeros(frames), np.full(frames, 0.93)], 1)
    np.savez(
        path,
        poses=poses,
        trans=trans,
        betas=np.zeros(16),
        gender=np.array("female"),
        mocap_framerate=np.array(120.0),
    )
    return path


def _glbs(folder: Path) -> list[np.ndarray]:
    return [trimesh.load(p, force="mesh").vertices for p in sorted(folder.glob("*.glb"))]


@pytest.mark.parametrize("name", ["test_freebvh.bvh", "test_mocapbank.bvh", "amass"])
def test_a_real_motion_animates_a_standing_avatar(name, tmp_path, anny_run, anny_body):
    motion = _amass_walk(tmp_path / "walk_poses.npz") if name == "amass" else DATA / name
    out = tmp_path / "out"
    args = ["animate", str(anny_run), "--motion", str(motion), "--every", "11", "--max-frames", "4"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    meshes = _glbs(out)
    assert len(meshes) == 4
    with torch.no_grad():
        rest = anny_body.forward(torch.zeros(1, 23, 3), torch.tensor(SHAPE)).vertices[0].numpy()
    standing = np.ptp(rest[:, 2])
    floor = meshes[0][:, 1].min()
    for vertices in meshes:
        assert abs(np.ptp(vertices[:, 1]) / standing - 1) < 0.05  # glTF's Y is up
        assert abs(vertices[:, 1].min() - floor) < 0.05
    if name != "amass":
        assert abs(floor) < 0.05  # a BVH is grounded: its first frame stands on y = 0


def test_a_bvh_clip_goes_into_an_avatar_package(tmp_path, anny_run):
    from avh.avatar.package import PackageConfig, run

    result = run(PackageConfig(anny_run, tmp_path / "pkg", motion=DATA / "test_freebvh.bvh"))
    assert result.motion_frames == 69 and result.spec["motion"]["fps"] == pytest.approx(30.0, rel=1e-4)


def test_the_sides_of_real_motions_retargeted_onto_anny(tmp_path, anny_body):
    """The sides (avh.model.sides) in SMPL's and a studio rig's conventions, retargeted as avh animate
    does: a walk swings both legs, so neither is one-sided, and its arms hang still away from anny's
    rest; the studio clip bends its left hip in a way its right one never does, and its rig has no
    middle spine joint."""
    from avh.body.motion import read_motion
    from avh.body.retarget import body_motion
    from avh.model.sides import training_sides

    def sides(path: Path):
        poses = body_motion(read_motion(path, body=anny_body), anny_body).poses
        return training_sides(poses, list(range(len(poses))), anny_body, anny_body.default_shape())

    walk = sides(_amass_walk(tmp_path / "walk.npz"))
    assert walk.one_sided == []
    assert {"upperarm_l", "upperarm_r", "lowerarm_l", "lowerarm_r"} <= set(walk.still)
    assert not {"thigh_l", "thigh_r", "calf_l", "calf_r"} & set(walk.still)
    studio = sides(DATA / "test_mocapbank.bvh")
    assert studio.one_sided[0].joint == "thigh_r" and studio.one_sided[0].twin == "thigh_l"
    assert "spine_02" in studio.still
