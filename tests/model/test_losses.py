import torch

from avh.model.losses import avh_loss, displacement_weight, masked_mse


def _batch(b=2, r=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    batch = {
        "texture": torch.rand(b, 3, r, r, generator=g),
        "displacement": (torch.rand(b, 3, r, r, generator=g) - 0.5) * 0.06,
        "confidence": torch.rand(b, 1, r, r, generator=g),
        "visibility": torch.rand(b, 1, r, r, generator=g),
        "valid": torch.rand(b, 1, r, r, generator=g) > 0.3,
    }
    pred_t = torch.rand(b, 3, r, r, generator=g)
    pred_d = (torch.rand(b, 3, r, r, generator=g) - 0.5) * 0.1
    return batch, pred_t, pred_d


def test_masked_mse_is_the_weighted_mean():
    pred = torch.tensor([[[[1.0, 2.0]]]])
    target = torch.zeros(1, 1, 1, 2)
    weight = torch.tensor([[[[3.0, 1.0]]]])
    assert torch.isclose(masked_mse(pred, target, weight), torch.tensor((3 * 1 + 1 * 4) / 4))


def test_masked_texels_do_not_influence_the_loss():
    batch, pred_t, pred_d = _batch()
    # Texels that no loss sees: invalid ones, κ = 0 for the texture, w = 0 or outliers for the displacement.
    batch["confidence"][0, 0, 1, 1] = 0.0
    batch["visibility"][1, 0, 2, 2] = 0.0
    before = avh_loss(pred_t, pred_d, batch)
    hidden_tex = ~batch["valid"] | (batch["confidence"] == 0)
    outlier = (batch["displacement"].abs() > 0.05).any(1, True)
    hidden_disp = ~batch["valid"] | (batch["visibility"] == 0) | outlier
    assert hidden_tex.any() and hidden_disp.any()
    changed = {k: v.clone() for k, v in batch.items()}
    changed["texture"] = torch.where(hidden_tex, torch.full_like(pred_t, float("nan")), batch["texture"])
    changed["displacement"] = torch.where(hidden_disp, torch.full_like(pred_d, 7.0), batch["displacement"])
    pred_t2 = torch.where(hidden_tex, torch.full_like(pred_t, 0.123), pred_t)
    pred_d2 = torch.where(hidden_disp, torch.full_like(pred_d, -3.0), pred_d)
    after = avh_loss(pred_t2, pred_d2, changed)
    for key in ("texture", "displacement", "total"):
        assert torch.equal(before[key], after[key]), key
    # ...while a visible texel does change it.
    visible = (~hidden_tex).nonzero()[0]
    pred_t2[tuple(visible)] += 0.5
    assert avh_loss(pred_t2, pred_d2, changed)["texture"] != before["texture"]


def test_outliers_beyond_5cm_in_any_axis_are_excluded():
    target = torch.zeros(1, 3, 1, 3)
    target[0, 2, 0, 1] = 0.051  # z too far
    target[0, 0, 0, 2] = -0.049  # within
    weight = displacement_weight(torch.ones(1, 1, 1, 3), torch.ones(1, 1, 1, 3, dtype=torch.bool), target)
    assert weight.flatten().tolist() == [1.0, 0.0, 1.0]


def test_total_is_the_sum_and_batch_loss_is_the_mean_over_frames():
    batch, pred_t, pred_d = _batch(b=4)
    loss = avh_loss(pred_t, pred_d, batch)
    assert torch.isclose(loss["total"], loss["texture"] + loss["displacement"])
    halves = [
        avh_loss(pred_t[s], pred_d[s], {k: v[s] for k, v in batch.items()})["total"]
        for s in (slice(0, 2), slice(2, 4))
    ]
    assert torch.isclose(loss["total"], (halves[0] + halves[1]) / 2)
