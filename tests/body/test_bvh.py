"""BVH (``avh.body.bvh``): the parser against analytic cases and bvhio's joint positions on real files, the
retargeting against an SMPL motion written as BVH, and T-poses of CMU and Mixamo rigs."""

import json
from pathlib import Path

import numpy as np
import pytest
import roma
import torch
from scipy.spatial.transform import Rotation

from avh.body.bvh import bvh_motion, read_bvh
from avh.body.motion import Motion, MotionOptions, read_motion
from avh.body.retarget import SMPL_MEAN_PELVIS, body_motion, smpl_rest_joints
from avh.body.skeleton import forward_kinematics, relative_offsets
from avh.body.smpl import SMPL_JOINT_NAMES as SMPL_JOINTS
from avh.body.smpl import SMPL_PARENTS
from avh.errors import AvhError

DATA = Path(__file__).resolve().parents[1] / "data" / "bvhtoolbox"


def write_bvh(path, names, parents, offsets, rotations, root_positions, frame_time=1 / 30, ends=()):
    """A BVH file: ``rotations`` (T, J, 3, 3) local, written as Zrotation Yrotation Xrotation degrees;
    the root with three position channels; an End Site below each joint of ``ends``."""
    children = {j: [c for c, p in enumerate(parents) if p == j] for j in range(len(names))}
    lines = ["HIERARCHY"]
    written = []  # the joints in the file's order, which the channel values follow

    def joint(j, depth):
        written.append(j)
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.6f}' for v in offsets[j])}")
        channels = "Zrotation Yrotation Xrotation"
        lines.append(
            f"{pad}  CHANNELS " + ("6 Xposition Yposition Zposition " if parents[j] < 0 else "3 ") + channels
        )
        for c in children[j]:
            joint(c, depth + 1)
        if names[j] in ends:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 0.1 0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    joint(0, 0)
    euler = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_euler("ZYX", degrees=True)
    euler = euler.reshape(len(rotations), len(names), 3)
    lines += ["MOTION", f"Frames: {len(rotations)}", f"Frame Time: {frame_time:.8f}"]
    for t in range(len(rotations)):
        values = [*root_positions[t]]
        for j in written:
            values += list(euler[t, j])
        lines.append(" ".join(f"{v:.6f}" for v in values))
    Path(path).write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("a", "b"), [([1, 0, 0], [0, 0, 2]), ([0, 1, 0], [0, 1, 0]), ([0, 0, 1], [0, 0, -3])]
)
def test_rotation_between_turns_a_onto_b(a, b):
    from avh.body.skeleton import rotation_between

    r = rotation_between(np.array(a, float), np.array(b, float))
    np.testing.assert_allclose(r @ a / np.linalg.norm(a), np.array(b) / np.linalg.norm(b), atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(r), 1.0)


def test_euler_channels_multiply_in_their_written_order(tmp_path):
    for order, expected in (("Zrotation Xrotation", [1, 0, 0]), ("Xrotation Zrotation", [0, -1, 0])):
        text = f"""HIERARCHY
ROOT a
{{ OFFSET 0 0 0 CHANNELS 3 Xposition Yposition Zposition
  JOINT b
  {{ OFFSET 0 0 0 CHANNELS 2 {order}
    JOINT c {{ OFFSET 0 0 1 CHANNELS 0 }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.5
1 2 3 90 90
"""
        (tmp_path / "x.bvh").write_text(text)
        clip = read_bvh(tmp_path / "x.bvh")
        local, translations = clip.local_transforms()
        positions = forward_kinematics(translations, clip.parents, local)[1][0]
        np.testing.assert_allclose(positions[2], np.array([1, 2, 3]) + expected, atol=1e-9)
        assert clip.frame_time == 0.5


REFERENCE = [  # joint positions by bvhio 1.5.4 (readAsHierarchy, loadPose, PositionWorld)
    ("test_freebvh.bvh", 0, "mixamorig:Head", [-1.539, 157.769, 4.552]),
    ("test_freebvh.bvh", 0, "mixamorig:LeftHand", [26.458, 88.691, -2.275]),
    ("test_freebvh.bvh", 40, "mixamorig:Head", [11.728, 155.256, 75.781]),
    ("test_freebvh.bvh", 40, "mixamorig:RightToeBase", [11.221, 0.303, 110.386]),
    ("test_mocapbank.bvh", 0, "LeftWrist", [-38.266, 93.686, 248.709]),
    ("test_mocapbank.bvh", 300, "Head", [-22.522, 67.261, 253.489]),
    ("test_mocapbank.bvh", 300, "RightAnkle", [-55.917, 20.783, 215.284]),
]


@pytest.mark.parametrize(("name", "frame", "joint", "expected"), REFERENCE)
def test_real_files_match_bvhio(name, frame, joint, expected):
    clip = read_bvh(DATA / name)
    local, translations = clip.local_transforms()
    positions = forward_kinematics(translations, clip.parents, local)[1]
    np.testing.assert_allclose(positions[frame, clip.names.index(joint)], expected, atol=2e-3)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("MOTION\nFrames: 1\n", "not a BVH file"),
        (
            "HIERARCHY\nROOT a\n{ OFFSET 0 0 0 CHANNELS 1 Wrotation }\nMOTION\nFrames: 1\nFrame Time: 1\n0",
            "unknown",
        ),
        (
            "HIERARCHY\nROOT a\n{ OFFSET 0 0 0 CHANNELS 1 Xrotation }\nMOTION\nFrames: 2\nFrame Time: 1\n0",
            "1 channel",
        ),
        ("HIERARCHY\nROOT a\n{ OFFSET 0 0 0 CHANNELS 1 Xrotation }\nMOTION\nFrame Time: 1\n0", "must start"),
        ("HIERARCHY\nROOT a\n{ OFFSET 0 0 0\nMOTION\nFrames: 1\nFrame Time: 1\n0", "unbalanced"),
        ("HIERARCHY\nROOT a\n{ OFFSET 0 0", "not a BVH"),
        ("HIERARCHY\nROOT a\n{ OFFSET 0 0 }\nMOTION\nFrames: 1\nFrame Time: 1\n0", "not a number"),
    ],
)
def test_broken_files_are_refused_in_one_line(tmp_path, text, message):
    (tmp_path / "bad.bvh").write_text(text)
    with pytest.raises(AvhError, match=message) as info:
        read_bvh(tmp_path / "bad.bvh")
    assert "bad.bvh" in str(info.value) and "\n" not in str(info.value)


def _smpl_motion(frames=8, seed=1):
    rng = np.random.default_rng(seed)
    poses = rng.normal(0, 0.35, (frames, 23, 3))
    root = np.zeros((frames, 3))
    root[:, 1] = np.linspace(-1.0, 2.0, frames)
    pelvis = np.stack(
        [np.linspace(0, 1, frames), np.full(frames, 0.95), np.linspace(0, -0.5, frames)], axis=1
    )
    return poses, root, pelvis


def _angle_degrees(a, b):
    ra = roma.rotvec_to_rotmat(torch.as_tensor(a, dtype=torch.float64))
    rb = roma.rotvec_to_rotmat(torch.as_tensor(b, dtype=torch.float64))
    return np.degrees(roma.rotmat_geodesic_distance(ra, rb).numpy())


def test_an_smpl_motion_written_as_bvh_reads_back(tmp_path, anny_body):
    rest = smpl_rest_joints(anny_body)
    poses, root, pelvis = _smpl_motion()
    local = roma.rotvec_to_rotmat(torch.as_tensor(np.concatenate([root[:, None], poses], axis=1))).numpy()
    offsets = relative_offsets(rest, SMPL_PARENTS)
    for unit, scale in (("m", 1.0), ("cm", 100.0)):
        path = tmp_path / f"smpl_{unit}.bvh"
        write_bvh(path, SMPL_JOINTS, SMPL_PARENTS, offsets * scale, local, pelvis * scale, ends=("head",))
        motion = read_motion(path, body=anny_body)
        assert motion.fps == pytest.approx(30.0) and motion.rotation_center == "pelvis"
        assert _angle_degrees(motion.poses, poses).max() <= 0.5
        assert _angle_degrees(motion.global_rotation, root).max() <= 0.5
        placed = motion.translation + SMPL_MEAN_PELVIS  # the pelvis, grounded: moved along Y only
        np.testing.assert_allclose(placed[:, [0, 2]], pelvis[:, [0, 2]], atol=1e-4)
        assert np.ptp(placed[:, 1] - pelvis[:, 1]) < 1e-4


def _rig(names: dict[str, str], extra: dict[str, tuple[str, list[float]]]):
    """A rig in T-pose (Y up, front +Z, arms along ±X), in centimetres: SMPL's tree under the file's
    names (``names``: SMPL joint → file joint), with ``extra`` joints (name → (parent, offset))."""
    smpl_offsets = {
        "pelvis": [0, 95, 0],
        "left_hip": [9, -5, 0],
        "right_hip": [-9, -5, 0],
        "spine1": [0, 10, -1],
        "left_knee": [0, -42, 1],
        "right_knee": [0, -42, 1],
        "spine2": [0, 12, 0],
        "left_ankle": [0, -40, -3],
        "right_ankle": [0, -40, -3],
        "spine3": [0, 10, 1],
        "left_foot": [0, -6, 13],
        "right_foot": [0, -6, 13],
        "neck": [0, 18, -2],
        "left_collar": [6, 12, -1],
        "right_collar": [-6, 12, -1],
        "head": [0, 10, 3],
        "left_shoulder": [12, 2, 0],
        "right_shoulder": [-12, 2, 0],
        "left_elbow": [27, 0, 0],
        "right_elbow": [-27, 0, 0],
        "left_wrist": [25, 0, 0],
        "right_wrist": [-25, 0, 0],
        "left_hand": [9, 0, 0],
        "right_hand": [-9, 0, 0],
    }
    joints = [
        (names[j], -1 if p < 0 else names[SMPL_JOINTS[p]], smpl_offsets[j])
        for j, p in zip(SMPL_JOINTS, SMPL_PARENTS, strict=True)
        if j in names
    ]
    joints += [(n, parent, offset) for n, (parent, offset) in extra.items()]
    order = [n for n, _, _ in joints]
    return (
        order,
        [order.index(p) if p != -1 else -1 for _, p, _ in joints],
        np.array([o for _, _, o in joints], float),
    )


CMU = {
    "pelvis": "Hips",
    "left_hip": "LeftUpLeg",
    "right_hip": "RightUpLeg",
    "spine1": "LowerBack",
    "left_knee": "LeftLeg",
    "right_knee": "RightLeg",
    "spine2": "Spine",
    "left_ankle": "LeftFoot",
    "right_ankle": "RightFoot",
    "spine3": "Spine1",
    "left_foot": "LeftToeBase",
    "right_foot": "RightToeBase",
    "neck": "Neck",
    "left_collar": "LeftShoulder",
    "right_collar": "RightShoulder",
    "head": "Head",
    "left_shoulder": "LeftArm",
    "right_shoulder": "RightArm",
    "left_elbow": "LeftForeArm",
    "right_elbow": "RightForeArm",
    "left_wrist": "LeftHand",
    "right_wrist": "RightHand",
    "left_hand": "LeftFingerBase",
    "right_hand": "RightFingerBase",
}
MIXAMO = {
    j: f"mixamorig:{n}"
    for j, n in {
        **CMU,
        "spine1": "Spine",
        "spine2": "Spine1",
        "spine3": "Spine2",
        "left_hand": "LeftHandMiddle1",
        "right_hand": "RightHandMiddle1",
    }.items()
}


def _stands_with_level_arms(motion: Motion, body) -> None:
    fits = body_motion(motion, body)
    out = body.forward(
        torch.as_tensor(fits.poses),
        None,
        torch.as_tensor(fits.global_rotation),
        torch.as_tensor(fits.translation),
    )
    rest = body.forward(torch.zeros(1, 23, 3)).vertices[0].numpy()
    joints = {n: out.joints[0, i].numpy() for i, n in enumerate(body.joint_names)}
    for side, sign in (("l", 1), ("r", -1)):
        for start, end in (("upperarm", "lowerarm"), ("lowerarm", "hand")):
            bone = joints[f"{end}_{side}"] - joints[f"{start}_{side}"]
            np.testing.assert_allclose(bone / np.linalg.norm(bone), [sign, 0, 0], atol=0.05)
    vertices = out.vertices[0].numpy()
    assert abs(vertices[:, 2].min()) < 0.01  # grounded
    assert abs(np.ptp(vertices[:, 2]) / np.ptp(rest[:, 2]) - 1) < 0.05  # standing at full height
    assert joints["head"][2] > joints["pelvis"][2] > joints["foot_l"][2]


@pytest.mark.parametrize(
    ("names", "extra"),
    [
        (
            CMU,
            {
                "LHipJoint": ("Hips", [0, 0, 0]),
                "Neck1": ("Neck", [0, 0, 0]),
                "LThumb": ("LeftHand", [2, 0, 3]),
            },
        ),
        (MIXAMO, {"mixamorig:HeadTop_End": ("mixamorig:Head", [0, 18, 0])}),
    ],
)
def test_a_t_pose_of_cmu_or_mixamo_stands_with_level_arms(tmp_path, anny_body, names, extra, caplog):
    order, parents, offsets = _rig(names, extra)
    eye = np.broadcast_to(np.eye(3), (1, len(order), 3, 3))
    write_bvh(tmp_path / "t.bvh", order, parents, offsets, eye, offsets[:1])
    with caplog.at_level("INFO", logger="avh"):
        motion = read_motion(tmp_path / "t.bvh", body=anny_body)
    assert all(n in caplog.text for n in extra)  # the joints without an SMPL role, reported once
    assert caplog.text.count("without an SMPL role") == 1
    _stands_with_level_arms(motion, anny_body)


def test_a_rig_resting_in_an_a_pose_is_aligned_by_its_rest_bones(tmp_path, anny_body):
    """The file rests with its arms 45° down and lifts them to horizontal in its frame: level arms."""
    order, parents, offsets = _rig(MIXAMO, {})
    down = {
        "mixamorig:LeftForeArm": -1,
        "mixamorig:RightForeArm": 1,
        "mixamorig:LeftHand": -1,
        "mixamorig:RightHand": 1,
        "mixamorig:LeftHandMiddle1": -1,
        "mixamorig:RightHandMiddle1": 1,
    }
    for name, sign in down.items():
        offsets[order.index(name)] = Rotation.from_euler("z", sign * 45, degrees=True).apply(
            offsets[order.index(name)]
        )
    local = np.broadcast_to(np.eye(3), (1, len(order), 3, 3)).copy()
    for name, sign in (("mixamorig:LeftArm", 1), ("mixamorig:RightArm", -1)):
        local[0, order.index(name)] = Rotation.from_euler("z", sign * 45, degrees=True).as_matrix()
    write_bvh(tmp_path / "a.bvh", order, parents, offsets, local, offsets[:1])
    _stands_with_level_arms(read_motion(tmp_path / "a.bvh", body=anny_body), anny_body)


def test_joint_maps(tmp_path, anny_body):
    order, parents, offsets = _rig({j: f"bone{k}" for k, j in enumerate(SMPL_JOINTS)}, {})
    write_bvh(
        tmp_path / "odd.bvh", order, parents, offsets, np.broadcast_to(np.eye(3), (1, 24, 3, 3)), offsets[:1]
    )
    with pytest.raises(AvhError, match=r"odd.bvh: no joint for SMPL's pelvis, .* give --joint-map"):
        read_motion(tmp_path / "odd.bvh", body=anny_body)
    (tmp_path / "map.json").write_text(json.dumps({j: f"bone{k}" for k, j in enumerate(SMPL_JOINTS)}))
    motion = read_motion(tmp_path / "odd.bvh", MotionOptions(joint_map=tmp_path / "map.json"), anny_body)
    _stands_with_level_arms(motion, anny_body)
    (tmp_path / "map.json").write_text(json.dumps({"pelvis": "nothing"}))
    with pytest.raises(AvhError, match=r"map.json: \['nothing'\] are not joints of"):
        bvh_motion(read_bvh(tmp_path / "odd.bvh"), anny_body, tmp_path / "map.json")


@pytest.mark.parametrize("name", ["test_freebvh.bvh", "test_mocapbank.bvh"])
def test_real_files_stand_on_the_floor(name, anny_body):
    motion = read_motion(DATA / name, body=anny_body)
    assert motion.fps == pytest.approx(30.0, rel=1e-4)
    fits = body_motion(motion, anny_body)
    out = anny_body.forward(
        torch.as_tensor(fits.poses[:1]),
        None,
        torch.as_tensor(fits.global_rotation[:1]),
        torch.as_tensor(fits.translation[:1]),
    )
    rest = anny_body.forward(torch.zeros(1, 23, 3)).vertices[0].numpy()
    vertices = out.vertices[0].numpy()
    assert abs(vertices[:, 2].min()) < 0.01
    assert abs(np.ptp(vertices[:, 2]) / np.ptp(rest[:, 2]) - 1) < 0.05
