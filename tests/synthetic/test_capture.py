"""The synthetic performer's capture: determinism, resuming, topology segments, ground truth vs scans."""

import filecmp
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import torch
from typer.testing import CliRunner

from avh.capture.layout import frame_name, read_capture, read_fit
from avh.cli import app
from avh.errors import AvhError
from avh.geometry.meshio import load_scan
from avh.storage import read_exr, read_json, read_png
from avh.synthetic.capture import SynthConfig, run


def _files(root):
    return sorted(p.relative_to(root) for p in root.rglob("*") if p.is_file())


def _closest(mesh, points):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor.from_numpy(mesh.vertices), o3d.core.Tensor.from_numpy(mesh.faces.astype(np.uint32))
    )
    found = scene.compute_closest_points(o3d.core.Tensor.from_numpy(points.astype(np.float32)))
    dist = np.linalg.norm(found["points"].numpy() - points, axis=1)
    return dist, found["primitive_ids"].numpy().astype(np.int64), found["primitive_uvs"].numpy()


def _truth_world(root, frame):
    """Ground-truth positions of a frame in world coordinates, the texels that have one, and colours."""
    position = read_exr(root / "ground_truth" / frame_name(frame) / "position.exr").reshape(-1, 3)
    texture = read_png(root / "ground_truth" / frame_name(frame) / "texture.png").reshape(-1, 3)
    fit = read_fit(root / "ground_truth" / "fits" / f"{frame_name(frame)}.json")
    import roma
    import torch

    rot = roma.rotvec_to_rotmat(torch.as_tensor(fit.global_rotation, dtype=torch.float64)).numpy()
    has = ~np.isnan(position[:, 0])
    world = fit.scale * position[has] @ rot.T + fit.translation
    return world, has, texture[has] / 255.0


def test_cli_same_seed_same_capture_and_resume(tiny_capture, tiny_settings, tmp_path, anny_body):
    TINY = tiny_settings
    root, _ = tiny_capture
    out = tmp_path / "again"
    args = ["capture", "synth", "--out", str(out), "--parallel"]
    for key, value in TINY.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    result = CliRunner().invoke(app, args)  # remeshing in a worker process gives the same capture
    assert result.exit_code == 0, result.output
    assert _files(out) == _files(root)
    _, mismatch, errors = filecmp.cmpfiles(root, out, [str(p) for p in _files(root)], shallow=False)
    assert mismatch == [] and errors == []
    # Resume: only the missing frame's segment is rebuilt, and the result is the same.
    kept = out / "scans" / "000000" / "scan.obj"
    stamp = kept.stat().st_mtime_ns
    (out / "scans" / "000004" / "scan.obj").unlink()
    (out / "ground_truth" / "000005" / "texture.png").unlink()
    timings = run(SynthConfig(out=out, parallel=False, contact_sheet=False, **TINY)).timings
    assert kept.stat().st_mtime_ns == stamp
    assert timings["segments_built"] == 1
    assert filecmp.cmp(out / "scans/000004/scan.obj", root / "scans/000004/scan.obj", shallow=False)
    assert filecmp.cmp(out / "ground_truth/000005/texture.png", root / "ground_truth/000005/texture.png")
    with pytest.raises(AvhError, match="other settings"):
        run(SynthConfig(out=out, parallel=False, **{**TINY, "seed": 4}))


def test_topology_and_atlas_change_at_segment_boundaries_only(tiny_capture):
    root, _ = tiny_capture
    capture = read_capture(root)
    truth = read_json(root / "ground_truth" / "ground_truth.json")
    assert truth["segments"] == [[0, 3], [3, 6]]
    broken = set(capture.broken_frames)
    meshes = {f: load_scan(capture.scans[f]) for f in capture.frames}
    for first, end in truth["segments"]:
        ref = meshes[first]
        assert 15_000 < len(ref.faces) <= 20_000  # decimated to 20 k, less a few holes
        for f in range(first + 1, end):
            mesh = meshes[f]
            assert np.array_equal(mesh.uv, ref.uv) and len(mesh.vertices) == len(ref.vertices)
            assert not np.allclose(mesh.vertices, ref.vertices)  # re-posed
            if f in broken:
                assert len(mesh.faces) < len(ref.faces)
                assert {tuple(t) for t in mesh.faces} <= {tuple(t) for t in ref.faces}
            else:
                assert np.array_equal(mesh.faces, ref.faces) and np.array_equal(mesh.uv_faces, ref.uv_faces)
    a, b = meshes[2], meshes[3]
    assert len(a.vertices) != len(b.vertices) or not np.array_equal(a.faces, b.faces)
    assert a.uv.shape != b.uv.shape or not np.allclose(a.uv, b.uv)


def test_ground_truth_matches_scans(tiny_capture):
    """Where the scan's surface is, the true position lies on it and its texture shows the true colour."""
    root, _ = tiny_capture
    capture = read_capture(root)
    valid = read_png(root / "ground_truth" / "valid.png").ravel() > 0
    for frame in [f for f in capture.frames if f not in capture.broken_frames][:2]:
        world, has, colour = _truth_world(root, frame)
        assert not (has & ~valid).any() and has.sum() > 0.97 * valid.sum()
        mesh = load_scan(capture.scans[frame])
        dist, ids, ab = _closest(mesh, world)
        assert np.median(dist) < 0.001 and np.mean(dist < 0.003) > 0.97  # decimation error, noise, holes
        near = dist < 0.002
        bary = np.stack([1 - ab[:, 0] - ab[:, 1], ab[:, 0], ab[:, 1]], axis=1)[near]
        uv = np.einsum("nk,nkc->nc", bary, mesh.uv[mesh.uv_faces[ids[near]]])
        size = mesh.texture.shape[0]
        col = np.clip((uv[:, 0] * size).astype(int), 0, size - 1)
        row = np.clip(((1 - uv[:, 1]) * size).astype(int), 0, size - 1)
        diff = np.abs(mesh.texture[row, col] / 255.0 - colour[near]).mean(axis=1)
        assert np.median(diff) < 0.03 and np.mean(diff < 0.1) > 0.85


def test_broken_frames_miss_geometry(tiny_capture):
    root, _ = tiny_capture
    capture = read_capture(root)
    assert len(capture.broken_frames) == 2
    for frame in capture.frames:
        world, _, _ = _truth_world(root, frame)
        dist, _, _ = _closest(load_scan(capture.scans[frame]), world)
        far = np.mean(dist > 0.02)  # farther than any hole reaches
        if frame in capture.broken_frames:
            assert far > 0.03
        else:
            assert far < 0.001


def test_contact_sheet(tiny_capture):
    root, _ = tiny_capture
    capture = read_capture(root)
    assert capture.has_ground_truth and (root / "contact_sheet.png").is_file()
    sheet = read_png(root / "contact_sheet.png")
    assert sheet.ndim == 3 and sheet.shape[1] > sheet.shape[0]


def test_motion_file_is_retargeted(tmp_path, anny_body):
    from avh.body.motion import Motion, MotionOptions, read_motion, write_easymocap
    from avh.body.retarget import retarget_motion

    poses = np.zeros((8, 23, 3), dtype=np.float32)
    poses[:, 15, 2] = np.linspace(0, -1.0, 8)  # SMPL's left shoulder lowering the arm from the T-pose
    write_easymocap(
        tmp_path / "motion", Motion(poses, np.zeros((8, 3)), np.zeros((8, 3)), None, 30.0, "origin")
    )
    out = tmp_path / "capture"
    small = dict(gt_res=32, atlas_res=256, triangles=8000, segment_length=3, subdivision=1)
    y_up = MotionOptions(world_up="y")  # SMPL's own axes; EasyMocap's default world is Z up
    config = SynthConfig(
        out, 3, motion=tmp_path / "motion", motion_options=y_up, parallel=False, contact_sheet=False, **small
    )
    run(config)
    expected = retarget_motion(read_motion(tmp_path / "motion", y_up), anny_body)
    capture = read_capture(out)
    assert capture.frames == [0, 1, 2]
    for f, source in zip(capture.frames, [0, 1, 2], strict=True):  # 30 fps → 25 fps, nearest frames
        true = read_fit(out / "ground_truth" / "fits" / f"{frame_name(f)}.json")
        np.testing.assert_allclose(true.pose, expected.poses[source], atol=1e-6)
    assert read_json(out / "ground_truth" / "ground_truth.json")["timeline"][0][0].startswith("motion")


def test_a_bvh_motion_makes_a_standing_performer(tmp_path, anny_body):
    bvh = Path(__file__).resolve().parents[1] / "data" / "bvhtoolbox" / "test_freebvh.bvh"
    out = tmp_path / "capture"
    small = dict(gt_res=32, atlas_res=256, triangles=8000, segment_length=3, subdivision=1)
    run(SynthConfig(out, 2, motion=bvh, parallel=False, contact_sheet=False, **small))
    capture = read_capture(out)
    assert capture.frames == [0, 1]
    true = read_fit(out / "ground_truth" / "fits" / "000000.json")
    with torch.no_grad():
        vertices = anny_body.forward(
            torch.as_tensor(true.pose)[None],
            None,
            torch.as_tensor(true.global_rotation)[None],
            torch.as_tensor(true.translation)[None],
        ).vertices[0]
    assert (
        abs(float(vertices[:, 2].min())) < 0.01 and float(vertices[:, 2].max()) > 1.5
    )  # on the floor, upright


def test_contact_sheet_picks_preferred_frames_then_spreads():
    from avh.capture.contact_sheet import pick_frames

    picks = pick_frames(list(range(100)), 4, [50, 7, 7, 500])
    assert len(picks) == 4 and {7, 50} <= set(picks) and min(np.diff(picks)) >= 10
    assert pick_frames(list(range(3)), 6) == [0, 1, 2]


def _plan_digest(plan):
    import hashlib

    h = hashlib.sha256()
    for f in plan.fits:
        for a in (f.pose, f.global_rotation, f.translation):
            h.update(np.ascontiguousarray(a, np.float32).tobytes())
    h.update(plan.fit_shape.tobytes())
    return h.hexdigest()[:16]


def test_fit_noise_scales_the_provided_fits_errors_and_keeps_the_default(anny_body, tmp_path):
    from avh.fit.refine import joint_angle_error_deg
    from avh.synthetic.capture import plan_capture
    from avh.synthetic.performer import Performer

    performer = Performer(anny_body, 1)
    plans = {
        noise: plan_capture(
            anny_body, performer, SynthConfig(out=tmp_path, frames=6, seed=3, fit_noise=noise), None
        )
        for noise in (0.0, 0.5, 1.5)
    }
    # the default (0.5°) is what the capture made before --fit-noise existed, to the bit
    assert (
        _plan_digest(plan_capture(anny_body, performer, SynthConfig(out=tmp_path, frames=6, seed=3), None))
        == "0d6871705fc48cb4"
    )
    errors = {
        noise: np.mean(
            [joint_angle_error_deg(f.pose, t.pose) for f, t in zip(p.fits, p.truth_fits, strict=True)]
        )
        for noise, p in plans.items()
    }
    assert errors[0.0] < 1e-3
    assert 2.5 < errors[1.5] / errors[0.5] < 3.5  # the angle error scales with σ
    assert "fit_noise" not in SynthConfig(out=tmp_path).settings()  # an older capture resumes
    assert SynthConfig(out=tmp_path, fit_noise=1.5).settings()["fit_noise"] == 1.5
    with pytest.raises(Exception, match="fit_noise"):
        SynthConfig(out=tmp_path, fit_noise=-1.0)


def test_range_of_motion_is_a_setting_of_the_built_in_actions_only(anny_body, tmp_path, caplog):
    from avh.synthetic.capture import plan_capture
    from avh.synthetic.performer import Performer

    performer = Performer(anny_body, 1)
    for frames, cut in ((60, True), (560, False)):
        caplog.clear()
        config = SynthConfig(out=tmp_path, frames=frames, range_of_motion=True)
        plan = plan_capture(anny_body, performer, config, None)
        assert plan.motion.timeline[1][0] == "rom_arms_out"
        assert ("holds the range of motion only, up to its rom_arms_forward" in caplog.text) == cut
    assert "range_of_motion" not in SynthConfig(out=tmp_path).settings()  # an older capture resumes
    assert SynthConfig(out=tmp_path, range_of_motion=True).settings()["range_of_motion"] is True
    with pytest.raises(AvhError, match="walk.bvh: --range-of-motion"):
        SynthConfig(out=tmp_path, range_of_motion=True, motion=tmp_path / "walk.bvh")
