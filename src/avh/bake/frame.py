"""One frame's bake: shadow mesh M^S and scan S → texture, displacement, confidence and visibility maps.

The paper's section "Shadow models: Mapping to SMPL uv-space": register M^S onto the scan (M^R), map
every texel of the body's UV layout to M^R (point r, normal n) and to M^S (twin s), match r to the
scan by the two-ray rule (hit x), take the scan's color at x and the displacement d = x − s, score the
match (κ = v · w · δ · nms), and inpaint what is missing: texels without a match and, beyond the paper,
matches at or beyond the distance score's clip (δ = 0, worthless by that score, which would leave a
wrong colour and a spike in the maps). Both meshes come in the posed body's root frame, so d is in that
frame too.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from avh import checks
from avh.bake.confidence import at_points, distance_score, normal_match_score, vertex_visibility
from avh.bake.correspond import Matches, correspond
from avh.bake.inpaint import Inpainter
from avh.bake.maps import FrameMaps
from avh.bake.register import RegisterConfig, register
from avh.clock import Laps
from avh.errors import AvhError
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import (
    Mesh,
    diagonal,
    normalize,
    uniform_laplacian,
    vertex_normals,
    weld,
)
from avh.geometry.texture import surface_colors
from avh.geometry.uv import TexelMap, texel_map

MAX_RESOLUTION = 8192
"""The largest map side a bake takes (a 8192² frame is 1.5 GB of maps; OpenCV's remap stops at 32767)."""


class BakeError(AvhError):
    """A frame that cannot be baked; the message is the reason (recorded in the frame's stats)."""


@dataclass
class BakeConfig:
    """Settings of the per-frame bake; defaults are the paper's values."""

    resolution: int = 1024
    """Side of the square maps (texels)."""
    register: bool = True
    """Register M^S onto the scan before the texel queries (else query M^S itself)."""
    registration: RegisterConfig = field(default_factory=RegisterConfig)
    """Settings of the registration."""
    visibility_rays: int = 64
    """Hemisphere rays per face centroid for the visibilities v and w."""
    cosine_visibility: bool = False
    """Spread the visibility rays by cos θ instead of uniformly over the hemisphere (the paper: uniform)."""
    distance_clip: float = 1.0 / 50.0
    """δ's clip distance, as a fraction of the diagonal of the fit's extent."""
    inpaint_radius: int = 3
    """Telea inpainting radius (texels)."""
    inpaint_band: int = 3
    """Width (texels) of the band around the layout that Telea fills; texels beyond copy the nearest."""
    ray_offset: float = 1e-4
    """Visibility rays start this far (metres) above the surface."""
    weld_tolerance: float = 1e-6
    """Scan vertices closer than this (metres) are merged for normals and visibility."""
    max_median_distance: float = 1.0 / 50.0
    """A scan whose median distance to the fit's vertices exceeds this fraction of the fit's diagonal is
    'far from its fit' and the frame fails."""
    max_degenerate_fraction: float = 0.01
    """A mesh with a larger share of zero-area faces fails; fewer are tolerated (and ignored)."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.within(self, 8, MAX_RESOLUTION, "resolution")
        checks.at_least(self, 1, "visibility_rays", "inpaint_radius")
        checks.at_least(self, 0, "inpaint_band", "ray_offset", "weld_tolerance")
        checks.positive(self, "distance_clip", "max_median_distance")
        checks.within(self, 0, 1, "max_degenerate_fraction")


@dataclass
class BakeLayout:
    """Everything about the body's UV layout that is fixed for a body model: built once, reused."""

    texels: TexelMap
    inpainter: Inpainter
    laplacian: sp.csr_matrix
    faces: np.ndarray
    n_vertices: int


def prepare_layout(
    body: Mesh, config: BakeConfig | None = None, valid_faces: np.ndarray | None = None
) -> BakeLayout:
    """The texel map, inpainter and Laplacian of a body model's topology and UV layout (any posed
    vertices will do). Texels on faces outside ``valid_faces`` (F,) bool (the body model's
    ``valid_faces``) are left out of the layout."""
    cfg = config or BakeConfig()
    if body.uv is None or body.uv_faces is None:
        raise BakeError("body mesh has no UV layout")
    tm = texel_map(body.uv, body.uv_faces, body.faces, len(body.vertices), cfg.resolution, valid_faces)
    return BakeLayout(
        texels=tm,
        inpainter=Inpainter(tm.valid, cfg.inpaint_radius, cfg.inpaint_band),
        laplacian=uniform_laplacian(body.faces, len(body.vertices)),
        faces=np.asarray(body.faces, np.int64),
        n_vertices=len(body.vertices),
    )


def check_mesh(mesh: Mesh, name: str, max_degenerate_fraction: float, textured: bool = False) -> None:
    """Raise :class:`BakeError` with the reason if ``mesh`` cannot be baked."""
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.size == 0:
        raise BakeError(f"{name} is empty")
    if f.ndim != 2 or f.shape[1] != 3:
        raise BakeError(f"{name} has non-triangle faces ({f.shape[-1] if f.ndim == 2 else '?'} corners)")
    if f.min() < 0 or f.max() >= len(v):
        raise BakeError(f"{name} has face indices outside its {len(v)} vertices")
    if not np.isfinite(v[f]).all():
        raise BakeError(f"{name} has faces with NaN or infinite vertex coordinates")
    tri = v[f].astype(np.float64)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    degenerate = float(np.mean(area2 <= 1e-12 * max(diagonal(v), 1e-12) ** 2))
    if degenerate > max_degenerate_fraction:
        raise BakeError(f"{name} has {degenerate:.1%} degenerate (zero-area) faces")
    if textured and not mesh.has_texture:
        if mesh.colors is None:
            raise BakeError(f"{name} has no texture or UVs, and no vertex colours")
        colors = np.asarray(mesh.colors)
        if colors.shape != v.shape or colors.dtype != np.uint8:
            raise BakeError(
                f"{name} vertex colours are not (V, 3) uint8 (shape {colors.shape}, {colors.dtype})"
            )
    elif textured:
        assert mesh.uv is not None and mesh.uv_faces is not None and mesh.texture is not None
        tex = np.asarray(mesh.texture)
        if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8 or tex.size == 0:
            raise BakeError(f"{name} texture is not an RGB uint8 image (shape {tex.shape}, {tex.dtype})")
        uvf = np.asarray(mesh.uv_faces)
        if uvf.shape != f.shape or uvf.min() < 0 or uvf.max() >= len(mesh.uv):
            raise BakeError(f"{name} UV faces do not match its faces")
        if not np.isfinite(mesh.uv[uvf]).all():
            raise BakeError(f"{name} has NaN or infinite UVs")


def _welded_vertex_normals(vertices: np.ndarray, faces: np.ndarray, tolerance: float) -> np.ndarray:
    """Vertex normals computed on the welded mesh, returned per input vertex."""
    wv, wf, index = weld(vertices, faces, tolerance)
    return vertex_normals(wv, wf)[index]


@dataclass
class _Scan:
    """The scan welded (normals and visibility need shared vertices), with its ray engine."""

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    engine: RayEngine

    @classmethod
    def of(cls, scan: Mesh, tolerance: float) -> _Scan:
        sv, sf, _ = weld(np.asarray(scan.vertices, np.float32), np.asarray(scan.faces, np.int64), tolerance)
        return cls(sv, sf, vertex_normals(sv, sf), RayEngine(sv, sf))


def _registered(
    vs: np.ndarray, target: _Scan, layout: BakeLayout, cfg: BakeConfig
) -> tuple[np.ndarray, dict]:
    """M^R's vertices (M^S registered onto the scan, or M^S itself) and the registration's statistics;
    a scan far from its fit fails the frame."""
    fit_diagonal = diagonal(vs)
    median = float(np.median(target.engine.closest(vs).t))
    if median > cfg.max_median_distance * fit_diagonal:
        raise BakeError(
            f"scan is far from its fit: median distance {median * 1000:.1f} mm > "
            f"{cfg.max_median_distance * fit_diagonal * 1000:.1f} mm"
        )
    if not cfg.register:
        return vs, {}
    reg = register(
        vs, layout.faces, target.engine, target.faces, target.normals, cfg.registration, layout.laplacian
    )
    stats = {
        "distance_before_mm": reg.distance_before * 1000,
        "distance_after_mm": reg.distance_after * 1000,
        "matched": reg.matched,
        "iterations": reg.iterations,
    }
    return reg.vertices, stats


def _visibility(
    target: _Scan, vr: np.ndarray, matches: Matches, layout: BakeLayout, cfg: BakeConfig, clock: Laps
) -> tuple[np.ndarray, np.ndarray]:
    """v at each texel's scan match and w at each texel of M^R (the paper's hemisphere visibilities)."""
    rays = (cfg.visibility_rays, cfg.cosine_visibility, cfg.ray_offset)
    v_scan = vertex_visibility(target.engine, target.vertices, target.faces, *rays)
    v = at_points(v_scan, target.faces, matches.face, matches.bary)
    clock.lap("visibility_scan")
    bw, bf, index = weld(vr, layout.faces, cfg.weld_tolerance)
    w = layout.texels.sample(vertex_visibility(RayEngine(bw, bf), bw, bf, *rays)[index])
    clock.lap("visibility_body")
    return v, w


def bake_frame(
    body_mesh_S: Mesh, scan: Mesh, layout: BakeLayout, config: BakeConfig | None = None
) -> FrameMaps:
    """Bake one frame: ``body_mesh_S`` (M^S, the layout's topology) and the ``scan`` (textured, or with
    vertex colours), both in
    the posed root frame. Raises :class:`BakeError` with the reason for broken input."""
    cfg = config or BakeConfig()
    clock = Laps()
    check_mesh(body_mesh_S, "body mesh", cfg.max_degenerate_fraction)
    check_mesh(scan, "scan", cfg.max_degenerate_fraction, textured=True)
    if len(body_mesh_S.vertices) != layout.n_vertices:
        raise BakeError(f"body mesh has {len(body_mesh_S.vertices)} vertices, its layout {layout.n_vertices}")
    vs = np.asarray(body_mesh_S.vertices, np.float32)
    target = _Scan.of(scan, cfg.weld_tolerance)
    clock.lap("prepare")
    vr, reg_stats = _registered(vs, target, layout, cfg)
    clock.lap("register")

    tm = layout.texels
    r = tm.sample(vr)
    n = normalize(tm.sample(_welded_vertex_normals(vr, layout.faces, cfg.weld_tolerance)))
    s = tm.sample(vs)
    clock.lap("queries")
    matches = correspond(r, n, target.engine, target.faces, target.normals)
    ok = matches.matched
    if not ok.any():
        raise BakeError("no texel found a match on the scan")
    clock.lap("correspond")

    colors = np.zeros((len(r), 3), np.uint8)
    colors[ok] = surface_colors(scan, matches.face[ok], matches.bary[ok])
    displacement = np.where(ok[:, None], matches.point - s, 0.0).astype(np.float32)
    clock.lap("color_displacement")
    v, w = _visibility(target, vr, matches, layout, cfg, clock)

    delta = distance_score(matches.distance, cfg.distance_clip * diagonal(vs))
    nms = normal_match_score(n, matches.normal)
    kappa = np.where(ok, v * w * delta * nms, 0.0).astype(np.float32)
    terms = {name: float(x[ok].mean()) for name, x in (("v", v), ("w", w), ("delta", delta), ("nms", nms))}
    clock.lap("confidence")
    # a match as far as the clip or farther (δ = 0) is worthless by the paper's own score; kept, its
    # colour and displacement would be in the maps (a finger's ray that meets the thigh: a metre), so it
    # is inpainted like a texel without a match
    far = ok & (delta <= 0)
    known = tm.image(ok & ~far, fill=False)
    texture, displacement_map = layout.inpainter.fill([tm.image(colors), tm.image(displacement)], known)
    clock.lap("inpaint")

    stats = {
        "ok": True,
        "resolution": tm.resolution,
        "valid_texels": int(len(r)),
        "mean_confidence": float(kappa.mean()),
        "coverage_0.5": float(np.mean(kappa >= 0.5)),
        "matched": float(ok.mean()),
        "far_matches": float(far.mean()),
        "mean_terms_matched": terms,
        "cases": matches.counts(),
        "mean_match_distance_mm": float(matches.distance[ok].mean() * 1000),
        "registration": reg_stats,
        "seconds": {k: round(t, 4) for k, t in (clock.laps | {"total": clock.total()}).items()},
    }
    return FrameMaps(texture, displacement_map, tm.image(kappa), tm.image(w), tm.valid.copy(), stats)
