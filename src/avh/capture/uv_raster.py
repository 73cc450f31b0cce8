"""Rasterise a UV layout: which triangle, at which barycentric coordinates, covers each texel centre."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class UVRaster:
    """Per texel of an R × R map (row 0 at the top, DESIGN.md §2): the covering face (−1 where none) and
    the barycentric weights of its three corners."""

    face: np.ndarray
    """(R, R) int64."""
    bary: np.ndarray
    """(R, R, 3) float32."""

    @property
    def mask(self) -> np.ndarray:
        return self.face >= 0


def texel_uv(resolution: int) -> np.ndarray:
    """(R, R, 2) float32 UV of the texel centres: u = (j + ½)/R, v = 1 − (i + ½)/R."""
    centres = (np.arange(resolution, dtype=np.float32) + 0.5) / resolution
    u, v = np.meshgrid(centres, 1.0 - centres)
    return np.stack([u, v], axis=-1)


def rasterize_uv(
    uv: np.ndarray, uv_faces: np.ndarray, resolution: int, face_mask: np.ndarray | None = None
) -> UVRaster:
    """Rasterise the triangles ``uv[uv_faces]`` (those where ``face_mask`` holds) at texel centres, by
    casting rays at a flat (u, v, 0) mesh with Open3D. Face indices refer to ``uv_faces``."""
    import open3d as o3d

    faces = np.arange(len(uv_faces)) if face_mask is None else np.flatnonzero(face_mask)
    vertices = np.zeros((len(uv), 3), dtype=np.float32)
    vertices[:, :2] = uv
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(vertices),
        o3d.core.Tensor.from_numpy(np.ascontiguousarray(uv_faces[faces], dtype=np.uint32)),
    )
    rays = np.zeros((resolution, resolution, 6), dtype=np.float32)
    rays[..., :2] = texel_uv(resolution)
    rays[..., 2] = 1.0
    rays[..., 5] = -1.0
    hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays.reshape(-1, 6)))
    ids = hit["primitive_ids"].numpy().astype(np.int64)
    found = np.isfinite(hit["t_hit"].numpy())
    face = np.where(found, faces[np.where(found, ids, 0)], -1).reshape(resolution, resolution)
    ab = hit["primitive_uvs"].numpy().reshape(resolution, resolution, 2)
    bary = np.stack([1.0 - ab[..., 0] - ab[..., 1], ab[..., 0], ab[..., 1]], axis=-1).astype(np.float32)
    bary[face < 0] = 0.0
    return UVRaster(face=face, bary=bary)
