"""Scan meshes on disk: a fast OBJ + MTL reader, GLB/glTF/PLY through trimesh, and the writers of a
capture's scans (textured OBJ, vertex-coloured PLY).

A scan carries its colour as one texture atlas (UVs per face corner) or, without UVs, per vertex. OBJ
keeps positions and texture coordinates apart (``f v/vt``), so a scan read from OBJ is a welded mesh with
per-corner UVs (:class:`~avh.geometry.mesh.Mesh`), as the writer wrote it. Several materials in one file
(OBJ ``usemtl``, glTF primitives), each with its image (``map_Kd``, ``baseColorTexture``: PNG or JPEG) or
its plain colour (``Kd``, ``baseColorFactor``), are packed into one atlas
(:func:`~avh.geometry.texture.pack_textures`), so every face keeps sampling its own image. Vertex colours:
OBJ ``v x y z r g b`` (0–1, or 0–255), PLY ``red green blue``, glTF ``COLOR_0``. Textures win over vertex
colours when a file has both.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from urllib.parse import unquote

import numpy as np

from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.texture import pack_textures, read_texture
from avh.storage import atomic_path, read_json, write_png

SCAN_SUFFIXES = (".obj", ".glb", ".gltf", ".ply")


def load_scan(path: str | os.PathLike) -> Mesh:
    """Read a scan (module docstring); a file that is no usable mesh raises :class:`AvhError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise AvhError(f"{path}: scan file not found")
    suffix = path.suffix.lower()
    if suffix not in SCAN_SUFFIXES:
        raise AvhError(f"{path}: not a scan: expected {', '.join(SCAN_SUFFIXES)}")
    mesh = read_obj(path) if suffix == ".obj" else _read_trimesh(path)
    if not np.isfinite(mesh.vertices).all():
        bad = ~np.isfinite(mesh.vertices[np.unique(mesh.faces)]).all(axis=1)  # unused ones do no harm
        if bad.any():
            raise AvhError(f"{path}: {int(bad.sum())} vertices of its faces have NaN or infinite coordinates")
    return mesh


def read_obj(path: Path) -> Mesh:
    """Read a triangle or polygon OBJ (polygons are fanned into triangles) with its materials' images or
    its vertex colours, if any."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise AvhError(f"{path}: cannot read ({exc})") from None
    has_materials = b"usemtl " in data
    mtllibs = (
        [m.decode(errors="replace").strip() for m in _tagged(data, b"mtllib ")] if b"mtllib" in data else []
    )
    lines = data.splitlines()
    del data
    v = _table([ln[2:] for ln in lines if ln[:2] == b"v "], np.float64, (3, 4, 6), path, "v")
    uv = _table([ln[3:] for ln in lines if ln[:3] == b"vt "], np.float32, (2, 3), path, "vt")[:, :2]
    names: list[str] = []
    if has_materials:  # each f line's usemtl (its index in names, -1 before the first)
        f_lines = [ln for ln in lines if ln[:2] == b"f " or ln[:7] == b"usemtl "]
        is_mtl = np.array([ln[:1] == b"u" for ln in f_lines], bool)
        names = [ln[7:].strip().decode(errors="replace") for ln in f_lines if ln[:1] == b"u"]
        line_material = (np.cumsum(is_mtl) - 1)[~is_mtl]
        f_lines = [ln[2:] for ln in f_lines if ln[:1] == b"f"]
    else:
        f_lines = [ln[2:] for ln in lines if ln[:2] == b"f "]
        line_material = np.full(len(f_lines), -1, np.int64)
    del lines
    faces, uv_faces, polygon = _faces(f_lines, len(v), len(uv), path)
    del f_lines
    if len(v) == 0 or len(faces) == 0:
        raise AvhError(f"{path}: no vertices or no faces")
    colors = None
    if v.shape[1] == 6:
        rgb = v[:, 3:]
        colors = np.clip(np.rint(rgb if rgb.max() > 1.0 else rgb * 255.0), 0, 255).astype(np.uint8)
    vertices = np.ascontiguousarray(v[:, :3], dtype=np.float32)
    if uv_faces is None or not mtllibs:
        return Mesh(vertices, faces, uv if uv_faces is not None else None, uv_faces, colors=colors)
    materials: dict[str, np.ndarray] = {}
    for name in mtllibs:
        materials |= _mtl_images(path.parent / name)
    if not materials:
        return Mesh(vertices, faces, uv, uv_faces, colors=colors)
    order = list(dict.fromkeys(names))
    unknown = [n for n in order if n not in materials]
    if unknown:
        raise AvhError(f"{path}: material {unknown[0]!r} is not in {', '.join(mtllibs)}")
    # faces before any usemtl take the first material (then a file without usemtl takes its only one)
    used = order or [next(iter(materials))]
    name_index = np.array([used.index(n) for n in names] + [0], np.int64)  # [-1] → the first
    face_image = name_index[line_material[polygon]]
    images = [materials[n] for n in used]
    if len(images) == 1:
        return Mesh(vertices, faces, uv, uv_faces, images[0], colors)
    atlas, packed_uv, packed_faces = pack_textures(images, uv, uv_faces, face_image)
    return Mesh(vertices, faces, packed_uv, packed_faces, atlas, colors)


def _tagged(data: bytes, tag: bytes) -> list[bytes]:
    """The rest of every line of ``data`` that starts with ``tag``."""
    return re.findall(rb"^" + re.escape(tag) + rb"(.*?)\r?$", data, flags=re.MULTILINE)


def _table(lines: list[bytes], dtype: type, widths: tuple[int, ...], path: Path, tag: str) -> np.ndarray:
    """(N, k) numbers of N lines of k numbers each (k, one of ``widths``, from the first line)."""
    if not lines:
        return np.zeros((0, widths[0]), dtype=dtype)
    k = len(lines[0].split())
    expected = " or ".join(str(w) for w in widths if w != 4)
    values: np.ndarray
    try:
        values = np.fromstring(b" ".join(lines), dtype=dtype, sep=" ")
    except ValueError:
        values = np.zeros(0, dtype)
    if k not in widths or values.size != k * len(lines):
        raise AvhError(f"{path}: malformed '{tag}' line: each needs {expected} numbers")
    return values.reshape(-1, k)


def _faces(
    lines: list[bytes], n_v: int, n_vt: int, path: Path
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """``f`` lines (without the tag) → (F, 3) vertex and texture-coordinate indices (zero-based; none
    unless every corner has one) and each triangle's line (polygons are fanned)."""
    if not lines:
        return np.zeros((0, 3), np.int64), None, np.zeros(0, np.int64)
    first = lines[0].split()
    fields = first[0].replace(b"//", b"/0/").count(b"/") + 1 if first else 1
    try:
        values = np.fromstring(b" ".join(lines).replace(b"//", b"/0/").replace(b"/", b" "), np.int64, sep=" ")
    except ValueError:
        raise AvhError(f"{path}: malformed face line") from None
    if values.size == 3 * fields * len(lines):
        corners = values.reshape(-1, 3, fields)
        polygon = np.arange(len(lines))
    else:
        counts = np.array([len(ln.split()) for ln in lines], np.int64)
        if values.size != counts.sum() * fields or counts.min() < 3:
            raise AvhError(f"{path}: malformed face line (fewer than 3 corners, or mixed v/vt/vn formats)")
        flat = values.reshape(-1, fields)
        n_tri = counts - 2
        polygon = np.repeat(np.arange(len(lines)), n_tri)
        k = np.arange(n_tri.sum()) - np.repeat(np.cumsum(n_tri) - n_tri, n_tri)
        start = (np.cumsum(counts) - counts)[polygon]
        corners = flat[np.stack([start, start + k + 1, start + k + 2], axis=1)]
    vi = _zero_based(corners[..., 0], n_v, path, "vertex")
    ti = None
    if fields > 1 and (corners[..., 1] != 0).all():
        ti = _zero_based(corners[..., 1], n_vt, path, "texture coordinate")
    return vi, ti, polygon


def _zero_based(index: np.ndarray, n: int, path: Path, what: str) -> np.ndarray:
    index = np.where(index < 0, index + n, index - 1)
    if index.size and (index.min() < 0 or index.max() >= n):
        raise AvhError(f"{path}: a face refers to a {what} that does not exist")
    return np.ascontiguousarray(index, dtype=np.int64)


def _mtl_images(mtl: Path) -> dict[str, np.ndarray]:
    """Each material of an MTL file with an image (``map_Kd``) or a colour (``Kd``): its texture."""
    if not mtl.is_file():
        raise AvhError(f"{mtl}: material file not found")
    images: dict[str, np.ndarray] = {}
    name = None
    for line in mtl.read_text(errors="replace").splitlines():
        tag, _, rest = line.strip().partition(" ")
        rest = rest.strip()
        if tag == "newmtl":
            name = rest
        elif name is not None and tag == "map_Kd" and rest:
            whole = mtl.parent / rest  # a file name with spaces, else the last word after the options
            images[name] = read_texture(whole if whole.is_file() else mtl.parent / rest.split()[-1])
        elif name is not None and tag == "Kd" and name not in images:
            try:
                rgb = np.array(rest.split()[:3], dtype=np.float64)
            except ValueError:
                raise AvhError(f"{mtl}: malformed 'Kd' line of material {name!r}") from None
            images[name] = _solid(rgb)
    return images


def _solid(rgb: np.ndarray) -> np.ndarray:
    """A 1×1 texture of a colour given as 0–1 floats."""
    return np.clip(np.rint(np.asarray(rgb, np.float64)[:3] * 255), 0, 255).astype(np.uint8).reshape(1, 1, 3)


def _read_trimesh(path: Path) -> Mesh:
    """A GLB/glTF scene (its meshes placed by their nodes, every primitive) or a PLY, through trimesh."""
    import trimesh

    if path.suffix.lower() == ".gltf":
        _check_gltf_files(path)
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise AvhError(f"{path}: cannot read mesh ({' '.join(str(exc).split())})") from None
    found = loaded.dump() if isinstance(loaded, trimesh.Scene) else [loaded]
    parts = [p for p in found if isinstance(p, trimesh.Trimesh) and len(p.faces)]
    if not parts:
        raise AvhError(f"{path}: no faces (a point cloud or an empty mesh; scans must be triangle meshes)")
    vertices = np.concatenate([np.asarray(p.vertices, np.float32) for p in parts])
    offsets = np.cumsum(np.array([0] + [len(p.vertices) for p in parts], np.int64))
    faces = np.concatenate([np.asarray(p.faces, np.int64) + o for p, o in zip(parts, offsets, strict=False)])
    pieces = [_colour(p) for p in parts]
    uvs = [uv for uv, _, _ in pieces if uv is not None]
    images = [image for _, image, _ in pieces if image is not None]
    colors = [c for _, _, c in pieces if c is not None]
    if uvs:
        if len(uvs) < len(parts):
            raise AvhError(f"{path}: mixes textured parts with parts that have no texture")
        uv = np.concatenate(uvs)
        if len(images) == 1:
            return Mesh(vertices, faces, uv, faces.copy(), images[0])
        face_image = np.repeat(np.arange(len(parts)), [len(p.faces) for p in parts])
        atlas, packed_uv, packed_faces = pack_textures(images, uv, faces, face_image)
        return Mesh(vertices, faces, packed_uv, packed_faces, atlas)
    if colors and len(colors) < len(parts):
        raise AvhError(f"{path}: mixes vertex-coloured parts with parts that have no colour")
    return Mesh(vertices, faces, colors=np.concatenate(colors) if colors else None)


def _check_gltf_files(path: Path) -> None:
    """Refuse a glTF whose buffer or image files are missing (trimesh drops a missing image silently)."""
    document = read_json(path)
    if not isinstance(document, dict):
        raise AvhError(f"{path}: not a glTF file (expected a JSON object)")
    for kind in ("buffers", "images"):
        for item in document.get(kind) or []:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                if not (path.parent / unquote(uri)).is_file():
                    raise AvhError(f"{path}: its {kind[:-1]} file {uri} is not in {path.parent}")


def _colour(part: object) -> tuple[np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """(UVs, image, None) of a textured trimesh part (a part with a plain material colour: UVs at a 1×1
    image of it), (None, None, vertex colours) of a vertex-coloured one, else all None."""
    visual = getattr(part, "visual", None)
    n = len(getattr(part, "vertices", ()))
    if visual is not None and visual.kind == "vertex":
        return None, None, np.ascontiguousarray(np.asarray(visual.vertex_colors)[:, :3], dtype=np.uint8)
    material = getattr(visual, "material", None)
    if material is None:
        return None, None, None
    image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
    uv = getattr(visual, "uv", None)
    if image is not None and uv is not None and len(uv) == n:
        return np.asarray(uv, np.float32), np.asarray(image.convert("RGB"), dtype=np.uint8), None
    factor = getattr(material, "baseColorFactor", None)
    if factor is None:
        factor = getattr(material, "diffuse", None)
    if factor is None:
        return None, None, None
    rgb = np.asarray(factor, np.float64)[:3]
    return np.full((n, 2), 0.5, np.float32), _solid(rgb / 255.0 if rgb.max() > 1.0 else rgb), None


def write_colored_ply(path: str | os.PathLike, mesh: Mesh) -> None:
    """Write a vertex-coloured ``mesh`` as a binary PLY (float x y z, uchar red green blue), atomically."""
    path = Path(path)
    if mesh.colors is None:
        raise AvhError(f"{path}: a coloured PLY needs a mesh with vertex colours")
    vertex = np.empty(len(mesh.vertices), np.dtype([("p", "<f4", 3), ("c", "u1", 3)]))
    vertex["p"], vertex["c"] = mesh.vertices, mesh.colors
    face = np.empty(len(mesh.faces), np.dtype([("n", "u1"), ("i", "<i4", 3)]))
    face["n"], face["i"] = 3, mesh.faces
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {len(vertex)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(face)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with atomic_path(path) as tmp, open(tmp, "wb") as out:
        out.write(header.encode())
        out.write(vertex.tobytes())
        out.write(face.tobytes())


def obj_faces_text(faces: np.ndarray, uv_faces: np.ndarray) -> str:
    """The ``f v/vt`` lines for faces and their UV corners (zero-based in, one-based out)."""
    both = np.stack([faces + 1, uv_faces + 1], axis=2).reshape(-1, 6)
    return ("f %d/%d %d/%d %d/%d\n" * len(both)) % tuple(both.ravel().tolist())


def obj_uv_text(uv: np.ndarray) -> str:
    return ("vt %.6f %.6f\n" * len(uv)) % tuple(uv.ravel().tolist())


def write_obj(
    path: Path, vertices: np.ndarray, uv_text: str, faces_text: str, texture_name: str, material: str = "scan"
) -> None:
    """Write an OBJ whose ``vt`` and ``f`` lines are given pre-formatted (they stay fixed over a topology
    segment), with an MTL beside it defining ``material`` with the texture ``texture_name``; both
    atomically."""
    mtl = path.with_suffix(".mtl")
    with atomic_path(mtl) as tmp:
        tmp.write_text(f"newmtl {material}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {texture_name}\n")
    v_text = ("v %.5f %.5f %.5f\n" * len(vertices)) % tuple(vertices.ravel().tolist())
    with atomic_path(path) as tmp:
        tmp.write_text(f"mtllib {mtl.name}\nusemtl {material}\n" + v_text + uv_text + faces_text)


def write_textured_obj(
    path: str | os.PathLike, mesh: Mesh, material: str = "scan", compression: int = 3
) -> None:
    """Write ``mesh`` as ``path`` (.obj, welded vertices with per-corner UVs), its .mtl naming
    ``material`` and its texture as .png beside it (zlib ``compression`` 0–9), each atomically."""
    path = Path(path)
    if not mesh.has_texture:
        raise AvhError(f"{path}: an OBJ with a texture needs a mesh with UVs and a texture")
    assert mesh.uv is not None and mesh.uv_faces is not None and mesh.texture is not None
    texture = path.with_suffix(".png")
    write_png(texture, mesh.texture, compression=compression)
    faces_text = obj_faces_text(mesh.faces, mesh.uv_faces)
    write_obj(path, np.asarray(mesh.vertices), obj_uv_text(mesh.uv), faces_text, texture.name, material)
