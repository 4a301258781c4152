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
# # 03 · Anatomy of a hybrid episode
#
# **Learning goal.** Read a recorded hybrid episode field by field: the modes timeline, the
# waypoint segments, the interpolated steps inside a segment and the segment length `k_t'`.
# Implement one step of the linear controller and use it to reproduce the recorded actions.
#
# **Time.** About 35 minutes (20 of them for the exercise); runs in under a minute.
#
# In the paper's notation a waypoint `w_t'` given at step `t'` is executed by the controller as
# `k_t'` interpolated actions `a_t', …, a_t'+k_t'-1`, and every one of those steps is recorded as
# `(o_t, a_t, waypt, w_t', z_t')`: the observation *changes*, the waypoint label does not.

# %%
import os

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)

import matplotlib.pyplot as plt
import numpy as np

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.controller import ControllerConfig, steps_for
from sphinx_lab.data.format import MODE_NAMES
from sphinx_lab.recorder import record_episode
from sphinx_lab.sim.base import SimConfig, make_backend

TASK, SEED = "can", 0
spec = tasks.get(TASK)
sim = make_backend("pybullet", spec, SimConfig(num_points=256 if BUDGET == "smoke" else 512))
ctl_cfg = ControllerConfig()
ep, info = record_episode(sim, spec, SEED, ctl_cfg)
s = ep.steps
T = ep.num_steps
print(f"{TASK} seed {SEED}: {T} steps, success={info['success']}")
for seg in info["segments"]:
    print(f"  {seg['name']:<12} {seg['kind']:<8} k={seg['k']:<3} reached={seg['reached']}")

# %% [markdown]
# ## The modes timeline
#
# Each row of the dataset is one control step. `mode` tells which policy acted; `segment_id`,
# `segment_start` (= `t'`) and `segment_len` (= `k_t'`) locate the step inside its segment.
# These tasks are demonstrated in waypoint mode only (like the paper's Robomimic tasks), so the
# timeline is waypoint segments and a final *terminate* step.

# %%
mode, seg_id = s["mode"], s["segment_id"]
colors = {0: "tab:blue", 1: "tab:orange", 2: "tab:red"}
fig, axs = plt.subplots(3, 1, figsize=(12, 5.5), sharex=True, gridspec_kw=dict(height_ratios=[1, 2, 2]))
for t in range(T):
    axs[0].axvspan(t, t + 1, color=colors[int(mode[t])], lw=0)
starts = np.unique(s["segment_start"])
for t0 in starts:
    for ax in axs:
        ax.axvline(t0, color="k", lw=0.6)
    if seg_id[t0] < len(info["segments"]):
        axs[0].text(t0 + 0.5, 0.5, info["segments"][seg_id[t0]]["name"], fontsize=8, va="center", color="w")
axs[0].set_yticks([])
axs[0].set_title("mode per step: " + ", ".join(f"{MODE_NAMES[m]} ({c[4:]})" for m, c in colors.items()))
pos_err = np.linalg.norm(s["waypoint"][:, :3] - s["ee_pos"], axis=1)  # measured TCP -> this step's waypoint
cmd_err = np.linalg.norm(s["waypoint"][:, :3] - s["action"][:, :3], axis=1)  # commanded target -> waypoint
axs[1].plot(pos_err * 100, label="measured TCP to waypoint")
axs[1].plot(cmd_err * 100, "--", label="commanded target to waypoint")
axs[1].set_ylabel("cm")
axs[1].legend()
axs[2].plot(s["gripper"], label="measured gripper opening")
axs[2].step(np.arange(T), s["action"][:, 7], where="post", label="gripper command")
axs[2].set_ylabel("open = 1")
axs[2].set_xlabel("step t")
axs[2].legend()
plt.show()

# %% [markdown]
# Read the middle panel segment by segment: the *commanded* target (dashed) moves towards the
# waypoint by 1 cm per step, a straight line, until it sits on the waypoint; the *measured* TCP
# follows with a lag; the controller then holds until the arm is within 5 mm (the *reached*
# test). When the waypoint changes the gripper, the controller holds still a few more steps while
# the fingers close or open (bottom panel).
#
# ## What makes up k?
#
# `k_t'` counts every control step of the segment: interpolation steps
# (`ceil(max(distance / delta, angle / max_rot))`), hold steps until the arm has reached the
# waypoint, and the gripper's settle steps.

# %%
print(f"{'segment':<12} {'k':>4} {'interp.':>8} {'hold':>5} {'gripper':>8}  distance")
prev_p, prev_q = s["ee_pos"][0].astype(np.float64), s["ee_quat"][0].astype(np.float64)
prev_g = 1.0
rows = []
for sid, seg in enumerate(info["segments"]):
    t0 = int(np.flatnonzero(seg_id == sid)[0])
    k = int(s["segment_len"][t0])
    wp = s["waypoint"][t0].astype(np.float64)
    tq = G.tool_euler_to_quat(wp[3:6])
    d, ang = float(np.linalg.norm(wp[:3] - prev_p)), float(G.quat_angle(prev_q, tq))
    n_interp = steps_for(d, ang, ctl_cfg)
    n_grip = ctl_cfg.settle_steps if abs(wp[6] - prev_g) > ctl_cfg.gripper_eps else 0
    n_hold = k - n_interp - n_grip
    rows.append((seg["name"], k, n_interp, n_hold, n_grip))
    print(f"{seg['name']:<12} {k:>4} {n_interp:>8} {n_hold:>5} {n_grip:>8}  {d * 100:.1f} cm, {ang:.2f} rad")
    prev_p, prev_q, prev_g = wp[:3], tq, wp[6]
assert all(r[3] >= 0 for r in rows), "k must be at least the interpolation + gripper steps"

# %% [markdown]
# The recorded segment lengths agree with `k = interpolation + hold + gripper` with every part
# non-negative. Hold steps appear only when the arm still lags more than the 5 mm tolerance
# behind the waypoint once the command has arrived; PyBullet's arm here tracks the 1 cm-per-step
# line closely enough that they are rare. Try `ControllerConfig(pos_tol=0.001)` to see them.
#
# ## The wrist camera at the start of each segment
#
# Every step stores the full observation (cloud *and* wrist image), whatever the mode, so one
# dataset serves the waypoint policy (clouds) and the dense policy (wrist images).

# %%
fig, axs = plt.subplots(1, len(starts), figsize=(2.6 * len(starts), 2.8))
for ax, t0 in zip(np.atleast_1d(axs), starts):
    ax.imshow(s["wrist_rgb"][t0])
    ax.axis("off")
    ax.set_title(f"t'={t0} {MODE_NAMES[int(mode[t0])]}", fontsize=8)
plt.show()

# %% [markdown]
# ## Exercise: one step of the linear controller
#
# Open `exercises/linear_step.py` and fill in the `YOUR CODE HERE` box. The next cell checks your
# function against the library's reference on random and edge-case poses: it prints `PASS`, or
# `NOT YET` with the input, the expected value and what your function returned.
# Set `USE_SOLUTIONS = True` to run the solution from `exercises/solutions/` instead.

# %%
from sphinx_lab.controller import linear_step as reference_linear_step
from sphinx_lab.exercises import load, try_check

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"  # True: run exercises/solutions/ instead of your stub
passed = try_check("linear_step", solution=USE_SOLUTIONS)
linear_step = load("linear_step", USE_SOLUTIONS) if passed else reference_linear_step
print("using", "your function" if passed and not USE_SOLUTIONS else ("the solution" if passed else "the library's reference"))

# %% [markdown]
# ## Reproduce the recorded actions
#
# The controller starts each segment from the last *commanded* pose (the previous waypoint) and
# calls `linear_step` once per interpolation step. With your `linear_step`, regenerate the
# commanded positions of every segment from the recorded waypoints alone and compare them with
# the recorded `action` column.

# %%
start_p, start_q = s["ee_pos"][0].astype(np.float64), s["ee_quat"][0].astype(np.float64)
errs, replay = [], np.full((T, 3), np.nan)
for sid, seg in enumerate(info["segments"]):
    t0 = int(np.flatnonzero(seg_id == sid)[0])
    wp = s["waypoint"][t0].astype(np.float64)
    tp, tq = wp[:3], G.tool_euler_to_quat(wp[3:6])
    p, q = start_p, start_q
    n = steps_for(float(np.linalg.norm(tp - p)), float(G.quat_angle(q, tq)), ctl_cfg)
    for i in range(n):  # the interpolation steps of this segment
        p, q = linear_step(p, q, tp, tq, ctl_cfg.delta * ctl_cfg.speed, ctl_cfg.max_rot * ctl_cfg.speed)
        replay[t0 + i] = p
        errs.append(np.linalg.norm(p - s["action"][t0 + i, :3]))
    start_p, start_q = tp, tq
print(f"{len(errs)} interpolation steps replayed; max difference to the recorded commands: {max(errs) * 1000:.4f} mm")
assert max(errs) < 1e-4, "the replayed commands should match the recording (float32 storage: ~1e-6 m)"

fig, ax = plt.subplots(figsize=(10, 3))
ax.plot(s["action"][:, 0], label="recorded command x")
ax.plot(replay[:, 0], "k.", ms=3, label="replayed with linear_step")
ax.plot(s["ee_pos"][:, 0], label="measured TCP x", alpha=0.7)
ax.set_xlabel("step t")
ax.set_ylabel("x (m)")
ax.legend()
plt.show()

# %% [markdown]
# **Questions.**
# 1. Why is `k` of the *grasp* segment larger than its distance in centimetres?
# 2. With the 2× controller of the paper's speed experiment (`speed=2`, 2 cm per step), which
#    parts of `k` shrink and which do not?
# 3. The waypoint label is constant over a segment while the observation changes. Which steps of
#    a segment would you trust as extra training samples for the waypoint policy? (Notebook 06.)

# %%
sim.close()
