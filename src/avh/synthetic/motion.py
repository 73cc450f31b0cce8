"""The synthetic performer's motion: a seeded sequence of everyday actions at 25 fps.

Actions (arm raises, waving, pointing, grabbing, walking in place, squats, torso twists) alternate with
idle stretches in the exact rest pose. Each action is a smooth function of time whose envelope rises
from and returns to the rest pose, so the motion is smooth everywhere; every joint's rotation is kept
within ``JOINT_LIMITS``. The feet stay on the floor (squats lower the body), while the performer slowly
turns and wanders about the capture volume's centre.

A take may open with a range-of-motion sequence (:func:`range_of_motion`), as a studio's capture
protocol asks: each joint group bent to its range's ends, both sides alike.

Pose axes are anny's rest axes (Z up, front −Y, left +X): each rotation is world-aligned, relative to the
parent, about the joint (:class:`~avh.body.anny.AnnyBody`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import roma
import torch

from avh.body.anny import AnnyBody
from avh.synthetic.clothing import JOINT_NAMES

FPS = 25.0
ACTIONS = ("raise_arms", "wave", "point", "grab", "walk", "squat", "twist")

_P = {name: i - 1 for i, name in enumerate(JOINT_NAMES) if i > 0}
"""Pose index of each anny pose joint (``AnnyBody.pose_joints``)."""

JOINT_LIMITS = {
    "thigh": 1.7,
    "calf": 2.3,
    "foot": 0.6,
    "ball": 0.5,
    "spine": 0.45,
    "neck": 0.6,
    "head": 0.6,
    "clavicle": 0.3,
    "upperarm": 2.7,
    "lowerarm": 2.5,
    "hand": 1.0,
    "fingers": 1.6,
}
"""Largest rotation angle (radians) of each joint kind, about any axis."""


def joint_limit(name: str) -> float:
    return JOINT_LIMITS[name.split("_")[0]]


@dataclass
class SynthMotion:
    """Per frame: pose (T, 23, 3), global rotation (T, 3), translation (T, 3); and the action timeline
    as (name, first frame, end frame) with "idle" stretches."""

    poses: np.ndarray
    global_rotation: np.ndarray
    translation: np.ndarray
    timeline: list[tuple[str, int, int]]


def _envelope(s: np.ndarray, ramp: float = 0.25) -> np.ndarray:
    """0 → 1 → 0 over s in [0, 1], C¹ (smoothstep ramps)."""
    up = np.clip(s / ramp, 0.0, 1.0)
    down = np.clip((1.0 - s) / ramp, 0.0, 1.0)
    return (up * up * (3 - 2 * up)) * (down * down * (3 - 2 * down))


class _Rig:
    """Rotation axes of the performer's limbs at rest."""

    def __init__(self, joints: np.ndarray) -> None:
        forward = np.array([0.0, -1.0, 0.0])
        self.elbow = {}
        for side, (i, j) in (("l", (18, 20)), ("r", (19, 21))):
            d = joints[j] - joints[i]
            axis = np.cross(d, forward)
            self.elbow[side] = axis / np.linalg.norm(axis)  # positive angle: forearm forward / up


def _compose(*rotvecs: np.ndarray) -> np.ndarray:
    """Rotation vectors (T, 3) of R₁ R₂ …: the last one acts first."""
    out = roma.rotvec_to_rotmat(torch.as_tensor(rotvecs[0], dtype=torch.float64))
    for r in rotvecs[1:]:
        out = out @ roma.rotvec_to_rotmat(torch.as_tensor(r, dtype=torch.float64))
    return roma.rotmat_to_rotvec(out).numpy()


def _axis(t: np.ndarray, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return np.outer(np.ones_like(t), [x, y, z])


Action = Callable[[np.ndarray, np.ndarray, np.random.Generator, _Rig], dict[str, np.ndarray]]


def _raise_arms(s, t, rng, rig):
    e = _envelope(s)
    sides = [("l", -1.0), ("r", 1.0)]
    which = rng.integers(3)
    if which < 2:
        sides = [sides[which]]
    angle = rng.uniform(1.6, 2.4)
    out = {}
    for side, sign in sides:
        out[f"upperarm_{side}"] = _axis(t, y=sign * angle) * e[:, None]
        out[f"lowerarm_{side}"] = np.outer(e * 0.2, rig.elbow[side])
    return out


def _wave(s, t, rng, rig):
    e = _envelope(s, 0.2)
    side, sign = [("l", 1.0), ("r", -1.0)][rng.integers(2)]
    swing = np.sin(2 * np.pi * 1.8 * t) * _envelope(s, 0.35)
    flex = _axis(t, x=-1.35) * e[:, None]
    aside = _axis(t, z=sign * 0.9) * (e + 0.25 * swing)[:, None]
    return {
        f"upperarm_{side}": _compose(aside, flex),
        f"lowerarm_{side}": np.outer(e * (1.6 + 0.35 * swing), rig.elbow[side]),
        f"hand_{side}": _axis(t, y=-sign * 0.3) * (swing * e)[:, None],
    }


def _point(s, t, rng, rig):
    e = _envelope(s, 0.2)
    side, sign = [("l", 1.0), ("r", -1.0)][rng.integers(2)]
    flex = _axis(t, x=-rng.uniform(1.2, 1.5)) * e[:, None]
    aside = _axis(t, z=sign * rng.uniform(-0.2, 0.6)) * e[:, None]
    return {
        f"upperarm_{side}": _compose(aside, flex),
        f"lowerarm_{side}": np.outer(e * 0.15, rig.elbow[side]),
        "spine_03": _axis(t, z=sign * 0.15) * e[:, None],
        "head": _axis(t, z=sign * 0.25) * e[:, None],
    }


def _grab(s, t, rng, rig):
    e = _envelope(s, 0.3)
    side = "lr"[rng.integers(2)]
    reach = _axis(t, x=-1.0) * e[:, None]
    close = np.clip((s - 0.4) / 0.15, 0, 1) * np.clip((0.85 - s) / 0.1, 0, 1)
    return {
        f"upperarm_{side}": reach,
        f"lowerarm_{side}": np.outer(e * 0.7, rig.elbow[side]),
        f"fingers_{side}": np.outer(1.2 * close * close * (3 - 2 * close), rig.elbow[side]),
        "spine_02": _axis(t, x=0.12) * e[:, None],
    }


def _walk(s, t, rng, rig):
    e = _envelope(s, 0.15)
    phase = 2 * np.pi * t / rng.uniform(1.1, 1.4)
    left, right = np.maximum(np.sin(phase), 0.0) ** 2, np.maximum(-np.sin(phase), 0.0) ** 2
    swing = np.sin(phase) * e
    out = {}
    for side, lift in (("l", left), ("r", right)):
        out[f"thigh_{side}"] = _axis(t, x=-0.75) * (lift * e)[:, None]
        out[f"calf_{side}"] = _axis(t, x=1.3) * (lift * e)[:, None]
        out[f"foot_{side}"] = _axis(t, x=0.25) * (lift * e)[:, None]
    out["upperarm_l"] = _axis(t, x=0.35) * swing[:, None]
    out["upperarm_r"] = _axis(t, x=-0.35) * swing[:, None]
    out["lowerarm_l"] = np.outer(e * 0.3, rig.elbow["l"])
    out["lowerarm_r"] = np.outer(e * 0.3, rig.elbow["r"])
    return out


def _squat(s, t, rng, rig):
    reps = int(rng.integers(1, 3))
    depth = rng.uniform(0.6, 1.0) * (0.5 - 0.5 * np.cos(2 * np.pi * reps * s))
    out = {}
    for side in "lr":
        out[f"thigh_{side}"] = _axis(t, x=-1.45) * depth[:, None]
        out[f"calf_{side}"] = _axis(t, x=1.9) * depth[:, None]
        out[f"foot_{side}"] = _axis(t, x=-0.4) * depth[:, None]
        out[f"upperarm_{side}"] = _axis(t, x=-1.2) * depth[:, None]
    out["spine_01"] = _axis(t, x=0.35) * depth[:, None]
    out["head"] = _axis(t, x=-0.25) * depth[:, None]
    return out


def _twist(s, t, rng, rig):
    e = _envelope(s, 0.2)
    turn = rng.uniform(0.5, 0.8) * np.sin(2 * np.pi * s * rng.integers(1, 3)) * e
    out = {f"spine_0{i}": _axis(t, z=1.0 / 3) * turn[:, None] for i in (1, 2, 3)}
    out["head"] = _axis(t, z=-0.3) * turn[:, None]
    out["upperarm_l"] = _axis(t, y=-0.4) * e[:, None]
    out["upperarm_r"] = _axis(t, y=0.4) * e[:, None]
    return out


_ACTION_FUNCS: dict[str, Action] = {
    "raise_arms": _raise_arms,
    "wave": _wave,
    "point": _point,
    "grab": _grab,
    "walk": _walk,
    "squat": _squat,
    "twist": _twist,
}


Profile = Callable[[np.ndarray], np.ndarray]


def _out_and_back(s: np.ndarray) -> np.ndarray:
    return _envelope(s, 0.3)


def _both_ways(s: np.ndarray) -> np.ndarray:
    """0 → 1 → −1 → 0 over s in [0, 1], C¹."""
    return np.sin(2 * np.pi * s) * _envelope(s, 0.15)


Move = tuple[str, float, dict[str, tuple[np.ndarray, Profile]]]
"""A range-of-motion move: its name, seconds, and per joint its peak rotation vector and profile."""


def _range_of_motion_moves(rig: _Rig) -> list[Move]:
    """The moves of :func:`range_of_motion`: arms, elbows, wrists, fingers and shoulders both at once
    (mirrored), the spine, neck and head each way, each knee, a squat."""
    out, both = _out_and_back, _both_ways
    x, y, z = np.eye(3)
    sign = {"l": 1.0, "r": -1.0}  # a rotation about y or z mirrors with its sign flipped

    def arms(rotvec: Callable[[str], np.ndarray], profile: Profile = out, joint: str = "upperarm") -> dict:
        return {f"{joint}_{side}": (rotvec(side), profile) for side in "lr"}

    def bent(angle: float) -> dict:
        return arms(lambda side: angle * rig.elbow[side], joint="lowerarm")

    def spine(axis: np.ndarray, total: float) -> dict:
        return {f"spine_0{i}": (axis * total / 3, both) for i in (1, 2, 3)}

    across = {
        f"upperarm_{side}": (_compose(0.9 * sign[side] * z[None], -1.35 * x[None])[0], out) for side in "lr"
    }
    legs = {"thigh": -1.2 * x, "calf": 1.6 * x, "foot": 0.25 * x}
    squat = {"thigh": -1.45 * x, "calf": 1.9 * x, "foot": -0.4 * x, "upperarm": -1.2 * x}
    return [
        ("arms_out", 1.6, arms(lambda side: -2.4 * sign[side] * y) | bent(0.2)),
        ("arms_forward", 1.2, arms(lambda side: -1.5 * x)),
        ("arms_across", 1.4, across | bent(1.9)),
        ("elbows", 1.4, bent(2.2)),
        ("wrists", 1.4, arms(lambda side: 0.6 * sign[side] * y, both, "hand") | bent(1.6)),
        ("fingers", 1.0, arms(lambda side: 1.2 * rig.elbow[side], joint="fingers") | bent(0.7)),
        (
            "twist",
            1.2,
            spine(z, 0.8) | {"head": (-0.24 * z, both)} | arms(lambda side: -0.4 * sign[side] * y),
        ),
        ("shrug", 0.8, arms(lambda side: -0.25 * sign[side] * y, joint="clavicle")),
        ("bend", 0.8, {"spine_01": (0.35 * x, out), "spine_02": (0.12 * x, out)}),
        ("side_bend", 1.0, spine(y, 0.45)),
        ("head_turn", 1.0, {"neck_01": (0.3 * z, both), "head": (0.3 * z, both)}),
        ("head_nod", 0.8, {"neck_01": (0.2 * x, both), "head": (0.25 * x, both)}),
        ("knee_l", 1.2, {f"{joint}_l": (peak, out) for joint, peak in legs.items()}),
        ("knee_r", 1.2, {f"{joint}_r": (peak, out) for joint, peak in legs.items()}),
        (
            "squat",
            1.6,
            {f"{joint}_{side}": (peak, out) for joint, peak in squat.items() for side in "lr"}
            | {"spine_01": (0.35 * x, out), "head": (-0.25 * x, out)},
        ),
    ]


def range_of_motion(body: AnnyBody, shape: torch.Tensor) -> tuple[np.ndarray, list[tuple[str, int, int]]]:
    """A range-of-motion sequence (T, 23, 3) and its timeline: each move rises from the rest pose to its
    range's ends and back, a short idle stretch before each."""
    return _range_of_motion(_Rig(body.forward(torch.zeros(1, 23, 3), shape).joints[0].numpy()))


def _range_of_motion(rig: _Rig) -> tuple[np.ndarray, list[tuple[str, int, int]]]:
    parts, timeline, frame = [], [], 0
    for name, seconds, joints in _range_of_motion_moves(rig):
        idle, length = int(0.2 * FPS), int(seconds * FPS)
        s = np.arange(length) / (length - 1)
        pose = np.zeros((idle + length, 23, 3))
        for joint, (peak, profile) in joints.items():
            pose[idle:, _P[joint]] = np.outer(profile(s), peak)
        timeline += [("idle", frame, frame + idle), (f"rom_{name}", frame + idle, frame + idle + length)]
        parts.append(pose)
        frame += idle + length
    return np.concatenate(parts), timeline


def plan_timeline(frames: int, rng: np.random.Generator) -> list[tuple[str, int, int]]:
    """A timeline of actions and idle stretches covering at least ``frames`` frames (the last entry may
    run past the end); it opens with an idle stretch and visits every action before repeating one."""
    timeline: list[tuple[str, int, int]] = []
    frame = 0
    order: list[str] = []
    while frame < frames:
        idle = int(rng.uniform(0.5, 1.5) * FPS) if timeline else int(rng.uniform(0.5, 1.0) * FPS)
        timeline.append(("idle", frame, frame + idle))
        frame += idle
        if frame >= frames:
            break
        if not order:
            order = list(rng.permutation(ACTIONS))
        action = order.pop()
        length = int(rng.uniform(2.0, 3.2) * FPS)
        timeline.append((action, frame, frame + length))
        frame += length
    return timeline


def synthesize_motion(
    body: AnnyBody, shape: torch.Tensor, frames: int, seed: int, range_of_motion_first: bool = False
) -> SynthMotion:
    """The performer's motion over ``frames`` frames at 25 fps, fully determined by ``seed``; with
    ``range_of_motion_first``, its first frames are :func:`range_of_motion` (the actions follow)."""
    rng = np.random.default_rng([seed, 1])
    rest = body.forward(torch.zeros(1, 23, 3), shape).joints[0].numpy()
    rig = _Rig(rest)
    rom, opening = _range_of_motion(rig) if range_of_motion_first else (np.zeros((0, 23, 3)), [])
    timeline = plan_timeline(max(1, frames - len(rom)), rng)
    poses = np.zeros((timeline[-1][2], 23, 3))
    for name, start, end in timeline:
        if name == "idle":
            continue
        t = np.arange(end - start) / FPS
        for joint, rotvec in _ACTION_FUNCS[name](t / t[-1], t, rng, rig).items():
            poses[start:end, _P[joint]] = rotvec
    timeline = opening + [(name, start + len(rom), end + len(rom)) for name, start, end in timeline]
    poses = np.concatenate([rom, poses])[:frames]
    timeline = [(name, start, min(end, frames)) for name, start, end in timeline if start < frames]
    for joint, index in _P.items():
        angle = np.linalg.norm(poses[:, index], axis=1, keepdims=True)
        limit = joint_limit(joint)
        poses[:, index] *= np.minimum(1.0, limit / np.maximum(angle, 1e-12))
    time = np.arange(frames) / FPS
    yaw = 0.35 * np.sin(2 * np.pi * time / 23.0 + rng.uniform(0, 2 * np.pi)) + 0.15 * np.sin(
        2 * np.pi * time / 9.0 + rng.uniform(0, 2 * np.pi)
    )
    global_rotation = np.stack([np.zeros(frames), np.zeros(frames), yaw], 1)
    wander = 0.06 * np.stack([np.sin(2 * np.pi * time / 17.0), np.sin(2 * np.pi * time / 13.0 + 1.0)], 1)
    translation = _ground(body, shape, poses.astype(np.float32), global_rotation, wander, rest)
    return SynthMotion(
        poses.astype(np.float32), global_rotation.astype(np.float32), translation.astype(np.float32), timeline
    )


def _ground(
    body: AnnyBody,
    shape: torch.Tensor,
    poses: np.ndarray,
    global_rotation: np.ndarray,
    wander: np.ndarray,
    rest: np.ndarray,
) -> np.ndarray:
    """Translations that keep the lowest foot joint at its rest height and the ankles' midpoint at
    ``wander`` (x, y)."""
    feet = [7, 8, 10, 11]  # foot_l, foot_r, ball_l, ball_r
    parts = []
    for chunk in np.array_split(np.arange(len(poses)), max(1, len(poses) // 64)):
        out = body.forward(
            torch.as_tensor(poses[chunk]), shape, torch.as_tensor(global_rotation[chunk]).float()
        )
        parts.append(out.joints[:, feet].numpy())
    joints = np.concatenate(parts)
    translation = np.zeros((len(poses), 3))
    translation[:, :2] = wander - joints[:, :2, :2].mean(1)
    translation[:, 2] = -np.min(joints[:, :, 2] - rest[feet, 2][None], axis=1)
    return translation
