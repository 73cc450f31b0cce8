"""BVH motion capture (CMU, Mixamo, any rig by a joint map) → an SMPL :class:`~avh.body.motion.Motion`.

**Reading.** A small numpy parser (:func:`read_bvh`): the hierarchy (``ROOT``/``JOINT``, ``OFFSET``,
``CHANNELS``, ``End Site``), then ``Frames``, ``Frame Time`` and the channel values in one array. Each
joint's rotation is the product of its rotation channels in their written order (``Zrotation
Yrotation Xrotation``: R = Rz · Ry · Rx, degrees), its translation its position channels where it has
them, else its ``OFFSET``. It agrees with bvhio, the maintained parser on PyPI, on the joint positions
of real files (docs/design.md §5), and reads a 3,000-frame clip in a fraction of a second.

**Retargeting** onto SMPL's 24 joints (:func:`bvh_motion`), for the rest skeleton of the body the motion
will drive (:func:`avh.body.retarget.smpl_rest_joints`: the body model's own joints in SMPL's T-pose):

- *Names.* Each SMPL joint takes the file's joint of the same role: by a built-in name map (``NAME_MAPS``:
  SMPL's names, CMU's 31-joint skeleton of the common BVH conversions, Mixamo's ``mixamorig:`` rig,
  the Hips/Chest/LeftHip rig of many studio exports; namespaces such as ``mixamorig:`` are ignored), or
  by a user's JSON map (SMPL name → file name). Joints of the file without an SMPL role (fingers, end
  joints, CMU's ``LHipJoint``) are listed once in the log; their rotations still move what hangs below.
- *Rest pose.* A BVH rests in its own T-pose with its own bone directions. For each SMPL joint j, ``Q_j``
  is the smallest rotation turning the target's rest bone (j to its child) into the file's rest bone, so
  the SMPL global rotation ``G_j = B_j · Q_j`` (``B_j`` the file joint's global rotation) points each
  bone where the file points it; the pelvis aligns a whole frame (hips' left–right axis and up). The
  SMPL pose is then ``G_parentᵀ G_j``. SMPL joints the file lacks keep their parent's rotation.
- *Root.* The hips' position, scaled by the ratio of the target's leg length to the file's (hip to
  knee to ankle), is SMPL's pelvis; the motion is grounded so that in its first frame the lowest foot
  joint is as high above the floor as the target's rest foot joints are.
- *Frame rate* ``1 / Frame Time``; the world is BVH's (Y up, front +Z) unless declared otherwise.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

from avh.body.axes import BVH_WORLD, World, axis_vector
from avh.body.base import BodyModel
from avh.body.motion import Motion, MotionOptions
from avh.body.skeleton import forward_kinematics, rotation_between
from avh.body.smpl import SMPL_JOINT_NAMES as SMPL_JOINTS
from avh.body.smpl import SMPL_PARENTS, SMPLBody
from avh.errors import AvhError
from avh.storage import read_json

log = logging.getLogger("avh")

ROTATIONS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
POSITIONS = ("Xposition", "Yposition", "Zposition")


@dataclass
class BvhClip:
    """A BVH file, read: joints in file order (parents first), their rest offsets and channels, and the
    channel values of every frame."""

    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    """(J, 3) each joint's rest offset from its parent, in the file's units."""
    channels: list[list[str]]
    """Per joint its channel names, in the order of the values."""
    values: np.ndarray
    """(T, C) the frames' channel values (C: every joint's channels, in joint order)."""
    frame_time: float
    source: Path

    def local_transforms(self) -> tuple[np.ndarray, np.ndarray]:
        """Per frame each joint's local rotation (T, J, 3, 3) and translation (T, J, 3)."""
        frames = len(self.values)
        rotations = np.broadcast_to(np.eye(3), (frames, len(self.names), 3, 3)).copy()
        translations = np.broadcast_to(self.offsets, (frames, len(self.names), 3)).copy()
        column = 0
        for joint, names in enumerate(self.channels):
            block = self.values[:, column : column + len(names)]
            column += len(names)
            order = "".join(ROTATIONS[n] for n in names if n in ROTATIONS)
            if order:
                angles = block[:, [i for i, n in enumerate(names) if n in ROTATIONS]]
                rotations[:, joint] = Rotation.from_euler(order, angles, degrees=True).as_matrix()
            for axis, name in enumerate(POSITIONS):
                if name in names:
                    translations[:, joint, axis] = block[:, names.index(name)]
        return rotations, translations

    def rest_positions(self) -> np.ndarray:
        """(J, 3) each joint's position in the rest pose (every channel zero, the root at its offset)."""
        eye = np.eye(3)[None, None].repeat(len(self.names), 1)
        return forward_kinematics(self.offsets, self.parents, eye)[1][0]


def read_bvh(path: str | os.PathLike) -> BvhClip:
    """Parse a BVH file; any problem raises :class:`AvhError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise AvhError(f"{path}: motion file not found")
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise AvhError(f"{path}: cannot be read ({exc.strerror})") from None
    head, sep, tail = text.partition("MOTION")
    if not head.lstrip().startswith("HIERARCHY") or not sep:
        raise AvhError(f"{path}: not a BVH file (no HIERARCHY and MOTION sections)")
    names, parents, offsets, channels = _hierarchy(head.split()[1:], path)
    match = re.match(r"\s*Frames:\s*(\d+)\s*Frame Time:\s*(\S+)", tail)
    if match is None:
        raise AvhError(f"{path}: the MOTION section must start with 'Frames: N' and 'Frame Time: t'")
    frames, frame_time = int(match.group(1)), _number(match.group(2), path)
    if frames < 1 or not frame_time > 0:
        raise AvhError(
            f"{path}: needs at least one frame and a positive Frame Time, got {frames}, {frame_time}"
        )
    try:
        values = np.array(tail[match.end() :].split(), dtype=np.float64)
    except ValueError:
        raise AvhError(f"{path}: the frames hold a value that is not a number") from None
    width = sum(len(c) for c in channels)
    if values.size != frames * width:
        raise AvhError(
            f"{path}: {values.size} channel values for {frames} frames of {width} channels "
            f"(expected {frames * width})"
        )
    if not np.isfinite(values).all():
        raise AvhError(f"{path}: the frames contain NaN or infinite values")
    return BvhClip(
        names, parents, np.array(offsets), channels, values.reshape(frames, width), frame_time, path
    )


def _hierarchy(
    tokens: list[str], path: Path
) -> tuple[list[str], list[int], list[list[float]], list[list[str]]]:
    """Joints (names, parents, offsets, channels) from the tokens after ``HIERARCHY``."""
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []
    stack: list[int] = []  # open joints; -2 marks an End Site
    i = 0
    try:
        while i < len(tokens):
            token = tokens[i]
            if token in ("ROOT", "JOINT"):
                if (token == "ROOT") != (not names) or (stack and stack[-1] < 0):
                    raise AvhError(f"{path}: {token} {tokens[i + 1]} is misplaced in the hierarchy")
                names.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                stack.append(len(names) - 1)
                i += 3  # name, "{"
            elif token == "End":
                stack.append(-2)
                i += 3  # "Site", "{"
            elif token == "OFFSET":
                xyz = [_number(t, path) for t in tokens[i + 1 : i + 4]]
                if len(xyz) != 3:
                    raise IndexError
                if stack[-1] >= 0:
                    offsets[stack[-1]] = xyz
                i += 4
            elif token == "CHANNELS" and stack[-1] >= 0:
                count = int(tokens[i + 1])
                names_here = tokens[i + 2 : i + 2 + count]
                unknown = set(names_here) - set(ROTATIONS) - set(POSITIONS)
                if unknown or len(names_here) != count:
                    raise AvhError(f"{path}: unknown channels {sorted(unknown)} of joint {names[stack[-1]]}")
                channels[stack[-1]] = names_here
                i += 2 + count
            elif token == "}":
                stack.pop()
                i += 1
            else:
                raise AvhError(f"{path}: unexpected {token!r} in the hierarchy")
    except (IndexError, ValueError):
        raise AvhError(f"{path}: the hierarchy is cut short or malformed") from None
    if not names or stack:
        raise AvhError(f"{path}: the hierarchy has no joints or unbalanced braces")
    return names, parents, offsets, channels


def _number(token: str, path: Path) -> float:
    try:
        return float(token)
    except ValueError:
        raise AvhError(f"{path}: {token!r} is not a number") from None


def _key(name: str) -> str:
    """A joint name compared without namespace (``mixamorig:``), case, spaces or underscores."""
    return re.sub(r"[\s_.\-]", "", name.rsplit(":", 1)[-1]).lower()


NAME_MAPS: dict[str, dict[str, tuple[str, ...]]] = {
    "smpl": {j: (j,) for j in SMPL_JOINTS},
    "cmu": {
        "pelvis": ("Hips",),
        "left_hip": ("LeftUpLeg",),
        "right_hip": ("RightUpLeg",),
        "spine1": ("LowerBack",),
        "left_knee": ("LeftLeg",),
        "right_knee": ("RightLeg",),
        "spine2": ("Spine",),
        "left_ankle": ("LeftFoot",),
        "right_ankle": ("RightFoot",),
        "spine3": ("Spine1",),
        "left_foot": ("LeftToeBase",),
        "right_foot": ("RightToeBase",),
        "neck": ("Neck",),
        "left_collar": ("LeftShoulder",),
        "right_collar": ("RightShoulder",),
        "head": ("Head",),
        "left_shoulder": ("LeftArm",),
        "right_shoulder": ("RightArm",),
        "left_elbow": ("LeftForeArm",),
        "right_elbow": ("RightForeArm",),
        "left_wrist": ("LeftHand",),
        "right_wrist": ("RightHand",),
        "left_hand": ("LeftFingerBase",),
        "right_hand": ("RightFingerBase",),
    },
    "mixamo": {
        "pelvis": ("Hips",),
        "left_hip": ("LeftUpLeg",),
        "right_hip": ("RightUpLeg",),
        "spine1": ("Spine",),
        "left_knee": ("LeftLeg",),
        "right_knee": ("RightLeg",),
        "spine2": ("Spine1",),
        "left_ankle": ("LeftFoot",),
        "right_ankle": ("RightFoot",),
        "spine3": ("Spine2",),
        "left_foot": ("LeftToeBase",),
        "right_foot": ("RightToeBase",),
        "neck": ("Neck",),
        "left_collar": ("LeftShoulder",),
        "right_collar": ("RightShoulder",),
        "head": ("Head",),
        "left_shoulder": ("LeftArm",),
        "right_shoulder": ("RightArm",),
        "left_elbow": ("LeftForeArm",),
        "right_elbow": ("RightForeArm",),
        "left_wrist": ("LeftHand",),
        "right_wrist": ("RightHand",),
        "left_hand": ("LeftHandMiddle1",),
        "right_hand": ("RightHandMiddle1",),
    },
    "studio": {
        "pelvis": ("Hips", "Hip", "Pelvis"),
        "left_hip": ("LeftHip", "LHip", "LeftThigh"),
        "right_hip": ("RightHip", "RHip", "RightThigh"),
        "spine1": ("Chest", "Abdomen", "Spine"),
        "left_knee": ("LeftKnee", "LKnee", "LeftShin"),
        "right_knee": ("RightKnee", "RKnee", "RightShin"),
        "left_ankle": ("LeftAnkle", "LAnkle", "LeftFoot"),
        "right_ankle": ("RightAnkle", "RAnkle", "RightFoot"),
        "spine3": ("Chest2", "Chest3", "UpperChest"),
        "left_foot": ("LeftToe", "LeftToes", "LToe"),
        "right_foot": ("RightToe", "RightToes", "RToe"),
        "neck": ("Neck",),
        "left_collar": ("LeftCollar", "LCollar", "LeftClavicle"),
        "right_collar": ("RightCollar", "RCollar", "RightClavicle"),
        "head": ("Head",),
        "left_shoulder": ("LeftShoulder", "LShoulder", "LeftUpArm"),
        "right_shoulder": ("RightShoulder", "RShoulder", "RightUpArm"),
        "left_elbow": ("LeftElbow", "LElbow", "LeftLowArm"),
        "right_elbow": ("RightElbow", "RElbow", "RightLowArm"),
        "left_wrist": ("LeftWrist", "LWrist", "LeftHand"),
        "right_wrist": ("RightWrist", "RWrist", "RightHand"),
    },
}
"""Per rig, each SMPL joint's candidate names in a file (compared by :func:`_key`). A BVH joint's rotation
turns the bone to its child, as an SMPL joint's does: SMPL's ``left_hip`` (the thigh) is CMU's and
Mixamo's ``LeftUpLeg``; CMU's ``LHipJoint`` (pelvis to hip) has no SMPL role."""
REQUIRED = (
    "pelvis",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "neck",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
)
"""The SMPL joints a file must give (a body stands and moves its limbs); the others may be missing."""
BONE_CHILD = {
    "pelvis": ("neck",),
    "spine1": ("spine2", "spine3", "neck"),
    "spine2": ("spine3", "neck"),
    "spine3": ("neck",),
    "neck": ("head",),
    **{f"{s}_hip": (f"{s}_knee",) for s in ("left", "right")},
    **{f"{s}_knee": (f"{s}_ankle",) for s in ("left", "right")},
    **{f"{s}_ankle": (f"{s}_foot",) for s in ("left", "right")},
    **{f"{s}_collar": (f"{s}_shoulder",) for s in ("left", "right")},
    **{f"{s}_shoulder": (f"{s}_elbow",) for s in ("left", "right")},
    **{f"{s}_elbow": (f"{s}_wrist",) for s in ("left", "right")},
    **{f"{s}_wrist": (f"{s}_hand",) for s in ("left", "right")},
}
"""The joint that ends each SMPL joint's bone, for the rest-pose alignment (the first one the file has)."""


def joint_map(clip: BvhClip, user_map: Path | None = None) -> dict[str, int]:
    """SMPL joint name → index of the file's joint: ``user_map``'s (a JSON object SMPL name → file name),
    else the built-in map that finds the most joints. Raises naming the file and the missing joints."""
    keys = {_key(n): i for i, n in enumerate(clip.names)}
    if user_map is not None:
        given = read_json(user_map)
        if not isinstance(given, dict) or not all(isinstance(v, str) for v in given.values()):
            raise AvhError(
                f"{user_map}: a joint map is a JSON object of SMPL joint name → the file's joint name"
            )
        unknown = sorted(set(given) - set(SMPL_JOINTS))
        if unknown:
            raise AvhError(f"{user_map}: {unknown} are not SMPL joint names ({', '.join(SMPL_JOINTS)})")
        absent = sorted(v for v in given.values() if v not in clip.names)
        if absent:
            raise AvhError(f"{user_map}: {absent} are not joints of {clip.source}")
        found = {smpl: clip.names.index(name) for smpl, name in given.items()}
    else:
        candidates = [
            {j: keys[_key(n)] for j, names in rig.items() for n in reversed(names) if _key(n) in keys}
            for rig in NAME_MAPS.values()
        ]
        found = max(candidates, key=len)
    missing = [j for j in REQUIRED if j not in found]
    if missing:
        raise AvhError(
            f"{clip.source}: no joint for SMPL's {', '.join(missing)} (the names are not CMU's, Mixamo's or "
            "SMPL's); give --joint-map, a JSON object of SMPL joint name → this file's joint name"
        )
    return found


def _frame(up: np.ndarray, left: np.ndarray) -> np.ndarray:
    """(3, 3) an orthonormal frame, columns left, up, and their cross product, from two directions."""
    up = up / np.linalg.norm(up)
    left = left - (left @ up) * up
    left = left / np.linalg.norm(left)
    return np.stack([left, up, np.cross(left, up)], axis=1)


def rest_alignment(found: dict[str, int], source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(24, 3, 3) ``Q_j`` per SMPL joint (module docstring): ``source`` the file's rest joint positions,
    ``target`` the target's 24 rest joints (SMPL's axes). Joints the file lacks get their parent's."""

    def bone(positions: np.ndarray, j: str, index) -> np.ndarray | None:
        child = next((c for c in BONE_CHILD.get(j, ()) if c in found), None)
        return None if child is None else positions[index(child)] - positions[index(j)]

    def frame(positions: np.ndarray, index) -> np.ndarray:
        up = bone(positions, "pelvis", index)
        assert up is not None  # the neck is required
        return _frame(up, positions[index("left_hip")] - positions[index("right_hip")])

    pelvis = frame(source, found.__getitem__) @ frame(target, SMPL_JOINTS.index).T
    source = source @ pelvis  # the file's rest skeleton turned to face as the target's does
    offsets = np.empty((len(SMPL_JOINTS), 3, 3))
    offsets[0] = pelvis
    for k, joint in enumerate(SMPL_JOINTS[1:], start=1):
        if joint not in found:
            offsets[k] = offsets[SMPL_PARENTS[k]]
            continue
        ours, theirs = bone(target, joint, SMPL_JOINTS.index), bone(source, joint, found.__getitem__)
        if ours is None or theirs is None:
            offsets[k] = offsets[SMPL_PARENTS[k]]
        else:
            offsets[k] = pelvis @ rotation_between(ours, theirs)
    return offsets


def lowest_point(motion: Motion, body: BodyModel) -> float:
    """How far above the floor (the world's up coordinate 0) the lowest vertex of ``body`` is in the
    first frame of ``motion``."""
    from avh.body.retarget import body_motion

    first = body_motion(
        Motion(
            motion.poses[:1],
            motion.global_rotation[:1],
            motion.translation[:1],
            None,
            motion.fps,
            motion.rotation_center,
            motion.source,
            motion.world,
        ),
        body,
        guard=False,  # one frame may lie down; the whole sequence is guarded where it drives the body
    )
    with torch.no_grad():
        out = body.forward(
            torch.as_tensor(first.poses, dtype=torch.float32),
            None,
            torch.as_tensor(first.global_rotation, dtype=torch.float32),
            torch.as_tensor(first.translation, dtype=torch.float32),
        )
    return float(out.vertices[0, :, "xyz".index(body.up_axis)].min())


def bvh_motion(
    clip: BvhClip, body: BodyModel, user_map: Path | None = None, world: World = BVH_WORLD
) -> Motion:
    """The SMPL motion of a BVH clip for ``body``'s rest skeleton (module docstring)."""
    found = joint_map(clip, user_map)
    unused = [n for i, n in enumerate(clip.names) if i not in found.values()]
    if unused:
        log.info(
            "%s: %d joints without an SMPL role, not retargeted: %s",
            clip.source,
            len(unused),
            ", ".join(unused),
        )
    from avh.body.retarget import SMPL_MEAN_PELVIS, smpl_rest_joints

    target = smpl_rest_joints(body)
    pelvis_rest = target[0] if isinstance(body, SMPLBody) else SMPL_MEAN_PELVIS
    source = clip.rest_positions()
    align = rest_alignment(found, source, target)
    local, translations = clip.local_transforms()
    glob, positions = forward_kinematics(translations, clip.parents, local)
    smpl_global = np.empty((len(local), len(SMPL_JOINTS), 3, 3))
    for k, joint in enumerate(SMPL_JOINTS):
        if joint in found:
            smpl_global[:, k] = glob[:, found[joint]] @ align[k]
        else:
            smpl_global[:, k] = smpl_global[:, SMPL_PARENTS[k]]
    parents = np.array(SMPL_PARENTS[1:])
    poses = np.swapaxes(smpl_global[:, parents], -1, -2) @ smpl_global[:, 1:]
    scale = _leg(target, SMPL_JOINTS.index) / _leg(source, found.__getitem__)
    hips = scale * positions[:, found["pelvis"]]
    motion = Motion(
        poses=roma.rotmat_to_rotvec(torch.as_tensor(poses)).numpy().astype(np.float32),
        global_rotation=roma.rotmat_to_rotvec(torch.as_tensor(smpl_global[:, 0])).numpy().astype(np.float32),
        translation=(hips - pelvis_rest).astype(np.float32),
        betas=None,
        fps=1.0 / clip.frame_time,
        rotation_center="pelvis",
        source=clip.source,
        world=world,
    )
    up = axis_vector(world.up).astype(np.float32)
    motion.translation -= lowest_point(motion, body) * up  # grounded: the first frame stands on the floor
    return motion


def _leg(positions: np.ndarray, index) -> float:
    """Mean length of the two legs, hip to knee to ankle."""
    length = 0.0
    for side in ("left", "right"):
        hip, knee, ankle = (positions[index(f"{side}_{j}")] for j in ("hip", "knee", "ankle"))
        length += float(np.linalg.norm(knee - hip) + np.linalg.norm(ankle - knee))
    return length / 2


def read_bvh_motion(path: str | os.PathLike, body: BodyModel | None, options: MotionOptions) -> Motion:
    """A BVH file as the SMPL motion for ``body`` (:func:`bvh_motion`), in the world ``options`` declare."""
    clip = read_bvh(path)
    if body is None:
        raise AvhError(f"{path}: a BVH motion is retargeted for a body model; none was given")
    return bvh_motion(clip, body, options.joint_map, options.world(BVH_WORLD))
