"""Body regions (head, torso, arms, hands, legs, feet): each vertex's region is that of the joint with
its largest skinning weight, named by SMPL's joint names so that every body model has the same regions."""

from __future__ import annotations

import numpy as np

from avh.body.base import BodyModel

REGIONS: dict[str, tuple[str, ...]] = {
    "head": ("neck", "head"),
    "torso": ("pelvis", "spine1", "spine2", "spine3", "left_collar", "right_collar"),
    "arms": ("left_shoulder", "right_shoulder", "left_elbow", "right_elbow"),
    "hands": ("left_wrist", "right_wrist", "left_hand", "right_hand"),
    "legs": ("left_hip", "right_hip", "left_knee", "right_knee"),
    "feet": ("left_ankle", "right_ankle", "left_foot", "right_foot"),
}
"""Each region's SMPL joints (the 24 joints, each in one region)."""

NAMES = list(REGIONS)
"""The regions in the order of :func:`vertex_regions`' labels."""


def vertex_regions(body: BodyModel) -> np.ndarray:
    """(V,) int64 region of each vertex (an index into :data:`NAMES`)."""
    of_joint = {joint: k for k, joints in enumerate(REGIONS.values()) for joint in joints}
    joint_region = np.array([of_joint[name] for name in body.smpl_names], np.int64)
    return joint_region[np.asarray(body.skinning_weights).argmax(axis=1)]
