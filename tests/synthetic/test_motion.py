"""The performer's motion: every action, idle stretches in the rest pose, smooth, within joint limits."""

import numpy as np
import pytest
import torch

from avh.synthetic.clothing import PERFORMER_SHAPE
from avh.synthetic.motion import _P, ACTIONS, FPS, joint_limit, plan_timeline, synthesize_motion


def test_timeline_visits_every_action_between_idle_stretches():
    timeline = plan_timeline(2000, np.random.default_rng(0))
    names = [name for name, _, _ in timeline]
    assert names[0] == "idle" and set(names[1:15:2]) == set(ACTIONS)
    assert all(a == "idle" or b == "idle" for a, b in zip(names, names[1:], strict=False))
    assert all(end == start for (_, _, end), (_, start, _) in zip(timeline, timeline[1:], strict=False))


@pytest.fixture(scope="module")
def motion(anny_body):
    return synthesize_motion(anny_body, torch.tensor(PERFORMER_SHAPE), 700, seed=0)


def test_motion_is_smooth_within_limits_and_idles_at_rest(motion):
    poses = motion.poses
    assert poses.shape == (700, 23, 3)
    for joint, index in _P.items():
        assert np.linalg.norm(poses[:, index], axis=1).max() <= joint_limit(joint) + 1e-5
    step = np.linalg.norm(np.diff(poses, axis=0), axis=2).max()
    assert step < 0.4  # rad per frame at 25 fps: 10 rad/s, a brisk arm raise
    accel = np.linalg.norm(np.diff(poses, 2, axis=0), axis=2).max()
    assert accel < 0.2  # walking's knees: ~100 rad/s², no jumps
    for name, start, end in motion.timeline:
        if name == "idle":
            assert np.abs(poses[start:end]).max() == 0.0
    assert {name for name, _, _ in motion.timeline} >= set(ACTIONS)
    assert np.linalg.norm(np.diff(motion.global_rotation, axis=0), axis=1).max() < 0.01


def test_actions_do_what_they_say(motion, anny_body):
    middle = {name: (start + end) // 2 for name, start, end in motion.timeline if name != "idle"}
    squat = next((start, end) for name, start, end in motion.timeline if name == "squat")
    frames = sorted(set(middle.values()) | set(range(*squat, 4)))
    out = anny_body.forward(
        torch.as_tensor(motion.poses[frames]),
        torch.tensor(PERFORMER_SHAPE),
        torch.as_tensor(motion.global_rotation[frames]),
        torch.as_tensor(motion.translation[frames]),
    )
    joints = {f: j for f, j in zip(frames, out.joints.numpy(), strict=True)}
    feet = {f: v[:, 2].min() for f, v in zip(frames, out.vertices.numpy(), strict=True)}
    names = anny_body.joint_names
    rest = anny_body.forward(torch.zeros(1, 23, 3), torch.tensor(PERFORMER_SHAPE)).joints[0].numpy()
    j = {n: i for i, n in enumerate(names)}
    wave = joints[middle["wave"]]
    assert (
        max(wave[j["hand_l"], 2] - wave[j["lowerarm_l"], 2], wave[j["hand_r"], 2] - wave[j["lowerarm_r"], 2])
        > 0.1
    )
    up = joints[middle["raise_arms"]]
    assert (
        max(up[j["lowerarm_l"], 2] - up[j["upperarm_l"], 2], up[j["lowerarm_r"], 2] - up[j["upperarm_r"], 2])
        > 0
    )
    lowest = min(joints[f][j["pelvis"], 2] for f in range(*squat, 4))
    assert lowest < rest[j["pelvis"], 2] - 0.1
    assert all(-0.03 < z < 0.03 for z in feet.values())  # feet stay on the floor
    assert FPS == 25


def test_range_of_motion_shows_both_sides_and_opens_the_take(anny_body):
    from avh.model.sides import training_sides
    from avh.synthetic.motion import range_of_motion

    shape = torch.tensor(PERFORMER_SHAPE)
    rom, timeline = range_of_motion(anny_body, shape)
    assert [name for name, _, _ in timeline[1::2]][:2] == ["rom_arms_out", "rom_arms_forward"]
    for name, start, end in timeline:
        ends = np.abs(rom[[start, end - 1]]).max()
        assert ends == 0.0 if name == "idle" else ends < 1e-6  # each move starts and ends at rest
    assert np.linalg.norm(np.diff(rom, axis=0), axis=2).max() < 0.4
    assert np.linalg.norm(np.diff(rom, 2, axis=0), axis=2).max() < 0.2
    reached = {joint: np.linalg.norm(rom[:, index], axis=1).max() for joint, index in _P.items()}
    assert abs(reached["upperarm_l"] - 2.4) < 1e-3 and abs(reached["lowerarm_r"] - 2.2) < 1e-3
    # the mirror of the body model (not the routine's own signs) finds every bend on both sides
    frames = list(range(0, len(rom), 3))
    sides = training_sides(rom[frames], frames, anny_body, shape)
    assert sides.one_sided == []
    assert set(sides.still) == {"ball_l", "ball_r"}

    take = synthesize_motion(anny_body, shape, 700, seed=0, range_of_motion_first=True)
    assert take.poses.shape == (700, 23, 3) and take.timeline[: len(timeline)] == timeline
    np.testing.assert_allclose(take.poses[: len(rom)], rom, atol=1e-6)
    actions = {name for name, _, _ in take.timeline[len(timeline) :]} - {"idle"}
    assert actions and actions <= set(ACTIONS)  # the actions follow
    assert synthesize_motion(anny_body, shape, 300, seed=0, range_of_motion_first=True).timeline[-1][2] == 300
