import pytest

from avh.config import PRESETS, stage_config
from avh.model.network import ModelConfig


@pytest.mark.parametrize("preset", sorted(PRESETS))
def test_each_presets_network_predicts_at_its_bakes_resolution(preset):
    # A coarser network loses the baked detail in every rendered image (benchmarks/RESULTS.md).
    model = stage_config(ModelConfig, "model", preset)
    assert model.resolution == PRESETS[preset]["bake"]["resolution"]
    assert model.check_sizes() >= 2
