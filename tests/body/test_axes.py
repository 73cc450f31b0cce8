"""A motion's world (``avh.body.axes``): the same motion in a Y-up and in a Z-up world gives the same
avatar, and a motion read in the wrong world is refused with the axis it looks like."""

import numpy as np
import pytest
import roma
import torch
from synthetic_smpl import write_files

from avh.body.axes import (
    AMASS_WORLD,
    ANNY_WORLD,
    SMPL_WORLD,
    World,
    declared_world,
    looks_up,
    world_rotation,
)
from avh.body.motion import Motion, MotionOptions, read_amass, read_motion, write_easymocap
from avh.body.retarget import Y_UP_TO_Z_UP, body_motion, feet_to_head, smpl_rest_joints
from avh.body.smpl import SMPLBody
from avh.errors import AvhError, OptionError


def _walk(frames: int = 6, seed: int = 0) -> Motion:
    """A Y-up (SMPL-native) motion: small random poses, turning about the up axis, the pelvis ~0.9 m
    high, walking along +Z."""
    rng = np.random.default_rng(seed)
    turn = np.zeros((frames, 3))
    turn[:, 1] = np.linspace(0.0, 2.0, frames)
    trans = np.stack([np.zeros(frames), np.full(frames, 0.9), np.linspace(0, 1, frames)], axis=1)
    return Motion(
        poses=rng.normal(0, 0.15, (frames, 23, 3)).astype(np.float32),
        global_rotation=turn.astype(np.float32),
        translation=trans.astype(np.float32),
        betas=None,
        fps=30.0,
        rotation_center="pelvis",
    )


def _into(motion: Motion, world: World) -> Motion:
    """The same motion with its global placement written in ``world`` instead of its own (SMPL's pelvis
    convention: the rotation about the pelvis J0, so trans' = M (trans + J0) − J0, with J0 the pelvis
    that retargeting uses)."""
    from avh.body.retarget import SMPL_MEAN_PELVIS

    m = world_rotation(motion.world, world)
    rotation = torch.as_tensor(m) @ roma.rotvec_to_rotmat(torch.as_tensor(motion.global_rotation).double())
    trans = (motion.translation + SMPL_MEAN_PELVIS) @ m.T - SMPL_MEAN_PELVIS
    return Motion(
        motion.poses,
        roma.rotmat_to_rotvec(rotation).numpy(),
        trans,
        motion.betas,
        motion.fps,
        motion.rotation_center,
        world=world,
    )


def test_world_rotations():
    np.testing.assert_allclose(world_rotation(SMPL_WORLD, ANNY_WORLD), Y_UP_TO_Z_UP)
    np.testing.assert_allclose(world_rotation(AMASS_WORLD, ANNY_WORLD), np.eye(3))
    m = world_rotation(World("-y", "-z"), World("x", "y"))
    np.testing.assert_allclose(m @ [0, -1, 0], [1, 0, 0], atol=1e-12)  # up to up
    np.testing.assert_allclose(m @ [0, 0, -1], [0, 1, 0], atol=1e-12)  # front to front
    assert np.isclose(np.linalg.det(m), 1.0)
    assert declared_world(AMASS_WORLD, None, None) == AMASS_WORLD
    assert declared_world(AMASS_WORLD, "y", None) == World("y", "z")  # AMASS's front −Y is not ⟂ Y
    assert declared_world(SMPL_WORLD, "-y", None) == World("-y", "z")  # SMPL's front +Z is ⟂ −Y: kept
    with pytest.raises(AvhError, match="perpendicular"):
        World("z", "-z")
    with pytest.raises(OptionError, match="world_up: must be one of x, y, z, -x, -y, -z"):
        MotionOptions(world_up="up")
    assert looks_up(np.array([[0.1, -0.9, 0.2], [0.0, -1.0, 0.0]])) == "-y"


def test_a_y_up_motion_turned_into_z_up_gives_the_same_avatar(anny_body):
    y_up = _walk()
    z_up = _into(y_up, AMASS_WORLD)
    assert not np.allclose(y_up.global_rotation, z_up.global_rotation)
    a, b = body_motion(y_up, anny_body), body_motion(z_up, anny_body)
    for name in ("poses", "global_rotation", "translation"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=2e-5)
    # and the reverse: a Z-up motion turned into Y-up
    back = _into(_into(y_up, AMASS_WORLD), SMPL_WORLD)
    np.testing.assert_allclose(body_motion(back, anny_body).translation, a.translation, atol=2e-5)
    # the avatar stands along anny's +Z
    rest = smpl_rest_joints(anny_body)
    assert looks_up(feet_to_head(z_up, rest)) == "z" and looks_up(feet_to_head(y_up, rest)) == "y"


def test_the_guard_names_the_axis_the_data_looks_like(anny_body, tmp_path):
    y_up = _walk()
    with pytest.raises(AvhError, match="looks y-up; give --world-up y"):
        body_motion(Motion(**{**y_up.__dict__, "world": AMASS_WORLD}), anny_body)
    z_up = _into(y_up, AMASS_WORLD)
    with pytest.raises(AvhError, match="looks z-up; give --world-up z"):
        body_motion(Motion(**{**z_up.__dict__, "world": SMPL_WORLD}), anny_body)
    upside_down = _into(y_up, World("-y", "z"))  # a camera's frame: Y down
    with pytest.raises(AvhError, match="looks -y-up"):
        body_motion(Motion(**{**upside_down.__dict__, "world": SMPL_WORLD}), anny_body)
    # through the files: AMASS is read Z up; a Y-up .npz names its file and the option
    path = tmp_path / "y_up.npz"
    poses = np.concatenate([y_up.global_rotation, y_up.poses.reshape(-1, 69)], axis=1)
    np.savez(path, poses=poses, trans=y_up.translation, mocap_framerate=30.0)
    with pytest.raises(AvhError, match=r"y_up.npz: .* looks y-up; give --world-up y"):
        body_motion(read_amass(path), anny_body)
    read = read_motion(path, MotionOptions(world_up="y"))
    assert read.world == World("y", "z")
    np.testing.assert_allclose(
        body_motion(read, anny_body).translation, body_motion(y_up, anny_body).translation
    )


def test_easymocap_is_z_up_and_a_y_up_one_is_declared(anny_body, tmp_path):
    z_up = _into(_walk(), AMASS_WORLD)
    origin = Motion(**{**z_up.__dict__, "rotation_center": "origin"})
    write_easymocap(tmp_path / "mocap", origin)
    read = read_motion(tmp_path / "mocap")
    assert read.world == World("z", "-y")
    body_motion(read, anny_body)  # stands: no error
    write_easymocap(
        tmp_path / "camera",
        _into(Motion(**{**_walk().__dict__, "rotation_center": "origin"}), World("-y", "-z")),
    )
    with pytest.raises(AvhError, match="looks -y-up; give --world-up -y"):
        body_motion(read_motion(tmp_path / "camera"), anny_body)
    body_motion(read_motion(tmp_path / "camera", MotionOptions(world_up="-y")), anny_body)


def test_an_smpl_body_gets_the_motion_in_its_own_axes(tmp_path):
    files = write_files(tmp_path)
    smpl = SMPLBody(files.npz, files.uv_obj)
    y_up = _walk(frames=3)
    y_up = Motion(**{**y_up.__dict__, "betas": np.zeros(10, np.float32)})
    m = world_rotation(SMPL_WORLD, AMASS_WORLD)
    origin = y_up.to_origin(smpl)
    rotation = torch.as_tensor(m) @ roma.rotvec_to_rotmat(torch.as_tensor(origin.global_rotation).double())
    z_up = Motion(
        origin.poses,
        roma.rotmat_to_rotvec(rotation).numpy(),
        origin.translation @ m.T,
        origin.betas,
        30.0,
        "origin",
        world=AMASS_WORLD,
    )
    a, b = body_motion(y_up, smpl), body_motion(z_up, smpl)
    np.testing.assert_allclose(a.global_rotation, b.global_rotation, atol=1e-5)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-5)
    assert a.world == b.world == SMPL_WORLD


def test_the_guard_judges_the_whole_sequence(anny_body):
    """A walk that lies down for a frame or two (a fall) still stands along its world's up axis."""
    motion = _walk(frames=6)
    rotation = motion.global_rotation.copy()
    rotation[:2] = [np.pi / 2, 0.0, 0.0]  # two of six frames lying along +Z in SMPL's Y-up world
    lying = Motion(**{**motion.__dict__, "global_rotation": rotation})
    assert looks_up(feet_to_head(lying, smpl_rest_joints(anny_body))[:2]) == "z"
    body_motion(lying, anny_body)  # no error: the sequence stands along +Y
