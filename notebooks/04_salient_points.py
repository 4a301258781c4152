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
# # 04 · Salient points and the soft label map
#
# **Learning goal.** Turn the demonstrator's 3-D click into the soft label map the salient head
# is trained on, on a real recorded cloud; see what the radius `r` does to it, and why a soft map
# is a better target than a hard one-hot point. Implement the soft target yourself.
#
# **Time.** About 30 minutes (20 of them for the exercise); runs in under a minute.
#
# The paper (section 3.2): with `c_k` the clicked point and `r` a radius (5 cm),
# `p_i ∝ (r − ‖c_i − c_k‖)` inside the radius and 0 outside, and the salient head is trained
# with the cross entropy `L_salient = −Σ_i p_i log p̂_i`. (The printed eq. 1 reads `∝ ‖c_i − c_k‖`;
# the text says the probability *decreases* with distance, and the authors' code uses `r − d`.)

# %%
import os

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)

import matplotlib.pyplot as plt
import numpy as np
import torch

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.recorder import record_episode
from sphinx_lab.sim.base import SimConfig, make_backend

TASK, SEED = "can", 0
spec = tasks.get(TASK)
sim = make_backend("pybullet", spec, SimConfig(num_points=1024 if BUDGET == "smoke" else 2048))
ep, info = record_episode(sim, spec, SEED)
sim.close()
s = ep.steps
names = [seg["name"] for seg in info["segments"]]
starts = [int(np.flatnonzero(s["segment_id"] == i)[0]) for i in range(len(names))]  # t' of each waypoint
print(f"recorded {ep.num_steps} steps, success={info['success']}; waypoints {dict(zip(names, starts))}")

# %% [markdown]
# ## The click and the cloud
#
# Take the observation at `t'` of the *grasp* waypoint: the cloud the policy sees when it must
# predict that waypoint, and the click `z_t'` on the can's top. The click is a 3-D point on the
# object's surface; the cloud is a sample of that surface, so the click rarely coincides with a
# cloud point.

# %%
t = starts[names.index("grasp")]
n = int(s["points_count"][t])
xyz = s["points_xyz"][t][: min(n, len(s["points_xyz"][t]))].astype(np.float32)  # (N, 3)
rgb = s["points_rgb"][t][: len(xyz)] / 255.0  # (N, 3)
click = s["salient"][t].astype(np.float32)  # (3,)
i_near, d_near = G.nearest_index(xyz, click)
print(f"cloud of {len(xyz)} points; click {np.round(click, 3)}; nearest cloud point {d_near * 1000:.1f} mm away")

# %% [markdown]
# ## Exercise: the soft salient target
#
# Open `exercises/soft_salient_target.py` and fill in the box. The check compares your function
# with the kit's own `soft_salient_target_np` (in `sphinx_lab/data/waypoint_dataset.py`); then the rest of this notebook uses your
# function (or the reference while your check does not pass yet).

# %%
from sphinx_lab.exercises import load, reference, try_check

reference_soft_salient_target = reference("soft_salient_target")

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"  # True: run exercises/solutions/ instead of your stub
passed = try_check("soft_salient_target", solution=USE_SOLUTIONS)
soft_salient_target = load("soft_salient_target", USE_SOLUTIONS) if passed else reference_soft_salient_target
print("using", "your function" if passed and not USE_SOLUTIONS else ("the solution" if passed else "the library's reference"))


def soft_map(xyz, click, r):
    """numpy (N, 3), (3,) -> (N,) with the chosen soft_salient_target (which works on batches)."""
    return soft_salient_target(torch.as_tensor(xyz)[None], torch.as_tensor(click)[None], r)[0].numpy()


# %% [markdown]
# ## The label map at r = 5 cm
#
# Points within 5 cm of the click share the probability mass, most of it near the click. The top
# view (right) zooms in around the click.

# %%
p = soft_map(xyz, click, 0.05)  # (N,)
assert abs(p.sum() - 1) < 1e-5 and (p >= 0).all()
on = p > 0
fig = plt.figure(figsize=(13, 5))
ax = fig.add_subplot(1, 2, 1, projection="3d")
ax.scatter(*xyz[~on].T, c=rgb[~on], s=2, alpha=0.4, depthshade=False)
sc = ax.scatter(*xyz[on].T, c=p[on], cmap="Reds", s=12, depthshade=False)
ax.scatter(*click, color="magenta", marker="*", s=150)
ax.view_init(elev=35, azim=-150)
ax.set_title(f"soft map, r = 5 cm: {on.sum()} points with p > 0")
fig.colorbar(sc, ax=ax, shrink=0.6, label="p_i")
ax2 = fig.add_subplot(1, 2, 2)
near = np.linalg.norm(xyz[:, :2] - click[:2], axis=1) < 0.09
ax2.scatter(*xyz[near & ~on, :2].T, c="lightgrey", s=10)
ax2.scatter(*xyz[near & on, :2].T, c=p[near & on], cmap="Reds", s=25)
ax2.plot(*click[:2], "m*", ms=15)
ax2.add_patch(plt.Circle(click[:2], 0.05, fill=False, ls="--"))
ax2.set_aspect("equal")
ax2.set_title("top view around the click (dashed: r)")
plt.show()

# %% [markdown]
# ## The effect of the radius r
#
# A small `r` makes the map close to a one-hot point (few points carry all the mass); a large
# `r` spreads it over the whole object and beyond, onto the table edge, the gripper or the bin.
# The *effective number of salient points* `1 / Σ p_i²` summarises the spread.

# %%
radii = [0.01, 0.025, 0.05, 0.1, 0.2]
fig, axs = plt.subplots(1, len(radii), figsize=(3.2 * len(radii), 3.3))
stats = []
for ax, r in zip(axs, radii):
    pr = soft_map(xyz, click, r)
    onr = pr > 0
    stats.append((r, int(onr.sum()), float(1 / np.sum(pr**2)), float(pr.max())))
    ax.scatter(*xyz[~onr, :2].T, c="lightgrey", s=3)
    ax.scatter(*xyz[onr, :2].T, c=pr[onr], cmap="Reds", s=6)
    ax.plot(*click[:2], "m*", ms=10)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"r = {r * 100:g} cm\n{onr.sum()} pts, eff. {1 / np.sum(pr**2):.1f}", fontsize=9)
plt.show()
print(f"{'r (cm)':>7} {'p>0':>5} {'effective':>9} {'max p':>7}")
for r, k, eff, mx in stats:
    print(f"{r * 100:>7g} {k:>5} {eff:>9.1f} {mx:>7.3f}")
assert all(a[1] <= b[1] for a, b in zip(stats, stats[1:])), "a larger radius never labels fewer points"

# %% [markdown]
# ## Why soft? Label stability under a slightly different click
#
# A human clicks a few millimetres differently every time. Jitter the click by 3 mm and compare
# the targets: with a hard one-hot target (the nearest point) the label often jumps to *another*
# point, a contradiction for the classifier; the soft map barely changes. We measure the change
# by the total-variation distance `½ Σ |p − p'|` (0 = identical, 1 = disjoint).

# %%
rng = np.random.default_rng(0)
n_trials = 20 if BUDGET == "smoke" else 100
tv_soft, tv_hard = [], []
p0 = soft_map(xyz, click, 0.05)
h0 = np.zeros(len(xyz))
h0[i_near] = 1
for _ in range(n_trials):
    c2 = click + rng.normal(scale=0.003, size=3).astype(np.float32)
    tv_soft.append(0.5 * np.abs(soft_map(xyz, c2, 0.05) - p0).sum())
    h = np.zeros(len(xyz))
    h[G.nearest_index(xyz, c2)[0]] = 1
    tv_hard.append(0.5 * np.abs(h - h0).sum())
print(
    f"3 mm click jitter, {n_trials} trials: mean TV distance soft (r=5 cm) {np.mean(tv_soft):.3f}, "
    f"hard one-hot {np.mean(tv_hard):.3f}"
)
fig, ax = plt.subplots(figsize=(5, 3))
ax.hist([tv_soft, tv_hard], bins=10, range=(0, 1), label=["soft, r = 5 cm", "hard one-hot"])
ax.set_xlabel("TV distance to the un-jittered target")
ax.legend()
plt.show()

# %% [markdown]
# ## Every waypoint of the episode
#
# The same construction for each waypoint's observation and click. The grasp and lift waypoints
# share the can's top as salient point; the place waypoints use the bin floor.

# %%
fig, axs = plt.subplots(1, len(starts), figsize=(3.2 * len(starts), 3.4))
for ax, name, t0 in zip(axs, names, starts):
    X = s["points_xyz"][t0].astype(np.float32)
    c = s["salient"][t0].astype(np.float32)
    pm = soft_map(X, c, 0.05)
    ax.scatter(*X[pm == 0, :2].T, c="lightgrey", s=2)
    ax.scatter(*X[pm > 0, :2].T, c=pm[pm > 0], cmap="Reds", s=6)
    ax.plot(*c[:2], "m*", ms=10)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f"{name} (t'={t0})", fontsize=9)
plt.show()

# %% [markdown]
# **Questions.**
# 1. At which radius does the map start to include points that are not on the can? What would
#    the policy learn from them?
# 2. The dataset computes the labels on the stored cloud *before* farthest-point sampling and
#    gathers them with the sampled points (then renormalises). Why not compute them after?
# 3. What happens to the offset loss (notebook 05) when `r` is very large?
