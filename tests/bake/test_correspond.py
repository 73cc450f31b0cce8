import numpy as np
import pytest

from avh.bake.correspond import BOTH_NEG, BOTH_POS, CASES, NEG_ONLY, NONE, POS_ONLY, correspond
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import vertex_normals


def _planes(*planes: tuple[float, bool]) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal squares at heights z, their normals facing +z (True) or −z (False)."""
    vs, fs = [], []
    for z, up in planes:
        v = np.array([[-5, -5, z], [5, -5, z], [5, 5, z], [-5, 5, z]], np.float32)
        f = np.array([[0, 1, 2], [0, 2, 3]]) if up else np.array([[0, 2, 1], [0, 3, 2]])
        fs.append(f + 4 * len(vs))
        vs.append(v)
    return np.concatenate(vs), np.concatenate(fs)


@pytest.mark.parametrize(
    "planes, case, z",
    [
        ([(0.3, True)], POS_ONLY, 0.3),
        ([(-0.2, False)], NEG_ONLY, -0.2),
        ([(0.3, True), (-0.1, True)], POS_ONLY, -0.1),  # both positive: the nearest
        ([(0.1, False), (-0.3, False)], NEG_ONLY, 0.1),  # both negative: the nearest
        ([(0.3, True), (-0.2, False)], BOTH_POS, 0.3),  # positive within twice the negative's distance
        ([(0.39, True), (-0.2, False)], BOTH_POS, 0.39),  # just under twice: still positive
        ([(0.5, True), (-0.2, False)], BOTH_NEG, -0.2),  # positive over twice as far: the negative
        ([(-0.5, True), (0.1, False)], BOTH_NEG, 0.1),
        ([(-0.15, True), (0.1, False)], BOTH_POS, -0.15),
    ],
)
def test_polarity_rule(planes, case, z):
    v, f = _planes(*planes)
    scan = RayEngine(v, f)
    r = np.zeros((1, 3), np.float32)
    n = np.array([[0, 0, 1.0]], np.float32)
    m = correspond(r, n, scan, f, vertex_normals(v, f))
    assert m.case.tolist() == [case]
    assert np.allclose(m.point[0], [0, 0, z], atol=1e-5)
    assert m.distance[0] == pytest.approx(abs(z), abs=1e-5)
    up = dict(planes)[z]
    assert np.allclose(m.normal[0], [0, 0, 1 if up else -1], atol=1e-6)
    assert m.face[0] >= 0
    rebuilt = np.einsum("k,kd->d", m.bary[0], v[f[m.face[0]]])
    assert np.allclose(rebuilt, m.point[0], atol=1e-5)


def test_no_hit_and_counts():
    v, f = _planes((0.3, True))
    scan = RayEngine(v, f)
    r = np.array([[0, 0, 0], [20, 0, 0], [0, 0, 0.3]], np.float32)
    n = np.tile(np.array([[0, 0, 1.0]], np.float32), (3, 1))
    m = correspond(r, n, scan, f, vertex_normals(v, f))
    assert m.case.tolist() == [POS_ONLY, NONE, POS_ONLY]
    assert np.isinf(m.distance[1]) and m.face[1] == -1
    assert m.distance[2] == pytest.approx(0.0, abs=1e-6)  # a scan through r is found at distance 0
    counts = m.counts()
    assert set(counts) == set(CASES) and counts["pos_only"] == 2 and counts["none"] == 1
