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
# # 10 · Why waypoints? SPHINX against DP on the same data
#
# **Learning goal.** See why a waypoint policy learns from few demonstrations what a dense-only
# policy struggles with: count what each one learns from and how many decisions it must get
# right per episode; train SPHINX and Diffusion Policy (DP, the paper's image baseline) on the
# *same* demonstrations; run both through the *same* executor; and read their rollouts as paths
# over the point cloud.
#
# **Time.** About 30 minutes; runs in about 5 minutes (`teach`) or about a minute (`smoke`).
#
# Both policies come from the kit: SPHINX's waypoint policy (`sphinx_lab/policies/waypoint.py`)
# and DP (`sphinx_lab/policies/dp.py`, docs/baselines.md), which shares SPHINX's dense
# machinery (the same diffusion UNet, trainer and evaluator), so the difference you see is the
# method, not the plumbing. The models here are tiny and trained for minutes: they will not reach
# the paper's numbers (Can, 20 demos: SPHINX 93.5 %, DP 67.5 %). The lesson is the mechanics and
# the data-efficiency argument; the `waypoint` ablation (`python -m ablations.run waypoint`)
# measures the rates.

# %%
import os
import time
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
from sphinx_lab import train as train_waypoint
from sphinx_lab import train_baselines as baselines
from sphinx_lab.data.dense_dataset import action_labels
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.waypoint_dataset import temporal_aug_indices
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate

torch.set_num_threads(1)  # one thread is fastest on a shared 2-core machine
TASK = "can"
DEMOS = 2 if BUDGET == "smoke" else 8
STEPS = 10 if BUDGET == "smoke" else 300  # optimizer steps, the same for both policies
PRESET = "smoke" if BUDGET == "smoke" else "teach"
spec = tasks.get(TASK)


def make_dataset(demos: int) -> Path:
    """``demos`` scripted Can demos (PyBullet, seeds 0, 1, ...) that also store the two external
    cameras' images (``store_external_rgb``: DP sees them; SPHINX uses the cloud). Resumable."""
    path = OUT / "data" / f"{TASK}_pybullet_{demos}demos_rgb.h5"
    generate(
        GenerateConfig(
            task=TASK,
            backend="pybullet",
            episodes=demos,
            seed=0,
            out=str(path),
            num_points=1024,
            store_external_rgb=True,
            progress=False,
        )
    )
    return path


t0 = time.time()
DATA = make_dataset(DEMOS)
hd = HybridDataset(str(DATA))
ep = hd.load(0)
print(f"{len(hd)} demos in {time.time() - t0:.0f} s; episode 0: {ep.num_steps} steps, cameras {hd.external_cameras(0)}")

# %% [markdown]
# ## 1. One demonstration, two views of it
#
# SPHINX sees the fused point cloud and is asked, a handful of times per episode, *where to go
# next* (a waypoint, anchored to a salient point on an object). DP sees the three camera images
# and is asked, every 8 control steps, for the *next 16 small motions*. Below: what each
# observes at the first step.

# %%
fig = plt.figure(figsize=(13, 3.6))
for i, (name, img) in enumerate(
    [("cam_left", ep["rgb_cam_left"][0]), ("cam_right", ep["rgb_cam_right"][0]), ("wrist", ep["wrist_rgb"][0])]
):
    ax = fig.add_subplot(1, 4, i + 1)
    ax.imshow(img)
    ax.set_title(f"DP sees: {name}", fontsize=9)
    ax.axis("off")
ax = fig.add_subplot(1, 4, 4, projection="3d")
n = int(ep["points_count"][0])
xyz, rgb = ep["points_xyz"][0][:n], ep["points_rgb"][0][:n] / 255.0
ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=1)
ax.set_title("SPHINX sees: the cloud", fontsize=9)
plt.tight_layout()
plt.show()

# %% [markdown]
# ## 2. The data-efficiency argument, counted
#
# Per demo, count the samples and the *decisions* each policy must get right in an episode, and
# the size of what it predicts. A waypoint is a decimetre or two away and is chosen a handful of
# times per episode; a dense action is one control step's motion, about ten times smaller, and
# DP's chunks must come out right call after call, each error carried into the next observation
# (compounding errors). (A dense action is the commanded target minus the *measured* TCP, which
# lags the command while the arm moves: notebook 08.)

# %%
rows = []
for i in range(len(hd)):
    e = hd.load(i, fields=("mode", "segment_start", "segment_len", "waypoint", "ee_pos", "ee_quat", "action"))
    m = e["mode"].astype(int)
    starts = np.flatnonzero((e["segment_start"] == np.arange(len(m))) & (m == 0))  # the waypoint decisions t'
    ta = temporal_aug_indices(m, e["segment_start"], e["segment_len"], 0.2)
    hops = np.linalg.norm(np.diff(np.r_[e["ee_pos"][:1], e["waypoint"][starts, :3]], axis=0), axis=1)
    lab = action_labels(e["ee_pos"], e["ee_quat"], e["action"], m)
    rows.append((len(m), len(starts), len(ta), 100 * hops.mean(), 1000 * np.linalg.norm(lab[:, :3], axis=1).mean()))
r = np.array(rows, float).mean(0)
chunk_calls = r[0] / 8
print(f"per demo (mean of {len(hd)}): {r[0]:.0f} control steps")
print(f"  SPHINX: {r[1]:.1f} waypoint decisions, {r[2]:.0f} training samples with temporal augmentation (alpha 0.2),")
print(f"          each target on average {r[3]:.1f} cm away")
print(f"  DP:     {r[0]:.0f} training samples (every step), {chunk_calls:.0f} chunk calls per episode,")
print(f"          each action on average {r[4]:.1f} mm")
print(
    f"decisions per episode: SPHINX {r[1]:.0f} vs DP {chunk_calls:.0f} ({chunk_calls / max(r[1], 1):.1f}x more chances to drift)"
)
assert r[1] < chunk_calls and r[3] * 10 > r[4]  # fewer, larger decisions

# %% [markdown]
# DP has *more* samples per demo (every step), but they are strongly correlated (neighbouring
# steps look alike) and each is a tiny motion whose error the next step inherits. SPHINX has few
# samples, but each one is a whole decision, and its position is read off a point of the cloud
# (the salient point) plus a small offset: a spatially grounded target that generalises across
# object positions instead of a regression from pixels. That is the paper's claim for why
# SPHINX needs fewer demos.

# %% [markdown]
# ## 3. Train both on the same data
#
# The same dataset file, the same number of optimizer steps (and both evaluate their EMA weights).
# SPHINX: the waypoint policy's preset; DP: `sphinx-lab train dp` (three cameras at 64 px, one
# small GroupNorm conv encoder per camera, the dense policy's UNet).

# %%
runs = OUT / "runs" / f"why_waypoints_{BUDGET}"
t0 = time.time()
common = dict(dataset=str(DATA), progress=False, threads=1, **{"optim.steps": STEPS})
res_sphinx = train_waypoint.run(train_waypoint.preset(PRESET, out=str(runs / "sphinx"), **common))
t1 = time.time()
res_dp = baselines.run_dp(baselines.preset("dp", PRESET, out=str(runs / "dp"), **common))
t2 = time.time()
for name, res, dt in (("SPHINX", res_sphinx, t1 - t0), ("DP", res_dp, t2 - t1)):
    print(
        f"{name:7s} {res['parameters'] / 1e6:.2f} M parameters, {res['steps']} steps in {dt:.0f} s, "
        f"final loss {res['final'].get('loss', float('nan')):.3f}"
    )

# %% [markdown]
# ## 4. One rollout each, from the same initial state
#
# Both run through `sphinx_lab.hybrid.rollout`, the executor `sphinx-lab eval` uses: SPHINX in
# waypoint mode (capture the cloud, predict a waypoint, let the controller reach it), DP in dense
# mode for the whole episode (render the cameras, predict a chunk, run 8 actions), within the
# task's step cap. A thin wrapper around the simulator records the TCP position after every
# control step, so we can draw both paths over the first observation's cloud.

# %%
from sphinx_lab.evaluate import controller_config
from sphinx_lab.hybrid import HybridConfig
from sphinx_lab.hybrid import rollout as hybrid_rollout
from sphinx_lab.sim.base import SimConfig, make_backend
from sphinx_lab.spec import WaypointSegment
from sphinx_lab.trainer import load_checkpoint


class PathRecorder:
    """The simulator, plus the TCP position after reset and after every control step."""

    def __init__(self, sim):
        self.sim, self.path = sim, []

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def reset(self, seed):
        state = self.sim.reset(seed)
        self.path = [state.ee_pose.pa.copy()]
        return state

    def apply(self, *args, **kwargs):
        info = self.sim.apply(*args, **kwargs)
        self.path.append(self.sim.get_state().ee_pose.pa.copy())
        return info


SEED = 100_000  # an evaluation seed, far from the demos' seeds
ck_s, ck_d = load_checkpoint(str(runs / "sphinx")), load_checkpoint(str(runs / "dp"))
sphinx = train_waypoint.policy_from_checkpoint(ck_s)
dp = baselines.dp_policy_from_checkpoint(ck_d)
ctl = controller_config(ck_s["controller"], 1.0)
sim = PathRecorder(make_backend("pybullet", spec, SimConfig(num_points=1024, external_rgb=True)))
state0 = sim.reset(SEED)
obs0 = sim.capture()  # the first observation's cloud, for the plot
rec_s = hybrid_rollout(sim, sphinx, ctl, SEED, spec.max_steps, 15, np.random.default_rng(0))
path_s = np.array(sim.path)
rec_d = hybrid_rollout(
    sim, None, ctl, SEED, spec.max_steps, 15, np.random.default_rng(0), dense_policy=dp, hybrid=HybridConfig(start_mode="dense")
)
path_d = np.array(sim.path)
sim.close()
for name, rec in (("SPHINX", rec_s), ("DP", rec_d)):
    print(
        f"{name:7s} success={rec['success']} reason={rec['reason']} steps={rec['steps']} "
        f"waypoint decisions={rec['decisions']} dense chunks={rec['dense_calls']} modes={rec['mode_steps']}"
    )
assert rec_d["mode_steps"]["dense"] == rec_d["steps"] and rec_d["decisions"] == 0  # DP: dense-only

# %%
n = int(obs0.points_count)
xyz, rgb = np.asarray(obs0.points_xyz)[:n], np.asarray(obs0.points_rgb)[:n] / 255.0
fig = plt.figure(figsize=(8, 6.5))
ax = fig.add_subplot(111, projection="3d")
ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=2, alpha=0.5)
ax.plot(*path_s.T, c="tab:blue", lw=2, label=f"SPHINX ({'success' if rec_s['success'] else rec_s['reason']})")
wps = np.array([d["pos"] for d in rec_s["waypoints"] if d["mode"] == "waypoint"]).reshape(-1, 3)
ax.scatter(*wps.T, c="tab:blue", marker="*", s=120, label="SPHINX's waypoints")
ax.plot(*path_d.T, c="tab:orange", lw=2, label=f"DP ({'success' if rec_d['success'] else rec_d['reason']})")
ax.scatter(*path_s[0], c="k", s=40, label="start")
demo = np.array([sg.pose.pa for sg in spec.solve(state0, spec.demo_rng(SEED)) if isinstance(sg, WaypointSegment)])
ax.scatter(*demo.reshape(-1, 3).T, c="k", marker="x", s=60, label="the demonstrator's waypoints")
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_zlabel("z (m)")
ax.set_title(f"{TASK}, seed {SEED}: the TCP paths over the first observation's cloud", fontsize=10)
ax.legend(fontsize=8, loc="upper left")
plt.tight_layout()
plt.show()

# %% [markdown]
# Read the plot: SPHINX's path is a few straight lines between its stars (the controller
# interpolates to each predicted waypoint), so it can only go wrong at those few decisions;
# compare its stars with the demonstrator's crosses (the grasp above the can, the lift, the bin).
# DP's path is the sum of every small predicted motion up to the step cap, and nothing pulls it
# back towards the object once it drifts. After a few hundred steps neither model is good (the
# notebook's budget); the same SPHINX model trained for the `teach` preset's 1000 steps on 20
# demos reached 82-84 % on Can in the kit's teach ablation (benchmarks/results/ablation_teach.json),
# and with the paper's budget (20 demos, a GPU, hours of training) DP gets 67.5 % on Can and
# SPHINX 93.5 %.
#
# **Questions.** (1) DP has many times more training samples per demo than SPHINX has waypoints: why
# does that not make it more data-efficient? (2) What would happen to DP if the evaluation ran the
# controller twice as fast as the demonstrations (`--speed 2`), and to SPHINX? (3) Where would
# you expect DP to beat a waypoint policy? (Hint: notebook 08 and the `hybrid` ablation.)
