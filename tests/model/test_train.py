import csv

import pytest
import torch

from avh.errors import AvhError
from avh.model.data import smooth_splits
from avh.model.evaluate import compare
from avh.model.network import ModelConfig
from avh.model.train import TrainConfig, load_checkpoint, load_model, runtime, train


def test_tiny_model_overfits_a_few_frames(tmp_path, tiny_config):
    data = smooth_splits(4, 2, resolution=16, n_joints=3)
    model_config = ModelConfig(fc=4, latent=32, resolution=16, hidden=32, n_joints=3)
    result = train(data.train, data.train, model_config, tiny_config(epochs=150, lr=0.01), tmp_path / "run")
    rows = list(csv.DictReader((tmp_path / "run" / "log.csv").open()))
    assert len(rows) == 150 and result.epochs == 150
    assert float(rows[-1]["loss"]) < 0.02 * float(rows[0]["loss"])
    metrics = compare(load_model(tmp_path / "run" / "best.pt"), data.train, data.train)
    assert metrics["model"]["psnr_db"] > metrics["mean_maps"]["psnr_db"] + 10


def test_a_mean_base_model_starts_from_the_training_maps_mean(tmp_path, tiny_splits, tiny_config):
    from avh.model.data import average_maps

    model_config = ModelConfig(fc=4, latent=16, resolution=16, hidden=16, n_joints=3, base="mean")
    train(tiny_splits.train, tiny_splits.val, model_config, tiny_config(epochs=1), tmp_path / "run")
    model = load_model(tmp_path / "run" / "best.pt")
    mean = average_maps(tiny_splits.train)
    torch.testing.assert_close(model.texture_base, mean.texture)
    torch.testing.assert_close(model.displacement_base, mean.displacement)
    assert torch.equal(model.observed.bool(), mean.observed) and 0.2 < mean.observed.float().mean() < 1


def test_resume_continues_exactly(tmp_path, tiny_splits, tiny_model, tiny_config):
    config = tiny_config(epochs=4)
    full = train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "full")
    train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(epochs=2), tmp_path / "part")
    resumed = train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "part", resume=True)
    assert resumed.epochs == 4 and resumed.final_val_loss == full.final_val_loss
    a, b = (
        load_checkpoint(tmp_path / r / "checkpoints" / "last.pt", torch.device("cpu"))
        for r in ("full", "part")
    )
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert a["scheduler"] == b["scheduler"] and a["log"][:2] != [] and len(b["log"]) == 4
    assert [r["loss"] for r in a["log"]] == [r["loss"] for r in b["log"]]
    assert len(list(csv.DictReader((tmp_path / "part" / "log.csv").open()))) == 4


def test_run_folder_holds_best_model_log_and_guards(tmp_path, tiny_splits, tiny_model, tiny_config):
    run = tmp_path / "run"
    result = train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(tensorboard=True), run)
    rows = list(csv.DictReader((run / "log.csv").open()))
    best = min(rows, key=lambda r: float(r["val_loss"]))
    assert result.best_epoch == int(best["epoch"])
    ckpt = load_checkpoint(run / "best.pt", torch.device("cpu"))
    assert ckpt["epoch"] == result.best_epoch and ckpt["val_loss"] == pytest.approx(float(best["val_loss"]))
    assert [float(r["lr"]) for r in rows] == pytest.approx([0.00131 * 0.99**i for i in range(3)])
    assert any((run / "tensorboard").iterdir())
    model = load_model(run / "best.pt")
    assert not model.training and model.latent == tiny_model.latent
    with pytest.raises(AvhError, match="--resume"):
        train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(), run)
    other = ModelConfig(**{**tiny_model.__dict__, "latent": 32})
    with pytest.raises(AvhError, match=r"made with other settings \(model.latent: 16 → 32\)"):
        train(tiny_splits.train, tiny_splits.val, other, tiny_config(), run, resume=True)


def test_bad_checkpoint_raises_avh_error(tmp_path):
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(AvhError, match="x.pt"):
        load_model(tmp_path / "x.pt")


def test_autocast_and_compile_apply_only_on_cuda():
    config = TrainConfig(compile=True)
    cpu = runtime(config, torch.device("cpu"))
    assert cpu.channels_last and not (cpu.autocast or cpu.compile)
    cuda = runtime(config, torch.device("cuda", 0))
    assert cuda.autocast and cuda.channels_last and cuda.compile
    assert not runtime(TrainConfig(mixed_precision=False), torch.device("cuda")).autocast


def test_killed_run_resumes_from_its_last_checkpoint_exactly(
    tmp_path, tiny_splits, tiny_model, tiny_config, monkeypatch
):
    import avh.model.train as train_module

    config = tiny_config(epochs=5, checkpoint_every=2)
    full = train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "full")
    write_log = train_module._write_log

    def killed_after_epoch_3(path, rows):
        write_log(path, rows)
        if len(rows) == 3:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_write_log", killed_after_epoch_3)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "killed")
    assert load_checkpoint(tmp_path / "killed" / "checkpoints" / "last.pt", torch.device("cpu"))["epoch"] == 2
    monkeypatch.setattr(train_module, "_write_log", write_log)
    resumed = train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "killed", resume=True)
    assert resumed.final_val_loss == full.final_val_loss and resumed.best_epoch == full.best_epoch
    a, b = (
        load_checkpoint(tmp_path / r / "best.pt", torch.device("cpu"))["model"] for r in ("full", "killed")
    )
    assert all(torch.equal(v, b[k]) for k, v in a.items())


class _ItemsOnly(torch.utils.data.Dataset):
    """Any Dataset of dicts (not a MapsDataset): goes through a DataLoader."""

    def __init__(self, data):
        self.data = data

    def __len__(self):
        return len(self.data)

    def __getitem__(self, index):
        return self.data[index]


def test_any_dataset_of_dicts_trains_like_the_in_memory_one(tmp_path, tiny_splits, tiny_model, tiny_config):
    config = tiny_config(epochs=2)
    direct = train(tiny_splits.train, tiny_splits.val, tiny_model, config, tmp_path / "a")
    loaded = train(
        _ItemsOnly(tiny_splits.train), _ItemsOnly(tiny_splits.val), tiny_model, config, tmp_path / "b"
    )
    assert loaded.final_val_loss == pytest.approx(direct.final_val_loss, rel=1e-6)


def test_a_loss_that_is_not_finite_stops_training_naming_the_epoch(
    tmp_path, tiny_splits, tiny_model, tiny_config, monkeypatch
):
    import avh.model.train as train_module

    epoch = train_module._train_epoch
    calls = []

    def diverges_in_epoch_2(*args):
        calls.append(1)
        sums = epoch(*args)
        return sums * float("nan") if len(calls) == 2 else sums

    monkeypatch.setattr(train_module, "_train_epoch", diverges_in_epoch_2)
    run = tmp_path / "run"
    with pytest.raises(AvhError, match=r"run: the loss is not finite in epoch 2 .* kept as of epoch 1"):
        train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(epochs=3, checkpoint_every=1), run)
    assert len(list(csv.DictReader((run / "log.csv").open()))) == 1
    assert load_checkpoint(run / "checkpoints" / "last.pt", torch.device("cpu"))["epoch"] == 1
    assert load_checkpoint(run / "best.pt", torch.device("cpu"))["epoch"] == 0


def test_data_that_is_not_finite_is_refused_before_training(tmp_path, tiny_splits, tiny_model, tiny_config):
    from avh.model.data import MapsDataset

    data = tiny_splits.train
    displacement = data.displacement.clone()
    displacement[2, 0, 3, 3] = float("inf")
    bad = MapsDataset(data.pose, data.texture, displacement, data.confidence, data.visibility, data.valid)
    with pytest.raises(AvhError, match="training frames hold NaN or infinite values: displacement of item 2"):
        train(bad, tiny_splits.val, tiny_model, tiny_config(), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_a_skinned_model_starts_from_the_mean_in_its_texels_frames(tmp_path, tiny_splits, tiny_config):
    from functools import partial

    from avh.model.data import average_maps
    from avh.model.frames import texel_frames
    from avh.storage import read_json

    weights = torch.rand(4, 16, 16)
    skinning = (weights / weights.sum(0), torch.tensor([-1, 0, 1, 0]))  # a chain of two, a second child
    model_config = ModelConfig(
        fc=4, latent=16, resolution=16, hidden=16, n_joints=3, base="mean", displacement_frame="skinned"
    )
    with pytest.raises(AvhError, match="needs the skinning"):
        train(tiny_splits.train, tiny_splits.val, model_config, tiny_config(epochs=1), tmp_path / "none")
    train(
        tiny_splits.train,
        tiny_splits.val,
        model_config,
        tiny_config(epochs=1),
        tmp_path / "run",
        skinning=skinning,
    )
    model = load_model(tmp_path / "run" / "best.pt")
    frames = partial(texel_frames, weights=skinning[0], parents=[-1, 0, 1, 0])
    skinned, root = average_maps(tiny_splits.train, frames), average_maps(tiny_splits.train)
    torch.testing.assert_close(model.displacement_base, skinned.displacement)
    assert (skinned.displacement - root.displacement).abs().max() > 1e-4  # another frame, another mean
    torch.testing.assert_close(model.skinning, skinning[0])
    settings = read_json(tmp_path / "run" / "settings.json")["settings"]
    assert settings["model"]["displacement_frame"] == "skinned"
    train(
        tiny_splits.train,
        tiny_splits.val,
        ModelConfig(fc=4, latent=16, resolution=16, hidden=16, n_joints=3),
        tiny_config(epochs=1),
        tmp_path / "root",
    )
    assert (
        "displacement_frame" not in read_json(tmp_path / "root" / "settings.json")["settings"]["model"]
    )  # older runs resume


def test_resume_needs_a_checkpoint_and_force_starts_over(tmp_path, tiny_splits, tiny_model, tiny_config):
    run = tmp_path / "run"
    with pytest.raises(AvhError, match=r"--resume, but the run has no checkpoint"):
        train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(), run, resume=True)
    train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(epochs=2), run)
    (run / "checkpoints" / "last.pt").unlink()  # a run whose checkpoints were deleted is not retrained
    with pytest.raises(AvhError, match=r"no checkpoint"):
        train(tiny_splits.train, tiny_splits.val, tiny_model, tiny_config(epochs=3), run, resume=True)
    assert len(list(csv.DictReader((run / "log.csv").open()))) == 2  # its log kept
    other = ModelConfig(**{**tiny_model.__dict__, "latent": 32})
    result = train(tiny_splits.train, tiny_splits.val, other, tiny_config(epochs=1), run, force=True)
    assert result.epochs == 1 and len(list(csv.DictReader((run / "log.csv").open()))) == 1
