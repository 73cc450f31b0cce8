import numpy as np
import pytest

from avh.bake.confidence import (
    at_points,
    distance_score,
    face_visibility,
    normal_match_score,
    vertex_average,
    vertex_visibility,
)
from avh.geometry.engine import RayEngine
from avh.geometry.primitives import uv_sphere


@pytest.mark.parametrize("cosine", [False, True])
def test_closed_sphere_is_visible_and_an_enclosed_one_is_not(cosine):
    outer, inner = uv_sphere(16, 32, 1.0), uv_sphere(12, 24, 0.5)
    v = np.concatenate([outer.vertices, inner.vertices])
    f = np.concatenate([outer.faces, inner.faces + len(outer.vertices)])
    engine = RayEngine(v, f)
    vis = face_visibility(engine, v, f, cosine=cosine)
    n_outer = len(outer.faces)
    assert vis[:n_outer].min() == 1.0
    assert vis[n_outer:].max() == 0.0
    per_vertex = vertex_visibility(engine, v, f, cosine=cosine)
    assert np.allclose(per_vertex[: len(outer.vertices)], 1.0)
    assert np.allclose(per_vertex[len(outer.vertices) :], 0.0)


def test_inside_of_a_sphere_sees_nothing():
    sphere = uv_sphere(16, 32)
    flipped = sphere.faces[:, ::-1].copy()  # normals inward: every ray hits the sphere
    vis = face_visibility(RayEngine(sphere.vertices, flipped), sphere.vertices, flipped)
    assert vis.max() == 0.0


def test_vertex_average_skips_degenerate_faces_and_interpolation():
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 1, 2]])
    vals = vertex_average(np.array([1.0, 0.0, np.nan]), faces, 5)
    assert np.allclose(vals, [0.5, 1.0, 0.5, 0.0, 0.0])
    got = at_points(vals, faces, np.array([0, -1]), np.array([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]]))
    assert np.allclose(got, [0.75, 0.0])


def test_distance_and_normal_scores():
    assert np.allclose(distance_score(np.array([0.0, 0.5, 1.0, 3.0, np.inf]), 1.0), [1, 0.5, 0, 0, 0])
    n = np.array([[0, 0, 1.0]] * 3)
    m = np.array([[0, 0, 1.0], [1, 0, 0.0], [0, 0, -1.0]])
    assert np.allclose(normal_match_score(n, m), [1.0, 0.5, 0.0])
