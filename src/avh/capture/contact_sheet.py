"""A contact sheet of a capture: a few scans rendered from the front with their textures.

A plain orthographic ray-cast render (Open3D): each pixel shows the scan's texture (nearest texel) at the
hit, shaded by the facing ratio; the frame index is written under each view.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from avh.capture.layout import read_capture
from avh.capture.scan_io import load_scan
from avh.geometry.mesh import Mesh, face_normals
from avh.storage import write_png

BACKGROUND = (235, 235, 235)


def render_front(
    mesh: Mesh, height: int = 384, extent: float = 2.0, centre_x: float | None = None
) -> np.ndarray:
    """(height, height/2, 3) uint8 orthographic view of a Z-up mesh from its front (−Y), floor at the
    bottom, ``extent`` metres tall."""
    import open3d as o3d

    from avh.capture.synthetic import _scene

    width = int(height * 0.6)
    pixel = extent / height
    cx = float(np.median(mesh.vertices[:, 0])) if centre_x is None else centre_x
    cy = float(mesh.vertices[:, 1].min()) - 1.0
    j, i = np.meshgrid(np.arange(width), np.arange(height))
    rays = np.zeros((height, width, 6), dtype=np.float32)
    rays[..., 0] = cx + (j + 0.5 - width / 2) * pixel
    rays[..., 1] = cy
    rays[..., 2] = extent - (i + 0.5) * pixel - 0.05
    rays[..., 4] = 1.0
    hit = _scene(mesh.vertices, mesh.faces).cast_rays(o3d.core.Tensor.from_numpy(rays.reshape(-1, 6)))
    found = np.isfinite(hit["t_hit"].numpy())
    ids = hit["primitive_ids"].numpy().astype(np.int64)[found]
    ab = hit["primitive_uvs"].numpy()[found]
    image = np.tile(np.asarray(BACKGROUND, dtype=np.uint8), (height * width, 1))
    facing = np.abs(face_normals(mesh.vertices, mesh.faces)[ids, 1])
    if mesh.has_texture:
        bary = np.stack([1 - ab[:, 0] - ab[:, 1], ab[:, 0], ab[:, 1]], axis=1)
        uv = np.einsum("nk,nkc->nc", bary, mesh.uv[mesh.uv_faces[ids]])
        th, tw = mesh.texture.shape[:2]
        col = np.clip((uv[:, 0] * tw).astype(int), 0, tw - 1)
        row = np.clip(((1.0 - uv[:, 1]) * th).astype(int), 0, th - 1)
        colour = mesh.texture[row, col].astype(np.float32)
    else:
        colour = np.full((len(ids), 3), 200.0, dtype=np.float32)
    image[found] = np.clip(colour * (0.35 + 0.65 * facing)[:, None], 0, 255).astype(np.uint8)
    return image.reshape(height, width, 3)


def write_contact_sheet(
    folder: str | Path, highlight: list[int] = (), views: int = 6, height: int = 384
) -> Path:
    """Render ``views`` frames spread over the capture (and the first of ``highlight``, e.g. a broken
    frame) side by side into ``folder/contact_sheet.png``; returns its path."""
    import cv2

    capture = read_capture(folder)
    frames = capture.frames
    chosen = sorted(
        set(np.linspace(0, len(frames) - 1, min(views, len(frames))).round().astype(int).tolist())
    )
    picks = [frames[i] for i in chosen]
    if highlight and highlight[0] in frames and highlight[0] not in picks:
        picks = sorted(picks[:-1] + [highlight[0]]) if len(picks) >= views else sorted(picks + [highlight[0]])
    tiles = []
    for frame in picks:
        mesh = load_scan(capture.scans[frame])
        tile = np.ascontiguousarray(render_front(mesh, height))
        label = f"{frame:06d}" + (" broken" if frame in capture.broken_frames else "")
        cv2.putText(tile, label, (6, height - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        tiles.append(tile)
    path = Path(folder) / "contact_sheet.png"
    write_png(path, np.concatenate(tiles, axis=1))
    return path
