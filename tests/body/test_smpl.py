import pickle

import numpy as np
import pytest
import roma
import torch
from differences import central_pose_jacobian
from synthetic_smpl import (
    N_BETAS,
    PARENTS,
    make_arrays,
    reference_lbs,
    write_files,
    write_smpl_pickle,
    write_uv_obj,
)

from avh.body import BodyModel, load_body
from avh.body.safe_pickle import load_pickle
from avh.body.smpl import SMPL_JOINT_NAMES, SMPLBody
from avh.errors import AvhError


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    return write_files(tmp_path_factory.mktemp("smpl"))


@pytest.fixture(scope="module")
def body(files):
    return SMPLBody(files.pkl, files.uv_obj)


def _random_pose(rng, batch):
    return torch.as_tensor(rng.normal(scale=0.4, size=(batch, 23, 3)), dtype=torch.float32)


def test_attributes(body, files):
    assert isinstance(body, BodyModel)
    assert body.name == "smpl" and body.up_axis == "y"
    assert body.joint_names == SMPL_JOINT_NAMES == body.smpl_names and len(body.joint_names) == 24
    assert body.pose_joints == SMPL_JOINT_NAMES[1:]
    assert body.joint_parents.tolist() == list(PARENTS)
    assert body.shape_dim == 10 and body.default_shape().shape == (10,)
    assert body.n_vertices == len(files.arrays["v_template"])
    assert body.faces.dtype == np.int64 and (body.faces == files.arrays["f"]).all()
    np.testing.assert_allclose(body.skinning_weights, files.arrays["weights"], rtol=1e-6)
    assert body.skinning_weights.dtype == np.float32
    assert body.uv.dtype == np.float32 and body.uv.shape[1] == 2
    assert body.uv_faces.dtype == np.int64 and body.uv_faces.shape == body.faces.shape
    # seams split UVs, not vertices: more UV coordinates than vertices, one UV per face corner
    assert len(body.uv) > body.n_vertices


def test_pkl_and_npz_give_the_same_model(body, files):
    npz_body = SMPLBody(files.npz, files.uv_obj)
    pose = _random_pose(np.random.default_rng(1), 2)
    betas = torch.linspace(-1, 1, 10)
    a, b = body.forward(pose, betas), npz_body.forward(pose, betas)
    torch.testing.assert_close(a.vertices, b.vertices)
    torch.testing.assert_close(a.joints, b.joints)
    assert (npz_body.uv == body.uv).all() and (npz_body.uv_faces == body.uv_faces).all()


@pytest.mark.parametrize("protocol", [0, 2, 5])
def test_smpl_style_pickle_loads_without_chumpy(tmp_path, files, protocol):
    path = tmp_path / "model.pkl"
    write_smpl_pickle(path, files.arrays, protocol=protocol)
    data = load_pickle(path)
    for key in ("v_template", "shapedirs", "J_regressor"):  # chumpy and sparse stand-ins became arrays
        assert type(data[key]) is np.ndarray
        np.testing.assert_array_equal(data[key], files.arrays[key])
    assert data["bs_style"] == "lbs"


def test_skinning_matches_numpy_reference(body, files):
    rng = np.random.default_rng(2)
    pose = _random_pose(rng, 3)
    betas = torch.as_tensor(rng.normal(size=(3, 10)), dtype=torch.float32)
    out = body.forward(pose, betas)
    for b in range(3):
        vertices, joints = reference_lbs(files.arrays, pose[b].double().numpy(), betas[b].double().numpy())
        np.testing.assert_allclose(out.vertices[b].numpy(), vertices, atol=1e-5)
        np.testing.assert_allclose(out.joints[b].numpy(), joints, atol=1e-5)


def test_skinning_matches_smplx(body, files):
    lbs = pytest.importorskip("smplx.lbs")
    rng = np.random.default_rng(3)
    pose = _random_pose(rng, 2)
    betas = torch.as_tensor(rng.normal(size=(2, 10)), dtype=torch.float32)
    a = {k: torch.as_tensor(v.astype(np.float32)) for k, v in files.arrays.items() if k != "kintree_table"}
    full_pose = torch.cat([torch.zeros(2, 1, 3), pose], dim=1).reshape(2, 72)
    vertices, joints = lbs.lbs(
        betas,
        full_pose,
        a["v_template"],
        a["shapedirs"][:, :, :10],
        a["posedirs"].reshape(-1, 207).T,
        a["J_regressor"],
        torch.as_tensor(PARENTS),
        a["weights"],
    )
    out = body.forward(pose, betas)
    torch.testing.assert_close(out.vertices, vertices, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.joints, joints, atol=1e-5, rtol=0)


def test_zero_pose_and_betas_give_the_template(body, files):
    out = body.forward(torch.zeros(1, 23, 3))
    np.testing.assert_allclose(out.vertices[0].numpy(), files.arrays["v_template"], atol=1e-6)
    rest_joints = files.arrays["J_regressor"] @ files.arrays["v_template"]
    np.testing.assert_allclose(out.joints[0].numpy(), rest_joints, atol=1e-6)


def test_global_transform_rotates_about_the_origin(body):
    rng = np.random.default_rng(4)
    pose = _random_pose(rng, 2)
    rot = torch.tensor([[0.3, -1.2, 0.5], [0.0, 2.0, 0.0]])
    trans = torch.tensor([[1.0, 2.0, 3.0], [-0.5, 0.0, 0.25]])
    scale = torch.tensor([1.0, 1.3])
    local = body.forward(pose)
    world = body.forward(pose, global_rotation=rot, translation=trans, scale=scale)
    r = roma.rotvec_to_rotmat(rot)
    for name in ("vertices", "joints"):
        rotated = torch.einsum("bij,bnj->bni", r, getattr(local, name))
        expected = scale[:, None, None] * rotated + trans[:, None]
        torch.testing.assert_close(getattr(world, name), expected, atol=1e-5, rtol=0)
    # a plain float scale is accepted too
    torch.testing.assert_close(body.forward(pose, scale=2.0).vertices, 2 * local.vertices)


def test_origin_translation_reproduces_a_rotation_about_the_pelvis(body):
    rng = np.random.default_rng(5)
    pose = _random_pose(rng, 2)
    betas = torch.as_tensor(rng.normal(size=10), dtype=torch.float32)
    root_orient = torch.tensor([[0.4, 1.0, -0.3], [-1.5, 0.2, 0.1]])
    trans = torch.tensor([[0.1, 0.2, 0.3], [2.0, -1.0, 0.5]])
    local = body.forward(pose, betas)
    pelvis = local.joints[:, :1]  # the root does not move from its shaped rest position
    native = torch.einsum("bij,bnj->bni", roma.rotvec_to_rotmat(root_orient), local.vertices - pelvis)
    native = native + pelvis + trans[:, None]
    t = body.origin_translation(betas, root_orient, trans)
    world = body.forward(pose, betas, global_rotation=root_orient, translation=t)
    torch.testing.assert_close(world.vertices, native, atol=1e-5, rtol=0)
    with pytest.raises(AvhError, match="root_orient and trans"):
        body.origin_translation(betas, root_orient[0], trans[0])


def test_gradients_flow_to_pose_shape_and_placement(body):
    pose = _random_pose(np.random.default_rng(6), 2).requires_grad_()
    betas = torch.zeros(10, requires_grad=True)
    rot = torch.zeros(2, 3, requires_grad=True)
    out = body.forward(pose, betas, global_rotation=rot, translation=torch.zeros(2, 3))
    (out.vertices.square().sum() + out.joints[:, 20].sum()).backward()
    for tensor in (pose, betas, rot):
        assert tensor.grad is not None and torch.isfinite(tensor.grad).all() and tensor.grad.abs().sum() > 0
    # every pose joint with skinned vertices below it receives a gradient
    assert (pose.grad.abs().sum(dim=(0, 2)) > 0).all()


def test_batch_shapes(body):
    for batch in (1, 4):
        out = body.forward(torch.zeros(batch, 23, 3), torch.zeros(10))
        assert out.vertices.shape == (batch, body.n_vertices, 3) and out.joints.shape == (batch, 24, 3)
        assert out.vertices.dtype == torch.float32
    per_frame = torch.randn(3, 10)
    a = body.forward(torch.zeros(3, 23, 3), per_frame).vertices
    b = torch.cat([body.forward(torch.zeros(1, 23, 3), per_frame[i]).vertices for i in range(3)])
    torch.testing.assert_close(a, b)
    with pytest.raises(AvhError, match=r"pose must have shape \(B, 23, 3\)"):
        body.forward(torch.zeros(2, 24, 3))
    with pytest.raises(AvhError, match=r"shape \(betas\) must have shape \(10,\) or \(2, 10\)"):
        body.forward(torch.zeros(2, 23, 3), torch.zeros(2, 16))
    with pytest.raises(AvhError, match="translation must have shape"):
        body.forward(torch.zeros(2, 23, 3), translation=torch.zeros(3))


def test_num_betas_and_dtype_options(files):
    wide = SMPLBody(files.npz, files.uv_obj, num_betas=N_BETAS, dtype=torch.float64)
    assert wide.shape_dim == N_BETAS
    betas = np.linspace(-1, 1, N_BETAS)
    pose = np.random.default_rng(7).normal(scale=0.4, size=(23, 3))
    out = wide.forward(torch.as_tensor(pose)[None], torch.as_tensor(betas))
    assert out.vertices.dtype == torch.float64
    vertices, _ = reference_lbs(files.arrays, pose, betas)
    np.testing.assert_allclose(out.vertices[0].numpy(), vertices, atol=1e-10)
    with pytest.raises(AvhError, match=f"num_betas must be between 1 and {N_BETAS}"):
        SMPLBody(files.npz, files.uv_obj, num_betas=N_BETAS + 1)


def test_load_body_and_environment_variables(files, monkeypatch):
    assert load_body("smpl", model_path=files.npz, uv_path=files.uv_obj).n_vertices > 0
    monkeypatch.setenv("AVH_SMPL_MODEL", str(files.pkl))
    monkeypatch.setenv("AVH_SMPL_UV", str(files.uv_obj))
    assert SMPLBody().n_vertices == len(files.arrays["v_template"])


def test_missing_files_say_what_is_needed_and_where_to_get_it(files, tmp_path, monkeypatch):
    monkeypatch.delenv("AVH_SMPL_MODEL", raising=False)
    monkeypatch.delenv("AVH_SMPL_UV", raising=False)
    with pytest.raises(AvhError) as info:
        SMPLBody(None, files.uv_obj)
    message = str(info.value)
    for needed in (
        "no SMPL model file",
        "https://smpl.is.tue.mpg.de",
        "registration",
        "--model-path",
        "AVH_SMPL_MODEL",
    ):
        assert needed in message
    with pytest.raises(AvhError, match="not found") as info:
        SMPLBody(tmp_path / "SMPL_NEUTRAL.pkl", files.uv_obj)
    assert "SMPL_NEUTRAL.pkl" in str(info.value)
    with pytest.raises(AvhError) as info:
        SMPLBody(files.npz, tmp_path / "smpl_uv.obj")
    message = str(info.value)
    for needed in ("smpl_uv.obj", "UV download", "https://smpl.is.tue.mpg.de", "--uv-path", "AVH_SMPL_UV"):
        assert needed in message
    assert "\n" not in message


def _broken_npz(tmp_path, **changes):
    arrays = make_arrays()
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    path = tmp_path / "broken.npz"
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"posedirs": None}, "missing posedirs"),
        ({"weights": np.ones((10, 24)) / 24}, r"weights has shape \(10, 24\), expected \(V, 24\)"),
        ({"posedirs": np.zeros((288, 3, 10))}, r"posedirs has shape \(288, 3, 10\), expected \(V, 3, 207\)"),
        ({"kintree_table": np.array([[-1] + [0] * 23, list(range(24))])}, "kintree_table is not SMPL's"),
        ({"f": np.array([[0, 1, 100000]])}, "vertex indices"),
        ({"v_template": np.full((288, 3), np.nan)}, "NaN"),
        ({"weights": np.full((288, 24), 0.5)}, "do not sum to 1"),
    ],
)
def test_malformed_model_files(tmp_path, files, changes, message):
    with pytest.raises(AvhError, match=message):
        SMPLBody(_broken_npz(tmp_path, **changes), files.uv_obj)


def test_unreadable_model_files(tmp_path, files):
    (tmp_path / "garbage.npz").write_bytes(b"not a zip")
    with pytest.raises(AvhError, match="garbage.npz: not a readable .npz"):
        SMPLBody(tmp_path / "garbage.npz", files.uv_obj)
    (tmp_path / "garbage.pkl").write_bytes(b"\x80\x02not a pickle")
    with pytest.raises(AvhError, match="garbage.pkl: not a readable model pickle"):
        SMPLBody(tmp_path / "garbage.pkl", files.uv_obj)
    (tmp_path / "list.pkl").write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(AvhError, match="holds a list, not a dict"):
        SMPLBody(tmp_path / "list.pkl", files.uv_obj)
    (tmp_path / "model.json").write_text("{}")
    with pytest.raises(AvhError, match=r"must be a \.pkl or an \.npz"):
        SMPLBody(tmp_path / "model.json", files.uv_obj)


class _Exploit:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


class _EvalExploit:
    def __reduce__(self):
        return eval, ("__import__('os').getcwd()",)


def test_malicious_pickle_is_refused_and_nothing_runs(tmp_path, files):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": _Exploit(marker)}, protocol=2))
    with pytest.raises(AvhError) as info:
        SMPLBody(path, files.uv_obj)
    assert "evil.pkl" in str(info.value) and "system" in str(info.value) and "refused" in str(info.value)
    assert not marker.exists()
    path.write_bytes(pickle.dumps(_EvalExploit(), protocol=0))
    with pytest.raises(AvhError, match=r"refused to load: the pickle names __builtin__\.eval"):
        load_pickle(path)


def test_reconstructor_only_builds_stand_ins(tmp_path):
    # copy_reg._reconstructor(os.system-like class, base, state) must not be a way around the allow-list
    payload = b"ccopy_reg\n_reconstructor\n(c__builtin__\nobject\nc__builtin__\nobject\nNtR."
    path = tmp_path / "reconstruct.pkl"
    path.write_bytes(payload)
    with pytest.raises(AvhError, match="not a readable model pickle"):
        load_pickle(path)


def test_uv_obj_must_match_the_model(tmp_path, files):
    arrays = files.arrays
    other = tmp_path / "other_uv.obj"
    write_uv_obj(other, arrays, faces=arrays["f"][::-1])
    with pytest.raises(AvhError, match="not the SMPL model's faces"):
        SMPLBody(files.npz, other)
    lines = files.uv_obj.read_text().splitlines()
    first_face = next(i for i, line in enumerate(lines) if line.startswith("f "))
    for bad, message in (
        ("f 1/1 2/2 3/3 4/4", "4 corners, expected triangles"),
        ("f 1 2 3", "without a texture coordinate"),
        ("f 1/1 2/2 3/99999", "texture coordinates that do not exist"),
    ):
        broken = tmp_path / "broken_uv.obj"
        broken.write_text("\n".join([*lines[:first_face], bad, *lines[first_face + 1 :]]))
        with pytest.raises(AvhError, match=message):
            SMPLBody(files.npz, broken)


def test_pose_jacobian_is_the_forward_pass_derivative(files):
    """Skinning and pose blend shapes: the exact Jacobian against central differences (float64)."""
    body64 = SMPLBody(files.pkl, files.uv_obj, dtype=torch.float64)
    pose = _random_pose(np.random.default_rng(4), 1)[0].double()
    betas = torch.linspace(-1, 1, body64.shape_dim, dtype=torch.float64)
    vertices, jacobian = body64.pose_jacobian(pose, betas)
    assert jacobian.shape == (body64.n_vertices, 3, 69)
    central = central_pose_jacobian(body64, pose, betas)
    assert torch.allclose(vertices, body64.forward(pose[None], betas).vertices[0], atol=1e-12)
    assert (jacobian - central).abs().max() < 1e-7 and central.abs().max() > 0.1
    without_blend = SMPLBody(files.pkl, files.uv_obj, dtype=torch.float64)
    without_blend._posedirs = torch.zeros_like(without_blend._posedirs)
    assert (without_blend.pose_jacobian(pose, betas)[1] - jacobian).abs().max() > 1e-4  # blend shapes count
    with pytest.raises(AvhError, match="pose must have shape"):
        body64.pose_jacobian(pose[:5], betas)
