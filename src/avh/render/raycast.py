"""Ray-cast images of meshes: a pinhole camera, headlight Lambert shading, the mesh's own texture.

Not a production renderer: it shows what a stage produced (scans, shadow meshes, synthesized avatars)
with the same geometry engine the bake uses, on the CPU, in a fraction of a second per image. For
measuring, :func:`render_views` renders a :class:`Surface` (a mesh and the colour of its points, which
need not be a texture map) from several cameras at once, as float images with their silhouettes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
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
    return ring_cameras(vertices, up_axis, [azimuth], elevation, fov, width, height, margin)[0]


def ring_cameras(
    vertices: np.ndarray,
    up_axis: str,
    azimuths: Sequence[float],
    elevation: float = 5.0,
    fov: float = 30.0,
    width: int = 256,
    height: int = 256,
    margin: float = 1.05,
) -> list[Camera]:
    """Cameras around the mesh at ``azimuths`` (degrees about the up axis, 0 in front), raised
    ``elevation`` degrees, all looking at the centre of its bounding box from one distance: the nearest
    at which every camera has the whole mesh in frame (``margin`` to spare)."""
    up = np.eye(3)[{"x": 0, "y": 1, "z": 2}[up_axis]]
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    front = FRONT.get(up_axis, np.array([0.0, -1.0, 0.0]))
    side = np.cross(up, front)
    el = np.radians(elevation)
    rel = vertices - centre
    tan_v = np.tan(np.radians(fov) / 2) / margin
    tan_h = tan_v * width / height
    views, distance = [], 0.0
    for az in np.radians(np.asarray(azimuths, np.float64)):
        view = np.cos(el) * (np.cos(az) * front + np.sin(az) * side) + np.sin(el) * up
        right = normalize(np.cross(-view, up))
        cam_up = np.cross(right, -view)
        # the nearest distance at which every vertex projects inside the frame
        reach = rel @ view + np.maximum(np.abs(rel @ right) / tan_h, np.abs(rel @ cam_up) / tan_v)
        views.append(view)
        distance = max(distance, float(reach.max()))
    return [
        Camera(eye=centre + distance * view, target=centre, up=up, fov=fov, width=width, height=height)
        for view in views
    ]


ColourAt = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""The colour of surface points given as (face (N,), barycentric weights (N, 3)): (N, 3) float in [0, 1]."""


@dataclass
class Surface:
    """A triangle mesh and the colour of each of its points."""

    vertices: np.ndarray
    """(V, 3) float32."""
    faces: np.ndarray
    """(F, 3) int64."""
    colour: ColourAt


def textured(mesh: Mesh) -> Surface:
    """``mesh`` as a :class:`Surface`: its texture or vertex colours at each point (grey without)."""

    def colour(face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        return surface_colors(mesh, face, bary).astype(np.float32) / 255

    return Surface(mesh.vertices, mesh.faces, colour)


def _headlight(
    vertices: np.ndarray, faces: np.ndarray, face: np.ndarray, bary: np.ndarray, dirs: np.ndarray
) -> np.ndarray:
    """(N,) Lambert shading of hits on faces ``face`` at ``bary`` by a light at the camera (ray ``dirs``),
    from the interpolated vertex normals: 0.25 + 0.75 |cos|."""
    normals = vertex_normals(vertices.astype(np.float32), faces)
    n = normalize(np.einsum("nk,nkc->nc", bary, normals[faces[face]]))
    return 0.25 + 0.75 * np.abs(np.einsum("nc,nc->n", n, dirs))


@dataclass
class Rig:
    """Cameras of one image size and their rays, made once to render several surfaces alike."""

    cameras: list[Camera]
    origins: np.ndarray
    """(K·H·W, 3) the rays of every camera in turn."""
    dirs: np.ndarray

    @classmethod
    def of(cls, cameras: Sequence[Camera]) -> Rig:
        if len({(c.height, c.width) for c in cameras}) != 1:
            raise ValueError("a rig's cameras have one image size")
        rays = [c.rays() for c in cameras]
        return cls(list(cameras), np.concatenate([o for o, _ in rays]), np.concatenate([d for _, d in rays]))


def render_views(
    surface: Surface, rig: Rig, background: float = 1.0, lit: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """(K, H, W, 3) float32 images in [0, 1] of ``surface`` from the K cameras of ``rig``, shaded as
    :func:`render` shades (``lit``; else its colour alone), ``background`` where no ray hits; and
    (K, H, W) bool silhouettes."""
    hits = RayEngine(surface.vertices, surface.faces).cast(rig.origins, rig.dirs)
    hit = hits.hit
    face, bary = hits.face[hit], hits.bary[hit]
    colour = surface.colour(face, bary)
    if lit:
        colour = colour * _headlight(surface.vertices, surface.faces, face, bary, rig.dirs[hit])[:, None]
    images = np.full((len(rig.dirs), 3), background, np.float32)
    images[hit] = np.clip(colour, 0, 1)
    shape = (len(rig.cameras), rig.cameras[0].height, rig.cameras[0].width)
    return images.reshape(*shape, 3), hit.reshape(shape)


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
    shade = _headlight(mesh.vertices, mesh.faces, face, bary, dirs[hit])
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
