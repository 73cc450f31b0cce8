"""Triangle meshes with an optional UV layout and texture, and the basic per-mesh quantities."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Mesh:
    """A triangle mesh. UVs are per face corner: ``uv_faces`` index ``uv`` (seams split UVs, not
    vertices); UV (0, 0) is the texture image's bottom-left (OBJ/OpenGL). ``texture`` is an
    (H, W, 3) uint8 sRGB image, row 0 at the top."""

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

    @property
    def has_texture(self) -> bool:
        return self.uv is not None and self.uv_faces is not None and self.texture is not None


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
