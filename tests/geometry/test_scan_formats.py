"""Scans as studios have them, on meshes made here: vertex colours without UVs (OBJ, PLY, GLB), JPEG
textures, several materials in one OBJ or GLB (each face keeps its own image), glTF with external files,
and bad files refused in one line naming the file."""

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.meshio import load_scan, write_colored_ply
from avh.geometry.texture import atlas_lookup
from avh.storage import write_png

# a 2 × 1 strip of two unit squares: the left square (x < 1) and the right one (x > 1)
VERTICES = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], np.float32)
LEFT, RIGHT = [[0, 1, 4], [0, 4, 3]], [[1, 2, 5], [1, 5, 4]]
RED, BLUE = (230, 20, 10), (15, 30, 240)


def _colour_of(mesh: Mesh) -> np.ndarray:
    """(F, 3) the texture's colour at each face's centroid (its corners' mean UV)."""
    assert mesh.has_texture
    uv = mesh.uv[mesh.uv_faces].mean(axis=1)
    return atlas_lookup(mesh.texture, mesh.uv, mesh.uv_faces, uv).astype(int)


def _left(mesh: Mesh) -> np.ndarray:
    return mesh.vertices[mesh.faces].mean(axis=1)[:, 0] < 1


def test_obj_vertex_colours_without_uvs(tmp_path):
    colours = np.random.default_rng(0).integers(0, 256, (6, 3))
    for scale, name in ((1 / 255, "unit.obj"), (1, "bytes.obj")):
        lines = [
            f"v {x} {y} {z} {r * scale:.6f} {g * scale:.6f} {b * scale:.6f}"
            for (x, y, z), (r, g, b) in zip(VERTICES, colours, strict=True)
        ]
        (tmp_path / name).write_text("\n".join(lines) + "\nf 1 2 5\nf 1 5 4\nf 2 3 6\nf 2 6 5\n")
        mesh = load_scan(tmp_path / name)
        assert not mesh.has_texture and np.array_equal(mesh.colors, colours), name
        np.testing.assert_allclose(mesh.vertices, VERTICES)


def test_ply_vertex_colours_round_trip_and_from_trimesh(tmp_path):
    colours = np.random.default_rng(1).integers(0, 256, (6, 3), dtype=np.uint8)
    faces = np.array(LEFT + RIGHT)
    write_colored_ply(tmp_path / "ours.ply", Mesh(VERTICES, faces, colors=colours))
    trimesh.Trimesh(VERTICES, faces, vertex_colors=colours, process=False).export(
        tmp_path / "ascii.ply", encoding="ascii"
    )
    trimesh.Trimesh(VERTICES, faces, vertex_colors=colours, process=False).export(tmp_path / "colour.glb")
    for name in ("ours.ply", "ascii.ply", "colour.glb"):
        mesh = load_scan(tmp_path / name)
        np.testing.assert_allclose(mesh.vertices, VERTICES, err_msg=name)
        assert np.array_equal(mesh.faces, faces) and np.array_equal(mesh.colors, colours), name


def _two_material_obj(tmp_path, right_image: str | None) -> None:
    """The strip with two materials: the left square's image is red (PNG), the right's blue (``right_image``
    JPEG/PNG, or only ``Kd``); both with the same UVs, written as quads."""
    write_png(tmp_path / "red.png", np.full((16, 16, 3), RED, np.uint8))
    right = f"map_Kd {right_image}\n" if right_image else ""
    if right_image:
        Image.fromarray(np.full((8, 12, 3), BLUE, np.uint8)).save(tmp_path / right_image, quality=95)
    (tmp_path / "m.mtl").write_text(
        "newmtl left\nKd 1 1 1\nmap_Kd red.png\n\nnewmtl right\n"
        f"Kd {BLUE[0] / 255} {BLUE[1] / 255} {BLUE[2] / 255}\n{right}"
    )
    v = "".join(f"v {x} {y} {z}\n" for x, y, z in VERTICES)
    vt = "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
    (tmp_path / "m.obj").write_text(
        f"mtllib m.mtl\n{v}{vt}usemtl left\nf 1/1 2/2 5/3 4/4\nusemtl right\nf 2/1 3/2 6/3 5/4\n"
    )


@pytest.mark.parametrize("right_image", ["blue.jpg", "blue.png", None])
def test_two_materials_in_one_obj_keep_their_own_images(tmp_path, right_image):
    _two_material_obj(tmp_path, right_image)
    mesh = load_scan(tmp_path / "m.obj")
    assert len(mesh.faces) == 4  # two quads fanned
    colour, left = _colour_of(mesh), _left(mesh)
    assert np.abs(colour[left] - RED).max() <= 2 and np.abs(colour[~left] - BLUE).max() <= 3  # JPEG ±3


def test_a_jpeg_texture_is_read(tmp_path):
    ramp = np.zeros((32, 32, 3), np.uint8)
    ramp[..., 0] = np.arange(32)[None, :] * 8
    ramp[..., 1] = np.arange(32)[:, None] * 8
    Image.fromarray(ramp).save(tmp_path / "t.jpeg", quality=100, subsampling=0)
    (tmp_path / "t.mtl").write_text("newmtl a\nmap_Kd t.jpeg\n")
    v = "".join(f"v {x} {y} {z}\n" for x, y, z in VERTICES[[0, 1, 4, 3]])
    (tmp_path / "t.obj").write_text(
        f"mtllib t.mtl\nusemtl a\n{v}vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3\nf 1/1 3/3 4/4\n"
    )
    mesh = load_scan(tmp_path / "t.obj")
    assert mesh.texture.shape == ramp.shape and np.abs(mesh.texture.astype(int) - ramp).max() <= 4


def _two_image_scene() -> trimesh.Scene:
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    scene = trimesh.Scene()
    for name, faces, colour in (
        ("left", [[0, 1, 3], [0, 3, 2]], RED),
        ("right", [[0, 1, 3], [0, 3, 2]], BLUE),
    ):
        x0 = 0.0 if name == "left" else 1.0
        quad = np.array([[x0, 0, 0], [x0 + 1, 0, 0], [x0, 1, 0], [x0 + 1, 1, 0]], np.float32)
        image = Image.fromarray(np.full((4, 4, 3), colour, np.uint8))
        visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
        scene.add_geometry(trimesh.Trimesh(quad, faces, visual=visual, process=False), node_name=name)
    return scene


def _external_gltf(scene: trimesh.Scene, folder) -> list[str]:
    """``scene`` as ``folder/model.gltf`` with its buffers and each image in files of their own (trimesh
    puts images in buffers: they are named by ``uri`` instead); the image files' names."""
    files = scene.export(file_type="gltf")
    document = json.loads(files["model.gltf"])
    names = []
    for k, image in enumerate(document["images"]):
        view = document["bufferViews"][image.pop("bufferView")]
        data = files[document["buffers"][view["buffer"]]["uri"]]
        start = view.get("byteOffset", 0)
        names.append(f"image_{k}.png")
        (folder / names[-1]).write_bytes(data[start : start + view["byteLength"]])
        image["uri"] = names[-1]
    for name, data in files.items():
        if name.endswith(".bin"):
            (folder / name).write_bytes(data)
    (folder / "model.gltf").write_text(json.dumps(document))
    return names


def test_glb_with_two_embedded_images_and_gltf_with_external_files(tmp_path):
    scene = _two_image_scene()
    scene.export(tmp_path / "two.glb")
    folder = tmp_path / "gltf"
    folder.mkdir()
    images = _external_gltf(scene, folder)
    assert len(images) == 2
    for path in (tmp_path / "two.glb", folder / "model.gltf"):
        mesh = load_scan(path)
        colour, left = _colour_of(mesh), _left(mesh)
        assert left.sum() == 2 and np.abs(colour[left] - RED).max() <= 1, path
        assert np.abs(colour[~left] - BLUE).max() <= 1, path
    (folder / images[1]).unlink()
    with pytest.raises(AvhError, match="model.gltf: .*image_1.png"):
        load_scan(folder / "model.gltf")


@pytest.mark.parametrize(
    "name, content, problem",
    [
        ("points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no vertices or no faces"),
        ("nan.obj", "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or infinite"),
        ("half.obj", "v 0 0 0 1 1 1\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "malformed 'v' line"),
        (
            "mat.obj",
            "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nusemtl other\nf 1/1 2/1 3/1\n",
            "material 'other'",
        ),
        (
            "points.ply",
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            "end_header\n0 0 0\n1 0 0\n0 1 0\n",
            "no faces",
        ),
    ],
)
def test_bad_scan_files_name_the_file_and_the_problem(tmp_path, name, content, problem):
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 0 0\n")
    (tmp_path / name).write_text(content)
    with pytest.raises(AvhError, match=f"{name}: .*{problem}"):
        load_scan(tmp_path / name)
