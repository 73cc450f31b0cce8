import numpy as np

from avh.bake.register import RegisterConfig, register
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import vertex_normals
from avh.geometry.primitives import uv_sphere


def _scan(keep=None):
    scan = uv_sphere(96, 192)
    faces = scan.faces
    if keep is not None:
        faces = faces[keep(scan.vertices[faces].mean(axis=1))]
    return RayEngine(scan.vertices, faces), faces, vertex_normals(scan.vertices, scan.faces)


def test_registration_pulls_a_perturbed_sphere_onto_the_true_one_along_normals():
    body = uv_sphere(24, 48)
    u = body.vertices / np.linalg.norm(body.vertices, axis=1, keepdims=True)
    bump = 0.01 + 0.015 * np.sin(3 * u[:, 0]) * np.cos(2 * u[:, 1])
    p = (u * (1 + bump[:, None])).astype(np.float32)
    engine, faces, normals = _scan()
    reg = register(p, body.faces, engine, faces, normals, RegisterConfig(iterations=20))
    before = np.abs(np.linalg.norm(p, axis=1) - 1)
    after = np.abs(np.linalg.norm(reg.vertices, axis=1) - 1)
    assert after.mean() < 0.05 * before.mean()
    assert reg.distance_after < 0.05 * reg.distance_before
    # No tangential drift: each vertex stays on its M^S normal line.
    n = vertex_normals(p, body.faces)
    move = reg.vertices - p
    assert np.abs(np.cross(move, n)).max() < 1e-6
    assert np.allclose(move, reg.offset[:, None] * n, atol=1e-6)
    assert reg.matched == 1.0


def test_registration_ignores_scan_parts_that_are_missing():
    body = uv_sphere(24, 48, 1.02)
    engine, faces, normals = _scan(keep=lambda c: c[:, 2] < 0.5)  # the scan lacks its north cap
    reg = register(body.vertices, body.faces, engine, faces, normals)
    z = body.vertices[:, 2] / 1.02
    low = z < 0.3
    assert np.abs(np.linalg.norm(reg.vertices[low], axis=1) - 1).max() < 2e-3
    # Cap vertices are not dragged to the scan's rim (that would move the pole by ~0.5).
    assert np.abs(reg.offset[z > 0.6]).max() < 0.03
    assert reg.matched < 1.0
