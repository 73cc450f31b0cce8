"""The one geometry engine: ray casts, closest points and occlusion tests on a triangle mesh.

A thin layer over Open3D's ``o3d.t.geometry.RaycastingScene`` (Embree). Inputs are handed to Open3D
without copies (``Tensor.from_numpy`` on contiguous float32 arrays). Results use numpy and a face index
of -1 for a miss; barycentrics are per face corner, ``(1 - a - b, a, b)`` from Open3D's
``primitive_uvs`` ``(a, b)``. Every query runs on :func:`avh.parallel.cpu_threads` threads (all cores,
but one in a frame worker).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from avh.parallel import cpu_threads

_INVALID = np.int64(o3d.t.geometry.RaycastingScene.INVALID_ID)


@dataclass
class Hits:
    """First hits of N rays (or closest points of N queries)."""

    t: np.ndarray
    """(N,) float32 distance along the ray (inf for a miss); for closest points, the distance."""
    face: np.ndarray
    """(N,) int64 triangle index, -1 for a miss."""
    bary: np.ndarray
    """(N, 3) float32 barycentric weights of the triangle's corners."""
    normal: np.ndarray
    """(N, 3) float32 geometric (face) normal at the hit, as Open3D computes it."""
    point: np.ndarray | None = None
    """(N, 3) float32 the point itself (closest-point queries only)."""

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


def _f32(a: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def _bary(uvs: np.ndarray) -> np.ndarray:
    out = np.empty((len(uvs), 3), np.float32)
    out[:, 1:] = uvs
    out[:, 0] = 1.0 - uvs[:, 0] - uvs[:, 1]
    return out


def _ids(primitive_ids: np.ndarray) -> np.ndarray:
    face = primitive_ids.astype(np.int64)
    face[face == _INVALID] = -1
    return face


class RayEngine:
    """Ray casting and closest-point queries against one triangle mesh."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=cpu_threads())
        self._scene.add_triangles(
            _f32(vertices), o3d.core.Tensor.from_numpy(np.ascontiguousarray(faces, np.uint32))
        )

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """First hits of rays ``origins + t · directions`` (t in units of ``|directions|``), t ≥ 0."""
        rays = np.concatenate([np.asarray(origins, np.float32), np.asarray(directions, np.float32)], axis=1)
        out = self._scene.cast_rays(_f32(rays), nthreads=cpu_threads())
        face = _ids(out["primitive_ids"].numpy())
        return Hits(
            t=out["t_hit"].numpy(),
            face=face,
            bary=_bary(out["primitive_uvs"].numpy()),
            normal=out["primitive_normals"].numpy(),
        )

    def closest(self, points: np.ndarray) -> Hits:
        """Closest surface points of ``points``."""
        points = np.asarray(points, np.float32)
        out = self._scene.compute_closest_points(_f32(points), nthreads=cpu_threads())
        closest = out["points"].numpy()
        return Hits(
            t=np.linalg.norm(closest - points, axis=1),
            face=_ids(out["primitive_ids"].numpy()),
            bary=_bary(out["primitive_uvs"].numpy()),
            normal=out["primitive_normals"].numpy(),
            point=closest,
        )

    def occluded(self, rays: np.ndarray, t_near: float = 0.0, t_far: float = np.inf) -> np.ndarray:
        """(...) bool: whether each ray (..., 6) = (origin, direction) meets the surface between
        ``t_near`` and ``t_far``."""
        hit = self._scene.test_occlusions(_f32(rays), tnear=t_near, tfar=t_far, nthreads=cpu_threads())
        return hit.numpy()


def fibonacci_hemisphere(n: int, cosine: bool = False) -> np.ndarray:
    """(n, 3) float32 unit directions evenly spread over the hemisphere z ≥ 0 (a Fibonacci spiral).

    Uniform by solid angle by default; ``cosine`` distributes them by cos θ (Lambertian) instead."""
    k = np.arange(n) + 0.5
    s = k / n
    z = np.sqrt(1.0 - s) if cosine else 1.0 - s
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1).astype(np.float32)


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (N, 3) completing each unit normal to a right-handed frame (Frisvad/Duff)."""
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    sign = np.where(z >= 0, 1.0, -1.0).astype(normals.dtype)
    a = -1.0 / (sign + z)
    b = x * y * a
    t1 = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    t2 = np.stack([b, sign + y * y * a, -y], axis=1)
    return t1, t2


def hemisphere_visibility(
    engine: RayEngine,
    points: np.ndarray,
    normals: np.ndarray,
    n_rays: int = 64,
    cosine: bool = False,
    offset: float = 1e-4,
    chunk: int = 8192,
) -> np.ndarray:
    """(N,) float32 share of ``n_rays`` hemisphere rays around each normal that escape the surface.

    Ray origins are moved ``offset`` along the normal so that a point's own triangle does not occlude
    it. Points with a zero normal get 0."""
    dirs = fibonacci_hemisphere(n_rays, cosine)
    normals = np.asarray(normals, np.float32)
    points = np.asarray(points, np.float32)
    out = np.zeros(len(points), np.float32)
    for start in range(0, len(points), chunk):
        n = normals[start : start + chunk]
        t1, t2 = tangent_frames(n)
        rays = np.empty((len(n), n_rays, 6), np.float32)
        np.matmul(dirs, np.stack([t1, t2, n], axis=1), out=rays[..., 3:])
        rays[..., :3] = (points[start : start + chunk] + offset * n)[:, None]
        out[start : start + chunk] = 1.0 - engine.occluded(rays).sum(axis=1, dtype=np.float32) / n_rays
    out[np.linalg.norm(normals, axis=1) < 0.5] = 0.0
    return out
