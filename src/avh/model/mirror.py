"""Left–right mirrored training frames (``avh train --mirror``), beyond the paper.

A capture seldom shows both sides doing the same things (a performer waves with one hand), so the
network meets the other side's bends only on new poses, where it has nothing to go on. A body is
left–right symmetric, and so, mostly, is the way clothes fold; an appearance (a print, a pocket) need
not be. So a mirrored frame carries a training frame's *change from the mean maps* over to the mirrored
texels, and adds it to the mean maps there. Its pose is the frame's, mirrored: left and right joints
swapped, each rotation reflected in the body's median plane. Its maps are

    T'(x) = T̄(x) + T(m(x)) − T̄(m(x)),   D'(x) = D̄(x) + S (D(m(x)) − D̄(m(x))),

where m(x) is the texel at the mirror image of x's point on the rest body, and S flips a vector's
lateral component. What is static and one-sided stays on its side; what a pose changes is learned on
both sides. The mean maps are those of the frames being mirrored (:func:`~avh.model.data.average_maps`).

A frame whose mirrored pose is close to a training pose (one with both arms alike, say) is not mirrored:
it shows nothing the real frames do not, and would only teach the real frame's one-sided changes on both
sides (:data:`NEAR`, :func:`worth_mirroring`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from avh.body.base import BodyModel
from avh.errors import AvhError
from avh.geometry.engine import RayEngine
from avh.geometry.uv import texel_map
from avh.model.data import KEYS, AverageMaps, Frames, FramesOnDisk, MapsDataset, average_maps
from avh.model.reach import pose_distances, pose_reach

TOLERANCE = 0.005
"""Metres: a texel has a mirror texel where its point's mirror image lies this close to the rest body."""
SIDES = ("left_", "right_")
"""How SMPL's names (``BodyModel.smpl_names``) tell a joint's side."""
MIN_FOUND = 0.9
"""A body with a mirror texel for fewer of its texels than this is not left–right symmetric: refused."""
NEAR = 0.25
"""A frame is mirrored only where its mirrored pose lies farther than this share of the training poses'
reach (:func:`~avh.model.reach.pose_reach`) from every training pose."""
CHUNK = 16
"""Frames mirrored at a time in memory (16 frames at 1024² are 0.55 GB as floats)."""


@dataclass
class Mirror:
    """The body's left–right mirror at one map resolution."""

    twins: torch.Tensor
    """(J,) long: the pose joint that each pose joint's mirror image is (itself on the median plane)."""
    axis: int
    """The lateral axis of the body's rest frame (0, 1 or 2)."""
    source: torch.Tensor
    """(R·R,) long: the flat index of each texel's mirror texel (0 where it has none)."""
    found: torch.Tensor
    """(1, R, R) bool: texels that have a mirror texel."""

    @property
    def resolution(self) -> int:
        return self.found.shape[-1]

    def pose(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, J, 3) axis-angle poses, mirrored (:func:`mirror_poses`)."""
        return mirror_poses(pose, self.twins, self.axis)

    def gather(self, maps: torch.Tensor) -> torch.Tensor:
        """(B, C, R, R) maps read at each texel's mirror texel."""
        b, c, r, _ = maps.shape
        return maps.reshape(b, c, r * r)[:, :, self.source.to(maps.device)].reshape(b, c, r, r)


def mirror_poses(pose: torch.Tensor, twins: torch.Tensor, axis: int) -> torch.Tensor:
    """(B, J, 3) axis-angle poses, mirrored: each joint takes its twin's rotation (``twins``), reflected in
    the median plane, which keeps the rotation axis's component along the lateral ``axis`` and negates the
    others (the rotation turns the other way)."""
    sign = -torch.ones(3, dtype=pose.dtype, device=pose.device)
    sign[axis] = 1
    return pose[:, twins.to(pose.device)] * sign


def body_sides(body: BodyModel, shape: np.ndarray | torch.Tensor) -> tuple[torch.Tensor, int]:
    """(J,) long, each pose joint's twin (:func:`twin_joints`), and the lateral axis of the rest frame of
    ``body`` in ``shape`` (:func:`lateral_axis`): what :func:`mirror_poses` needs."""
    twins = twin_joints(body)
    with torch.no_grad():
        rest = body.forward(torch.zeros(1, len(twins), 3), torch.as_tensor(shape, dtype=torch.float32))
    return torch.from_numpy(twins), lateral_axis(rest.joints[0, 1:].numpy(), twins)[0]


def twin_joints(body: BodyModel) -> np.ndarray:
    """(J,) the twin of each pose joint, by SMPL's names (``left_x`` ↔ ``right_x``)."""
    names = body.smpl_names[1:]
    twins = []
    for name in names:
        side = next((s for s in SIDES if name.startswith(s)), None)
        twin = name if side is None else SIDES[1 - SIDES.index(side)] + name[len(side) :]
        if twin not in names:
            raise AvhError(f"{body.name} body: joint {name!r} has no mirror twin {twin!r}")
        twins.append(names.index(twin))
    return np.asarray(twins)


def lateral_axis(joints: np.ndarray, twins: np.ndarray) -> tuple[int, float]:
    """The rest frame's lateral axis and the median plane's offset along it, from the rest pose joints
    (J, 3) and their twins: the axis along which twins lie apart."""
    paired = twins != np.arange(len(twins))
    if not paired.any():
        raise AvhError("the body has no left and right joints to mirror")
    apart = np.abs(joints[paired] - joints[twins[paired]]).mean(0)
    axis = int(apart.argmax())
    return axis, float((joints[paired, axis] + joints[twins[paired], axis]).mean() / 2)


def body_mirror(body: BodyModel, shape: np.ndarray | torch.Tensor, resolution: int) -> Mirror:
    """The mirror of ``body`` (in ``shape``) on its UV layout at ``resolution``: each texel's point on the
    rest body is reflected in the median plane, and the texel under the closest point of the body there
    is its mirror texel (none where the body is not symmetric to :data:`TOLERANCE`). A body where fewer
    than :data:`MIN_FOUND` of the texels have one is refused (:class:`AvhError`)."""
    twins = twin_joints(body)
    with torch.no_grad():  # no global transform: the root frame
        at_rest = body.forward(torch.zeros(1, len(twins), 3), torch.as_tensor(shape, dtype=torch.float32))
    rest = at_rest.vertices[0].numpy()
    axis, centre = lateral_axis(at_rest.joints[0, 1:].numpy(), twins)
    texels = texel_map(body.uv, body.uv_faces, body.faces, body.n_vertices, resolution, body.valid_faces)
    points = texels.sample(rest)
    points[:, axis] = 2 * centre - points[:, axis]
    hits = RayEngine(rest, body.faces).closest(points)
    uv = (body.uv[body.uv_faces[hits.face]] * hits.bary[..., None]).sum(1)
    col = np.clip((uv[:, 0] * resolution).astype(np.int64), 0, resolution - 1)
    row = np.clip(((1 - uv[:, 1]) * resolution).astype(np.int64), 0, resolution - 1)
    target = row * resolution + col
    ok = texels.valid.ravel()[target] & (hits.t <= TOLERANCE)
    if ok.mean() < MIN_FOUND:
        raise AvhError(
            f"{body.name} body: only {ok.mean():.0%} of its texels have a mirror texel (their point's mirror "
            f"image within {TOLERANCE * 1000:.0f} mm of the rest body), so it is not left–right symmetric "
            "enough to mirror frames on; train without --mirror"
        )
    source = np.zeros(resolution * resolution, np.int64)
    found = np.zeros(resolution * resolution, bool)
    source[texels.texels[ok]] = target[ok]
    found[texels.texels[ok]] = True
    return Mirror(
        torch.from_numpy(twins),
        axis,
        torch.from_numpy(source),
        torch.from_numpy(found.reshape(1, resolution, resolution)),
    )


def mirror_batch(
    batch: dict[str, torch.Tensor], mean: AverageMaps, mirror: Mirror
) -> dict[str, torch.Tensor]:
    """The mirrored frames (module docstring) of a batch of frames (``MapsDataset.batch``'s dict),
    about ``mean``, the mean maps of the frames they come from."""
    device = batch["pose"].device
    texture_mean, displacement_mean = (m.to(device)[None] for m in (mean.texture, mean.displacement))
    flip = torch.ones(1, 3, 1, 1, device=device)
    flip[0, mirror.axis] = -1
    valid = batch["valid"] & mirror.gather(batch["valid"]) & mirror.found.to(device)
    texture = texture_mean + mirror.gather(batch["texture"]) - mirror.gather(texture_mean)
    change = mirror.gather(batch["displacement"]) - mirror.gather(displacement_mean)
    displacement = displacement_mean + flip * change
    keep = valid.to(texture.dtype)
    return {
        "pose": mirror.pose(batch["pose"]),
        "texture": texture.clamp(0, 1) * keep,
        "displacement": displacement * keep,
        "confidence": mirror.gather(batch["confidence"]) * keep,
        "visibility": mirror.gather(batch["visibility"]) * keep,
        "valid": valid,
    }


def worth_mirroring(poses: torch.Tensor, mirror: Mirror) -> torch.Tensor:
    """(M,) long: which of the frames with these training poses (N, J, 3) to mirror, those whose mirrored
    pose lies farther than :data:`NEAR` × the poses' reach from every one of them (none of a single frame,
    whose reach is infinite)."""
    far = pose_distances(poses, mirror.pose(poses)) > NEAR * pose_reach(poses)
    return far.nonzero()[:, 0]


class MirroredFrames(Dataset):
    """Frames read from disk (:class:`~avh.model.data.FramesOnDisk`), then those worth it mirrored
    (:func:`worth_mirroring`, :func:`mirror_batch`) when asked for."""

    def __init__(self, data: FramesOnDisk, mirror: Mirror) -> None:
        self.data, self.mirror, self.mean = data, mirror, average_maps(data)
        self.resolution, self.n_joints = data.resolution, data.n_joints
        self.mirrored = worth_mirroring(data.poses, mirror).tolist()

    def __len__(self) -> int:
        return len(self.data) + len(self.mirrored)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        if index < len(self.data):
            return self.data[index]
        item = self.data[self.mirrored[index - len(self.data)]]
        one = {k: v[None] for k, v in item.items()}
        return {k: v[0] for k, v in mirror_batch(one, self.mean, self.mirror).items()}


def with_mirrored(data: Frames, mirror: Mirror) -> MapsDataset | MirroredFrames:
    """``data``'s frames followed by those worth it mirrored (:func:`worth_mirroring`): in memory for a
    :class:`MapsDataset`."""
    if data.resolution != mirror.resolution:
        raise AvhError(f"{data.resolution}² maps cannot be mirrored with a {mirror.resolution}² mirror")
    if not isinstance(data, MapsDataset):
        return MirroredFrames(data, mirror)
    mean = average_maps(data)
    parts: dict[str, list[torch.Tensor]] = {k: [getattr(data, k)] for k in KEYS}
    rows = worth_mirroring(data.pose, mirror)
    for start in range(0, len(rows), CHUNK):
        mirrored = mirror_batch(data.batch(rows[start : start + CHUNK]), mean, mirror)
        if data.texture.dtype == torch.uint8:
            mirrored["texture"] = (mirrored["texture"] * 255).round().to(torch.uint8)
        for key in KEYS:
            parts[key].append(mirrored[key])
    return MapsDataset(*(torch.cat(parts[k]) for k in KEYS))
