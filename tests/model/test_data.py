import json

import numpy as np
import pytest
import torch

from avh.errors import AvhError
from avh.model.data import MapsDataset, downsample, open_dataset, smooth_splits, write_dataset


def test_dataset_round_trips_through_disk(tmp_path):
    splits = smooth_splits(3, 2, resolution=8, n_joints=2)
    write_dataset(tmp_path / "ds", splits)
    back = open_dataset(tmp_path / "ds")
    assert back.train_frames == [0, 1, 2] and back.val_frames == [3, 4]
    assert (tmp_path / "ds" / "frames" / "000004" / "visibility_w.exr").is_file()
    for name in ("train", "val"):
        a, b = (
            getattr(splits, name).batch(range(len(getattr(splits, name)))),
            getattr(back, name).batch([0, 1]),
        )
        for key in ("pose", "displacement", "confidence", "visibility", "valid"):
            assert torch.equal(a[key][:2], b[key]), key
        torch.testing.assert_close(a["texture"][:2], b["texture"], atol=0.5 / 255 + 1e-6, rtol=0)
    item = back.train[1]
    assert item["texture"].dtype == torch.float32 and item["valid"].dtype == torch.bool
    assert item["pose"].shape == (2, 3) and item["confidence"].shape == (1, 8, 8)


def test_bad_datasets_raise_avh_error(tmp_path):
    with pytest.raises(AvhError, match="dataset.json"):
        open_dataset(tmp_path)
    write_dataset(tmp_path, smooth_splits(1, 1, resolution=8, n_joints=2))
    meta = json.loads((tmp_path / "dataset.json").read_text())
    (tmp_path / "frames" / "000001" / "confidence.exr").unlink()
    with pytest.raises(AvhError, match="000001/confidence.exr"):
        open_dataset(tmp_path)
    meta["resolution"] = 16
    (tmp_path / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(AvhError, match="texture.png: shape"):
        open_dataset(tmp_path)
    with pytest.raises(AvhError, match="texture has shape"):
        MapsDataset(
            np.zeros((2, 1, 3)), np.zeros((2, 3, 4, 5)), *(np.zeros((2, c, 4, 4)) for c in (3, 1, 1, 1))
        )


def test_smooth_maps_are_a_fixed_function_of_the_pose():
    a = smooth_splits(5, 5, resolution=8, n_joints=2).train
    assert not torch.equal(a.texture[0], a.texture[1]) and a.texture.std() > 0.02
    twin = smooth_splits(5, 5, resolution=8, n_joints=2).train
    assert torch.equal(twin.texture, a.texture) and torch.equal(twin.displacement, a.displacement)


def test_downsample_keeps_outliers_out_of_the_displacement():
    data = smooth_splits(2, 1, resolution=16, n_joints=2).train
    data.displacement[0, :, :2, :2] = torch.tensor([0.01, 0.02, 0.03])[:, None, None]
    data.displacement[0, 1, 0, 0] = 0.3  # an outlier in the first 2×2 block
    data.valid[0, 0, :2, :2] = True
    half = downsample(data, 8)
    assert half.resolution == 8 and half.texture.dtype == data.texture.dtype
    torch.testing.assert_close(half.displacement[0, :, 0, 0], torch.tensor([0.01, 0.02, 0.03]))
    torch.testing.assert_close(half.confidence[0, 0, 0, 0], data.confidence[0, 0, :2, :2].mean())
    assert downsample(data, 16) is data
    with pytest.raises(AvhError, match="whole-number"):
        downsample(data, 6)


def test_frames_on_disk_equal_the_in_memory_dataset(tmp_path):
    from avh.model.data import open_frames

    splits = smooth_splits(3, 2, resolution=16, n_joints=2)
    write_dataset(tmp_path / "ds", splits)
    memory = open_dataset(tmp_path / "ds")
    disk_train, disk_val = open_frames(tmp_path / "ds", resolution=8)
    assert len(disk_train) == 3 and len(disk_val) == 2 and disk_train.n_joints == 2
    small = downsample(memory.train, 8)
    for i in range(3):
        for key, value in disk_train[i].items():
            torch.testing.assert_close(value, small[i][key], atol=1e-6, rtol=0)
    assert open_frames(tmp_path / "ds")[1][0]["texture"].shape == (3, 16, 16)


def test_memory_cost_of_the_paper_dataset():
    """24 MiB a frame at 1024² with a uint8 texture: 110 frames take 2.6 GiB."""
    r = 1024
    texture, valid = np.zeros((1, 3, r, r), np.uint8), np.zeros((1, 1, r, r), bool)
    maps = np.zeros((1, 3, r, r)), np.zeros((1, 1, r, r)), np.zeros((1, 1, r, r))
    one = MapsDataset(np.zeros((1, 23, 3)), texture, *maps, valid)
    assert abs(one.nbytes / 2**20 - 24.0) < 0.01
    assert abs(110 * one.nbytes / 2**30 - 2.58) < 0.01
