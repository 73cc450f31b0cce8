"""Large scans (≥ 1 M triangles): time and peak memory of one frame's import and bake at 1024².

A person-sized body (an ellipsoid, 1.7 m, its own UV layout) and a scan of it with ``--triangles``
triangles (a denser, bumpier ellipsoid 1 cm outside it), written as a studio would: a textured OBJ
(2048² JPEG, two materials: the upper and lower half) and a vertex-coloured binary PLY. Each step runs in
a process of its own, so its peak resident memory is its own:

- ``read_obj`` / ``read_trimesh``: the OBJ read by avh's reader and by trimesh's (the choice of reader);
- ``import``: one scan through ``avh capture import``'s conversion (read, rotate, scale to metres from
  ``--units mm``, size check, rewrite into the capture folder);
- ``bake``: the converted scan read back and baked at ``--resolution`` (:func:`avh.bake.frame.bake_frame`,
  the paper's settings).

    PYTHONPATH=src python benchmarks/large_scan.py [--triangles 1100000] [--resolution 1024]
        [--texture 2048] [--out /tmp/avh_large_scan]

Prints one JSON document: per format and step, seconds and peak RSS (MB), and each process's RSS
before its step (Python and the libraries). ``--triangles``/``--resolution``/``--texture`` smaller only
make the test suite's smoke run.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image

from avh.bake.frame import BakeConfig, bake_frame, prepare_layout
from avh.capture.ingest import convert_scan
from avh.geometry.mesh import Mesh, vertex_normals
from avh.geometry.meshio import load_scan, obj_uv_text, read_obj, write_colored_ply
from avh.geometry.primitives import uv_sphere

RADII = (0.22, 0.14, 0.85)
CENTRE = np.array([0.0, 0.0, 0.86])


def body_mesh() -> Mesh:
    """M^S: a 1.7 m ellipsoid, ~16 k triangles, with the lat-long UV layout."""
    mesh = uv_sphere(64, 128, RADII)
    mesh.vertices = (mesh.vertices + CENTRE).astype(np.float32)
    return mesh


def scan_mesh(triangles: int) -> Mesh:
    """The scan: ~``triangles`` triangles, 1 cm outside the body with ±5 mm bumps, colour a function of
    position (per vertex)."""
    n = max(8, int(round(np.sqrt(triangles / 4))))
    mesh = uv_sphere(n, 2 * n, RADII)
    normals = vertex_normals(mesh.vertices, mesh.faces)
    u = mesh.vertices.astype(np.float64)
    bumps = 0.01 + 0.005 * np.sin(40 * u[:, 2]) * np.cos(13 * np.arctan2(u[:, 1], u[:, 0]))
    mesh.vertices = (u + CENTRE + bumps[:, None] * normals).astype(np.float32)
    p = mesh.vertices.astype(np.float64)
    rgb = 0.5 + 0.4 * np.stack(
        [np.sin(11 * p[:, 2]), np.cos(7 * p[:, 0] + 3 * p[:, 1]), np.sin(5 * p[:, 1])], 1
    )
    mesh.colors = np.clip(np.rint(rgb * 255), 0, 255).astype(np.uint8)
    return mesh


def write_user_files(out: Path, triangles: int, texture: int) -> dict[str, Path]:
    """The scan in millimetres as a two-material textured OBJ (JPEG images) and a vertex-coloured PLY."""
    scan = scan_mesh(triangles)
    mm = scan.vertices * 1000.0
    ply = out / "scan_000001.ply"
    write_colored_ply(ply, Mesh(mm, scan.faces, colors=scan.colors))
    assert scan.uv is not None and scan.uv_faces is not None
    rng = np.random.default_rng(0)
    for name in ("upper", "lower"):
        image = rng.integers(0, 256, (texture // 8, texture // 8, 3), dtype=np.uint8)
        Image.fromarray(image).resize((texture, texture)).save(out / f"{name}.jpg", quality=90)
    (out / "scan.mtl").write_text("newmtl upper\nmap_Kd upper.jpg\nnewmtl lower\nmap_Kd lower.jpg\n")
    upper = scan.vertices[scan.faces].mean(axis=1)[:, 2] > CENTRE[2]
    obj = out / "scan_000001.obj"
    with open(obj, "w") as f:
        f.write("mtllib scan.mtl\n")
        f.write(("v %.3f %.3f %.3f\n" * len(mm)) % tuple(mm.ravel().tolist()))
        f.write(obj_uv_text(scan.uv))
        for name, part in (("upper", upper), ("lower", ~upper)):
            both = np.stack([scan.faces[part] + 1, scan.uv_faces[part] + 1], axis=2).reshape(-1, 6)
            f.write(f"usemtl {name}\n" + ("f %d/%d %d/%d %d/%d\n" * len(both)) % tuple(both.ravel().tolist()))
    return {"obj": obj, "ply": ply}


def peak_rss_mb() -> float:
    """This process's peak resident memory (MB): Linux's VmHWM, which starts afresh at exec (``ru_maxrss``
    would carry the parent's peak into the child)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def step(name: str, source: Path, work: Path, resolution: int) -> dict[str, float]:
    """One step in this process: its seconds, peak RSS and the RSS before it (MB; trimesh, which reads
    PLY and GLB, imported before, as in a stage that has read one scan)."""
    import trimesh

    before = peak_rss_mb()
    start = time.perf_counter()
    record: dict[str, float] = {}
    if name == "read_obj":
        record["triangles"] = len(read_obj(source).faces)
    elif name == "read_trimesh":
        record["triangles"] = len(trimesh.load(source, force="mesh", process=False).faces)
    elif name == "import":
        record["triangles"] = convert_scan((source, work, np.eye(3), "mm"))
    elif name == "bake":
        body = body_mesh()
        layout = prepare_layout(body, BakeConfig(resolution=resolution))
        layout_s = time.perf_counter() - start
        scan = load_scan(next(p for p in sorted(work.iterdir()) if p.name in ("scan.obj", "scan.ply")))
        read_s = time.perf_counter() - start - layout_s
        maps = bake_frame(body, scan, layout, BakeConfig(resolution=resolution))
        record |= {"layout_s": layout_s, "read_s": read_s, "coverage_0.5": maps.stats["coverage_0.5"]}
        record |= {f"bake_{k}_s": v for k, v in maps.stats["seconds"].items()}
    record["seconds"] = time.perf_counter() - start
    record["peak_rss_mb"] = peak_rss_mb()
    record["rss_before_mb"] = before
    return {k: round(v, 3) for k, v in record.items()}


def run_step(name: str, source: Path, work: Path, resolution: int) -> dict[str, float]:
    command = [sys.executable, __file__, "--step", name, "--source", str(source), "--work", str(work)]
    result = subprocess.run(
        [*command, "--resolution", str(resolution)], capture_output=True, text=True, check=False
    )
    if result.returncode != 0:
        raise SystemExit(f"step {name} on {source} failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--triangles", type=int, default=1_100_000)
    parser.add_argument("--resolution", type=int, default=1024)
    parser.add_argument("--texture", type=int, default=2048, help="the OBJ's two JPEG images' size")
    parser.add_argument("--out", type=Path, default=Path("/tmp/avh_large_scan"))
    parser.add_argument("--step", help=argparse.SUPPRESS)
    parser.add_argument("--source", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.step:
        print(json.dumps(step(args.step, args.source, args.work, args.resolution)))
        return
    shutil.rmtree(args.out, ignore_errors=True)
    (args.out / "user").mkdir(parents=True)
    files = write_user_files(args.out / "user", args.triangles, args.texture)
    results: dict[str, dict] = {"triangles": {}, "file_mb": {}}
    for fmt, source in files.items():
        work = args.out / "capture" / fmt
        work.mkdir(parents=True)
        results["file_mb"][fmt] = round(source.stat().st_size / 2**20, 1)
        steps = ("read_obj", "read_trimesh", "import", "bake") if fmt == "obj" else ("import", "bake")
        results[fmt] = {name: run_step(name, source, work, args.resolution) for name in steps}
        results["triangles"][fmt] = results[fmt]["import"]["triangles"]
    print(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
