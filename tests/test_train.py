"""Training: the smoke preset runs and resumes exactly, a tiny model overfits a few samples, the
EMA and learning-rate schedules follow their formulas."""
import json
import math
import os

import numpy as np
import pytest
import torch

from sphinx_lab.data.waypoint_dataset import WaypointDataset, WaypointDatasetConfig, collate, write_synthetic_dataset
from sphinx_lab.errors import CheckpointError, ConfigError, ConfigKeyError
from sphinx_lab.train import (PRESETS, cosine_lr, ema_decay, load_checkpoint, policy_from_checkpoint, preset, run)


@pytest.fixture(scope="module")
def syn_path(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("tr") / "syn.h5"), episodes=3, num_points=256)


def test_schedules():
    assert ema_decay(0) == 0.0
    assert ema_decay(9) == pytest.approx(1 - 10 ** -0.75)
    assert ema_decay(10**9) == 0.9999
    assert cosine_lr(0, 100, 1e-4) == pytest.approx(1e-4)
    assert cosine_lr(50, 100, 1e-4) == pytest.approx(0.5e-4)
    assert cosine_lr(100, 100, 1e-4) == pytest.approx(0.0, abs=1e-20)


def test_smoke_trains_logs_and_checkpoints(syn_path, tmp_path):
    out = str(tmp_path / "run")
    res = run(preset("smoke", dataset=syn_path, out=out, progress=False, log_every=5, threads=1))
    assert res["steps"] == PRESETS["smoke"].optim.steps and res["final"]["loss"] > 0
    lines = [json.loads(x) for x in open(os.path.join(out, "log.jsonl"))]
    assert [x["step"] for x in lines] == [5, 10, 15, 20]
    assert {"salient", "offset", "rotation", "gripper", "mode", "loss", "lr"} <= set(lines[0])
    ck = load_checkpoint(out)
    assert ck["step"] == 20 and ck["task"] == "synthetic" and ck["code_version"].startswith("0.")
    assert ck["train_config"]["policy"]["n_layer"] == ck["policy_config"]["n_layer"] == PRESETS["smoke"].policy.n_layer
    pol = policy_from_checkpoint(ck)
    assert not pol.training
    # EMA differs from the raw weights (it averages them)
    raw = ck["model"]["point_embed.weight"]
    assert not torch.allclose(raw, ck["ema"]["point_embed.weight"])
    # a finished run returns at once
    again = run(preset("smoke", dataset=syn_path, out=out, progress=False, log_every=5, threads=1))
    assert again["resumed_from"] == 20 and again["steps"] == 20
    with pytest.raises(CheckpointError, match=r"different config \(differs in \['policy.method'\]\)"):
        run(preset("smoke", dataset=syn_path, out=out, progress=False, **{"policy.method": "vanilla"}))


def test_interrupted_run_resumes_to_the_same_weights(syn_path, tmp_path):
    kw = {"dataset": syn_path, "optim.steps": 12, "progress": False, "threads": 1, "log_every": 2, "ckpt_every": 4}
    run(preset("smoke", out=str(tmp_path / "a"), **kw))
    r1 = run(preset("smoke", out=str(tmp_path / "b"), stop_after=6, **kw))  # "interrupted" after 6 steps
    assert r1["steps"] == 6 and load_checkpoint(str(tmp_path / "b"))["step"] == 6
    r2 = run(preset("smoke", out=str(tmp_path / "b"), **kw))
    assert r2["resumed_from"] == 6 and r2["steps"] == 12
    a, b = load_checkpoint(str(tmp_path / "a")), load_checkpoint(str(tmp_path / "b"))
    for k in a["ema"]:
        torch.testing.assert_close(a["ema"][k], b["ema"][k], atol=1e-6, rtol=1e-5)
    steps = [json.loads(x)["step"] for x in open(tmp_path / "b" / "log.jsonl")]
    assert steps == [2, 4, 6, 8, 10, 12]


@pytest.mark.parametrize("method", ["sphinx", "vanilla"])
def test_tiny_model_overfits_a_few_samples(syn_path, tmp_path, method):
    """The reducible loss (total minus the salient CE's entropy floor H(p)) falls >= 10x."""
    kw = {"dataset": syn_path, "policy.method": method, "optim.steps": 300, "optim.lr": 1e-3, "policy.dropout": 0.0,
          "data.max_episodes": 1, "data.alpha": 0.0, "data.translate": 0.0, "data.rgb_noise": 0.0, "policy.n_layer": 2,
          "policy.n_embd": 64, "policy.num_points": 64, "optim.batch_size": 8, "progress": False, "log_every": 10, "threads": 1}
    cfg = preset("smoke", out=str(tmp_path / method), **kw)
    ds = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.0, num_points=64, augment=False, max_episodes=1))
    batch = collate([ds[i] for i in range(len(ds))])
    t = batch["salient_target"][batch["valid"] > 0]
    floor = float(-(t * torch.log(t.clamp(min=1e-12))).sum(1).mean()) if method == "sphinx" else 0.0
    torch.manual_seed(0)

    def reducible(model):
        model.eval()
        with torch.no_grad():
            loss, _ = model.loss(batch)
        return float(loss) - floor

    from sphinx_lab.policies.waypoint import WaypointPolicy

    before = reducible(WaypointPolicy(cfg.policy))
    run(cfg)
    ck = load_checkpoint(str(tmp_path / method))
    m = WaypointPolicy(cfg.policy)
    m.load_state_dict(ck["model"])
    after = reducible(m)
    assert after > -1e-4
    assert before / max(after, 1e-9) >= 10, (before, after)


def test_presets_are_config_instances_and_overrides_are_checked():
    t = preset("teach", **{"policy.n_layer": 4})
    assert t.policy.n_layer == 4 and PRESETS["teach"].policy.n_layer == 3  # a copy: the preset is untouched
    assert t.optim.steps == 1000 and PRESETS["paper"].optim.epochs == 2000 and PRESETS["paper"].optim.steps is None
    with pytest.raises(ConfigKeyError, match="did you mean 'n_layer'"):
        preset("teach", **{"policy.n_layers": 4})
    with pytest.raises(ConfigError, match="divisible"):  # the nested config's own checks run again
        preset("teach", **{"policy.n_head": 3})
    with pytest.raises(ConfigError, match="unknown preset"):
        preset("huge")
    # one home each: the dataset's points per cloud are the policy's
    assert preset("smoke").dataset_config().num_points == PRESETS["smoke"].policy.num_points
