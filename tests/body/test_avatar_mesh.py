"""The avatar mesh: on the body without displacement, moved by R·d with it, UVs that follow the
subdivision across seams, and close to the true scan when built from the true maps."""

import numpy as np
import pytest
import roma
import torch

from avatar.conftest import SHAPE as ANNY_SHAPE
from avh.body.avatar_mesh import avatar_layout, build_avatar, default_levels
from avh.body.fit import FrameFit, posed_root
from avh.capture.layout import read_capture, read_fit, read_shape
from avh.geometry.engine import RayEngine
from avh.geometry.meshio import load_scan
from avh.model.truth import truth_dataset

SHAPE = np.array(ANNY_SHAPE, np.float32)


@pytest.fixture(scope="module")
def layout(anny_body):
    return avatar_layout(anny_body, 32, levels=1)


def _fit(scale=1.0):
    pose = np.random.default_rng(0).normal(0.0, 0.2, (23, 3)).astype(np.float32)
    return FrameFit(
        pose, np.array([0.4, -1.1, 0.7], np.float32), np.array([0.5, -0.2, 1.0], np.float32), scale
    )


def _maps(resolution, displacement=(0.0, 0.0, 0.0)):
    texture = np.full((resolution, resolution, 3), 0.5, np.float32)
    return texture, np.broadcast_to(np.asarray(displacement, np.float32), texture.shape).copy()


def test_zero_displacement_lies_on_the_posed_body(anny_body, layout):
    fit = _fit()
    mesh = build_avatar(anny_body, SHAPE, fit, *_maps(32), layout)
    skin = anny_body.faces[anny_body.valid_faces]
    edges = np.unique(np.sort(skin[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    assert len(mesh.vertices) == len(np.unique(skin)) + len(edges)  # one new vertex per edge
    assert len(mesh.faces) == 4 * len(skin)
    with torch.no_grad():
        body = (
            anny_body.forward(
                torch.as_tensor(fit.pose)[None],
                torch.as_tensor(SHAPE),
                torch.as_tensor(fit.global_rotation)[None],
                torch.as_tensor(fit.translation)[None],
            )
            .vertices[0]
            .numpy()
        )
    distance = RayEngine(body, skin).closest(mesh.vertices).t
    assert distance.max() < 1e-5  # midpoints of the posed body's edges lie on its surface
    original = np.unique(skin)  # the coarse vertices come first, unmoved
    np.testing.assert_allclose(mesh.vertices[: len(original)], body[original], atol=1e-5)
    assert mesh.texture.shape == (32, 32, 3) and mesh.texture.dtype == np.uint8


def test_constant_displacement_moves_every_vertex_by_the_global_transform_of_it(anny_body, layout):
    d = np.array([0.01, 0.0, 0.0], np.float32)  # 1 cm along x of the root frame
    fit = _fit(scale=1.2)
    moved = build_avatar(anny_body, SHAPE, fit, *_maps(32, d), layout).vertices
    still = build_avatar(anny_body, SHAPE, fit, *_maps(32), layout).vertices
    rotation = roma.rotvec_to_rotmat(torch.as_tensor(fit.global_rotation, dtype=torch.float64)).numpy()
    expected = fit.scale * rotation @ d
    assert np.abs(expected[1:]).max() > 0.003  # the rotation really turns it
    np.testing.assert_allclose(moved - still, np.broadcast_to(expected, moved.shape), atol=1e-5)


def test_uv_faces_are_subdivided_like_the_vertex_faces_across_seams(anny_body):
    layout = avatar_layout(anny_body, 32, levels=2)
    skin, skin_uv = anny_body.faces[anny_body.valid_faces], anny_body.uv_faces[anny_body.valid_faces]
    assert len(layout.faces) == len(layout.uv_faces) == 16 * len(skin)
    uvs_per_vertex = np.bincount(np.unique(skin * len(anny_body.uv) + skin_uv) // len(anny_body.uv))
    on_seam = (uvs_per_vertex[skin] > 1).any(axis=1)
    fine = np.flatnonzero(on_seam[np.arange(len(layout.faces)) % len(skin)])  # parent = fine face mod F
    assert len(fine) > 10_000
    parent = fine % len(skin)
    # each fine corner as weights over its parent's corners: from the vertex subdivision matrix ...
    rows = np.repeat(layout.faces[fine].ravel(), 3)
    cols = np.repeat(skin[parent], 3, axis=0).ravel()
    weights = np.asarray(layout.subdivision[rows, cols]).reshape(-1, 3)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, atol=1e-6)  # no weight outside the parent
    assert weights.min() >= 0
    # ... and its UV is the same point of the parent's UV triangle (so inside it)
    tri = np.repeat(anny_body.uv[skin_uv[parent]], 3, axis=0)
    point = layout.uv[layout.uv_faces[fine]].reshape(-1, 2)
    np.testing.assert_allclose(np.einsum("nk,nkc->nc", weights, tri), point, atol=1e-6)
    # a seam vertex gets the mean of its UVs' samples: rows of uv_mean are means over its corners' UVs
    np.testing.assert_allclose(np.asarray(layout.uv_mean.sum(axis=1)).ravel(), 1.0, atol=1e-6)
    assert (np.diff(layout.uv_mean.indptr) > 1).sum() > 500


def test_default_levels_match_the_map_resolution(anny_body):
    vertices = len(np.unique(anny_body.faces[anny_body.valid_faces]))
    assert default_levels(vertices, int(0.626 * 1024**2)) == 2  # the paper's two subdivisions at 1024²
    assert default_levels(vertices, int(0.626 * 128**2)) == 0
    assert avatar_layout(anny_body, 16).levels == 0


def test_true_maps_make_the_true_surface(tiny_capture, anny_body):
    capture, _ = tiny_capture
    info = read_capture(capture)
    frame = next(f for f in info.frames if f not in info.broken_frames)
    fit = read_fit(capture / "ground_truth" / "fits" / f"{frame:06d}.json")
    shape = read_shape(capture / "ground_truth" / "fits" / "shape.json")
    truth = truth_dataset(capture, [frame], 64, shape=shape)  # the truth's own resolution
    texture, displacement = (m[0].numpy().transpose(1, 2, 0) for m in (truth.texture, truth.displacement))
    layout = avatar_layout(anny_body, 64, levels=1)
    avatar = build_avatar(anny_body, shape, fit, texture, displacement, layout)
    body = fit.to_world(np.asarray(layout.subdivision @ posed_root(anny_body, shape, fit.pose)))
    scan = load_scan(info.scans[frame])  # world coordinates, the true fit's
    engine = RayEngine(scan.vertices, scan.faces)
    avatar_mm, body_mm = (float(engine.closest(v).t.mean()) * 1000 for v in (avatar.vertices, body))
    assert body_mm > 3.0  # the clothes: the undisplaced body lies ~4.5 mm from the scan
    assert avatar_mm < 1.5 and avatar_mm < body_mm / 3  # measured 0.7 mm
