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
# # 11 · Why SPHINX generalizes: the same world, seen from elsewhere
#
# **Learning goal.** See why a policy that reads a point cloud *fused in the world frame* and
# answers with a *point of that cloud* (plus an offset) shrugs off a moved camera, while an
# image policy does not: move the external cameras by 30° and add distractors at one initial
# state, compare what the cameras see with what the cloud holds, and check where the trained
# policy's salient point goes; then run a few closed-loop episodes under the moved camera.
# Implement the camera move yourself.
#
# **Time.** About 30 minutes (10 of them for the exercise); runs in about 2 minutes (`teach`)
# or under a minute (`smoke`).
#
# **The idea.** Each external camera is *calibrated*: the kit knows its pose `T_cam→world` and
# its intrinsics `K`. A pixel `(u, v)` with depth `d` back-projects to the world point
# `X = T_cam→world · d K⁻¹ [u, v, 1]ᵀ` (notebook 02). Move the camera and update `T` (as a
# calibration does): *different pixels* now see the can, but they back-project to the *same*
# world points, the can's surface. SPHINX predicts a salient point **on the cloud** (a
# classification over its points) and an offset from it, so its waypoint follows the can's
# points, wherever the camera stood. An image policy such as Diffusion Policy (DP, notebook 10)
# reads the pixels themselves, and most of them changed.
#
# The evaluation-time perturbations come from `sphinx_lab/perturb.py` (`PerturbConfig`,
# `perturb(spec, cfg)`: a task spec wrapped, on either backend); `sphinx_lab.evaluate` takes
# them as `EvalConfig(perturb=...)`. The policy here is tiny and trained for seconds to a
# minute, so read its numbers as a demonstration, not a measurement.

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
from sphinx_lab.generate import GenerateConfig
from sphinx_lab.generate import run as generate
from sphinx_lab.perturb import PerturbConfig, perturb
from sphinx_lab.sim.base import SimConfig, make_backend
from sphinx_lab.trainer import load_checkpoint

torch.set_num_threads(1)  # one thread is fastest on a shared 2-core machine
TASK = "can"
DEMOS = 2 if BUDGET == "smoke" else 8
STEPS = 200 if BUDGET == "smoke" else 1000  # optimizer steps of the tiny `smoke`-preset model
spec = tasks.get(TASK)

# the same demos as notebook 10 (same config, so a dataset it generated is reused): scripted Can
# demos on PyBullet, seeds 0, 1, ..., with the external cameras' images stored too
DATA = OUT / "data" / f"{TASK}_pybullet_{DEMOS}demos_rgb.h5"
t0 = time.time()
gen = GenerateConfig(
    task=TASK, backend="pybullet", episodes=DEMOS, seed=0, out=str(DATA), num_points=1024, store_external_rgb=True, progress=False
)
generate(gen)
t1 = time.time()
RUN = OUT / "runs" / f"why_generalizes_{BUDGET}" / "sphinx"
res = train_waypoint.run(
    train_waypoint.preset("smoke", dataset=str(DATA), out=str(RUN), progress=False, threads=1, **{"optim.steps": STEPS})
)
policy = train_waypoint.policy_from_checkpoint(load_checkpoint(str(RUN)))
print(
    f"{DEMOS} demos in {t1 - t0:.0f} s; SPHINX ({res['parameters'] / 1e3:.0f} k parameters) trained "
    f"{res['steps']} steps in {time.time() - t1:.0f} s, final loss {res['final'].get('loss', float('nan')):.3f}"
)

# %% [markdown]
# ## 1. One initial state, three ways to see it
#
# The same episode seed (so the same can, bins and robot) under (a) no perturbation, (b)
# `PerturbConfig(camera_azimuth_deg=30)`: both external cameras turned 30° about the vertical
# axis through their target (each away from the robot), and (c) `PerturbConfig(distractors=5)`:
# five random boxes and cylinders on the table. The perturbation only adds to the task's own
# initial state, so the can stands at the same place in all three.

# %%
SEED = 100_000  # an evaluation seed, far from the demos' seeds
CONFIGS = {
    "(a) unperturbed": PerturbConfig(),
    "(b) camera azimuth 30°": PerturbConfig(camera_azimuth_deg=30),
    "(c) 5 distractors": PerturbConfig(distractors=5),
}
views = {}
for name, pc in CONFIGS.items():
    pspec = perturb(spec, pc)
    with make_backend("pybullet", pspec, SimConfig(num_points=1024, external_rgb=True)) as sim:
        state = sim.reset(SEED)
        obs = sim.capture()
    pred = policy.predict(obs, np.random.default_rng(0))
    cams = {c.name: c for c in pspec.scene().cameras if c.mount == "world"}
    views[name] = dict(state=state, obs=obs, pred=pred, cams=cams)
    print(f"{name:24s} {pc.describe():16s} cloud: {obs.points_count} points before sampling; cameras {list(cams)}")
A, B, C = views  # the three names
can = views[A]["state"].object_poses["can"].pa
assert all(np.allclose(v["state"].object_poses["can"].pa, can, atol=1e-3) for v in views.values())  # paired


def changed(img0, img1, tol=16):
    """Pixels whose colour changed by more than ``tol`` (of 255) in some channel: (H, W) bool."""
    return np.abs(img0.astype(int) - img1.astype(int)).max(-1) > tol


def project(cam, x):
    """Pixel (u, v) of the world point ``x`` in camera ``cam`` (pinhole, OpenCV axes)."""
    xc = np.linalg.inv(cam.cam2world_cv()) @ np.r_[x, 1.0]
    uvw = cam.intrinsic() @ xc[:3]
    return uvw[:2] / uvw[2]


cam_names = list(views[A]["cams"])
fig, axes = plt.subplots(len(cam_names), 4, figsize=(12, 3.1 * len(cam_names)), squeeze=False)
for r, cn in enumerate(cam_names):
    for c, name in enumerate(views):
        ax = axes[r, c]
        ax.imshow(views[name]["obs"].external_rgb[cn])
        u, v = project(views[name]["cams"][cn], can)
        ax.scatter([u], [v], s=80, facecolors="none", edgecolors="yellow", linewidths=1.5)
        ax.set_title(f"{cn}: {name}", fontsize=8)
        ax.axis("off")
    mask = changed(views[A]["obs"].external_rgb[cn], views[B]["obs"].external_rgb[cn])
    axes[r, 3].imshow(mask, cmap="gray")
    axes[r, 3].set_title(f"{cn}: changed pixels (a) vs (b): {mask.mean():.0%}", fontsize=8)
    axes[r, 3].axis("off")
fig.suptitle("what an image policy sees (the yellow circle: the can's centre, projected)", fontsize=9)
plt.tight_layout()
plt.show()

# %% [markdown]
# The numbers behind the figure: the share of pixels that changed, and how far the can's centre
# moved *in the image* and how far the can's points moved *in the world* (the centroid of the
# cloud's points that lie on the can, within 5 mm of its cylinder).

# %%
from sphinx_lab.tasks.can import CAN_HALF_HEIGHT as H_CAN
from sphinx_lab.tasks.can import CAN_RADIUS as R_CAN


def off_can(x, centre=can):
    """Distance (m) from the point(s) ``x`` to the can's solid cylinder at ``centre`` (0 on or inside it)."""
    d = np.atleast_2d(x) - centre
    dr = np.maximum(np.hypot(d[:, 0], d[:, 1]) - R_CAN, 0.0)
    dz = np.maximum(np.abs(d[:, 2]) - H_CAN, 0.0)
    return np.hypot(dr, dz)


def cloud(name):
    o = views[name]["obs"]
    n = int(o.points_count)
    return np.asarray(o.points_xyz)[:n], np.asarray(o.points_rgb)[:n] / 255.0


for name in (B, C):
    fr = [changed(views[A]["obs"].external_rgb[cn], views[name]["obs"].external_rgb[cn]).mean() for cn in cam_names]
    px = [np.linalg.norm(project(views[name]["cams"][cn], can) - project(views[A]["cams"][cn], can)) for cn in cam_names]
    print(
        f"{A} vs {name}: changed pixels "
        + ", ".join(f"{cn} {f:.1%}" for cn, f in zip(cam_names, fr))
        + "; the can's centre moved "
        + ", ".join(f"{p:.0f} px in {cn}" for cn, p in zip(cam_names, px))
    )
centroids = {}
for name in views:
    xyz, _ = cloud(name)
    on = xyz[off_can(xyz) < 0.005]
    centroids[name] = on.mean(0)
    print(f"{name:24s} {len(on):5d} cloud points on the can, their centroid {np.round(centroids[name], 3)} m")
print(f"the can's points moved {1000 * np.linalg.norm(centroids[B] - centroids[A]):.1f} mm in the world under (b)")

# %% [markdown]
# ## 2. The same clouds, and where the policy points
#
# Below, each cloud with the policy's prediction for the first waypoint: the salient points it
# selected (red: its top-k points, over its random FPS passes), their mean (the red diamond),
# the predicted waypoint (the green star: salient points minus their offsets), and the scripted
# demonstrator's salient click on the can for this initial state (the black cross).

# %%
from sphinx_lab.spec import WaypointSegment

demo = [sg for sg in spec.solve(views[A]["state"], spec.demo_rng(SEED)) if isinstance(sg, WaypointSegment)]
click = np.asarray(demo[0].salient)  # the demonstrator's click for its first waypoint (above the can)
sal = {name: np.asarray(v["pred"]["salient_xyz"]).reshape(-1, 3) for name, v in views.items()}
sal_mean = {name: np.asarray(v["pred"]["salient_mean"]) for name, v in views.items()}
wp = {name: np.asarray(v["pred"]["pos"]) for name, v in views.items()}

allpts = np.concatenate([cloud(name)[0] for name in views])
lims = np.stack([allpts.min(0), allpts.max(0)])  # (2, 3): the same box in all three plots
fig = plt.figure(figsize=(15, 5))
for i, name in enumerate(views):
    ax = fig.add_subplot(1, 3, i + 1, projection="3d")
    xyz, rgb = cloud(name)
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=3, alpha=0.7)
    ax.scatter(*sal[name].T, c="red", s=25, label="selected salient points")
    ax.scatter(*sal_mean[name], c="red", marker="D", s=70, edgecolors="k", label="their mean")
    ax.scatter(*wp[name], c="lime", marker="*", s=220, edgecolors="k", label="predicted waypoint")
    ax.scatter(*click, c="k", marker="x", s=80, label="demonstrator's click")
    ax.set_title(f"{name}: salient point {100 * off_can(sal_mean[name])[0]:.1f} cm off the can", fontsize=9)
    ax.set(xlim=lims[:, 0], ylim=lims[:, 1], zlim=lims[:, 2], xlabel="x (m)", ylabel="y (m)")
    ax.view_init(elev=35, azim=200)
    if i == 0:
        ax.legend(fontsize=7, loc="upper left")
plt.tight_layout()
plt.show()

for name in (B, C):
    print(
        f"{A} vs {name}: the salient points are {100 * np.linalg.norm(sal_mean[name] - sal_mean[A]):.1f} cm apart "
        f"in the world, the waypoints {100 * np.linalg.norm(wp[name] - wp[A]):.1f} cm"
    )
for name in views:
    print(
        f"{name:24s} salient point {100 * off_can(sal_mean[name])[0]:.1f} cm off the can, "
        f"{100 * np.linalg.norm(sal_mean[name] - click):.1f} cm from the demonstrator's click"
    )

# %% [markdown]
# One initial state is one example. The captures are cheap, so repeat the comparison on a few
# more: how far off the can is the predicted salient point under each perturbation?

# %%
seeds = [SEED + i for i in range(3 if BUDGET == "smoke" else 8)]
table = {}
for name, pc in CONFIGS.items():
    pspec = perturb(spec, pc)
    with make_backend("pybullet", pspec, SimConfig(num_points=1024)) as sim:
        row = []
        for s in seeds:
            st = sim.reset(s)
            p = policy.predict(sim.capture(), np.random.default_rng(0))
            row.append(off_can(np.asarray(p["salient_mean"]), st.object_poses["can"].pa)[0])
    table[name] = np.array(row)
print("salient point off the can (cm) at seeds " + ", ".join(str(s) for s in seeds))
for name, row in table.items():
    print(
        f"  {name:24s} " + " ".join(f"{100 * x:5.1f}" for x in row) + f"   on the can (< 1 cm): {(row < 0.01).sum()}/{len(row)}"
    )

# %% [markdown]
# **Read it.** Under the moved camera every object and the robot moved in the images (the
# table's uniform colour hides part of the change: a table pixel that now sees another part of
# the table looks the same), yet the can's points sit where they were (within millimetres; the
# camera sees another side of the can), and the salient point and the waypoint should barely
# move: the policy's input is the same scene in the same frame. Compare the printed distances
# with the can's 6.6 cm diameter.
#
# Distractors are a different matter: they *add* points to the cloud. A policy that learned "the
# salient point is on the can" ignores them; a tiny model trained on a handful of demos that
# never held a distractor may have learned something cruder (e.g. "the reddest blob on the
# table"), and a distractor of a similar colour then pulls its salient point away: look at the
# last row of the table. The paper reports SPHINX, trained far longer on more demos, as robust
# to both; the `ood` ablation below measures it with the kit. It also tests the obvious remedy:
# the same `PerturbConfig` at generation time (`GenerateConfig.perturb`) records the demos with
# clutter on the table, so the model learns that a distractor is never salient (its row
# *SPHINX, demos with distractors*; the measured numbers are in docs/generalization.md).

# %% [markdown]
# ## 3. A short closed-loop check
#
# The same policy through `sphinx_lab.evaluate` (the code behind `sphinx-lab eval`), unperturbed
# and with the cameras turned 30°, on the same initial states (episode `i` uses seed
# `100000 + i` in both).

# %%
from sphinx_lab.evaluate import EvalConfig
from sphinx_lab.evaluate import run as evaluate

EPISODES = 2 if BUDGET == "smoke" else 5
results = {}
for tag, pc in (("unperturbed", PerturbConfig()), ("azimuth 30°", PerturbConfig(camera_azimuth_deg=30))):
    results[tag] = evaluate(
        EvalConfig(
            ckpt=str(RUN),
            backend="pybullet",
            episodes=EPISODES,
            out=str(RUN.parent / f"eval_{'az30' if pc.active else 'in_dist'}"),
            progress=False,
            threads=1,
            perturb=pc,
        )
    )
for tag, s in results.items():
    lo, hi = s["wilson95"]
    print(
        f"{tag:12s} success {s['successes']}/{s['episodes']} (95 % Wilson interval {lo:.0%}-{hi:.0%}), "
        f"endings {s['reasons']}, perturbation: {s['perturb']}"
    )

# %% [markdown]
# That is a handful of episodes of a tiny, briefly trained model: an anecdote, not a result
# (look at the width of the intervals: with 5 episodes they span more than half of [0, 1]). What the
# cloud argument predicts is that the two rows are about *equal*, whatever their level. The real
# table, SPHINX and DP on Drawer, Cup Stack and Can, in distribution, at 15°, 30° and 60°, with 1,
# 3 and 5 distractors and the drawer at an unseen height, with confidence intervals:
#
# ```bash
# python -m ablations.run ood --budget teach     # docs/generalization.md
# ```

# %% [markdown]
# ## 4. Exercise: move a camera
#
# `sphinx_lab.perturb.orbit_camera` turns a camera's eye about the vertical line through its
# target: same height, same distance to the target, so it still looks at the scene. Fill in
# `exercises/orbit_eye.py`: `orbit_eye(eye, target, azimuth_deg)` returns the new eye. Below,
# your function (or the library's, until yours passes) redraws the cameras of (b) from above.

# %%
from sphinx_lab.exercises import load, reference, try_check
from sphinx_lab.spec import ROBOT_BASE_POS

USE_SOLUTIONS = os.environ.get("SPHINX_LAB_NB_SOLUTIONS") == "1"
passed = try_check("orbit_eye", solution=USE_SOLUTIONS)
orbit_eye = load("orbit_eye", USE_SOLUTIONS) if passed else reference("orbit_eye")
who = "your orbit_eye" if passed else "the library's orbit_eye (yours does not pass yet)"

fig, ax = plt.subplots(figsize=(5.5, 5.5))
xyz, rgb = cloud(A)
ax.scatter(xyz[:, 0], xyz[:, 1], c=rgb, s=1)
ax.scatter(*ROBOT_BASE_POS[:2], c="k", marker="s", s=80, label="robot base")
for cn in cam_names:
    cam0, cam1 = views[A]["cams"][cn], views[B]["cams"][cn]
    e0, tgt = np.array(cam0.eye), np.array(cam0.target)
    # the kit turns each camera away from the robot: +30 or -30 degrees, whichever matches (b)
    sign = min((1, -1), key=lambda s: np.abs(orbit_eye(e0, tgt, s * 30.0) - cam1.eye).max())
    mine = orbit_eye(e0, tgt, sign * 30.0)
    err = np.abs(mine - np.array(cam1.eye)).max()
    print(
        f"{cn}: turned {sign * 30:+d}°; {who}: {np.round(mine, 3)}, the kit's (b): {np.round(cam1.eye, 3)} (max diff {err:.1e} m)"
    )
    arc = np.array([orbit_eye(e0, tgt, a) for a in np.linspace(0, sign * 30.0, 16)])
    ax.plot(arc[:, 0], arc[:, 1], "k:", lw=1)
    ax.scatter(*e0[:2], c="tab:blue", s=60, label="cameras (a)" if cn == cam_names[0] else None)
    ax.scatter(*mine[:2], c="tab:orange", s=60, label="orbit_eye(..., ±30°)" if cn == cam_names[0] else None)
    ax.plot(*np.c_[e0[:2], tgt[:2]], c="tab:blue", lw=0.8)
    ax.plot(*np.c_[mine[:2], tgt[:2]], c="tab:orange", lw=0.8)
ax.set_aspect("equal")
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_title("seen from above: the external cameras and their targets", fontsize=9)
ax.legend(fontsize=7, loc="lower left")
plt.show()

# %% [markdown]
# **Questions.** (1) The cloud is fused with each camera's *calibrated* pose. What would happen to
# SPHINX if a camera were moved but its calibration were not updated? (2) The wrist camera is not
# moved by `camera_azimuth_deg`: why would moving it make no sense, and which policy in the kit
# relies on it (notebook 08)? (3) Why can distractors hurt SPHINX at all, if its input is in the
# world frame, and what in training (data, augmentation) would make it ignore them? (4) Which
# perturbation should hurt SPHINX and DP alike? (Hint: `PerturbConfig(shift=...)`, the drawer at
# an unseen height.)
