"""Refine body fits to scans: per frame pose, global rotation and translation; optionally one shape, and
one pose offset, shared by several frames.

The body is linearised around the current estimate in its root frame (the pose's exact Jacobian where the
body model gives it, else finite differences; the shape's by finite differences), the global rotation and
translation are applied exactly.
Each *round* finds correspondences on the current body (its valid vertices → closest scan points, and
scan samples → closest body points), then minimises, with L-BFGS on the linearised body,

    E = mean ρ(r_body→scan) + w_s · mean ρ(r_scan→body) + w_p · Σ_j |θ_j − θ⁰_j|² / (J σ_p²)
        [+ w_β · Σ_k (β_k − β⁰_k)² / (K σ_β²) when the shape is refined]
        [+ w_o · Σ_j |o_j|² / (J σ_p²) when the pose offset is refined]

where r is a point-to-plane distance signed positive where the body lies outside the scan, ρ a
Geman–McClure kernel that ignores the first ``clothes_tolerance`` metres of body-inside-scan distance
(the clothes are outside the body; a symmetric kernel would pull the body onto the cloth), and θ⁰, β⁰
the provided pose and shape. The next round relinearises at the result.

The *pose offset* o is a rotation per joint that every frame's provided pose shares, in the parent's
frame (``R_j ← exp(o_j) R_j``): a fitter's systematic error. Held apart from each frame's own change θ − θ⁰
(which the pose prior holds), it is estimated from all the frames together, so the prior does not pull
every frame back to the shared error; with the shape it also stops the two trading off against each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import roma
import torch

from avh import checks
from avh.body import BodyModel
from avh.body.base import PoseJacobian
from avh.body.fit import FrameFit, posed_world
from avh.errors import AvhError
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import Mesh, vertex_normals
from avh.parallel import one_thread


@dataclass
class FitConfig:
    """Settings of ``avh fit`` (defaults: what ``benchmarks/fit_synthetic.py`` measured best)."""

    rounds: int = 4
    """Correspondence rounds per frame: closest points are found again and the body relinearised."""
    iterations: int = 30
    """L-BFGS iterations per round (on the linearised body: cheap)."""
    pose_sigma_deg: float = 1.0
    """σ of the prior on each joint's rotation change from the provided fit, degrees."""
    pose_weight: float = 0.01
    """Weight of the pose prior against the data term (a mean of kernel values in [0, 1))."""
    kernel_scale: float = 0.01
    """Geman–McClure scale (metres) of the data term."""
    clothes_tolerance: float = 0.01
    """Body-inside-scan distances up to this (metres) cost nothing: room for the clothes."""
    shape_clothes_tolerance: float = 0.03
    """The same room in the shared shape's step: wider, so that loose clothes do not pull the shape
    outwards (benchmarks/RESULTS.md, "The shared shape's clothes tolerance")."""
    scan_weight: float = 0.5
    """Weight of the scan → body term (completeness) against the body → scan term."""
    scan_samples: int = 5000
    """Scan points sampled for the scan → body term."""
    max_distance: float = 0.08
    """Correspondences farther apart than this (metres) are dropped."""
    min_normal_dot: float = 0.5
    """Correspondences whose normals disagree more than this (cosine) are dropped."""
    shape_frames: int = 12
    """Frames (spread over the capture, not broken ones) that estimate the shared shape; 0 keeps the
    provided shape."""
    shape_sigma: float = 0.005
    """σ of the prior on each shape value's change from the provided shape."""
    shape_weight: float = 0.0001
    """Weight of the shape prior (weak: phenotypes trade off against each other; the data decide)."""
    pose_offset: bool = True
    """Estimate, in the shape step, a pose offset that every provided fit shares (a rotation per joint)
    and take it out of every frame's provided fit before refining it."""
    offset_weight: float = 0.0001
    """Weight of the pose offset's prior (σ ``pose_sigma_deg`` per joint, as the poses')."""
    min_matched: float = 0.1
    """A frame with fewer of its body vertices matched to the scan than this share fails."""
    step: float = 1e-3
    """Finite-difference step of the linearisation (radians; shape units) where it is not exact."""

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 1, "iterations", "scan_samples")
        checks.at_least(
            self,
            0,
            "rounds",
            "shape_frames",
            "pose_weight",
            "clothes_tolerance",
            "shape_clothes_tolerance",
            "shape_weight",
            "offset_weight",
        )
        checks.positive(self, "pose_sigma_deg", "kernel_scale", "max_distance", "shape_sigma", "step")
        checks.within(self, 0, 1, "scan_weight", "min_matched")
        checks.within(self, -1, 1, "min_normal_dot")


class FitError(AvhError):
    """A frame that cannot be refined (too few correspondences, a non-finite result)."""


@dataclass
class ScanTarget:
    """A scan ready for closest-point queries, and its points sampled for the scan → body term."""

    engine: RayEngine
    points: np.ndarray
    """(S, 3) float32 sampled scan vertices (only those on a face)."""
    normals: np.ndarray
    """(S, 3) float32 their vertex normals."""

    @classmethod
    def from_mesh(cls, mesh: Mesh, samples: int, seed: int = 0) -> ScanTarget:
        vertices = np.asarray(mesh.vertices, np.float32)
        used = np.unique(mesh.faces)
        if len(used) > samples:
            used = np.random.default_rng(seed).choice(used, samples, replace=False)
        normals = vertex_normals(vertices, mesh.faces)
        return cls(RayEngine(vertices, mesh.faces), vertices[used], normals[used])


@dataclass
class Result:
    """Refined fits (one per frame), the shape, the pose offset, and the data residual of each frame before
    and after."""

    fits: list[FrameFit]
    shape: np.ndarray
    residual_before: list[float]
    residual_after: list[float]
    iterations: int = 0
    offset: np.ndarray | None = None
    """(J, 3) axis-angle: the shared pose offset, when it was refined (already in ``fits``)."""


class _Correspondences:
    """One frame's correspondences, fixed during a round: (body vertex, scan point, scan normal) and
    (body face + barycentrics, scan point, body normal)."""

    def __init__(
        self, body: BodyModel, valid: np.ndarray, vertices: np.ndarray, target: ScanTarget, config: FitConfig
    ) -> None:
        faces = body.faces[body.valid_faces]
        normals = vertex_normals(vertices, faces)
        hits = target.engine.closest(vertices[valid])
        ok = hits.hit & (hits.t < config.max_distance)
        ok &= np.einsum("ij,ij->i", hits.normal, normals[valid]) > config.min_normal_dot
        assert hits.point is not None
        self.vertex = torch.as_tensor(valid[ok])
        self.point = torch.as_tensor(hits.point[ok], dtype=torch.float64)
        self.normal = torch.as_tensor(hits.normal[ok], dtype=torch.float64)
        back = RayEngine(vertices, faces).closest(target.points)
        ok = back.hit & (back.t < config.max_distance)
        ok &= np.einsum("ij,ij->i", back.normal, target.normals) > config.min_normal_dot
        self.corners = torch.as_tensor(faces[back.face[ok]])
        self.bary = torch.as_tensor(back.bary[ok], dtype=torch.float64)
        self.scan_point = torch.as_tensor(target.points[ok], dtype=torch.float64)
        self.body_normal = torch.as_tensor(back.normal[ok], dtype=torch.float64)

    def cost(self, vertices: torch.Tensor, config: FitConfig) -> torch.Tensor:
        """The data term of (V, 3) world vertices."""
        r = torch.einsum("ij,ij->i", vertices[self.vertex] - self.point, self.normal)
        data = _kernel(r, config).mean() if len(r) else vertices.new_zeros(())
        if len(self.bary) and config.scan_weight > 0:
            surface = torch.einsum("ik,ikj->ij", self.bary, vertices[self.corners])
            r = torch.einsum("ij,ij->i", surface - self.scan_point, self.body_normal)
            data = data + config.scan_weight * _kernel(r, config).mean()
        return data


def _kernel(r: torch.Tensor, config: FitConfig) -> torch.Tensor:
    """Geman–McClure of the signed distance ``r`` (positive: body outside the scan), zero for body-inside
    distances up to ``clothes_tolerance``; values in [0, 1)."""
    e = torch.relu(r) + torch.relu(-r - config.clothes_tolerance)
    e2 = e * e
    return e2 / (e2 + config.kernel_scale**2)


def _rotvec_angle(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (radians) between axis-angle rotations ``a`` and ``b`` (..., 3)."""
    rel = roma.rotvec_to_rotmat(a).transpose(-1, -2) @ roma.rotvec_to_rotmat(b)
    return roma.rotmat_geodesic_distance(torch.eye(3, dtype=rel.dtype).expand_as(rel), rel)


def offset_jacobian(pose: torch.Tensor) -> torch.Tensor:
    """(J, 3, 3): d rotvec(exp(o_j) R(θ_j)) / d o_j at o = 0, for (J, 3) axis-angle ``pose`` θ."""

    def offset(o: torch.Tensor) -> torch.Tensor:
        return roma.rotmat_to_rotvec(roma.rotvec_to_rotmat(o) @ roma.rotvec_to_rotmat(pose))

    full = torch.func.jacfwd(offset)(torch.zeros_like(pose))  # (J, 3, J, 3), block-diagonal
    joints = torch.arange(len(pose))
    return full[joints, :, joints, :]


def with_offset(fit: FrameFit, offset: np.ndarray) -> FrameFit:
    """``fit`` with the (J, 3) pose offset applied: each joint's rotation ``exp(o_j) R_j``."""
    rotation = roma.rotvec_to_rotmat(torch.as_tensor(offset, dtype=torch.float64))
    pose = rotation @ roma.rotvec_to_rotmat(torch.as_tensor(fit.pose, dtype=torch.float64))
    return FrameFit(
        roma.rotmat_to_rotvec(pose).numpy().astype(np.float32),
        fit.global_rotation,
        fit.translation,
        fit.scale,
    )


def shared_pose_error_deg(poses: np.ndarray, truths: np.ndarray) -> tuple[float, float]:
    """The part of (F, J, 3) axis-angle ``poses``' error against ``truths`` that every frame shares (the
    mean over joints of |the frames' mean of rotvec(R Rᵀ_true)|) and what is left per frame (the mean
    |rotvec(R Rᵀ_true) − that|), degrees."""
    a, b = (roma.rotvec_to_rotmat(torch.as_tensor(p, dtype=torch.float64)) for p in (poses, truths))
    errors = roma.rotmat_to_rotvec(a @ b.transpose(-1, -2))
    shared = errors.mean(dim=0)
    left = (errors - shared).norm(dim=-1).mean()
    return math.degrees(float(shared.norm(dim=-1).mean())), math.degrees(float(left))


def joint_angle_error_deg(pose: np.ndarray, truth: np.ndarray) -> float:
    """Mean geodesic angle (degrees) between two (J, 3) axis-angle poses."""
    a, b = (torch.as_tensor(p, dtype=torch.float64) for p in (pose, truth))
    return math.degrees(float(_rotvec_angle(a, b).mean()))


class _Frame:
    """One frame's unknowns (changes from the linearisation point) and its linearised body."""

    def __init__(self, fit: FrameFit, target: ScanTarget) -> None:
        self.target = target
        self.pose0 = torch.as_tensor(fit.pose, dtype=torch.float64)
        self.scale = float(fit.scale)
        self.pose = self.pose0.clone()
        self.rotation = torch.as_tensor(fit.global_rotation, dtype=torch.float64).clone()
        self.translation = torch.as_tensor(fit.translation, dtype=torch.float64).clone()
        self.d_pose = torch.zeros_like(self.pose0, requires_grad=True)
        self.d_rotation = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        self.d_translation = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        self.own = torch.zeros_like(self.pose0)
        """The frame's own pose change so far (what the pose prior holds; the shared offset's is apart)."""
        self.rest: torch.Tensor | None = None
        self.jacobian: torch.Tensor | None = None
        self.offset_jacobian: torch.Tensor | None = None
        """(J, 3, 3): the pose's change per shared offset change, at the linearisation point."""
        self.matches: _Correspondences | None = None

    def params(self) -> list[torch.Tensor]:
        return [self.d_pose, self.d_rotation, self.d_translation]

    def pose_change(self, d_offset: torch.Tensor | None) -> torch.Tensor:
        """(J, 3) the pose's change: the frame's own, and the shared offset's."""
        if d_offset is None:
            return self.d_pose
        assert self.offset_jacobian is not None  # linearised
        return self.d_pose + torch.einsum("jab,jb->ja", self.offset_jacobian, d_offset)

    def world(self, d_shape: torch.Tensor | None, d_offset: torch.Tensor | None = None) -> torch.Tensor:
        """(V, 3) world vertices of the linearised body at the current changes."""
        assert self.rest is not None and self.jacobian is not None  # linearised
        delta = self.pose_change(d_offset).reshape(-1)
        if d_shape is not None:
            delta = torch.cat([delta, d_shape])
        local = self.rest + (self.jacobian[..., : len(delta)] @ delta)
        rot = roma.rotvec_to_rotmat(self.rotation + self.d_rotation)
        return self.scale * local @ rot.T + self.translation + self.d_translation

    def commit(self, d_offset: torch.Tensor | None) -> None:
        """Fold the changes into the estimate and zero them (the shared offset's stays the caller's)."""
        with torch.no_grad():
            self.pose += self.pose_change(d_offset)
            self.own += self.d_pose
            self.rotation += self.d_rotation
            self.translation += self.d_translation
            for p in self.params():
                p.zero_()

    def fit(self) -> FrameFit:
        return FrameFit(
            self.pose.numpy().astype(np.float32),
            self.rotation.numpy().astype(np.float32),
            self.translation.numpy().astype(np.float32),
            self.scale,
        )


def linearize(
    body: BodyModel, pose: torch.Tensor, shape: torch.Tensor, with_shape: bool, step: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Root-frame vertices (V, 3) of ``body(pose, shape)`` and their Jacobian (V, 3, P): P = the pose's
    3·J values, then (``with_shape``) the shape values. The pose's columns are exact where the body
    gives them (:class:`~avh.body.base.PoseJacobian`), else forward differences; the shape's are forward
    differences, a shape value within ``step`` of 1 being differenced downwards."""
    if isinstance(body, PoseJacobian):
        rest, jacobian = (t.double() for t in body.pose_jacobian(pose, shape))
        if with_shape:
            jacobian = torch.cat([jacobian, _differences(body, pose, shape, False, True, step)[1]], dim=2)
        return rest, jacobian
    return _differences(body, pose, shape, True, with_shape, step)


def _differences(
    body: BodyModel, pose: torch.Tensor, shape: torch.Tensor, of_pose: bool, of_shape: bool, step: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`linearize` by forward differences (one batched forward pass) of the pose's and/or the
    shape's values."""
    n_pose = pose.numel() if of_pose else 0
    n = n_pose + (len(shape) if of_shape else 0)
    poses = pose.reshape(1, -1).repeat(n + 1, 1)
    if of_pose:
        poses[1 : n_pose + 1] += step * torch.eye(n_pose, dtype=pose.dtype)
    shapes = shape.reshape(1, -1).repeat(n + 1, 1)
    signs = torch.where(shape + step > 1.0, -1.0, 1.0).to(shape.dtype)
    if of_shape:
        shapes[n_pose + 1 :] += step * torch.diag(signs)
    with torch.no_grad():
        v = body.forward(poses.reshape(n + 1, -1, 3).float(), shapes.float()).vertices.double()
    diff = (v[1:] - v[:1]) / step
    if of_shape:
        diff[n_pose:] *= signs[:, None, None]
    return v[0], diff.permute(1, 2, 0).contiguous()


def data_residual(
    body: BodyModel, fit: FrameFit, shape: np.ndarray, target: ScanTarget, config: FitConfig
) -> float:
    """The data term of a fit, with correspondences found for it: the measure that the refinement
    lowers and that decides whether a frame keeps its refinement."""
    v = posed_world(body, shape, fit)
    valid = np.unique(body.faces[body.valid_faces])
    matches = _Correspondences(body, valid, v, target, config)
    return float(matches.cost(torch.as_tensor(v, dtype=torch.float64), config))


def refine(
    body: BodyModel,
    fits: list[FrameFit],
    targets: list[ScanTarget],
    shape: np.ndarray,
    config: FitConfig,
    refine_shape: bool = False,
    refine_offset: bool = False,
) -> Result:
    """Refine ``fits`` to their scans ``targets`` with ``shape`` fixed or (``refine_shape``) one shape
    refined jointly for all of them, and (``refine_offset``) one pose offset that they all share."""
    with one_thread():
        return _refine(body, fits, targets, shape, config, refine_shape, refine_offset)


def _refine(
    body: BodyModel,
    fits: list[FrameFit],
    targets: list[ScanTarget],
    shape: np.ndarray,
    config: FitConfig,
    refine_shape: bool,
    refine_offset: bool,
) -> Result:
    valid = np.unique(body.faces[body.valid_faces])
    frames = [_Frame(fit, target) for fit, target in zip(fits, targets, strict=True)]
    shape0 = torch.as_tensor(shape, dtype=torch.float64)
    current_shape = shape0.clone()
    d_shape = torch.zeros_like(shape0, requires_grad=True) if refine_shape else None
    offset = torch.zeros_like(frames[0].pose0)
    d_offset = torch.zeros_like(offset, requires_grad=True) if refine_offset else None
    before = [data_residual(body, fit, shape, t, config) for fit, t in zip(fits, targets, strict=True)]
    iterations = 0
    for _ in range(config.rounds):
        for frame in frames:
            frame.rest, frame.jacobian = linearize(body, frame.pose, current_shape, refine_shape, config.step)
            if d_offset is not None:
                frame.offset_jacobian = offset_jacobian(frame.pose)
            with torch.no_grad():
                world = frame.world(d_shape).float().numpy()
            frame.matches = _Correspondences(body, valid, world, frame.target, config)
            matched = len(frame.matches.vertex)
            if matched < config.min_matched * len(valid):
                raise FitError(f"only {matched} of {len(valid)} body vertices match the scan")
        iterations += _minimise(frames, d_shape, current_shape, shape0, d_offset, offset, config)
        for frame in frames:
            frame.commit(d_offset)
        with torch.no_grad():
            if d_shape is not None:
                current_shape = (current_shape + d_shape).clamp(0.0, 1.0)
                d_shape.zero_()
            if d_offset is not None:
                offset += d_offset
                d_offset.zero_()
    new_shape = current_shape.numpy().astype(np.float32)
    refined = [f.fit() for f in frames]
    if not all(np.isfinite(f.pose).all() and np.isfinite(f.translation).all() for f in refined):
        raise FitError("the refinement diverged (non-finite parameters)")
    after = [data_residual(body, fit, new_shape, t, config) for fit, t in zip(refined, targets, strict=True)]
    shared = offset.numpy().astype(np.float32) if refine_offset else None
    return Result(refined, new_shape, before, after, iterations, shared)


def _minimise(
    frames: list[_Frame],
    d_shape: torch.Tensor | None,
    shape: torch.Tensor,
    shape0: torch.Tensor,
    d_offset: torch.Tensor | None,
    offset: torch.Tensor,
    config: FitConfig,
) -> int:
    """One round of L-BFGS on the linearised bodies with the round's correspondences; its iterations."""
    shared = [p for p in (d_shape, d_offset) if p is not None]
    params = [p for f in frames for p in f.params()] + shared
    optimizer = torch.optim.LBFGS(
        params,
        lr=1.0,
        max_iter=config.iterations,
        history_size=20,
        line_search_fn="strong_wolfe",
        tolerance_grad=1e-9,
    )
    sigma_pose = np.radians(config.pose_sigma_deg)

    def closure() -> torch.Tensor:
        optimizer.zero_grad()
        energy = torch.zeros((), dtype=torch.float64)
        for f in frames:
            assert f.matches is not None  # found before each round
            energy = energy + f.matches.cost(f.world(d_shape, d_offset), config)
            prior = ((f.own + f.d_pose) ** 2).sum(dim=1).mean() / sigma_pose**2
            energy = energy + config.pose_weight * prior
        energy = energy / len(frames)
        if d_shape is not None:
            change = ((shape + d_shape - shape0) ** 2).mean() / config.shape_sigma**2
            energy = energy + config.shape_weight * change
        if d_offset is not None:
            size = ((offset + d_offset) ** 2).sum(dim=1).mean() / sigma_pose**2
            energy = energy + config.offset_weight * size
        energy.backward()
        return energy

    optimizer.step(closure)
    return int(optimizer.state[optimizer._params[0]]["n_iter"])
