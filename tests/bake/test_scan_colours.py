"""The bake's colour from scans as studios have them: vertex colours without UVs (interpolated at the hit
point), and an atlas packed from several materials (each face samples its own image)."""

import numpy as np
import pytest

from avh.bake.frame import BakeConfig, bake_frame
from avh.geometry.mesh import Mesh
from avh.geometry.primitives import uv_sphere
from avh.geometry.texture import pack_textures, surface_colors


def _linear_colour(x: np.ndarray) -> np.ndarray:
    """RGB as a linear function of position on the unit sphere: exact under barycentric interpolation."""
    return (
        127.5 + 120.0 * np.asarray(x, np.float64) @ np.array([[1, 0, 0], [0, 0.5, -0.5], [0.3, 0.6, 0.7]]).T
    )


def test_vertex_colours_bake_to_their_function_of_position(body, layout):
    sphere = uv_sphere(64, 128, 1.0)
    colours = np.rint(_linear_colour(sphere.vertices))
    scan = Mesh(sphere.vertices, sphere.faces, colors=colours.astype(np.uint8))  # no UVs at all
    maps = bake_frame(body, scan, layout, BakeConfig(resolution=64))
    tm = layout.texels
    hit = tm.sample(body.vertices) + maps.displacement.reshape(-1, 3)[tm.texels]  # the scan point x
    baked = maps.texture.reshape(-1, 3)[tm.texels].astype(float)
    error = np.abs(baked - _linear_colour(hit))
    assert error.mean() < 0.6 and error.max() <= 1.5  # vertex rounding (½) plus the final rounding (½)
    far = np.abs(baked - _linear_colour(hit / np.linalg.norm(hit, axis=1, keepdims=True) * 0.5))
    assert far.mean() > 20  # the test can fail: colour taken at a wrong point is far off


def test_each_face_samples_its_own_image_after_packing():
    """Two triangles with the same UVs, one per material: red and blue halves, and one 4×4 image with a
    gradient, all sampled where their own image says."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3], [0, 1, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    red = np.full((8, 8, 3), (255, 0, 0), np.uint8)
    blue = np.full((2, 3, 3), (0, 0, 255), np.uint8)
    ramp = np.repeat(np.repeat(np.arange(0, 256, 64, dtype=np.uint8)[None, :, None], 4, 0), 3, 2)
    atlas, packed, packed_faces = pack_textures([red, blue, ramp], uv, faces, np.array([0, 1, 2]))
    scan = Mesh(vertices, faces, packed, packed_faces, atlas)
    bary = np.array([[1 / 3, 1 / 3, 1 / 3]] * 3, np.float32)
    colours = surface_colors(scan, np.arange(3), bary)
    assert colours[0].tolist() == [255, 0, 0] and colours[1].tolist() == [0, 0, 255]
    # face 2 at its corners' mean UV (1/3, 1/3): the ramp's column at u = 1/3, x = 4/3 − ½ between 0 and 1
    expected = 0 + (4 / 3 - 0.5) * 64
    assert colours[2] == pytest.approx([expected] * 3, abs=1)
    # every texel centre of each image lands on a texel centre of the atlas holding its value
    for k, image in enumerate((red, blue, ramp)):
        h, w = image.shape[:2]
        jj, ii = np.meshgrid(np.arange(w), np.arange(h))
        centres = np.stack([(jj.ravel() + 0.5) / w, 1 - (ii.ravel() + 0.5) / h], axis=1).astype(np.float32)
        corners = np.arange(len(centres))[:, None].repeat(3, axis=1)
        _, at, _ = pack_textures([red, blue, ramp], centres, corners, np.full(len(centres), k))
        x = at[:, 0] * atlas.shape[1] - 0.5
        y = (1 - at[:, 1]) * atlas.shape[0] - 0.5
        assert np.allclose(x, np.rint(x), atol=1e-3) and np.allclose(y, np.rint(y), atol=1e-3)
        read = atlas[np.rint(y).astype(int), np.rint(x).astype(int)]
        assert np.array_equal(read, image.reshape(-1, 3)), k
