# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 08 · The dense diffusion policy
#
# **Learning goal.** Know how SPHINX's dense policy works: what it sees (only the wrist camera
# and proprio), what it outputs (chunks of 16 8-D actions whose last dimension is the *mode*),
# how diffusion training noises an action chunk, and how 10 DDIM steps turn noise back into
# actions. Implement one DDIM step yourself.
#
# **Time.** About 35 minutes (15 of them for the exercise); runs in about 5 minutes (`teach`)
# or about a minute (`smoke`).
#
# The model is `sphinx_lab/policies/dense.py`: read it top to bottom beside this notebook.

# %%
import os
from pathlib import Path

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)
OUT = Path(os.environ.get("SPHINX_LAB_NB_OUT", "runs/notebooks"))

import matplotlib.pyplot as plt
import numpy as np
import torch

from sphinx_lab import tasks
from sphinx_lab.data.dense_dataset import DenseDataset, action_labels, mode_labels
from sphinx_lab.data.format import MODE_NAMES
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate
from sphinx_lab.train_dense import preset
from sphinx_lab.train_dense import run as train_dense

TASK = "cup_stack"
DEMOS = 2 if BUDGET == "smoke" else 10
spec = tasks.get(TASK)


def make_dataset(demos: int) -> Path:
    """The hybrid notebooks' shared dataset (08, 09): ``demos`` scripted Cup Stack demos recorded
    with PyBullet (resumable: existing episodes are kept)."""
    path = OUT / "data" / f"{TASK}_pybullet_{demos}demos.h5"
    generate(
        GenerateConfig(task=TASK, backend="pybullet", episodes=demos, seed=0, out=str(path), num_points=1024, progress=False)
    )
    return path


DATA = make_dataset(DEMOS)
hd = HybridDataset(str(DATA))
ep = hd.load(0)
print(f"{len(hd)} demos; episode 0 has {ep.num_steps} steps, of which {(ep['mode'] == 1).sum()} are dense")

# %% [markdown]
# ## 1. What the dense policy learns from
#
# A demo's steps are waypoint steps (the controller interpolating towards a waypoint), dense
# steps (the demonstrator's closed-loop corrections, at most 5 mm each) and a terminate step.
# The dense policy trains on **all** of them (paper appendix B), so that it copes with a switch
# that comes a little early or late. Its 8-D action at step `t` is the motion from the measured
# TCP pose to the commanded one (`geometry.pose_delta`), the gripper command and a **mode label**:
# the *next* step's mode, with the last 10 steps of a demo labelled terminate (2).

# %%
lab = action_labels(ep["ee_pos"], ep["ee_quat"], ep["action"], ep["mode"])  # (T, 8)
fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
axes[0].plot(ep["mode"], drawstyle="steps-post", label="recorded mode")
axes[0].plot(mode_labels(ep["mode"]), drawstyle="steps-post", ls="--", label="mode label (next step, last 10 = 2)")
axes[0].set_yticks([0, 1, 2], MODE_NAMES)
axes[0].legend(fontsize=7)
axes[1].plot(1000 * np.linalg.norm(lab[:, :3], axis=1))
axes[1].set_ylabel("|Δpos| (mm)")
axes[2].plot(lab[:, 6])
axes[2].set_ylabel("gripper")
axes[2].set_xlabel("step")
plt.tight_layout()
plt.show()
dense = ep["mode"] == 1
cmd_step = np.linalg.norm(np.diff(ep["action"][:, :3], axis=0), axis=1)[dense[1:] & dense[:-1]]  # command increments
print(f"largest dense command increment: {1000 * cmd_step.max():.2f} mm (the demonstrator's bound: 5 mm)")
print(f"largest dense action (command - measured TCP): {1000 * np.linalg.norm(lab[dense, :3], axis=1).max():.2f} mm")
assert cmd_step.max() <= 0.0051
# %% [markdown]
# The action is taken against the *measured* TCP, which lags the command while the arm moves,
# so an action can be longer than one command increment: applied to the measured pose at run time
# (the executor does exactly that), it asks for the same target the demonstrator commanded.

# %% [markdown]
# The policy sees only the wrist image (here at the `teach` preset's 64 px) and the proprio. A
# sample's target is the chunk of the next 16 actions (chunk steps past the end are masked out).

# %%
cfg = preset("smoke" if BUDGET == "smoke" else "teach", dataset=str(DATA), out=str(OUT / "runs" / f"dense_{TASK}_{BUDGET}"))
ds = DenseDataset(str(DATA), cfg.data, seed=0, horizon=cfg.policy.horizon, image_size=cfg.policy.image_size)
print(ds.describe())
idx = [i for i in range(len(ds)) if ds.step_of(i)[0] == 0]
picks = [idx[0], idx[len(idx) // 2], idx[-12]]
fig, axes = plt.subplots(1, 3, figsize=(9, 3))
for ax, i in zip(axes, picks):
    s = ds[i]
    ax.imshow(s["wrist"].permute(1, 2, 0).numpy())
    e, t = ds.step_of(i)
    ax.set_title(f"step {t}: {MODE_NAMES[int(ep['mode'][t])]}", fontsize=9)
    ax.axis("off")
plt.show()

# %% [markdown]
# ## 2. Noising: the forward process
#
# Training takes a normalised chunk `x0` (every dimension mapped to [-1, 1] by the dataset's
# min/max), draws a step `k` of 100 and noise `ε`, and forms
# `x_k = sqrt(ᾱ_k) x0 + sqrt(1 − ᾱ_k) ε` (diffusers' `DDPMScheduler.add_noise`, schedule
# `squaredcos_cap_v2`). The network learns to predict `ε` from `x_k`, `k` and the observation.

# %%
from sphinx_lab.policies.dense import DensePolicy

model = DensePolicy(cfg.policy, ds.normalizer_stats())
s = ds[picks[1]]
x0 = model.action_norm.normalize(s["action"][None])  # (1, 16, 8)
eps = torch.randn(x0.shape, generator=torch.Generator().manual_seed(0))
fig, ax = plt.subplots(figsize=(7, 3))
for k in (0, 25, 50, 75, 99):
    xk = model.noise_scheduler.add_noise(x0, eps, torch.tensor([k]))
    abar = float(model.noise_scheduler.alphas_cumprod[k])
    ax.plot(xk[0, :, 0].numpy(), label=f"k={k} (signal share sqrt(ᾱ)={abar**0.5:.2f})")
ax.set_xlabel("chunk step")
ax.set_ylabel("normalised Δx")
ax.legend(fontsize=7)
plt.show()

# %% [markdown]
# ## 3. Exercise: one DDIM step
#
# Inference runs the process backwards in 10 deterministic DDIM steps (k = 90, 80, ..., 0). Fill
# in `exercises/ddim_step.py` (the docstring has the formula), then run the check.

# %%
from sphinx_lab.exercises import load, try_check
from sphinx_lab.policies.dense import ddim_step as reference_ddim_step

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"
passed = try_check("ddim_step", solution=USE_SOLUTIONS)
ddim_step = load("ddim_step", USE_SOLUTIONS) if passed else reference_ddim_step

# with the true noise, one step from k = 50 lands exactly on the forward process at k = 40
abar = model.noise_scheduler.alphas_cumprod
x50 = model.noise_scheduler.add_noise(x0, eps, torch.tensor([50]))
x40 = model.noise_scheduler.add_noise(x0, eps, torch.tensor([40]))
step = ddim_step(x50, eps, float(abar[50]), float(abar[40]), False)
print("max |DDIM(x50, true eps) - x40| =", float((step - x40).abs().max()))
assert torch.allclose(step, x40, atol=1e-5)

# %% [markdown]
# ## 4. Train a small dense policy and read its chunks
#
# The `teach` preset (64 px, a small GroupNorm conv encoder, UNet 64/128/256, 9 M parameters)
# takes ~0.3 s a step on one CPU core; the notebook trains it briefly. Then it draws the
# predicted chunk (its cumulative Δposition, projected into the wrist image with the camera's
# intrinsics) beside the demonstrator's next 16 steps, and the predicted mode values.

# %%
steps = 10 if BUDGET == "smoke" else 600
res = train_dense(
    preset("smoke" if BUDGET == "smoke" else "teach", dataset=str(DATA), out=cfg.out, progress=False, **{"optim.steps": steps})
)
print(f"{res['steps']} steps in {res['wall_s']:.0f} s, final loss {res['final'].get('loss', float('nan')):.3f}")
from sphinx_lab.train import load_checkpoint
from sphinx_lab.train_dense import policy_from_checkpoint

policy = policy_from_checkpoint(load_checkpoint(cfg.out))

# %%
cam = spec.scene().wrist_camera()
K = cam.intrinsic() * (np.array([[1, 0, 1], [0, 1, 1], [0, 0, 1]]) * (cfg.policy.image_size / cam.width))
K[2, 2] = 1.0


def project(ee_pos, ee_quat, pts):
    """World points (N, 3) -> pixels (N, 2) of the wrist camera at this TCP pose (resized image)."""
    from sphinx_lab.spec import Pose

    T = Pose.from_arrays(ee_pos, ee_quat).matrix() @ cam.mount_pose.matrix()  # cam -> world
    pc = (np.linalg.inv(T) @ np.c_[pts, np.ones(len(pts))].T)[:3].T
    uv = (K @ (pc / pc[:, 2:3]).T).T
    return uv[:, :2]


fig, axes = plt.subplots(2, 3, figsize=(10, 6))
rng = np.random.default_rng(0)
for col, i in enumerate(picks):
    e, t = ds.step_of(i)
    obs = {"wrist_rgb": ep["wrist_rgb"][t], "ee_pos": ep["ee_pos"][t], "ee_quat": ep["ee_quat"][t], "gripper": ep["gripper"][t]}
    out = policy.predict(obs, rng=rng)
    pred = ep["ee_pos"][t] + np.cumsum(out["actions"][:, :3], axis=0)
    demo = ep["ee_pos"][t] + np.cumsum(lab[t : t + 16, :3], axis=0)
    img = ds[i]["wrist"].permute(1, 2, 0).numpy()
    ax = axes[0, col]
    ax.imshow(img)
    for path, c, name in ((demo, "lime", "demo"), (pred, "red", "predicted")):
        uv = project(ep["ee_pos"][t], ep["ee_quat"][t], path)
        ax.plot(uv[:, 0], uv[:, 1], ".-", c=c, ms=3, lw=1, label=name)
    ax.set_xlim(0, img.shape[1])
    ax.set_ylim(img.shape[0], 0)
    ax.set_title(f"step {t}", fontsize=9)
    ax.legend(fontsize=6)
    axes[1, col].plot(out["mode"], "r.-", label="predicted mode")
    axes[1, col].plot(lab[t : t + 16, 7], "g--", label="label")
    axes[1, col].set_ylim(-0.3, 2.3)
    axes[1, col].axhline(0.5, c="k", lw=0.5)
    axes[1, col].axhline(1.3, c="k", lw=0.5)
    axes[1, col].legend(fontsize=6)
plt.tight_layout()
plt.show()
assert out["actions"].shape == (cfg.policy.horizon, 8)

# %% [markdown]
# **Questions.** (1) Why does the dense policy predict a *chunk* and run 8 of its 16 actions
# open-loop instead of one action per call? (2) The mode is regressed as a real number and the
# executor thresholds it at 0.5 and 1.3 (notebook 09): what would go wrong with a single
# threshold? (3) The policy never sees the point cloud. What does it gain from the wrist camera
# in the last centimetre, and what does it lose when the object leaves the wrist camera's view?
