"""Texel → surface: where each texel of a square map lies on a mesh, through the mesh's UV layout.

Texel (i, j) of an R × R map (row 0 at the top) has its centre at u = (j + ½)/R, v = 1 − (i + ½)/R
(docs/design.md §1). The layout is rasterised once, by casting one ray per texel centre along −z onto the
flat mesh (u, v, 0); the result is a sparse matrix that interpolates any per-vertex quantity (positions
of the posed or registered mesh, normals, visibility) at every texel inside the layout. It depends only
on the topology and UVs, so it is built once per body model and reused for every frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.sparse as sp

from avh.geometry.engine import RayEngine


@dataclass
class TexelMap:
    """The texels of an R × R map that a UV layout covers, and where they lie on the mesh."""

    resolution: int
    face: np.ndarray
    """(R, R) int64 face under each texel centre, -1 outside the layout."""
    bary: np.ndarray
    """(R, R, 3) float32 barycentric weights of that face's corners (0 outside)."""
    matrix: sp.csr_matrix
    """(N, V) float32 interpolation matrix: row k = the k-th valid texel (row-major order), weights over
    mesh vertices."""

    @property
    def valid(self) -> np.ndarray:
        """(R, R) bool: texel inside the layout."""
        return self.face >= 0

    @property
    def texels(self) -> np.ndarray:
        """(N,) flat (row-major) indices of the valid texels, in the order of ``matrix``'s rows."""
        return np.flatnonzero(self.face.ravel() >= 0)

    @property
    def texel_faces(self) -> np.ndarray:
        """(N,) face of each valid texel."""
        return self.face.ravel()[self.texels]

    def sample(self, values: np.ndarray) -> np.ndarray:
        """Interpolate per-vertex ``values`` (V,) or (V, k) at the valid texels: (N,) or (N, k) float32."""
        return np.asarray(self.matrix @ np.asarray(values, np.float32), dtype=np.float32)

    def image(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Scatter per-valid-texel ``values`` (N, ...) into an (R, R, ...) image, ``fill`` elsewhere."""
        values = np.asarray(values)
        out = np.full((self.resolution * self.resolution, *values.shape[1:]), fill, dtype=values.dtype)
        out[self.texels] = values
        return out.reshape(self.resolution, self.resolution, *values.shape[1:])


def texel_centres(height: int, width: int | None = None) -> np.ndarray:
    """(H, W, 2) float32 UV of every texel centre of an H × W image (W = H by default)."""
    width = width or height
    u = (np.arange(width, dtype=np.float32) + 0.5) / width
    v = 1.0 - (np.arange(height, dtype=np.float32) + 0.5) / height
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def rasterize_uv(
    uv: np.ndarray, uv_faces: np.ndarray, height: int, width: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Face (H, W) int64 (-1 outside) and barycentrics (H, W, 3) float32 under each texel centre of an
    H × W image (W = H by default)."""
    width = width or height
    flat = np.zeros((len(uv), 3), np.float32)
    flat[:, :2] = uv
    engine = RayEngine(flat, uv_faces)
    centres = texel_centres(height, width).reshape(-1, 2)
    origins = np.concatenate([centres, np.ones((len(centres), 1), np.float32)], axis=1)
    directions = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), origins.shape)
    hits = engine.cast(origins, directions)
    bary = np.where(hits.hit[:, None], hits.bary, 0.0).astype(np.float32)
    return hits.face.reshape(height, width), bary.reshape(height, width, 3)


def texel_map(
    uv: np.ndarray,
    uv_faces: np.ndarray,
    faces: np.ndarray,
    n_vertices: int,
    resolution: int,
    valid_faces: np.ndarray | None = None,
) -> TexelMap:
    """Rasterise a mesh's UV layout (``uv``, ``uv_faces``) at ``resolution`` and build the interpolation
    matrix onto its vertices (``faces`` index them; ``uv_faces`` and ``faces`` share the face order).

    Texels on faces outside ``valid_faces`` (F,) bool (a body model's ``valid_faces``: anny's tongue and
    eyeballs are not) count as outside the layout."""
    face, bary = rasterize_uv(uv, uv_faces, resolution)
    if valid_faces is not None:
        dropped = (face >= 0) & ~np.asarray(valid_faces, bool)[np.maximum(face, 0)]
        face[dropped] = -1
        bary[dropped] = 0.0
    flat_face = face.ravel()
    texels = np.flatnonzero(flat_face >= 0)
    f = flat_face[texels]
    rows = np.repeat(np.arange(len(texels)), 3)
    cols = np.asarray(faces, np.int64)[f].ravel()
    data = bary.reshape(-1, 3)[texels].ravel()
    matrix = sp.csr_matrix((data, (rows, cols)), shape=(len(texels), n_vertices), dtype=np.float32)
    return TexelMap(resolution=resolution, face=face, bary=bary, matrix=matrix)


def uv_coverage(uv: np.ndarray, uv_faces: np.ndarray, height: int, width: int) -> np.ndarray:
    """(H, W) bool: texels whose centre lies under a UV triangle (what :func:`rasterize_uv` finds).

    A conservative polygon fill (OpenCV, ~0.1 s for 100 k triangles at 2048²) decides every texel
    farther than a texel from the layout's border edges (edges of one UV face only); the texels near
    them get exact ray tests. 5–10× faster than rasterising every texel."""
    tri = np.asarray(uv, np.float64)[uv_faces]
    pts = np.empty(tri.shape, np.float64)
    pts[..., 0] = tri[..., 0] * width - 0.5
    pts[..., 1] = (1.0 - tri[..., 1]) * height - 0.5
    fixed = np.rint(pts * 16).astype(np.int32)
    fill = np.zeros((height, width), np.uint8)
    cv2.fillPoly(fill, list(fixed), 1, lineType=cv2.LINE_8, shift=4)
    edges = np.sort(np.concatenate([uv_faces[:, [0, 1]], uv_faces[:, [1, 2]], uv_faces[:, [2, 0]]]), axis=1)
    key = edges[:, 0].astype(np.int64) * len(uv) + edges[:, 1]
    _, first, count = np.unique(key, return_index=True, return_counts=True)
    border_edges = first[count == 1]
    face, k = border_edges % len(uv_faces), border_edges // len(uv_faces)
    ends = np.stack([fixed[face, k], fixed[face, (k + 1) % 3]], axis=1)
    near = np.zeros((height, width), np.uint8)
    cv2.polylines(near, list(ends), False, 1, thickness=3, lineType=cv2.LINE_8, shift=4)
    covered = fill.ravel().astype(bool)
    candidates = np.flatnonzero(near.ravel())
    flat = np.zeros((len(uv), 3), np.float32)
    flat[:, :2] = uv
    origins = np.ones((len(candidates), 3), np.float32)
    origins[:, 0] = (candidates % width + 0.5) / width
    origins[:, 1] = 1.0 - (candidates // width + 0.5) / height
    directions = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), origins.shape)
    covered[candidates] = RayEngine(flat, uv_faces).cast(origins, directions).hit
    return covered.reshape(height, width)


class TexelCoverage:
    """:func:`uv_coverage` decided only at the texels asked for, each once (an exact UV-space ray test, as
    at the layout's borders there): for a few thousand lookups in a large atlas, where the whole map
    (~0.25 s at 2048²) would cost more than the lookups."""

    def __init__(self, uv: np.ndarray, uv_faces: np.ndarray, height: int, width: int) -> None:
        flat = np.zeros((len(uv), 3), np.float32)
        flat[:, :2] = uv
        self.engine = RayEngine(flat, uv_faces)
        self.height, self.width = height, width
        self.state = np.full(height * width, -1, np.int8)  # -1: not decided yet

    def __getitem__(self, flat_index: np.ndarray) -> np.ndarray:
        """Whether the texels at ``flat_index`` (row-major) are covered."""
        new = np.unique(flat_index[self.state[flat_index] < 0])
        if len(new):
            origins = np.ones((len(new), 3), np.float32)
            origins[:, 0] = (new % self.width + 0.5) / self.width
            origins[:, 1] = 1.0 - (new // self.width + 0.5) / self.height
            down = np.broadcast_to(np.array([0.0, 0.0, -1.0], np.float32), origins.shape)
            self.state[new] = self.engine.cast(origins, down).hit
        return self.state[flat_index] == 1
