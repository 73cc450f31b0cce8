import numpy as np
import pytest

from avh.bake.frame import BakeConfig
from avh.bake.stage import bake_capture
from avh.capture.layout import read_capture, read_shape
from avh.model.data import read_frame
from avh.model.truth import held_out_frames, truth_dataset


def test_held_out_frames_keep_their_distance_from_training():
    assert held_out_frames(range(20), [5, 12], gap=2, limit=100) == [0, 1, 2, 8, 9, 15, 16, 17, 18, 19]
    assert held_out_frames(range(20), [5, 12], gap=2, limit=3) == [0, 9, 19]
    assert held_out_frames(range(5), [], gap=2, limit=10) == [0, 1, 2, 3, 4]


def test_true_maps_agree_with_a_bake_from_the_true_fits(tiny_capture, tmp_path):
    capture, _ = tiny_capture
    info = read_capture(capture)
    frames = [f for f in info.frames if f not in info.broken_frames][:2]
    bake_capture(capture, tmp_path, BakeConfig(resolution=64), frames=frames, true_fits=True)
    true_shape = read_shape(capture / "ground_truth" / "fits" / "shape.json")
    for shape, (low, high) in ((true_shape, (0.0, 1.0)), (None, (2.0, 20.0))):
        truth = truth_dataset(capture, frames, 64, shape=shape)
        assert len(truth) == 2 and truth.resolution == 64 and truth.valid.float().mean() > 0.4
        for i, frame in enumerate(frames):
            baked = read_frame(tmp_path / "frames" / f"{frame:06d}", 64)
            confident = (baked["valid"] & (baked["confidence"] >= 0.5) & truth.valid[i].numpy())[0]
            mm = np.linalg.norm(baked["displacement"] - truth.displacement[i].numpy(), axis=0)[confident]
            tex = (baked["texture"].astype(np.float32) / 255 - truth.texture[i].numpy())[:, confident]
            assert -10 * np.log10(np.mean(tex**2)) > 24.0  # the bake's own error at 64²
            # the true shape: the bake's own error; the fitted shape (the avatar's body): its offset too
            assert low < np.mean(mm) * 1000 < high


def test_truth_needs_a_synthetic_capture(tiny_capture, tmp_path):
    import dataclasses

    from avh.errors import AvhError

    real = dataclasses.replace(read_capture(tiny_capture[0]), has_ground_truth=False)
    with pytest.raises(AvhError, match="no ground truth"):
        truth_dataset(real, [0], 16)
