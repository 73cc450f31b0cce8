"""What the training poses show on one side of the body only, and the joints they hold still: where a new
pose lies beyond the training poses' reach (:func:`~avh.model.reach.pose_reach`) whatever its other
joints do, said before training, so that a capture can be completed.

A joint is *one-sided* where some of its twin's bends, mirrored (:func:`~avh.model.mirror.mirror_poses`), lie
farther than the reach from every bend of the joint itself (:func:`~avh.model.reach.joint_distances`):
the capture waves with the right hand only, say, and a new pose waving with the left is beyond the reach.
A joint on the median plane (the spine, the head) is its own twin: one-sided where it bends one way only.
``avh train --mirror`` stands in for the other side's bends in part (docs/design.md §3).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from avh.body import load_body
from avh.body.base import BodyModel
from avh.capture.layout import read_capture
from avh.dataset.index import read_index
from avh.errors import AvhError
from avh.model.mirror import body_sides, mirror_poses
from avh.model.reach import joint_distances, pose_reach

STILL = 0.05
"""A joint whose rotation no training pose turns farther than this from the first one's (pose code, about
radians) is held still: where a capture is retargeted, a still joint need not be at the body's rest."""


@dataclass
class OneSided:
    """A joint whose twin bends in ways that, mirrored, no training pose bends the joint."""

    joint: str
    twin: str
    """The joint whose bends, mirrored, the joint never shows (itself on the median plane)."""
    distance: float
    """How far the farthest of them lies from every bend of the joint (pose code, as the reach)."""
    frame: int
    """The training frame with that bend of the twin."""


@dataclass
class Sides:
    """The training poses' one-sided and still joints."""

    reach: float
    one_sided: list[OneSided]
    """Farthest first."""
    still: list[str]

    def lines(self) -> list[str]:
        """What a user reads: one line per finding, none where there is nothing to say."""
        lines = []
        for s in self.one_sided:
            how = "bends one way only" if s.twin == s.joint else f"never bends as {s.twin} does"
            lines.append(
                f"{s.joint} {how}: frame {s.frame}'s {s.twin}, mirrored, lies {s.distance:.2f} from every "
                f"training pose's {s.joint} (the reach is {self.reach:.2f})"
            )
        if self.still:
            lines.append("held still: " + ", ".join(self.still))
        return lines


def training_sides(
    poses: np.ndarray | torch.Tensor, frames: list[int], body: BodyModel, shape: np.ndarray | torch.Tensor
) -> Sides:
    """The one-sided (farther than the reach) and still (under :data:`STILL`) joints of the training
    ``poses`` (N, J, 3) of ``frames``, on ``body`` in ``shape``."""
    poses = torch.as_tensor(poses, dtype=torch.float64)
    names = body.pose_joints
    twins, axis = body_sides(body, shape)
    reach = pose_reach(poses)
    apart = joint_distances(poses, mirror_poses(poses, twins, axis))  # (N, J)
    farthest, rows = apart.max(0)
    one_sided = [
        OneSided(names[j], names[int(twins[j])], float(farthest[j]), frames[int(rows[j])])
        for j in farthest.argsort(descending=True).tolist()
        if farthest[j] > reach
    ]
    moves = joint_distances(poses[:1], poses).max(0).values
    still = [names[j] for j in range(len(names)) if moves[j] < STILL]
    return Sides(reach, one_sided, still)


def dataset_sides(dataset: str | os.PathLike) -> Sides | None:
    """:func:`training_sides` of the training frames of ``dataset`` (None where its index names no body
    model)."""
    index = read_index(dataset)
    if index.body_model is None:
        return None
    body = load_body(index.body_model)
    shape = body.default_shape() if index.shape is None else index.shape
    return training_sides(index.train.poses, index.train.frames, body, shape)


def capture_sides(capture: str | os.PathLike, frames: list[int]) -> Sides:
    """:func:`training_sides` of the fits of a capture's ``frames`` (its training frames)."""
    record = read_capture(capture)
    poses = np.stack([record.fits[f].pose for f in frames])
    return training_sides(poses, frames, load_body(record.body_model), record.shape)


def sides_lines(find: Callable[[], Sides | None]) -> list[str]:
    """The lines of the sides that ``find`` returns (:meth:`Sides.lines`). The sides are advice, never a
    reason to fail: where they cannot be found (an SMPL body without its model files, say), one line
    that says why."""
    try:
        sides = find()
    except AvhError as exc:
        return [f"not checked: {exc}"]
    return [] if sides is None else sides.lines()
