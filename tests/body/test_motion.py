import json

import numpy as np
import pytest
import roma
import torch
from synthetic_smpl import write_files

from avh.body.motion import Motion, read_amass, read_easymocap, read_motion, write_easymocap
from avh.body.smpl import SMPLBody
from avh.errors import AvhError


@pytest.fixture(scope="module")
def smpl(tmp_path_factory):
    files = write_files(tmp_path_factory.mktemp("smpl"))
    return SMPLBody(files.npz, files.uv_obj)


def _motion(frames=5, seed=0, center="origin", betas=True):
    rng = np.random.default_rng(seed)
    return Motion(
        poses=rng.normal(scale=0.3, size=(frames, 23, 3)).astype(np.float32),
        global_rotation=rng.normal(size=(frames, 3)).astype(np.float32),
        translation=rng.normal(size=(frames, 3)).astype(np.float32),
        betas=rng.normal(size=10).astype(np.float32) if betas else None,
        fps=25.0,
        rotation_center=center,
    )


def _assert_same_motion(a, b):
    for name in ("poses", "global_rotation", "translation", "betas"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-7)
    assert (a.fps, a.rotation_center, a.n_frames) == (b.fps, b.rotation_center, b.n_frames)


def test_easymocap_round_trip(tmp_path):
    motion = _motion()
    files = write_easymocap(tmp_path / "smpl", motion)
    assert [f.name for f in files] == [f"{i:06d}.json" for i in range(5)]
    person = json.loads(files[0].read_text())[0]
    assert person["id"] == 0 and np.shape(person["poses"]) == (1, 72) and np.shape(person["Rh"]) == (1, 3)
    assert person["poses"][0][:3] == [0, 0, 0]
    read = read_easymocap(tmp_path / "smpl", fps=25.0)
    _assert_same_motion(read, motion)
    assert read.source == tmp_path / "smpl" and read.poses.dtype == np.float32
    assert not list((tmp_path / "smpl").glob(".*"))  # atomic writes leave no temporary files
    one = read_easymocap(files[2], fps=25.0)
    assert one.n_frames == 1 and np.allclose(one.poses[0], motion.poses[2])


def test_easymocap_person_by_id(tmp_path):
    a, b = _motion(seed=1), _motion(seed=2)
    write_easymocap(tmp_path / "a", a, person_id=3)
    write_easymocap(tmp_path / "b", b, person_id=7)
    for frame in range(5):
        name = f"{frame:06d}.json"
        people = [json.loads((tmp_path / who / name).read_text())[0] for who in ("a", "b")]
        (tmp_path / "both").mkdir(exist_ok=True)
        (tmp_path / "both" / name).write_text(json.dumps(people))
    np.testing.assert_allclose(read_easymocap(tmp_path / "both").poses, a.poses, atol=1e-7)  # default: first
    np.testing.assert_allclose(read_easymocap(tmp_path / "both", person_id=7).poses, b.poses, atol=1e-7)
    with pytest.raises(AvhError, match=r"000000.json: no person with id 5 \(ids here: \[3, 7\]\)"):
        read_easymocap(tmp_path / "both", person_id=5)


def test_easymocap_smplx_body_poses(tmp_path):
    pose = np.random.default_rng(3).normal(size=66)
    pose[:3] = 0
    path = tmp_path / "frame.json"
    path.write_text(json.dumps([{"id": 0, "Rh": [0, 0, 0], "Th": [[0, 0, 0]], "poses": [pose.tolist()]}]))
    motion = read_easymocap(path)
    np.testing.assert_allclose(motion.poses[0, :21], pose[3:].reshape(21, 3), atol=1e-6)
    assert (motion.poses[0, 21:] == 0).all() and motion.betas is None and motion.fps == 30.0


@pytest.mark.parametrize(
    ("person", "message"),
    [
        ({"Th": [[0, 0, 0]], "poses": [[0] * 72]}, "has no 'Rh'"),
        ({"Rh": [[0, 0]], "Th": [[0, 0, 0]], "poses": [[0] * 72]}, r"'Rh' must have shape \(1, 3\)"),
        ({"Rh": [[0, 0, 0]], "Th": [[0, 0, 0]], "poses": [[0] * 70]}, r"'poses' must have shape \(1, 72\)"),
        ({"Rh": [[0, 0, 0]], "Th": [[0, float("nan"), 0]], "poses": [[0] * 72]}, "'Th' contains NaN"),
        ({"Rh": [[0, 0, 0]], "Th": [[0, 0, 0]], "poses": [[0.5] + [0] * 71]}, r"poses\[:, :3\]"),
        ({"Rh": [["a", 0, 0]], "Th": [[0, 0, 0]], "poses": [[0] * 72]}, "'Rh' is not numeric"),
    ],
)
def test_easymocap_errors(tmp_path, person, message):
    path = tmp_path / "000000.json"
    path.write_text(json.dumps([person]))
    with pytest.raises(AvhError, match=message) as info:
        read_easymocap(tmp_path)
    assert "000000.json" in str(info.value)


def test_easymocap_file_errors(tmp_path):
    with pytest.raises(AvhError, match="no EasyMocap .json files"):
        read_easymocap(tmp_path)
    with pytest.raises(AvhError, match="not found"):
        read_easymocap(tmp_path / "missing")
    (tmp_path / "bad.json").write_text('{"oops": ')
    with pytest.raises(AvhError, match="bad.json: not valid JSON"):
        read_easymocap(tmp_path / "bad.json")
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(AvhError, match="expected a list of people"):
        read_easymocap(tmp_path / "bad.json")
    with pytest.raises(AvhError, match=r"Motion.to_origin"):
        write_easymocap(tmp_path / "out", _motion(center="pelvis"))


def test_amass_smpl(tmp_path):
    motion = _motion(frames=4, seed=4, center="pelvis")
    poses = np.concatenate([motion.global_rotation, motion.poses.reshape(4, 69)], axis=1)
    path = tmp_path / "walk_poses.npz"
    np.savez(
        path,
        poses=poses,
        trans=motion.translation,
        betas=motion.betas,
        mocap_framerate=np.array(60.0),
        gender=np.array("neutral"),
    )
    read = read_amass(path)
    _assert_same_motion(read, Motion(**{**motion.__dict__, "fps": 60.0}))
    assert read.rotation_center == "pelvis" and read.source == path
    assert read_motion(path).n_frames == 4


def test_amass_smplh_maps_body_joints_and_zeroes_hands(tmp_path):
    rng = np.random.default_rng(5)
    poses = rng.normal(size=(3, 156))
    path = tmp_path / "smplh.npz"
    np.savez(path, poses=poses, trans=np.zeros((3, 3)), betas=rng.normal(size=16), mocap_frame_rate=120.0)
    motion = read_amass(path)
    np.testing.assert_allclose(motion.poses[:, :21], poses[:, 3:66].reshape(3, 21, 3), atol=1e-6)
    assert (motion.poses[:, 21:] == 0).all()  # SMPL's left_hand and right_hand
    np.testing.assert_allclose(motion.global_rotation, poses[:, :3], atol=1e-6)
    assert motion.betas.shape == (16,) and motion.fps == 120.0
    # SMPL-X's 165-wide poses and the root_orient / pose_body layout read the same body joints
    smplx_poses = np.concatenate([poses[:, :66], rng.normal(size=(3, 99))], axis=1)
    np.savez(path, poses=smplx_poses, trans=np.zeros((3, 3)))
    np.testing.assert_allclose(read_amass(path).poses, motion.poses)
    assert read_amass(path).fps == 30.0 and read_amass(path).betas is None  # documented defaults
    np.savez(path, root_orient=poses[:, :3], pose_body=poses[:, 3:66], trans=np.zeros((3, 3)))
    np.testing.assert_allclose(read_amass(path).poses, motion.poses)


@pytest.mark.parametrize(
    ("arrays", "message"),
    [
        ({"trans": np.zeros((2, 3))}, "missing 'poses'"),
        ({"poses": np.zeros((2, 72))}, "missing 'trans'"),
        ({"poses": np.zeros((2, 70)), "trans": np.zeros((2, 3))}, r"poses must have shape \(T, 72\)"),
        ({"poses": np.zeros((2, 72)), "trans": np.zeros((3, 3))}, r"translation must have shape \(2, 3\)"),
        ({"poses": np.full((2, 72), np.nan), "trans": np.zeros((2, 3))}, "contains NaN"),
        ({"poses": np.zeros((2, 72)), "trans": np.zeros((2, 3)), "mocap_framerate": -1.0}, "positive number"),
        ({"poses": np.zeros((0, 72)), "trans": np.zeros((0, 3))}, "no frames"),
    ],
)
def test_amass_errors(tmp_path, arrays, message):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(AvhError, match=message) as info:
        read_amass(path)
    assert "bad.npz" in str(info.value)


def test_read_motion_dispatch_and_errors(tmp_path):
    write_easymocap(tmp_path / "mocap", _motion())
    assert read_motion(tmp_path / "mocap").rotation_center == "origin"
    assert read_motion(tmp_path / "mocap" / "000001.json").n_frames == 1
    with pytest.raises(AvhError, match="not a motion"):
        read_motion(tmp_path / "walk.fbx")
    with pytest.raises(AvhError, match="walk.bvh: motion file not found"):
        read_motion(tmp_path / "walk.bvh")
    with pytest.raises(AvhError, match="missing.npz: motion file not found"):
        read_motion(tmp_path / "missing.npz")
    (tmp_path / "broken.npz").write_bytes(b"junk")
    with pytest.raises(AvhError, match="not a readable AMASS"):
        read_motion(tmp_path / "broken.npz")


def test_pelvis_motion_to_origin_gives_the_same_world_vertices(smpl, tmp_path):
    amass = _motion(frames=3, seed=6, center="pelvis")
    pose, betas = torch.as_tensor(amass.poses), torch.as_tensor(amass.betas)
    # SMPL-native: rotate the posed body about its shaped rest pelvis, then add trans
    local = smpl.forward(pose, betas)
    pelvis = local.joints[:, :1]
    rot = roma.rotvec_to_rotmat(torch.as_tensor(amass.global_rotation))
    expected = (
        torch.einsum("bij,bnj->bni", rot, local.vertices - pelvis)
        + pelvis
        + torch.as_tensor(amass.translation)[:, None]
    )
    t = smpl.origin_translation(betas, amass.global_rotation, amass.translation)
    world = smpl.forward(pose, betas, global_rotation=torch.as_tensor(amass.global_rotation), translation=t)
    torch.testing.assert_close(world.vertices, expected, atol=1e-5, rtol=0)
    origin = amass.to_origin(smpl)
    assert origin.rotation_center == "origin" and origin.to_origin(smpl) is origin
    np.testing.assert_allclose(origin.translation, t.numpy(), atol=1e-6)
    # 16 AMASS betas are cut to the body's 10
    long = Motion(**{**amass.__dict__, "betas": np.concatenate([amass.betas, np.ones(6, np.float32)])})
    np.testing.assert_allclose(long.to_origin(smpl).translation, origin.translation, atol=1e-6)
    # and written as EasyMocap (Rh/Th about the origin), it places the body the same way
    write_easymocap(tmp_path / "smpl", origin)
    mocap = read_easymocap(tmp_path / "smpl")
    placed = smpl.forward(
        torch.as_tensor(mocap.poses),
        torch.as_tensor(mocap.betas),
        global_rotation=torch.as_tensor(mocap.global_rotation),
        translation=torch.as_tensor(mocap.translation),
    )
    torch.testing.assert_close(placed.vertices, expected, atol=1e-5, rtol=0)


def test_motion_validates_its_fields():
    base = _motion().__dict__
    with pytest.raises(AvhError, match="rotation_center must be"):
        Motion(**{**base, "rotation_center": "hips"})
    with pytest.raises(AvhError, match=r"betas must have shape \(n,\)"):
        Motion(**{**base, "betas": np.zeros((2, 10))})
    with pytest.raises(AvhError, match=r"global rotation must have shape \(5, 3\)"):
        Motion(**{**base, "global_rotation": np.zeros((4, 3))})
    with pytest.raises(AvhError, match="frame rate"):
        Motion(**{**base, "fps": "fast"})


@pytest.mark.parametrize(
    ("width", "root", "body_joints"),
    [(72, True, 23), (69, False, 23), (66, True, 21), (63, False, 21), (78, True, 21), (87, True, 21)],
)
def test_easymocap_poses_of_every_smpl_family_model(tmp_path, width, root, body_joints):
    """EasyMocap writes SMPL as 72 (root zeros) or 69 values (no root: use_root_rot=False), SMPL-H/X
    bodies as 66/63 with the hands in handl/handr and the face in expression, the older smplmodel's
    SMPL-H/X as 78/87 (66 + hand PCA (+ jaw, eyes))."""
    rng = np.random.default_rng(width)
    body = rng.normal(0, 0.3, (body_joints, 3))
    poses = np.concatenate(
        [np.zeros(3 * root), body.reshape(-1), rng.normal(size=width - 3 * root - body.size)]
    )
    person = {
        "id": 2,
        "Rh": [[0.1, 0.2, 0.3]],
        "Th": [[1.0, 0.0, 0.5]],
        "poses": [poses.tolist()],
        "shapes": [[0.5] * 10],
    }
    if width in (66, 63):
        person |= {"handl": [[0.1] * 6], "handr": [[0.2] * 6], "expression": [[0.0] * 10]}
    (tmp_path / "000003.json").write_text(json.dumps([person]))
    motion = read_easymocap(tmp_path)
    np.testing.assert_allclose(motion.poses[0, :body_joints], body, atol=1e-6)
    assert (motion.poses[0, body_joints:] == 0).all()  # SMPL-H/X have no SMPL hand joints 22, 23
    np.testing.assert_allclose(motion.global_rotation[0], [0.1, 0.2, 0.3], atol=1e-7)
    assert motion.betas is not None and motion.rotation_center == "origin"


def test_easymocap_refuses_keypoints_and_other_widths(tmp_path):
    keypoints = [{"id": 0, "keypoints3d": np.zeros((25, 4)).tolist()}]
    (tmp_path / "000000.json").write_text(json.dumps(keypoints))
    with pytest.raises(AvhError, match=r"000000.json: EasyMocap keypoints3d output .* SMPL fitting output"):
        read_easymocap(tmp_path)
    person = {"id": 0, "Rh": [[0, 0, 0]], "Th": [[0, 0, 0]], "poses": [[0.0] * 70]}
    (tmp_path / "000000.json").write_text(json.dumps([person]))
    with pytest.raises(AvhError, match=r"'poses' must have shape \(1, 72\) or \(1, 69\)"):
        read_easymocap(tmp_path)
