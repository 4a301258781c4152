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
# # 09 · Hybrid execution: waypoints, then the dense phase
#
# **Learning goal.** Follow SPHINX's executor (`sphinx_lab/hybrid.py`) through real rollouts:
# the waypoint policy moves the arm with the linear controller until it predicts the *dense*
# mode; the dense policy then runs chunks of 8 actions open-loop, and a buffer of its predicted
# mode values decides when to go back to waypoints or to stop. Read the mode timeline of a
# rollout and see where the switches happen relative to the salient points. Implement the mode
# buffer yourself.
#
# **Time.** About 30 minutes (10 of them for the exercise); runs in about 5 minutes (`teach`)
# or about a minute (`smoke`).

# %%
import os
from dataclasses import asdict
from pathlib import Path

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)
OUT = Path(os.environ.get("SPHINX_LAB_NB_OUT", "runs/notebooks"))

import matplotlib.pyplot as plt
import numpy as np

from sphinx_lab import tasks
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate
from sphinx_lab.hybrid import HybridConfig, mode_decisions, rollout
from sphinx_lab.scripted import ScriptedPolicies
from sphinx_lab.sim.base import SimConfig, make_backend

TASK = "cup_stack"
DEMOS = 2 if BUDGET == "smoke" else 10
spec = tasks.get(TASK)
print(asdict(HybridConfig()))

# %% [markdown]
# ## 1. Exercise: the mode buffer
#
# Every dense action carries a mode value (0 waypoint, 1 dense, 2 terminate, regressed as a real
# number). The executor collects them in a buffer and decides only on a full window of 5: all
# below 0.5 — back to waypoints; all above 1.3 — terminate; otherwise clear the buffer and stay
# dense. Fill in `exercises/mode_buffer.py`.

# %%
from sphinx_lab.exercises import load, try_check

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"
passed = try_check("mode_buffer", solution=USE_SOLUTIONS)
mode_buffer = load("mode_buffer", USE_SOLUTIONS) if passed else mode_decisions

noisy = np.clip(np.r_[np.ones(12), np.full(8, 0.1)] + np.random.default_rng(0).normal(0, 0.35, 20), -0.5, 2.5)
fig, ax = plt.subplots(figsize=(8, 2.8))
ax.plot(noisy, "o-", label="predicted mode values")
for w, c in ((1, "tab:red"), (5, "tab:green")):
    d = mode_buffer(list(noisy), window=w)
    first = next((i for i, x in enumerate(d) if x != "dense"), None)
    if first is not None:
        ax.axvline(first, color=c, ls="--", label=f"window {w}: leaves dense at value {first} ({d[first]})")
ax.axhline(0.5, c="k", lw=0.5)
ax.axhline(1.3, c="k", lw=0.5)
ax.legend(fontsize=7)
ax.set_xlabel("dense step")
plt.show()

# %% [markdown]
# With a window of 1, one noisy value ends the precise phase too early; the window of 5 waits for
# the policy to agree with itself.
#
# ## 2. A rollout with perfect policies
#
# `ScriptedPolicies` wraps the task's scripted demonstrator as the two policies the executor
# expects (it reads the simulator's state, so it is a teaching tool, not a learned policy). Its
# rollout is a real PyBullet episode through the very executor `sphinx-lab eval` uses.

# %%
sim = make_backend("pybullet", spec, SimConfig(num_points=512))
seed = 100_000
sp = ScriptedPolicies(sim, spec, seed)
frames = []
rec = rollout(
    sim,
    sp.waypoint,
    ControllerConfig(),
    seed,
    spec.max_steps,
    30,
    np.random.default_rng(0),
    frames,
    False,
    sp.dense,
    HybridConfig(action_steps=1),
)
print({k: rec[k] for k in ("success", "reason", "steps", "decisions", "mode_steps", "switches")})
assert rec["success"] and rec["mode_steps"]["dense"] > 0


def plot_timeline(rec, ax, title):
    colors = {"waypoint": "tab:blue", "dense": "tab:orange"}
    for mode, start, n in rec["timeline"]:
        ax.barh(0, n, left=start, color=colors[mode], label=mode)
    for s in rec["switches"]:
        ax.axvline(s["step"], color="k", lw=0.8)
    h, lab = ax.get_legend_handles_labels()
    ax.legend(dict(zip(lab, h)).values(), dict(zip(lab, h)).keys(), fontsize=7, loc="upper right")
    ax.set_yticks([])
    ax.set_title(f"{title}: {rec['reason']} after {rec['steps']} steps", fontsize=9)


fig, ax = plt.subplots(figsize=(8, 1.6))
plot_timeline(rec, ax, "scripted")
plt.show()

# %% [markdown]
# **Where does the switch happen?** The last waypoint before the dense phase is anchored to a
# salient point on the target cup's rim. Below: the wrist image at the switch, and the distance
# from the TCP to that salient point.

# %%
sw = rec["switches"][0]["step"]
last_click = sp.salient[-1]
fig, axes = plt.subplots(1, 3, figsize=(9, 3))
for ax, t in zip(axes, (max(sw - 30, 0), sw, min(sw + 15, len(frames) - 1))):
    ax.imshow(frames[t])
    ax.set_title(f"step {t}" + (" (switch)" if t == sw else ""), fontsize=9)
    ax.axis("off")
plt.show()
wp_last = np.asarray(rec["waypoints"][-2]["pos"])  # the last waypoint before the dense decision ([-1])
print(
    f"switch at step {sw}: the TCP had reached the waypoint {np.round(wp_last, 3)}, "
    f"{100 * np.linalg.norm(wp_last - last_click):.1f} cm from its salient point on the rim {np.round(last_click, 3)}; "
    f"the dense phase then took {rec['mode_steps']['dense']} steps"
)

# %% [markdown]
# ## 3. A rollout with learned policies
#
# Now the same episode with a learned bundle: the waypoint policy (SPHINX, `teach` preset, briefly
# trained) and the dense policy of notebook 08 (trained here if 08 has not run). With minutes of
# CPU training and 10 demos they are far from the paper's, so the episode may well fail: look at
# *how* it runs (when it enters dense mode, how long it stays, why it stops).

# %%
from sphinx_lab import train, train_dense
from sphinx_lab.evaluate import EvalConfig
from sphinx_lab.evaluate import run as evaluate

path = OUT / "data" / f"{TASK}_pybullet_{DEMOS}demos.h5"
generate(GenerateConfig(task=TASK, backend="pybullet", episodes=DEMOS, seed=0, out=str(path), num_points=1024, progress=False))
name = "smoke" if BUDGET == "smoke" else "teach"
runs = OUT / "runs"
wp = train.run(
    train.preset(
        name,
        dataset=str(path),
        out=str(runs / f"wp_{TASK}_{BUDGET}"),
        progress=False,
        **{"optim.steps": 20 if BUDGET == "smoke" else 300},
    )
)
dn = train_dense.run(
    train_dense.preset(
        name,
        dataset=str(path),
        out=str(runs / f"dense_{TASK}_{BUDGET}"),
        progress=False,
        **{"optim.steps": 10 if BUDGET == "smoke" else 600},
    )
)
episodes = 1 if BUDGET == "smoke" else 3
summary = evaluate(
    EvalConfig(
        ckpt=wp["out"],
        dense_ckpt=dn["out"],
        backend="pybullet",
        episodes=episodes,
        out=str(runs / f"eval_hybrid_{BUDGET}"),
        progress=False,
        max_steps=spec.max_steps,
    )
)
print({k: summary[k] for k in ("successes", "episodes", "reasons", "mode_steps")})

# %%
import json

recs = [json.loads(p.read_text()) for p in sorted(Path(summary["results_dir"]).glob("episodes/ep_*.json"))]
fig, axes = plt.subplots(len(recs), 1, figsize=(8, 1.4 * len(recs)), squeeze=False)
for ax, r in zip(axes[:, 0], recs):
    plot_timeline(r, ax, f"learned, seed {r['seed']}")
plt.tight_layout()
plt.show()
assert all(sum(n for _, _, n in r["timeline"]) == r["steps"] for r in recs)

# %% [markdown]
# **Questions.** (1) The scripted rollout's dense phase starts 1–2 cm above the target's rim.
# What would a waypoint-only policy have to predict to finish the task, and why is that hard from
# a point cloud (notebook 04's resolution)? (2) A learned rollout that never leaves dense mode
# ends at `max_dense_steps`: what in the training data teaches the dense policy to vote
# "terminate"? (3) Try `HybridConfig(window=1)` in `EvalConfig(hybrid=...)`: what changes in the
# timeline?
