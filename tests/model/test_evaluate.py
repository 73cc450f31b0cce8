import math
from pathlib import Path

import pytest
import torch

from avh.body.motion import MotionOptions
from avh.model.data import MapsDataset, smooth_splits
from avh.model.evaluate import (
    EvaluateConfig,
    compare,
    evaluate,
    farthest_text,
    markdown_table,
    mean_maps,
    nearest_frame,
    novel_motion_record,
)
from avh.model.network import ModelConfig
from avh.model.train import load_model, train


def test_trained_model_beats_both_baselines_on_held_out_poses(tmp_path, tiny_config):
    data = smooth_splits(48, 8, resolution=16, n_joints=3)
    model_config = ModelConfig(fc=4, latent=32, resolution=16, hidden=32, n_joints=3)
    train(data.train, data.val, model_config, tiny_config(epochs=40, batch_size=8, lr=0.005), tmp_path)
    metrics = compare(load_model(tmp_path / "best.pt"), data.train, data.val)
    model, mean, nearest = metrics["model"], metrics["mean_maps"], metrics["nearest_frame"]
    for baseline in (mean, nearest):
        assert model["loss"] < baseline["loss"]
        assert model["psnr_db"] > baseline["psnr_db"] + 1
        assert model["displacement_mm"] < baseline["displacement_mm"]
    assert "| model |" in markdown_table(metrics)


def test_metrics_of_a_known_error():
    data = smooth_splits(2, 1, resolution=8, n_joints=2).train
    data.displacement.clamp_(-0.05, 0.05)
    batch = data.batch([0, 1])
    offset = torch.tensor([0.003, 0.004, 0.0])[None, :, None, None]  # 5 mm everywhere

    def predict(pose):
        return (batch["texture"] + 0.1).clamp(max=10), batch["displacement"] + offset

    m = evaluate(predict, data)
    assert math.isclose(m["psnr_db"], 20.0, abs_tol=1e-3)  # MSE 0.01
    assert math.isclose(m["displacement_mm"], 5.0, rel_tol=1e-4)


def test_baselines():
    g = torch.Generator().manual_seed(0)
    pose = torch.tensor([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]]])
    maps = torch.rand(2, 3, 2, 2, generator=g)
    ones = torch.ones(2, 1, 2, 2)
    disp = maps * 0.01
    disp[1, 0, 0, 0] = 0.5  # an outlier: left out of the mean
    train_data = MapsDataset(pose, maps, disp, ones, ones, ones.bool())
    texture, displacement = nearest_frame(train_data)(torch.tensor([[[0.9, 0.1, 0.0]]]))
    assert torch.equal(texture[0], maps[1]) and torch.equal(displacement[0], disp[1])
    texture, displacement = mean_maps(train_data)(pose)
    torch.testing.assert_close(texture[1], maps.mean(0))
    expected = disp.mean(0)
    expected[:, 0, 0] = disp[0, :, 0, 0]  # the outlier texel of frame 1 counts in no axis
    torch.testing.assert_close(displacement[0], expected)


def test_subset_keeps_the_frames_asked_for_in_their_order():
    pose = torch.zeros(3, 1, 3)
    pose[:, 0, 0] = torch.tensor([0.0, 0.1, 0.3])
    ones = torch.ones(3, 1, 2, 2)
    maps = torch.rand(3, 3, 2, 2)
    data = MapsDataset(pose, maps, maps * 0.01, ones, ones, ones.bool())
    assert data.subset([2, 0]).pose[:, 0, 0].tolist() == pytest.approx([0.3, 0.0])
    torch.testing.assert_close(data.subset([2, 0]).texture, maps[[2, 0]])


def test_farthest_text_names_the_joints_with_their_counts():
    text = farthest_text({"poses": 3, "joints": {"b": 2, "c": 1}})
    assert text == "; the joint farthest from the training poses' bends of it: b (2), c (1)"
    assert farthest_text({"poses": 3}) == ""


def test_the_novel_motions_record_holds_absolute_paths(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    options = MotionOptions(world_up="z", joint_map=Path("map.json"))
    record = novel_motion_record(
        EvaluateConfig(Path("run"), novel_motion=Path("clip.bvh"), motion_options=options)
    )
    assert record["motion"] == str(tmp_path / "clip.bvh")  # the report reads them again, from anywhere
    assert record["motion_options"] == {
        "world_up": "z",
        "world_front": None,
        "person_id": None,
        "joint_map": tmp_path / "map.json",
    }
