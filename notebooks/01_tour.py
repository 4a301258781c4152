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
# # 01 · A tour of sphinx-lab: hybrid imitation learning and the kit's data flow
#
# **Learning goal.** Know what *hybrid* imitation learning is, what SPHINX adds to it (salient
# points), and which part of this kit does what, from a task file to an ablation table.
#
# **Time.** About 15 minutes. Runs in a few seconds (no simulator).
#
# ## Hybrid imitation learning in one paragraph
#
# A standard imitation-learning policy outputs one *dense* action `a_t` (an end-effector pose) every
# control step. Long tasks then need hundreds of predictions, and small errors compound. A
# **hybrid** policy first predicts a **mode** `m_t ∈ {waypoint, dense, terminate}`:
#
# * in **waypoint** mode it outputs one far-away target pose `w_t` (a *waypoint*); a simple
#   controller `C` turns it into `k` interpolated dense actions (at most 1 cm per step);
# * in **dense** mode it outputs dense actions for the precise parts (inserting, aligning);
# * **terminate** ends the episode.
#
# **SPHINX** (Salient Point-based Hybrid ImitatioN and eXecution) makes the waypoint policy read a
# point cloud and predict, for every point, (1) how *salient* it is (is this the mug handle?) and
# (2) the offset from that point to the waypoint. The waypoint is read out from the most salient
# points, so the prediction is anchored to the object, not to memorised coordinates. The dense
# policy (a diffusion policy on the wrist camera) takes over near the object.
#
# A recorded step is `(o_t, a_t, m_t, [w_t', z_t'])`: observation, action, mode, and in waypoint
# mode the waypoint `w_t'` given at step `t'` and its salient point `z_t'`.

# %%
import os

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks every notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")

import matplotlib.pyplot as plt
import numpy as np

import sphinx_lab
from sphinx_lab.data.format import STEP_FIELDS
from sphinx_lab.sim import render_device

print("sphinx-lab", sphinx_lab.__version__, "| budget:", BUDGET)
dev = render_device.detect()  # inspects the machine only, no Vulkan call
print("ManiSkill render device:", dev.kind, "-", dev.detail)

# %% [markdown]
# ## The data flow of the kit
#
# Every arrow below is a file format or a Python interface, and every box one module:
#
# * **task** (`tasks/<name>.py`): the scene as primitives, the randomisation, the success test and
#   a *scripted hybrid demonstrator* (`solve`). No simulator code, so one task runs on both backends.
# * **backend** (`sphinx_lab/sim/`): ManiSkill3/SAPIEN (main) or PyBullet (light, ~3× faster on a CPU).
# * **recorder**: runs the demonstrator through the linear controller and records every step.
# * **dataset** (`sphinx_lab/data/format.py`): one HDF5 file, one group per episode.
# * **waypoint dataset** (`sphinx_lab/data/waypoint_dataset.py`): picks training samples (temporal
#   augmentation), computes salient labels, augments.
# * **policy + training** (`sphinx_lab/policies/waypoint.py`, `sphinx_lab/train.py`).
# * **evaluation** in closed loop in the simulator, and **ablations** (`ablations/`) that sweep
#   a grid of configurations and write a report next to the paper's numbers.

# %%
stages = [
    ("task spec\ntasks/can.py", "scene · randomisation\nsuccess · solve()"),
    ("backend\nsim/maniskill | pybullet", "reset · apply · capture"),
    ("recorder +\ncontroller C", "(o_t, a_t, m_t, w_t', z_t')"),
    ("hybrid dataset\ndata/<task>.h5", "HDF5, one group\nper episode"),
    ("waypoint dataset", "temporal aug. · soft\nsalient labels · FPS"),
    ("policy + training\ntrain.py", "SPHINX / Vanilla\nAdam · EMA"),
    ("evaluation\nclosed loop", "success rate"),
    ("ablation report\nablations/", "table vs the paper"),
]
fig, ax = plt.subplots(figsize=(13, 3.2))
for i, (title, sub) in enumerate(stages):
    x = i * 1.6
    ax.add_patch(plt.Rectangle((x, 0), 1.35, 1.0, fc="#e8f0fb", ec="#2a5caa"))
    ax.text(x + 0.675, 0.68, title, ha="center", va="center", fontsize=8.5, weight="bold")
    ax.text(x + 0.675, 0.25, sub, ha="center", va="center", fontsize=7.5)
    if i + 1 < len(stages):
        ax.annotate("", xy=(x + 1.6, 0.5), xytext=(x + 1.35, 0.5), arrowprops=dict(arrowstyle="->"))
ax.set_xlim(-0.1, len(stages) * 1.6)
ax.set_ylim(-0.1, 1.1)
ax.axis("off")
ax.set_title("task → demonstrator → dataset → policy → training → evaluation → ablation report")
plt.show()

# %% [markdown]
# ## The tasks
#
# Three tabletop tasks with a Franka Panda, built from primitives so that nothing needs a download.
# Each task's docstring follows ManiSkill's convention (description, randomisations, success,
# and here also the salient points the demonstrator clicks).

# %%
from sphinx_lab import tasks

for name in tasks.names():
    spec = tasks.get(name)
    doc = (type(spec).__doc__ or "").strip().splitlines()
    scene = spec.scene()
    print(
        f"{name:<8} max {spec.max_steps} steps · bodies: {[b.name for b in scene.bodies]}"
        f" · articulations: {[a.name for a in scene.articulations]} · cameras: {[c.name for c in scene.cameras]}"
    )
print()
print(type(tasks.get("can")).__doc__)

# %% [markdown]
# ## One recorded step
#
# The dataset stores these fields per step (see `docs/dataset_format.md`). `mode` is 0 waypoint,
# 1 dense, 2 terminate; `waypoint` is the target `w_t'` (position, tool Euler angles, gripper);
# `segment_start` is `t'` and `segment_len` is `k_t'`; `salient` is the click `z_t'`.

# %%
for k, (dtype, shape) in STEP_FIELDS.items():
    print(f"{k:<14} {np.dtype(dtype).name:<8} per-step shape {shape if shape is not None else '(from data)'}")

# %% [markdown]
# ## A toy hybrid trajectory
#
# Before touching a simulator, here is what the linear controller does with three waypoints in
# the plane, followed by a short dense segment: each waypoint becomes `k` steps of at most
# `delta` = 1 cm, and `k` depends on the distance. (You will implement one controller step
# yourself in notebook 03.)

# %%
from sphinx_lab.controller import linear_step

q_id = np.array([1.0, 0.0, 0.0, 0.0])  # no rotation in this toy
waypoints = [np.array([0.10, 0.05, 0.0]), np.array([0.10, 0.20, 0.0]), np.array([0.25, 0.22, 0.0])]
p = np.zeros(3)
path, modes, ks = [p.copy()], [0], []
for w in waypoints:
    k = 0
    while not np.allclose(p, w):
        p, _ = linear_step(p, q_id, w, q_id, delta=0.01, max_rot=0.1)
        path.append(p.copy())
        modes.append(0)
        k += 1
    ks.append(k)
rng = np.random.default_rng(0)
for _ in range(8):  # a dense segment: small hand-made corrections
    p = p + np.array([0.004, -0.003, 0.0]) + rng.normal(scale=0.001, size=3) * [1, 1, 0]
    path.append(p.copy())
    modes.append(1)
path = np.array(path)
modes = np.array(modes)
fig, ax = plt.subplots(figsize=(5, 4))
for m, c, lab in [(0, "tab:blue", "waypoint-mode steps"), (1, "tab:orange", "dense steps")]:
    ax.plot(path[modes == m, 0], path[modes == m, 1], ".", color=c, label=lab)
ax.plot(*np.array(waypoints)[:, :2].T, "k*", ms=14, label="waypoints")
ax.set_aspect("equal")
ax.legend()
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_title(f"k per waypoint: {ks}")
plt.show()
print("steps per waypoint k:", ks, "= ceil(distance / 1 cm)")

# %% [markdown]
# ## The notebooks and exercises
#
# | notebook | topic | exercise |
# |---|---|---|
# | 02 | tasks and scripted demonstrators, images and clouds | |
# | 03 | anatomy of a hybrid episode: modes, segments, k | `linear_step` |
# | 04 | salient points: the soft label map, the radius r | `soft_salient_target` |
# | 05 | the waypoint transformer: tokens, heads, losses | `offset_loss`, `topk_readout` |
# | 06 | temporal augmentation | `temporal_aug_indices` |
# | 07 | ablation tables against the paper | |
#
# Each exercise is a file `exercises/<name>.py` with a `YOUR CODE HERE` box; check it with
# `python -m sphinx_lab.exercises check <name>`.

# %%
from sphinx_lab.exercises import EXERCISES

for name, ex in EXERCISES.items():
    print(f"{name:<22} {ex.title:<45} -> notebook {ex.notebook}")
