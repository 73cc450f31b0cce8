"""Bake quality against a synthetic capture's ground truth (texture PSNR, surface error, coverage), and
where the surface error is: its normal and tangential parts per body region, and the part of it common
to every frame (an offset of the texel's point that no frame's alignment sees); on any capture, how well
the frames' textures agree with each other (:func:`frame_agreement`)."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from avh.capture.truth import Truth
from avh.geometry.mesh import normalize, vertex_normals
from avh.geometry.uv import TexelMap

CONFIDENT = 0.5
"""κ at or above this counts as a confident texel (the issue's and the paper's figures)."""


def psnr(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """PSNR (dB) of two [0, 1] images over ``mask``; inf if they agree exactly, nan if the mask is empty."""
    if not mask.any():
        return float("nan")
    mse = float(np.mean((a[mask] - b[mask]) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


@dataclass
class SurfaceFrames:
    """Per texel, the body surface's orthonormal frame (rows: t_u along the layout's +u, t_v, the normal
    n), and the body region of the texel (:mod:`avh.body.regions`)."""

    axes: np.ndarray
    """(R, R, 3, 3) float32; zero outside the layout."""
    region: np.ndarray
    """(R, R) int64 index into ``names``; -1 outside the layout."""
    names: Sequence[str]


def surface_frames(
    vertices: np.ndarray,
    faces: np.ndarray,
    uv: np.ndarray,
    uv_faces: np.ndarray,
    texels: TexelMap,
    vertex_region: np.ndarray,
    names: Sequence[str],
) -> SurfaceFrames:
    """The texels' surface frames on the body mesh ``vertices`` (its UV layout ``uv``/``uv_faces``,
    sampled by ``texels``): n the interpolated vertex normal, t_u the face's ∂p/∂u made orthogonal to n;
    each texel's region is that of its face's corner nearest to it."""
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    t = np.asarray(uv, np.float64)[uv_faces]
    du1, dv1, du2, dv2 = (
        t[:, 1, 0] - t[:, 0, 0],
        t[:, 1, 1] - t[:, 0, 1],
        t[:, 2, 0] - t[:, 0, 0],
        t[:, 2, 1] - t[:, 0, 1],
    )
    det = du1 * dv2 - du2 * dv1
    dp_du = (e1 * dv2[:, None] - e2 * dv1[:, None]) / np.where(np.abs(det) > 1e-20, det, 1.0)[:, None]
    face = texels.texel_faces
    n = normalize(texels.sample(vertex_normals(v, f)))
    tu = dp_du[face] - np.einsum("ij,ij->i", dp_du[face], n)[:, None] * n
    tu = normalize(tu)
    axes = np.stack([tu, np.cross(n, tu), n], axis=1).astype(np.float32)
    corner = texels.bary.reshape(-1, 3)[texels.texels].argmax(axis=1)
    region = np.asarray(vertex_region, np.int64)[f[face, corner]]
    return SurfaceFrames(texels.image(axes), texels.image(region, fill=-1), list(names))


def local_error(points: np.ndarray, truth: Truth, frames: SurfaceFrames, mask: np.ndarray) -> np.ndarray:
    """(R, R, 3) float32 error of the baked surface points (R, R, 3) against the truth, mm, in the texel's
    frame (t_u, t_v, n); NaN outside ``mask``."""
    local = np.einsum("...ij,...j->...i", frames.axes, points - truth.position) * 1000.0
    return np.where(mask[..., None], local, np.nan).astype(np.float32)


def error_split(local_mm: np.ndarray, frames: SurfaceFrames) -> dict[str, float]:
    """Mean |normal| and |tangential| parts (mm) of a local error map (:func:`local_error`), overall and
    per region (NaN where a region has no texel)."""
    known = np.isfinite(local_mm[..., 0])
    normal = np.abs(local_mm[..., 2])
    tangential = np.linalg.norm(local_mm[..., :2], axis=-1)
    out = {}
    for name, mask in [("", known)] + [
        (f"_{r}", known & (frames.region == k)) for k, r in enumerate(frames.names)
    ]:
        out[f"surface_error_normal_mm{name}"] = float(normal[mask].mean()) if mask.any() else float("nan")
        out[f"surface_error_tangential_mm{name}"] = (
            float(tangential[mask].mean()) if mask.any() else float("nan")
        )
    return out


def common_offset(local_maps: Callable[[], Iterable[np.ndarray]]) -> dict[str, float]:
    """The part of the frames' local error maps (``local_maps()`` yields them; it is called twice) that
    they share: per texel the mean error over the frames that measured it (texels that two or more
    did), and the mean |tangential| and |normal| of that common part and of what is left of each frame's
    error (mm), over every frame's measured texels."""
    total: np.ndarray | None = None
    count: np.ndarray | None = None
    for local in local_maps():
        known = np.isfinite(local[..., 0])
        total = (0.0 if total is None else total) + np.where(known[..., None], local, 0.0)
        count = (0 if count is None else count) + known
    if total is None or count is None or not (count >= 2).any():
        return {}
    common = total / np.maximum(count, 1)[..., None]
    sums = np.zeros(4)
    n = 0
    for local in local_maps():
        use = np.isfinite(local[..., 0]) & (count >= 2)
        rest = (local - common)[use]
        sums += [
            np.linalg.norm(common[use][:, :2], axis=1).sum(),
            np.abs(common[use][:, 2]).sum(),
            np.linalg.norm(rest[:, :2], axis=1).sum(),
            np.abs(rest[:, 2]).sum(),
        ]
        n += int(use.sum())
    names = ("common_tangential_mm", "common_normal_mm", "per_frame_tangential_mm", "per_frame_normal_mm")
    return {name: float(value / max(n, 1)) for name, value in zip(names, sums, strict=True)}


def frame_agreement(frames: Callable[[], Iterable[tuple[np.ndarray, np.ndarray]]]) -> float | None:
    """How well the frames' textures agree, in dB: the mean over the frames of the PSNR of a frame's
    texture against the κ-weighted mean of the other frames' textures, over its texels of κ ≥ 0.5 that
    the others see with a summed κ ≥ 0.5. ``frames()`` yields each frame's (texture (R, R, 3) uint8,
    κ (R, R)); it is called twice. A misalignment that differs from frame to frame lowers it, an offset
    common to all frames does not, and it needs no ground truth. None with fewer than two frames."""
    total: np.ndarray | None = None
    weight: np.ndarray | None = None
    for texture, kappa in frames():
        k = np.asarray(kappa, np.float64)
        total = (0.0 if total is None else total) + k[..., None] * texture
        weight = (0.0 if weight is None else weight) + k
    if total is None or weight is None:
        return None
    values = []
    for texture, kappa in frames():
        k = np.asarray(kappa, np.float64)
        rest = weight - k
        others = (total - k[..., None] * texture) / np.maximum(rest, 1e-12)[..., None]
        use = (k >= CONFIDENT) & (rest >= CONFIDENT)
        values.append(psnr(texture / 255.0, others / 255.0, use))
    known = [v for v in values if not np.isnan(v)]  # inf: a frame the others reproduce exactly
    return float(np.mean(known)) if len(values) >= 2 and known else None


def frame_metrics(
    texture: np.ndarray,
    displacement: np.ndarray,
    confidence: np.ndarray,
    valid: np.ndarray,
    shadow_points: np.ndarray,
    truth: Truth,
    frames: SurfaceFrames | None = None,
) -> tuple[dict[str, float], np.ndarray | None]:
    """The issue's per-frame figures: texture PSNR over κ ≥ 0.5 and over all valid texels, the surface
    point error |s + d − true| (mean and 95th percentile, mm) over κ ≥ 0.5, and the coverage (share of
    valid texels with κ ≥ 0.5); with the texels' surface ``frames``, its normal and tangential parts per
    region (:func:`error_split`), and the local error map (else None). ``texture`` is uint8;
    ``shadow_points`` is s, (R, R, 3)."""
    valid = valid & truth.valid
    confident = valid & (confidence >= CONFIDENT)
    tex = texture.astype(np.float32) / 255.0
    points = shadow_points + displacement
    error_mm = np.linalg.norm(points - truth.position, axis=2)[confident] * 1000.0
    metrics = {
        "psnr_confident_db": psnr(tex, truth.texture, confident),
        "psnr_valid_db": psnr(tex, truth.texture, valid),
        "surface_error_mean_mm": float(error_mm.mean()) if error_mm.size else float("nan"),
        "surface_error_p95_mm": float(np.percentile(error_mm, 95)) if error_mm.size else float("nan"),
        "coverage": float(confident.sum() / max(valid.sum(), 1)),
    }
    if frames is None:
        return metrics, None
    local = local_error(points, truth, frames, confident)
    return metrics | error_split(local, frames), local


def summarize(per_frame: dict[int, dict[str, float]]) -> dict[str, float]:
    """Mean of each figure over the frames that have it (finite values only)."""
    keys = sorted({k for m in per_frame.values() for k in m})
    out = {}
    for key in keys:
        values = np.array([m[key] for m in per_frame.values() if key in m], dtype=np.float64)
        values = values[np.isfinite(values)]
        out[key] = float(values.mean()) if values.size else float("nan")
    return out
