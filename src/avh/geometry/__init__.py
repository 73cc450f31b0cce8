"""Geometry: meshes, UV-space queries and the ray-casting engine."""
