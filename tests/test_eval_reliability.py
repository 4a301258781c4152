"""`sphinx-lab eval` reliability (issue 15): per-episode results keyed by the eval config and the
checkpoint's weights (item 4), and one clean error path for bad input (item 8, the eval part).

The keying tests run the real :func:`sphinx_lab.evaluate.run` with the simulator and the rollout
replaced by fakes that echo what they were given (fast, no rendering); the bad-input tests run the
command line in a subprocess, as a user would."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from sphinx_lab import evaluate
from sphinx_lab.errors import BackendError, CheckpointError, ConfigError
from sphinx_lab.evaluate import KEY_FILE, EvalConfig

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------
# a tiny real checkpoint (an untrained policy in the layout `sphinx-lab train` writes)
# ----------------------------------------------------------------------------------------------


def _make_ckpt(path: Path, task: str = "can", seed: int = 0) -> Path:
    from sphinx_lab.config import to_dict
    from sphinx_lab.policies.waypoint import WaypointPolicy, WaypointPolicyConfig

    torch.manual_seed(seed)
    pcfg = WaypointPolicyConfig(n_layer=1, n_embd=32, n_head=2, num_points=64, dropout=0.0, attn_dropout=0.0)
    m = WaypointPolicy(pcfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(
        {
            "model": m.state_dict(),
            "ema": m.state_dict(),
            "optimizer": {},
            "step": 1,
            "total_steps": 1,
            "policy_config": to_dict(pcfg),
            "task": task,
            "controller": {},
            "code_version": "test",
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def ckpt_file(tmp_path_factory) -> Path:
    return _make_ckpt(tmp_path_factory.mktemp("good") / "run" / "ckpt.pt")


@pytest.fixture
def run_dir(tmp_path) -> Path:
    _make_ckpt(tmp_path / "run" / "ckpt.pt")
    return tmp_path / "run"


# ----------------------------------------------------------------------------------------------
# item 4: results keyed by the eval config and the checkpoint
# ----------------------------------------------------------------------------------------------


class FakeSim:
    def __init__(self, spec):
        self.spec = spec

    def close(self):
        pass


@pytest.fixture
def fake_sim(monkeypatch):
    """Replace the simulator and the rollout; the records echo the task, speed and decision cap."""
    calls = []

    def make_sim(backend, spec, sim_cfg):
        return FakeSim(spec)

    def rollout(sim, policy, ctl_cfg, seed, max_steps, max_decisions, rng, frames=None, keep_obs=False):
        calls.append(seed)
        return {
            "seed": int(seed),
            "success": seed % 2 == 0,
            "steps": 3,
            "decisions": 1,
            "renders": 1,
            "reason": "success" if seed % 2 == 0 else "step_cap",
            "ik_failures": 0,
            "wall_s": 0.0,
            "render_s": 0.0,
            "policy_s": 0.0,
            "waypoints": [],
            "task": sim.spec.name,
            "speed": ctl_cfg.speed,
            "max_decisions": max_decisions,
            "max_steps": max_steps,
            "gif": frames is not None,
        }

    monkeypatch.setattr(evaluate, "_make_sim", make_sim)
    monkeypatch.setattr(evaluate, "rollout", rollout)
    return calls


def _cfg(run_dir, **kw) -> EvalConfig:
    kw = {"ckpt": str(run_dir), "episodes": 2, "backend": "pybullet", "progress": False, **kw}
    return EvalConfig(**kw)


def _records(summary) -> list:
    d = Path(summary["results_dir"]) / "episodes"
    return [json.loads(p.read_text()) for p in sorted(d.glob("ep_*.json"))]


def test_changed_task_speed_or_decisions_never_reuses_results(run_dir, fake_sim, capsys):
    first = evaluate.run(_cfg(run_dir))
    assert first["new_episodes"] == 2 and first["task"] == "can"
    assert evaluate.run(_cfg(run_dir))["new_episodes"] == 0  # same config: resumes
    capsys.readouterr()

    sq = evaluate.run(_cfg(run_dir, task="square"))
    err = capsys.readouterr().err
    assert sq["new_episodes"] == 2 and sq["task"] == "square"
    assert all(r["task"] == "square" for r in _records(sq))  # no Can record labelled square
    assert sq["results_dir"] != first["results_dir"]
    assert "warning:" in err and "trained on task 'can'" in err and "'square'" in err
    assert "note:" in err and "task 'can' -> 'square'" in err
    assert all(r["task"] == "can" for r in _records(first))  # the first results are untouched
    assert evaluate.run(_cfg(run_dir, task="square"))["new_episodes"] == 0  # resumes in its own folder

    fast = evaluate.run(_cfg(run_dir, speed=2.0))
    assert fast["new_episodes"] == 2 and all(r["speed"] == 2.0 for r in _records(fast))
    capped = evaluate.run(_cfg(run_dir, max_decisions=5))
    assert capped["new_episodes"] == 2 and all(r["max_decisions"] == 5 for r in _records(capped))
    assert len({first["results_dir"], sq["results_dir"], fast["results_dir"], capped["results_dir"]}) == 4
    assert len({first["eval_key"], sq["eval_key"], fast["eval_key"], capped["eval_key"]}) == 4
    # every record carries its key; the folder names it
    key = json.loads((Path(fast["results_dir"]) / KEY_FILE).read_text())
    assert key["hash"] == fast["eval_key"] and key["config"]["speed"] == 2.0
    assert all(r["eval_key"] == fast["eval_key"] for r in _records(fast))


def test_fields_that_cannot_change_results_are_not_in_the_key(run_dir, fake_sim, tmp_path):
    first = evaluate.run(_cfg(run_dir, episodes=3))
    assert first["new_episodes"] == 3
    fewer = evaluate.run(_cfg(run_dir, episodes=1, threads=1, device="cpu", progress=False, plot=0))
    assert fewer["new_episodes"] == 0 and fewer["episodes"] == 1  # a prefix of the same results
    more = evaluate.run(_cfg(run_dir, episodes=5))
    assert more["new_episodes"] == 2 and more["episodes"] == 5 and more["results_dir"] == first["results_dir"]
    # the checkpoint as a file path instead of its run directory: the same weights, the same key
    as_file = evaluate.run(_cfg(run_dir, ckpt=str(run_dir / "ckpt.pt"), episodes=5))
    assert as_file["new_episodes"] == 0 and as_file["eval_key"] == first["eval_key"]


def test_changed_checkpoint_weights_start_fresh(run_dir, fake_sim, capsys):
    first = evaluate.run(_cfg(run_dir))
    ck = torch.load(run_dir / "ckpt.pt", weights_only=False)
    name = next(k for k, v in ck["ema"].items() if v.is_floating_point())
    ck["ema"][name] = ck["ema"][name] + 0.01  # e.g. the run was trained further
    torch.save(ck, run_dir / "ckpt.pt")
    capsys.readouterr()
    again = evaluate.run(_cfg(run_dir))
    assert again["new_episodes"] == 2 and again["ckpt_sha256"] != first["ckpt_sha256"]
    assert "the checkpoint's weights" in capsys.readouterr().err


def test_reuse_from_copies_only_the_same_key_and_seed_from_another_evaluation(run_dir, fake_sim, tmp_path):
    """An evaluation given another's folder copies the episodes that the other ran under the same
    key (same weights, same config, same seed) and runs the rest; another config copies nothing."""
    a = evaluate.run(_cfg(run_dir, episodes=3, out=str(tmp_path / "a")))
    assert a["new_episodes"] == 3 and len(fake_sim) == 3
    fake_sim.clear()
    b = evaluate.run(_cfg(run_dir, episodes=5, out=str(tmp_path / "b"), reuse_from=(str(tmp_path / "a"),)))
    assert b["reused_episodes"] == {str(tmp_path / "a"): 3} and b["new_episodes"] == 2
    assert len(fake_sim) == 2 and b["eval_key"] == a["eval_key"]  # only the two episodes "a" never ran
    assert [r["seed"] for r in _records(b)] == [r["seed"] for r in _records(a)] + sorted(fake_sim)
    assert _records(b)[:3] == _records(a)  # copied as they were
    assert (tmp_path / "a" / "episodes").is_dir() and len(_records(a)) == 3  # the source is untouched
    fake_sim.clear()
    fast = evaluate.run(_cfg(run_dir, episodes=3, speed=2.0, out=str(tmp_path / "c"), reuse_from=(str(tmp_path / "a"),)))
    assert fast["reused_episodes"] == {} and fast["new_episodes"] == 3 and len(fake_sim) == 3  # another key: nothing copied
    fake_sim.clear()
    other = evaluate.run(_cfg(run_dir, episodes=2, out=str(tmp_path / "d"), reuse_from=(str(tmp_path / "nowhere"),)))
    assert other["new_episodes"] == 2 and other["reused_episodes"] == {}


def test_reuse_from_must_be_a_list_of_folders(run_dir):
    with pytest.raises(ConfigError, match="--reuse-from must list folders"):
        _cfg(run_dir, reuse_from="runs/a")


def test_legacy_results_without_a_key_are_not_reused(run_dir, fake_sim):
    out = run_dir / "eval_pybullet" / "episodes"
    out.mkdir(parents=True)
    for i in range(2):  # written by the old code: no eval_key, and labelled another task
        (out / f"ep_{100_000 + i:07d}.json").write_text(
            json.dumps({"seed": 100_000 + i, "success": True, "steps": 1, "decisions": 1, "reason": "success", "task": "square"})
        )
    s = evaluate.run(_cfg(run_dir))
    assert s["new_episodes"] == 2 and all(r["task"] == "can" for r in _records(s))
    assert Path(s["results_dir"]).parent == run_dir / "eval_pybullet"


def test_a_gif_episode_is_keyed_on_its_own(run_dir, fake_sim):
    assert evaluate.run(_cfg(run_dir))["new_episodes"] == 2
    s = evaluate.run(_cfg(run_dir, gif=1))  # episode 0 renders every step (draws from the FPS stream): re-run
    assert s["new_episodes"] == 1 and [r["gif"] for r in _records(s)] == [True, False]


def test_a_foreign_subfolder_fails_clearly(run_dir, fake_sim):
    evaluate.run(_cfg(run_dir))
    cfg = _cfg(run_dir, speed=3.0)
    ckpt = evaluate._load(cfg)
    from sphinx_lab import tasks
    from sphinx_lab.sim.base import SimConfig

    key = evaluate.eval_key(cfg, evaluate.checkpoint_hash(ckpt), "can", tasks.get("can").max_steps, SimConfig().num_points)
    sub = run_dir / "eval_pybullet" / f"config_{key['hash'][:12]}"
    sub.mkdir()
    (sub / KEY_FILE).write_text(json.dumps({"hash": "0" * 64, "config": {"speed": 9.0}}))
    with pytest.raises(ConfigError, match="pass another --out"):
        evaluate.run(cfg)


def test_summary_is_strict_json(run_dir, fake_sim):
    s = evaluate.run(_cfg(run_dir, episodes=1))
    text = (Path(s["results_dir"]) / "summary.json").read_text()

    def no_nan(name):
        raise AssertionError(f"{name} in summary.json (not valid JSON)")

    json.loads(text, parse_constant=no_nan)


def test_a_run_that_never_started_leaves_no_folder(run_dir, monkeypatch, tmp_path):
    def broken(backend, spec, sim_cfg):
        raise BackendError("no render device")

    monkeypatch.setattr(evaluate, "_make_sim", broken)
    out = tmp_path / "deep" / "out"
    with pytest.raises(BackendError):
        evaluate.run(_cfg(run_dir, out=str(out)))
    assert not (tmp_path / "deep").exists()
    with pytest.raises(BackendError):
        evaluate.run(_cfg(run_dir))
    assert sorted(p.name for p in run_dir.iterdir()) == ["ckpt.pt"]


def test_config_checks_at_construction():
    for bad in (
        {"episodes": 0},
        {"speed": 0.0},
        {"speed": float("nan")},
        {"backend": "bogus"},
        {"num_points": 0},
        {"max_decisions": 0},
        {"max_steps": 0},
        {"seed_offset": -1},
        {"gif": -1},
        {"threads": 0},
        {"device": "bogus"},
    ):
        with pytest.raises(ConfigError):
            EvalConfig(**bad)
    ok = EvalConfig(episodes=2, progress=False)  # the ablation grid's default
    with pytest.raises(ConfigError, match="--speed"):
        dataclasses.replace(ok, speed=-1.0)
    ok.episodes = 0  # an in-place edit is caught when the run starts
    with pytest.raises(ConfigError, match="--episodes"):
        evaluate.run(ok)


def test_unreadable_checkpoints_are_checkpoint_errors(tmp_path):
    for name, data in (("empty.pt", b""), ("random.pt", np.random.default_rng(0).bytes(4096))):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(CheckpointError):
            evaluate.run(EvalConfig(ckpt=str(tmp_path / name), backend="pybullet", progress=False))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.pt", "random.pt"]


# ----------------------------------------------------------------------------------------------
# item 8: bad input on the command line -> one `error:` line, exit 2, nothing left behind
# ----------------------------------------------------------------------------------------------


def _cli(args):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "sphinx_lab", "eval", *args], capture_output=True, text=True, timeout=300, env=env, cwd=str(ROOT)
    )


def _assert_one_error_line(r, *words):
    err_lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert len(err_lines) == 1 and err_lines[0].startswith("error: "), r.stderr[-2000:]
    for w in words:
        assert w in err_lines[0], err_lines[0]


BAD_VALUES = [
    (["--episodes", "0"], "--episodes"),
    (["--speed", "0"], "--speed"),
    (["--speed", "nan"], "--speed"),
    (["--backend", "bogus"], "unknown backend 'bogus'"),
    (["--num-points", "0"], "--num-points"),
    (["--max-decisions", "0"], "--max-decisions"),
    (["--max-steps", "0"], "--max-steps"),
    (["--task", "bogus"], "unknown task 'bogus'"),
    (["--device", "bogus"], "--device"),
]


@pytest.mark.parametrize("args,words", BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_cli_bad_value_is_one_error_line(args, words, ckpt_file, tmp_path):
    out = tmp_path / "out"
    r = _cli(["--ckpt", str(ckpt_file), "--backend", "pybullet", "--out", str(out), "--no-progress", *args])
    _assert_one_error_line(r, words)
    assert not out.exists()
    assert not any(p.name.startswith("eval_") for p in ckpt_file.parent.iterdir())


def _bad_ckpt(kind: str, tmp_path: Path, good: Path) -> Path:
    run = tmp_path / "run"
    run.mkdir()
    p = run / "ckpt.pt"
    data = good.read_bytes()
    if kind == "truncated":
        p.write_bytes(data[: len(data) // 2])
    elif kind == "empty":
        p.write_bytes(b"")
    elif kind == "random bytes":
        p.write_bytes(np.random.default_rng(1).bytes(len(data)))
    elif kind == "h5 dataset":
        import h5py

        p = run / "can.h5"
        with h5py.File(p, "w") as f:
            f.attrs["schema_version"] = 1
            f.create_dataset("x", data=np.arange(10))
    elif kind == "not a checkpoint":
        torch.save({"weights": torch.zeros(3)}, p)
    elif kind == "mismatched weights":
        ck = torch.load(good, weights_only=False)
        ck["policy_config"]["n_embd"] = 64  # the weights are 32 wide
        torch.save(ck, p)
    elif kind == "missing":
        p = run / "nope.pt"
    return p


BAD_CKPTS = ["truncated", "empty", "random bytes", "h5 dataset", "not a checkpoint", "mismatched weights", "missing"]


@pytest.mark.parametrize("kind", BAD_CKPTS)
def test_cli_bad_checkpoint_is_one_error_line(kind, ckpt_file, tmp_path):
    p = _bad_ckpt(kind, tmp_path, ckpt_file)
    before = sorted(x.name for x in p.parent.iterdir())
    r = _cli(["--ckpt", str(p), "--backend", "pybullet", "--no-progress"])  # default out: <run>/eval_pybullet
    _assert_one_error_line(r, str(p))
    assert sorted(x.name for x in p.parent.iterdir()) == before  # no eval_pybullet folder


def test_cli_out_is_a_file(ckpt_file, tmp_path):
    f = tmp_path / "taken.txt"
    f.write_text("x")
    _assert_one_error_line(_cli(["--ckpt", str(ckpt_file), "--backend", "pybullet", "--out", str(f)]), "--out", "is a file")
    r = _cli(["--ckpt", str(ckpt_file), "--backend", "pybullet", "--out", str(f / "sub")])
    _assert_one_error_line(r, "--out")
    assert f.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["taken.txt"]


def test_cli_read_only_out(ckpt_file, tmp_path):
    """An existing folder the user cannot write to, and a new one under it. Root writes through
    a chmod, so there the folder is /sys/kernel (sysfs refuses new entries even to root)."""
    if os.geteuid() == 0:
        ro = Path("/sys/kernel")
        if not ro.is_dir():
            pytest.skip("running as root and /sys/kernel is missing: no folder here is read-only to root")
    else:
        ro = tmp_path / "readonly"
        ro.mkdir()
        os.chmod(ro, 0o555)
    before = sorted(p.name for p in ro.iterdir())
    try:
        for out in (ro, ro / "new"):
            r = _cli(["--ckpt", str(ckpt_file), "--backend", "pybullet", "--out", str(out), "--no-progress"])
            _assert_one_error_line(r, "--out", "writable")
        assert sorted(p.name for p in ro.iterdir()) == before
    finally:
        if ro.parent == tmp_path:
            os.chmod(ro, 0o755)
