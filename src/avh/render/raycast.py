"""Ray-cast images of meshes: a pinhole camera, headlight Lambert shading, the mesh's own texture.

Not a production renderer: it shows what a stage produced (scans, shadow meshes, synthesized avatars)
with the same geometry engine the bake uses, on the CPU, in a fraction of a second per image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avh.geometry.engine import RayEngine
from avh.geometry.mesh import Mesh, normalize, vertex_normals
from avh.geometry.texture import surface_colors

FRONT = {"z": np.array([0.0, -1.0, 0.0]), "y": np.array([0.0, 0.0, 1.0])}
"""The direction a body faces, by up axis: anny (Z up) faces −Y, SMPL (Y up) faces +Z."""


@dataclass
class Camera:
    """A pinhole camera looking from ``eye`` at ``target``; ``fov`` is the vertical field of view."""

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float = 30.0
    width: int = 256
    height: int = 256

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """(H·W, 3) origins and unit directions, row-major from the image's top-left pixel."""
        forward = normalize(self.target - self.eye)
        right = normalize(np.cross(forward, self.up))
        up = np.cross(right, forward)
        half = np.tan(np.radians(self.fov) / 2)
        ys = (1 - 2 * (np.arange(self.height) + 0.5) / self.height) * half
        xs = (2 * (np.arange(self.width) + 0.5) / self.width - 1) * half * self.width / self.height
        gx, gy = np.meshgrid(xs, ys)
        dirs = forward[None] + gx.reshape(-1, 1) * right[None] + gy.reshape(-1, 1) * up[None]
        origins = np.broadcast_to(self.eye.astype(np.float32), dirs.shape)
        return origins, normalize(dirs)


def framing_camera(
    vertices: np.ndarray,
    up_axis: str = "z",
    azimuth: float = 0.0,
    elevation: float = 5.0,
    fov: float = 30.0,
    width: int = 256,
    height: int = 256,
    margin: float = 1.05,
) -> Camera:
    """A camera in front of the mesh, turned ``azimuth`` degrees about the up axis and raised
    ``elevation`` degrees, as close as it can be with the whole mesh in frame (``margin`` to spare)."""
    up = np.eye(3)[{"x": 0, "y": 1, "z": 2}[up_axis]]
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    front = FRONT.get(up_axis, np.array([0.0, -1.0, 0.0]))
    side = np.cross(up, front)
    az, el = np.radians(azimuth), np.radians(elevation)
    view = np.cos(el) * (np.cos(az) * front + np.sin(az) * side) + np.sin(el) * up
    right = normalize(np.cross(-view, up))
    cam_up = np.cross(right, -view)
    rel = vertices - centre
    tan_v = np.tan(np.radians(fov) / 2) / margin
    tan_h = tan_v * width / height
    # the nearest distance at which every vertex projects inside the frame
    distance = np.max(rel @ view + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ cam_up) / tan_v))
    return Camera(eye=centre + distance * view, target=centre, up=up, fov=fov, width=width, height=height)


def render(
    mesh: Mesh,
    camera: Camera,
    color: tuple[int, int, int] = (190, 190, 190),
    background: int = 255,
) -> np.ndarray:
    """(H, W, 3) uint8 image of ``mesh``: its texture where it has one, else its vertex colours, else
    ``color``, lit by a light at the camera."""
    origins, dirs = camera.rays()
    hits = RayEngine(mesh.vertices, mesh.faces).cast(origins, dirs)
    image = np.full((camera.height * camera.width, 3), background, np.uint8)
    hit = hits.hit
    face, bary = hits.face[hit], hits.bary[hit]
    normals = vertex_normals(mesh.vertices.astype(np.float32), mesh.faces)
    n = normalize(np.einsum("nk,nkc->nc", bary, normals[mesh.faces[face]]))
    shade = 0.25 + 0.75 * np.abs(np.einsum("nc,nc->n", n, dirs[hit]))
    if mesh.has_texture or mesh.has_colors:
        albedo = surface_colors(mesh, face, bary).astype(np.float32)
    else:
        albedo = np.broadcast_to(np.asarray(color, np.float32), (int(hit.sum()), 3))
    image[hit] = np.clip(albedo * shade[:, None], 0, 255).astype(np.uint8)
    return image.reshape(camera.height, camera.width, 3)


def contact_sheet(images: list[np.ndarray], columns: int, pad: int = 4, background: int = 255) -> np.ndarray:
    """Tile equally sized (H, W, 3) images into rows of ``columns``, ``pad`` pixels apart."""
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    sheet = np.full((rows * h + (rows + 1) * pad, columns * w + (columns + 1) * pad, 3), background, np.uint8)
    for k, image in enumerate(images):
        r, c = divmod(k, columns)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        sheet[y : y + h, x : x + w] = image
    return sheet
