import numpy as np
import pytest

from avh.bake.frame import BakeConfig, prepare_layout
from avh.geometry.mesh import Mesh
from avh.geometry.primitives import sphere_direction, uv_sphere
from avh.geometry.uv import texel_centres

BODY_RADIUS = 0.95
"""Radius of the sphere that stands in for the body (:func:`body`)."""


def _direction_color(d: np.ndarray) -> np.ndarray:
    """The known color function of the test scans: RGB = (direction + 1)/2, as uint8 values (float)."""
    return np.clip(np.rint((d * 0.5 + 0.5) * 255), 0, 255)


def _textured_sphere(n_lat: int, n_lon: int, radius: float, texture_height: int = 256) -> Mesh:
    """A lat-long sphere whose texture colors each point by its direction."""
    mesh = uv_sphere(n_lat, n_lon, radius)
    centres = texel_centres(texture_height, 2 * texture_height)
    mesh.texture = _direction_color(sphere_direction(centres)).astype(np.uint8)
    return mesh


@pytest.fixture(scope="session")
def scan_sphere() -> Mesh:
    return _textured_sphere(64, 128, 1.0)


@pytest.fixture(scope="session")
def direction_color():
    """The color function of :func:`scan_sphere`'s texture."""
    return _direction_color


@pytest.fixture(scope="module")
def body() -> Mesh:
    """A sphere of radius ``BODY_RADIUS`` that stands in for the body."""
    return uv_sphere(32, 64, BODY_RADIUS)


@pytest.fixture(scope="module")
def layout(body):
    """The body sphere's bake layout at 64²."""
    return prepare_layout(body, BakeConfig(resolution=64))
