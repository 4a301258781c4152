"""The step-profile benchmark's FLOP counts, against torch's own FlopCounterMode."""

import torch
from torch.utils.flop_counter import FlopCounterMode

from benchmarks.bench_step_profile import attention_flops, category, counted_matmul_flops, linear_flops
from sphinx_lab.policies.waypoint import WaypointPolicy, WaypointPolicyConfig


def _batch(B, N, g):
    return dict(
        xyz=torch.randn(B, N, 3, generator=g),
        rgb=torch.rand(B, N, 3, generator=g),
        proprio=torch.randn(B, 7, generator=g),
        salient_target=torch.softmax(torch.randn(B, N, generator=g), -1),
        target_pos=torch.randn(B, 3, generator=g),
        target_euler=torch.randn(B, 3, generator=g),
        target_gripper=torch.ones(B),
        mode=torch.zeros(B, dtype=torch.long),
        valid=torch.ones(B),
    )


def test_linear_flops_match_torchs_count():
    B, N, D, L = 4, 60, 32, 2
    model = WaypointPolicy(WaypointPolicyConfig(n_layer=L, n_embd=D, n_head=2, num_points=N, attn_dropout=0.0))
    counted = counted_matmul_flops(model, _batch(B, N, torch.Generator().manual_seed(0)))
    # the formula leaves out the point / proprio embeddings and the heads, a few per cent here
    assert 0.93 * counted <= linear_flops(B, N, D, L) <= counted


def test_attention_flops_match_the_explicit_products():
    B, N, D, L, H = 3, 40, 32, 1, 4
    T = N + WaypointPolicy.N_EXTRA
    q, k, v = (torch.randn(B, H, T, D // H, requires_grad=True) for _ in range(3))
    with FlopCounterMode(display=False) as fc:
        y = torch.softmax(q @ k.transpose(-2, -1), -1) @ v  # the same two products, unfused
        y.sum().backward()
    assert fc.get_total_flops() == attention_flops(B, N, D, L)


def test_categories():
    assert category("aten::_scaled_dot_product_flash_attention_for_cpu") == "attention (SDPA)"
    assert category("aten::addmm") == "matrix products (linear layers)"
    assert category("aten::bernoulli_") == "dropout masks"
    assert category("aten::gelu_backward") == "GELU"
    assert category("aten::add_") == "other"
