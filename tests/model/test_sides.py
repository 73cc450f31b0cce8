import math

import numpy as np
import pytest

from avh.body import load_body
from avh.errors import AvhError
from avh.model.mirror import body_sides
from avh.model.sides import sides_lines, training_sides

FRAMES = [10, 20, 30, 40, 50, 60, 70]


@pytest.fixture(scope="module")
def anny():
    return load_body("anny")


def _poses(anny, left: np.ndarray, spine: np.ndarray) -> np.ndarray:
    """Seven poses that bend the right elbow 0 to 1.5 rad, the left elbow by ``left`` and the spine by
    ``spine``, about an axis the mirror reflects (not the lateral one), hold the head bowed, and move
    nothing else."""
    names = anny.pose_joints
    _, axis = body_sides(anny, anny.default_shape())
    bend = (axis + 1) % 3
    poses = np.zeros((len(FRAMES), len(names), 3))
    poses[:, names.index("lowerarm_r"), bend] = np.linspace(0, 1.5, len(FRAMES))
    poses[:, names.index("lowerarm_l"), bend] = left
    poses[:, names.index("spine_01"), bend] = spine
    poses[:, names.index("head"), axis] = 0.3  # held bowed (the mirror keeps a lateral axis): still
    return poses


def test_bends_on_one_side_only_and_joints_held_still_are_found(anny):
    # The left elbow bends 0.3 rad at most, the mirror image of the right's way; the spine one way only.
    poses = _poses(anny, np.linspace(0, -0.3, 7), np.linspace(0, 0.9, 7))
    sides = training_sides(poses, FRAMES, anny, anny.default_shape())
    assert sides.reach < 0.3  # neighbours 0.25, 0.05 and 0.15 rad apart
    found = [(s.joint, s.twin, s.frame) for s in sides.one_sided]
    assert found == [("lowerarm_l", "lowerarm_r", 70), ("spine_01", "spine_01", 70)]  # farthest first
    # The right elbow's 1.5 rad, mirrored, against the left's -0.3 (the pose code: 2 sin(Δ/2) per angle);
    # the spine's 0.9 the other way against its rest.
    assert math.isclose(sides.one_sided[0].distance, 2 * math.sin(0.6), rel_tol=1e-6)
    assert math.isclose(sides.one_sided[1].distance, 2 * math.sin(0.45), rel_tol=1e-6)
    moved = {"lowerarm_l", "lowerarm_r", "spine_01"}
    assert sides.still == [n for n in anny.pose_joints if n not in moved]  # the head too, though bowed
    lines = sides.lines()
    assert lines[0].startswith("lowerarm_l never bends as lowerarm_r does: frame 70's lowerarm_r, mirrored")
    assert lines[1].startswith("spine_01 bends one way only")
    assert lines[2] == "held still: " + ", ".join(sides.still)


def test_a_capture_that_shows_both_sides_is_one_sided_nowhere(anny):
    # The left elbow mirrors the right one in reverse order; the spine bends both ways.
    poses = _poses(anny, -np.linspace(1.5, 0, 7), np.linspace(-0.45, 0.45, 7))
    sides = training_sides(poses, FRAMES, anny, anny.default_shape())
    assert sides.one_sided == []
    assert "lowerarm_l" not in sides.still and "thigh_l" in sides.still


def test_sides_are_advice_that_never_fails(anny):
    poses = _poses(anny, np.linspace(0, -0.3, 7), np.linspace(0, 0.9, 7))
    sides = training_sides(poses, FRAMES, anny, anny.default_shape())
    assert sides_lines(lambda: sides) == sides.lines()
    assert sides_lines(lambda: None) == []

    def unloadable():
        raise AvhError("smpl body: AVH_SMPL_MODEL is not set")

    assert sides_lines(unloadable) == ["not checked: smpl body: AVH_SMPL_MODEL is not set"]
