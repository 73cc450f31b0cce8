"""Texel correspondences: from each query point r on M^R, one ray along +n and one along −n to the scan.

Each hit is a *positive* normal match when the scan's normal there (its triangle's) lies in the same
hemisphere as n, else a *negative* one. If all hits share a polarity, the nearest wins; with one of each,
the positive wins unless it is more than twice as far as the negative (the paper's rule).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from avh.geometry.engine import RayEngine
from avh.geometry.mesh import interpolate, normalize

CASES = ("none", "pos_only", "neg_only", "both_pos", "both_neg")
"""Case codes: no hit; only positive hits (nearest taken); only negative hits (nearest taken); one of
each, the positive taken; one of each, the negative taken (the positive was over twice as far)."""
NONE, POS_ONLY, NEG_ONLY, BOTH_POS, BOTH_NEG = range(len(CASES))


@dataclass
class Matches:
    """The chosen scan point of every query (undefined where ``case == NONE``)."""

    point: np.ndarray
    """(N, 3) float32 hit x on the scan."""
    face: np.ndarray
    """(N,) int64 scan face of the hit, -1 for none."""
    bary: np.ndarray
    """(N, 3) float32 barycentrics of the hit in that face."""
    distance: np.ndarray
    """(N,) float32 |x − r| (inf for none)."""
    normal: np.ndarray
    """(N, 3) float32 unit scan normal m at the hit (interpolated vertex normals; the triangle's normal
    where they cancel); 0 for none."""
    case: np.ndarray
    """(N,) int8 index into :data:`CASES`."""

    @property
    def matched(self) -> np.ndarray:
        return self.case != NONE

    def counts(self) -> dict[str, int]:
        """Number of queries per case name."""
        c = np.bincount(self.case, minlength=len(CASES))
        return {name: int(c[k]) for k, name in enumerate(CASES)}


def correspond(
    r: np.ndarray,
    n: np.ndarray,
    scan: RayEngine,
    scan_faces: np.ndarray,
    scan_vertex_normals: np.ndarray,
    epsilon: float = 1e-5,
) -> Matches:
    """Match query points ``r`` (N, 3) with unit normals ``n`` to the scan by the two-ray rule.

    ``scan_faces`` and ``scan_vertex_normals`` are the scan's welded faces and their vertex normals. Rays
    start ``epsilon`` behind r so that a scan surface through r itself is found (distance 0)."""
    r = np.asarray(r, np.float32)
    n = np.asarray(n, np.float32)
    N = len(r)
    origins = np.concatenate([r - epsilon * n, r + epsilon * n])
    directions = np.concatenate([n, -n])
    hits = scan.cast(origins, directions)
    hit = hits.hit
    dist = np.where(hit, np.maximum(hits.t - epsilon, 0.0), np.inf).astype(np.float32)
    positive = np.einsum("nd,nd->n", hits.normal, np.concatenate([n, n])) > 0

    d_up, d_down = dist[:N], dist[N:]
    h_up, h_down = hit[:N], hit[N:]
    p_up, p_down = positive[:N], positive[N:]
    mixed = h_up & h_down & (p_up != p_down)
    # Distances of the positive and negative candidate where they are one of each.
    d_pos = np.where(p_up, d_up, d_down)
    d_neg = np.where(p_up, d_down, d_up)
    take_pos = d_pos <= 2.0 * d_neg
    choose_up = np.where(mixed, take_pos == p_up, d_up <= d_down)

    case = np.full(N, NONE, np.int8)
    any_hit = h_up | h_down
    all_pos = any_hit & (~h_up | p_up) & (~h_down | p_down)
    all_neg = any_hit & (~h_up | ~p_up) & (~h_down | ~p_down)
    case[all_pos] = POS_ONLY
    case[all_neg] = NEG_ONLY
    case[mixed & take_pos] = BOTH_POS
    case[mixed & ~take_pos] = BOTH_NEG

    pick = np.where(choose_up, np.arange(N), np.arange(N) + N)
    matched = case != NONE
    chosen_dist = np.where(matched, dist[pick], np.inf).astype(np.float32)
    face = np.where(matched, hits.face[pick], -1)
    bary = hits.bary[pick]
    point = (
        r
        + (np.where(choose_up, 1.0, -1.0) * np.where(matched, chosen_dist, 0.0))[:, None].astype(np.float32)
        * n
    )
    m = normalize(interpolate(scan_vertex_normals, scan_faces, face, bary))
    flat = matched & ~m.any(axis=1)
    m[flat] = normalize(hits.normal[pick[flat]])
    return Matches(point=point, face=face, bary=bary, distance=chosen_dist, normal=m, case=case)
