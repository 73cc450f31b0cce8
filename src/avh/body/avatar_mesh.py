"""Maps → mesh: the avatar of one pose, as the paper's "Rendering" builds it.

The body in the pose and the avatar's shape, midpoint-subdivided, each vertex moved by the displacement
map sampled at its UV, in the posed root frame, then placed in the world by the fit's global rotation,
translation and scale; the texture map is its texture. Only the skin (the body model's ``valid_faces``)
is kept: tongue and eyeballs have no texels.

The vertex faces and the UV faces are subdivided by the same rule in the same face order, so fine face
k has its vertex corners and its UV corners on the same sub-triangle of coarse face k mod F. A vertex on
a UV seam has several UVs; it gets the mean of the displacement sampled at each of them, so the mesh
stays closed (the two sides of a seam sample the same surface, and agree up to the map's error).
Texels outside the UV layout were never trained: before sampling, and in the mesh's texture, they take
the value of the nearest texel inside it, so bilinear lookups at island borders do not blend them in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.ndimage
import scipy.sparse as sp

from avh.body.base import BodyModel
from avh.body.fit import FrameFit, posed_root
from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.subdivide import subdivide
from avh.geometry.texture import sample_map
from avh.geometry.uv import texel_map


@dataclass
class AvatarLayout:
    """What every avatar of a body model at one map resolution shares: built once, reused per pose."""

    resolution: int
    levels: int
    subdivision: sp.csr_matrix
    """(V', V) the fine vertices as weights over the body's vertices."""
    faces: np.ndarray
    """(F', 3) fine faces."""
    uv: np.ndarray
    """(T', 2) fine UVs."""
    uv_faces: np.ndarray
    """(F', 3) fine UV faces, in the order of ``faces``."""
    uv_mean: sp.csr_matrix
    """(V', T') the mean over each fine vertex's UVs (one entry, or several on a seam)."""
    valid: np.ndarray
    """(R, R) bool texels inside the UV layout."""
    nearest: np.ndarray
    """(R·R,) flat index of the nearest valid texel of each texel (itself if valid)."""


def default_levels(n_vertices: int, valid_texels: int) -> int:
    """The most subdivision levels (each makes ~4× the vertices) that keep the vertices no more than the
    map's valid texels: anny's skin (13,348 vertices) gets 2 at 1024² (as the paper), 0 at 256²."""
    return max(0, math.floor(math.log(max(valid_texels, 1) / n_vertices, 4)))


def avatar_layout(body: BodyModel, resolution: int, levels: int | None = None) -> AvatarLayout:
    """Subdivide ``body``'s skin ``levels`` times (default :func:`default_levels`) and rasterise its UV
    layout at ``resolution``."""
    faces, uv_faces = body.faces[body.valid_faces], body.uv_faces[body.valid_faces]
    valid = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution, body.valid_faces).valid
    if levels is None:
        levels = default_levels(len(np.unique(faces)), int(valid.sum()))
    if levels < 0:
        raise AvhError(f"subdivision levels must be 0 or more, got {levels}")
    matrix, fine_faces = subdivide(faces, body.n_vertices, levels)
    uv_matrix, fine_uv_faces = subdivide(uv_faces, len(body.uv), levels)
    n_fine, n_uv = matrix.shape[0], uv_matrix.shape[0]
    pairs = np.unique(fine_faces.ravel() * n_uv + fine_uv_faces.ravel())  # (vertex, UV) of every corner
    vertex, uv_index = np.divmod(pairs, n_uv)
    count = np.bincount(vertex, minlength=n_fine)
    uv_mean = sp.csr_matrix(
        ((1.0 / count[vertex]).astype(np.float32), (vertex, uv_index)), shape=(n_fine, n_uv)
    )
    return AvatarLayout(
        resolution,
        levels,
        matrix,
        fine_faces,
        np.asarray(uv_matrix @ body.uv, np.float32),
        fine_uv_faces,
        uv_mean,
        valid,
        nearest_valid(valid),
    )


def nearest_valid(valid: np.ndarray) -> np.ndarray:
    """(R·R,) flat index of the nearest ``valid`` texel of each texel of an (R, R) mask."""
    if not valid.any():
        raise AvhError("the map has no valid texel")
    rows, cols = scipy.ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return (rows * valid.shape[1] + cols).ravel()


def fill_outside(image: np.ndarray, nearest: np.ndarray) -> np.ndarray:
    """(R, R, C) ``image`` with every texel replaced by its ``nearest`` valid texel's value."""
    return image.reshape(-1, image.shape[-1])[nearest].reshape(image.shape)


def build_avatar(
    body: BodyModel,
    shape: np.ndarray,
    fit: FrameFit,
    texture: np.ndarray,
    displacement: np.ndarray,
    layout: AvatarLayout | None = None,
    posed: np.ndarray | None = None,
) -> Mesh:
    """The avatar mesh of ``fit`` (module docstring): world vertices, fine faces, UVs, and ``texture``
    as its uint8 image. ``texture`` (R, R, 3) in [0, 1] and ``displacement`` (R, R, 3) metres (root
    frame) are images, row 0 at the top; ``layout`` defaults to one at their resolution; ``posed``, the
    body's vertices in the fit's pose (root frame), to :func:`~avh.body.fit.posed_root`'s."""
    resolution = displacement.shape[0]
    if texture.shape != (resolution, resolution, 3) or displacement.shape != (resolution, resolution, 3):
        raise AvhError(f"maps must both be (R, R, 3), got {texture.shape} and {displacement.shape}")
    layout = layout or avatar_layout(body, resolution)
    if layout.resolution != resolution:
        raise AvhError(f"the avatar layout is for {layout.resolution}² maps, the maps are {resolution}²")
    offsets = layout.uv_mean @ sample_map(fill_outside(displacement, layout.nearest), layout.uv)
    posed = posed_root(body, shape, fit.pose) if posed is None else posed
    root = np.asarray(layout.subdivision @ posed, np.float32) + offsets
    image = np.clip(np.rint(fill_outside(texture, layout.nearest) * 255), 0, 255).astype(np.uint8)
    return Mesh(fit.to_world(root), layout.faces, layout.uv, layout.uv_faces, image)
