import numpy as np
import pytest

from avh import parallel
from avh.geometry.engine import RayEngine, fibonacci_hemisphere, hemisphere_visibility, tangent_frames
from avh.geometry.primitives import uv_sphere


def _quad(z: float = 0.0, size: float = 10.0, up: bool = True) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[-size, -size, z], [size, -size, z], [size, size, z], [-size, size, z]], np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]]) if up else np.array([[0, 2, 1], [0, 3, 2]])
    return v, f


def test_cast_hits_sphere_and_barycentrics_rebuild_the_hit():
    mesh = uv_sphere(16, 32)
    engine = RayEngine(mesh.vertices, mesh.faces)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    hits = engine.cast(np.zeros_like(d), d)
    assert hits.hit.all()
    assert np.allclose(hits.t, 1.0, atol=0.02)
    rebuilt = np.einsum("nk,nkd->nd", hits.bary, mesh.vertices[mesh.faces[hits.face]])
    assert np.allclose(rebuilt, d * hits.t[:, None], atol=1e-5)
    assert (np.einsum("nd,nd->n", hits.normal, d) > 0).all()


def test_missed_ray_is_inf_and_minus_one():
    v, f = _quad()
    hits = RayEngine(v, f).cast(np.array([[0, 0, 1.0], [20, 0, 1.0]]), np.array([[0, 0, 1.0], [0, 0, -1.0]]))
    assert hits.face.tolist() == [-1, -1]
    assert np.isinf(hits.t).all()
    assert hits.face.dtype == np.int64


def test_closest_points_on_sphere():
    mesh = uv_sphere(32, 64)
    engine = RayEngine(mesh.vertices, mesh.faces)
    p = np.array([[0, 0, 2.0], [0.3, 0.1, 0.2], [3.0, -1.0, 0.5]], np.float32)
    out = engine.closest(p)
    assert np.allclose(out.t, np.abs(np.linalg.norm(p, axis=1) - 1.0), atol=5e-3)
    rebuilt = np.einsum("nk,nkd->nd", out.bary, mesh.vertices[mesh.faces[out.face]])
    assert np.allclose(rebuilt, out.point, atol=1e-5)


def test_occluded_respects_range():
    v, f = _quad(z=1.0)
    engine = RayEngine(v, f)
    rays = np.array([[0, 0, 0, 0, 0, 1.0], [0, 0, 0, 0, 0, -1.0]], np.float32)
    assert engine.occluded(rays).tolist() == [True, False]
    assert engine.occluded(rays, t_far=0.5).tolist() == [False, False]


@pytest.mark.parametrize("cosine, mean_z", [(False, 0.5), (True, 2.0 / 3.0)])
def test_fibonacci_hemisphere_is_even(cosine, mean_z):
    d = fibonacci_hemisphere(4096, cosine)
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    assert (d[:, 2] >= 0).all()
    assert abs(d[:, 2].mean() - mean_z) < 1e-3  # E[cos θ] under uniform / cosine-weighted sampling
    assert np.abs(d[:, :2].mean(axis=0)).max() < 1e-2


def test_tangent_frames_are_orthonormal():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 3)).astype(np.float32)
    n[:2] = [[0, 0, 1], [0, 0, -1]]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = tangent_frames(n)
    for a, b in [(t1, t2), (t1, n), (t2, n)]:
        assert np.abs(np.einsum("nd,nd->n", a, b)).max() < 1e-5
    assert np.allclose(np.cross(t1, t2), n, atol=1e-5)


def test_hemisphere_visibility_open_and_covered():
    v, f = _quad(z=1.0, size=1000.0)  # the lowest of 64 rays rises 1 in 128
    engine = RayEngine(v, f)
    p = np.zeros((2, 3), np.float32)
    n = np.array([[0, 0, -1.0], [0, 0, 1.0]], np.float32)  # facing away from / towards the big quad
    assert hemisphere_visibility(engine, p, n).tolist() == [1.0, 0.0]


def test_queries_on_one_thread_answer_as_on_every_core(monkeypatch):
    """A frame worker's engine (one thread) gives the inline one's answers to the bit: the cluster's
    bakes are the serial ones, byte for byte."""
    mesh = uv_sphere(32, 64)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(5000, 3)).astype(np.float32)
    points = rng.normal(size=(5000, 3)).astype(np.float32)
    rays = np.concatenate([points * 3, -points], axis=1)

    def answers():
        engine = RayEngine(mesh.vertices, mesh.faces)
        cast, closest = engine.cast(np.zeros_like(d), d), engine.closest(points)
        return [cast.t, cast.face, cast.bary, closest.point, closest.face, engine.occluded(rays, 0.1, 2.0)]

    every_core = answers()
    monkeypatch.setattr(parallel, "_threads", 1)
    assert parallel.cpu_threads() == 1
    for a, b in zip(every_core, answers(), strict=True):
        assert np.array_equal(a, b)
