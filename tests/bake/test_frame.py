import dataclasses
import json

import numpy as np
import pytest

from avh.bake.correspond import BOTH_POS, CASES
from avh.bake.frame import (
    BakeConfig,
    BakeError,
    bake_frame,
)
from avh.bake.maps import write_frame
from avh.errors import AvhError
from avh.geometry.mesh import Mesh
from avh.geometry.primitives import uv_sphere
from avh.storage import read_exr, read_png
from bake.conftest import BODY_RADIUS


def _truth(layout, body):
    """Twin s of every valid texel and the true displacement (scan radius − |s|) along the radius."""
    s = layout.texels.sample(body.vertices)
    u = s / np.linalg.norm(s, axis=1, keepdims=True)
    return s, u - s


@pytest.mark.parametrize("register", [False, True])
def test_sphere_onto_smaller_sphere(scan_sphere, direction_color, body, layout, register):
    cfg = BakeConfig(resolution=64, register=register)
    maps = bake_frame(body, scan_sphere, layout, cfg)
    tm = layout.texels
    s, truth = _truth(layout, body)
    d = maps.displacement.reshape(-1, 3)[tm.texels]
    err = np.linalg.norm(d - truth, axis=1)
    assert np.linalg.norm(truth, axis=1).mean() == pytest.approx(1 - BODY_RADIUS, abs=2e-3)
    assert err.mean() < 5e-4 and err.max() < 2e-3  # faceting of the two lat-long spheres
    color = maps.texture.reshape(-1, 3)[tm.texels].astype(float)
    x = s + d
    expected = direction_color(x / np.linalg.norm(x, axis=1, keepdims=True))
    assert np.abs(color - expected).mean() < 0.5 and np.abs(color - expected).max() <= 3
    st = maps.stats
    assert st["cases"]["both_pos"] == st["valid_texels"]  # +n hits the scan, −n its far (negative) side
    assert set(st["cases"]) == set(CASES) and BOTH_POS == CASES.index("both_pos")
    assert maps.valid.sum() == st["valid_texels"]
    assert (maps.confidence[~maps.valid] == 0).all() and (maps.visibility_w[~maps.valid] == 0).all()
    assert np.allclose(maps.visibility_w[maps.valid], 1.0)  # a convex body sees the whole hemisphere
    kappa = maps.confidence[maps.valid]
    if register:
        # M^R lies on the scan: δ ≈ 1, normals agree, both spheres fully visible.
        assert kappa.mean() > 0.95 and st["coverage_0.5"] == 1.0
        assert st["registration"]["distance_after_mm"] < 0.05 * st["registration"]["distance_before_mm"]
    else:
        # κ = δ = 1 − 0.05 / (diagonal / 50) with the diagonal of the fit's bounding box.
        clip = np.linalg.norm(body.vertices.max(0) - body.vertices.min(0)) / 50
        assert kappa.mean() == pytest.approx(1 - (1 - BODY_RADIUS) / clip, abs=0.02)
    assert np.isfinite(maps.displacement).all() and maps.displacement.dtype == np.float32
    assert set(st["seconds"]) >= {"register", "correspond", "visibility_scan", "inpaint", "total"}


def test_a_match_beyond_the_distance_clip_is_inpainted(scan_sphere, body, layout):
    """A cap of the scan pushed far out: its texels' rays still meet it (the paper would keep those
    matches with κ = 0, and a spike in the maps); they are inpainted from the good matches around."""
    radial = scan_sphere.vertices / np.linalg.norm(scan_sphere.vertices, axis=1, keepdims=True)
    pushed = dataclasses.replace(
        scan_sphere, vertices=np.where(radial[:, :1] > 0.9, 1.6 * scan_sphere.vertices, scan_sphere.vertices)
    )
    maps = bake_frame(body, pushed, layout, BakeConfig(resolution=64, register=False))
    tm = layout.texels
    s, truth = _truth(layout, body)
    d = np.linalg.norm(maps.displacement.reshape(-1, 3)[tm.texels], axis=1)
    cap = (s / np.linalg.norm(s, axis=1, keepdims=True))[:, 0] > 0.97
    clip = np.linalg.norm(body.vertices.max(0) - body.vertices.min(0)) / 50
    assert cap.sum() > 10 and maps.stats["far_matches"] > 0
    assert (maps.confidence.ravel()[tm.texels][cap] == 0).all()
    assert d[cap].max() < clip  # the good matches' ~5 cm, not the cap's 65 cm
    assert np.abs(d[~cap & (d < clip)] - (1 - BODY_RADIUS)).mean() < 2e-3


def test_write_frame_round_trip(tmp_path, scan_sphere, body, layout):
    cfg = BakeConfig(resolution=64, register=False)
    maps = bake_frame(body, scan_sphere, layout, cfg)
    write_frame(tmp_path / "000000", maps, dataclasses.asdict(cfg))
    folder = tmp_path / "000000"
    assert sorted(p.name for p in folder.iterdir()) == [
        "confidence.exr",
        "displacement.exr",
        "stats.json",
        "texture.png",
        "valid.png",
        "visibility_w.exr",
    ]
    assert np.array_equal(read_png(folder / "texture.png"), maps.texture)
    assert np.array_equal(read_exr(folder / "displacement.exr"), maps.displacement)
    assert np.array_equal(read_exr(folder / "confidence.exr"), maps.confidence)
    assert np.array_equal(read_exr(folder / "visibility_w.exr"), maps.visibility_w)
    assert np.array_equal(read_png(folder / "valid.png") > 0, maps.valid)
    stats = json.loads((folder / "stats.json").read_text())
    assert stats["ok"] and stats["config"]["resolution"] == 64 and stats["config"]["visibility_rays"] == 64


def _broken(scan: Mesh, what: str) -> tuple[Mesh, Mesh | None]:
    s = dataclasses.replace(scan)
    body = None
    if what == "no texture":
        s.texture = None
    elif what == "no uv":
        s.uv = None
    elif what == "quads":
        s.faces = np.concatenate([s.faces, s.faces[:, :1]], axis=1)
    elif what == "nan":
        s.vertices = s.vertices.copy()
        s.vertices[5] = np.nan
    elif what == "degenerate":
        s.faces = s.faces.copy()
        s.faces[: len(s.faces) // 10, 2] = s.faces[: len(s.faces) // 10, 1]
    elif what == "empty":
        s.vertices = np.zeros((0, 3), np.float32)
        s.faces = np.zeros((0, 3), np.int64)
    elif what == "far":
        s.vertices = s.vertices + np.float32([0.5, 0, 0])
    elif what == "body vertices":
        body = uv_sphere(16, 32, BODY_RADIUS)
    return s, body


@pytest.mark.parametrize(
    "what, reason",
    [
        ("no texture", "scan has no texture or UVs"),
        ("no uv", "scan has no texture or UVs"),
        ("quads", "scan has non-triangle faces"),
        ("nan", "scan has faces with NaN"),
        ("degenerate", r"scan has 10\.0% degenerate"),
        ("empty", "scan is empty"),
        ("far", "scan is far from its fit"),
        ("body vertices", "body mesh has 482 vertices, its layout 1986"),
    ],
)
def test_broken_input_fails_with_its_reason(scan_sphere, body, layout, what, reason):
    scan, other_body = _broken(scan_sphere, what)
    with pytest.raises(BakeError, match=reason) as info:
        bake_frame(other_body or body, scan, layout, BakeConfig(resolution=64))
    assert isinstance(info.value, AvhError)


def test_a_few_degenerate_faces_are_tolerated(scan_sphere, body, layout):
    scan = dataclasses.replace(scan_sphere, faces=scan_sphere.faces.copy())
    scan.faces[:10, 2] = scan.faces[:10, 1]
    maps = bake_frame(body, scan, layout, BakeConfig(resolution=64, register=False))
    assert maps.stats["matched"] > 0.99


def test_a_scan_split_at_its_seams_bakes_like_the_welded_one(scan_sphere, body, layout):
    # Real scans come with vertices split wherever the atlas cuts; normals and visibility must not see it.
    split = dataclasses.replace(
        scan_sphere,
        vertices=scan_sphere.vertices[scan_sphere.faces].reshape(-1, 3),
        faces=np.arange(3 * len(scan_sphere.faces)).reshape(-1, 3),
    )
    cfg = BakeConfig(resolution=64)
    a = bake_frame(body, scan_sphere, layout, cfg)
    b = bake_frame(body, split, layout, cfg)
    assert np.allclose(a.displacement, b.displacement, atol=1e-6)
    assert np.allclose(a.confidence, b.confidence, atol=1e-5)
    assert np.array_equal(a.texture, b.texture)
