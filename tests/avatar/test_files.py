"""GLB and OBJ files of an avatar: read back by trimesh, by a plain GLB parser and by avh's OBJ reader."""

import json
import struct

import cv2
import numpy as np
import pytest
import trimesh

from avh.bake.maps import write_maps
from avh.body.avatar_mesh import avatar_layout, build_avatar
from avh.body.fit import FrameFit
from avh.geometry.gltf import GLTF_AXES, split_seams, write_glb
from avh.geometry.meshio import load_scan, write_textured_obj
from avh.geometry.texture import sample_map
from avh.storage import read_exr, read_png

R = 32


@pytest.fixture(scope="module")
def avatar(anny_body):
    """An avatar whose texture has a different colour in every texel: red grows downwards, green to the
    right, so a flipped or shifted v reads another colour."""
    i, j = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
    texture = np.stack([i / (R - 1), j / (R - 1), np.full_like(i, 0.5, dtype=float)], axis=-1)
    pose = np.zeros((23, 3), np.float32)
    fit = FrameFit(pose, np.array([0.0, 0.0, 0.3], np.float32), np.array([0.1, 0.2, 0.0], np.float32))
    return build_avatar(
        anny_body,
        np.full(6, 0.5, np.float32),
        fit,
        texture.astype(np.float32),
        np.zeros((R, R, 3), np.float32),
        avatar_layout(anny_body, R),
    )


def _read_glb(path):
    """(positions, uv as stored, PNG image, node) of a one-mesh GLB, read from its bytes."""
    data = path.read_bytes()
    magic, version, _ = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2
    json_length = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20 : 20 + json_length])
    binary = data[20 + json_length + 8 :]

    def accessor(index, width):
        acc = tree["accessors"][index]
        view = tree["bufferViews"][acc["bufferView"]]
        start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
        assert acc["componentType"] == 5126  # float32
        return np.frombuffer(binary, np.float32, acc["count"] * width, start).reshape(-1, width)

    primitive = tree["meshes"][0]["primitives"][0]
    texture = tree["materials"][primitive["material"]]["pbrMetallicRoughness"]["baseColorTexture"]
    view = tree["bufferViews"][tree["images"][tree["textures"][texture["index"]]["source"]]["bufferView"]]
    png = binary[view.get("byteOffset", 0) : view.get("byteOffset", 0) + view["byteLength"]]
    image = cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    attributes = primitive["attributes"]
    assert "NORMAL" in attributes
    return accessor(attributes["POSITION"], 3), accessor(attributes["TEXCOORD_0"], 2), image, tree["nodes"]


def test_glb_holds_the_avatar_in_gltf_axes_with_v_from_the_top(tmp_path, avatar):
    path = tmp_path / "a.glb"
    write_glb(path, avatar, up_axis="z")
    vertex, faces, uv = split_seams(avatar)
    assert len(vertex) > len(avatar.vertices)  # split at the seams
    positions, stored_uv, image, nodes = _read_glb(path)
    assert all("matrix" not in n and "rotation" not in n for n in nodes)
    np.testing.assert_allclose(positions, avatar.vertices[vertex] @ GLTF_AXES["z"].T, atol=1e-6)
    assert np.ptp(positions[:, 1]) > 1.4  # a standing person is tall along glTF's Y
    np.testing.assert_array_equal(image, avatar.texture)
    np.testing.assert_allclose(stored_uv[:, 0], uv[:, 0], atol=1e-6)
    np.testing.assert_allclose(stored_uv[:, 1], 1 - uv[:, 1], atol=1e-6)
    # glTF's v runs down from the image's top (ours up from its bottom): read its way, the stored UVs
    # find the colours ours do
    from_top = np.stack([stored_uv[:, 0], 1 - stored_uv[:, 1]], axis=1)
    np.testing.assert_allclose(sample_map(image, from_top), sample_map(avatar.texture, uv), atol=1e-3)
    assert np.ptp(sample_map(avatar.texture, uv)[:, 0]) > 200  # colours vary with v

    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.vertices) == len(vertex) and len(loaded.faces) == len(avatar.faces)
    loaded_texture = np.asarray(loaded.visual.material.baseColorTexture.convert("RGB"))
    assert loaded_texture.shape == (R, R, 3)
    np.testing.assert_allclose(
        sample_map(loaded_texture, np.asarray(loaded.visual.uv)), sample_map(avatar.texture, uv), atol=0.5
    )


def test_obj_files_read_back(tmp_path, avatar):
    write_textured_obj(tmp_path / "a.obj", avatar, material="avatar")
    assert {p.name for p in tmp_path.iterdir()} == {"a.obj", "a.mtl", "a.png"}
    assert "map_Kd a.png" in (tmp_path / "a.mtl").read_text()
    mesh = load_scan(tmp_path / "a.obj")
    np.testing.assert_allclose(mesh.vertices, avatar.vertices, atol=1e-5)  # the body's own axes
    np.testing.assert_array_equal(mesh.faces, avatar.faces)
    np.testing.assert_array_equal(mesh.uv_faces, avatar.uv_faces)
    np.testing.assert_allclose(mesh.uv, avatar.uv, atol=1e-6)
    np.testing.assert_array_equal(mesh.texture, avatar.texture)


def test_maps_are_written_as_a_bake_names_them(tmp_path):
    rng = np.random.default_rng(0)
    texture, displacement = rng.uniform(0, 1, (8, 8, 3)), rng.normal(0, 0.01, (8, 8, 3)).astype(np.float32)
    write_maps(tmp_path / "m", texture, displacement)
    np.testing.assert_array_equal(read_png(tmp_path / "m" / "texture.png"), np.rint(texture * 255))
    np.testing.assert_array_equal(read_exr(tmp_path / "m" / "displacement.exr"), displacement)
