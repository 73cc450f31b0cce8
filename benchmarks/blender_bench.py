"""Blender's Cycles "selected to active" bake of the bake benchmark's pair, for comparison with avh's
color + displacement transfer. Optional: needs ``bpy`` (a 374 MB wheel that pins its own numpy), so
it runs in its own environment and reads the pair that ``bake_bench.py --save-pair`` wrote:

    PYTHONPATH=src python benchmarks/bake_bench.py --save-pair /tmp/pair.npz --no-nricp
    pip install --target /tmp/bpydeps bpy
    PYTHONPATH=/tmp/bpydeps python benchmarks/blender_bench.py /tmp/pair.npz [--resolution 1024]

Bakes, onto the body's UV layout, the scan's color (EMIT of its texture) and the hit position
(POSITION, from which the displacement follows), each timed; margin 3 texels.
"""

from __future__ import annotations

import argparse
import json
import time

import bpy
import numpy as np


def _object(
    name: str, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray, uv_faces: np.ndarray
) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices.tolist(), [], faces.tolist())
    layer = mesh.uv_layers.new(name="UV")
    layer.data.foreach_set("uv", uv[uv_faces].reshape(-1).astype(np.float32))
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _material(obj: bpy.types.Object, image: bpy.types.Image, emit: bool) -> None:
    mat = bpy.data.materials.new(obj.name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = image
    if emit:
        emission = nodes.new("ShaderNodeEmission")
        links.new(tex.outputs["Color"], emission.inputs["Color"])
        links.new(emission.outputs["Emission"], nodes["Material Output"].inputs["Surface"])
    nodes.active = tex
    obj.data.materials.append(mat)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("pair")
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=2, help="bakes per kind; the best is reported")
    args = ap.parse_args()
    d = np.load(args.pair)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 1
    scene.render.bake.margin = 3

    t = time.perf_counter()
    body = _object("body", d["bv"], d["bf"], d["buv"], d["buf"])
    scan = _object("scan", d["sv"], d["sf"], d["suv"], d["suf"])
    tex = d["tex"]
    h, w = tex.shape[:2]
    scan_image = bpy.data.images.new("scan", w, h)
    rgba = np.concatenate([tex[::-1] / 255.0, np.ones((h, w, 1))], axis=2).astype(np.float32)
    scan_image.pixels.foreach_set(rgba.ravel())
    _material(scan, scan_image, emit=True)
    r = args.resolution
    target = bpy.data.images.new("target", r, r, float_buffer=True)
    _material(body, target, emit=False)
    setup_s = time.perf_counter() - t

    for obj in (body, scan):
        obj.select_set(True)
    bpy.context.view_layer.objects.active = body
    results = {"setup_s": round(setup_s, 2), "resolution": r}
    for kind in ("EMIT", "POSITION"):
        times = []
        for _ in range(args.repeat):
            t = time.perf_counter()
            bpy.ops.object.bake(type=kind, use_selected_to_active=True, cage_extrusion=0.02, margin=3)
            times.append(round(time.perf_counter() - t, 3))
        results[f"{kind.lower()}_s_all"] = times
        results[f"{kind.lower()}_s"] = min(times)
    results["color_plus_position_s"] = round(results["emit_s"] + results["position_s"], 3)
    # Sanity: baked positions should lie on the scan, near the body.
    pos = np.empty(r * r * 4, np.float32)
    target.pixels.foreach_get(pos)
    pos = pos.reshape(r, r, 4)[::-1, :, :3].reshape(-1, 3)
    baked = np.abs(pos).sum(axis=1) > 0
    results["baked_texels"] = int(baked.sum())
    lo, hi = d["sv"].min(axis=0) - 0.01, d["sv"].max(axis=0) + 0.01
    results["baked_inside_scan_box"] = float(np.mean(((pos[baked] >= lo) & (pos[baked] <= hi)).all(axis=1)))
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
