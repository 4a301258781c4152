"""Training: the smoke preset runs and resumes exactly, a tiny model overfits a few samples, the
EMA and learning-rate schedules follow their formulas."""

import json
import os

import numpy as np
import pytest
import torch

from sphinx_lab.data.waypoint_dataset import WaypointDataset, WaypointDatasetConfig, collate
from sphinx_lab.errors import CheckpointError, ConfigError, ConfigKeyError
from sphinx_lab.train import PRESETS, cosine_lr, ema_decay, load_checkpoint, policy_from_checkpoint, preset, run


@pytest.fixture
def syn_path(synthetic_dataset):
    return synthetic_dataset  # conftest: 3 synthetic episodes of 256 points, shared by the session


def test_schedules():
    assert ema_decay(0) == 0.0
    assert ema_decay(9) == pytest.approx(1 - 10**-0.75)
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


def test_a_step_floor_lengthens_an_epoch_run_to_the_steps_run_of_that_length(syn_path, tmp_path):
    """``optim.min_steps`` only lengthens a run whose epochs give fewer steps: 1 epoch with a floor of
    8 steps trains the same 8 steps (weights and schedule) as ``optim.steps = 8``; a floor below the
    epochs' steps changes nothing."""
    kw = {"dataset": syn_path, "progress": False, "threads": 1, "log_every": 1}
    floor = run(preset("smoke", out=str(tmp_path / "f"), **kw, **{"optim.steps": None, "optim.epochs": 1, "optim.min_steps": 8}))
    fixed = run(preset("smoke", out=str(tmp_path / "s"), **kw, **{"optim.steps": 8}))
    spe = floor["steps_per_epoch"]
    assert spe < 8 and floor["steps"] == fixed["steps"] == 8
    a, b = load_checkpoint(str(tmp_path / "f")), load_checkpoint(str(tmp_path / "s"))
    for k in a["ema"]:
        torch.testing.assert_close(a["ema"][k], b["ema"][k])
    lr = lambda d: [json.loads(x)["lr"] for x in open(tmp_path / d / "log.jsonl")]  # noqa: E731
    assert lr("f") == lr("s") and lr("f")[-1] == pytest.approx(cosine_lr(7, 8, PRESETS["smoke"].optim.lr))
    low = run(preset("smoke", out=str(tmp_path / "l"), **kw, **{"optim.steps": None, "optim.epochs": 3, "optim.min_steps": 1}))
    assert low["steps"] == 3 * spe
    with pytest.raises(ConfigError, match="min_steps must be >= 1"):
        preset("smoke", dataset=syn_path, out=str(tmp_path / "x"), **{"optim.min_steps": 0})


@pytest.mark.parametrize("method", ["sphinx", "vanilla"])
def test_tiny_model_overfits_a_few_samples(syn_path, tmp_path, method):
    """The reducible loss (total minus the salient CE's entropy floor H(p)) falls >= 10x."""
    kw = {
        "dataset": syn_path,
        "policy.method": method,
        "optim.steps": 300,
        "optim.lr": 1e-3,
        "policy.dropout": 0.0,
        "data.max_episodes": 1,
        "data.alpha": 0.0,
        "data.translate": 0.0,
        "data.rgb_noise": 0.0,
        "policy.n_layer": 2,
        "policy.n_embd": 64,
        "policy.num_points": 64,
        "optim.batch_size": 8,
        "progress": False,
        "log_every": 10,
        "threads": 1,
    }
    cfg = preset("smoke", out=str(tmp_path / method), **kw)
    ds = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.0, augment=False, max_episodes=1), num_points=64)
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
    # one home each: points per cloud on the policy (its input size), the saliency radius on the data (labels)
    assert not hasattr(PRESETS["smoke"].data, "num_points") and not hasattr(PRESETS["smoke"].policy, "radius")


def test_resume_without_checkpoint_does_not_duplicate_log_lines(syn_path, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    # a run killed after logging steps 5 and 10 but before its first checkpoint
    (out / "log.jsonl").write_text("".join(json.dumps({"step": s, "loss": 9.0}) + "\n" for s in (5, 10)))
    run(preset("smoke", dataset=syn_path, out=str(out), progress=False, log_every=5, threads=1))
    steps = [json.loads(x)["step"] for x in open(out / "log.jsonl")]
    assert steps == [5, 10, 15, 20]
    assert all(json.loads(x)["loss"] != 9.0 for x in open(out / "log.jsonl"))


def test_resume_refuses_a_dataset_that_changed_and_accepts_the_same_folder_by_another_path(tmp_path, monkeypatch):
    import shutil

    from sphinx_lab.data.synthetic import synthetic_episode
    from sphinx_lab.data.writer import DatasetWriter

    data = str(tmp_path / "grow.h5")
    w = DatasetWriter(data, task="synthetic", task_spec_hash="h", backend="synthetic")
    rng = np.random.default_rng(3)
    for i in range(2):
        w.append(synthetic_episode(rng, num_points=128, seg_lens=(4, 3), seed=i))
    out = tmp_path / "run"
    kw = {"dataset": data, "progress": False, "threads": 1, "optim.steps": 6}
    assert run(preset("smoke", out=str(out), stop_after=3, **kw))["steps"] == 3
    # the same folder given as a relative path, and the dataset too: the same run, resumed
    monkeypatch.chdir(tmp_path)
    rel = {**kw, "dataset": "grow.h5"}
    r = run(preset("smoke", out="run", stop_after=1, **rel))
    assert r["resumed_from"] == 3 and r["steps"] == 4
    shutil.copy(data, tmp_path / "before.h5")
    DatasetWriter(data, task="synthetic", task_spec_hash="h", backend="synthetic").append(
        synthetic_episode(rng, num_points=128, seg_lens=(4, 3), seed=2)
    )
    with pytest.raises(CheckpointError, match="trained on other data"):
        run(preset("smoke", out="run", **rel))
    # with data.max_episodes the run only ever sees the first 2 episodes: a grown file is the same data
    out2 = tmp_path / "run2"
    kw2 = {**kw, "dataset": str(tmp_path / "before.h5"), "data.max_episodes": 2}
    run(preset("smoke", out=str(out2), stop_after=2, **kw2))
    shutil.copy(data, tmp_path / "before.h5")  # grows by one episode
    assert run(preset("smoke", out=str(out2), **kw2))["steps"] == 6


def test_bad_out_and_missing_data_leave_nothing_behind(syn_path, tmp_path):
    from sphinx_lab.errors import DatasetError

    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        run(preset("smoke", dataset=syn_path, out=str(f), progress=False))
    with pytest.raises(DatasetError):
        run(preset("smoke", dataset=str(tmp_path / "none.h5"), out=str(tmp_path / "never"), progress=False))
    assert not (tmp_path / "never").exists()


def test_a_non_finite_loss_stops_training_and_names_step_and_episodes(syn_path, tmp_path, monkeypatch):
    from sphinx_lab.errors import TrainingError
    from sphinx_lab.policies.waypoint import WaypointPolicy

    real = WaypointPolicy.loss
    calls = {"n": 0}

    def poisoned(self, batch):
        loss, terms = real(self, batch)
        calls["n"] += 1
        if calls["n"] == 3:  # the third step's batch
            terms = {**terms, "offset": terms["offset"] * float("nan")}
            loss = loss + terms["offset"]
        return loss, terms

    monkeypatch.setattr(WaypointPolicy, "loss", poisoned)
    out = tmp_path / "run"
    with pytest.raises(TrainingError, match=r"non-finite loss at step 3 \(terms \['offset'\]\) on a batch from episodes \['ep_"):
        run(preset("smoke", dataset=syn_path, out=str(out), progress=False, threads=1, ckpt_every=2))
    assert load_checkpoint(str(out))["step"] == 2  # the last good checkpoint is kept


@pytest.mark.parametrize("content", [b"", b"\x00garbage" * 50, b"PK\x03\x04truncated zip"])
def test_unreadable_checkpoints_are_checkpoint_errors(tmp_path, content):
    p = tmp_path / "ckpt.pt"
    p.write_bytes(content)
    with pytest.raises(CheckpointError, match="cannot read the checkpoint"):
        load_checkpoint(str(tmp_path))


def test_a_dataset_passed_as_checkpoint_is_a_checkpoint_error(syn_path):
    with pytest.raises(CheckpointError):
        load_checkpoint(syn_path)
    import torch as _t

    p = os.path.join(os.path.dirname(syn_path), "not_a_ckpt.pt")
    _t.save({"weights": 1}, p)
    with pytest.raises(CheckpointError, match="not a sphinx-lab checkpoint"):
        load_checkpoint(p)


def test_a_full_disk_during_a_checkpoint_leaves_no_temp_file(syn_path, tmp_path, monkeypatch):
    import errno

    import torch as _t

    out = tmp_path / "run"
    run(preset("smoke", dataset=syn_path, out=str(out), progress=False, threads=1, stop_after=4))
    before = (out / "ckpt.pt").read_bytes()
    real_save = _t.save

    def full_disk(obj, f, *a, **k):
        with open(f, "wb") as fh:
            fh.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_t, "save", full_disk)
    from sphinx_lab.errors import DiskFullError

    with pytest.raises(DiskFullError, match="No space left on device while writing it; the previous version"):
        run(preset("smoke", dataset=syn_path, out=str(out), progress=False, threads=1, stop_after=4))
    monkeypatch.setattr(_t, "save", real_save)
    assert sorted(p.name for p in out.iterdir() if "tmp" in p.name) == []
    assert (out / "ckpt.pt").read_bytes() == before  # the old checkpoint is intact


def test_a_checkpoint_from_before_a_new_config_field_resumes(syn_path, tmp_path):
    """A field added to the config since the checkpoint was written, left at its default, does not
    block resuming; the same field set to something else does."""
    from sphinx_lab.trainer import atomic_torch_save

    kw = {"dataset": syn_path, "optim.steps": 8, "progress": False, "threads": 1, "ckpt_every": 4}
    out = str(tmp_path / "old")
    run(preset("smoke", out=out, stop_after=4, **kw))
    path = os.path.join(out, "ckpt.pt")
    ck = torch.load(path, weights_only=False)
    del ck["train_config"]["data"]["color_hue"]  # as written before the field existed
    atomic_torch_save(ck, path)
    assert run(preset("smoke", out=out, **kw))["resumed_from"] == 4
    run(preset("smoke", out=str(tmp_path / "old2"), stop_after=4, **kw))
    p2 = os.path.join(tmp_path, "old2", "ckpt.pt")
    ck = torch.load(p2, weights_only=False)
    del ck["train_config"]["data"]["color_hue"]
    atomic_torch_save(ck, p2)
    with pytest.raises(CheckpointError, match="data.color_hue"):
        run(preset("smoke", out=str(tmp_path / "old2"), **{**kw, "data.color_hue": 5.0}))
