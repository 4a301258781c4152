"""The waypoint losses against independent numpy computations (paper eqs. 2-3, appendix A); the soft
salient target (eq. 1) is tested in test_waypoint_dataset.py."""

import numpy as np
import pytest
import torch

from sphinx_lab.data.waypoint_dataset import soft_salient_target_np  # the labels the losses are trained against
from sphinx_lab.policies import losses


def _rand(seed=0, B=3, N=50):
    g = np.random.default_rng(seed)
    xyz = g.uniform(-0.1, 0.1, size=(B, N, 3))
    click = xyz[:, 0] + g.normal(0, 0.01, size=(B, 3))
    return xyz, click


def test_salient_loss_is_cross_entropy_with_mask():
    g = np.random.default_rng(1)
    logits = g.normal(size=(4, 30))
    tgt = g.uniform(size=(4, 30))
    tgt /= tgt.sum(1, keepdims=True)
    logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    per = -(tgt * logp).sum(1)
    got = losses.salient_loss(torch.tensor(logits), torch.tensor(tgt))
    assert float(got) == pytest.approx(per.mean(), rel=1e-6)
    valid = torch.tensor([1.0, 0.0, 1.0, 0.0])
    got = losses.salient_loss(torch.tensor(logits), torch.tensor(tgt), valid)
    assert float(got) == pytest.approx(per[[0, 2]].mean(), rel=1e-6)
    assert float(losses.salient_loss(torch.tensor(logits), torch.tensor(tgt), torch.zeros(4))) == 0.0


def test_offset_loss_soft_and_paper_mask():
    xyz, click = _rand(2, B=2, N=40)
    wp = click + np.array([0.0, 0.0, 0.1])
    tgt = soft_salient_target_np(xyz, click, 0.05)
    g = np.random.default_rng(3)
    pred = g.normal(0, 0.05, size=xyz.shape)
    e = ((pred - (xyz - wp[:, None])) ** 2).sum(-1)  # (B, N) squared error summed over xyz
    soft_ref = np.mean([(tgt[b] * e[b]).sum() / tgt[b].sum() for b in range(2)])
    mask_ref = np.mean([e[b][tgt[b] > 0].mean() for b in range(2)])  # paper eq. 3
    args = (torch.tensor(pred), torch.tensor(xyz), torch.tensor(wp), torch.tensor(tgt))
    assert float(losses.offset_loss(*args)) == pytest.approx(soft_ref, rel=1e-6)
    assert float(losses.offset_loss(*args, weighting="mask")) == pytest.approx(mask_ref, rel=1e-6)
    assert soft_ref != pytest.approx(mask_ref, rel=1e-3)
    # the exact offsets (point - waypoint) give zero loss, and point - offset recovers the waypoint
    exact = torch.tensor(xyz - wp[:, None])
    assert float(losses.offset_loss(exact, *args[1:])) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="weighting"):
        losses.offset_loss(*args, weighting="bogus")


@pytest.mark.parametrize("weighting", ["soft", "mask"])
def test_offset_loss_empty_mask_and_tiny_weights(weighting):
    """Issue 15, item 11: an empty mask gives 0 (finite, zero gradient), and tiny positive labels
    are divided exactly (the old clamp of the weight sum to 1e-12 shrank a 1e-13 row's loss 10x)."""
    xyz = torch.zeros(3, 2, 3, dtype=torch.float64)
    wp = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 2.0]], dtype=torch.float64)
    tgt = torch.tensor([[0.0, 0.0], [1e-13, 0.0], [0.5, 0.5]], dtype=torch.float64)
    pred = torch.zeros(3, 2, 3, dtype=torch.float64, requires_grad=True)
    loss = losses.offset_loss(pred, xyz, wp, tgt, weighting=weighting)
    assert float(loss) == pytest.approx((0.0 + 1.0 + 4.0) / 3, rel=1e-9)
    loss.backward()
    assert torch.isfinite(pred.grad).all() and float(pred.grad[0].abs().sum()) == 0.0
    only_empty = losses.offset_loss(
        torch.zeros(1, 2, 3), torch.zeros(1, 2, 3), torch.ones(1, 3), torch.zeros(1, 2), weighting=weighting
    )
    assert float(only_empty) == 0.0


def test_rotation_position_gripper_mode():
    g = np.random.default_rng(4)
    a, b = g.normal(size=(5, 3)), g.normal(size=(5, 3))
    assert float(losses.rotation_loss(torch.tensor(a), torch.tensor(b))) == pytest.approx(((a - b) ** 2).mean(), rel=1e-6)
    assert float(losses.position_loss(torch.tensor(a), torch.tensor(b))) == pytest.approx(((a - b) ** 2).mean(), rel=1e-6)
    logit = g.normal(size=6)
    gt = np.array([1, 0, 1, 1, 0, 0], float)
    p = 1 / (1 + np.exp(-logit))
    bce = -(gt * np.log(p) + (1 - gt) * np.log(1 - p)).mean()
    assert float(losses.gripper_loss(torch.tensor(logit), torch.tensor(gt))) == pytest.approx(bce, rel=1e-6)
    ml = g.normal(size=(6, 3))
    y = np.array([0, 1, 2, 2, 0, 1])
    nll = -np.mean([ml[i, y[i]] - np.log(np.exp(ml[i]).sum()) for i in range(6)])
    assert float(losses.mode_loss(torch.tensor(ml), torch.tensor(y))) == pytest.approx(nll, rel=1e-6)
