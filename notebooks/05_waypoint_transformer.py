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
# # 05 · The waypoint transformer
#
# **Learning goal.** Know the SPHINX waypoint policy's tokens, heads and losses; implement the
# masked offset loss and the top-k read-out; train a small policy on a CPU and compare its
# predicted salient points with the labels on an episode it has never seen.
#
# **Time.** About 45 minutes (30 of them for the two exercises); runs in about 4 minutes
# (`teach`) or under a minute (`smoke`).
#
# Architecture (paper section 3.2, appendix B):
#
# * **tokens**: every point `(x, y, z, r, g, b)` goes through one shared `Linear(6 → D)`; three
#   learned tokens (translation, rotation, gripper) and one proprio token `Linear(7 → D)` are
#   appended. No positional embedding, no mask: the cloud is a set.
# * **backbone**: a pre-LN GPT-2 style transformer.
# * **heads**: per point `Linear(D → 4)` = 1 salient logit + a 3-D offset; the rotation token →
#   Euler angles; the gripper token → 1 logit; the proprio token → 3 mode logits.
# * **losses** (unweighted sum): salient cross entropy, masked offset MSE, rotation MSE, gripper
#   BCE, mode cross entropy.
# * **read-out**: the waypoint is the mean of `point − offset` over the top-k salient points.

# %%
import json
import os
from pathlib import Path

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)
OUT = Path(os.environ.get("SPHINX_LAB_NB_OUT", "runs/notebooks"))  # datasets and runs of the notebooks

import matplotlib.pyplot as plt
import numpy as np
import torch

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.waypoint_dataset import WaypointDataset, WaypointDatasetConfig, collate, soft_salient_target_np
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate
from sphinx_lab.policies import losses, processor
from sphinx_lab.policies.waypoint import WaypointPolicy, WaypointPolicyConfig, count_parameters
from sphinx_lab.recorder import record_episode
from sphinx_lab.sim.base import SimConfig, make_backend

TASK = "can"
DEMOS = 3 if BUDGET == "smoke" else 10
STORED_POINTS = 1024  # points stored per step in the dataset
spec = tasks.get(TASK)

# %% [markdown]
# ## A small dataset
#
# A handful of scripted demonstrations, recorded with PyBullet by `sphinx_lab.generate` (the
# Python side of `sphinx-lab generate`). It is resumable: run the cell again and only missing
# demos are recorded. Notebooks 05 and 06 share the file.


# %%
def make_dataset(demos: int) -> Path:
    """The notebooks' shared dataset: ``demos`` successful scripted demos of seeds 0, 1, ...
    recorded with PyBullet by the kit's generator (resumable: existing episodes are kept)."""
    path = OUT / "data" / f"{TASK}_pybullet_{demos}demos.h5"
    generate(
        GenerateConfig(
            task=TASK, backend="pybullet", episodes=demos, seed=0, out=str(path), num_points=STORED_POINTS, progress=False
        )
    )
    return path


DATA = make_dataset(DEMOS)
summary = HybridDataset(str(DATA)).summary()
print({k: summary[k] for k in ("episodes", "steps", "steps_per_mode", "waypoints_per_episode", "success_rate")})

# %% [markdown]
# ## Samples and tokens
#
# `WaypointDataset` turns the episodes into training samples (waypoint steps plus temporal
# augmentation, notebook 06), computes the soft salient target on the stored cloud, samples
# `num_points` points by FPS and augments. One sample:

# %%
NUM_POINTS = 64 if BUDGET == "smoke" else 256
ds = WaypointDataset(str(DATA), WaypointDatasetConfig(alpha=0.2), seed=0, num_points=NUM_POINTS)
print(ds.describe())
sample = ds[0]
for k, v in sample.items():
    print(f"  {k:<15} {tuple(v.shape)} {v.dtype}")

cfg = WaypointPolicyConfig(method="sphinx", n_layer=2, n_embd=64, n_head=4, num_points=NUM_POINTS, attn_dropout=0.0)
model = WaypointPolicy(cfg)
batch = collate([ds[i] for i in range(8)])
feats = model.features(batch["xyz"], batch["rgb"], batch["proprio"])
print(f"\n{count_parameters(model):,} parameters; backbone outputs:")
for k, v in feats.items():
    print(f"  {k:<12} {tuple(v.shape)}")
with torch.no_grad():
    pred = model(batch["xyz"], batch["rgb"], batch["proprio"])
print("head outputs:")
for k, v in pred.items():
    print(f"  {k:<14} {tuple(v.shape)}")

# %% [markdown]
# The transformer sees `N + 4` tokens: `N` point tokens and the translation, rotation, gripper
# and proprio tokens. The point head gives each point a salient logit and an offset; the other
# heads read one token each.
#
# ## Exercise 1: the masked offset loss (eq. 3)
#
# Only the points with a non-zero salient label are asked to predict the offset to the waypoint:
#
# `L_offset = 1 / #{p_i > 0} · Σ_{p_i > 0} ‖(c_i − ξ) − φ̂_i‖²`
#
# with the kit's sign convention (offset = point − waypoint, the authors' code), so the waypoint is
# `point − offset`. Fill in `exercises/offset_loss.py`.

# %%
from sphinx_lab.exercises import load, try_check

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"  # True: run exercises/solutions/ instead of your stub
passed = try_check("offset_loss", solution=USE_SOLUTIONS)
if passed:
    mine = load("offset_loss", USE_SOLUTIONS)
    print("your loss on this batch:", float(mine(pred["offset"], batch["xyz"], batch["target_pos"], batch["salient_target"])))

valid = batch["valid"]
l_mask = losses.offset_loss(pred["offset"], batch["xyz"], batch["target_pos"], batch["salient_target"], valid, "mask")
l_soft = losses.offset_loss(pred["offset"], batch["xyz"], batch["target_pos"], batch["salient_target"], valid, "soft")
print(f"untrained model, this batch: eq. 3 (mask) {float(l_mask):.4f} · authors' soft weighting {float(l_soft):.4f}")

# %% [markdown]
# The two weightings differ: eq. 3 gives every labelled point the same weight, the authors' code
# weights each point by its soft label, so points next to the click dominate. The kit trains with
# the authors' weighting by default (`--policy.offset-weighting soft`); `"mask"` is eq. 3.
#
# ## Exercise 2: the top-k read-out
#
# At inference the waypoint position is the mean of `point − offset` over the `k` points with the
# highest salient logits. Fill in `exercises/topk_readout.py`.

# %%
from sphinx_lab.policies.waypoint import topk_readout as reference_topk_readout

passed_topk = try_check("topk_readout", solution=USE_SOLUTIONS)
topk_readout = load("topk_readout", USE_SOLUTIONS) if passed_topk else reference_topk_readout

# %% [markdown]
# ## Train a small policy
#
# `sphinx_lab.train.run` is the kit's trainer (Adam, cosine learning rate, gradient clipping,
# an EMA of the weights). The `smoke`/`teach` presets are CPU sizes; the paper's model (6 layers,
# D = 512, 1024 points, 2000 epochs) is a GPU job. Here a short run, so expect a rough policy.

# %%
from sphinx_lab.train import load_checkpoint, policy_from_checkpoint, preset
from sphinx_lab.train import run as train_run

STEPS = 30 if BUDGET == "smoke" else 200
# a preset (a TrainConfig instance) with some fields overridden by their dotted names
tcfg = preset(
    "smoke" if BUDGET == "smoke" else "teach",
    dataset=str(DATA),
    out=str(OUT / "runs" / f"nb05_{BUDGET}"),
    seed=0,
    log_every=5,
    ckpt_every=100,
    progress=False,
    **{"policy.method": "sphinx", "data.alpha": 0.2, "optim.steps": STEPS, "optim.batch_size": 32},
)
res = train_run(tcfg)
print(f"{res['steps']} steps, {res['epochs']:.1f} epochs, {res['parameters']:,} parameters, {res['wall_s']:.0f} s")
log = [json.loads(line) for line in open(Path(tcfg.out) / "log.jsonl")]
fig, ax = plt.subplots(figsize=(8, 3.5))
for term in ("salient", "offset", "rotation", "gripper", "mode"):
    ax.plot([r["step"] for r in log], [r[term] for r in log], label=term)
ax.set_yscale("log")
ax.set_xlabel("step")
ax.set_ylabel("loss")
ax.legend(ncol=5, fontsize=8)
ax.set_title("training losses (per term)")
plt.show()
assert log[-1]["loss"] < log[0]["loss"], "the training loss should fall"

# %% [markdown]
# ## Predicted salient points against the labels, on an unseen episode
#
# Record one more demonstration with a seed the policy was not trained on. At each waypoint's
# step `t'`, run the EMA policy on a farthest-point sample of the cloud and compare its salient
# distribution (softmax of the logits) with the soft label map, and its read-out waypoint with
# the demonstrator's.

# %%
policy = policy_from_checkpoint(load_checkpoint(res["ckpt"]), ema=True)
sim = make_backend("pybullet", spec, SimConfig(num_points=STORED_POINTS))
test_ep, test_info = record_episode(sim, spec, 1000)
sim.close()
s = test_ep.steps
names = [seg["name"] for seg in test_info["segments"]]
rng = np.random.default_rng(0)
fig, axs = plt.subplots(2, len(names), figsize=(3.2 * len(names), 6.4))
errors = []
for j, name in enumerate(names):
    t = int(np.flatnonzero(s["segment_id"] == j)[0])
    xyz_all = s["points_xyz"][t].astype(np.float32)
    idx = G.fps(xyz_all, NUM_POINTS, rng=rng)  # (N,)
    # the same observation encoder the dataset and `predict` use
    inp = processor.to_model_inputs(
        processor.encode_observation(
            s["points_xyz"][t], s["points_rgb"][t], s["ee_pos"][t], s["ee_quat"][t], s["gripper"][t], idx
        )
    )
    xyz, rgb, prop = inp["xyz"], inp["rgb"], inp["proprio"]  # (1, N, 3), (1, N, 3), (1, 7)
    with torch.no_grad():
        out = policy(xyz, rgb, prop)
    prob = torch.softmax(out["salient_logit"][0], 0).numpy()  # (N,)
    label = soft_salient_target_np(xyz[0].numpy(), s["salient"][t], 0.05)  # (N,)
    wp_pred = topk_readout(xyz[0].double(), out["salient_logit"][0].double(), out["offset"][0].double(), 3).numpy()
    err = float(np.linalg.norm(wp_pred - s["waypoint"][t, :3]))
    errors.append(err)
    X = xyz[0].numpy()
    for ax, val, thr, title in (
        (axs[0, j], label, 0.0, f"{name}: label"),
        (axs[1, j], prob, 2.0 / NUM_POINTS, f"predicted · err {err * 100:.1f} cm"),
    ):
        hot = val > thr  # labelled points; predicted: more than twice the uniform probability
        ax.scatter(X[~hot, 0], X[~hot, 1], c="lightgrey", s=6)
        ax.scatter(X[hot, 0], X[hot, 1], c=val[hot], cmap="Reds", s=12, vmin=0, vmax=max(val.max(), 1e-9))
        ax.plot(*s["salient"][t, :2], "m*", ms=10)
        ax.plot(*s["waypoint"][t, :2], "kx", ms=8)
        ax.plot(*wp_pred[:2], "b+", ms=10)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_title(title, fontsize=9)
fig.suptitle(
    "top view; red: label p > 0 (top) / predicted p > 2/N (bottom); magenta star: click, "
    "black x: demo waypoint, blue +: top-3 read-out",
    fontsize=10,
)
plt.show()
print("waypoint position error per waypoint (cm):", np.round(np.array(errors) * 100, 1).tolist())

# %% [markdown]
# Look at the bottom row: does the predicted salient mass sit on the right object (the can for
# the first three waypoints, the bin for the last two), and how far is the read-out from the
# demonstrator's waypoint? This run is short; compare it with a full teach run
# (`sphinx-lab train waypoint teach`, 1000 steps) and with the Vanilla variant
# (`--policy.method vanilla`), whose position comes from the translation token instead of the points.
#
# **Questions.**
# 1. Why does the mode head read the *proprio* token rather than a learned one?
# 2. Which losses can the `vanilla` variant not compute, and what replaces them?
# 3. Why average over the top-k points instead of taking the argmax?
