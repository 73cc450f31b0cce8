"""``avh export-avatar``: a trained run as a real-time avatar package for engines (Unity, three.js).

```
DIR/avatar.onnx    the network: pose (1, 23, 3) → texture and displacement maps
DIR/body.glb       the run's body (anny, in the run's shape), skinned, in its rest pose, glTF's Y-up axes
DIR/avatar.json    how to drive it: tensors, UV convention, joints → glTF nodes, the per-frame recipe
DIR/motion.json    optional (``motion``): a clip to play, per frame the pose and the global placement
```

The GLB holds the skin (``valid_faces``), its vertices split at UV seams, v written as 1 − v, anny's
Z-up (x, y, z) turned into glTF's (x, z, −y) like the per-pose GLBs of ``avh animate``. Its skeleton
has one node per anny bone that carries skin weight or lies above one (or above a pose-driven bone), at
the bone's head, each rest rotation the identity: anny's ``local-ref`` deltas rotate about the bone's
head in world-aligned axes, relative to the parent, so the node chain ``V_c = V_p · T(h_c − h_p) ·
R(D_c)`` is anny's forward kinematics and a pose joint's rotation is its node's local rotation. The
inverse bind matrices are ``T(−h_c)``. Each vertex keeps its ``influences`` largest anny weights (4:
three.js's limit; 8 makes anny's ≤ 6 exact), renormalised. The material's base colour is the network's
texture at the zero pose.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from avh import checks
from avh.avatar.animate import motion_fits, read_poses
from avh.avatar.synthesize import Run, load_run, synthesize
from avh.body.anny import SMPL_TO_ANNY, AnnyBody
from avh.body.avatar_mesh import fill_outside, nearest_valid
from avh.body.fit import FrameFit
from avh.body.motion import MotionOptions, read_motion
from avh.capture.layout import CAPTURE_FILE
from avh.errors import AvhError
from avh.geometry.gltf import ARRAY_BUFFER, GLTF_AXES, GltfBuffer, glb_bytes, split_seams, textured_document
from avh.geometry.mesh import Mesh, vertex_normals
from avh.geometry.uv import texel_map
from avh.model.export import export_onnx
from avh.model.network import DISPLACEMENT_RANGE
from avh.resume import open_output
from avh.storage import atomic_path, read_json, write_json

AXES = GLTF_AXES["z"]
"""anny (x, y, z) → glTF (x, z, −y)."""
INFLUENCES = (4, 8)
"""Skin weights per vertex a package may have: three.js's limit, or all of anny's (at most 6)."""
CLIP_FPS = 25.0
"""Frame rate of a fits folder's clip when no capture.json beside it says otherwise (the synthetic
performer's)."""


@dataclass
class SkinnedBody:
    """The skin of a body in a shape, split at UV seams, with its skeleton, in glTF's axes."""

    vertex: np.ndarray
    """(N,) index of each glTF vertex into the body's vertices."""
    positions: np.ndarray
    """(N, 3) float32 rest positions."""
    normals: np.ndarray
    """(N, 3) float32."""
    uv: np.ndarray
    """(N, 2) float32, glTF's v (1 − v)."""
    faces: np.ndarray
    """(F, 3) uint32 onto the glTF vertices."""
    bones: list[int]
    """Anny bone index of each skeleton node."""
    parents: list[int]
    """Node index of each node's parent, −1 for the root."""
    heads: np.ndarray
    """(J, 3) float32 rest bone heads (root frame)."""
    joints: np.ndarray
    """(N, K) uint16 node indices of each vertex's influences."""
    weights: np.ndarray
    """(N, K) float32, rows sum to 1."""


def skeleton_bones(body: AnnyBody, dense: np.ndarray) -> list[int]:
    """The anny bones with weight on ``dense`` (V, bones) or driven by a pose joint, and every bone above
    them, in anny's order."""
    parents = body.model.bone_parents
    driven = {body.bone_labels.index(b) for bs in SMPL_TO_ANNY.values() for b in bs}
    keep: set[int] = set()
    for b in set(np.flatnonzero(dense.sum(0) > 0)) | driven:
        while b >= 0 and b not in keep:
            keep.add(int(b))
            b = int(parents[b])
    return sorted(keep)


def top_weights(dense: np.ndarray, columns: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` largest weights of each row of ``dense`` (N, bones), renormalised, and their node
    indices (``columns``: node of each bone, −1 for none); unused slots get node 0, weight 0."""
    order = np.argsort(-dense, axis=1)[:, :k]
    weights = np.take_along_axis(dense, order, axis=1)
    if (weights.sum(1) <= 0).any():
        raise AvhError("a skin vertex has no skinning weight")
    weights = weights / weights.sum(1, keepdims=True)
    joints = np.where(weights > 0, columns[order], 0)
    if (joints < 0).any():
        raise AvhError("a skin weight falls on a bone outside the skeleton")
    return joints.astype(np.uint16), weights.astype(np.float32)


def skinned_body(body: AnnyBody, shape: np.ndarray, influences: int = 4) -> SkinnedBody:
    """The skin of ``body`` in ``shape`` at rest, ready for glTF (module docstring)."""
    if influences not in INFLUENCES:
        raise AvhError(f"influences must be 4 or 8, got {influences}")
    faces, uv_faces = body.faces[body.valid_faces], body.uv_faces[body.valid_faces]
    shape_t = torch.as_tensor(shape, dtype=body.dtype)
    with torch.no_grad():
        rest = body.forward(torch.zeros(1, len(body.pose_joints), 3), shape_t).vertices[0].numpy()
    vertex, split_faces, uv = split_seams(Mesh(rest, faces, body.uv, uv_faces))
    dense = body.model.dense_vertex_bone_weights.numpy()[vertex]
    bones = skeleton_bones(body, dense)
    node_of = np.full(len(body.bone_labels), -1)
    node_of[bones] = np.arange(len(bones))
    heads = body.rest_bone_heads(shape_t)
    bone_parents = body.model.bone_parents
    parents = [int(node_of[bone_parents[b]]) if bone_parents[b] >= 0 else -1 for b in bones]
    joints, weights = top_weights(dense, node_of, influences)
    return SkinnedBody(
        vertex=vertex,
        positions=(rest[vertex] @ AXES.T).astype(np.float32),
        normals=(vertex_normals(rest, faces)[vertex] @ AXES.T).astype(np.float32),
        uv=np.stack([uv[:, 0], 1 - uv[:, 1]], axis=1).astype(np.float32),
        faces=split_faces.astype(np.uint32),
        bones=bones,
        parents=parents,
        heads=(np.stack([heads[body.bone_labels[b]] for b in bones]) @ AXES.T).astype(np.float32),
        joints=joints,
        weights=weights,
    )


def gltf_document(skin: SkinnedBody, names: list[str], texture: np.ndarray) -> tuple[dict, GltfBuffer]:
    """The glTF document and binary of ``skin`` (node names ``names``) with ``texture`` (R, R, 3) uint8 as
    its base colour. Nodes: the skeleton (0…J−1), the mesh ``body`` (J), their parent ``avatar`` (J+1)."""
    buf = GltfBuffer()
    skinning = {}
    for slot in range(skin.joints.shape[1] // 4):
        columns = slice(4 * slot, 4 * slot + 4)
        skinning[f"JOINTS_{slot}"] = buf.accessor(skin.joints[:, columns], "VEC4", ARRAY_BUFFER)
        skinning[f"WEIGHTS_{slot}"] = buf.accessor(skin.weights[:, columns], "VEC4", ARRAY_BUFFER)
    n = len(skin.bones)
    inverse_bind = np.tile(np.eye(4, dtype=np.float32), (n, 1, 1))
    inverse_bind[:, :3, 3] = -skin.heads
    ibm = buf.accessor(inverse_bind.transpose(0, 2, 1).reshape(n, 16), "MAT4")  # column-major
    doc = textured_document(buf, "body", skin.positions, skin.normals, skin.uv, skin.faces, texture, skinning)
    nodes: list[dict] = []
    for i, (name, parent) in enumerate(zip(names, skin.parents, strict=True)):
        offset = skin.heads[i] - (skin.heads[parent] if parent >= 0 else 0)
        node: dict = {"name": name, "translation": [float(x) for x in offset]}
        children = [c for c, p in enumerate(skin.parents) if p == i]
        if children:
            node["children"] = children
        nodes.append(node)
    roots = [i for i, p in enumerate(skin.parents) if p < 0]
    nodes += [{"name": "body", "mesh": 0, "skin": 0}, {"name": "avatar", "children": [*roots, n]}]
    doc |= {
        "asset": {"version": "2.0", "generator": "avh export-avatar"},
        "scene": 0,
        "scenes": [{"nodes": [n + 1]}],
        "nodes": nodes,
        "skins": [
            {"name": "anny", "joints": list(range(n)), "inverseBindMatrices": ibm, "skeleton": roots[0]}
        ],
    }
    return doc, buf


def pose_nodes(body: AnnyBody, skin: SkinnedBody) -> list[list[int]]:
    """The glTF node(s) each pose joint rotates, in the body's pose-joint order."""
    node_of = {b: i for i, b in enumerate(skin.bones)}
    return [[node_of[body.bone_labels.index(b)] for b in SMPL_TO_ANNY[j]] for j in body.smpl_names[1:]]


DRIVING = {
    "rotation": {
        "node_rest": "every skeleton node's rest rotation is the identity and its translation the bone's "
        "rest head offset from its parent's: set rotation, never translation",
        "quaternion": "pose joint i with axis-angle r = (rx, ry, rz) (anny's axes), angle a = |r|, axis "
        "n = r/a: each of its nodes gets glTF rotation [x, y, z, w] = [sin(a/2)·nx, "
        "sin(a/2)·nz, -sin(a/2)·ny, cos(a/2)] (axis turned into glTF's axes; identity "
        "for a = 0)",
        "hands": "the hand joints (left_hand, right_hand) rotate the four finger _01 nodes together",
        "other_nodes": "nodes no joint drives (Root, pelvis, thumbs, other finger bones, ...) stay at rest",
    },
    "global_transform": "world = s·R(global_rotation)·p + translation about the root frame origin "
    "(EasyMocap Rh/Th): set it on the 'avatar' node, rotation as above, translation "
    "(tx, tz, -ty), uniform scale s",
    "frame_recipe": [
        "1. run avatar.onnx on the pose (1, 23, 3) float32 -> texture, displacement",
        "2. set each joint's node rotation(s) from the pose ('rotation'); the GPU skins body.glb",
        "3. per vertex, sample the displacement map bilinearly at TEXCOORD_0, turn it into glTF's axes "
        "(dx, dz, -dy) and add it to the skinned position in the 'avatar' node's space (world: add "
        "s·R·d), i.e. after skinning, before the global transform",
        "4. use the texture map as the material's base colour",
    ],
    "seams": "vertices are split at UV seams; the two copies sample the displacement at their own UVs, "
    "which agree up to the map's error (avh animate averages them to keep the mesh closed)",
}
"""How an engine drives the body: the parts of ``avatar.json`` that no run changes."""


def avatar_spec(run: Run, skin: SkinnedBody, nodes: list[list[int]], names: list[str]) -> dict:
    """The contents of ``avatar.json``: everything an engine needs to drive the package."""
    r, j = run.resolution, len(nodes)
    body = run.body
    assert isinstance(body, AnnyBody)
    return {
        "format": "avh-avatar 1",
        "run": str(run.root),
        "body": {
            "model": body.name,
            "shape": np.round(np.asarray(run.shape, np.float64), 6).tolist(),
            "phenotypes": list(body.model.phenotype_labels),
            "file": "body.glb",
            "vertices": len(skin.positions),
            "faces": len(skin.faces),
            "influences": int(skin.joints.shape[1]),
        },
        "axes": {
            "glb": "glTF: Y up, front +Z, metres",
            "anny": "Z up, front -Y, left +X, metres",
            "anny_to_gltf": AXES.tolist(),
            "note": "anny (x, y, z) is glTF (x, z, -y); poses, displacements and global transforms are "
            "in anny's axes",
        },
        "onnx": {
            "file": "avatar.onnx",
            "opset": 15,
            "input": {
                "name": "pose",
                "shape": [1, j, 3],
                "dtype": "float32",
                "layout": "axis-angle (radians) per pose joint, in 'joints' order, anny's axes; "
                "relative to the parent, about the joint, in world-aligned axes (anny's "
                "local-ref); batch dimension dynamic",
            },
            "outputs": [
                {
                    "name": "texture",
                    "shape": [1, 3, r, r],
                    "dtype": "float32",
                    "range": [0.0, 1.0],
                    "meaning": "RGB base colour (sRGB values in [0, 1])",
                },
                {
                    "name": "displacement",
                    "shape": [1, 3, r, r],
                    "dtype": "float32",
                    "range": [-DISPLACEMENT_RANGE, DISPLACEMENT_RANGE],
                    "meaning": "offset in metres, anny's axes, in the posed root frame (after skinning, "
                    "before the global transform)",
                },
            ],
        },
        "maps": {
            "resolution": r,
            "layout": "NCHW; texel (i, j) is row i from the top, column j",
            "uv": "texel (i, j) has its centre at glTF UV (u, v) = ((j + 0.5)/R, (i + 0.5)/R), i.e. avh/OBJ "
            "v = 1 - (i + 0.5)/R: upload the maps as images (row 0 first) and sample at TEXCOORD_0",
            "outside_layout": "texels outside the UV islands were never trained; bilinear lookups at island "
            "borders blend them in a little",
        },
        "joints": [
            {
                "index": i,
                "smpl": smpl,
                "anny_bones": list(SMPL_TO_ANNY[smpl]),
                "nodes": n,
                "node_names": [names[k] for k in n],
            }
            for i, (smpl, n) in enumerate(zip(body.smpl_names[1:], nodes, strict=True))
        ],
        **DRIVING,
    }


MOTION_SPEC = {
    "file": "motion.json",
    "layout": "{'format': 'avh-motion 1', 'fps': f, 'frames': T, 'names': [T], 'pose': [T][23][3], "
    "'global_rotation': [T][3], 'translation': [T][3], 'scale': [T]}: per frame the network's "
    "pose input (axis-angle, anny's axes, 'joints' order) and the global placement in anny's "
    "axes ('global_transform')",
    "playback": "frame k at time k / fps; loop",
}
"""avatar.json's description of motion.json (present when the package has a clip)."""


def read_clip(
    path: str | os.PathLike, run: Run, fps: float | None = None, options: MotionOptions | None = None
) -> tuple[dict[str, FrameFit], float]:
    """A clip for ``run``'s body and its frame rate: a folder of ``NNNNNN.json`` fits (a capture's
    ``fits/``, ``avh fit``'s output; ``fps`` default: the capture's beside it, else 25) or an SMPL motion
    (AMASS ``.npz``, EasyMocap JSON, BVH, read with ``options``; retargeted as ``avh animate --motion``
    does; default: its rate)."""
    path = Path(path)
    fit_files = sorted(p for p in path.glob("*.json") if p.stem.isdigit()) if path.is_dir() else []
    first = read_json(fit_files[0]) if fit_files else None
    if isinstance(first, dict) and "pose" in first:
        fits = read_poses(path, len(run.body.pose_joints))
        capture = read_json(path.parent / CAPTURE_FILE) if (path.parent / CAPTURE_FILE).is_file() else {}
        rate = capture.get("fps", CLIP_FPS) if isinstance(capture, dict) else CLIP_FPS
    else:
        motion = read_motion(path, options, run.body)
        fits, rate = motion_fits(motion, run.body), motion.fps
    rate = fps if fps is not None else rate
    if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 < rate < math.inf:
        raise AvhError(f"{path}: the clip's frame rate must be a positive number, got {rate!r}")
    rate = float(rate)
    return fits, rate


def motion_document(fits: dict[str, FrameFit], fps: float) -> dict:
    """The contents of ``motion.json`` (``MOTION_SPEC``), angles and metres rounded to 1e-6."""

    def rounded(values) -> list:
        return np.round(np.asarray(values, np.float64), 6).tolist()

    frames = list(fits.values())
    return {
        "format": "avh-motion 1",
        "fps": fps,
        "frames": len(frames),
        "names": list(fits),
        "pose": rounded([f.pose for f in frames]),
        "global_rotation": rounded([f.global_rotation for f in frames]),
        "translation": rounded([f.translation for f in frames]),
        "scale": rounded([f.scale for f in frames]),
    }


def zero_pose_texture(run: Run) -> np.ndarray:
    """(R, R, 3) uint8: the network's texture at the zero pose, texels outside the layout filled."""
    body = run.body
    layout = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, run.resolution, body.valid_faces)
    texture, _ = synthesize(run.model, np.zeros((1, len(body.pose_joints), 3), np.float32))
    filled = fill_outside(texture[0], nearest_valid(layout.valid))
    return np.clip(np.rint(filled * 255), 0, 255).astype(np.uint8)


@dataclass
class PackageConfig:
    """Settings of ``avh export-avatar``."""

    run: Path
    """The run folder written by avh train (an anny run)."""
    out: Path
    """Folder for avatar.onnx, body.glb and avatar.json."""
    influences: int = 4
    """Skin weights per vertex: 4 (three.js's limit) or 8 (exact)."""
    motion: Path | None = None
    """A clip for motion.json: a fits folder, or a motion (AMASS .npz, EasyMocap, BVH)."""
    motion_options: MotionOptions = field(default_factory=MotionOptions)
    """How the motion is read: its world's axes, EasyMocap's person, a BVH joint map."""
    fps: float | None = None
    """The clip's frame rate (default: the clip's own)."""

    def __post_init__(self) -> None:
        checks.one_of(self, "influences", INFLUENCES)
        checks.finite(self)
        checks.positive(self, "fps")


@dataclass
class PackageResult:
    """What ``avh export-avatar`` wrote."""

    out: Path
    vertices: int
    """Vertices of body.glb (split at UV seams)."""
    joints: int
    """Pose joints the network takes."""
    motion_frames: int | None
    """Frames of motion.json (None: no clip)."""
    spec: dict[str, Any]
    """avatar.json's contents."""


def run(config: PackageConfig, loaded: Run | None = None) -> PackageResult:
    """Write ``out/avatar.onnx``, ``out/body.glb`` and ``out/avatar.json`` (module docstring), with a
    ``motion`` (:func:`read_clip`) ``out/motion.json`` too (``loaded``: the run, already loaded)."""
    loaded = loaded if loaded is not None else load_run(config.run)
    if not isinstance(loaded.body, AnnyBody):
        raise AvhError(
            f"{loaded.root}: export-avatar supports anny runs, this one's body is {loaded.body.name!r}"
        )
    out = Path(config.out)
    clip = None
    if config.motion is not None:
        clip = motion_document(*read_clip(config.motion, loaded, config.fps, config.motion_options))
    with open_output(out):
        skin = skinned_body(loaded.body, loaded.shape, config.influences)
        names = [loaded.body.bone_labels[b] for b in skin.bones]
        doc, buf = gltf_document(skin, names, zero_pose_texture(loaded))
        with atomic_path(out / "body.glb") as tmp:
            tmp.write_bytes(glb_bytes(doc, buf))
        export_onnx(loaded.model, out / "avatar.onnx")
        spec = avatar_spec(loaded, skin, pose_nodes(loaded.body, skin), names)
        if clip is not None:
            write_json(out / MOTION_SPEC["file"], clip)
            spec["motion"] = {**MOTION_SPEC, "fps": clip["fps"], "frames": clip["frames"]}
        else:
            (out / MOTION_SPEC["file"]).unlink(missing_ok=True)  # a clip of an earlier export
        write_json(out / "avatar.json", spec)
    frames = None if clip is None else int(clip["frames"])
    return PackageResult(out, len(skin.positions), len(spec["joints"]), frames, spec)
