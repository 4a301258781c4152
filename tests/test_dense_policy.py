"""The dense diffusion policy: its dataset (action chunks, mode labels, validity, normalisation),
its loss (masking), DDIM sampling (against diffusers), training through the shared loop (overfit,
resume, the CLI) and inference (shape, determinism, clipping). No simulator."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sphinx_lab import geometry
from sphinx_lab.data.dense_dataset import DenseDataset, DenseDatasetConfig, collate
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies.dense import DensePolicy, DensePolicyConfig, Normalizer, ddim_step
from sphinx_lab.train_dense import policy_from_checkpoint, preset, run
from sphinx_lab.trainer import load_checkpoint

H, S = 16, 32  # horizon, image side of the smoke preset
T_EP = 4 + 4 + 14 + 1  # two 4-step waypoint segments, 14 dense steps, the terminate step
TINY = {"policy.down_dims": (16, 32), "policy.step_embed_dim": 16, "policy.encoder_features": 16, "policy.encoder_width": 4}


def _episode(seed: int):
    """A synthetic episode with a dense segment and commanded orientations that differ from the
    measured ones (so the Δrotation part of the action is not zero)."""
    from sphinx_lab.data.synthetic import synthetic_episode

    ep = synthetic_episode(seed, num_points=32, seg_lens=(4, 4), dense_len=14, wrist=24)
    g = np.random.default_rng(100 + seed)
    q = ep.steps["action"][:, 3:7].astype(np.float64)
    turn = np.stack([geometry.axis_angle_to_quat(g.normal(size=3), g.uniform(0.0, 0.2)) for _ in q])
    ep.steps["action"][:, 3:7] = geometry.quat_mul(turn, q).astype(np.float32)
    return ep


@pytest.fixture(scope="module")
def dense_h5(tmp_path_factory) -> str:
    from sphinx_lab.data.writer import DatasetWriter

    path = str(tmp_path_factory.mktemp("dense") / "dense.h5")
    w = DatasetWriter(path, task="synthetic", task_spec_hash="synthetic", backend="synthetic")
    for s in range(3):
        w.append(_episode(s))
    return path


@pytest.fixture(scope="module")
def ds(dense_h5) -> DenseDataset:
    return DenseDataset(dense_h5, DenseDatasetConfig(augment=False), horizon=H, image_size=S)


def _sample_at(ds: DenseDataset, episode: int, step: int) -> dict:
    i = next(i for i in range(len(ds)) if ds.step_of(i) == (episode, step))
    return ds[i]


# ----------------------------------------------------------------------------------------------
# dataset
# ----------------------------------------------------------------------------------------------


def test_action_chunk_is_pose_delta_and_next_step_mode(dense_h5, ds):
    steps = HybridDataset(dense_h5).load(1).steps
    mode, T = steps["mode"], len(steps["mode"])
    assert T == T_EP and mode[7] == MODE_WAYPOINT and mode[8] == MODE_DENSE and mode[-1] == MODE_TERMINATE
    t = 5  # a waypoint step whose chunk crosses into the dense segment and into the terminate tail
    got = _sample_at(ds, 1, t)["action"].numpy()  # (H, 8)
    for k in range(H):
        j = min(t + k, T - 1)
        a = steps["action"][j].astype(np.float64)
        delta = geometry.pose_delta(steps["ee_pos"][j], steps["ee_quat"][j], a[:3], a[3:7])
        want_mode = MODE_TERMINATE if j >= T - 10 or j == T - 1 else int(mode[j + 1])  # next step's; last 10: terminate
        np.testing.assert_allclose(got[k, :6], delta, atol=1e-6)
        assert got[k, 6] == a[7] and got[k, 7] == want_mode, (k, got[k, 6:], a[7], want_mode)
        # the executor's inverse reaches the commanded pose from the measured one
        p, q = geometry.apply_pose_delta(steps["ee_pos"][j], steps["ee_quat"][j], got[k, :6])
        assert np.allclose(p, a[:3], atol=1e-5) and geometry.quat_angle(q, a[3:7]) < 1e-5
    assert np.abs(got[:, 3:6]).max() > 0.01  # the test sees real rotations
    assert got[2, 7] == MODE_DENSE and got[0, 7] == MODE_WAYPOINT  # step 7 (k=2) is labelled with step 8's mode
    assert _sample_at(ds, 1, 12)["mode"] == MODE_DENSE and _sample_at(ds, 1, 13)["mode"] == MODE_TERMINATE


def test_valid_mask_and_padding_at_the_episode_end(ds):
    for t, n_valid in ((T_EP - 1, 1), (T_EP - 5, 5), (T_EP - H, H), (2, H)):
        s = _sample_at(ds, 0, t)
        assert s["valid"].tolist() == [1.0] * n_valid + [0.0] * (H - n_valid)
        last = s["action"][n_valid - 1]
        assert torch.equal(s["action"][n_valid:], last.expand(H - n_valid, -1))  # padded with the last action


def test_sample_fields_and_step_selection(dense_h5, ds):
    s = ds[0]
    assert s["wrist"].shape == (3, S, S) and s["wrist"].dtype == torch.float32 and 0 <= s["wrist"].min() <= s["wrist"].max() <= 1
    assert s["proprio"].shape == (10,) and s["action"].shape == (H, 8) and s["episode"].dtype == torch.int64
    assert len(ds) == 3 * T_EP and ds.describe()["dense"] == 3 * 14  # 'all': every step
    only = DenseDataset(dense_h5, DenseDatasetConfig(waypoint_steps="none"), horizon=H, image_size=S)
    assert len(only) == 3 * 15 and sorted({only.step_of(i)[1] for i in range(len(only))}) == list(range(8, T_EP))
    near = DenseDataset(dense_h5, DenseDatasetConfig(waypoint_steps="near_dense", near_dense_window=2), horizon=H, image_size=S)
    assert sorted({near.step_of(i)[1] for i in range(len(near))}) == list(range(6, T_EP))  # steps 6, 7 are within 2 of step 8
    with pytest.raises(ConfigError):
        DenseDatasetConfig(waypoint_steps="some")


def test_random_shift_is_a_seeded_integer_shift(dense_h5):
    aug = DenseDataset(dense_h5, DenseDatasetConfig(shift_pad=3), seed=1, horizon=H, image_size=S)
    plain = DenseDataset(dense_h5, DenseDatasetConfig(augment=False), horizon=H, image_size=S)
    epoch0 = [aug[i]["wrist"] for i in range(8)]
    assert torch.equal(aug[4]["wrist"], epoch0[4])  # the same (seed, epoch, i): the same sample
    for i in range(8):  # each one is the plain image, edge-padded by 3 and cropped at an integer offset
        padded = torch.nn.functional.pad(plain[i]["wrist"][None], (3, 3, 3, 3), mode="replicate")[0]
        assert any(torch.equal(epoch0[i], padded[:, dy : dy + S, dx : dx + S]) for dy in range(7) for dx in range(7))
    assert not all(torch.equal(epoch0[i], plain[i]["wrist"]) for i in range(8))
    aug.set_epoch(1)
    assert not all(torch.equal(aug[i]["wrist"], epoch0[i]) for i in range(8))


def test_normalizer_round_trip_and_range(ds):
    st = ds.normalizer_stats()
    norm = Normalizer(8, st["action_min"], st["action_max"])
    acts = torch.from_numpy(np.concatenate(ds._actions))  # every step's label (T, 8)
    y = norm.normalize(acts)
    lo, hi = st["action_min"], st["action_max"]
    span = hi - lo >= 1e-4
    want = np.where(span, 2 * (acts.numpy() - lo) / np.where(span, hi - lo, 1) - 1, 0.0)  # constant dims -> 0
    np.testing.assert_allclose(y.numpy(), want, atol=1e-5)
    assert y.min() >= -1 - 1e-6 and y.max() <= 1 + 1e-6
    np.testing.assert_allclose(norm.unnormalize(y).numpy(), acts.numpy(), atol=1e-6)
    assert y[:, 7].unique().tolist() == [-1.0, 0.0, 1.0]  # the modes 0, 1, 2
    const = Normalizer(2, [0.0, 5.0], [1.0, 5.0])  # a constant dimension maps to 0 and back
    x = torch.tensor([[0.25, 5.0]])
    assert const.normalize(x).tolist() == [[-0.5, 0.0]] and torch.equal(const.unnormalize(const.normalize(x)), x)
    off = DenseDataset(ds.path, DenseDatasetConfig(normalize_actions=False), horizon=H, image_size=S).normalizer_stats()
    assert off["action_min"].tolist() == [-1.0] * 8 and off["proprio_min"].tolist() == st["proprio_min"].tolist()


# ----------------------------------------------------------------------------------------------
# model: loss, DDIM
# ----------------------------------------------------------------------------------------------


def _tiny_policy(ds, seed: int = 0) -> DensePolicy:
    torch.manual_seed(seed)
    cfg = preset("smoke", **TINY).policy
    return DensePolicy(cfg, ds.normalizer_stats())


@pytest.fixture
def no_grad():
    """The test body runs without autograd."""
    with torch.no_grad():
        yield


def test_loss_is_the_masked_noise_mse(ds, no_grad):
    from diffusers import DDPMScheduler

    m = _tiny_policy(ds)
    batch = collate([_sample_at(ds, 2, t) for t in (0, 9, T_EP - 6, T_EP - 1)])  # the last two cross the end
    g = torch.Generator().manual_seed(0)
    noise, k = torch.randn(4, H, 8, generator=g), torch.tensor([3, 50, 97, 20])
    loss, terms = m.loss(batch, noise, k)
    # the same by hand: normalise, noise with sqrt(ᾱ) x0 + sqrt(1 - ᾱ) ε, mean squared error on valid steps only
    abar = DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2").alphas_cumprod[k][:, None, None]
    x0 = m.action_norm.normalize(batch["action"])
    pred = m.unet(abar.sqrt() * x0 + (1 - abar).sqrt() * noise, k, m.condition(batch["wrist"], batch["proprio"]))
    v = batch["valid"].bool()
    assert v.sum() == 16 + 14 + 6 + 1
    assert torch.isfinite(loss) and abs(float(loss) - float(((pred - noise)[v] ** 2).mean())) < 1e-5
    assert abs(float(terms["eps_mode"]) - float(((pred - noise)[v][:, 7] ** 2).mean())) < 1e-5
    # whatever the batch holds past the episode's end leaves the loss unchanged; a valid step does not
    bad = {**batch, "action": batch["action"].clone()}
    bad["action"][~v] = 123.0
    assert float(m.loss(bad, noise, k)[0]) == float(loss)
    bad["action"][3, 0, 0] += 0.05
    assert float(m.loss(bad, noise, k)[0]) != float(loss)


@pytest.mark.parametrize("clip", [True, False])
def test_ddim_step_equals_diffusers(clip):
    from diffusers import DDIMScheduler

    sch = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=clip, set_alpha_to_one=True)
    sch.set_timesteps(10)
    g = torch.Generator().manual_seed(1)
    for k in sch.timesteps.tolist():
        x, eps = 2.0 * torch.randn(2, H, 8, generator=g), torch.randn(2, H, 8, generator=g)
        want = sch.step(eps, k, x).prev_sample
        a_prev = float(sch.alphas_cumprod[k - 10]) if k >= 10 else 1.0
        got = ddim_step(x, eps, float(sch.alphas_cumprod[k]), a_prev, clip)
        torch.testing.assert_close(got, want, atol=1e-5, rtol=1e-5)


# ----------------------------------------------------------------------------------------------
# training through the shared loop
# ----------------------------------------------------------------------------------------------


def test_overfits_one_batch(ds):
    """200 AdamW steps on one fixed batch cut the noise-prediction loss (on fixed draws) by 3x."""
    torch.manual_seed(0)
    m = DensePolicy(preset("smoke").policy, ds.normalizer_stats())
    batch = collate([ds[i] for i in range(0, len(ds), len(ds) // 16)][:16])
    g = torch.Generator().manual_seed(1)
    draws = [(torch.randn(16, H, 8, generator=g), torch.randint(0, 100, (16,), generator=g)) for _ in range(8)]

    def held_out():
        with torch.no_grad():
            return float(np.mean([float(m.loss(batch, n, k)[0]) for n, k in draws]))

    before = held_out()
    opt = torch.optim.AdamW(m.parameters(), lr=2e-3, weight_decay=1e-6)
    for _ in range(200):
        loss, _ = m.loss(batch)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 5.0)
        opt.step()
    after = held_out()
    assert after < before / 3, (before, after)


def test_cli_smoke_run_and_resume_equals_uninterrupted(dense_h5, tmp_path, capsys):
    from sphinx_lab.cli import main

    a = str(tmp_path / "a")
    assert main(["train", "dense", "smoke", "--dataset", dense_h5, "--out", a, "--no-progress", "--threads", "1"]) == 0
    assert '"policy": "dense"' in capsys.readouterr().out
    ck = load_checkpoint(a)
    assert ck["policy"] == "dense" and ck["step"] == 10 and ck["train_config"]["optim"]["optimizer"] == "adamw"
    b = str(tmp_path / "b")
    cfg = preset("smoke", dataset=dense_h5, out=b, progress=False, threads=1)
    cfg.stop_after = 4
    assert run(cfg)["steps"] == 4
    cfg.stop_after = None
    assert run(cfg)["resumed_from"] == 4
    cb = load_checkpoint(b)
    for part in ("model", "ema"):
        for name, w in ck[part].items():
            assert torch.equal(w, cb[part][name]), (part, name)


# ----------------------------------------------------------------------------------------------
# inference
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trained(dense_h5, tmp_path_factory) -> DensePolicy:
    out = str(tmp_path_factory.mktemp("dense_run"))
    run(preset("smoke", dataset=dense_h5, out=out, progress=False, threads=1, **{"optim.steps": 3}))
    return policy_from_checkpoint(load_checkpoint(out))


def _obs(dense_h5, step: int = 9):
    from sphinx_lab.sim.base import Observation

    s = HybridDataset(dense_h5).load(0).steps
    return Observation(
        points_xyz=np.zeros((0, 3), np.float32),
        points_rgb=np.zeros((0, 3), np.uint8),
        points_count=0,
        wrist_rgb=s["wrist_rgb"][step],
        ee_pos=s["ee_pos"][step],
        ee_quat=s["ee_quat"][step],
        gripper=float(s["gripper"][step]),
    )


def test_predict_shape_determinism_and_clipping(trained, ds, dense_h5):
    obs = _obs(dense_h5)
    p1, p2 = trained.predict(obs, np.random.default_rng(7)), trained.predict(obs, np.random.default_rng(7))
    p3 = trained.predict(obs, np.random.default_rng(8))
    assert p1["actions"].shape == (H, 8) and p1["mode"].shape == (H,) and p1["actions"].dtype == np.float64
    assert np.array_equal(p1["actions"], p2["actions"]) and not np.array_equal(p1["actions"], p3["actions"])
    xn = p1["actions_normalized"]
    assert np.abs(xn).max() <= 1.0 + 1e-6  # the last DDIM step (ᾱ_prev = 1) returns the clipped clean chunk
    st = ds.normalizer_stats()  # restored from the checkpoint's buffers: the same un-normalisation
    span = st["action_max"] - st["action_min"]
    want = np.where(span >= 1e-4, st["action_min"] + (xn + 1) / 2 * span, xn + st["action_min"])
    np.testing.assert_allclose(p1["actions"], want, atol=1e-5)
    assert np.array_equal(p1["mode"], p1["actions"][:, 7])
    assert not trained.training


def test_predict_loop_equals_diffusers_sampling(trained, dense_h5):
    """predict's DDIM loop (our step) gives the chunk that diffusers' DDIMScheduler.step gives."""
    from diffusers import DDIMScheduler

    from sphinx_lab.policies import processor

    obs = _obs(dense_h5, 15)
    got = trained.predict(obs, np.random.default_rng(3))["actions_normalized"]
    enc = processor.encode_dense_observation(obs.wrist_rgb, obs.ee_pos, obs.ee_quat, obs.gripper, trained.cfg.image_size)
    with torch.no_grad():
        cond = trained.condition(torch.from_numpy(enc["wrist"])[None], torch.from_numpy(enc["proprio"])[None])
        gen = torch.Generator().manual_seed(int(np.random.default_rng(3).integers(0, 2**63 - 1)))
        x = torch.randn((1, H, 8), generator=gen)
        sch = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, set_alpha_to_one=True)
        sch.set_timesteps(10)
        for k in sch.timesteps:
            x = sch.step(trained.unet(x, k.reshape(1), cond), k, x).prev_sample
    np.testing.assert_allclose(got, x[0].double().numpy(), atol=1e-5)


def test_config_checks_and_registry():
    import json

    from sphinx_lab import registry
    from sphinx_lab.config import from_dict, to_dict
    from sphinx_lab.train_dense import DenseTrainConfig, cli_config

    with pytest.raises(ConfigError):
        DensePolicyConfig(horizon=10)  # not divisible by 4 (two downsamplings)
    with pytest.raises(ConfigError):
        DensePolicyConfig(down_dims=(30, 60))  # not divisible by the 8 groups
    entry = registry.get_policy("dense")
    assert sorted(entry.presets) == ["paper", "smoke", "teach"]
    cfg = cli_config(["teach", "--policy.down-dims", "32", "64", "128", "--optim.steps", "7"])
    assert cfg.policy.down_dims == (32, 64, 128) and cfg.optim.steps == 7 and cfg.policy.image_size == 64
    paper = entry.presets["paper"]
    assert (paper.optim.lr, paper.optim.weight_decay, paper.optim.warmup_steps, paper.optim.grad_clip) == (1e-4, 1e-6, 500, 5.0)
    assert paper.optim.optimizer == "adamw" and paper.optim.batch_size == 64 and paper.data.shift_pad == 6
    assert not any(p.bf16 for p in entry.presets.values())
    for name, p in entry.presets.items():  # the configs survive JSON (config.json, the checkpoint's policy_config)
        assert from_dict(DenseTrainConfig, json.loads(json.dumps(to_dict(p)))) == p, name
