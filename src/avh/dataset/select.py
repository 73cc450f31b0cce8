"""Training pose selection (the paper's "Training pose selection").

k-means with ``train`` clusters on the cosines of the joint angles; per cluster the frame closest to
the centre, or, if that frame fails the quality filter (mean confidence below 130/255), the next
closest frame of the same cluster. Idle stretches in one pose fall into few clusters, so they cost
few training frames.

Validation rule: frames within ``gap`` frames (default 12, half a second at 25 fps) of a training
frame are excluded, so validation poses are not near-copies of training poses; the rest are clustered
into ``val`` k-means clusters, and per cluster the frame nearest its centre that passes the filter is
taken. Training and validation frames are therefore disjoint and both spread over the pose space.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from avh import checks
from avh.bake.confidence import QUALITY_THRESHOLD
from avh.errors import AvhError

FEATURES = ("cos", "sincos")


@dataclass
class SelectConfig:
    """Frame selection settings; the defaults are the paper's."""

    train: int = 100
    """Number of training frames f (k-means clusters)."""
    val: int = 10
    """Number of validation frames."""
    gap: int = 12
    """Frames this close to a training frame are not used for validation."""
    min_confidence: float = QUALITY_THRESHOLD
    """Quality filter: mean κ over valid texels must reach this."""
    features: str = "cos"
    """'cos' (the paper: cosines of the joint angles) or 'sincos' (also tells a bend's direction)."""
    seed: int = 0

    def __post_init__(self) -> None:
        checks.finite(self)
        checks.at_least(self, 1, "train")
        checks.at_least(self, 0, "val", "gap", "seed")
        checks.within(self, 0, 1, "min_confidence")
        checks.one_of(self, "features", FEATURES)


@dataclass
class Cluster:
    """One k-means cluster: its frames ordered by distance to the centre (nearest first)."""

    frames: list[int]
    distances: list[float]


@dataclass
class Selection:
    """Chosen frames with their clusters and distances, and the frames the filter rejected."""

    train: list[int]
    val: list[int]
    train_clusters: list[int]
    train_distances: list[float]
    val_distances: list[float]
    rejected: list[int] = field(default_factory=list)
    config: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)


def pose_features(poses: np.ndarray, kind: str = "cos") -> np.ndarray:
    """(N, J, 3) axis-angle poses → (N, 3J) cosines, or (N, 6J) sines and cosines."""
    flat = np.asarray(poses, dtype=np.float64).reshape(len(poses), -1)
    if kind == "cos":
        return np.cos(flat)
    if kind == "sincos":
        return np.concatenate([np.sin(flat), np.cos(flat)], axis=1)
    raise AvhError(f"unknown pose features {kind!r}: use {' or '.join(map(repr, FEATURES))}")


def cluster_poses(features: np.ndarray, k: int, seed: int) -> list[Cluster]:
    """k-means with ``k`` clusters; each cluster's frames (row indices) sorted by distance to its centre.

    With fewer distinct poses than ``k`` (a capture that holds still), some clusters stay empty and are
    left out."""
    from sklearn.cluster import KMeans
    from sklearn.exceptions import ConvergenceWarning

    if len(features) < k:
        raise AvhError(f"cannot pick {k} frames from {len(features)}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # fewer distinct poses than clusters
        km = KMeans(n_clusters=k, n_init=1, random_state=seed).fit(features)
    distances = np.linalg.norm(features - km.cluster_centers_[km.labels_], axis=1)
    clusters = []
    for c in range(k):
        members = np.flatnonzero(km.labels_ == c)
        if members.size == 0:
            continue
        order = members[np.argsort(distances[members], kind="stable")]
        clusters.append(Cluster(frames=order.tolist(), distances=distances[order].tolist()))
    return clusters


def _pick(
    clusters: list[Cluster],
    frame_ids: Sequence[int],
    is_good: Callable[[int], bool],
    rejected: list[int],
    prefetch: Callable[[list[int]], None] | None,
) -> list[tuple[int, int, float]]:
    """Per cluster the nearest frame that passes ``is_good`` as (frame id, cluster, distance)."""
    if prefetch is not None:
        prefetch([int(frame_ids[c.frames[0]]) for c in clusters])
    picks = []
    for c, cluster in enumerate(clusters):
        for row, dist in zip(cluster.frames, cluster.distances, strict=True):
            frame = int(frame_ids[row])
            if is_good(frame):
                picks.append((frame, c, dist))
                break
            rejected.append(frame)
    return picks


def select_frames(
    poses: np.ndarray,
    frame_ids: Sequence[int],
    config: SelectConfig,
    is_good: Callable[[int], bool] = lambda frame: True,
    prefetch: Callable[[list[int]], None] | None = None,
) -> Selection:
    """Pick ``config.train`` training and ``config.val`` validation frames from ``poses`` (N, J, 3).

    ``is_good(frame)`` applies the quality filter; it may bake the frame on demand, and it is asked
    only about the frames the selection needs. ``prefetch(frames)`` is told each round's first
    candidates before they are asked about, so that they can be baked together (in parallel). A cluster
    none of whose frames is good gives no frame.
    """
    poses = np.asarray(poses)
    frame_ids = list(frame_ids)
    if poses.ndim != 3 or poses.shape[2] != 3 or len(poses) != len(frame_ids):
        raise AvhError(
            f"poses must be (N, J, 3) with one frame id each, got {poses.shape} and {len(frame_ids)} ids"
        )
    if config.train > len(poses):
        raise AvhError(f"--train {config.train}: cannot pick that many training frames from {len(poses)}")
    features = pose_features(poses, config.features)
    rejected: list[int] = []
    train = _pick(cluster_poses(features, config.train, config.seed), frame_ids, is_good, rejected, prefetch)
    train_ids = np.array([t[0] for t in train])
    ids = np.asarray(frame_ids)
    near = np.zeros(len(ids), bool)
    for frame in train_ids:
        near |= np.abs(ids - frame) <= config.gap
    rest = np.flatnonzero(~near)
    val = []
    if config.val > 0:
        if len(rest) < config.val:
            raise AvhError(
                f"only {len(rest)} frames are more than {config.gap} frames from a training frame; "
                f"cannot pick {config.val} validation frames (lower --val or --gap)"
            )
        val_clusters = cluster_poses(features[rest], config.val, config.seed + 1)
        val = _pick(val_clusters, ids[rest].tolist(), is_good, rejected, prefetch)
    return Selection(
        train=[t[0] for t in train],
        val=[v[0] for v in val],
        train_clusters=[t[1] for t in train],
        train_distances=[t[2] for t in train],
        val_distances=[v[2] for v in val],
        rejected=rejected,
        config=asdict(config),
    )
