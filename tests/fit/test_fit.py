"""Fit refinement: a known pose recovered from the body's own (offset) surface, the tiny synthetic
capture's fits brought closer to its truth, resume, failures, bad input, and the bake using the fits."""

import json
import shutil
import subprocess
import sys
from dataclasses import asdict

import numpy as np
import pytest
import roma
import torch

from avh.bake.frame import BakeConfig
from avh.bake.stage import BakeStageConfig
from avh.bake.stage import run as bake
from avh.body.fit import FrameFit, posed_world
from avh.capture.layout import read_capture, read_fit
from avh.errors import AvhError
from avh.fit import stage
from avh.fit.refine import (
    FitConfig,
    FitError,
    ScanTarget,
    _differences,
    _kernel,
    joint_angle_error_deg,
    linearize,
    offset_jacobian,
    refine,
    shared_pose_error_deg,
    with_offset,
)
from avh.fit.stage import FitStageConfig, RefinedFits
from avh.geometry.mesh import Mesh, vertex_normals


def _pose(seed: int, degrees: float) -> np.ndarray:
    return np.radians(np.random.default_rng(seed).normal(0.0, degrees, (23, 3))).astype(np.float32)


def test_kernel_ignores_clothes_room_and_penalises_both_sides():
    config = FitConfig(clothes_tolerance=0.01, kernel_scale=0.01)
    r = torch.tensor([-0.005, 0.0, -0.01, 0.01, -0.02, 1.0], dtype=torch.float64)
    k = _kernel(r, config)
    assert k[:3].abs().max() == 0  # inside the clothes' room: free
    assert k[3] == pytest.approx(0.5) and k[4] == pytest.approx(0.5)  # 1 cm beyond either side: half
    assert 0.99 < k[5] < 1  # far outliers saturate


def test_the_linearisation_with_the_exact_pose_jacobian_matches_differences(anny_body):
    """The body's exact pose columns and the shape's differences, against differences of everything."""
    g = torch.Generator().manual_seed(5)
    pose = torch.randn(23, 3, generator=g, dtype=torch.float64) * 0.3
    shape = torch.full((anny_body.shape_dim,), 0.5, dtype=torch.float64)
    shape[0] = 1.0  # differenced downwards
    rest, jacobian = linearize(anny_body, pose, shape, True, 1e-3)
    rest_d, jacobian_d = _differences(anny_body, pose, shape, True, True, 1e-3)
    assert jacobian.shape == jacobian_d.shape == (anny_body.n_vertices, 3, 69 + anny_body.shape_dim)
    assert (rest - rest_d).abs().max() < 1e-5
    assert (jacobian - jacobian_d).abs().max() < 5e-3  # the differences' own error at a 1e-3 step
    assert jacobian_d[..., 69:].abs().max() > 0.01


def test_a_perturbed_pose_is_recovered_from_the_offset_body_surface(anny_body):
    body = anny_body
    shape = body.default_shape().numpy()
    placement = np.array([0.1, -0.05, 0.3], np.float32), np.array([0.2, -0.1, 0.05], np.float32)
    truth = FrameFit(_pose(0, 12.0), *placement)
    true_vertices = posed_world(body, shape, truth)
    faces = body.faces[body.valid_faces]
    clothed = true_vertices + 0.005 * vertex_normals(true_vertices, faces)  # clothes 5 mm thick
    target = ScanTarget.from_mesh(Mesh(clothed, faces), 5000)
    start = FrameFit(
        truth.pose + _pose(1, 2.0),
        truth.global_rotation + np.radians([0.5, -0.5, 0.5]).astype(np.float32),
        truth.translation + np.array([0.006, -0.004, 0.005], np.float32),
    )
    result = refine(body, [start], [target], shape, FitConfig(rounds=3))
    before = np.linalg.norm(posed_world(body, shape, start) - true_vertices, axis=1).mean()
    after = np.linalg.norm(posed_world(body, shape, result.fits[0]) - true_vertices, axis=1).mean()
    assert before > 0.015 and after < before / 5, (before, after)
    assert result.residual_after[0] < result.residual_before[0]


def fit_capture(capture, out, config, frames=None):
    return asdict(stage.run(FitStageConfig(capture, out, frames, fit=config)))


@pytest.fixture(scope="module")
def fitted(tiny_capture, tmp_path_factory):
    capture, _ = tiny_capture
    out = tmp_path_factory.mktemp("fit")
    return capture, out, fit_capture(capture, out, FitConfig(shape_frames=4))


def test_refined_fits_are_closer_to_the_truth(fitted):
    capture, out, summary = fitted
    assert summary["frames"] == list(range(6))
    truth = summary["truth"]
    assert truth["vertex_error_mean_mm_after"] < 0.7 * truth["vertex_error_mean_mm_before"], truth
    assert truth["vertex_error_p95_mm_after"] < truth["vertex_error_p95_mm_before"]
    shape = summary["shape"]
    broken = read_capture(capture).broken_frames
    assert shape["refined"] and shape["frames"] == [f for f in range(6) if f not in broken]
    assert shape["truth"]["rest_vertex_error_mm_after"] < 0.8 * shape["truth"]["rest_vertex_error_mm_before"]
    for f in range(6):  # every frame has a fit in the capture's format, and a record
        read_fit(out / f"{f:06d}.json")
        record = summary["per_frame"][str(f)]
        assert record["ok"] and record["seconds"] > 0
        if record["refined"]:
            assert record["residual_after"] < record["residual_before"]
    assert truth["shared_joint_error_deg_after"] < truth["shared_joint_error_deg_before"], truth
    assert truth["per_frame_joint_error_deg_before"] > 0
    written = json.loads((out / "fit.json").read_text())
    assert written["config"]["shape_frames"] == 4 and written["truth"] == pytest.approx(truth)


def test_a_rerun_skips_finished_frames(fitted, monkeypatch):
    capture, out, summary = fitted
    (out / "stats" / "000003.json").unlink()

    def only_frame_3(body, fits, targets, shape, config, refine_shape=False, refine_offset=False):
        assert not refine_shape and len(fits) == 1  # the shape is read back, not estimated again
        calls.append(fits[0])
        return refine(body, fits, targets, shape, config)

    calls: list[FrameFit] = []
    monkeypatch.setattr(stage, "refine", only_frame_3)
    again = fit_capture(capture, out, FitConfig(shape_frames=4))
    offset = np.asarray(summary["shape"]["pose_offset"], np.float32)  # read back: the frame starts there
    start = with_offset(read_capture(capture).fits[3], offset)
    assert len(calls) == 1 and np.allclose(calls[0].pose, start.pose, atol=1e-6)
    assert not np.allclose(start.pose, read_capture(capture).fits[3].pose, atol=1e-4)
    assert again["per_frame"]["0"] == summary["per_frame"]["0"]


def test_a_failed_or_worse_refinement_keeps_the_provided_fit(tiny_capture, tmp_path, monkeypatch):
    capture, _ = tiny_capture
    provided = read_capture(capture).fits

    def fails(body, fits, targets, shape, config, refine_shape=False, refine_offset=False):
        if refine_shape:
            return refine(body, fits, targets, shape, FitConfig(rounds=0), refine_offset=refine_offset)
        raise FitError("no luck")

    monkeypatch.setattr(stage, "refine", fails)
    summary = fit_capture(capture, tmp_path, FitConfig(shape_frames=1), frames=[1])
    assert summary["kept_provided"] == {1: "no luck"} and not summary["per_frame"]["1"]["ok"]
    assert np.allclose(read_fit(tmp_path / "000001.json").pose, provided[1].pose, atol=1e-6)

    def worse(body, fits, targets, shape, config, refine_shape=False, refine_offset=False):
        result = refine(body, fits, targets, shape, FitConfig(rounds=0))
        result.residual_after = [r + 1 for r in result.residual_before]
        result.fits = [FrameFit(f.pose + 0.1, f.global_rotation, f.translation) for f in fits]
        return result

    monkeypatch.setattr(stage, "refine", worse)
    summary = fit_capture(capture, tmp_path, FitConfig(shape_frames=1), frames=[2])
    assert "did not lower" in summary["kept_provided"][2]
    assert np.allclose(read_fit(tmp_path / "000002.json").pose, provided[2].pose, atol=1e-6)
    shape = json.loads((tmp_path / "stats" / "shape.json").read_text())
    assert not shape["refined"] and "kept the provided shape" in shape["reason"]


def test_bad_input_names_the_file(tiny_capture, tmp_path):
    with pytest.raises(AvhError, match="nowhere"):
        fit_capture(tmp_path / "nowhere", tmp_path / "out", FitConfig())
    capture, _ = tiny_capture
    copy = tmp_path / "capture"
    shutil.copytree(capture, copy)
    for p in (copy / "scans" / "000002").iterdir():
        p.unlink()
    with pytest.raises(AvhError, match="000002"):
        fit_capture(copy, tmp_path / "out", FitConfig())
    with pytest.raises(AvhError, match="no frame"):
        fit_capture(capture, tmp_path / "out", FitConfig(), frames=[99])


def test_the_bake_uses_the_refined_fits(fitted, tmp_path):
    capture, out, _ = fitted
    refined = bake(
        BakeStageConfig(capture, tmp_path / "refined", [0], fits=str(out), bake=BakeConfig(resolution=64))
    )
    assert refined.fits == str(out)
    provided = bake(BakeStageConfig(capture, tmp_path / "provided", [0], bake=BakeConfig(resolution=64)))
    assert provided.fits == "provided"
    ours, theirs = (
        json.loads((tmp_path / n / "metrics.json").read_text())["overall"] for n in ("refined", "provided")
    )
    assert ours["surface_error_mean_mm"] < theirs["surface_error_mean_mm"]
    assert ours["psnr_confident_db"] > theirs["psnr_confident_db"]
    with pytest.raises(AvhError, match="not a fits folder"):
        bake(BakeStageConfig(capture, tmp_path / "none", [0], fits=str(tmp_path / "none")))


def test_the_bake_refines_only_the_frames_it_needs_on_demand(fitted, tmp_path):
    capture, out, _ = fitted
    fits = tmp_path / "fits"
    config = FitConfig(shape_frames=4)
    stage_config = BakeStageConfig(capture, tmp_path / "bake", [0, 4], bake=BakeConfig(resolution=64))
    summary = bake(stage_config, RefinedFits(capture, fits, config))
    assert sorted(p.name for p in fits.glob("*.json")) == [
        "000000.json",
        "000004.json",
        "settings.json",
        "shape.json",
    ]
    for f in (0, 4):  # the same fits as avh fit's (same shape, same start)
        ours, theirs = (read_fit(folder / f"{f:06d}.json").pose for folder in (fits, out))
        np.testing.assert_allclose(ours, theirs, atol=1e-6)
    assert summary.fits == str(fits) and not summary.failed


def test_the_command_line(tiny_capture, tmp_path):
    capture, _ = tiny_capture

    def avh(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "avh", "fit", *args], capture_output=True, text=True, timeout=120
        )

    out = avh(str(capture), "--out", str(tmp_path / "fits"), "--frames", "0", "--shape-frames", "0")
    assert out.returncode == 0, out.stderr
    assert "1 frames" in out.stdout and "against the ground truth" in out.stdout
    assert (tmp_path / "fits" / "000000.json").is_file() and (tmp_path / "fits" / "shape.json").is_file()
    out = avh(str(tmp_path / "nothing"), "--out", str(tmp_path / "x"))
    assert out.returncode == 2
    assert out.stderr.strip() == f"avh: error: {tmp_path / 'nothing'}: capture folder not found"


def _rest_error(body, shape, truth) -> float:
    rest = FrameFit(np.zeros((23, 3), np.float32), np.zeros(3, np.float32), np.zeros(3, np.float32))
    return float(
        np.linalg.norm(posed_world(body, shape, rest) - posed_world(body, truth, rest), axis=1).mean()
    )


def test_the_shape_step_leaves_room_for_loose_clothes(anny_body):
    """Scans 2 cm outside the true body (loose clothes): the shape step with the pose step's 1 cm of room
    inflates the shape; with its own 3 cm (the default) it stays near the truth."""
    body = anny_body
    truth = body.default_shape().numpy()
    faces = body.faces[body.valid_faces]
    fits, targets = [], []
    for seed in (2, 3):
        fit = FrameFit(_pose(seed, 10.0), np.zeros(3, np.float32), np.zeros(3, np.float32))
        vertices = posed_world(body, truth, fit)
        clothed = vertices + 0.02 * vertex_normals(vertices, faces)
        fits.append(fit)
        targets.append(ScanTarget.from_mesh(Mesh(clothed, faces), 4000))
    errors = {}
    for tolerance in (0.01, FitConfig().shape_clothes_tolerance):
        config = FitConfig(rounds=2, clothes_tolerance=tolerance)
        errors[tolerance] = _rest_error(body, refine(body, fits, targets, truth, config, True).shape, truth)
    assert errors[0.03] < 0.5 * errors[0.01] and errors[0.01] > 0.003, errors


def test_the_stage_fits_the_shape_with_the_shape_steps_room(fitted, tmp_path, monkeypatch):
    capture, _, _ = fitted
    seen = []
    real = stage.refine

    def spy(body, fits, targets, shape, config, refine_shape=False, refine_offset=False):
        seen.append((refine_shape, config.clothes_tolerance))
        return real(body, fits, targets, shape, config, refine_shape, refine_offset)

    monkeypatch.setattr(stage, "refine", spy)
    config = FitConfig(shape_frames=2, rounds=1, iterations=2, shape_clothes_tolerance=0.04)
    fit_capture(capture, tmp_path / "fit", config, frames=[0])
    assert (True, 0.04) in seen and (False, config.clothes_tolerance) in seen, seen


def test_the_offset_jacobian_matches_differences():
    pose = torch.as_tensor(_pose(7, 40.0), dtype=torch.float64)
    exact = offset_jacobian(pose)
    for axis in range(3):
        step = torch.zeros_like(pose)
        step[:, axis] = 1e-3
        moved = roma.rotmat_to_rotvec(roma.rotvec_to_rotmat(step) @ roma.rotvec_to_rotmat(pose))
        np.testing.assert_allclose((moved - pose) / 1e-3, exact[:, :, axis], atol=2e-3)


def _joint_errors(fits, truths, joints) -> float:
    """Mean angle (degrees) between fitted and true rotations of ``joints``, over the frames."""
    return float(
        np.mean(
            [joint_angle_error_deg(f.pose[joints], t.pose[joints]) for f, t in zip(fits, truths, strict=True)]
        )
    )


def test_a_pose_offset_shared_by_the_frames_is_recovered(anny_body):
    """Provided fits that share a known 4° rotation of the limbs (the truth's otherwise), scans 5 mm
    outside the true body: the shared offset comes back, where each frame's pose prior alone holds the
    frames to it."""
    body = anny_body
    shape = body.default_shape().numpy()
    faces = body.faces[body.valid_faces]
    limbs = [0, 1, 3, 4, 15, 16, 17, 18]  # thighs, calves, upper and lower arms
    axes = np.random.default_rng(9).normal(size=(len(limbs), 3))
    offset = np.zeros((23, 3), np.float32)
    offset[limbs] = np.radians(4.0) * axes / np.linalg.norm(axes, axis=1, keepdims=True)
    truths, provided, targets = [], [], []
    for seed in (11, 12, 13, 14):
        truth = FrameFit(_pose(seed, 15.0), np.zeros(3, np.float32), np.zeros(3, np.float32))
        vertices = posed_world(body, shape, truth)
        targets.append(
            ScanTarget.from_mesh(Mesh(vertices + 0.005 * vertex_normals(vertices, faces), faces), 4000)
        )
        truths.append(truth)
        provided.append(with_offset(truth, offset))
    config = FitConfig(rounds=3)
    before = _joint_errors(provided, truths, limbs)
    alone = _joint_errors(refine(body, provided, targets, shape, config).fits, truths, limbs)
    result = refine(body, provided, targets, shape, config, refine_offset=True)
    shared = _joint_errors(result.fits, truths, limbs)
    assert before == pytest.approx(4.0, abs=0.01)
    assert shared < 0.5 * before and shared < 0.7 * alone, (before, alone, shared)
    assert result.offset is not None  # it undoes the provided fits' offset
    rest = np.zeros(3, np.float32)
    left = _joint_errors([FrameFit(result.offset, rest, rest)], [FrameFit(-offset, rest, rest)], limbs)
    assert left < 0.5 * before, left


def test_the_shared_pose_error_is_what_every_frame_shares():
    truths = np.stack([_pose(seed, 20.0) for seed in range(5)])
    offset = np.zeros((23, 3), np.float32)
    offset[:, 2] = np.radians(2.0)
    rest = np.zeros(3, np.float32)
    shifted = np.stack([with_offset(FrameFit(p, rest, rest), offset).pose for p in truths])
    shared, left = shared_pose_error_deg(shifted, truths)
    assert shared == pytest.approx(2.0, abs=1e-3) and left < 1e-3
    noise = _pose(9, 1.0)
    signs = (1, -1, 1, -1, 0)  # an error that the frames do not share: its mean is zero
    noisy = np.stack(
        [with_offset(FrameFit(p, rest, rest), s * noise).pose for p, s in zip(truths, signs, strict=True)]
    )
    shared, left = shared_pose_error_deg(noisy, truths)
    assert shared < 1e-3 and left > 0.5


def test_without_the_pose_offset_each_frame_starts_from_its_provided_fit(tiny_capture, tmp_path, monkeypatch):
    capture, _ = tiny_capture
    seen = []
    real = stage.refine

    def spy(body, fits, targets, shape, config, refine_shape=False, refine_offset=False):
        seen.append((refine_shape, refine_offset, fits[0].pose))
        return real(body, fits, targets, shape, config, refine_shape, refine_offset)

    monkeypatch.setattr(stage, "refine", spy)
    config = FitConfig(shape_frames=1, rounds=1, iterations=2, pose_offset=False)
    summary = fit_capture(capture, tmp_path / "fit", config, frames=[2])
    assert [s[:2] for s in seen] == [(True, False), (False, False)]
    assert np.array_equal(seen[1][2], read_capture(capture).fits[2].pose)
    assert "pose_offset" not in summary["shape"]
