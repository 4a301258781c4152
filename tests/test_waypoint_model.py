"""The waypoint transformer: shapes per variant, set semantics, read-out rules, inference."""

import numpy as np
import pytest
import torch

from sphinx_lab import geometry
from sphinx_lab.policies import processor
from sphinx_lab.policies.waypoint import METHODS, WaypointPolicy, WaypointPolicyConfig, argmax_readout, prob_readout, topk_readout

TINY = dict(n_layer=2, n_embd=32, n_head=4, num_points=48, dropout=0.0, attn_dropout=0.0)


def _batch(B=3, N=48, seed=0):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(B, N, 3, generator=g) * 0.2
    t = torch.softmax(torch.randn(B, N, generator=g), 1)
    return {
        "xyz": xyz,
        "rgb": torch.rand(B, N, 3, generator=g),
        "proprio": torch.randn(B, 7, generator=g),
        "salient_target": t,
        "target_pos": torch.rand(B, 3, generator=g),
        "target_euler": torch.randn(B, 3, generator=g),
        "target_gripper": torch.tensor([1.0, 0.0, 1.0])[:B],
        "mode": torch.tensor([0, 2, 1])[:B],
        "valid": torch.ones(B),
    }


@pytest.mark.parametrize(
    "method,terms",
    [
        ("sphinx", {"salient", "offset", "rotation", "gripper", "mode"}),
        ("vanilla", {"position", "rotation", "gripper", "mode"}),
        ("vanilla_auxsp", {"salient", "position", "rotation", "gripper", "mode"}),
    ],
)
def test_shapes_and_loss_terms_per_method(method, terms):
    torch.manual_seed(0)
    m = WaypointPolicy(WaypointPolicyConfig(method=method, **TINY))
    b = _batch()
    out = m(b["xyz"], b["rgb"], b["proprio"])
    assert out["euler"].shape == (3, 3) and out["gripper_logit"].shape == (3,) and out["mode_logit"].shape == (3, 3)
    if method != "sphinx":
        assert out["translation"].shape == (3, 3)
    else:
        assert "translation" not in out
    if method != "vanilla":
        assert out["salient_logit"].shape == (3, 48) and out["offset"].shape == (3, 48, 3)
    total, got = m.loss(b)
    assert set(got) == terms
    assert float(total.detach()) == pytest.approx(sum(float(v.detach()) for v in got.values()), rel=1e-6)  # unweighted sum
    total.backward()
    assert all(p.grad is not None for n, p in m.named_parameters() if "blocks" in n)


def test_points_are_a_set_no_positional_embedding():
    torch.manual_seed(1)
    m = WaypointPolicy(WaypointPolicyConfig(**TINY)).eval()
    b = _batch(B=1)
    perm = torch.randperm(48)
    a = m(b["xyz"], b["rgb"], b["proprio"])
    p = m(b["xyz"][:, perm], b["rgb"][:, perm], b["proprio"])
    torch.testing.assert_close(p["salient_logit"], a["salient_logit"][:, perm], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(p["euler"], a["euler"], atol=1e-5, rtol=1e-5)  # pooled tokens are order-invariant


def test_readouts_against_manual():
    g = np.random.default_rng(0)
    xyz, logits, off = g.normal(size=(20, 3)), g.normal(size=20), g.normal(size=(20, 3)) * 0.1
    top = np.argsort(-logits)[:3]
    np.testing.assert_allclose(topk_readout(xyz, logits, off, 3), (xyz[top] - off[top]).mean(0), atol=1e-12)
    i = int(np.argmax(logits))
    np.testing.assert_allclose(argmax_readout(xyz, logits, off), xyz[i] - off[i], atol=1e-12)
    p = np.exp(logits) / np.exp(logits).sum()
    np.testing.assert_allclose(prob_readout(xyz, logits, off), (p[:, None] * (xyz - off)).sum(0), atol=1e-12)
    t = topk_readout(torch.tensor(xyz), torch.tensor(logits), torch.tensor(off), 3)  # torch in -> torch out
    assert isinstance(t, torch.Tensor) and np.allclose(t.numpy(), (xyz[top] - off[top]).mean(0))
    assert topk_readout(xyz, logits, off, 100).shape == (3,)  # k clipped to N


def _obs(seed=0, M=300):
    g = np.random.default_rng(seed)
    return {
        "points_xyz": g.uniform(-0.2, 0.2, size=(M + 20, 3)).astype(np.float32),
        "points_rgb": g.integers(0, 255, size=(M + 20, 3)).astype(np.uint8),
        "points_count": M,
        "ee_pos": np.array([0.0, 0.0, 0.3]),
        "ee_quat": geometry.top_down_quat(0.3),
        "gripper": 1.0,
    }


@pytest.mark.parametrize("method", sorted(METHODS))
def test_predict_outputs(method):
    torch.manual_seed(2)
    m = WaypointPolicy(WaypointPolicyConfig(method=method, **TINY))
    obs = _obs()
    out = m.predict(obs, rng=np.random.default_rng(0))
    assert out["pos"].shape == (3,) and np.isfinite(out["pos"]).all()
    assert out["quat"].shape == (4,) and abs(np.linalg.norm(out["quat"]) - 1) < 1e-9
    assert out["gripper"] in (0.0, 1.0) and out["mode"] in (0, 1, 2)
    assert out["points_idx"].shape == (3, 48) and out["points_idx"].max() < 300  # padding beyond count unused
    assert abs(out["mode_probs"].sum() - 1) < 1e-9
    if method != "vanilla":
        assert out["salient_idx"].shape == (9,)  # top-3 in each of 3 FPS passes
        np.testing.assert_allclose(out["salient_xyz"], obs["points_xyz"][out["salient_idx"]])
        np.testing.assert_allclose(out["salient_mean"], obs["points_xyz"][out["salient_idx"]].mean(0), atol=1e-12)
    assert m.training  # predict restores the training flag


def test_predict_sphinx_position_is_mean_over_passes_of_topk():
    torch.manual_seed(3)
    m = WaypointPolicy(WaypointPolicyConfig(**TINY)).eval()
    obs = _obs(1)
    out = m.predict(obs, rng=np.random.default_rng(5))
    idx = out["points_idx"]  # (P, N)
    xyz = torch.tensor(obs["points_xyz"][idx])
    rgb = torch.tensor(obs["points_rgb"][idx].astype(np.float32) / 255)
    prop = torch.tensor(np.r_[obs["ee_pos"], geometry.tool_euler(obs["ee_quat"]), 1.0], dtype=torch.float32)[None].expand(3, -1)
    with torch.no_grad():
        pr = m(xyz, rgb, prop)
    ref = np.mean(
        [
            topk_readout(xyz[p].double().numpy(), pr["salient_logit"][p].double().numpy(), pr["offset"][p].double().numpy(), 3)
            for p in range(3)
        ],
        axis=0,
    )
    np.testing.assert_allclose(out["pos"], ref, atol=1e-6)
    # rotation: sign-aligned quaternion mean of the 3 passes (each pass's quaternion may flip sign)
    qs = np.stack([geometry.tool_euler_to_quat(e) for e in pr["euler"].double().numpy()])
    qs[1] *= -1
    assert geometry.quat_angle(out["quat"], geometry.quat_average(qs)) < 1e-6


def test_processor_tensor_interface():
    obs = _obs(2)
    o = processor.read_observation(obs)  # cut to points_count
    assert o["points_xyz"].shape == (300, 3) and o["points_xyz"].dtype == np.float32 and o["points_rgb"].dtype == np.uint8
    idx = np.stack([geometry.fps(o["points_xyz"], 48, rng=np.random.default_rng(p)) for p in range(3)])  # (P, N)
    enc = processor.encode_observation(**o, idx=idx)
    assert enc["xyz"].shape == (3, 48, 3) and enc["rgb"].shape == (3, 48, 3) and enc["proprio"].shape == (processor.PROPRIO_DIM,)
    assert all(v.dtype == np.float32 for v in enc.values())
    np.testing.assert_array_equal(enc["xyz"], obs["points_xyz"][idx])
    np.testing.assert_allclose(enc["rgb"], obs["points_rgb"][idx] / 255.0, atol=1e-7)
    np.testing.assert_allclose(enc["proprio"], np.r_[obs["ee_pos"], geometry.tool_euler(obs["ee_quat"]), 1.0], atol=1e-6)
    t = processor.to_model_inputs(enc)
    assert t["xyz"].shape == (3, 48, 3) and t["rgb"].shape == (3, 48, 3) and t["proprio"].shape == (3, 7)
    one = processor.to_model_inputs(processor.encode_observation(**o, idx=idx[0]))  # one sample: B = 1
    assert one["xyz"].shape == (1, 48, 3) and one["proprio"].shape == (1, 7)
    assert one["xyz"].shape[-1] + one["rgb"].shape[-1] == processor.POINT_DIM


def test_predict_encodes_with_the_processor(monkeypatch):
    calls = []
    real = processor.encode_observation

    def spy(*a, **kw):
        calls.append(kw["idx"])
        return real(*a, **kw)

    monkeypatch.setattr(processor, "encode_observation", spy)
    m = WaypointPolicy(WaypointPolicyConfig(**TINY))
    out = m.predict(_obs(), rng=np.random.default_rng(0))
    assert len(calls) == 1 and np.array_equal(calls[0], out["points_idx"])


def test_bad_config_errors():
    from sphinx_lab.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown method"):
        WaypointPolicyConfig(method="bogus")
    with pytest.raises(ConfigError, match="divisible"):
        WaypointPolicyConfig(n_embd=30, n_head=4)
    with pytest.raises(ConfigError, match="selection"):
        WaypointPolicyConfig(selection="median")
    m = WaypointPolicy(WaypointPolicyConfig(**TINY))
    obs = _obs()
    obs["points_count"] = 0
    with pytest.raises(ValueError, match="empty point cloud"):
        m.predict(obs)
