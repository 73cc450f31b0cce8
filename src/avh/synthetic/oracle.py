"""The truth oracle: the narrow interface through which evaluation reaches the synthetic performer.

:class:`TruthOracle` answers four questions about a synthetic capture's performer, and nothing else:
the true maps of any pose (:meth:`~TruthOracle.maps`), its true textured surface in any pose
(:meth:`~TruthOracle.surface`), a fresh motion of the same performer (:meth:`~TruthOracle.motion`), and
whether this version of avh still makes the capture's stored truth (:meth:`~TruthOracle.check`).
"""

from __future__ import annotations

from typing import cast

import numpy as np

from avh.body import load_body
from avh.body.anny import AnnyBody
from avh.capture.layout import Capture
from avh.capture.truth import Truth, resample_truth
from avh.errors import AvhError
from avh.render.raycast import Surface
from avh.storage import read_exr, read_json
from avh.synthetic.motion import SynthMotion, synthesize_motion
from avh.synthetic.performer import GroundTruth, Performer, barycentric_matrix


class TruthOracle:
    """The truth of a synthetic capture's performer in any pose, by running its generator again.

    Built from the capture's recorded settings; :meth:`check` makes sure the generator still makes the
    capture's stored truth (it would not if the capture was made by another version of avh)."""

    def __init__(self, capture: Capture, body: AnnyBody | None = None) -> None:
        if not capture.has_ground_truth:
            raise AvhError(f"{capture.root}: no ground truth (only synthetic captures have one)")
        self.path = capture.ground_truth_dir() / "ground_truth.json"
        self.settings = read_json(self.path)["settings"]
        self.body = body if body is not None else cast(AnnyBody, load_body("anny"))
        if capture.body_model != self.body.name:
            raise AvhError(f"{capture.root}: body model {capture.body_model!r}, not {self.body.name!r}")
        self.performer = Performer(self.body, int(self.settings["subdivision"]))
        self.ground_truth = GroundTruth(self.performer, int(self.settings["gt_res"]))

    def maps(self, pose: np.ndarray, resolution: int) -> Truth:
        """The true maps of ``pose`` (23, 3) at ``resolution``, resampled as the stored truth is."""
        position, texture = self.ground_truth.maps(self.performer.truth(np.asarray(pose, np.float32)))
        colour = texture.astype(np.float32) / 255.0
        return resample_truth(colour, position, self.ground_truth.valid, resolution)

    def surface(self, pose: np.ndarray) -> Surface:
        """The true textured surface in ``pose`` (23, 3), in its posed root frame: the performer's dense
        clothed surface, each point coloured as the scans are (its procedural colour times the pose's
        wrinkle shading), exactly at the point rather than from a texture map."""
        truth = self.performer.truth(np.asarray(pose, np.float32))
        faces = self.performer.dense_faces
        n = len(truth.cloth)

        def colour(face: np.ndarray, bary: np.ndarray) -> np.ndarray:
            weights = barycentric_matrix(faces[face], bary, n)
            return np.clip(self.performer.colour(weights, truth.shade), 0.0, 1.0).astype(np.float32)

        return Surface(truth.cloth, faces, colour)

    def motion(self, frames: int, seed: int) -> SynthMotion:
        """The built-in actions over ``frames`` frames, drawn with ``seed``."""
        return synthesize_motion(self.body, self.performer.wardrobe.shape, frames, seed)

    def check(self, capture: Capture, frame: int, pose: np.ndarray) -> None:
        """Raise :class:`AvhError` unless the truth of ``frame`` (in its true ``pose``) is made again."""
        stored = read_exr(capture.ground_truth_dir(frame) / "position.exr")
        position, _ = self.ground_truth.maps(self.performer.truth(np.asarray(pose, np.float32)))
        defined = np.isfinite(stored)
        same = (defined == np.isfinite(position)).all()
        if not (same and np.allclose(stored[defined], position[defined], atol=1e-5)):
            raise AvhError(
                f"{self.path}: this version of avh does not make the capture's truth again (frame {frame} "
                "differs); make the capture again to evaluate novel poses"
            )
