"""``avh capture import``: a user's scans and EasyMocap SMPL fits, made from a synthetic SMPL model whose
posed meshes are the scans, so the imported fits must reproduce them."""

import numpy as np
import pytest
import roma
import torch
from typer.testing import CliRunner

from avh.body.motion import Motion, write_easymocap
from avh.body.retarget import Y_UP_TO_Z_UP, retarget_pose
from avh.body.smpl import SMPLBody
from avh.capture.ingest import ImportConfig, frame_number
from avh.capture.ingest import run as import_capture
from avh.capture.layout import read_capture
from avh.cli import app
from avh.errors import AvhError
from avh.geometry.meshio import load_scan, obj_faces_text, obj_uv_text, write_obj
from avh.storage import write_png
from body.synthetic_smpl import write_files

FRAMES = [10, 11, 13]


@pytest.fixture(scope="module")
def smpl(tmp_path_factory):
    files = write_files(tmp_path_factory.mktemp("smpl"))
    return SMPLBody(files.npz, files.uv_obj), files


def _motion(world: np.ndarray | None = None) -> Motion:
    """Three poses placed in a world that ``world`` rotates (EasyMocap's origin convention)."""
    world = np.eye(3) if world is None else world
    g = np.random.default_rng(0)
    rh = g.normal(0, 0.3, (3, 3))
    th = g.normal(0, 0.5, (3, 3))
    rh = roma.rotmat_to_rotvec(torch.as_tensor(world) @ roma.rotvec_to_rotmat(torch.as_tensor(rh))).numpy()
    return Motion(
        poses=g.normal(0, 0.2, (3, 23, 3)),
        global_rotation=rh,
        translation=th @ world.T,
        betas=g.normal(0, 0.5, 10),
        fps=30.0,
        rotation_center="origin",
    )


def _user_capture(root, body: SMPLBody, motion: Motion, extra_scan: bool = False):
    """Scans ``take_00NN.obj`` (the posed SMPL mesh, textured) and EasyMocap fits ``0000NN.json``."""
    scans, fits = root / "scans", root / "fits"
    scans.mkdir(parents=True)
    out = body.forward(
        torch.as_tensor(motion.poses, dtype=torch.float32),
        torch.as_tensor(motion.betas_for(body.shape_dim)),
        torch.as_tensor(motion.global_rotation, dtype=torch.float32),
        torch.as_tensor(motion.translation, dtype=torch.float32),
    )
    texture = np.random.default_rng(1).integers(0, 255, (8, 8, 3), dtype=np.uint8)
    uv_text, faces_text = obj_uv_text(body.uv), obj_faces_text(body.faces, body.uv_faces)
    for k, frame in enumerate(FRAMES + ([99] if extra_scan else [])):
        write_png(scans / f"take_{frame:04d}.png", texture)
        vertices = out.vertices[min(k, 2)].numpy()
        write_obj(scans / f"take_{frame:04d}.obj", vertices, uv_text, faces_text, f"take_{frame:04d}.png")
    for frame, file in zip(FRAMES, write_easymocap(fits, motion), strict=True):
        file.rename(fits / f"{frame:06d}.json")
    return scans, fits, out


def _posed(body, fit, shape=None):
    """The body in ``fit`` (world)."""
    shape = None if shape is None else torch.as_tensor(shape, dtype=torch.float32)
    return body.forward(
        torch.as_tensor(fit.pose)[None],
        shape,
        torch.as_tensor(fit.global_rotation)[None],
        torch.as_tensor(fit.translation)[None],
    )


def test_frame_numbers_come_from_the_last_digits_of_the_name(tmp_path):
    assert frame_number(tmp_path / "cam2_take_000120") == 120
    (tmp_path / "scan-7.final.obj").write_text("")
    assert frame_number(tmp_path / "scan-7.final.obj") == 7
    with pytest.raises(AvhError, match="no frame number"):
        frame_number(tmp_path / "scan")


def test_smpl_import_keeps_the_fits_that_reproduce_the_scans(smpl, tmp_path):
    body, _ = smpl
    motion = _motion()
    scans, fits, _ = _user_capture(tmp_path / "user", body, motion, extra_scan=True)
    summary = import_capture(
        ImportConfig(scans, fits, tmp_path / "cap", body_model="smpl", world_up="y"), body=body
    )
    assert summary.frames == FRAMES and summary.scans_without_fit == [99]
    capture = read_capture(tmp_path / "cap")
    assert capture.frames == FRAMES and capture.body_model == "smpl" and capture.fps == 25.0
    np.testing.assert_allclose(capture.shape, motion.betas_for(body.shape_dim), atol=1e-6)
    for frame in FRAMES:
        fit = capture.fits[frame]
        posed = body.forward(
            torch.as_tensor(fit.pose)[None],
            torch.as_tensor(capture.shape, dtype=torch.float32),
            torch.as_tensor(fit.global_rotation)[None],
            torch.as_tensor(fit.translation)[None],
        )
        scan = load_scan(capture.scans[frame])
        np.testing.assert_allclose(posed.vertices[0].numpy(), scan.vertices, atol=2e-5)
        assert scan.texture.shape == (8, 8, 3)
    assert sorted(p.name for p in (tmp_path / "cap" / "fits" / "easymocap").iterdir())[0] == "000010.json"


def test_anny_import_turns_the_world_z_up_and_puts_anny_on_the_smpl_pelvis(smpl, anny_body, tmp_path):
    body, _ = smpl
    motion = _motion()
    scans, fits, posed = _user_capture(tmp_path / "user", body, motion)
    import_capture(
        ImportConfig(scans, fits, tmp_path / "cap", world_up="y", workers=2), body=anny_body, smpl=body
    )
    capture = read_capture(tmp_path / "cap")
    assert capture.body_model == "anny"
    np.testing.assert_allclose(capture.shape, anny_body.default_shape().numpy())
    c = Y_UP_TO_Z_UP.astype(np.float32)
    for k, frame in enumerate(FRAMES):
        fit = capture.fits[frame]
        np.testing.assert_allclose(
            load_scan(capture.scans[frame]).vertices, posed.vertices[k].numpy() @ c.T, atol=2e-5
        )
        np.testing.assert_allclose(fit.pose, retarget_pose(anny_body, motion.poses[k]).numpy(), atol=1e-5)
        anny = _posed(anny_body, fit)
        pelvis = anny.joints[0, anny_body.joint_names.index("pelvis")].numpy()
        np.testing.assert_allclose(pelvis, posed.joints[k, 0].numpy() @ c.T, atol=1e-4)


def test_a_z_up_world_gives_the_same_capture(smpl, anny_body, tmp_path):
    body, _ = smpl
    y_scans, y_fits, _ = _user_capture(tmp_path / "y", body, _motion())
    z_scans, z_fits, _ = _user_capture(tmp_path / "z", body, _motion(Y_UP_TO_Z_UP))  # the same, turned Z up
    import_capture(ImportConfig(y_scans, y_fits, tmp_path / "cy", world_up="y"), body=anny_body, smpl=body)
    import_capture(ImportConfig(z_scans, z_fits, tmp_path / "cz", world_up="z"), body=anny_body, smpl=body)
    y, z = read_capture(tmp_path / "cy"), read_capture(tmp_path / "cz")
    for frame in FRAMES:
        np.testing.assert_allclose(z.fits[frame].translation, y.fits[frame].translation, atol=1e-5)
        np.testing.assert_allclose(z.fits[frame].global_rotation, y.fits[frame].global_rotation, atol=1e-5)
        np.testing.assert_allclose(
            load_scan(z.scans[frame]).vertices, load_scan(y.scans[frame]).vertices, atol=2e-5
        )


def test_a_rerun_converts_nothing_again(smpl, anny_body, tmp_path):
    body, _ = smpl
    scans, fits, _ = _user_capture(tmp_path / "user", body, _motion())
    config = ImportConfig(scans, fits, tmp_path / "cap", world_up="y")
    assert import_capture(config, body=anny_body).converted == 3
    stamp = (tmp_path / "cap" / "scans" / "000011" / "scan.obj").stat().st_mtime_ns
    assert import_capture(config, body=anny_body).converted == 0
    assert (tmp_path / "cap" / "scans" / "000011" / "scan.obj").stat().st_mtime_ns == stamp


def test_bad_input_names_the_file(smpl, anny_body, tmp_path):
    body, _ = smpl
    scans, fits, _ = _user_capture(tmp_path / "user", body, _motion())
    (fits / "000010.json").rename(fits / "000500.json")
    for name in ("000011.json", "000013.json"):
        (fits / name).unlink()
    with pytest.raises(AvhError, match="no frame number in common"):
        import_capture(ImportConfig(scans, fits, tmp_path / "a", world_up="y"), body=anny_body)
    (scans / "take_0010.obj").write_text((scans / "take_0010.obj").read_text().replace("mtllib", "# mtllib"))
    (tmp_path / "fits").mkdir()
    write_easymocap(tmp_path / "fits", _motion())[0].rename(tmp_path / "fits" / "000010.json")
    with pytest.raises(AvhError, match=r"take_0010.obj: the scan has no colour"):
        import_capture(ImportConfig(scans, tmp_path / "fits", tmp_path / "b", world_up="y"), body=anny_body)
    assert not (tmp_path / "b" / "capture.json").exists()  # an import that failed is no capture
    with pytest.raises(AvhError, match="world_up: must be one of x, y, z, -x, -y, -z"):
        import_capture(ImportConfig(scans, tmp_path / "fits", tmp_path / "c", world_up="up"), body=anny_body)
    with pytest.raises(AvhError, match=r"fits: .* looks y-up; give --world-up y"):  # EasyMocap: Z up
        import_capture(ImportConfig(scans, tmp_path / "fits", tmp_path / "c"), body=anny_body)
    (scans / "take_10.ply").write_text("")
    with pytest.raises(AvhError, match="frame 10 again"):
        import_capture(ImportConfig(scans, tmp_path / "fits", tmp_path / "d", world_up="y"), body=anny_body)


def test_cli_imports_for_smpl_with_the_users_model_files(smpl, tmp_path, monkeypatch):
    body, files = smpl
    scans, fits, _ = _user_capture(tmp_path / "user", body, _motion())
    monkeypatch.setenv("AVH_SMPL_MODEL", str(files.npz))
    monkeypatch.setenv("AVH_SMPL_UV", str(files.uv_obj))
    args = [
        "capture",
        "import",
        str(scans),
        "--fits",
        str(fits),
        "--out",
        str(tmp_path / "cap"),
        "--body-model",
        "smpl",
        "--fps",
        "50",
        "--world-up",
        "y",
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "3 frames" in result.output
    assert read_capture(tmp_path / "cap").fps == 50.0
