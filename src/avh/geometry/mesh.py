"""Triangle meshes with an optional UV layout and texture, and the basic per-mesh quantities."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp


@dataclass
class Mesh:
    """A triangle mesh. UVs are per face corner: ``uv_faces`` index ``uv`` (seams split UVs, not
    vertices); UV (0, 0) is the texture image's bottom-left (OBJ/OpenGL). ``texture`` is an
    (H, W, 3) uint8 sRGB image, row 0 at the top. A scan without UVs may carry its colour per vertex
    (``colors``) instead."""

    vertices: np.ndarray
    """(V, 3) float32."""
    faces: np.ndarray
    """(F, 3) int64."""
    uv: np.ndarray | None = None
    """(T, 2) float32."""
    uv_faces: np.ndarray | None = None
    """(F, 3) int64."""
    texture: np.ndarray | None = None
    """(H, W, 3) uint8."""
    colors: np.ndarray | None = None
    """(V, 3) uint8 sRGB per-vertex colours."""

    @property
    def has_texture(self) -> bool:
        return self.uv is not None and self.uv_faces is not None and self.texture is not None

    @property
    def has_colors(self) -> bool:
        return self.colors is not None


def face_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F, 3) unit normals of the triangles (counter-clockwise = outward); degenerate faces get 0."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.divide(n, length, out=np.zeros_like(n), where=length > 0)


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) area-weighted unit vertex normals."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros_like(vertices)
    for corner in range(3):
        for axis in range(3):
            acc[:, axis] += np.bincount(faces[:, corner], weights=n[:, axis], minlength=len(vertices))
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0).astype(vertices.dtype)


def normalize(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` scaled to unit length (zero rows stay zero), float32."""
    v = np.asarray(v, np.float32)
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, length, out=np.zeros_like(v), where=length > 0)


def weld(
    vertices: np.ndarray, faces: np.ndarray, tolerance: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tolerance`` (on a grid of that size; 0 = identical positions).

    Returns the welded vertices, the faces re-indexed onto them (same face order, so face indices of
    ray hits and UV faces stay valid) and, per input vertex, the index of its welded vertex."""
    key = np.round(vertices / tolerance) if tolerance > 0 else vertices
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    return vertices[first], inverse[faces], inverse


def uniform_laplacian(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    """(V, V) float32 graph Laplacian L = I − D⁻¹A over the mesh edges (L·x = x − mean of neighbours)."""
    i = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]])
    j = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]])
    adj = sp.csr_matrix((np.ones(len(i), np.float32), (i, j)), shape=(n_vertices, n_vertices))
    adj.data[:] = 1.0
    degree = np.asarray(adj.sum(axis=1)).ravel()
    inv = np.divide(1.0, degree, out=np.zeros_like(degree), where=degree > 0)
    return (
        (sp.identity(n_vertices, np.float32, format="csr") - sp.diags(inv) @ adj).astype(np.float32).tocsr()
    )


def diagonal(vertices: np.ndarray) -> float:
    """Length of the diagonal of the axis-aligned bounding box."""
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0))) if len(vertices) else 0.0


def interpolate(values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Per-vertex ``values`` (V, k) at surface points (face, barycentrics); rows with face −1 get 0."""
    corners = faces[np.maximum(face, 0)]
    out = bary[:, 0:1] * values[corners[:, 0]]
    out += bary[:, 1:2] * values[corners[:, 1]]
    out += bary[:, 2:3] * values[corners[:, 2]]
    out[face < 0] = 0
    return out
