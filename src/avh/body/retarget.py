"""Retarget SMPL poses onto :class:`~avh.body.anny.AnnyBody`, so any SMPL motion drives the default avatar.

Three differences are bridged:

- **Axes.** SMPL is Y up, front +Z, left +X; anny is Z up, front −Y, left +X: ``C`` (+90° about X)
  maps SMPL vectors to anny's, and a rotation ``R`` becomes ``C R Cᵀ``.
- **Rest pose.** SMPL rests in a T-pose, anny in an A-pose with slightly bent elbows. For each arm
  joint, ``O_c`` is the smallest rotation that turns anny's rest bone direction into the T-pose
  direction (±X); the anny rotation of joint c with parent p is then ``D_c = O_pᵀ R_c O_c``, so that
  each anny bone points where the SMPL bone points. ``O`` is the identity for the legs and spine,
  which rest alike in both models. Angles between bones are kept: a 90° SMPL elbow is a 90° anny elbow.
- **Root.** Global rotation ``M R Cᵀ``, ``M`` the rotation from the motion's world (``Motion.world``,
  :mod:`avh.body.axes`) into anny's (``C`` for SMPL's native Y-up world, the identity for AMASS's
  Z up); translation chosen so that anny's pelvis lands where SMPL's pelvis is. SMPL's rest pelvis
  offset comes from the user's SMPL model when one is given, else from ``SMPL_MEAN_PELVIS``, an
  approximation of it (a few millimetres off per body).

:func:`body_motion` is the one way a motion reaches a body: the upright guard
(:func:`check_motion_upright`), then retargeting onto anny or, for an SMPL body, the origin convention
in SMPL's axes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import roma
import torch

from avh.body.anny import SMPL_TO_ANNY, AnnyBody
from avh.body.axes import ANNY_WORLD, SMPL_WORLD, check_upright, world_rotation
from avh.body.base import BodyModel
from avh.body.motion import Motion
from avh.body.skeleton import forward_kinematics, relative_offsets, rotation_between
from avh.body.smpl import SMPL_JOINT_NAMES as SMPL_JOINTS
from avh.body.smpl import SMPL_PARENTS, SMPLBody
from avh.errors import AvhError

Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""SMPL (Y up, front +Z) → anny (Z up, front −Y) axes: +90° about X."""

SMPL_MEAN_PELVIS = np.array([0.0, -0.22, 0.03])
"""Approximate rest pelvis of SMPL's models in their own frame (metres, Y up), used when no SMPL model is
given to compute it from the motion's betas."""

_ARM_CHAINS = {
    # SMPL joint: (anny bone whose head starts the direction, bone whose head ends it)
    "shoulder": ("upperarm", "lowerarm"),
    "elbow": ("lowerarm", "hand"),
    "wrist": ("hand", "middle_01"),
    "hand": ("middle_01", "middle_03"),
}


def rest_offsets(body: AnnyBody) -> np.ndarray:
    """(24, 3, 3) ``O_c`` per SMPL joint: anny rest direction → T-pose direction, identity off the arms."""
    heads = body.rest_bone_heads()
    offsets = np.repeat(np.eye(3)[None], len(SMPL_JOINTS), axis=0)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        suffix = side[0]
        for joint, (start, end) in _ARM_CHAINS.items():
            direction = heads[f"{end}_{suffix}"] - heads[f"{start}_{suffix}"]
            target = np.array([sign, 0.0, 0.0])
            offsets[SMPL_JOINTS.index(f"{side}_{joint}")] = rotation_between(direction, target)
    return offsets


def retarget_pose(body: AnnyBody, smpl_pose: np.ndarray | torch.Tensor) -> torch.Tensor:
    """SMPL body pose (T, 23, 3) axis-angle → AnnyBody pose (T, 23, 3)."""
    pose = torch.as_tensor(np.asarray(smpl_pose), dtype=torch.float64)
    conv = torch.as_tensor(Y_UP_TO_Z_UP)
    offsets = torch.as_tensor(rest_offsets(body))
    rot = conv @ roma.rotvec_to_rotmat(pose) @ conv.T  # (T, 23, 3, 3) in anny axes
    child = offsets[1:]
    parent = offsets[list(SMPL_PARENTS[1:])]
    anny_rot = parent.transpose(-1, -2) @ rot @ child
    return roma.rotmat_to_rotvec(anny_rot).to(body.dtype)


def retarget_motion(motion: Motion, body: AnnyBody, smpl: BodyModel | None = None) -> Motion:
    """An SMPL :class:`Motion` → the same motion for ``body`` (its root frame, ``rotation_center`` origin)."""
    pelvis_local = _smpl_rest_pelvis(motion, smpl)
    rot_smpl = roma.rotvec_to_rotmat(torch.as_tensor(motion.global_rotation, dtype=torch.float64)).numpy()
    trans = np.asarray(motion.translation, dtype=np.float64)
    if motion.rotation_center == "pelvis":  # SMPL-native: rotation about the pelvis, then trans
        pelvis_world = pelvis_local[None] + trans
    else:  # EasyMocap: rotation about the model origin, then Th
        pelvis_world = rot_smpl @ pelvis_local + trans
    world = world_rotation(motion.world, ANNY_WORLD)
    rot_anny = world @ rot_smpl @ Y_UP_TO_Z_UP.T
    anny_pelvis = body.rest_bone_heads()["pelvis"].astype(np.float64)
    translation = pelvis_world @ world.T - rot_anny @ anny_pelvis
    return Motion(
        poses=retarget_pose(body, motion.poses).numpy().astype(np.float32),
        global_rotation=roma.rotmat_to_rotvec(torch.as_tensor(rot_anny)).numpy().astype(np.float32),
        translation=translation.astype(np.float32),
        betas=None,
        fps=motion.fps,
        rotation_center="origin",
        source=motion.source,
        world=ANNY_WORLD,
    )


def smpl_rest_joints(body: BodyModel, betas: np.ndarray | None = None) -> np.ndarray:
    """(24, 3) the rest joints of ``body`` as an SMPL skeleton in SMPL's axes (Y up, front +Z), in SMPL's
    T-pose: an SMPL body's own (``betas`` its shape, default zero); anny's joints (default shape) turned
    into SMPL's axes with each arm straightened along ±X as :func:`rest_offsets` has it."""
    if isinstance(body, SMPLBody):
        shape = None if betas is None else torch.as_tensor(betas, dtype=body.dtype)
        posed = body.forward(torch.zeros(1, len(body.pose_joints), 3, dtype=body.dtype), shape).joints
        return posed[0].detach().double().numpy()
    if not isinstance(body, AnnyBody):
        raise AvhError(f"an SMPL motion drives anny or SMPL bodies, not {body.name!r}")
    heads = body.rest_bone_heads()
    joints = np.stack([heads[SMPL_TO_ANNY[name][0]] for name in SMPL_JOINTS]).astype(np.float64)
    for side in "lr":  # the hand joint sits at the middle finger's knuckle (AnnyBody)
        joints[SMPL_JOINTS.index(f"{'left' if side == 'l' else 'right'}_hand")] = heads[f"middle_01_{side}"]
    offsets = relative_offsets(joints, SMPL_PARENTS)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        for joint in ("elbow", "wrist", "hand"):
            index = SMPL_JOINTS.index(f"{side}_{joint}")
            offsets[index] = [sign * np.linalg.norm(offsets[index]), 0.0, 0.0]
    rest = forward_kinematics(offsets, SMPL_PARENTS, np.eye(3)[None, None].repeat(len(SMPL_JOINTS), 1))[1][0]
    return rest @ Y_UP_TO_Z_UP  # anny's axes → SMPL's (Cᵀ applied to each row)


def feet_to_head(motion: Motion, rest_joints: np.ndarray) -> np.ndarray:
    """(T, 3) per frame the direction from the middle of the ankles to the head, in the motion's world,
    of the SMPL skeleton ``rest_joints`` (24, 3) posed by ``motion``."""
    local = np.concatenate(
        [
            roma.rotvec_to_rotmat(torch.as_tensor(motion.global_rotation, dtype=torch.float64))[:, None],
            roma.rotvec_to_rotmat(torch.as_tensor(motion.poses, dtype=torch.float64)),
        ],
        axis=1,
    )
    positions = forward_kinematics(relative_offsets(rest_joints, SMPL_PARENTS), SMPL_PARENTS, local)[1]
    head = positions[:, SMPL_JOINTS.index("head")]
    ankles = positions[:, [SMPL_JOINTS.index("left_ankle"), SMPL_JOINTS.index("right_ankle")]].mean(axis=1)
    return head - ankles


def check_motion_upright(motion: Motion, body: BodyModel) -> None:
    """The upright guard (:func:`avh.body.axes.check_upright`) for an SMPL motion, on ``body``'s rest
    skeleton as SMPL's (:func:`smpl_rest_joints`)."""
    rest = smpl_rest_joints(body, motion.betas_for(body.shape_dim) if isinstance(body, SMPLBody) else None)
    check_upright(feet_to_head(motion, rest), motion.world, motion.source)


def check_fits_upright(fits: Motion, body: BodyModel, hint: str) -> None:
    """The upright guard for fits of ``body`` itself (its own poses, in its own axes: ``fits.world``):
    its rest joints (anny's ``local-ref`` poses chain as SMPL's do) posed by the fits."""
    if isinstance(body, AnnyBody):
        heads = body.rest_bone_heads()
        rest = np.stack([heads[SMPL_TO_ANNY[name][0]] for name in SMPL_JOINTS]).astype(np.float64)
    else:
        rest = smpl_rest_joints(body)
    check_upright(feet_to_head(fits, rest), fits.world, fits.source, hint)


def body_motion(motion: Motion, body: BodyModel, smpl: BodyModel | None = None, guard: bool = True) -> Motion:
    """An SMPL ``motion`` as fits of ``body`` in the body's own axes, after the upright guard (unless
    ``guard`` is False: a part of a sequence that the guard sees whole): retargeted onto anny (``smpl``,
    when given, places SMPL's pelvis exactly), or for an SMPL body in the origin convention
    (:meth:`Motion.to_origin`) with its world turned into SMPL's axes."""
    if guard:
        check_motion_upright(motion, smpl if smpl is not None else body)
    if isinstance(body, AnnyBody):
        return retarget_motion(motion, body, smpl)
    if not isinstance(body, SMPLBody):
        raise AvhError(f"{motion.source}: an SMPL motion drives anny or SMPL bodies, not {body.name!r}")
    motion = motion.to_origin(body)
    world = world_rotation(motion.world, SMPL_WORLD)
    rotation = torch.as_tensor(world) @ roma.rotvec_to_rotmat(
        torch.as_tensor(motion.global_rotation).double()
    )
    return replace(
        motion,
        global_rotation=roma.rotmat_to_rotvec(rotation).numpy().astype(np.float32),
        translation=(motion.translation @ world.T).astype(np.float32),
        world=SMPL_WORLD,
    )


def _smpl_rest_pelvis(motion: Motion, smpl: BodyModel | None) -> np.ndarray:
    if smpl is None:
        return SMPL_MEAN_PELVIS
    betas = torch.as_tensor(motion.betas_for(smpl.shape_dim))
    joints = smpl.forward(torch.zeros(1, len(smpl.pose_joints), 3), betas).joints
    return joints[0, 0].detach().double().numpy()
