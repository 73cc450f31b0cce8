"""Where the bake's surface error is: normal and tangential parts in each texel's frame, per region, and
the part every frame shares (analytic cases on a flat, UV-mapped square)."""

import numpy as np

from avh.bake.metrics import common_offset, error_split, frame_agreement, frame_metrics, surface_frames
from avh.capture.truth import Truth
from avh.geometry.uv import texel_map

R = 16


def _square():
    """A unit square in the z = 0.5 plane, UV = (x, y) rotated by 90° in the plane (so t_u = +y), two
    triangles with one region each."""
    vertices = np.array([[0, 0, 0.5], [1, 0, 0.5], [1, 1, 0.5], [0, 1, 0.5]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int64)
    uv = np.stack([vertices[:, 1], 1.0 - vertices[:, 0]], axis=1).astype(np.float32)
    texels = texel_map(uv, faces, faces, 4, R)
    regions = np.array([0, 0, 1, 1])  # vertex 0 and 1 in "a", 2 and 3 in "b"
    return (
        vertices,
        faces,
        uv,
        texels,
        surface_frames(vertices, faces, uv, faces, texels, regions, ["a", "b"]),
    )


def test_surface_frames_follow_the_layout():
    *_, texels, frames = _square()
    inside = texels.valid
    np.testing.assert_allclose(frames.axes[inside][:, 0], [[0, 1, 0]] * inside.sum(), atol=1e-5)  # t_u
    np.testing.assert_allclose(np.abs(frames.axes[inside][:, 2]), [[0, 0, 1]] * inside.sum(), atol=1e-5)
    assert set(np.unique(frames.region[inside])) == {0, 1} and (frames.region[~inside] == -1).all()


def test_a_known_offset_splits_into_its_normal_and_tangential_parts():
    vertices, _, _, texels, frames = _square()
    truth_points = texels.image(texels.sample(vertices))
    offset = np.array([0.003, 0.004, 0.002], np.float32)  # 5 mm in the plane, 2 mm along the normal
    truth = Truth(np.zeros((R, R, 3), np.float32), truth_points, texels.valid)
    texture = np.zeros((R, R, 3), np.uint8)
    confidence = np.ones((R, R), np.float32)
    metrics, local = frame_metrics(
        texture, np.broadcast_to(offset, (R, R, 3)), confidence, texels.valid, truth_points, truth, frames
    )
    assert local is not None
    np.testing.assert_allclose(metrics["surface_error_mean_mm"], np.sqrt(29), rtol=1e-4)
    np.testing.assert_allclose(metrics["surface_error_normal_mm"], 2.0, rtol=1e-4)
    np.testing.assert_allclose(metrics["surface_error_tangential_mm"], 5.0, rtol=1e-4)
    for region in ("a", "b"):
        np.testing.assert_allclose(metrics[f"surface_error_tangential_mm_{region}"], 5.0, rtol=1e-4)
    np.testing.assert_allclose(np.abs(local[texels.valid][:, 0]), 4.0, rtol=1e-4)  # along t_u = +y
    assert np.isnan(local[~texels.valid]).all()


def test_a_common_offset_is_told_from_each_frames_own():
    *_, texels, frames = _square()
    common = np.where(texels.valid[..., None], np.float32([3.0, 0.0, 1.0]), np.nan)
    own = np.float32([0.0, 2.0, 0.0])
    maps = [common + own, common - own]  # the frames share (3, 0, 1) mm; each adds ±2 mm along t_v
    split = common_offset(lambda: iter(maps))
    np.testing.assert_allclose(split["common_tangential_mm"], 3.0, rtol=1e-6)
    np.testing.assert_allclose(split["common_normal_mm"], 1.0, rtol=1e-6)
    np.testing.assert_allclose(split["per_frame_tangential_mm"], 2.0, rtol=1e-6)
    np.testing.assert_allclose(split["per_frame_normal_mm"], 0.0, atol=1e-6)
    assert common_offset(lambda: iter(maps[:1])) == {}  # one frame: nothing to tell apart
    assert np.isnan(error_split(np.full((R, R, 3), np.nan, np.float32), frames)["surface_error_normal_mm"])


def test_frame_agreement_sees_each_frames_own_shift_and_not_a_common_one():
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:64, 0:64]
    plaid = np.stack([(np.sin(x / 2.0) * np.cos(y / 3.0) + 1) * 120, x * 3.0, y * 3.0], axis=-1)
    kappa = np.where((x > 4) & (x < 60), 0.9, 0.2)  # the frames see the middle only

    def frames(shifts):
        return lambda: ((np.roll(plaid, s, axis=1).astype(np.uint8), kappa) for s in shifts)

    assert frame_agreement(frames([0, 0, 0])) > 100  # identical frames agree (to rounding)
    common = frame_agreement(frames([2, 2, 2]))  # the same shift in every frame
    own = frame_agreement(frames([0, 2, -1]))  # each frame shifted its own way
    assert common > 100 and own is not None and own < 30
    noisy = [np.clip(plaid + rng.normal(0, 2, plaid.shape), 0, 255).astype(np.uint8) for _ in range(3)]
    noise = frame_agreement(lambda: ((t, kappa) for t in noisy))
    assert own is not None and noise is not None and own < noise < 50  # noise costs less than a shift
    assert frame_agreement(frames([0])) is None  # one frame has nothing to agree with
