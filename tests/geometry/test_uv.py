import numpy as np

from avh.geometry.mesh import interpolate, uniform_laplacian, vertex_normals, weld
from avh.geometry.primitives import sphere_direction, uv_sphere
from avh.geometry.uv import TexelCoverage, rasterize_uv, texel_centres, texel_map, uv_coverage


def _square(lo: float = 0.25, hi: float = 0.75) -> tuple[np.ndarray, np.ndarray]:
    uv = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], np.float32)
    return uv, np.array([[0, 1, 2], [0, 2, 3]])


def test_texel_centres_follow_the_convention():
    c = texel_centres(4)
    assert np.allclose(c[0, 0], [0.125, 0.875])  # row 0 is the top: v near 1
    assert np.allclose(c[3, 3], [0.875, 0.125])
    assert texel_centres(2, 4).shape == (2, 4, 2)


def test_rasterize_covers_exactly_the_texels_inside():
    uv, f = _square()
    face, bary = rasterize_uv(uv, f, 64)
    c = texel_centres(64)
    inside = (c > 0.25).all(-1) & (c < 0.75).all(-1)
    assert np.array_equal(face >= 0, inside)
    rebuilt = np.einsum("hwk,hwkd->hwd", bary, uv[f[np.maximum(face, 0)]])
    assert np.allclose(rebuilt[inside], c[inside], atol=1e-6)


def test_texel_map_interpolates_linearly_and_maps_sphere_uvs_to_their_direction():
    mesh = uv_sphere(24, 48)
    tm = texel_map(mesh.uv, mesh.uv_faces, mesh.faces, len(mesh.vertices), 64)
    assert tm.matrix.shape == (tm.valid.sum(), len(mesh.vertices))
    assert np.allclose(np.asarray(tm.matrix.sum(axis=1)).ravel(), 1.0, atol=1e-5)
    p = tm.sample(mesh.vertices)
    # Away from the poles a texel's point lies in the direction its UV names (to faceting accuracy).
    c = texel_centres(64).reshape(-1, 2)[tm.texels]
    band = np.abs(c[:, 1] - 0.5) < 0.4
    d = sphere_direction(c[band])
    cos = np.einsum("nd,nd->n", p[band] / np.linalg.norm(p[band], axis=1, keepdims=True), d)
    assert cos.min() > np.cos(np.radians(1.0))
    assert np.allclose(tm.image(p).reshape(-1, 3)[tm.texels], p)
    assert tm.image(p)[~tm.valid].max() == 0


def test_weld_merges_split_vertices_and_keeps_face_order():
    mesh = uv_sphere(8, 16)
    split_v = mesh.vertices[mesh.faces].reshape(-1, 3)
    split_f = np.arange(len(split_v)).reshape(-1, 3)
    wv, wf, index = weld(split_v, split_f)
    assert len(wv) == len(mesh.vertices)
    assert np.allclose(wv[wf], mesh.vertices[mesh.faces])
    assert np.allclose(wv[index], split_v)
    n = vertex_normals(wv, wf)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)


def test_uniform_laplacian_kills_constants_and_linear_functions_on_a_grid():
    k = 6
    y, x = np.mgrid[0:k, 0:k]
    idx = (y * k + x)[:-1, :-1].ravel()
    faces = np.concatenate(
        [np.stack([idx, idx + 1, idx + k + 1], 1), np.stack([idx, idx + k + 1, idx + k], 1)]
    )
    lap = uniform_laplacian(faces, k * k)
    assert np.abs(lap @ np.ones(k * k)).max() < 1e-6
    f = (2 * x + 3 * y).ravel().astype(float)
    interior = ((x > 0) & (x < k - 1) & (y > 0) & (y < k - 1)).ravel()
    assert np.abs((lap @ f)[interior]).max() < 1e-5


def test_uv_coverage_matches_exact_rasterisation():
    rng = np.random.default_rng(0)
    uv = rng.random((300, 2)).astype(np.float32)  # overlapping triangles, thin gaps
    faces = rng.integers(0, 300, (100, 3))
    sphere = uv_sphere(12, 24)
    for uvs, f in [(uv, faces), (sphere.uv, sphere.uv_faces), (sphere.uv * 0.5 + 0.2, sphere.uv_faces)]:
        for h, w in [(64, 64), (37, 91)]:
            exact = rasterize_uv(uvs, f, h, w)[0] >= 0
            assert np.array_equal(uv_coverage(uvs, f, h, w), exact)


def test_texel_coverage_decides_the_texels_asked_as_the_whole_map():
    rng = np.random.default_rng(1)
    sphere = uv_sphere(12, 24)
    for uvs, f in [
        (rng.random((300, 2)).astype(np.float32), rng.integers(0, 300, (100, 3))),
        (sphere.uv * 0.5 + 0.2, sphere.uv_faces),
    ]:
        exact = (rasterize_uv(uvs, f, 37, 91)[0] >= 0).ravel()
        lazy = TexelCoverage(uvs, f, 37, 91)
        asked = rng.integers(0, exact.size, 500)
        assert np.array_equal(lazy[asked], exact[asked])
        assert (lazy.state >= 0).sum() == len(np.unique(asked))  # only those were decided
        assert np.array_equal(lazy[np.arange(exact.size)], exact)


def test_texel_map_leaves_out_excluded_faces():
    uv, f = _square()
    tm = texel_map(uv, f, f, 4, 32, valid_faces=np.array([False, True]))
    full = texel_map(uv, f, f, 4, 32)
    assert set(np.unique(tm.face)) == {-1, 1}
    assert tm.valid.sum() == (full.face == 1).sum() and tm.matrix.shape[0] == tm.valid.sum()


def test_interpolate_at_surface_points():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    f = np.array([[0, 1, 2]])
    out = interpolate(v, f, np.array([0, -1]), np.array([[0.2, 0.3, 0.5], [1.0, 0.0, 0.0]], np.float32))
    assert np.allclose(out, [[0.3, 0.5, 0.0], [0.0, 0.0, 0.0]])
