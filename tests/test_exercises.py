"""The classroom exercises: every check fails on the blank stub, passes on the solution, and
catches plausible wrong solutions; the solutions agree with hand computations."""

from __future__ import annotations

import inspect
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sphinx_lab.errors import SphinxLabError
from sphinx_lab.exercises import (
    EXERCISES,
    ExerciseCheckError,
    check,
    exercises_dir,
    load,
    make_episode_layout,
    reference,
    try_check,
)
from sphinx_lab.exercises.__main__ import main as cli_main


def _need_reference(name):
    """The library reference of every exercise imports (an import error fails the test, never skips it)."""
    EXERCISES[name].reference()


# ----------------------------------------------------------------------------------------------
# stub fails, solution passes (every exercise)
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(EXERCISES))
def test_stub_fails(name):
    _need_reference(name)
    stub = load(name, solution=False)
    with pytest.raises(ExerciseCheckError) as ei:
        check(name, stub, verbose=False)
    assert "YOUR CODE HERE" in str(ei.value) or "got:" in str(ei.value)


@pytest.mark.parametrize("name", list(EXERCISES))
def test_solution_passes(name, capsys):
    _need_reference(name)
    n = check(name, load(name, solution=True))
    assert n >= 10  # random + edge cases
    assert f"PASS {name}" in capsys.readouterr().out


@pytest.mark.parametrize("name", list(EXERCISES))
def test_stub_and_solution_are_apart(name):
    stub_src = inspect.getsource(load(name, solution=False))
    sol_src = inspect.getsource(load(name, solution=True))
    assert "YOUR CODE HERE" in stub_src and "YOUR CODE HERE" not in sol_src
    assert load(name).__module__ == f"exercises.{name}"
    assert load(name, True).__module__ == f"exercises.solutions.{name}"
    doc = inspect.getmodule(load(name)).__doc__
    for word in ("Goal", "Evaluation criterion", "Expected time"):
        assert word in doc, f"exercises/{name}.py docstring lacks '{word}'"


def test_cli_exit_codes(capsys):
    _need_reference("linear_step")
    assert cli_main(["check", "linear_step"]) == 1
    assert "NotImplementedError" in capsys.readouterr().err
    assert cli_main(["check", "linear_step", "--solution"]) == 0
    assert cli_main(["check", "no_such_exercise"]) == 2
    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    for name in EXERCISES:
        assert name in out


def test_load_works_from_any_directory(tmp_path, monkeypatch):
    """The stubs are found next to the package (an editable checkout), not through the cwd."""
    monkeypatch.chdir(tmp_path)
    f = load("linear_step", solution=True)
    assert Path(inspect.getsourcefile(f)) == exercises_dir() / "solutions" / "linear_step.py"
    assert exercises_dir() == Path(__file__).resolve().parents[1] / "exercises"


def test_missing_exercises_folder_is_a_clear_error(tmp_path, monkeypatch):
    import sphinx_lab.exercises as ex

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(ex, "__file__", str(tmp_path / "site-packages" / "sphinx_lab" / "exercises" / "__init__.py"))
    with pytest.raises(SphinxLabError, match="cannot find the exercises/ folder.*pip install -e"):
        load("linear_step")
    assert cli_main(["check", "linear_step"]) == 2


def test_module_cli_from_the_repo_root():
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run(
        [sys.executable, "-m", "sphinx_lab.exercises", "check", "topk_readout", "--solution"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and "PASS topk_readout" in r.stdout, r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "sphinx_lab.exercises", "check", "topk_readout"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 1 and "YOUR CODE HERE" in r.stderr


def test_reference_is_the_library_function():
    """soft_salient_target is checked against the dataset's own numpy labels (one implementation)."""
    import torch

    from sphinx_lab.data.waypoint_dataset import soft_salient_target_np

    g = np.random.default_rng(0)
    xyz, click = g.uniform(-0.1, 0.1, (2, 30, 3)), g.uniform(-0.05, 0.05, (2, 3))
    got = reference("soft_salient_target")(torch.tensor(xyz, dtype=torch.float32), torch.tensor(click, dtype=torch.float32), 0.08)
    assert isinstance(got, torch.Tensor) and got.shape == (2, 30)
    np.testing.assert_allclose(got.numpy(), soft_salient_target_np(xyz.astype(np.float32), click.astype(np.float32), 0.08))


def test_try_check_prints_instead_of_raising(capsys):
    _need_reference("linear_step")
    assert try_check("linear_step") is False
    assert "NOT YET" in capsys.readouterr().out
    assert try_check("linear_step", solution=True) is True


# ----------------------------------------------------------------------------------------------
# linear_step
# ----------------------------------------------------------------------------------------------


def _wrong_independent_clip(p, q, target_p, target_q, delta, max_rot):
    """Clips translation and rotation separately (not in lock-step)."""
    from sphinx_lab.geometry import quat_angle, quat_slerp

    p, tp = np.asarray(p, float), np.asarray(target_p, float)
    d, a = np.linalg.norm(tp - p), float(quat_angle(q, target_q))
    newp = tp if d <= delta else p + (tp - p) * delta / d
    newq = np.asarray(target_q, float) if a <= max_rot else quat_slerp(q, target_q, max_rot / a)
    return newp, newq


def _wrong_always_full_delta(p, q, target_p, target_q, delta, max_rot):
    """Always moves delta along the line, overshooting when the target is closer."""
    from sphinx_lab.geometry import quat_angle, quat_slerp

    p, tp = np.asarray(p, float), np.asarray(target_p, float)
    d = np.linalg.norm(tp - p)
    s = max(d / delta, float(quat_angle(q, target_q)) / max_rot, 1e-12)
    return p + (tp - p) / max(d, 1e-12) * delta, quat_slerp(q, target_q, min(1.0, 1.0 / s))


@pytest.mark.parametrize("wrong", [_wrong_independent_clip, _wrong_always_full_delta])
def test_linear_step_catches_wrong(wrong):
    _need_reference("linear_step")
    with pytest.raises(ExerciseCheckError) as ei:
        check("linear_step", wrong, verbose=False)
    msg = str(ei.value)
    for part in ("input:", "expected:", "got:", "target_p"):
        assert part in msg


def test_linear_step_solution_reaches_target_in_ceil_s_steps():
    from sphinx_lab.geometry import axis_angle_to_quat, quat_angle

    step = load("linear_step", solution=True)
    p, q = np.zeros(3), np.array([1.0, 0, 0, 0])
    tp, tq = np.array([0.035, 0.0, 0.0]), axis_angle_to_quat([0, 0, 1], 0.52)
    n_expected = math.ceil(max(0.035 / 0.01, 0.52 / 0.1))  # 6, rotation-dominated
    for i in range(1, 20):
        p, q = step(p, q, tp, tq, 0.01, 0.1)
        if np.allclose(p, tp) and quat_angle(q, tq) < 1e-9:
            break
    assert i == n_expected
    # the first step is 1/5.2 of the way in translation (lock-step)
    p1, _ = step(np.zeros(3), np.array([1.0, 0, 0, 0]), tp, tq, 0.01, 0.1)
    assert np.allclose(p1, tp / 5.2)


# ----------------------------------------------------------------------------------------------
# soft_salient_target
# ----------------------------------------------------------------------------------------------


def _wrong_hard_one_hot(xyz, click, radius):
    import torch

    d = torch.linalg.norm(xyz - click[:, None], dim=-1)
    return torch.nn.functional.one_hot(d.argmin(-1), xyz.shape[1]).float()


def _wrong_literal_eq1(xyz, click, radius):
    """p_i proportional to d (the typo in the paper's eq. 1): far points weigh more."""
    import torch

    d = torch.linalg.norm(xyz - click[:, None], dim=-1)
    w = torch.where(d <= radius, d, torch.zeros_like(d))
    return w / w.sum(-1, keepdim=True).clamp_min(1e-12)


def _wrong_unnormalised(xyz, click, radius):
    import torch

    d = torch.linalg.norm(xyz - click[:, None], dim=-1)
    return (radius - d).clamp_min(0.0)


def _wrong_batch_normalised(xyz, click, radius):
    import torch

    d = torch.linalg.norm(xyz - click[:, None], dim=-1)
    w = (radius - d).clamp_min(0.0)
    return w / w.sum()


def _wrong_batch_fallback(xyz, click, radius):
    """Decides the nearest-point fallback for the whole batch, not per row: an empty row in a
    batch with a non-empty one stays all zero and normalises to 0 / 0 = NaN (issue 15, item 11)."""
    import torch

    d = torch.linalg.norm(xyz - click[:, None], dim=-1)
    w = (radius - d).clamp_min(0.0)
    if w.sum() <= 0:
        w = torch.nn.functional.one_hot(d.argmin(-1), xyz.shape[1]).to(w.dtype)
    return w / w.sum(-1, keepdim=True)


SOFT_WRONG = [_wrong_hard_one_hot, _wrong_literal_eq1, _wrong_unnormalised, _wrong_batch_normalised, _wrong_batch_fallback]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("wrong", SOFT_WRONG)
def test_soft_salient_catches_wrong(wrong, seed):
    """Every wrong solution is caught whatever the seed (the edge cases do not depend on it)."""
    _need_reference("soft_salient_target")
    with pytest.raises(ExerciseCheckError):
        check("soft_salient_target", wrong, seed=seed, verbose=False)


def test_soft_salient_batch_fallback_is_named():
    """The per-row fallback mistake fails on the mixed-batch case, with a hint that says per row."""
    _need_reference("soft_salient_target")
    with pytest.raises(ExerciseCheckError) as ei:
        check("soft_salient_target", _wrong_batch_fallback, verbose=False)
    assert ei.value.case.startswith("mixed batch") and "PER CLOUD" in str(ei.value)


def test_soft_salient_solution_by_hand():
    import torch

    f = load("soft_salient_target", solution=True)
    xyz = torch.tensor([[[0.0, 0, 0], [0.02, 0, 0], [0.0, 0.04, 0], [0.1, 0, 0]]])
    out = f(xyz, torch.tensor([[0.0, 0, 0]]), 0.05).numpy()
    w = np.array([0.05, 0.03, 0.01, 0.0])  # r - d, clipped at 0
    assert np.allclose(out, w / w.sum(), atol=1e-6)


# ----------------------------------------------------------------------------------------------
# offset_loss
# ----------------------------------------------------------------------------------------------


def _wrong_weighted_by_target(pred_offset, xyz, waypoint_pos, target):
    """The authors' soft-label weighting instead of eq. 3's equal weights."""
    err = ((xyz - waypoint_pos[:, None] - pred_offset) ** 2).sum(-1)  # (B, N)
    return ((err * target).sum(-1) / target.sum(-1)).mean()


def _wrong_sign(pred_offset, xyz, waypoint_pos, target):
    mask = (target > 0).float()
    err = ((waypoint_pos[:, None] - xyz - pred_offset) ** 2).sum(-1)
    return ((err * mask).sum(-1) / mask.sum(-1)).mean()


def _wrong_unmasked(pred_offset, xyz, waypoint_pos, target):
    return ((xyz - waypoint_pos[:, None] - pred_offset) ** 2).sum(-1).mean()


def _wrong_detached(pred_offset, xyz, waypoint_pos, target):
    import torch

    mask = (target > 0).float()
    err = ((xyz - waypoint_pos[:, None] - pred_offset.detach()) ** 2).sum(-1)
    return torch.as_tensor(((err * mask).sum(-1) / mask.sum(-1)).mean().item())


def _wrong_nan_on_empty_mask(pred_offset, xyz, waypoint_pos, target):
    """Divides by the number of salient points unclamped: NaN for a cloud with none (issue 15, item 11)."""
    mask = (target > 0).float()
    err = ((xyz - waypoint_pos[:, None] - pred_offset) ** 2).sum(-1)
    return ((err * mask).sum(-1) / mask.sum(-1)).mean()


def _wrong_threshold_mask(pred_offset, xyz, waypoint_pos, target):
    """Masks ``p > 1e-3`` instead of ``p > 0``: drops salient points with tiny labels (issue 15, item 11)."""
    mask = (target > 1e-3).float()
    err = ((xyz - waypoint_pos[:, None] - pred_offset) ** 2).sum(-1)
    return ((err * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)).mean()


OFFSET_WRONG = [
    _wrong_weighted_by_target,
    _wrong_sign,
    _wrong_unmasked,
    _wrong_detached,
    _wrong_nan_on_empty_mask,
    _wrong_threshold_mask,
]


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("wrong", OFFSET_WRONG)
def test_offset_loss_catches_wrong(wrong, seed):
    """Every wrong solution is caught whatever the seed (the edge cases do not depend on it)."""
    _need_reference("offset_loss")
    with pytest.raises(ExerciseCheckError):
        check("offset_loss", wrong, seed=seed, verbose=False)


@pytest.mark.parametrize("name", ["soft_salient_target", "offset_loss"])
@pytest.mark.parametrize("seed", range(5))
def test_solution_passes_every_seed(name, seed):
    _need_reference(name)
    assert check(name, load(name, solution=True), seed=seed, verbose=False) >= 10


def test_offset_loss_solution_empty_mask_is_zero_with_finite_grad():
    import torch

    f = load("offset_loss", solution=True)
    xyz = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0]], [[0.0, 0, 0], [0.1, 0, 0]]])
    wp = torch.tensor([[0.0, 0, 0.2], [0.0, 0, 0.2]])
    target = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    pred = torch.zeros(2, 2, 3, requires_grad=True)
    loss = f(pred, xyz, wp, target)
    assert abs(loss.item() - 0.04 / 2) < 1e-7  # the empty cloud adds 0 and counts in the batch mean
    loss.backward()
    assert torch.isfinite(pred.grad).all() and float(pred.grad[0].abs().sum()) == 0.0


def test_offset_loss_solution_by_hand():
    import torch

    f = load("offset_loss", solution=True)
    xyz = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]]])
    wp = torch.tensor([[0.0, 0, 0.2]])
    target = torch.tensor([[0.9, 0.1, 0.0]])
    pred = torch.zeros(1, 3, 3)
    # errors |xyz - wp|^2: 0.04 and 0.05 on the two salient points; point 3 is masked
    assert abs(float(f(pred, xyz, wp, target)) - (0.04 + 0.05) / 2) < 1e-6


# ----------------------------------------------------------------------------------------------
# topk_readout
# ----------------------------------------------------------------------------------------------


def _wrong_plus_offset(xyz, logits, offsets, k):
    idx = logits.topk(min(k, len(logits))).indices
    return (xyz[idx] + offsets[idx]).mean(0)


def _wrong_lowest(xyz, logits, offsets, k):
    idx = (-logits).topk(min(k, len(logits))).indices
    return (xyz[idx] - offsets[idx]).mean(0)


def _wrong_argmax_only(xyz, logits, offsets, k):
    i = logits.argmax()
    return xyz[i] - offsets[i]


def _wrong_no_clip(xyz, logits, offsets, k):
    """Crashes for k > N instead of clipping (the check reports the exception)."""
    idx = logits.topk(k).indices
    return (xyz[idx] - offsets[idx]).mean(0)


@pytest.mark.parametrize("wrong", [_wrong_plus_offset, _wrong_lowest, _wrong_argmax_only, _wrong_no_clip])
def test_topk_catches_wrong(wrong):
    _need_reference("topk_readout")
    with pytest.raises(ExerciseCheckError):
        check("topk_readout", wrong, verbose=False)


def test_topk_solution_by_hand():
    import torch

    f = load("topk_readout", solution=True)
    xyz = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
    off = torch.tensor([[0.0, 0, 1], [0.0, 0, 0], [0.0, 0, -1]])
    out = f(xyz, torch.tensor([3.0, -1.0, 2.0]), off, 2)  # points 0 and 2: (0,0,-1) and (0,1,1)
    assert np.allclose(out.numpy(), [0.0, 0.5, 0.0])


# ----------------------------------------------------------------------------------------------
# temporal_aug_indices
# ----------------------------------------------------------------------------------------------


def _wrong_strict(mode, segment_start, segment_len, alpha):
    t = np.arange(len(mode))
    return np.nonzero((mode == 0) & (t - segment_start < alpha * segment_len))[0]


def _wrong_off_by_one(mode, segment_start, segment_len, alpha):
    t = np.arange(len(mode))
    return np.nonzero((mode == 0) & (t - segment_start <= alpha * segment_len + 1))[0]


def _wrong_all_modes(mode, segment_start, segment_len, alpha):
    t = np.arange(len(mode))
    return np.nonzero(t - segment_start <= alpha * segment_len)[0]


def _wrong_mask(mode, segment_start, segment_len, alpha):
    t = np.arange(len(mode))
    return (mode == 0) & (t - segment_start <= alpha * segment_len)


@pytest.mark.parametrize("wrong", [_wrong_strict, _wrong_off_by_one, _wrong_all_modes, _wrong_mask])
def test_ta_catches_wrong(wrong):
    _need_reference("temporal_aug_indices")
    with pytest.raises(ExerciseCheckError):
        check("temporal_aug_indices", wrong, verbose=False)


def test_ta_solution_by_hand():
    f = load("temporal_aug_indices", solution=True)
    lay = make_episode_layout([("waypoint", 10), ("dense", 3), ("waypoint", 5)])
    assert lay["mode"].tolist() == [0] * 10 + [1] * 3 + [0] * 5 + [2]
    # alpha 0.2: 10-step segment keeps t' + {0,1,2}; 5-step segment keeps t' + {0,1}
    assert np.asarray(f(alpha=0.2, **lay)).tolist() == [0, 1, 2, 13, 14]
    assert np.asarray(f(alpha=0.0, **lay)).tolist() == [0, 13]


# ----------------------------------------------------------------------------------------------
# ddim_step
# ----------------------------------------------------------------------------------------------


def _wrong_never_clips(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample=True):
    x0 = (x_t - (1 - alpha_bar_t) ** 0.5 * eps) / alpha_bar_t**0.5
    return alpha_bar_prev**0.5 * x0 + (1 - alpha_bar_prev) ** 0.5 * eps


def _wrong_clips_the_result(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample=True):
    out = _wrong_never_clips(x_t, eps, alpha_bar_t, alpha_bar_prev)
    return out.clamp(-1, 1) if clip_sample else out


def _wrong_direction_from_current_step(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample=True):
    x0 = (x_t - (1 - alpha_bar_t) ** 0.5 * eps) / alpha_bar_t**0.5
    x0 = x0.clamp(-1, 1) if clip_sample else x0
    return alpha_bar_prev**0.5 * x0 + (1 - alpha_bar_t) ** 0.5 * eps


def _wrong_no_square_roots(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample=True):
    x0 = (x_t - (1 - alpha_bar_t) * eps) / alpha_bar_t
    x0 = x0.clamp(-1, 1) if clip_sample else x0
    return alpha_bar_prev * x0 + (1 - alpha_bar_prev) * eps


def _wrong_eps_from_clipped_x0(x_t, eps, alpha_bar_t, alpha_bar_prev, clip_sample=True):
    """Recomputes eps from the clipped x0 (diffusers' use_clipped_model_output=True), not the given eps."""
    x0 = (x_t - (1 - alpha_bar_t) ** 0.5 * eps) / alpha_bar_t**0.5
    if clip_sample:
        x0 = x0.clamp(-1, 1)
        eps = (x_t - alpha_bar_t**0.5 * x0) / (1 - alpha_bar_t) ** 0.5
    return alpha_bar_prev**0.5 * x0 + (1 - alpha_bar_prev) ** 0.5 * eps


DDIM_WRONG = [
    _wrong_never_clips,
    _wrong_clips_the_result,
    _wrong_direction_from_current_step,
    _wrong_no_square_roots,
    _wrong_eps_from_clipped_x0,
]


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("wrong", DDIM_WRONG)
def test_ddim_step_catches_wrong(wrong, seed):
    _need_reference("ddim_step")
    with pytest.raises(ExerciseCheckError):
        check("ddim_step", wrong, seed=seed, verbose=False)


def test_ddim_step_solution_by_hand_and_against_diffusers():
    import torch
    from diffusers import DDIMScheduler

    f = load("ddim_step", solution=True)
    # x0 = (1 - 0.6 * 0.5) / 0.8 = 0.875; x_prev = 0.9 * 0.875 + sqrt(0.19) * 0.5
    got = f(torch.tensor([1.0]), torch.tensor([0.5]), 0.64, 0.81, True)
    assert abs(float(got) - (0.9 * 0.875 + 0.19**0.5 * 0.5)) < 1e-6
    assert float(f(torch.tensor([3.0]), torch.tensor([0.0]), 0.25, 1.0, True)) == 1.0  # x0 = 6, clipped; the last step
    sch = DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=True, set_alpha_to_one=True)
    sch.set_timesteps(10)
    x, eps = torch.linspace(-3, 3, 32).reshape(2, 16), torch.cos(torch.arange(32.0)).reshape(2, 16)
    want = sch.step(eps, 60, x).prev_sample
    torch.testing.assert_close(f(x, eps, float(sch.alphas_cumprod[60]), float(sch.alphas_cumprod[50]), True), want)


# ----------------------------------------------------------------------------------------------
# mode_buffer
# ----------------------------------------------------------------------------------------------


def _mb_sliding(mode_values, window=5, to_waypoint=0.5, to_terminate=1.3):
    """A moving window (never cleared): switches too eagerly after a mixed window."""
    out = []
    for i in range(len(mode_values)):
        w = mode_values[max(0, i - window + 1) : i + 1]
        d = "dense"
        if len(w) == window and all(x < to_waypoint for x in w):
            d = "waypoint"
        elif len(w) == window and all(x > to_terminate for x in w):
            d = "terminate"
        out.append(d)
    return out


def _mb_non_strict(mode_values, window=5, to_waypoint=0.5, to_terminate=1.3):
    out, buf = [], []
    for v in mode_values:
        buf.append(v)
        if len(buf) < window:
            out.append("dense")
            continue
        out.append(
            "waypoint" if all(x <= to_waypoint for x in buf) else "terminate" if all(x >= to_terminate for x in buf) else "dense"
        )
        buf = []
    return out


def _mb_mean(mode_values, window=5, to_waypoint=0.5, to_terminate=1.3):
    """Decides on the window's mean instead of requiring every value."""
    out, buf = [], []
    for v in mode_values:
        buf.append(v)
        if len(buf) < window:
            out.append("dense")
            continue
        m = sum(buf) / len(buf)
        out.append("waypoint" if m < to_waypoint else "terminate" if m > to_terminate else "dense")
        buf = []
    return out


def _mb_no_clear_on_dense(mode_values, window=5, to_waypoint=0.5, to_terminate=1.3):
    """Clears only after a switch, so a mixed window keeps growing."""
    out, buf = [], []
    for v in mode_values:
        buf.append(v)
        if len(buf) < window:
            out.append("dense")
            continue
        last = buf[-window:]
        d = "waypoint" if all(x < to_waypoint for x in last) else "terminate" if all(x > to_terminate for x in last) else "dense"
        out.append(d)
        if d != "dense":
            buf = []
    return out


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("wrong", [_mb_sliding, _mb_non_strict, _mb_mean, _mb_no_clear_on_dense])
def test_mode_buffer_catches_wrong(wrong, seed):
    _need_reference("mode_buffer")
    with pytest.raises(ExerciseCheckError):
        check("mode_buffer", wrong, seed=seed, verbose=False)


def test_mode_buffer_solution_by_hand():
    f = load("mode_buffer", solution=True)
    assert f([0.1] * 4 + [0.2]) == ["dense"] * 4 + ["waypoint"]
    assert f([1.0, 0.1, 0.1, 0.1, 0.1] + [0.1] * 5) == ["dense"] * 9 + ["waypoint"]  # the mixed window is dropped
    assert f([1.31, 1.9, 2.0], window=3) == ["dense", "dense", "terminate"]
