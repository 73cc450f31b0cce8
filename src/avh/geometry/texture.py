"""Texture lookups: bilinear samples of an image at UV coordinates, with the texel-centre convention of
:mod:`avh.geometry.uv` (texel (i, j) at u = (j + ½)/W, v = 1 − (i + ½)/H); texture images read from
files, and several images packed into one atlas."""

from __future__ import annotations

import hashlib
import math
import os

import numpy as np

from avh.errors import AvhError
from avh.geometry.mesh import Mesh, interpolate
from avh.geometry.uv import TexelCoverage, uv_coverage
from avh.storage import existing_file, native_output_hidden

GUTTER = 2
"""Texels of replicated border around each image packed into an atlas: a bilinear lookup at an image's
edge reads at most one texel beyond it, never its neighbour's."""

_coverage_cache: dict[bytes, np.ndarray] = {}


def atlas_coverage(uv: np.ndarray, uv_faces: np.ndarray, height: int, width: int) -> np.ndarray:
    """:func:`~avh.geometry.uv.uv_coverage` of a scan's atlas, remembered for the last atlas seen: a
    scan's topology and atlas change only every ~25 frames, so consecutive frames share it."""
    digest = hashlib.blake2b(digest_size=16)
    for part in (np.ascontiguousarray(uv), np.ascontiguousarray(uv_faces), np.array([height, width])):
        digest.update(part.dtype.str.encode())
        digest.update(part.tobytes())
    key = digest.digest()
    if key not in _coverage_cache:
        _coverage_cache.clear()
        _coverage_cache[key] = uv_coverage(uv, uv_faces, height, width)
    return _coverage_cache[key]


def atlas_lookup(
    texture: np.ndarray, uv: np.ndarray, uv_faces: np.ndarray, query_uv: np.ndarray
) -> np.ndarray:
    """(N, 3) uint8 bilinear color of ``texture`` at ``query_uv`` (N, 2) (:func:`atlas_sample`,
    rounded)."""
    return np.clip(np.rint(atlas_sample(texture, uv, uv_faces, query_uv)), 0, 255).astype(np.uint8)


def atlas_sample(
    texture: np.ndarray, uv: np.ndarray, uv_faces: np.ndarray, query_uv: np.ndarray
) -> np.ndarray:
    """(N, 3) float32 bilinear color (0–255) of ``texture`` at ``query_uv`` (N, 2).

    Only texels inside the atlas' charts (centre under a UV triangle) take part: the bilinear weights of
    the others are dropped and the rest renormalised, so lookups near chart borders do not blend in the
    background (the same as dilating the atlas by nearest-texel fill, for the texels a lookup reads)."""
    h, w = texture.shape[:2]
    return covered_sample(texture, atlas_coverage(uv, uv_faces, h, w), query_uv)


def covered_sample(
    texture: np.ndarray, covered: np.ndarray | TexelCoverage, query_uv: np.ndarray
) -> np.ndarray:
    """:func:`atlas_sample` with the atlas' coverage given: the (H, W) map (:func:`atlas_coverage`), for
    many lookups in one atlas, or a :class:`~avh.geometry.uv.TexelCoverage`, for few."""
    h, w = texture.shape[:2]
    if isinstance(covered, np.ndarray):
        covered = covered.ravel()
    flat = texture.reshape(-1, 3)
    px = query_uv[:, 0] * w - 0.5
    py = (1.0 - query_uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0).astype(np.float32), (py - y0).astype(np.float32)
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    color = np.zeros((len(query_uv), 3), np.float32)
    total = np.zeros(len(query_uv), np.float32)
    corners = [(dy, wy, dx, wx) for dy, wy in ((0, 1 - fy), (1, fy)) for dx, wx in ((0, 1 - fx), (1, fx))]
    index = np.stack(
        [np.clip(y0 + dy, 0, h - 1) * w + np.clip(x0 + dx, 0, w - 1) for dy, _, dx, _ in corners]
    )
    inside = covered[index.ravel()].reshape(index.shape)
    for (_, wy, _, wx), idx, ok in zip(corners, index, inside, strict=True):
        weight = wx * wy * ok
        color += weight[:, None] * flat[idx]
        total += weight
    nearest = np.clip(np.rint(py), 0, h - 1).astype(np.int64) * w + np.clip(np.rint(px), 0, w - 1).astype(
        np.int64
    )
    alone = total <= 0  # no chart texel around: take the nearest texel as it is
    color[alone] = flat[nearest[alone]]
    color[~alone] /= total[~alone, None]
    return color


def surface_colors(mesh: Mesh, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colour of a mesh at surface points (face, barycentrics): its texture atlas at the
    interpolated UVs, or, without one, its vertex colours interpolated barycentrically (grey without
    either)."""
    if mesh.has_texture:
        assert mesh.uv is not None and mesh.uv_faces is not None and mesh.texture is not None
        uv = interpolate(np.asarray(mesh.uv, np.float32), mesh.uv_faces, face, bary)
        return atlas_lookup(np.asarray(mesh.texture), mesh.uv, mesh.uv_faces, uv)
    if mesh.colors is None:
        return np.full((len(face), 3), 190, np.uint8)
    rgb = interpolate(np.asarray(mesh.colors, np.float32), np.asarray(mesh.faces), face, bary)
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def sample_map(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, C) bilinear samples of an (R, R, C) map at ``uv`` (N, 2), texel centres at ((j + ½)/R,
    1 − (i + ½)/R), clamped at the image's edges."""
    h, w = image.shape[:2]
    flat = image.reshape(h * w, -1).astype(np.float32)
    px = uv[:, 0] * w - 0.5
    py = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(px), np.floor(py)
    fx, fy = (px - x0).astype(np.float32)[:, None], (py - y0).astype(np.float32)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    out = np.zeros((len(uv), flat.shape[1]), np.float32)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            out += wx * wy * flat[np.clip(y0 + dy, 0, h - 1) * w + np.clip(x0 + dx, 0, w - 1)]
    return out


def read_texture(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a texture image file (PNG or JPEG; gray is spread to RGB, alpha dropped,
    16-bit scaled to 8)."""
    import cv2

    path = existing_file(path)
    with native_output_hidden():  # OpenCV logs about a damaged file before it gives up
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise AvhError(f"{path}: not a readable texture image (PNG or JPEG)")
    if image.dtype == np.uint16:
        image = (image // 257).astype(np.uint8)
    if image.dtype != np.uint8:
        raise AvhError(f"{path}: expected an 8- or 16-bit texture image, got {image.dtype}")
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def pack_textures(
    images: list[np.ndarray], uv: np.ndarray, uv_faces: np.ndarray, face_image: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One atlas for a mesh whose faces sample several images: face ``f`` samples ``images[face_image[f]]``
    at its UVs (``uv``, ``uv_faces``; clamped to [0, 1]). Returns the atlas and the UVs and UV faces that
    sample it in the same places. The images are laid out row by row at their own sizes, each inside a
    :data:`GUTTER` of its replicated border."""
    import cv2

    columns = math.ceil(math.sqrt(len(images)))
    padded = [cv2.copyMakeBorder(im, *(GUTTER,) * 4, cv2.BORDER_REPLICATE) for im in images]
    rows = [padded[i : i + columns] for i in range(0, len(padded), columns)]
    height = sum(max(p.shape[0] for p in row) for row in rows)
    width = max(sum(p.shape[1] for p in row) for row in rows)
    atlas = np.zeros((height, width, 3), np.uint8)
    origin = np.zeros((len(images), 2), np.int64)  # (x, y) of each image's first texel
    y = 0
    for r, row in enumerate(rows):
        x = 0
        for c, p in enumerate(row):
            atlas[y : y + p.shape[0], x : x + p.shape[1]] = p
            origin[r * columns + c] = (x + GUTTER, y + GUTTER)
            x += p.shape[1]
        y += max(p.shape[0] for p in row)
    # one UV per (UV index, image) pair a face uses: a UV shared by two images' faces is split
    key = uv_faces * len(images) + face_image[:, None]
    used, inverse = np.unique(key, return_inverse=True)
    which = used % len(images)
    size = np.array([im.shape[:2] for im in images], np.float64)[which]  # (h, w)
    base = np.clip(np.asarray(uv, np.float64)[used // len(images)], 0.0, 1.0)
    packed = np.empty((len(used), 2), np.float32)
    packed[:, 0] = (origin[which, 0] + base[:, 0] * size[:, 1]) / width
    packed[:, 1] = 1.0 - (origin[which, 1] + (1.0 - base[:, 1]) * size[:, 0]) / height
    return atlas, packed, inverse.reshape(uv_faces.shape).astype(np.int64)
