"""Held-out frames and novel poses of a synthetic capture as maps datasets of their ground truth.

The avatar a trained model makes for a pose is the capture's body (its fitted shape) in that pose plus
the predicted displacement, coloured by the predicted texture. For a synthetic capture the truth of every
frame is known: the true surface point and colour per texel of the body's UV layout, in the true pose's
root frame. A frame's *true maps* are therefore the true texture and ``true point − body(true pose)``,
defined wherever the truth is; predicting them at the true pose measures the avatar itself, free of the
noise the provided fits leave in the baked maps.

Two sets of held-out poses: the capture's own frames away from training (:func:`held_out_frames`), and
*novel poses*, drawn from a fresh motion of the same performer, or from a motion file, whose truth the
capture's generator makes again (:func:`novel_dataset`): poses that no frame of the capture has.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from avh.body import load_body
from avh.body.base import BodyModel
from avh.body.fit import posed_root
from avh.body.motion import Motion
from avh.body.retarget import body_motion
from avh.capture.layout import Capture, frame_name, read_capture, read_fit
from avh.capture.truth import Truth, load_truth
from avh.errors import AvhError
from avh.geometry.uv import texel_map
from avh.model.data import MapsDataset
from avh.parallel import ExecutorConfig, map_frames
from avh.synthetic.oracle import TruthOracle

REPEAT_TOLERANCE = 1e-4
"""Radians: a frame whose true pose is this close (every component) to a training frame's repeats it."""
NOVEL_MOTION_FRAMES = 500
"""Length of the fresh motion that novel poses are drawn from (20 s at 25 fps)."""


def held_out_frames(
    frames: Sequence[int],
    train: Sequence[int],
    gap: int,
    limit: int,
    poses: Mapping[int, np.ndarray] | None = None,
) -> list[int]:
    """Frames more than ``gap`` frames from every training frame and, given every frame's true pose (J, 3)
    in ``poses``, not repeating a training frame's pose (a performer who stands still); thinned evenly to
    at most ``limit``."""
    train_array = np.asarray(sorted(train))
    far = [f for f in frames if train_array.size == 0 or np.abs(train_array - f).min() > gap]
    if poses is not None and len(train):
        seen = np.stack([poses[f].reshape(-1) for f in train])
        far = [f for f in far if np.abs(seen - poses[f].reshape(-1)).max(1).min() > REPEAT_TOLERANCE]
    if len(far) <= limit:
        return far
    return [far[i] for i in np.linspace(0, len(far) - 1, limit).round().astype(int)]


def true_poses(capture: Capture) -> dict[int, np.ndarray]:
    """Every frame's true pose (23, 3)."""
    fits = capture.ground_truth_dir() / "fits"
    return {f: read_fit(fits / f"{frame_name(f)}.json").pose for f in capture.frames}


def truth_dataset(
    capture: str | os.PathLike | Capture,
    frames: Sequence[int],
    resolution: int,
    shape: np.ndarray | None = None,
) -> MapsDataset:
    """The true maps of ``frames`` at ``resolution`` (module docstring), posed by the true fits, for the
    body of ``shape`` (default: the capture's fitted shape, the avatar's).

    κ and w are 1 wherever the truth is defined, so every defined texel counts in the losses and metrics."""
    capture = _synthetic(capture)
    poses = true_poses(capture)
    valid_path = capture.ground_truth_dir() / "valid.png"
    truths = [(poses[f], load_truth(capture.ground_truth_dir(f), valid_path, resolution)) for f in frames]
    return _maps(load_body(capture.body_model), capture, truths, resolution, shape)


def novel_dataset(
    capture: str | os.PathLike | Capture,
    count: int,
    resolution: int,
    shape: np.ndarray | None = None,
    seed: int | None = None,
    oracle: TruthOracle | None = None,
    executor: ExecutorConfig | int = 1,
    motion: Motion | None = None,
) -> tuple[MapsDataset, int | None]:
    """The true maps of ``count`` novel poses (:func:`novel_poses`, of ``motion`` if given), and the seed
    they were drawn with; ``oracle``: the capture's, if one is at hand. The truth of each pose is made on
    ``executor``'s workers (each builds the generator once)."""
    capture = _synthetic(capture)
    body = load_body(capture.body_model)
    oracle = TruthOracle(capture) if oracle is None else oracle
    poses, seed = novel_poses(oracle, capture, count, seed, motion)
    work = [(k, pose, resolution) for k, pose in enumerate(poses)]
    inline = functools.partial(_true_maps, oracle)
    made = map_frames(_truth_in_worker, work, executor, _init_worker, (capture.root,), inline=inline)
    by_index = {w[0]: truth for w, truth in made}
    truths = [(pose, by_index[k]) for k, pose, _ in work]
    return _maps(body, capture, truths, resolution, shape), seed


def novel_poses(
    oracle: TruthOracle, capture: Capture, count: int, seed: int | None = None, motion: Motion | None = None
) -> tuple[np.ndarray, int | None]:
    """Up to ``count`` novel poses (N, 23, 3), and the seed they were drawn with: poses of a fresh motion
    of the capture's performer (the built-in actions with ``seed``, by default the capture's seed + 1),
    or of ``motion`` (an SMPL motion, put on the capture's body as ``avh animate`` puts it; the seed is
    then None), evenly spaced inside its frames in motion (not standing still). Their truth comes from
    the capture's generator run again (:class:`~avh.synthetic.oracle.TruthOracle`), checked first
    against the truth it stored."""
    known = true_poses(capture)
    moved = [f for f in capture.frames if np.abs(known[f]).max() > 0] or capture.frames
    oracle.check(capture, moved[0], known[moved[0]])
    if motion is None:
        seed = int(oracle.settings["seed"]) + 1 if seed is None else seed
        poses = oracle.motion(NOVEL_MOTION_FRAMES, seed).poses
    else:
        seed, poses = None, body_motion(motion, oracle.body).poses
    flat = poses.reshape(len(poses), -1)
    moving = 1 + np.flatnonzero(np.abs(np.diff(flat, axis=0)).max(1) > REPEAT_TOLERANCE)  # not standing still
    count = min(count, len(moving))
    picked = moving[np.linspace(0, len(moving) - 1, count + 2)[1:-1].round().astype(int)]  # not the ends
    return poses[picked], seed


Pose = tuple[int, np.ndarray, int]
"""One novel pose's work: its index, the pose (23, 3), the maps' resolution."""

_worker: dict[str, TruthOracle] = {}


def _true_maps(oracle: TruthOracle, work: Pose) -> Truth:
    return oracle.maps(work[1], work[2])


def _init_worker(capture: Path) -> None:
    _worker["oracle"] = TruthOracle(read_capture(capture))


def _truth_in_worker(work: Pose) -> Truth:
    return _true_maps(_worker["oracle"], work)


def _synthetic(capture: str | os.PathLike | Capture) -> Capture:
    capture = capture if isinstance(capture, Capture) else read_capture(capture)
    if not capture.has_ground_truth:
        raise AvhError(f"{capture.root}: no ground truth (only synthetic captures have one)")
    return capture


def _maps(
    body: BodyModel,
    capture: Capture,
    truths: Sequence[tuple[np.ndarray, Truth]],
    resolution: int,
    shape: np.ndarray | None,
) -> MapsDataset:
    """The maps dataset of (true pose, true maps) pairs: true texture, and true point − body(pose)."""
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution, body.valid_faces)
    poses, textures, displacements, valids = [], [], [], []
    for pose, truth in truths:
        vertices = posed_root(body, capture.shape if shape is None else shape, pose)
        body_points = texels.image(texels.sample(vertices))
        valid = truth.valid & texels.valid
        poses.append(pose)
        textures.append(truth.texture.transpose(2, 0, 1))
        displacements.append(np.where(valid[..., None], truth.position - body_points, 0.0).transpose(2, 0, 1))
        valids.append(valid[None])
    valid = np.stack(valids)
    ones = valid.astype(np.float32)
    return MapsDataset(np.stack(poses), np.stack(textures), np.stack(displacements), ones, ones, valid)
