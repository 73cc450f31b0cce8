"""Per-frame bake benchmark: every step at 1024² for a ~100 k-triangle scan against a ~14 k-vertex
body-like mesh, and our registration beside trimesh's ``nricp_sumner`` on the same pair.

The body is a torso, a head, two arms hanging beside the torso and two legs (lat-long ellipsoids, six UV
charts packed into the square, ~60% of it covered like a real body layout); the scan is the same figure
with a new, ~7× denser topology, cloth-like bumps of up to ±1.5 cm, a 1 cm looser fit, a rotated seam
and a 2048² atlas. Arms occlude the torso and the parts intersect, as in real scans.

    PYTHONPATH=src python benchmarks/bake_bench.py [--resolution 1024] [--no-nricp]
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time

import numpy as np
import torch

from avh.bake.frame import BakeConfig, bake_frame, prepare_layout, write_frame
from avh.bake.register import register
from avh.geometry.engine import RayEngine
from avh.geometry.mesh import Mesh, vertex_normals
from avh.geometry.primitives import sphere_direction, uv_sphere
from avh.geometry.uv import texel_centres

# name: centre, radii (metres, Z up), body lat/lon segments, UV rectangle (u0, v0, du, dv)
PARTS = {
    "torso": ((0.0, 0.0, 1.15), (0.18, 0.12, 0.32), (56, 80), (0.02, 0.40, 0.46, 0.58)),
    "head": ((0.0, 0.0, 1.62), (0.09, 0.10, 0.12), (30, 40), (0.50, 0.70, 0.22, 0.28)),
    "arm_l": ((0.30, 0.0, 1.15), (0.05, 0.05, 0.30), (40, 24), (0.74, 0.40, 0.12, 0.58)),
    "arm_r": ((-0.30, 0.0, 1.15), (0.05, 0.05, 0.30), (40, 24), (0.87, 0.40, 0.12, 0.58)),
    "leg_l": ((0.10, 0.0, 0.45), (0.08, 0.08, 0.45), (56, 32), (0.02, 0.02, 0.46, 0.36)),
    "leg_r": ((-0.10, 0.0, 0.45), (0.08, 0.08, 0.45), (56, 32), (0.50, 0.02, 0.46, 0.36)),
}


def _figure(density: float, inflate: float, bumps: bool, seam: float) -> Mesh:
    vs, fs, uvs, ufs = [], [], [], []
    for k, (centre, radii, (n_lat, n_lon), (u0, v0, du, dv)) in enumerate(PARTS.values()):
        part = uv_sphere(int(n_lat * density), int(n_lon * density))
        u = part.vertices.astype(np.float64)
        c, s = np.cos(seam), np.sin(seam)
        u = u @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        offset_m = np.full(len(u), inflate)
        if bumps:
            phase = 1.7 * k
            offset_m += 0.015 * (
                0.6 * np.sin(9 * u[:, 2] + phase) * np.cos(5 * np.arctan2(u[:, 1], u[:, 0]))
                + 0.4 * np.sin(23 * u[:, 0] + 17 * u[:, 1] + phase)
            )
        normal = u / np.asarray(radii)
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        vs.append((u * radii + centre + offset_m[:, None] * normal).astype(np.float32))
        offset = sum(len(v) for v in vs[:-1])
        fs.append(part.faces + offset)
        ufs.append(part.uv_faces + sum(len(t) for t in uvs))
        uvs.append(part.uv * np.float32([du, dv]) + np.float32([u0, v0]))
    return Mesh(np.concatenate(vs), np.concatenate(fs), np.concatenate(uvs), np.concatenate(ufs))


def make_pair() -> tuple[Mesh, Mesh]:
    """(body M^S, textured scan)."""
    body = _figure(1.13, 0.0, False, 0.0)
    scan = _figure(2.13, 0.01, True, 0.4)
    # Scan texture: a color per chart texel from its lat-long direction and chart index.
    h = 2048
    centres = texel_centres(h).reshape(-1, 2)
    tex = np.zeros((h * h, 3), np.float32)
    for k, (*_, (u0, v0, du, dv)) in enumerate(PARTS.values()):
        inside = (centres[:, 0] >= u0) & (centres[:, 0] < u0 + du) & (centres[:, 1] >= v0) & (centres[:, 1] < v0 + dv)
        local = (centres[inside] - [u0, v0]) / [du, dv]
        d = sphere_direction(local)
        tex[inside] = 0.5 + 0.4 * np.sin(np.stack([7 * d[:, 0], 5 * d[:, 1] + k, 9 * d[:, 2]], 1))
    scan.texture = (tex.reshape(h, h, 3) * 255).astype(np.uint8)
    return body, scan


def mean_distance(engine: RayEngine, points: np.ndarray) -> float:
    return float(engine.closest(points).t.mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--no-nricp", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(2)
    body, scan = make_pair()
    print(f"body {len(body.vertices)} vertices {len(body.faces)} faces; scan {len(scan.faces)} faces")
    results: dict[str, object] = {}

    cfg = BakeConfig(resolution=args.resolution)
    t = time.perf_counter()
    layout = prepare_layout(body, cfg)
    results["layout_once_per_body_s"] = round(time.perf_counter() - t, 3)
    results["layout_coverage"] = float(layout.texels.valid.mean())

    bake_frame(body, scan, layout, cfg)  # warm up
    for name, c in [
        ("bake", cfg),
        ("bake_no_registration", BakeConfig(resolution=args.resolution, register=False)),
        ("bake_cosine", BakeConfig(resolution=args.resolution, cosine_visibility=True)),
    ]:
        t = time.perf_counter()
        maps = bake_frame(body, scan, layout, c)
        elapsed = time.perf_counter() - t
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            write_frame(maps, tmp, c)
            write_s = time.perf_counter() - t
        st = maps.stats
        results[name] = {
            "bake_s": round(elapsed, 3),
            "write_s": round(write_s, 3),
            "steps_s": st["seconds"],
            "mean_confidence": round(st["mean_confidence"], 4),
            "coverage_0.5": round(st["coverage_0.5"], 4),
            "matched": round(st["matched"], 4),
            "cases": st["cases"],
            "registration": st["registration"],
        }
    results["peak_rss_mb_bake"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # Registration beside trimesh's nricp_sumner, same pair, same measure.
    from avh.geometry.mesh import weld

    sv, sf, _ = weld(scan.vertices, scan.faces, 1e-6)
    engine = RayEngine(sv, sf)
    normals = vertex_normals(sv, sf)
    t = time.perf_counter()
    reg = register(body.vertices, body.faces, engine, sf, normals, cfg.registration, layout.laplacian)
    ours_s = time.perf_counter() - t
    results["registration"] = {
        "before_mean_mm": mean_distance(engine, body.vertices) * 1000,
        "ours_s": round(ours_s, 3),
        "ours_mean_mm": mean_distance(engine, reg.vertices) * 1000,
        "ours_iterations": cfg.registration.iterations,
    }
    if not args.no_nricp:
        import trimesh

        src = trimesh.Trimesh(body.vertices, body.faces, process=False)
        tgt = trimesh.Trimesh(sv, sf, process=False)
        t = time.perf_counter()
        out = trimesh.registration.nricp_sumner(src, tgt)
        results["registration"]["nricp_sumner_s"] = round(time.perf_counter() - t, 3)
        results["registration"]["nricp_sumner_mean_mm"] = mean_distance(engine, np.asarray(out, np.float32)) * 1000
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
