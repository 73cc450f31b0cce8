"""Photometric pose alignment: refine a frame's fit so that the scan's colours seen at the body's texels
agree with a reference texture, and the clothes' thickness over the body with the other frames' (beyond
the paper, which aligns by geometry only).

A geometric fit cannot see a limb's twist about its own axis nor a slide of the body along the surface,
but the scan's texture does, and so does the clothes' thickness where it varies (on a flat colour too).
A sample of the layout's texels k, the same in every frame (:func:`sample`), is looked at: where a frame
is confident, its body point p_k (shadow mesh, normal n_k) and bake displacement d_k look the scan up at
x_k = p_k + d_k; the joint rotations θ and a rigid change (ω, τ) of the root frame move p_k. Gauss–Newton
with the body linearised at the fit (:func:`avh.fit.refine.linearize`) minimises

    E = Σ_k κ_k ρ(|c(x_k) − c̄_k|² / σ_c²) + w_g Σ_k κ_k (m_k · (x_k − q_k))² / σ_g²
        + w_t Σ_k κ_k ρ((m'_k · (y_k − q'_k))² / (σ_t² + s_k²)) + w_p Σ_j |Δθ_j|² / σ_p²

where c is the scan's colour at the closest scan point q_k of x_k (m_k the scan's normal there), c̄ the
reference (the κ-weighted mean of the frames' colours at the sample), ρ a Cauchy kernel. The second term
keeps the body on the scan. The third, the thickness, puts on the scan (q'_k, m'_k: y_k's closest scan
point and its normal) the point y_k that lies d_k from p_k but with its part along n_k replaced by the
frames' κ-weighted mean offset δ̄_k = mean n_k · (x_k − p_k): a frame whose body sits elsewhere under the
clothes than the others' sees the thickness differ. The frames are those of the poses closest to this
frame's (:func:`pose_neighbours`), and s_k is the offsets' spread over them: the clothes move with the
pose (folds, a hem that rides up), and a reference of similar poses follows them where one of all the
frames would make the joints bend to iron the folds out; where the offset still varies, it pulls less.
The colour's gradient along the scan comes from the scan's texture atlas (central differences ``step``
apart along the surface, taken in the atlas through the UV map of the scan triangle: no further
closest-point queries) or, for a scan coloured per vertex, from its linear colours on the triangle. The
references are estimated again from the aligned frames (:func:`reference`) in each of the ``rounds``; the
thickness from the second round on, once the colours have brought large twists back (it holds the surface
where it is and would slow that down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import roma
import torch
from scipy.spatial.distance import cdist

from avh import checks
from avh.body import BodyModel
from avh.body.fit import FrameFit, posed_root
from avh.errors import AvhError
from avh.fit.refine import linearize
from avh.geometry.engine import RayEngine, tangent_frames
from avh.geometry.mesh import Mesh, interpolate, normalize, vertex_normals
from avh.geometry.texture import covered_sample
from avh.geometry.uv import TexelCoverage, TexelMap


@dataclass
class AlignConfig:
    """Settings of the photometric pose alignment (``--align pose``)."""

    rounds: int = 2
    """Times the reference texture is estimated from the frames (as aligned so far) and every frame is
    aligned to it."""
    iterations: int = 6
    """Gauss–Newton iterations per frame and round."""
    texels: int = 3000
    """Texels of the body's layout looked at (the same in every frame); those a frame sees with
    κ ≥ min_confidence take part."""
    colour_scale: float = 0.04
    """σ_c: scale of the Cauchy kernel on the colour residual (colours in [0, 1])."""
    geometry_scale: float = 0.002
    """σ_g (metres): scale of the point-to-plane term that keeps the body on the scan."""
    geometry_weight: float = 0.1
    """w_g: weight of the point-to-plane term."""
    thickness_scale: float = 0.0005
    """σ_t (metres): the thickness residual's scale where the frames agree on it exactly; a texel whose
    offset varies by s from frame to frame (folds that move with the pose) gets √(σ_t² + s²)."""
    thickness_weight: float = 3.0
    """w_t: weight of the thickness term, from the second round on (0: off)."""
    neighbours: int = 24
    """Each frame's thickness reference (δ̄, s) is made of the offsets of this many frames of the closest
    poses, itself among them (0: of all frames): the clothes' thickness in a pose is what similar poses
    show."""
    pose_sigma_deg: float = 1.0
    """σ_p: scale (degrees) of the prior on each joint's rotation change."""
    pose_weight: float = 0.001
    """w_p: weight of the pose prior, per joint, against the mean photometric term."""
    step: float = 0.001
    """Distance (metres) along the scan surface of the central differences of the colour."""
    min_confidence: float = 0.5
    """Texels of at least this κ take part."""
    scan_memory_mb: float = 2000.0
    """Scans kept in memory from one round to the next, up to this many MB in all (the others are read
    again in each round)."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(
            self,
            0,
            "rounds",
            "geometry_weight",
            "thickness_weight",
            "neighbours",
            "pose_weight",
            "scan_memory_mb",
        )
        checks.at_least(self, 1, "iterations", "texels")
        checks.positive(self, "colour_scale", "geometry_scale", "thickness_scale", "pose_sigma_deg", "step")
        checks.within(self, 0, 1, "min_confidence")


def sample(texels: TexelMap, n: int, seed: int = 0) -> np.ndarray:
    """(n,) sorted rows of ``texels``' valid texels (all of them if fewer): the texels the alignment
    looks at in every frame."""
    count = len(texels.texels)
    if count <= n:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).choice(count, n, replace=False))


@dataclass
class Lookup:
    """The scan at the closest points of some query points."""

    colour: np.ndarray
    """(N, 3) in [0, 1]."""
    point: np.ndarray
    normal: np.ndarray
    face: np.ndarray
    uv: np.ndarray | None
    """(N, 2) the atlas coordinates (None for a scan coloured per vertex)."""


class ScanColours:
    """Colours of a scan (root frame) at the closest scan point of any point, from its texture atlas or
    its vertex colours, and their gradient along the surface."""

    def __init__(self, scan: Mesh) -> None:
        if not (scan.has_texture or scan.has_colors):
            raise AvhError("the scan has neither a texture nor vertex colours: the alignment needs colour")
        self.vertices = np.asarray(scan.vertices, np.float64)
        self.faces = np.asarray(scan.faces, np.int64)
        self.engine = RayEngine(self.vertices.astype(np.float32), self.faces)
        self.colors: np.ndarray | None = None
        if scan.uv is not None and scan.uv_faces is not None and scan.texture is not None:
            self.uv = np.asarray(scan.uv, np.float32)
            self.uv_faces = np.asarray(scan.uv_faces, np.int64)
            self.texture = np.asarray(scan.texture)
            self.covered = TexelCoverage(self.uv, self.uv_faces, *self.texture.shape[:2])
        else:
            assert scan.colors is not None
            self.colors = np.asarray(scan.colors, np.float64) / 255.0

    def _colour(self, uv: np.ndarray) -> np.ndarray:
        return covered_sample(self.texture, self.covered, uv) / 255.0

    def at(self, points: np.ndarray) -> Lookup:
        """The scan at the closest scan points of ``points`` (N, 3)."""
        hits = self.engine.closest(points)
        assert hits.point is not None
        face = np.maximum(hits.face, 0)
        if self.colors is not None:
            colour = interpolate(self.colors, self.faces, hits.face, hits.bary.astype(np.float64))
            return Lookup(colour, hits.point, hits.normal, face, None)
        uv = interpolate(self.uv, self.uv_faces, hits.face, hits.bary)
        return Lookup(self._colour(uv), hits.point, hits.normal, face, uv)

    def _barycentric_map(self, face: np.ndarray) -> np.ndarray:
        """(N, 2, 3) ∂(β₁, β₂)/∂x within each triangle's plane, (EᵀE)⁻¹Eᵀ (0 for a degenerate one)."""
        corners = self.vertices[self.faces[face]]
        edges = np.stack([corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=2)  # (N,3,2)
        gram = np.einsum("nki,nkj->nij", edges, edges)
        det = gram[:, 0, 0] * gram[:, 1, 1] - gram[:, 0, 1] ** 2
        ok = det > 1e-24
        adjugate = [gram[:, 1, 1], -gram[:, 0, 1], -gram[:, 1, 0], gram[:, 0, 0]]
        inverse = np.stack(adjugate, 1).reshape(-1, 2, 2) / np.where(ok, det, 1.0)[:, None, None]
        return inverse @ edges.transpose(0, 2, 1) * ok[:, None, None]

    def gradient(self, look: Lookup, step: float) -> np.ndarray:
        """(N, 3, 3) ∂c/∂x at a lookup's points, zero along the normal. Vertex colours: exact (they are
        linear on a triangle); an atlas: central differences ``step`` apart along two tangents, taken in
        the atlas through each triangle's UV map."""
        barycentric = self._barycentric_map(look.face)
        if self.colors is not None:
            c = self.colors[self.faces[look.face]]  # (N, corner, channel)
            return np.stack([c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]], axis=2) @ barycentric
        assert look.uv is not None
        corner_uv = self.uv[self.uv_faces[look.face]].astype(np.float64)
        uv_edges = np.stack([corner_uv[:, 1] - corner_uv[:, 0], corner_uv[:, 2] - corner_uv[:, 0]], axis=2)
        uv_map = uv_edges @ barycentric  # (N, 2, 3) d(uv)/dx
        t1, t2 = tangent_frames(normalize(look.normal).astype(np.float64))
        dcdx = np.zeros((len(look.face), 3, 3))
        for t in (t1, t2):
            duv = np.einsum("nij,nj->ni", uv_map, t) * step
            slope = (self._colour(look.uv + duv) - self._colour(look.uv - duv)) / (2 * step)
            dcdx += slope[:, :, None] * t[:, None, :]
        return dcdx


def _skew_columns(points: np.ndarray) -> np.ndarray:
    """(N, 3, 3): ∂(ω × p)/∂ω = −[p]×, for small root rotations ω."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    zero = np.zeros_like(x)
    return -np.stack([np.stack([zero, -z, y], 1), np.stack([z, zero, -x], 1), np.stack([-y, x, zero], 1)], 1)


@dataclass
class _Thickness:
    """Where the thickness term puts the scan, and how firmly."""

    anchor: np.ndarray
    """(K, 3) y_k − p_k."""
    scale: np.ndarray
    """(K,) the residuals' scales √(σ_t² + s_k²)."""


@dataclass
class _Problem:
    """One frame's linearised texel points: x(Δ) = p + A Δ + d, Δ = (Δθ, ω, τ)."""

    p: np.ndarray
    jacobian: np.ndarray
    """(K, 3, P) ∂x/∂Δ."""
    d: np.ndarray
    weight: np.ndarray
    """(K,) κ, normalised to sum 1."""
    target: np.ndarray
    n_pose: int
    thickness: _Thickness | None
    """None: no thickness term."""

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
    thickness: _Thickness | None,
) -> _Problem:
    rest, jac = linearize(
        body,
        torch.as_tensor(pose, dtype=torch.float64),
        torch.as_tensor(shape, dtype=torch.float64),
        False,
        1e-3,
    )
    m = texels.matrix[rows]
    p = np.asarray(m @ rest.numpy(), np.float64)
    n_pose = jac.shape[-1]
    jp = np.asarray(m @ jac.numpy().reshape(len(rest), -1), np.float64).reshape(len(rows), 3, n_pose)
    rigid = np.concatenate([_skew_columns(p), np.broadcast_to(np.eye(3), (len(rows), 3, 3))], axis=2)
    jacobian = np.concatenate([jp, rigid], axis=2)
    return _Problem(p, jacobian, displacement, weight / weight.sum(), target, n_pose, thickness)


@dataclass
class _State:
    """The energy at some Δ and what Gauss–Newton needs there."""

    energy: float
    residual: np.ndarray
    """(K, 3) colour residuals."""
    robust: np.ndarray
    """(K,) the Cauchy kernel's weights (times κ)."""
    geometry: np.ndarray
    """(K,) point-to-plane residuals / σ_g."""
    look: Lookup
    thickness: np.ndarray
    """(K,) thickness residuals over their scales (zero without the term)."""
    thickness_robust: np.ndarray
    """(K,) their Cauchy kernel's weights (times κ and w_t)."""
    thickness_normal: np.ndarray
    """(K, 3) m'_k over the residuals' scales."""


def _state(problem: _Problem, colours: ScanColours, delta: np.ndarray, config: AlignConfig) -> _State:
    x = problem.points(delta)
    look = colours.at(x)
    r = look.colour - problem.target
    s2 = (r * r).sum(1) / config.colour_scale**2
    geo = np.einsum("ij,ij->i", look.normal, x - look.point) / config.geometry_scale
    w = problem.weight
    pose = delta[: problem.n_pose].reshape(-1, 3)
    prior = config.pose_weight * (pose**2).sum() / np.radians(config.pose_sigma_deg) ** 2
    energy = float((w * np.log1p(s2)).sum() + config.geometry_weight * (w * geo * geo).sum() + prior)
    thick, thick_normal = np.zeros(len(x)), np.zeros_like(x)
    if problem.thickness is not None:
        y = problem.p + problem.jacobian @ delta + problem.thickness.anchor
        near = colours.engine.closest(y)
        assert near.point is not None
        thick_normal = near.normal.astype(np.float64) / problem.thickness.scale[:, None]
        thick = np.einsum("ij,ij->i", thick_normal, y - near.point)
    t2 = thick * thick
    energy += config.thickness_weight * float((w * np.log1p(t2)).sum())
    robust = config.thickness_weight * w / (1.0 + t2)
    return _State(energy, r, w / (1.0 + s2), geo, look, thick, robust, thick_normal)


def align_pose(
    problem: _Problem, colours: ScanColours, config: AlignConfig
) -> tuple[np.ndarray, dict[str, float]]:
    """Δ = (Δθ, ω, τ) that aligns the texels' colours to the reference (Levenberg–Marquardt steps)."""
    n = problem.jacobian.shape[2]
    delta = np.zeros(n)
    prior = np.zeros(n)
    prior[: problem.n_pose] = config.pose_weight / np.radians(config.pose_sigma_deg) ** 2
    state = _state(problem, colours, delta, config)
    start, damping = state.energy, 1e-3
    wg = config.geometry_weight * problem.weight
    for _ in range(config.iterations):
        dcdx = colours.gradient(state.look, config.step)
        jc = np.einsum("kcj,kjp->kcp", dcdx, problem.jacobian).reshape(-1, n) / config.colour_scale
        jg = np.einsum("kj,kjp->kp", state.look.normal.astype(np.float64), problem.jacobian)
        jg /= config.geometry_scale
        sc = np.repeat(state.robust, 3)
        jt = np.einsum("kj,kjp->kp", state.thickness_normal, problem.jacobian)
        wt = state.thickness_robust
        h = (jc * sc[:, None]).T @ jc + (jg * wg[:, None]).T @ jg + (jt * wt[:, None]).T @ jt + np.diag(prior)
        g = (jc * sc[:, None]).T @ (state.residual / config.colour_scale).ravel()
        g += (jg * wg[:, None]).T @ state.geometry + (jt * wt[:, None]).T @ state.thickness + prior * delta
        while damping < 1e6:
            trial = delta - np.linalg.solve(h + damping * np.diag(np.diag(h) + 1e-12), g)
            moved = _state(problem, colours, trial, config)
            if moved.energy < state.energy:
                delta, state = trial, moved
                damping = max(damping / 3, 1e-6)
                break
            damping *= 4
        else:
            break
    return delta, {"energy_before": start, "energy_after": state.energy}


def aligned_fit(fit: FrameFit, delta: np.ndarray, n_pose: int) -> FrameFit:
    """The fit moved by Δ = (Δθ, ω, τ): joint rotations θ + Δθ; the root frame turned by ω and moved by τ
    (in its own axes), so world = s R (R_ω p + τ) + t."""
    pose = fit.pose + delta[:n_pose].reshape(-1, 3).astype(np.float32)
    rotation = roma.rotvec_to_rotmat(torch.as_tensor(fit.global_rotation, dtype=torch.float64))
    turn = roma.rotvec_to_rotmat(torch.as_tensor(delta[n_pose : n_pose + 3], dtype=torch.float64))
    global_rotation = roma.rotmat_to_rotvec(rotation @ turn).numpy().astype(np.float32)
    move = fit.scale * (rotation.numpy() @ delta[n_pose + 3 :])
    return FrameFit(pose, global_rotation, (fit.translation + move).astype(np.float32), fit.scale)


@dataclass
class Seen:
    """A frame's bake at the sample rows: all the alignment keeps of its maps."""

    kappa: np.ndarray
    """(S,) confidence κ."""
    displacement: np.ndarray
    """(S, 3) the bake's displacement d (root frame)."""
    colour: np.ndarray
    """(S, 3) the baked texture in [0, 1]: the frame's colours with the fit it was baked with, for the
    first reference."""

    @classmethod
    def of(cls, texels: TexelMap, rows: np.ndarray, maps: dict[str, np.ndarray]) -> Seen:
        """From a frame's maps (as :func:`~avh.bake.maps.read_maps` gives them)."""
        flat = texels.texels[rows]
        return cls(
            maps["confidence"][0].ravel()[flat].astype(np.float64),
            maps["displacement"].transpose(1, 2, 0).reshape(-1, 3)[flat].astype(np.float64),
            maps["texture"].reshape(3, -1)[:, flat].T / 255.0,
        )


def align_frame(
    body: BodyModel,
    shape: np.ndarray,
    fit: FrameFit,
    scan_root: Mesh,
    texels: TexelMap,
    rows: np.ndarray,
    seen: Seen,
    reference: np.ndarray,
    config: AlignConfig,
    thickness: np.ndarray | None = None,
) -> tuple[FrameFit, np.ndarray, np.ndarray, dict[str, float]]:
    """The fit of one frame aligned to the ``reference`` colours (S, 3) at the sample ``rows`` (NaN where
    unknown) and, unless None, to the frames' ``thickness`` (S, 2: the mean offset δ̄ and its spread s,
    :func:`thickness_reference`); and the frame's colours and
    offsets δ there with the aligned fit (for the next references): ``scan_root`` is the scan in the
    fit's root frame, ``seen`` the frame's bake with that fit."""
    kappa, displacement = seen.kappa, seen.displacement
    use = np.flatnonzero((kappa >= config.min_confidence) & np.isfinite(reference).all(axis=1))
    colours = ScanColours(scan_root)
    stats: dict[str, float] = {"texels": float(len(use))}
    delta = np.zeros(3 * len(body.pose_joints) + 6)
    if len(use):
        term = None
        if thickness is not None and config.thickness_weight > 0:
            n = texel_normals(body, shape, fit.pose, texels, rows[use])
            d, (mean, s) = displacement[use], thickness[use].T
            anchor = d + (mean - np.einsum("ij,ij->i", n, d))[:, None] * n
            term = _Thickness(anchor, np.sqrt(config.thickness_scale**2 + s * s))
        problem = _problem(
            body,
            shape,
            fit.pose,
            texels,
            rows[use],
            displacement[use],
            kappa[use],
            reference[use],
            term,
        )
        delta, found = align_pose(problem, colours, config)
        stats |= found
    n_pose = 3 * len(body.pose_joints)
    stats["pose_change_deg"] = float(np.degrees(np.linalg.norm(delta[:n_pose].reshape(-1, 3), axis=1)).mean())
    aligned = aligned_fit(fit, delta, n_pose)
    # the aligned body in the old root frame (R_ω p + τ), where the scan is
    turn = roma.rotvec_to_rotmat(torch.as_tensor(delta[n_pose : n_pose + 3])).numpy()
    p = texels.matrix[rows] @ posed_root(body, shape, aligned.pose).astype(np.float64)
    p, moved = p @ turn.T + delta[n_pose + 3 :], displacement @ turn.T
    look = colours.at(p + moved)
    normal = texel_normals(body, shape, aligned.pose, texels, rows) @ turn.T
    return aligned, look.colour, np.einsum("ij,ij->i", normal, look.point - p), stats


def texel_normals(
    body: BodyModel, shape: np.ndarray, pose: np.ndarray, texels: TexelMap, rows: np.ndarray
) -> np.ndarray:
    """(S, 3) unit normals of the body in ``pose`` (root frame) at the layout's texel ``rows``."""
    posed = posed_root(body, shape, pose).astype(np.float64)
    return np.asarray(normalize(texels.matrix[rows] @ vertex_normals(posed, body.faces)), np.float64)


def thickness_reference(offsets: list[np.ndarray], weights: list[np.ndarray]) -> np.ndarray:
    """(S, 2) the κ-weighted mean of the frames' offsets (S,) with weights (S,) and their spread (the
    weighted standard deviation); NaN where no frame has weight."""
    moments = reference([np.stack([o, o * o], axis=1) for o in offsets], weights)
    mean = moments[:, 0]
    return np.stack([mean, np.sqrt(np.maximum(moments[:, 1] - mean * mean, 0.0))], axis=1)


def pose_neighbours(poses: np.ndarray, count: int) -> np.ndarray:
    """(F, min(count, F)) for each of F poses (F, J, 3, axis-angle) the rows of the ``count`` closest
    (each itself first), by the chordal distance of the joints' rotations; ``count`` 0: all of them."""
    rotations = roma.rotvec_to_rotmat(torch.as_tensor(np.asarray(poses, np.float64)))
    flat = rotations.reshape(len(poses), 9 * np.shape(poses)[1]).numpy()
    distance = cdist(flat, flat, "sqeuclidean")  # (F, F): a long capture's frames, no (F, F, 9J)
    np.fill_diagonal(distance, -1.0)
    order = np.argsort(distance, axis=1, kind="stable")
    return order[:, : count or len(poses)]


def reference(colours: list[np.ndarray], weights: list[np.ndarray]) -> np.ndarray:
    """(S, 3) the κ-weighted mean of the frames' colours (S, 3) with weights (S,); NaN where no frame
    has weight."""
    total = np.sum([w[:, None] * c for c, w in zip(colours, weights, strict=True)], axis=0)
    weight = np.sum(weights, axis=0)
    return np.where(weight[:, None] > 0, total / np.maximum(weight, 1e-12)[:, None], np.nan)
