import pytest
import torch

from avh.errors import AvhError
from avh.model.network import AVHNet, count_parameters, encode_pose

# Table 1 of the paper (n_joints 23, 1024² maps): fc, latent, printed params, exact count of our reading.
TABLE1 = [
    (16, 512, "4.8 M", 4_846_054),
    (16, 2048, "73.8 M", 73_790_086),
    (32, 1024, "19.5 M", 19_515_014),
    (64, 128, "877 K", 876_902),
    (64, 512, "6.8 M", 6_795_398),
    (128, 256, "5.4 M", 5_416_326),
]


def _printed(n: int) -> str:
    return f"{n / 1e6:.1f} M" if n >= 1e6 else f"{n / 1e3:.0f} K"


@pytest.mark.parametrize(("fc", "latent", "printed", "exact"), TABLE1)
def test_parameter_counts_match_table1(fc, latent, printed, exact):
    with torch.device("meta"):  # no memory for the weights
        model = AVHNet(n_joints=23, fc=fc, latent=latent, resolution=1024, hidden=256)
    assert count_parameters(model) == exact
    assert _printed(count_parameters(model)) == printed


def test_encoding_is_sin_then_cos_of_every_angle():
    pose = torch.tensor([[[0.0, torch.pi / 2, torch.pi]]])
    enc = encode_pose(pose)
    torch.testing.assert_close(enc, torch.tensor([[0.0, 1.0, 0.0, 1.0, 0.0, -1.0]]), atol=1e-6, rtol=0)
    # continuity at ±π
    pi = torch.full((1, 1, 3), torch.pi)
    torch.testing.assert_close(encode_pose(pi), encode_pose(-pi), atol=1e-6, rtol=0)


@pytest.mark.parametrize("upsample", ["transpose", "bilinear"])
def test_shapes_and_ranges(upsample):
    torch.manual_seed(0)
    model = AVHNet(n_joints=5, fc=4, latent=16, resolution=16, hidden=8, upsample=upsample)
    texture, displacement = model(torch.randn(3, 5, 3) * 3)
    assert texture.shape == displacement.shape == (3, 3, 16, 16)
    assert texture.min() >= 0 and texture.max() <= 1
    assert displacement.abs().max() <= 0.05
    assert texture.std() > 0 and displacement.std() > 0


def test_decoders_share_the_cuboid_but_not_weights():
    model = AVHNet(n_joints=2, fc=4, latent=8, resolution=8, hidden=4)
    texture_params = {id(p) for p in model.texture.parameters()}
    assert texture_params.isdisjoint({id(p) for p in model.displacement.parameters()})
    assert model.features.shape == (8, 4, 4)
    # no convolution at the cuboid's own resolution: the first layer of each decoder upsamples
    assert isinstance(model.texture[0], torch.nn.ConvTranspose2d)


@pytest.mark.parametrize(("fc", "latent", "resolution"), [(16, 64, 24), (16, 6, 64), (32, 64, 32)])
def test_bad_sizes_raise_avh_error(fc, latent, resolution):
    with pytest.raises(AvhError):
        AVHNet(fc=fc, latent=latent, resolution=resolution)


def test_a_mean_base_network_offsets_its_base_where_it_was_observed():
    torch.manual_seed(0)
    plain = AVHNet(n_joints=2, fc=4, latent=16, resolution=16, hidden=8)
    model = AVHNet(n_joints=2, fc=4, latent=16, resolution=16, hidden=8, base="mean")
    assert count_parameters(model) == count_parameters(plain)
    texture = torch.rand(3, 16, 16)
    displacement = (torch.rand(3, 16, 16) - 0.5) * 0.02
    observed = torch.ones(1, 16, 16, dtype=torch.bool)
    observed[:, :4] = False
    model.set_base(texture, displacement, observed)
    out_texture, out_displacement = model.eval()(torch.randn(4, 2, 3))
    torch.testing.assert_close(out_texture, texture.expand(4, -1, -1, -1))  # zero offsets at the start
    torch.testing.assert_close(out_displacement, displacement.expand(4, -1, -1, -1))
    extra = set(model.state_dict()) - set(plain.state_dict())
    assert extra == {"texture_base", "displacement_base", "observed"}
    with pytest.raises(AvhError, match="base='mean'"):
        plain.set_base(texture, displacement, observed)
    with torch.no_grad():  # offsets move the maps within the base ± 0.5 and ± 5 cm, texture clamped to [0, 1]
        model.texture[-2].bias.fill_(10.0)
        model.displacement[-2].bias.fill_(-10.0)
    out_texture, out_displacement = model(torch.randn(1, 2, 3))
    torch.testing.assert_close(out_texture[0], torch.where(observed, (texture + 0.5).clamp(max=1), texture))
    torch.testing.assert_close(out_displacement[0], torch.where(observed, displacement - 0.05, displacement))


def test_a_local_pose_cell_sees_only_its_joints():
    torch.manual_seed(0)
    model = AVHNet(n_joints=3, fc=2, latent=8, resolution=8, hidden=8, pose="local")
    plain = AVHNet(n_joints=3, fc=2, latent=8, resolution=8, hidden=8)
    assert count_parameters(model) == count_parameters(plain)
    mask = torch.tensor([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])  # cells row-major
    model.set_pose_mask(mask)
    pose = torch.randn(2, 3, 3)
    moved = pose.clone()
    moved[:, 2] += 0.5  # only joint 2 moves: cells 0 and 1 must not see it, cells 2 and 3 must
    before, after = model.cuboid(pose).flatten(2), model.cuboid(moved).flatten(2)
    torch.testing.assert_close(before[..., :2], after[..., :2], rtol=0, atol=0)
    assert (before[..., 2:] - after[..., 2:]).abs().amax(dim=(0, 1)).min() > 1e-4
    # a cell that sees every joint is the global network's cell
    plain.load_state_dict({k: v for k, v in model.state_dict().items() if k != "pose_features"})
    torch.testing.assert_close(model.cuboid(pose)[..., 1, 1], plain.cuboid(pose)[..., 1, 1])
    with pytest.raises(AvhError, match="expected"):
        model.set_pose_mask(torch.ones(3, 3))
    with pytest.raises(AvhError, match="pose='local'"):
        plain.set_pose_mask(mask)
