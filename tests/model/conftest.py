import pytest
import torch

from avh.model.data import smooth_splits
from avh.model.network import ModelConfig
from avh.model.train import TrainConfig


@pytest.fixture(scope="session")
def tiny_model() -> ModelConfig:
    return ModelConfig(fc=4, latent=16, resolution=16, hidden=16, n_joints=3)


@pytest.fixture(scope="session")
def tiny_config():
    """Factory of small, quiet CPU training configs."""

    def make(**overrides) -> TrainConfig:
        values = {"epochs": 3, "batch_size": 4, "progress": False, "tensorboard": False, "device": "cpu"}
        return TrainConfig(**{**values, **overrides})

    return make


@pytest.fixture(scope="session")
def tiny_splits():
    return smooth_splits(12, 4, resolution=16, n_joints=3)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
