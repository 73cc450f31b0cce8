"""``avh export-avatar``: the skinned GLB, read back by a plain GLB parser and skinned in numpy as glTF
does, against anny's own forward pass; the ONNX against the torch model; the CLI."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import roma
import torch
import trimesh
from typer.testing import CliRunner

from avh.avatar.package import PackageConfig, run
from avh.avatar.synthesize import load_run
from avh.cli import app
from avh.errors import AvhError
from avh.geometry.gltf import split_seams
from avh.geometry.mesh import Mesh
from avh.geometry.texture import sample_map

from .conftest import SHAPE
from .gltf_reference import (
    AXES,
    gltf_skin,
    inverse_binds,
    node_worlds,
    quat_matrix,
    quaternion,
    read_glb,
    sample_gltf,
)


@pytest.fixture(scope="module", params=[4, 8])
def package(request, tmp_path_factory, anny_run):
    out = tmp_path_factory.mktemp(f"package{request.param}")
    spec = run(PackageConfig(anny_run, out, influences=request.param)).spec
    tree, accessor = read_glb(out / "body.glb")
    return out, spec, tree, accessor, request.param


@pytest.fixture(scope="module")
def skin_vertex(anny_body):
    """Index into anny's vertices of each glTF vertex: the skin split at UV seams."""
    valid = anny_body.valid_faces
    faces, uv_faces = anny_body.faces[valid], anny_body.uv_faces[valid]
    mesh = Mesh(np.zeros((anny_body.n_vertices, 3)), faces, anny_body.uv, uv_faces)
    return split_seams(mesh)[0]


def _anny(anny_body, poses):
    with torch.no_grad():
        out = anny_body.forward(torch.as_tensor(poses, dtype=torch.float32), torch.tensor(SHAPE))
    return out.vertices.numpy()


def test_rest_pose_is_anny_rest_and_binds_invert_the_skeleton(package, anny_body, skin_vertex):
    _, spec, tree, accessor, _ = package
    attributes = tree["meshes"][0]["primitives"][0]["attributes"]
    expected = _anny(anny_body, np.zeros((1, 23, 3)))[0][skin_vertex] @ AXES.T
    positions = accessor(attributes["POSITION"])
    assert np.abs(positions - expected).max() < 1e-5
    assert np.ptp(positions[:, 1]) > 1.4  # tall along glTF's Y
    assert np.abs(gltf_skin(tree, accessor, {}) - expected).max() < 1e-5
    joints = tree["skins"][0]["joints"]
    products = node_worlds(tree, {})[joints] @ inverse_binds(tree, accessor)
    np.testing.assert_allclose(products, np.broadcast_to(np.eye(4), products.shape), atol=1e-6)
    assert all("rotation" not in tree["nodes"][j] for j in joints)
    assert spec["body"]["vertices"] == len(skin_vertex)


def test_posed_skin_matches_anny(package, anny_body, skin_vertex):
    """The reference check: node rotations set as avatar.json says, glTF LBS against anny's forward."""
    _, spec, tree, accessor, influences = package
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(3, 23, 3))
    poses = directions / np.linalg.norm(directions, axis=-1, keepdims=True) * rng.uniform(0, 0.8, (3, 23, 1))
    expected = _anny(anny_body, poses)[:, skin_vertex] @ AXES.T
    errors = []
    for pose, truth in zip(poses, expected, strict=True):
        rotations = {n: quaternion(pose[j["index"]]) for j in spec["joints"] for n in j["nodes"]}
        errors.append(np.linalg.norm(gltf_skin(tree, accessor, rotations) - truth, axis=1))
    errors = np.concatenate(errors)
    mean, worst = errors.mean() * 1e3, errors.max() * 1e3
    print(f"\n{influences} influences: LBS error mean {mean:.4f} mm, max {worst:.3f} mm")
    assert np.abs(expected - expected[:1]).max() > 0.05  # the poses move the body
    if influences == 4:
        assert errors.mean() < 3e-5 and errors.max() < 4e-3
    else:
        assert errors.max() < 1e-5
    hand = next(j for j in spec["joints"] if j["smpl"] == "left_hand")
    assert hand["node_names"] == ["index_01_l", "middle_01_l", "ring_01_l", "pinky_01_l"]


def test_onnx_matches_the_torch_model_and_the_json(package, anny_run):
    out, spec, tree, _, _ = package
    onnx = spec["onnx"]
    session = ort.InferenceSession(str(out / onnx["file"]), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == [onnx["input"]["name"]]
    assert [o.name for o in session.get_outputs()] == [o["name"] for o in onnx["outputs"]]
    pose = np.random.default_rng(1).uniform(-0.5, 0.5, onnx["input"]["shape"]).astype(np.float32)
    results = session.run(None, {onnx["input"]["name"]: pose})
    model = load_run(anny_run).model.eval()
    with torch.no_grad():
        reference = model(torch.from_numpy(pose))
    for result, torch_out, entry in zip(results, reference, onnx["outputs"], strict=True):
        assert list(result.shape) == entry["shape"]
        low, high = entry["range"]
        assert low <= result.min() and result.max() <= high
        np.testing.assert_allclose(result, torch_out.numpy(), atol=1e-5, rtol=0)
    assert spec["maps"]["resolution"] == 16 and len(spec["joints"]) == 23
    assert json.loads((out / "avatar.json").read_text()) == json.loads(json.dumps(spec))
    image = tree["images"][0]
    assert image["mimeType"] == "image/png"


def test_cli_writes_the_package_and_names_a_bad_run(tmp_path, anny_run):
    result = CliRunner().invoke(
        app, ["export-avatar", str(anny_run), "--out", str(tmp_path / "p")], catch_exceptions=False
    )
    assert result.exit_code == 0, result.output
    assert {p.name for p in (tmp_path / "p").iterdir()} == {"avatar.onnx", "body.glb", "avatar.json"}
    loaded = trimesh.load(tmp_path / "p" / "body.glb", force="mesh", process=False)  # a third-party reader
    spec = json.loads((tmp_path / "p" / "avatar.json").read_text())
    assert (len(loaded.vertices), len(loaded.faces)) == (spec["body"]["vertices"], spec["body"]["faces"])
    result = CliRunner().invoke(app, ["export-avatar", str(tmp_path / "norun"), "--out", str(tmp_path / "q")])
    assert result.exit_code == 2 and result.stderr.endswith("norun: run folder not found\n"), result.stderr
    with pytest.raises(AvhError, match="influences: must be one of 4, 8, got 5"):
        run(PackageConfig(anny_run, tmp_path / "r", influences=5))


def test_frame_recipe_places_the_displaced_avatar(package, anny_body, skin_vertex):
    """avatar.json's recipe in glTF terms (skin, displacement at TEXCOORD_0 in the avatar node's space,
    the global transform on the avatar node) against avh's: s · R · (body + displacement at UV) + t."""
    _, spec, tree, accessor, _ = package
    rng = np.random.default_rng(3)
    pose = rng.uniform(-0.4, 0.4, (23, 3))
    displacement = rng.uniform(-0.05, 0.05, (16, 16, 3))  # no two texels alike: a flipped v would show
    rotvec, translation, scale = np.array([0.2, -0.1, 1.0]), np.array([0.5, -0.3, 0.1]), 1.1
    attributes = tree["meshes"][0]["primitives"][0]["attributes"]
    uv = accessor(attributes["TEXCOORD_0"]).astype(np.float64)
    rotations = {n: quaternion(pose[j["index"]]) for j in spec["joints"] for n in j["nodes"]}
    local = gltf_skin(tree, accessor, rotations) + sample_gltf(displacement, uv) @ AXES.T
    node_rotation = quat_matrix(quaternion(rotvec))
    world = scale * local @ node_rotation.T + translation[[0, 2, 1]] * [1, 1, -1]

    body = _anny(anny_body, pose[None])[0][skin_vertex]
    avh_uv = np.stack([uv[:, 0], 1 - uv[:, 1]], axis=1)
    global_rotation = roma.rotvec_to_rotmat(torch.from_numpy(rotvec)).numpy()
    expected = scale * (body + sample_map(displacement, avh_uv)) @ global_rotation.T
    np.testing.assert_allclose(world, (expected + translation) @ AXES.T, atol=5e-3)
    assert np.abs(world - (expected + translation) @ AXES.T).mean() < 1e-4


def test_a_clip_from_fits_or_an_smpl_motion_goes_into_motion_json(tmp_path, anny_run, anny_body):
    from avh.avatar.animate import motion_fits
    from avh.body.fit import FrameFit
    from avh.body.motion import Motion, MotionOptions, read_motion, write_easymocap
    from avh.capture.layout import write_fit

    fits = tmp_path / "capture" / "fits"
    rng = np.random.default_rng(5)
    for f in range(3):
        write_fit(
            fits / f"{f:06d}.json",
            FrameFit(
                rng.uniform(-0.3, 0.3, (23, 3)), rng.uniform(-1, 1, 3), rng.uniform(-1, 1, 3), 1.0 + f / 10
            ),
        )
    (tmp_path / "capture" / "capture.json").write_text(json.dumps({"fps": 30}))
    args = ["export-avatar", str(anny_run), "--out", str(tmp_path / "p"), "--motion", str(fits)]
    result = CliRunner().invoke(app, args, catch_exceptions=False)
    assert result.exit_code == 0 and "motion.json (3 frames)" in result.output, result.output
    spec = json.loads((tmp_path / "p" / "avatar.json").read_text())
    clip = json.loads((tmp_path / "p" / spec["motion"]["file"]).read_text())
    assert (spec["motion"]["fps"], spec["motion"]["frames"]) == (30, 3)
    assert (clip["format"], clip["fps"], clip["names"][-1]) == ("avh-motion 1", 30, "000002")
    written = json.loads((fits / "000002.json").read_text())
    np.testing.assert_allclose(clip["pose"][2], written["pose"], atol=1e-6)
    np.testing.assert_allclose(clip["global_rotation"][2], written["global_rotation"], atol=1e-6)
    np.testing.assert_allclose(clip["translation"][2], written["translation"], atol=1e-6)
    assert clip["scale"] == [1.0, 1.1, 1.2]

    poses = np.zeros((4, 23, 3))
    poses[:, 17, 2] = np.linspace(0.0, 1.2, 4)
    y_up = MotionOptions(world_up="y")  # SMPL's own axes; EasyMocap's default world is Z up
    write_easymocap(tmp_path / "mocap", Motion(poses, np.zeros((4, 3)), np.zeros((4, 3)), None, 30, "origin"))
    spec = run(
        PackageConfig(anny_run, tmp_path / "p", motion=tmp_path / "mocap", fps=50, motion_options=y_up)
    ).spec  # EasyMocap has none
    clip = json.loads((tmp_path / "p" / "motion.json").read_text())
    expected = motion_fits(read_motion(tmp_path / "mocap", y_up), anny_body)
    assert (spec["motion"]["fps"], clip["frames"]) == (50, 4)
    np.testing.assert_allclose(clip["pose"][3], expected["000003"].pose, atol=1e-6)  # retargeted onto anny
    run(PackageConfig(anny_run, tmp_path / "p"))  # no clip now: no stale motion.json
    assert not (tmp_path / "p" / "motion.json").exists()
    with pytest.raises(AvhError, match="fps: must be positive"):
        run(PackageConfig(anny_run, tmp_path / "q", motion=fits, fps=0))
    (tmp_path / "capture" / "capture.json").write_text(json.dumps({"fps": 0}))
    with pytest.raises(AvhError, match="frame rate must be a positive number, got 0"):
        run(PackageConfig(anny_run, tmp_path / "q", motion=fits))
    assert not (tmp_path / "q").exists()  # the clip is read first
