"""The photometric pose alignment on an analytic case: the scan is the body itself in a known pose,
textured in the body's own UV layout, so the reference texture is known exactly; a frame whose fit is
off by a known twist of the limbs, or a known slide of the root along the surface, is brought back."""

import dataclasses

import numpy as np
import pytest

from avh.bake.align import (
    AlignConfig,
    ScanColours,
    Seen,
    align_frame,
    aligned_fit,
    pose_neighbours,
    reference,
    sample,
    texel_normals,
    thickness_reference,
)
from avh.body.fit import FrameFit, posed_root
from avh.errors import AvhError
from avh.geometry.engine import RayEngine, tangent_frames
from avh.geometry.mesh import Mesh, normalize, vertex_normals
from avh.geometry.texture import atlas_lookup
from avh.geometry.uv import texel_map

RES = 128


def _pattern(size: int) -> np.ndarray:
    """A smooth RGB texture (sinusoids of u and v): a wide basin for the photometric term."""
    v, u = np.mgrid[0:size, 0:size] / size
    rgb = [np.sin(2 * np.pi * 30 * u), np.sin(2 * np.pi * 25 * v), np.sin(2 * np.pi * 20 * (u + v))]
    return np.clip(np.rint((np.stack(rgb, axis=2) * 0.4 + 0.5) * 255), 0, 255).astype(np.uint8)


def _joint(body, smpl_name: str) -> int:
    """The pose row of the joint SMPL calls ``smpl_name`` (the root is not in the pose)."""
    return body.smpl_names.index(smpl_name) - 1


@pytest.fixture(scope="module")
def setup(anny_body):
    body = anny_body
    shape = body.default_shape().numpy()
    pose = np.zeros((len(body.pose_joints), 3), np.float32)
    pose[_joint(body, "left_shoulder")] = [0.0, 0.0, 0.4]
    scan = Mesh(posed_root(body, shape, pose), body.faces, body.uv, body.uv_faces, texture=_pattern(512))
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, RES, body.valid_faces)
    truth = FrameFit(pose, np.zeros(3, np.float32), np.zeros(3, np.float32))
    every = ScanColours(scan).at(texels.sample(posed_root(body, shape, truth.pose))).colour
    maps = {  # the bake with the true fit: the scan's colours at every texel, no displacement
        "confidence": texels.valid[None].astype(np.float32),
        "displacement": np.zeros((3, RES, RES), np.float32),
        "texture": texels.image(np.rint(every * 255).astype(np.uint8)).transpose(2, 0, 1),
    }
    rows = sample(texels, AlignConfig.texels)
    ref = reference([every[rows]], [np.ones(len(rows))])
    return body, shape, truth, scan, texels, rows, Seen.of(texels, rows, maps), ref


def test_the_sample_of_a_bake_is_its_maps_at_the_sampled_texels(setup):
    *_, rows, seen, ref = setup
    assert len(rows) == AlignConfig.texels and len(np.unique(rows)) == len(rows)
    assert (seen.kappa == 1).all() and (seen.displacement == 0).all()
    np.testing.assert_allclose(seen.colour, ref, atol=0.5 / 255 + 1e-6)  # the texture, rounded to 8 bits


def test_a_twist_of_the_limbs_is_brought_back(setup):
    body, shape, truth, scan, texels, rows, seen, ref = setup
    twisted = truth.pose.copy()
    for joint, axis in (("left_elbow", 0), ("right_knee", 2), ("spine2", 2)):  # about each limb's own axis
        twisted[_joint(body, joint), axis] += np.radians(3.0)
    start = dataclasses.replace(truth, pose=twisted)
    fit, _, _, stats = align_frame(body, shape, start, scan, texels, rows, seen, ref, AlignConfig())

    def error_mm(f: FrameFit) -> float:  # twists trade between joints: the surface is the judge
        return float(np.linalg.norm(posed_root(body, shape, f.pose) - scan.vertices, axis=1).mean() * 1000)

    assert error_mm(start) > 10.0 and error_mm(fit) < 0.06 * error_mm(start)  # 12.6 → 0.44 mm
    assert stats["energy_after"] < stats["energy_before"]


def test_a_slide_of_the_root_along_the_surface_is_brought_back(setup):
    body, shape, truth, scan, texels, rows, seen, ref = setup
    # the body slid 4 mm sideways (scan fixed): the geometry barely changes, the colours do
    start = dataclasses.replace(truth, translation=np.array([0.004, 0.0, 0.0], np.float32))
    scan_seen = dataclasses.replace(scan, vertices=start.to_root(scan.vertices))
    config = AlignConfig()
    fit, *_ = align_frame(body, shape, start, scan_seen, texels, rows, seen, ref, config)
    assert np.linalg.norm(fit.translation) < 0.001


def test_the_aligned_fit_moves_the_root_frame_by_the_rigid_change():
    fit = FrameFit(
        np.zeros((2, 3), np.float32), np.array([0.0, 0.0, np.pi / 2], np.float32), np.ones(3, np.float32), 2.0
    )
    delta = np.array([0, 0, 0, 0, 0, 0, 0, 0, 0, 0.01, 0, 0])  # τ = 1 cm along the root's x
    moved = aligned_fit(fit, delta, 6)
    np.testing.assert_allclose(moved.translation, [1.0, 1.02, 1.0], atol=1e-6)  # 2 · R_z(90°) · τ
    np.testing.assert_allclose(moved.global_rotation, fit.global_rotation, atol=1e-6)


def test_the_colour_gradient_through_the_atlas_matches_differences_along_the_scan(setup):
    """The reference implementation: central differences of closest-point lookups along the surface."""
    body, shape, truth, scan, texels, rows, seen, ref = setup
    colours = ScanColours(scan)
    look = colours.at(texels.matrix[rows[::10]] @ posed_root(body, shape, truth.pose))
    step = 5e-4
    dcdx = colours.gradient(look, step)
    t1, _ = tangent_frames(normalize(look.normal).astype(np.float64))
    plus, minus = colours.at(look.point + step * t1), colours.at(look.point - step * t1)
    along = (plus.colour - minus.colour) / (2 * step)
    ours = np.einsum("kcj,kj->kc", dcdx, t1)
    scale = np.abs(along).mean()
    assert scale > 10.0  # the pattern changes fast: per metre, colours in [0, 1]
    assert np.median(np.abs(ours - along)) < 0.05 * scale
    normal_part = np.einsum("kcj,kj->kc", dcdx, normalize(look.normal))
    assert np.abs(normal_part).max() < 1e-5 * scale  # nothing along the normal


def _vertex_coloured(scan: Mesh) -> Mesh:
    """The scan coloured per vertex: its texture at one corner of each vertex."""
    colours = np.zeros((len(scan.vertices), 3), np.uint8)
    corner_uv = scan.uv[scan.uv_faces].reshape(-1, 2)
    colours[scan.faces.ravel()] = atlas_lookup(scan.texture, scan.uv, scan.uv_faces, corner_uv)
    return Mesh(scan.vertices, scan.faces, colors=colours)


def test_the_gradient_of_vertex_colours_matches_differences_along_the_scan(setup):
    body, shape, truth, scan, texels, rows, seen, ref = setup
    colours = ScanColours(_vertex_coloured(scan))
    look = colours.at(texels.matrix[rows[::10]] @ posed_root(body, shape, truth.pose))
    step = 1e-4  # within a triangle mostly: vertex colours are linear there, kinked across edges
    t1, _ = tangent_frames(normalize(look.normal).astype(np.float64))
    plus, minus = colours.at(look.point + step * t1), colours.at(look.point - step * t1)
    along = (plus.colour - minus.colour) / (2 * step)
    ours = np.einsum("kcj,kj->kc", colours.gradient(look, step), t1)
    scale = np.abs(along).mean()
    assert scale > 1.0 and np.median(np.abs(ours - along)) < 0.02 * scale


def test_a_scan_without_colour_cannot_be_aligned(setup):
    _, _, _, scan, *_ = setup
    with pytest.raises(AvhError, match="neither a texture nor vertex colours"):
        ScanColours(Mesh(scan.vertices, scan.faces))


@pytest.fixture(scope="module")
def flat_setup(anny_body):
    """A flat-coloured scan whose clothes' thickness varies along the surface: the colour cannot see a
    slide there, the thickness the frames agree on can."""
    body = anny_body
    shape = body.default_shape().numpy()
    pose = np.zeros((len(body.pose_joints), 3), np.float32)
    posed = posed_root(body, shape, pose).astype(np.float64)
    normals = vertex_normals(posed, body.faces)
    thickness = 0.004 + 0.002 * np.sin(2 * np.pi * posed[:, 0] / 0.04)  # 2–6 mm, a 4 cm period along x
    grey = np.full((64, 64, 3), 128, np.uint8)
    scan = Mesh(posed + thickness[:, None] * normals, body.faces, body.uv, body.uv_faces, texture=grey)
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, RES, body.valid_faces)
    truth = FrameFit(pose, np.zeros(3, np.float32), np.zeros(3, np.float32))
    rows = sample(texels, AlignConfig.texels)
    return body, shape, truth, scan, texels, rows


def _seen_by(body, shape, fit: FrameFit, scan: Mesh, texels, rows) -> tuple[Seen, np.ndarray]:
    """A frame's bake at the sample with ``fit`` (``scan`` in its root frame): κ = 1 where the body's
    normal meets the scan, d to that hit; and its offsets n · d."""
    normal = texel_normals(body, shape, fit.pose, texels, rows)
    p = texels.matrix[rows] @ posed_root(body, shape, fit.pose).astype(np.float64)
    hits = RayEngine(scan.vertices, scan.faces).cast(p, normal)
    hit = np.isfinite(hits.t) & (hits.t < 0.02)
    d = np.where(hit[:, None], normal * np.where(hit, hits.t, 0)[:, None], 0.0)
    seen = Seen(hit.astype(np.float64), d, np.full((len(rows), 3), 128 / 255))
    return seen, np.einsum("ij,ij->i", normal, d)


@pytest.mark.parametrize("weight", [AlignConfig.thickness_weight, 0.0])
def test_a_slide_on_a_flat_colour_is_brought_back_by_the_thickness_the_frames_agree_on(flat_setup, weight):
    body, shape, truth, scan, texels, rows = flat_setup
    _, offset = _seen_by(body, shape, truth, scan, texels, rows)  # the other frames' thickness, agreed
    thickness = np.stack([offset, np.zeros_like(offset)], axis=1)
    start = dataclasses.replace(truth, translation=np.array([0.006, 0.0, 0.0], np.float32))
    scan_seen = dataclasses.replace(scan, vertices=start.to_root(scan.vertices))
    seen, slid = _seen_by(body, shape, start, scan_seen, texels, rows)  # the slid frame's own bake
    grey, config = np.full((len(rows), 3), 128 / 255), AlignConfig(thickness_weight=weight)
    fit, _, after, _ = align_frame(body, shape, start, scan_seen, texels, rows, seen, grey, config, thickness)
    left = np.linalg.norm(fit.translation) * 1000
    if weight:
        assert left < 1.0  # 6 mm → under 1 mm
        mean = thickness[:, 0]
        assert np.abs(after - mean)[seen.kappa > 0].mean() < 0.1 * np.abs(slid - mean).mean()
    else:  # the colour is flat and the body stays on the scan wherever it slides: nothing to see
        assert left > 5.0


def test_the_thickness_reference_is_the_weighted_mean_offset_and_its_spread():
    offsets = [np.array([1.0, 2.0, 5.0]), np.array([3.0, 2.0, 7.0]), np.array([9.0, 2.0, 0.0])]
    weights = [np.array([1.0, 1.0, 1.0]), np.array([1.0, 0.5, 3.0]), np.array([0.0, 0.0, 0.0])]
    mean, spread = thickness_reference(offsets, weights).T
    np.testing.assert_allclose(mean, [2.0, 2.0, 6.5])
    np.testing.assert_allclose(spread, [1.0, 0.0, np.sqrt(0.75)], atol=1e-7)
    assert np.isnan(thickness_reference([np.ones(2)], [np.array([1.0, 0.0])])[1]).all()  # nobody sees it


def test_the_pose_neighbours_are_the_closest_rotations_each_frame_first():
    bend = np.zeros((5, 2, 3))
    bend[:, 0, 0] = np.radians([0.0, 10.0, 80.0, 12.0, 90.0])  # the first joint bends about x
    bend[4, 1, 2] = np.radians(5.0)
    near = pose_neighbours(bend, 2)
    np.testing.assert_array_equal(near, [[0, 1], [1, 3], [2, 4], [3, 1], [4, 2]])
    # a turn of 2π is no change, and every frame is its own first neighbour even when poses repeat
    turned = bend.copy()
    turned[1, 0, 0] += 2 * np.pi
    np.testing.assert_array_equal(pose_neighbours(turned, 2), near)
    assert (pose_neighbours(np.zeros((3, 1, 3)), 2)[:, 0] == [0, 1, 2]).all()
    assert pose_neighbours(bend, 0).shape == (5, 5) and pose_neighbours(bend, 9).shape == (5, 5)


def test_a_thickness_the_frames_disagree_on_pulls_less(flat_setup):
    """Folds that move with the pose make a texel's offset vary between frames: the term trusts it less."""
    body, shape, truth, scan, texels, rows = flat_setup
    _, offset = _seen_by(body, shape, truth, scan, texels, rows)
    start = dataclasses.replace(truth, translation=np.array([0.006, 0.0, 0.0], np.float32))
    scan_seen = dataclasses.replace(scan, vertices=start.to_root(scan.vertices))
    seen, _ = _seen_by(body, shape, start, scan_seen, texels, rows)
    grey, config = np.full((len(rows), 3), 128 / 255), AlignConfig(iterations=2)
    left = []
    for spread in (0.0, 0.01):  # agreed, or varying by 1 cm from frame to frame
        thickness = np.stack([offset, np.full_like(offset, spread)], axis=1)
        fit, *_ = align_frame(body, shape, start, scan_seen, texels, rows, seen, grey, config, thickness)
        left.append(np.linalg.norm(fit.translation) * 1000)
    assert left[0] < 0.5 * left[1] and left[1] < 6.0  # both move; the disagreed-on thickness less far
