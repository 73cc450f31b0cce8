import json
import sys

import pytest
import torch
from typer.testing import CliRunner

from avh.body import load_body
from avh.cli import app, main
from avh.model.data import smooth_splits, write_dataset
from avh.model.locality import pose_mask
from avh.model.network import feature_mask
from avh.model.train import load_model


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    write_dataset(root, smooth_splits(8, 2, resolution=16, n_joints=3))
    return root


@pytest.fixture(scope="module")
def anny_dataset(tmp_path_factory):
    """Maps of anny's 23 pose joints, whose index names the body (as a baked dataset's does)."""
    root = tmp_path_factory.mktemp("anny_ds")
    write_dataset(root, smooth_splits(4, 2, resolution=16, n_joints=23))
    index = json.loads((root / "dataset.json").read_text())
    (root / "dataset.json").write_text(json.dumps(index | {"body_model": "anny"}))
    return root


def _avh(*args):
    result = CliRunner().invoke(app, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return result.output


def test_train_resume_evaluate_export(tmp_path, dataset):
    run = tmp_path / "run"
    common = ("--device", "cpu", "--no-compile")
    out = _avh(
        "train", dataset, "--out", run, "--epochs", "2", "--fc", 4, "--latent", 16, "--resolution", 8, *common
    )
    assert "2 epochs" in out
    config = json.loads((run / "config.json").read_text())
    assert config["model"]["resolution"] == 8 and config["model"]["n_joints"] == 3  # from the dataset
    assert "3 epochs" in _avh("train", dataset, "--out", run, "--epochs", "3", "--resume", *common)
    table = _avh("evaluate", run)
    assert "| nearest_frame |" in table and "| mean_maps |" in table
    metrics = json.loads((run / "metrics.json").read_text())
    assert set(metrics["metrics"]) == {"model", "nearest_frame", "mean_maps"} and metrics["frames"] == [8, 9]
    _avh("export-onnx", run, "--out", tmp_path / "m.onnx")
    assert (tmp_path / "m.onnx").stat().st_size > 0


def test_bad_dataset_is_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["avh", "train", str(tmp_path), "--out", str(tmp_path / "run")])
    with pytest.raises(SystemExit) as exit_info:
        main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("avh: error:") and "dataset.json: file not found" in err and "\n" not in err


def test_train_with_local_pose_conditioning(tmp_path, anny_dataset, dataset):
    sizes = ("--fc", 4, "--latent", 16, "--resolution", 8, "--device", "cpu", "--no-compile", "--epochs", 1)
    run = tmp_path / "run"
    _avh("train", anny_dataset, "--out", run, "--pose", "local", "--pose-rings", 1, *sizes)
    model = load_model(run / "best.pt")
    expected = feature_mask(torch.from_numpy(pose_mask(load_body("anny"), 4, 1)))
    assert model.pose == "local" and torch.equal(model.pose_features, expected)
    assert 0 < expected.mean() < 1
    args = ["train", dataset, "--out", tmp_path / "bad", "--pose", "local", *sizes]
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 2 and "dataset.json: names no body model" in result.output
