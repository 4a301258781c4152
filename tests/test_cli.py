"""The sphinx-lab command line: doctor, inspect, error handling."""

import os
import subprocess
import sys

import numpy as np
import pytest

from sphinx_lab.cli import main
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.writer import DatasetWriter


def cli(*args, env=None):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([sys.executable, "-m", "sphinx_lab", *args], capture_output=True, text=True, env=e, timeout=300)


def test_unknown_command_lists_known():
    r = cli("frobnicate")
    assert r.returncode == 2 and "known commands" in r.stderr and "doctor" in r.stderr


def test_doctor_reports_versions_and_device_without_probe():
    r = cli("doctor", "--no-probe")
    for k in ("python", "torch", "mani_skill", "sapien", "pybullet", "render"):
        assert k in r.stdout
    from sphinx_lab.sim.render_device import detect

    assert (r.returncode == 0) == detect().usable


def test_doctor_fails_with_fix_when_vulkan_icd_is_missing(tmp_path):
    r = cli("doctor", env={"VK_ICD_FILENAMES": str(tmp_path / "missing_icd.json")})
    assert r.returncode == 1
    assert "ManiSkill rendering is unavailable" in r.stderr
    assert "mesa-vulkan-drivers" in r.stderr and "--backend pybullet" in r.stderr
    assert "Traceback" not in r.stderr


def test_render_configure_never_overrides_user_icd(monkeypatch, tmp_path):
    from sphinx_lab.sim import render_device

    icd = tmp_path / "my_icd.json"
    icd.write_text("{}")
    monkeypatch.setenv("VK_ICD_FILENAMES", str(icd))
    monkeypatch.setattr(render_device, "_configured", None)
    dev = render_device.configure()
    assert dev.user_set and os.environ["VK_ICD_FILENAMES"] == str(icd)
    monkeypatch.setattr(render_device, "_configured", None)


def test_inspect_prints_summary(tmp_path, capsys):
    p = tmp_path / "d.h5"
    w = DatasetWriter(str(p), task="synthetic", task_spec_hash="h", backend="synthetic")
    rng = np.random.default_rng(0)
    w.append(synthetic_episode(rng, seg_lens=(3, 4), dense_len=2, seed=0))
    w.append(synthetic_episode(rng, seg_lens=(2, 2, 2), seed=1))
    assert main(["inspect", str(p), "--validate"]) == 0
    out = capsys.readouterr().out
    assert "episodes     2" in out
    assert "steps        17  (waypoint 13, dense 2, terminate 2)" in out
    assert "2.50 per episode (min 2, max 3)" in out
    assert "demo success 100.0%" in out
    assert "digest" not in out
    assert main(["inspect", str(p), "--digest"]) == 0
    out = capsys.readouterr().out
    assert f"digest       {HybridDataset(str(p)).content_digest()}  (the content of all 2 episodes)" in out


def test_inspect_bad_file_is_a_clear_error_without_traceback(tmp_path):
    p = tmp_path / "bad.h5"
    p.write_bytes(b"not an hdf5 file at all")
    r = cli("inspect", str(p))
    assert r.returncode == 2
    assert "error:" in r.stderr and str(p) in r.stderr and "Traceback" not in r.stderr
    r = cli("inspect", str(tmp_path / "none.h5"))
    assert r.returncode == 2 and "file not found" in r.stderr


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    p = tmp_path_factory.mktemp("cli") / "syn.h5"
    w = DatasetWriter(str(p), task="synthetic", task_spec_hash="h", backend="synthetic")
    rng = np.random.default_rng(1)
    for i in range(2):
        w.append(synthetic_episode(rng, num_points=128, seg_lens=(4, 3), seed=i))
    return str(p)


def test_train_preset_with_nested_overrides(tiny_dataset, tmp_path, capsys):
    """`sphinx-lab train waypoint smoke --policy.n-layer 2 --optim.steps 3` trains that config."""
    from sphinx_lab.train import PRESETS, load_checkpoint

    out = tmp_path / "run"
    assert (
        main(
            [
                "train",
                "waypoint",
                "smoke",
                "--dataset",
                tiny_dataset,
                "--out",
                str(out),
                "--policy.n-layer",
                "2",
                "--optim.steps",
                "3",
                "--data.alpha",
                "0.5",
                "--no-progress",
                "--threads",
                "1",
            ]
        )
        == 0
    )
    ck = load_checkpoint(str(out))
    assert ck["step"] == 3 and ck["policy_config"]["n_layer"] == 2
    assert ck["train_config"]["data"]["alpha"] == 0.5
    assert ck["policy_config"]["n_embd"] == PRESETS["smoke"].policy.n_embd  # the rest is the preset's
    assert '"steps": 3' in capsys.readouterr().out


def test_train_usage_errors_exit_2(tiny_dataset, tmp_path, capsys):
    assert main(["train", "diffusion"]) == 2
    err = capsys.readouterr().err
    assert "unknown policy 'diffusion'; known policies: " in err and all(n in err for n in ("waypoint", "dense", "hybrid"))
    with pytest.raises(SystemExit) as e:  # a typo in a flag: tyro's message, exit 2
        main(["train", "waypoint", "smoke", "--policy.n-layr", "2"])
    assert e.value.code == 2
    # a checkpoint trained with another config: one line, no traceback
    out = str(tmp_path / "r")
    base = ["train", "waypoint", "smoke", "--dataset", tiny_dataset, "--out", out, "--optim.steps", "1", "--no-progress"]
    assert main(base) == 0
    capsys.readouterr()
    assert main(base + ["--policy.method", "vanilla"]) == 2
    err = capsys.readouterr().err
    assert "different config" in err and "policy.method" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "args,msg",
    [
        (["train", "waypoint", "smoke", "--policy.method", "bogus"], "unknown method 'bogus'"),
        (["train", "waypoint", "smoke", "--policy.n-head", "3"], "must be divisible by n_head"),
        (["eval", "--episodes", "0"], "--episodes must be an integer >= 1"),
        (["generate", "--episodes", "0", "--backend", "pybullet"], "episodes"),
    ],
)
def test_bad_config_values_are_one_error_line_even_through_tyro(args, msg, tmp_path):
    """A ConfigError raised while tyro builds a (nested) config reaches the one-line error path."""
    r = cli(*args, "--out", str(tmp_path / "o")) if args[0] != "train" else cli(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and msg in lines[0], r.stderr
    assert not (tmp_path / "o").exists()
