import numpy as np

from avh.geometry.primitives import uv_sphere
from avh.geometry.texture import atlas_coverage, atlas_lookup, covered_sample, sample_map
from avh.geometry.uv import TexelCoverage, rasterize_uv, uv_coverage


def test_atlas_lookup_near_chart_borders_ignores_the_background():
    # One triangular chart in a 16 x 16 atlas: chart texels green, the background magenta.
    uv = np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9]], np.float32)
    uv_faces = np.array([[0, 1, 2]])
    tex = np.empty((16, 16, 3), np.uint8)
    tex[:] = [255, 0, 255]
    inside = rasterize_uv(uv, uv_faces, 16)[0] >= 0
    tex[inside] = [0, 200, 0]
    rng = np.random.default_rng(0)
    b = rng.dirichlet([0.3, 0.3, 0.3], size=2000)  # many points close to the edges
    query = b @ uv
    got = atlas_lookup(tex, uv, uv_faces, query)
    assert (got == [0, 200, 0]).all()
    lazy = covered_sample(tex, TexelCoverage(uv, uv_faces, 16, 16), query)  # the coverage of few texels
    assert np.array_equal(lazy, covered_sample(tex, uv_coverage(uv, uv_faces, 16, 16), query))
    # Interior bilinear lookups interpolate: halfway between two texel centres of a gradient.
    grad = np.zeros((16, 16, 3), np.uint8)
    grad[..., 0] = (np.arange(16) * 10)[None, :]
    full = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    got = atlas_lookup(grad, full, np.array([[0, 1, 2], [0, 2, 3]]), np.array([[5.0 / 16, 0.5]]))
    assert got[0, 0] == 45  # between texel 4 (40) and 5 (50)


def test_atlas_coverage_is_remembered_per_atlas():
    sphere = uv_sphere(8, 16)
    a = atlas_coverage(sphere.uv, sphere.uv_faces, 32, 32)
    assert atlas_coverage(sphere.uv, sphere.uv_faces, 32, 32) is a
    b = atlas_coverage(sphere.uv * 0.5, sphere.uv_faces, 32, 32)
    assert np.array_equal(b, uv_coverage(sphere.uv * 0.5, sphere.uv_faces, 32, 32)) and not np.array_equal(
        a, b
    )
    assert atlas_coverage(sphere.uv, sphere.uv_faces, 16, 32).shape == (16, 32)


def test_sample_map_is_bilinear_with_v_up():
    r = 8
    centres = (np.arange(r) + 0.5) / r
    u, v = np.meshgrid(centres, 1 - centres)  # row 0 at the top: v near 1
    image = np.stack([u, v, u + 2 * v], axis=-1).astype(np.float32)
    uv = np.random.default_rng(1).uniform(0.5 / r, 1 - 0.5 / r, (100, 2))
    np.testing.assert_allclose(
        sample_map(image, uv), np.stack([uv[:, 0], uv[:, 1], uv @ [1, 2]], 1), atol=1e-5
    )
    np.testing.assert_allclose(sample_map(image, np.array([[0.5 / r, 1 - 0.5 / r]])), [image[0, 0]])
