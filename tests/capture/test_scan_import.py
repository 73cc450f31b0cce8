"""``avh capture import`` of scans as studios have them: millimetres and centimetres (``--units``, with
the size check naming the unit), vertex-coloured PLY without UVs, scans with no colour refused; and the
fit stage's check of a hand-made capture in the wrong unit."""

import numpy as np
import pytest

from avh.body.smpl import SMPLBody
from avh.capture.ingest import ImportConfig
from avh.capture.ingest import run as import_capture
from avh.capture.layout import read_capture
from avh.errors import AvhError
from avh.fit import stage as fit_stage
from avh.geometry.mesh import Mesh
from avh.geometry.meshio import load_scan, write_colored_ply, write_textured_obj
from body.synthetic_smpl import write_files
from capture.test_ingest import FRAMES, _motion, _user_capture


@pytest.fixture(scope="module")
def smpl(tmp_path_factory):
    files = write_files(tmp_path_factory.mktemp("smpl"))
    return SMPLBody(files.npz, files.uv_obj), files


@pytest.fixture
def user(smpl, tmp_path):
    body, _ = smpl
    scans, fits, posed = _user_capture(tmp_path / "user", body, _motion())
    return body, scans, fits, posed


def _rewrite(scans, change) -> None:
    """Every scan of a user's folder rewritten as ``change(mesh)`` gives it (OBJ in place, or a PLY)."""
    for path in sorted(scans.glob("*.obj")):
        mesh = change(load_scan(path))
        if mesh.has_texture:
            write_textured_obj(path, mesh)
        else:
            path.unlink()
            write_colored_ply(path.with_suffix(".ply"), mesh)


@pytest.mark.parametrize("units, scale", [("mm", 1000.0), ("cm", 100.0)])
def test_scans_in_mm_or_cm_import_as_metres_and_are_refused_without_units(user, tmp_path, units, scale):
    body, scans, fits, posed = user
    _rewrite(scans, lambda m: Mesh(m.vertices * scale, m.faces, m.uv, m.uv_faces, m.texture))
    name = {"mm": "millimetres", "cm": "centimetres"}[units]
    with pytest.raises(
        AvhError, match=f"take_0010.obj: the body measures .* m .*looks like {name}: --units {units}"
    ):
        import_capture(
            ImportConfig(scans, fits, tmp_path / "wrong", body_model="smpl", world_up="y"), body=body
        )
    summary = import_capture(
        ImportConfig(scans, fits, tmp_path / "cap", body_model="smpl", world_up="y", units=units), body=body
    )
    assert summary.units == units
    capture = read_capture(tmp_path / "cap")
    for k, frame in enumerate(FRAMES):
        np.testing.assert_allclose(
            load_scan(capture.scans[frame]).vertices, posed.vertices[k].numpy(), atol=2e-5
        )


def test_vertex_coloured_scans_import_as_ply_and_uncoloured_ones_are_refused(user, tmp_path):
    body, scans, fits, posed = user
    colours = np.random.default_rng(2).integers(0, 256, (len(posed.vertices[0]), 3), dtype=np.uint8)
    _rewrite(scans, lambda m: Mesh(m.vertices, m.faces, colors=colours))
    import_capture(ImportConfig(scans, fits, tmp_path / "cap", body_model="smpl", world_up="y"), body=body)
    capture = read_capture(tmp_path / "cap")
    for k, frame in enumerate(FRAMES):
        assert capture.scans[frame].name == "scan.ply"
        scan = load_scan(capture.scans[frame])
        np.testing.assert_allclose(scan.vertices, posed.vertices[k].numpy(), atol=2e-5)
        assert np.array_equal(scan.colors, colours) and not scan.has_texture
    import trimesh

    bare = scans / "take_0011.ply"
    trimesh.Trimesh(posed.vertices[1].numpy(), body.faces, process=False).export(bare)
    with pytest.raises(AvhError, match="take_0011.ply: the scan has no colour"):
        import_capture(
            ImportConfig(scans, fits, tmp_path / "bare", body_model="smpl", world_up="y"), body=body
        )


def test_fit_refuses_a_capture_whose_scans_are_in_millimetres(user, smpl, tmp_path, monkeypatch):
    body, scans, fits, _ = user
    files = smpl[1]
    monkeypatch.setenv("AVH_SMPL_MODEL", str(files.npz))
    monkeypatch.setenv("AVH_SMPL_UV", str(files.uv_obj))
    import_capture(ImportConfig(scans, fits, tmp_path / "cap", body_model="smpl", world_up="y"), body=body)
    for path in sorted((tmp_path / "cap" / "scans").glob("*/scan.obj")):  # made by hand, in mm
        mesh = load_scan(path)
        write_textured_obj(path, Mesh(mesh.vertices * 1000, mesh.faces, mesh.uv, mesh.uv_faces, mesh.texture))
    config = fit_stage.FitStageConfig(tmp_path / "cap", tmp_path / "fits")
    with pytest.raises(AvhError, match="scan.obj: the body measures .*looks like millimetres: .*--units mm"):
        fit_stage.run(config)
