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
# # 07 · Ablation tables: run the smoke ablation, read the report, compare with the paper
#
# **Learning goal.** Run one of the paper's ablations end to end (dataset → training →
# closed-loop evaluation → report), read the report, and compare it with the paper *honestly*:
# what a small budget can and cannot show, and how many evaluation episodes a real comparison
# needs.
#
# **Time.** About 30 minutes; runs in a few minutes (the `smoke` budget of the ablation runner).
#
# The ablation is the paper's appendix table *Waypoint Policy Ablations*: {Vanilla,
# Vanilla + auxiliary salient points, SPHINX} × {without, with temporal augmentation (α = 0 /
# 0.2)} on Can (20 demos) and Square (50 demos), 100 evaluation episodes per cell.

# %%
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)
OUT = Path(os.environ.get("SPHINX_LAB_NB_OUT", "runs/notebooks"))

import matplotlib.pyplot as plt
import numpy as np
from IPython.display import Image, Markdown, display

from ablations.temporal_aug import ABLATION

ABL_OUT = OUT / "ablations" / "temporal_aug" / "smoke"
DATASETS = OUT / "datasets"
print(ABLATION.description)
print("paper numbers (% success):")
for key, v in ABLATION.paper.items():
    print(f"  {'-'.join(key):<28} {v:5.1f}")

# %% [markdown]
# ## The grid and its cost
#
# `--dry-run` prints every cell (one grid point × one seed), the datasets it will make or reuse
# and an estimated cost, and stops. The `smoke` budget keeps the grid but caps everything: the
# first task only, 3 demos, the `smoke` training preset, 1 seed and 2 evaluation episodes.

# %%
cmd = [
    sys.executable,
    "-m",
    "ablations.run",
    "temporal_aug",
    "--budget",
    "smoke",
    "--out",
    str(ABL_OUT),
    "--datasets",
    str(DATASETS),
    "--no-progress",
]
r = subprocess.run(cmd + ["--dry-run"], capture_output=True, text=True)
print(r.stdout[-3000:])
if r.returncode != 0:
    print(r.stderr[-2000:])
assert r.returncode == 0, "the dry run failed"

# %% [markdown]
# ## Run it
#
# The same command without `--dry-run`. It is resumable: run the cell again and finished cells
# are skipped (delete the output folder to start over).

# %%
t0 = time.time()
r = subprocess.run(cmd, capture_output=True, text=True)
print(r.stdout[-4000:])
if r.returncode != 0:
    print(r.stderr[-3000:])  # progress bars and errors go to stderr
print(f"exit status {r.returncode} after {time.time() - t0:.0f} s")
assert r.returncode == 0, "some cells failed; see error.txt in their cell folders"

# %% [markdown]
# ## The report
#
# `report.md` holds the table in the paper's layout (ours: mean ± std over seeds, the paper's
# number beside it), the protocol paragraph, the paper's orderings checked on our numbers, and
# the plots.

# %%
display(Markdown((ABL_OUT / "report.md").read_text()))

# %%
if (ABL_OUT / "bars.png").exists():
    display(Image(filename=str(ABL_OUT / "bars.png")))

# %% [markdown]
# ## Ours against the paper, with uncertainty
#
# `summary.csv` has one row per cell with the Wilson 95 % interval of its success rate. Plot
# ours with that interval against the paper's number.

# %%
rows = list(csv.DictReader(open(ABL_OUT / "summary.csv")))
rows = [r for r in rows if r["mean_pct"] != ""]
print(f"{'cell':<26} {'ours %':>7} {'Wilson 95 %':>14} {'episodes':>9} {'paper %':>8}")
for r in rows:
    print(
        f"{r['cell']:<26} {float(r['mean_pct']):>7.1f} {r['wilson_lo_pct']:>6}–{r['wilson_hi_pct']:<6} "
        f"{r['episodes']:>9} {r['paper_pct'] or 'n/a':>8}"
    )
fig, ax = plt.subplots(figsize=(8, 3.5))
x = np.arange(len(rows))
ours = np.array([float(r["mean_pct"]) for r in rows])
lo = np.array([float(r["wilson_lo_pct"]) for r in rows])
hi = np.array([float(r["wilson_hi_pct"]) for r in rows])
ax.errorbar(x, ours, yerr=[ours - lo, hi - ours], fmt="o", capsize=4, label="ours (Wilson 95 %)")
paper = [float(r["paper_pct"]) if r["paper_pct"] else np.nan for r in rows]
ax.plot(x, paper, "kD", label="paper")
ax.set_xticks(x)
ax.set_xticklabels([r["cell"] for r in rows], rotation=30, ha="right", fontsize=8)
ax.set_ylabel("success %")
ax.set_ylim(-5, 105)
ax.legend()
plt.show()

# %% [markdown]
# ## How many evaluation episodes would a real comparison need?
#
# The paper's SPHINX gains 16 points on Can from temporal augmentation (77.5 % → 93.5 %). To
# tell two success rates `p1`, `p2` apart with a two-sided test at 5 % and 80 % power, each arm
# needs about `n = (z_0.975 + z_0.8)² (p1(1−p1) + p2(1−p2)) / (p1 − p2)²` episodes.


# %%
def episodes_needed(p1: float, p2: float, z_a: float = 1.959964, z_b: float = 0.841621) -> int:
    """Episodes per arm to distinguish success rates p1 and p2 (normal approximation)."""
    return int(np.ceil((z_a + z_b) ** 2 * (p1 * (1 - p1) + p2 * (1 - p2)) / (p1 - p2) ** 2))


for (a, b), label in [
    ((0.775, 0.935), "Can, SPHINX w/o vs w/ TA"),
    ((0.755, 0.865), "Square, SPHINX w/o vs w/ TA"),
    ((0.70, 0.78), "Can, Vanilla+AuxSP w/o vs w/ TA"),
]:
    print(f"{label:<34} {a:.1%} vs {b:.1%}: ~{episodes_needed(a, b)} episodes per arm")
smoke_eps = int(rows[0]["episodes"]) if rows else 0
print(f"\nthis smoke run: {smoke_eps} episodes per cell")

# %% [markdown]
# **Reading the smoke report.** The smoke training preset (a one-layer model, 20 optimiser
# steps on 3 demos) is not meant to solve the task: 0 % everywhere is the expected result. And
# with 2 evaluation episodes per cell, a Wilson interval spans
# most of [0, 100] %: the smoke run checks that the pipeline runs end to end and that the report
# is built, not the paper's claims. Even the paper's 100 episodes per cell are only just enough
# for its 16-point Can gain and too few for its 11-point Square gain (the numbers above).
# The `teach` budget (`--budget teach`, about half an hour on 2 cores) is the smallest that says
# something about orderings; `--budget paper` is the paper's protocol and wants a GPU.
#
# **Questions.**
# 1. Which of the report's checked orderings could flip by chance with these episode counts?
# 2. Our demos are scripted, the paper's were collected by people. How might that change the
#    effect of temporal augmentation?
# 3. What would you change first to make the comparison fairer on a CPU: more demos, more
#    training steps, more seeds or more evaluation episodes? Why?
