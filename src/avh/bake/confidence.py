"""The confidence κ = v · w · δ · nms of every texel's correspondence (the paper's four scores).

v, w: visibility of the scan at the hit and of M^R at the query: the share of 64 evenly distributed
hemisphere rays around each face's normal, from its centroid, that do not hit the same mesh again;
face values averaged onto vertices, interpolated barycentrically. δ = 1 − min(d, c)/c with c = 1/50 of
the fit's extent diagonal. nms = (n · m + 1)/2. Compute visibility on welded meshes (docs/design.md §4).
"""

from __future__ import annotations

import numpy as np

from avh.geometry.engine import RayEngine, hemisphere_visibility
from avh.geometry.mesh import face_normals, interpolate

QUALITY_THRESHOLD = 130 / 255
"""Frames whose mean κ over valid texels is below this are broken (the paper's quality filter)."""


def face_visibility(
    engine: RayEngine,
    vertices: np.ndarray,
    faces: np.ndarray,
    n_rays: int = 64,
    cosine: bool = False,
    offset: float = 1e-4,
) -> np.ndarray:
    """(F,) float32 share of the hemisphere rays from each face centroid that escape the mesh, NaN for a
    degenerate face (no normal). ``engine`` is the mesh's own engine."""
    centroids = vertices[faces].mean(axis=1)
    normals = face_normals(vertices, faces)
    vis = hemisphere_visibility(engine, centroids, normals, n_rays, cosine, offset)
    vis[~normals.any(axis=1)] = np.nan
    return vis


def vertex_average(values: np.ndarray, faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V,) float32 mean of per-face ``values`` over the faces around each vertex; NaN values are left
    out (0 for a vertex with none)."""
    good = np.isfinite(values)
    faces, values = faces[good], values[good]
    total = np.zeros(n_vertices)
    count = np.zeros(n_vertices)
    for corner in range(3):
        total += np.bincount(faces[:, corner], weights=values, minlength=n_vertices)
        count += np.bincount(faces[:, corner], minlength=n_vertices)
    return np.divide(total, count, out=np.zeros(n_vertices), where=count > 0).astype(np.float32)


def vertex_visibility(
    engine: RayEngine,
    vertices: np.ndarray,
    faces: np.ndarray,
    n_rays: int = 64,
    cosine: bool = False,
    offset: float = 1e-4,
) -> np.ndarray:
    """(V,) float32 face visibility averaged onto the vertices of a welded mesh."""
    return vertex_average(
        face_visibility(engine, vertices, faces, n_rays, cosine, offset), faces, len(vertices)
    )


def at_points(vertex_values: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex values at surface points; 0 where ``face`` is −1."""
    return interpolate(vertex_values[:, None], faces, face, bary)[:, 0].astype(np.float32)


def distance_score(distance: np.ndarray, clip: float) -> np.ndarray:
    """δ = 1 − min(d, c)/c: 1 at distance 0, 0 at and beyond ``clip`` (and for no match, d = inf)."""
    return (1.0 - np.minimum(distance, clip) / clip).astype(np.float32)


def normal_match_score(n: np.ndarray, m: np.ndarray) -> np.ndarray:
    """nms = (n · m + 1)/2 for unit normals: 1 aligned, 0 opposite."""
    return ((np.einsum("nd,nd->n", n, m) + 1.0) / 2.0).clip(0.0, 1.0).astype(np.float32)
