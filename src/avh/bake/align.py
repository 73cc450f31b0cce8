"""Photometric pose alignment: refine a frame's fit so that the scan's colours seen at the body's texels
agree with a reference texture (beyond the paper, which aligns by geometry only).

A geometric fit cannot see a limb's twist about its own axis nor a slide of the body along the surface,
but the scan's texture does. For one frame, a sample of its confident texels k (body points p_k of the
shadow mesh, the bake's displacement d_k) look the scan up at x_k = p_k + d_k; the joint rotations θ and
a rigid change (ω, τ) of the root frame move p_k. Gauss–Newton with the body linearised at the fit
(:func:`avh.fit.refine.linearize`) minimises

    E = Σ_k κ_k ρ(|c(x_k) − c̄_k|² / σ_c²) + w_g Σ_k κ_k (n_k · (x_k − q_k))² / σ_g² + w_p Σ_j |Δθ_j|² / σ_p²

where c is the scan's colour at the closest scan point q_k, c̄ the reference (the κ-weighted mean of
the frames' textures), ρ a Cauchy kernel, and the colour gradient along the scan surface comes from
central differences of lookups ``step`` apart. The reference is estimated again from the aligned frames
(:func:`reference`) ``rounds`` times.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch

from avh import checks
from avh.body import BodyModel
from avh.body.fit import FrameFit, posed_root
from avh.fit.refine import linearize
from avh.geometry.engine import RayEngine, tangent_frames
from avh.geometry.mesh import Mesh, interpolate, normalize
from avh.geometry.texture import atlas_sample
from avh.geometry.uv import TexelMap


@dataclass
class AlignConfig:
    """Settings of the photometric pose alignment (``--align pose``)."""

    rounds: int = 2
    """Times the reference texture is estimated from the frames (as aligned so far) and every frame is
    aligned to it."""
    iterations: int = 10
    """Gauss–Newton iterations per frame and round."""
    texels: int = 6000
    """Confident texels sampled per frame for the photometric term."""
    colour_scale: float = 0.08
    """σ_c: scale of the Cauchy kernel on the colour residual (colours in [0, 1])."""
    geometry_scale: float = 0.002
    """σ_g (metres): scale of the point-to-plane term that keeps the body on the scan."""
    geometry_weight: float = 0.1
    """w_g: weight of the point-to-plane term."""
    pose_sigma_deg: float = 1.0
    """σ_p: scale (degrees) of the prior on each joint's rotation change."""
    pose_weight: float = 0.01
    """w_p: weight of the pose prior, per joint, against the mean photometric term."""
    step: float = 0.001
    """Distance (metres) along the scan surface of the central differences of the colour."""
    min_confidence: float = 0.5
    """Texels of at least this κ take part."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 0, "rounds", "geometry_weight", "pose_weight")
        checks.at_least(self, 1, "iterations", "texels")
        checks.positive(self, "colour_scale", "geometry_scale", "pose_sigma_deg", "step")
        checks.within(self, 0, 1, "min_confidence")


class ScanColours:
    """Colours of a textured scan (root frame) at the closest scan point of any point, in [0, 1]."""

    def __init__(self, scan: Mesh) -> None:
        assert scan.uv is not None and scan.uv_faces is not None and scan.texture is not None
        self.scan = scan
        self.engine = RayEngine(np.asarray(scan.vertices, np.float32), np.asarray(scan.faces, np.int64))

    def at(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) colours at the closest scan points of ``points``, those points and their normals."""
        hits = self.engine.closest(points)
        assert hits.point is not None and self.scan.uv is not None and self.scan.uv_faces is not None
        uv = interpolate(np.asarray(self.scan.uv, np.float32), self.scan.uv_faces, hits.face, hits.bary)
        colour = atlas_sample(np.asarray(self.scan.texture), self.scan.uv, self.scan.uv_faces, uv) / 255.0
        return colour, hits.point, hits.normal


def _skew_columns(points: np.ndarray) -> np.ndarray:
    """(N, 3, 3): ∂(ω × p)/∂ω = −[p]×, for small root rotations ω."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    zero = np.zeros_like(x)
    return -np.stack([np.stack([zero, -z, y], 1), np.stack([z, zero, -x], 1), np.stack([-y, x, zero], 1)], 1)


@dataclass
class _Problem:
    """One frame's linearised texel points: x(Δ) = p + A Δ + d, Δ = (Δθ, ω, τ)."""

    p: np.ndarray
    jacobian: np.ndarray
    """(K, 3, P) ∂x/∂Δ."""
    d: np.ndarray
    weight: np.ndarray
    target: np.ndarray
    n_pose: int

    def points(self, delta: np.ndarray) -> np.ndarray:
        return self.p + self.jacobian @ delta + self.d


def _problem(
    body: BodyModel,
    shape: np.ndarray,
    pose: np.ndarray,
    texels: TexelMap,
    rows: np.ndarray,
    displacement: np.ndarray,
    weight: np.ndarray,
    target: np.ndarray,
    step: float,
) -> _Problem:
    rest, jac = linearize(
        body,
        torch.as_tensor(pose, dtype=torch.float64),
        torch.as_tensor(shape, dtype=torch.float64),
        False,
        step,
    )
    m = texels.matrix[rows]
    p = np.asarray(m @ rest.numpy(), np.float64)
    n_pose = jac.shape[-1]
    jp = np.asarray(m @ jac.numpy().reshape(len(rest), -1), np.float64).reshape(len(rows), 3, n_pose)
    rigid = np.concatenate([_skew_columns(p), np.broadcast_to(np.eye(3), (len(rows), 3, 3))], axis=2)
    return _Problem(p, np.concatenate([jp, rigid], axis=2), displacement, weight, target, n_pose)


def _energy_terms(
    problem: _Problem, colours: ScanColours, delta: np.ndarray, config: AlignConfig
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The energy at ``delta`` and what Gauss–Newton needs there: colour residuals, their robust weights,
    the point-to-plane residuals and the scan normals."""
    x = problem.points(delta)
    colour, q, normal = colours.at(x)
    r = colour - problem.target
    s2 = (r * r).sum(1) / config.colour_scale**2
    geo = np.einsum("ij,ij->i", normal, x - q) / config.geometry_scale
    w = problem.weight / problem.weight.sum()
    pose = delta[: problem.n_pose].reshape(-1, 3)
    prior = config.pose_weight * (pose**2).sum(1).sum() / np.radians(config.pose_sigma_deg) ** 2
    energy = float((w * np.log1p(s2)).sum() + config.geometry_weight * (w * geo * geo).sum() + prior)
    return energy, r, w / (1.0 + s2), geo, normal


def align_pose(
    problem: _Problem, colours: ScanColours, config: AlignConfig
) -> tuple[np.ndarray, dict[str, float]]:
    """Δ = (Δθ, ω, τ) that aligns the texels' colours to the reference (Levenberg–Marquardt steps)."""
    n = problem.jacobian.shape[2]
    delta = np.zeros(n)
    prior = np.zeros(n)
    prior[: problem.n_pose] = config.pose_weight / np.radians(config.pose_sigma_deg) ** 2
    energy, r, wc, geo, normal = _energy_terms(problem, colours, delta, config)
    start, damping = energy, 1e-3
    for _ in range(config.iterations):
        x = problem.points(delta)
        t1, t2 = tangent_frames(normalize(normal).astype(np.float64))
        grad = []
        for t in (t1, t2):
            plus, _, _ = colours.at(x + config.step * t)
            minus, _, _ = colours.at(x - config.step * t)
            grad.append((plus - minus) / (2 * config.step))
        # ∂c/∂x = Σ_t ∂c/∂t tᵀ (colour changes only along the surface): (K, 3, 3)
        dcdx = np.einsum("kc,kj->kcj", grad[0], t1) + np.einsum("kc,kj->kcj", grad[1], t2)
        jac = problem.jacobian
        jc = (
            sum(dcdx[:, :, j, None] * jac[:, None, j, :] for j in range(3)).reshape(-1, n)
            / config.colour_scale
        )
        jg = sum(normal[:, j, None] * jac[:, j, :] for j in range(3)) / config.geometry_scale
        wg = config.geometry_weight * problem.weight / problem.weight.sum()
        sc = np.repeat(wc, 3)
        h = (jc * sc[:, None]).T @ jc + (jg * wg[:, None]).T @ jg
        g = (jc * sc[:, None]).T @ (r / config.colour_scale).ravel() + (jg * wg[:, None]).T @ geo
        h += np.diag(prior)
        g += prior * delta
        while damping < 1e6:
            trial = delta - np.linalg.solve(h + damping * np.diag(np.diag(h) + 1e-12), g)
            e, r2, wc2, geo2, normal2 = _energy_terms(problem, colours, trial, config)
            if e < energy:
                delta, energy, r, wc, geo, normal = trial, e, r2, wc2, geo2, normal2
                damping = max(damping / 3, 1e-6)
                break
            damping *= 4
        else:
            break
    return delta, {"energy_before": start, "energy_after": energy}


def aligned_fit(fit: FrameFit, delta: np.ndarray, n_pose: int) -> FrameFit:
    """The fit moved by Δ = (Δθ, ω, τ): joint rotations θ + Δθ; the root frame turned by ω and moved by τ
    (in its own axes), so world = s R (R_ω p + τ) + t."""
    pose = fit.pose + delta[:n_pose].reshape(-1, 3).astype(np.float32)
    rotation = roma.rotvec_to_rotmat(torch.as_tensor(fit.global_rotation, dtype=torch.float64))
    turn = roma.rotvec_to_rotmat(torch.as_tensor(delta[n_pose : n_pose + 3], dtype=torch.float64))
    global_rotation = roma.rotmat_to_rotvec(rotation @ turn).numpy().astype(np.float32)
    move = fit.scale * (rotation.numpy() @ delta[n_pose + 3 :])
    return FrameFit(pose, global_rotation, (fit.translation + move).astype(np.float32), fit.scale)


def align_frame(
    body: BodyModel,
    shape: np.ndarray,
    fit: FrameFit,
    scan_root: Mesh,
    texels: TexelMap,
    maps: dict[str, np.ndarray],
    reference: np.ndarray,
    config: AlignConfig,
    seed: int = 0,
) -> tuple[FrameFit, dict[str, float]]:
    """The fit of one frame aligned to the ``reference`` texture ((R, R, 3) in [0, 1], NaN where
    unknown): ``scan_root`` is the scan in the fit's root frame, ``maps`` the frame's bake with that fit
    (``confidence``, ``displacement`` as :func:`~avh.bake.maps.read_maps` gives them)."""
    flat = texels.texels
    kappa = maps["confidence"][0].ravel()[flat]
    known = np.isfinite(reference.reshape(-1, 3)[flat]).all(axis=1)
    rows = np.flatnonzero((kappa >= config.min_confidence) & known)
    if len(rows) > config.texels:
        rows = np.sort(np.random.default_rng(seed).choice(rows, config.texels, replace=False))
    displacement = maps["displacement"].transpose(1, 2, 0).reshape(-1, 3)[flat[rows]].astype(np.float64)
    target = reference.reshape(-1, 3)[flat[rows]].astype(np.float64)
    problem = _problem(body, shape, fit.pose, texels, rows, displacement, kappa[rows], target, 1e-3)
    delta, stats = align_pose(problem, ScanColours(scan_root), config)
    stats["texels"] = float(len(rows))
    stats["pose_change_deg"] = float(
        np.degrees(np.linalg.norm(delta[: problem.n_pose].reshape(-1, 3), axis=1)).mean()
    )
    return aligned_fit(fit, delta, problem.n_pose), stats


def frame_colours(
    body: BodyModel,
    shape: np.ndarray,
    fit: FrameFit,
    scan_root: Mesh,
    texels: TexelMap,
    maps: dict[str, np.ndarray],
) -> np.ndarray:
    """(N, 3) the scan's colours seen at every valid texel with the fit's body (points p + d), in [0, 1]:
    the frame's texture as a bake with that fit would see it, for the reference."""
    p = texels.sample(posed_root(body, shape, fit.pose)).astype(np.float64)
    d = maps["displacement"].transpose(1, 2, 0).reshape(-1, 3)[texels.texels]
    colour, _, _ = ScanColours(scan_root).at(p + d)
    return colour


def reference(colours: list[np.ndarray], weights: list[np.ndarray], texels: TexelMap) -> np.ndarray:
    """(R, R, 3) the κ-weighted mean of the frames' texel colours (N, 3) with weights (N,); NaN where no
    frame has weight."""
    total = np.sum([w[:, None] * c for c, w in zip(colours, weights, strict=True)], axis=0)
    weight = np.sum(weights, axis=0)
    mean = np.where(weight[:, None] > 0, total / np.maximum(weight, 1e-12)[:, None], np.nan)
    return texels.image(mean.astype(np.float32), fill=np.nan)
