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
# # 06 · Temporal augmentation
#
# **Learning goal.** Understand temporal augmentation (TA): which interpolated steps become extra
# training samples, how their number grows with `α`, what it does to training, and why a large
# `α` makes the policy confuse the current waypoint with the next one. Implement the index
# selection yourself.
#
# **Time.** About 35 minutes (15 of them for the exercise); runs in about 4 minutes (`teach`)
# or about a minute (`smoke`).
#
# The paper (appendix B) trains the waypoint policy on
# `{(o_t, w_t', z_t') | t' ≤ t ≤ t' + α k_t'}`: the observation of an interpolated step keeps the
# label of the waypoint its segment is heading to. `α = 0` is no augmentation, `α = 1` the whole
# segment; the paper uses `α = 0.2`, which turns Square's 50 demos × 6 waypoints = 300 samples
# into about 1800.

# %%
import json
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

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.waypoint_dataset import temporal_aug_indices as reference_temporal_aug_indices
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate
from sphinx_lab.recorder import record_episode
from sphinx_lab.sim.base import SimConfig, make_backend

TASK = "can"
DEMOS = 3 if BUDGET == "smoke" else 10
STORED_POINTS = 1024
spec = tasks.get(TASK)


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
hd = HybridDataset(str(DATA))
FIELDS = ("mode", "segment_start", "segment_len", "segment_id", "ee_pos", "gripper", "waypoint")
episodes = [hd.load(i, fields=FIELDS) for i in range(len(hd))]
print(f"{len(episodes)} episodes, {sum(e.num_steps for e in episodes)} steps")

# %% [markdown]
# ## Exercise: the index selection
#
# Fill in `exercises/temporal_aug_indices.py`: given one episode's `mode`, `segment_start` (`t'`)
# and `segment_len` (`k_t'`), return the sorted indices of the steps TA keeps for a given `α`.

# %%
from sphinx_lab.exercises import load, try_check

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"  # True: run exercises/solutions/ instead of your stub
passed = try_check("temporal_aug_indices", solution=USE_SOLUTIONS)
ta_indices = load("temporal_aug_indices", USE_SOLUTIONS) if passed else reference_temporal_aug_indices
print("using", "your function" if passed and not USE_SOLUTIONS else ("the solution" if passed else "the library's reference"))

# %% [markdown]
# ## Sample count against α

# %%
alphas = np.round(np.linspace(0, 1, 21), 2)
counts = np.array(
    [sum(len(ta_indices(e["mode"], e["segment_start"], e["segment_len"], float(a))) for e in episodes) for a in alphas]
)
n_wp = counts[0]  # alpha = 0: one sample per waypoint
fig, ax = plt.subplots(figsize=(6, 3.5))
ax.plot(alphas, counts, "o-")
ax.axvline(0.2, color="k", ls="--", lw=0.8)
ax.set_xlabel("α")
ax.set_ylabel("waypoint samples")
ax.set_title(f"{TASK}: {len(episodes)} demos, {n_wp} waypoints")
plt.show()
i02 = int(np.flatnonzero(alphas == 0.2)[0])
first = [(e["segment_start"] == np.arange(e.num_steps)) & (e["mode"] == 0) for e in episodes]  # the t' steps
ks = np.concatenate([e["segment_len"][f] for e, f in zip(episodes, first)])  # k of every waypoint segment
print(
    f"alpha 0: {n_wp} samples; alpha 0.2: {counts[i02]} (x{counts[i02] / n_wp:.1f}); "
    f"alpha 1: {counts[-1]} (x{counts[-1] / n_wp:.1f})"
)
print(
    f"mean k per waypoint {ks.mean():.1f} steps -> about 1 + 0.2 k = {1 + 0.2 * ks.mean():.1f} samples per waypoint at alpha 0.2"
)
print("paper, Square: 300 waypoints -> ~1800 samples (x6), i.e. segments of ~25 steps at their controller")
assert counts[0] == len(ks) and np.all(np.diff(counts) >= 0), "alpha 0 keeps one sample per waypoint; more alpha, more samples"

# %% [markdown]
# ## Where large α confuses the current waypoint with the next
#
# Late in a segment the arm has (almost) arrived: its observation looks like the observation at
# the *start of the next segment*, but its label is the *current* waypoint, while the next
# segment's first step carries the *next* waypoint. Two nearly identical inputs with different
# targets: the policy can only average them. Below, for every waypoint-mode step, the distance of
# the TCP to where the next segment starts, against the step's position `τ = (t − t') / k` in its
# segment; and, per `α`, the share of kept samples whose proprio state (TCP within 1 cm, same
# gripper state) is indistinguishable from the next segment's start.

# %%
taus, dnext, amb = [], [], []
for e in episodes:
    T = e.num_steps
    t = np.arange(T)
    starts = np.flatnonzero(e["segment_start"] == t)  # t' of every segment (incl. terminate)
    for a, b in zip(starts[:-1], starts[1:]):
        if e["mode"][a] != 0:
            continue
        k = int(e["segment_len"][a])
        for tt in range(a, b):
            d = float(np.linalg.norm(e["ee_pos"][tt] - e["ee_pos"][b]))
            same_grip = abs(float(e["gripper"][tt]) - float(e["gripper"][b])) < 0.1
            taus.append((tt - a) / k)
            dnext.append(d)
            amb.append(d < 0.01 and same_grip)
taus, dnext, amb = np.array(taus), np.array(dnext), np.array(amb)
frac = [amb[taus <= a + 1e-9].mean() for a in alphas]
fig, axs = plt.subplots(1, 2, figsize=(12, 3.8))
axs[0].scatter(taus, dnext * 100, s=4, c=np.where(amb, "tab:red", "tab:blue"))
axs[0].set_xlabel("τ = (t − t') / k")
axs[0].set_ylabel("TCP to next segment's start (cm)")
axs[0].set_title("red: looks like the next segment's first step")
axs[1].plot(alphas, np.array(frac) * 100, "o-")
axs[1].axvline(0.2, color="k", ls="--", lw=0.8)
axs[1].set_xlabel("α")
axs[1].set_ylabel("% of kept samples")
axs[1].set_title("ambiguous samples among those TA keeps")
plt.show()
print(f"ambiguous share at alpha 0.2: {frac[i02] * 100:.1f} %, at alpha 1: {frac[-1] * 100:.1f} %")

# %% [markdown]
# ## Training with and without temporal augmentation
#
# Train the same small SPHINX policy with `α = 0`, `α = 0.2` and `α = 1` for the same number of
# optimiser steps, then measure on a held-out demonstration how far the read-out waypoint is from
# the demonstrator's, at the steps `t'` where a waypoint must be predicted. (A closed-loop success
# rate needs many evaluation episodes: that is notebook 07's ablation runner.)

# %%
from sphinx_lab.policies import processor
from sphinx_lab.policies.waypoint import topk_readout
from sphinx_lab.train import load_checkpoint, policy_from_checkpoint, preset
from sphinx_lab.train import run as train_run

STEPS = 20 if BUDGET == "smoke" else 80
RUN_ALPHAS = [0.0, 0.2] if BUDGET == "smoke" else [0.0, 0.2, 1.0]
NUM_POINTS = 64 if BUDGET == "smoke" else 256
sim = make_backend("pybullet", spec, SimConfig(num_points=STORED_POINTS))
test = [record_episode(sim, spec, seed)[0] for seed in (1000, 1001)[: 1 if BUDGET == "smoke" else 2]]
sim.close()


def heldout_error(policy, eps, rng):
    """Mean distance (m) between the top-3 read-out and the demo waypoint over the t' steps of ``eps``."""
    errs = []
    for ep in eps:
        s = ep.steps
        for t in np.flatnonzero((s["segment_start"] == np.arange(ep.num_steps)) & (s["mode"] == 0)):
            idx = G.fps(s["points_xyz"][t].astype(np.float32), NUM_POINTS, rng=rng)
            inp = processor.to_model_inputs(
                processor.encode_observation(  # the dataset's and predict's encoder
                    s["points_xyz"][t], s["points_rgb"][t], s["ee_pos"][t], s["ee_quat"][t], s["gripper"][t], idx
                )
            )
            xyz, rgb, prop = inp["xyz"], inp["rgb"], inp["proprio"]  # (1, N, 3), (1, N, 3), (1, 7)
            with torch.no_grad():
                out = policy(xyz, rgb, prop)
            wp = topk_readout(xyz[0].double(), out["salient_logit"][0].double(), out["offset"][0].double(), 3).numpy()
            errs.append(np.linalg.norm(wp - s["waypoint"][t, :3]))
    return float(np.mean(errs))


results = {}
for a in RUN_ALPHAS:
    cfg = preset(
        "smoke" if BUDGET == "smoke" else "teach",
        dataset=str(DATA),
        out=str(OUT / "runs" / f"nb06_{BUDGET}_alpha{a}"),
        seed=0,
        log_every=5,
        ckpt_every=100,
        progress=False,
        **{"policy.method": "sphinx", "data.alpha": a, "optim.steps": STEPS, "optim.batch_size": 32},
    )
    res = train_run(cfg)
    pol = policy_from_checkpoint(load_checkpoint(res["ckpt"]), ema=True)
    log = [json.loads(line) for line in open(Path(cfg.out) / "log.jsonl")]
    results[a] = dict(
        samples=res["dataset"]["waypoint_samples"],
        epochs=res["epochs"],
        log=log,
        err=heldout_error(pol, test, np.random.default_rng(0)),
    )
    print(
        f"alpha {a}: {results[a]['samples']} samples, {res['epochs']:.1f} epochs in {STEPS} steps, "
        f"held-out waypoint error {results[a]['err'] * 100:.1f} cm"
    )

fig, axs = plt.subplots(1, 2, figsize=(12, 3.5))
for a, r in results.items():
    axs[0].plot([x["step"] for x in r["log"]], [x["loss"] for x in r["log"]], label=f"α = {a}")
axs[0].set_yscale("log")
axs[0].set_xlabel("step")
axs[0].set_ylabel("training loss")
axs[0].legend()
axs[1].bar([str(a) for a in results], [r["err"] * 100 for r in results.values()])
axs[1].set_xlabel("α")
axs[1].set_ylabel("held-out waypoint error (cm)")
plt.show()

# %% [markdown]
# Read the numbers with care: with a few demos, one seed and a few hundred CPU steps, differences
# of a centimetre are within the noise of a single training run. The paper's effect (SPHINX on
# Can 77.5 % → 93.5 % success, Square 75.5 % → 86.5 %) is measured with 100 closed-loop
# evaluation episodes after 2000 epochs.
#
# **Questions.**
# 1. Which `α` would you choose for a controller twice as fast (`k` halves)? Why?
# 2. The ambiguous samples are concentrated in segments that end with a gripper change. Why?
# 3. Dense steps are never TA samples for the waypoint policy. Which samples does the kit add at
#    the start of dense segments, and what do they train?
