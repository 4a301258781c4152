"""The baselines (DP, DP3, HYDRA): their encoders, the shared diffusion head's targets and sampler
(against diffusers), their datasets (camera order, clouds, the missing-images error), the heads'
losses against hand computations, training through the registry, inference, and the checkpoint ->
``evaluate.POLICY_LOADERS`` round trip. No simulator, except the one ``sim`` test at the end."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from sphinx_lab import registry
from sphinx_lab import train_baselines as tb
from sphinx_lab.data.baseline_datasets import CloudDataset, MultiViewDataset, write_synthetic_multiview_dataset
from sphinx_lab.data.dense_dataset import DenseDatasetConfig, collate
from sphinx_lab.data.format import MODE_DENSE, DatasetError
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import ConfigError
from sphinx_lab.evaluate import POLICY_LOADERS
from sphinx_lab.policies import processor
from sphinx_lab.policies.baseline_common import DiffusionHead, DiffusionHeadConfig, encode_cloud
from sphinx_lab.policies.dp3 import DP3Encoder, DP3PolicyConfig
from sphinx_lab.policies.hydra import HydraPolicy, HydraPolicyConfig
from sphinx_lab.trainer import load_checkpoint

NAMES = ("dp", "dp3", "hydra")
OBS_FIELDS = ("points_xyz", "points_rgb", "points_count", "wrist_rgb", "ee_pos", "ee_quat", "gripper")


@pytest.fixture(scope="module")
def mv_h5(tmp_path_factory) -> str:
    """3 synthetic episodes (two 6-step waypoint segments, 10 dense steps, terminate) with 24 px
    images of cam_left and cam_right, 128 points per cloud."""
    path = str(tmp_path_factory.mktemp("baselines") / "mv.h5")
    return write_synthetic_multiview_dataset(path, episodes=3, num_points=128, seg_lens=(6, 6), dense_len=10, wrist=24, size=24)


@pytest.fixture(scope="module")
def trained(mv_h5, tmp_path_factory):
    """Each baseline's smoke preset trained 30 steps through the registry: name -> (cfg, summary)."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for name in NAMES:
        cfg = tb.preset(name, "smoke", dataset=mv_h5, out=str(root / name), progress=False, threads=1, **{"optim.steps": 30})
        out[name] = (cfg, registry.get_policy(name).train(cfg))
    return out


def _obs(path: str, episode: int = 0, step: int = 3) -> dict:
    s = HybridDataset(path).load(episode).steps
    o = {k: s[k][step] for k in OBS_FIELDS}
    o["external_rgb"] = {c: s[f"rgb_{c}"][step] for c in ("cam_left", "cam_right")}
    return o


# ----------------------------------------------------------------------------------------------
# DP3's encoder
# ----------------------------------------------------------------------------------------------


def test_dp3_encoder_is_permutation_invariant_and_max_pools():
    torch.manual_seed(0)
    enc = DP3Encoder(3, (64, 128, 256), 64)
    pts = torch.randn(2, 50, 3)
    perm = torch.randperm(50)
    torch.testing.assert_close(enc(pts), enc(pts[:, perm]), rtol=0, atol=1e-6)
    # a repeated point changes nothing (a mean-pool would change)
    torch.testing.assert_close(enc(pts), enc(torch.cat([pts, pts[:, :7]], dim=1)), rtol=0, atol=1e-6)
    # with the MLP and the projection removed, the encoder is the per-channel maximum over the points
    enc.mlp, enc.proj = torch.nn.Identity(), torch.nn.Identity()
    np.testing.assert_array_equal(enc(pts).numpy(), pts.numpy().max(axis=1))
    # the layers DP3 prescribes: Linear 3 -> 64 -> 128 -> 256, each with LayerNorm + ReLU, then Linear -> 64 + LayerNorm
    enc = DP3Encoder(3, (64, 128, 256), 64)
    kinds = [type(m).__name__ for m in enc.mlp] + [type(m).__name__ for m in enc.proj]
    assert kinds == ["Linear", "LayerNorm", "ReLU"] * 3 + ["Linear", "LayerNorm"]
    assert [m.out_features for m in enc.mlp if isinstance(m, torch.nn.Linear)] == [64, 128, 256]


def test_encode_cloud_ignores_padding_and_picks_stored_points():
    g = np.random.default_rng(0)
    xyz = g.normal(size=(300, 3)).astype(np.float32)
    rgb = g.integers(0, 255, (300, 3), dtype=np.uint8)
    padded = np.concatenate([xyz, np.full((50, 3), 99.0, np.float32)])
    a = encode_cloud(padded, np.concatenate([rgb, np.zeros((50, 3), np.uint8)]), 300, 64, use_rgb=True)
    assert a.shape == (64, 6) and np.abs(a[:, :3]).max() < 99
    rows = {tuple(r) for r in np.c_[xyz, rgb / 255.0].astype(np.float32).round(5)}
    assert all(tuple(r) in rows for r in a.round(5))  # every sampled point is a real stored point with its colour
    assert len({tuple(r) for r in a}) == 64  # farthest-point sampling: no repeats
    np.testing.assert_array_equal(encode_cloud(xyz, rgb, 300, 64, use_rgb=False), a[:, :3])


# ----------------------------------------------------------------------------------------------
# The shared diffusion head: targets and sampler
# ----------------------------------------------------------------------------------------------


class _Stub(torch.nn.Module):
    """A 'UNet' with a known output: ``0.5 x + c`` (or a fixed tensor)."""

    def __init__(self, fixed=None):
        super().__init__()
        self.fixed = fixed

    def forward(self, x, k, cond):
        return self.fixed if self.fixed is not None else 0.5 * x + 0.1


@pytest.mark.parametrize("ptype", ["sample", "epsilon"])
def test_loss_target_is_x0_for_sample_and_noise_for_epsilon(ptype):
    g = torch.Generator().manual_seed(0)
    lo, hi = -np.arange(1, 9, dtype=np.float32), np.arange(1, 9, dtype=np.float32) * 2
    head = DiffusionHead(DiffusionHeadConfig(down_dims=(16, 32), prediction_type=ptype), 4, {"action_min": lo, "action_max": hi})
    B, H = 3, 16
    action = torch.rand(B, H, 8, generator=g) * torch.from_numpy(hi - lo) + torch.from_numpy(lo)
    valid = torch.ones(B, H)
    valid[1, 10:] = 0  # sample 1 ends after 10 steps
    noise, steps = torch.randn(B, H, 8, generator=g), torch.tensor([3, 50, 99])
    out = torch.randn(B, H, 8, generator=g)
    head.unet = _Stub(out)
    loss, _ = head.loss(action, valid, torch.zeros(B, 4), noise, steps)
    # by hand: x0 = 2 (a - min) / (max - min) - 1; past the end the last valid action repeats (and is masked)
    a = action.numpy().copy()
    a[1, 10:] = a[1, 9]
    x0 = 2 * (a - lo) / (hi - lo) - 1
    target = x0 if ptype == "sample" else noise.numpy()
    err = ((out.numpy() - target) ** 2) * valid.numpy()[..., None]
    np.testing.assert_allclose(float(loss), err.sum() / (valid.sum().item() * 8), rtol=1e-5)
    if ptype == "sample":  # and a network that outputs x0 exactly has zero loss
        head.unet = _Stub(torch.from_numpy(x0.astype(np.float32)))
        assert float(head.loss(action, valid, torch.zeros(B, 4), noise, steps)[0]) < 1e-10


@pytest.mark.parametrize("ptype", ["sample", "epsilon"])
def test_ddim_sampling_matches_diffusers(ptype):
    from diffusers import DDIMScheduler

    head = DiffusionHead(DiffusionHeadConfig(down_dims=(16, 32), prediction_type=ptype), 4)
    head.unet = _Stub()
    x = head.sample(torch.zeros(2, 4), torch.Generator().manual_seed(3))
    ref = DDIMScheduler(
        num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2",
        clip_sample=True,
        prediction_type=ptype,
        set_alpha_to_one=True,
        steps_offset=0,
    )
    ref.set_timesteps(10)
    y = torch.randn((2, 16, 8), generator=torch.Generator().manual_seed(3))
    for t in ref.timesteps:
        y = ref.step(0.5 * y + 0.1, t, y, eta=0.0).prev_sample
    torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-5)


def test_configs_check_their_values():
    with pytest.raises(ConfigError, match="prediction_type"):
        DiffusionHeadConfig(prediction_type="v")
    with pytest.raises(ConfigError, match="divisible"):
        DP3PolicyConfig(down_dims=(12, 24))
    with pytest.raises(ConfigError, match="distinct"):
        HydraPolicyConfig(cameras=("wrist", "wrist"))
    assert DP3PolicyConfig().prediction_type == "sample" and HydraPolicyConfig().prediction_type == "epsilon"


# ----------------------------------------------------------------------------------------------
# Datasets
# ----------------------------------------------------------------------------------------------


def test_dp_dataset_without_external_rgb_is_a_clear_error(synthetic_dataset):
    with pytest.raises(DatasetError, match="--store-external-rgb") as e:
        MultiViewDataset(synthetic_dataset, image_size=16)
    assert "rgb_cam_left" in str(e.value) and "cam_left" in str(e.value)
    MultiViewDataset(synthetic_dataset, image_size=16, cameras=("wrist",))  # the wrist alone needs no external images


def test_multiview_samples_follow_the_camera_order_and_reuse_dense_labels(mv_h5):
    cfg = DenseDatasetConfig(augment=False)
    ds = MultiViewDataset(mv_h5, cfg, image_size=16, cameras=("cam_right", "wrist", "cam_left"), waypoint_alpha=0.5)
    from sphinx_lab.data.dense_dataset import DenseDataset

    dense = DenseDataset(mv_h5, cfg, image_size=16)
    assert len(ds) == len(dense)
    i = 17
    e, t = ds.step_of(i)
    s, d = ds[i], dense[i]
    steps = HybridDataset(mv_h5).load(e).steps
    assert s["images"].shape == (3, 3, 16, 16)
    want = [processor.resize_wrist(steps[k][t], 16) / 255.0 for k in ("rgb_cam_right", "wrist_rgb", "rgb_cam_left")]
    for v in range(3):
        np.testing.assert_allclose(s["images"][v].numpy(), want[v], atol=1e-6)
    for k in ("action", "valid", "proprio", "mode"):
        torch.testing.assert_close(s[k], d[k])
    # HYDRA's waypoint labels: the segment's target waypoint on the steps alpha keeps (t - t' <= 0.5 k)
    wp_valid = np.array([float(ds[j]["wp_valid"]) for j in range(len(ds)) if ds.step_of(j)[0] == e])
    rel = np.arange(len(steps["mode"])) - steps["segment_start"]
    np.testing.assert_array_equal(wp_valid, ((steps["mode"] == 0) & (rel <= 0.5 * steps["segment_len"])).astype(np.float32))
    np.testing.assert_allclose(s["wp_pose"].numpy(), steps["waypoint"][t, :6])
    stats = ds.normalizer_stats()
    assert stats["waypoint_min"].shape == (6,) and np.all(stats["waypoint_min"] <= stats["waypoint_max"])
    # DP: the mode column is dense everywhere
    dp = MultiViewDataset(mv_h5, cfg, image_size=16, dense_only=True)
    assert all(torch.all(dp[j]["action"][:, 7] == MODE_DENSE) for j in range(0, len(dp), 7))


def test_cloud_dataset_points_are_the_inference_encoding(mv_h5):
    ds = CloudDataset(mv_h5, DenseDatasetConfig(shift_pad=0), num_points=32, use_rgb=True)
    e, t = ds.step_of(5)
    s = HybridDataset(mv_h5).load(e).steps
    want = encode_cloud(s["points_xyz"][t], s["points_rgb"][t], s["points_count"][t], 32, True)
    np.testing.assert_array_equal(ds[5]["points"].numpy(), want)
    assert "wrist" not in ds[5] and ds[5]["points"].shape == (32, 6)
    with pytest.raises(ConfigError, match="shift_pad"):
        CloudDataset(mv_h5, DenseDatasetConfig(shift_pad=4))


# ----------------------------------------------------------------------------------------------
# HYDRA's heads against hand computations
# ----------------------------------------------------------------------------------------------


def test_hydra_mode_ce_and_waypoint_mse_bce_match_hand_computation():
    torch.manual_seed(0)
    lo, hi = np.array([-0.3, -0.3, 0.0, -1, -1, -1], np.float32), np.array([0.3, 0.3, 0.4, 1, 1, 2], np.float32)
    cfg = HydraPolicyConfig(cameras=("wrist",), **dict(tb._TINY_IMAGES, image_size=16))
    model = HydraPolicy(cfg, {"waypoint_min": lo, "waypoint_max": hi})
    B = 4
    g = torch.Generator().manual_seed(1)
    batch = {
        "images": torch.rand(B, 1, 3, 16, 16, generator=g),
        "proprio": torch.rand(B, 10, generator=g),
        "action": torch.rand(B, 16, 8, generator=g),
        "valid": torch.ones(B, 16),
        "mode": torch.tensor([0, 1, 2, 1]),
        "wp_pose": torch.rand(B, 6, generator=g) * torch.from_numpy(hi - lo) + torch.from_numpy(lo),
        "wp_gripper": torch.tensor([1.0, 0.0, 0.0, 1.0]),
        "wp_valid": torch.tensor([1.0, 0.0, 1.0, 1.0]),
    }
    with torch.no_grad():
        _, terms = model.loss(batch)
        h = model.heads(model.trunk(batch["images"], batch["proprio"]))
    logits, pose, gl = h["mode_logit"].double().numpy(), h["pose"].double().numpy(), h["gripper_logit"].double().numpy()
    m = batch["mode"].numpy()
    logp = logits - np.log(np.exp(logits).sum(1, keepdims=True))
    ce = -logp[np.arange(B), m].mean()
    w = batch["wp_valid"].numpy()
    target = 2 * (batch["wp_pose"].numpy() - lo) / (hi - lo) - 1
    mse = (((pose - target) ** 2).mean(1) * w).sum() / w.sum()
    y = batch["wp_gripper"].numpy()
    p = 1 / (1 + np.exp(-gl))
    bce = (-(y * np.log(p) + (1 - y) * np.log(1 - p)) * w).sum() / w.sum()
    np.testing.assert_allclose(float(terms["mode"]), ce, rtol=1e-5)
    np.testing.assert_allclose(float(terms["waypoint_pose"]), mse, rtol=1e-5)
    np.testing.assert_allclose(float(terms["waypoint_gripper"]), bce, rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# Training through the registry, inference, checkpoint round trip
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_smoke_training_through_the_registry_lowers_the_loss_on_a_fixed_batch(name, trained):
    cfg, res = trained[name]
    assert res["steps"] == 30 and res["policy"] == name
    b = tb.BASELINES[name]
    ds = b.make_dataset(cfg)
    ds.set_epoch(0)
    batch = collate([ds[i] for i in range(0, len(ds), max(1, len(ds) // 24))])
    B = batch["action"].shape[0]
    g = torch.Generator().manual_seed(7)
    noise, steps = torch.randn(B, 16, 8, generator=g), torch.randint(0, 100, (B,), generator=g)
    torch.manual_seed(cfg.seed)  # the trainer's initial weights
    before = b.make_model(cfg.policy, ds.normalizer_stats())
    after = b.make_model(cfg.policy, None)
    after.load_state_dict(load_checkpoint(cfg.out)["model"])
    with torch.no_grad():
        l0, l1 = float(before.loss(batch, noise, steps)[0]), float(after.loss(batch, noise, steps)[0])
    assert l1 < l0, (name, l0, l1)


@pytest.mark.parametrize("name", NAMES)
def test_checkpoint_loader_predict_round_trip(name, trained, mv_h5):
    cfg, _ = trained[name]
    ck = load_checkpoint(cfg.out)
    assert ck["policy"] == name
    path, role = POLICY_LOADERS[name]
    assert role == {"dp": "dense", "dp3": "dense", "hydra": "hybrid"}[name]
    mod, fn = path.split(":")
    policy = getattr(importlib.import_module(mod), fn)(ck, ema=True, device="cpu")
    assert not policy.training
    for k, v in policy.state_dict().items():  # the EMA weights and the normalisation buffers came back
        torch.testing.assert_close(v, ck["ema"][k])
    obs = _obs(mv_h5)
    a = policy.predict(obs, rng=np.random.default_rng(0))
    b = policy.predict(obs, rng=np.random.default_rng(0))
    c = policy.predict(obs, rng=np.random.default_rng(1))
    assert a["actions"].shape == (16, 8) and np.isfinite(a["actions"]).all()
    np.testing.assert_array_equal(a["actions"], b["actions"])
    assert not np.array_equal(a["actions"], c["actions"])
    assert policy.observation == {"dp": "cameras", "dp3": "cloud", "hydra": "cameras"}[name]
    if name == "hydra":  # both of the executor's answers in one dict
        assert a["mode"] in (0, 1, 2) and np.isclose(np.sum(a["mode_probs"]), 1.0)
        assert a["pos"].shape == (3,) and a["quat"].shape == (4,) and a["gripper"] in (0.0, 1.0)
        assert np.all(a["actions"][:, 7] == a["mode"]) and policy.needs_external_rgb
    else:  # a plain diffusion policy: always dense
        assert np.all(a["actions"][:, 7] == MODE_DENSE)
    if name != "dp3":
        del obs["external_rgb"]
        with pytest.raises(ValueError, match="cam_left"):
            policy.predict(obs)


def test_cli_and_from_cell(mv_h5, tmp_path):
    cfg = registry.get_policy("dp3").cli(["smoke", "--dataset", mv_h5, "--policy.num-points", "48", "--out", str(tmp_path)])
    assert isinstance(cfg, tb.DP3TrainConfig) and cfg.policy.num_points == 48 and cfg.optim.steps == 10
    from sphinx_lab.ablation.cell import CellConfig

    cell = CellConfig(preset="teach", seed=3)
    for name in NAMES:
        c = registry.get_policy(name).from_cell(cell)
        assert c.seed == 3 and c.optim.steps == tb.BASELINES[name].presets["teach"].optim.steps
    assert registry.get_policy("dp").from_cell(CellConfig(preset="cpu")).policy.image_size == 64  # no 'cpu' preset: teach


# ----------------------------------------------------------------------------------------------
# Closed loop on PyBullet
# ----------------------------------------------------------------------------------------------


@pytest.mark.sim
def test_dp_and_hydra_evaluate_an_episode_on_pybullet(tmp_path):
    from sphinx_lab.evaluate import EvalConfig
    from sphinx_lab.evaluate import run as evaluate
    from sphinx_lab.generate import GenerateConfig
    from sphinx_lab.generate import run as generate

    data = tmp_path / "cup_stack.h5"
    generate(
        GenerateConfig(
            task="cup_stack",
            backend="pybullet",
            episodes=2,
            out=str(data),
            store_external_rgb=True,
            num_points=256,
            progress=False,
        )
    )
    for name in ("dp", "hydra"):
        cfg = tb.preset(name, "smoke", dataset=str(data), out=str(tmp_path / name), progress=False, threads=1)
        registry.get_policy(name).train(cfg)
        s = evaluate(EvalConfig(ckpt=cfg.out, episodes=1, backend="pybullet", max_steps=60, progress=False, threads=1))
        assert s["episodes"] == 1 and s["method"] == name
        rec = json.loads(next(Path(s["results_dir"], "episodes").glob("ep_*.json")).read_text())
        assert "timeline" in rec and sum(rec["mode_steps"].values()) == rec["steps"]
        assert sum(n for _, _, n in rec["timeline"]) == rec["steps"]
        if name == "dp":  # dense-only: every step in dense mode, no waypoint decision
            assert rec["steps"] > 0 and rec["mode_steps"]["dense"] == rec["steps"] and rec["timeline"][0][0] == "dense"
            assert rec["decisions"] == 0 and rec["dense_calls"] > 0
        else:  # hybrid: it starts in waypoint mode, with a waypoint decision (a tiny model may terminate at once)
            assert rec["decisions"] >= 1 and (not rec["timeline"] or rec["timeline"][0][0] in ("waypoint", "dense"))
