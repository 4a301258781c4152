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
# # 02 · Tasks and scripted demonstrators
#
# **Learning goal.** See a task the way the policies see it: the external camera images, the wrist
# image, the fused and cropped 3-D point cloud, and, drawn into that cloud, the waypoints and the
# salient points of the scripted demonstrator. Run the demonstrator through the linear controller
# and watch it succeed, on the light PyBullet backend and on the main ManiSkill3 backend.
#
# **Time.** About 25 minutes; runs in about a minute.
#
# A task (`tasks/can.py`) is *simulator-free*: it describes its scene with boxes, cylinders and
# convex meshes, samples an initial state from a seed, tests success, and `solve(state, rng)`
# returns the demonstrator's plan: a list of `WaypointSegment(pose, gripper, salient)` (and
# `DenseSegment`s for closed-loop phases). The same seed gives the same initial state on every
# backend.

# %%
import os
import time

BUDGET = os.environ.get("SPHINX_LAB_NB_BUDGET", "teach")  # "smoke" shrinks the notebook for CI
if BUDGET not in ("smoke", "teach"):
    raise ValueError(f"SPHINX_LAB_NB_BUDGET must be 'smoke' or 'teach', got {BUDGET!r}")
print("budget:", BUDGET)

from sphinx_lab.sim import render_device

render_device.configure()  # before anything imports sapien (ManiSkill's renderer); a no-op on a GPU machine

import matplotlib.pyplot as plt
import numpy as np

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.controller import ControllerConfig, WaypointController
from sphinx_lab.sim.base import SimConfig, make_backend
from sphinx_lab.spec import DenseSegment, WaypointSegment

TASK = "can"
SEED = 0
NUM_POINTS = 512 if BUDGET == "smoke" else 1024
spec = tasks.get(TASK)
print(type(spec).__doc__)

# %% [markdown]
# ## Cameras and the point cloud (PyBullet)
#
# Two external RGB-D cameras look at the table; a third camera sits on the wrist. The point cloud
# is made from the **external** cameras only: each depth image is back-projected to world points,
# the views are fused, cropped to the workspace box (which also crops the table away) and
# farthest-point-sampled to a fixed `N` points.


# %%
def camera_images(sim):
    """{camera name: rgb (H, W, 3) uint8} of the external cameras, on either backend."""
    out = {}
    for cam in sim.spec.scene().external_cameras():
        out[cam.name] = sim.render_rgb(cam.name)  # part of the SimBackend interface
    return out


pb = make_backend("pybullet", spec, SimConfig(num_points=NUM_POINTS))
state = pb.reset(SEED)
obs = pb.capture()
images = camera_images(pb)
fig, axs = plt.subplots(1, len(images) + 1, figsize=(4 * (len(images) + 1), 3.6))
for ax, (name, rgb) in zip(axs, images.items()):
    ax.imshow(rgb)
    ax.set_title(f"PyBullet · {name}")
    ax.axis("off")
axs[-1].imshow(obs.wrist_rgb)
axs[-1].set_title("PyBullet · wrist")
axs[-1].axis("off")
plt.show()
print(
    f"cloud: {obs.points_count} points after crop, FPS to {len(obs.points_xyz)}; "
    f"x {obs.points_xyz[:, 0].min():.2f}..{obs.points_xyz[:, 0].max():.2f} m, z >= {obs.points_xyz[:, 2].min():.3f} m"
)

# %% [markdown]
# ## The demonstrator's plan in the cloud
#
# Each waypoint is a full TCP pose plus a gripper command; each carries the 3-D **salient point**
# the demonstrator "clicked" (here: the can's top face for the approach/grasp/lift waypoints, the
# bin floor for the place waypoints). The dashed lines join each waypoint to its salient point:
# SPHINX learns to find the salient point in the cloud and the offset from it to the waypoint.

# %%
segments = spec.solve(state, spec.demo_rng(SEED))
wps = [s for s in segments if isinstance(s, WaypointSegment)]
for s in segments:
    if isinstance(s, WaypointSegment):
        print(
            f"{s.name:<14} pos {np.round(s.pose.pa, 3)}  gripper {'open' if s.gripper > 0.5 else 'closed'}"
            f"  salient {np.round(s.salient, 3)}"
        )
    else:
        print(f"{s.name:<14} dense segment (closed loop, up to {s.max_steps} steps)")


def plot_plan(ax, obs, wps, title):
    """3-D scatter of the cloud (its own colours), waypoints (tool z axis drawn) and salient points."""
    xyz, rgb = obs.points_xyz, obs.points_rgb / 255.0
    ax.scatter(xyz[:, 0], xyz[:, 1], xyz[:, 2], c=rgb, s=2, depthshade=False)
    for i, s in enumerate(wps):
        p, z = s.pose.pa, G.quat_to_matrix(s.pose.qa)[:, 2]
        col = "tab:green" if s.gripper > 0.5 else "tab:red"
        ax.scatter(*p, color=col, s=40, marker="o")
        ax.plot(*np.stack([p, p + 0.05 * z]).T, color=col)
        ax.text(*(p + [0, 0, 0.02]), f"{i}", fontsize=8)
        sp = np.asarray(s.salient)
        ax.scatter(*sp, color="magenta", s=90, marker="*")
        ax.plot(*np.stack([p, sp]).T, "k--", lw=0.7)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("z")
    ax.set_title(title)
    ax.view_init(elev=35, azim=-150)


fig = plt.figure(figsize=(7, 6))
plot_plan(
    fig.add_subplot(projection="3d"),
    obs,
    wps,
    f"{TASK}, seed {SEED}: waypoints (green open, red closed) and salient points (magenta)",
)
plt.show()

# %% [markdown]
# ## Running the demonstrator
#
# The plan is executed by the linear controller `C`: each waypoint becomes `k` control steps that
# move the commanded pose at most 1 cm (and 0.1 rad) per step, hold until the arm has reached the
# waypoint, then change the gripper and wait for the fingers to settle. This loop is what the
# recorder (`sphinx_lab.recorder`) runs, plus writing every step to the dataset.


# %%
def run_demo(sim, spec, seed):
    """Execute the scripted demonstrator; returns (success, k of each segment, ee positions (T, 3))."""
    state = sim.reset(seed)
    ctl = WaypointController(ControllerConfig())
    grip, ks, path = 1.0, [], [state.ee_pose.pa]
    last_cmd = state.ee_pose  # each segment is interpolated from the last *commanded* pose
    for seg in spec.solve(state, spec.demo_rng(seed)):
        if isinstance(seg, DenseSegment):
            for k in range(seg.max_steps):
                cmd = seg.act(state)
                if cmd is None:
                    break
                sim.apply(*cmd)
                state = sim.get_state()
                path.append(state.ee_pose.pa)
                last_cmd, grip = cmd
            ks.append(k)
            continue
        ctl.start(last_cmd, seg.pose, seg.gripper, grip)
        while (cmd := ctl.step(state.ee_pose)) is not None:  # the reached test uses the measured pose
            sim.apply(*cmd)
            state = sim.get_state()
            path.append(state.ee_pose.pa)
        grip, last_cmd = seg.gripper, seg.pose
        ks.append(ctl.k)
    return bool(spec.success(state)), ks, np.array(path)


t0 = time.time()
ok, ks, path = run_demo(pb, spec, SEED)
print(f"PyBullet: success={ok}, k per segment {ks}, {len(path) - 1} control steps in {time.time() - t0:.1f} s")
obs_end = pb.capture()
fig = plt.figure(figsize=(7, 6))
ax = fig.add_subplot(projection="3d")
plot_plan(ax, obs_end, wps, f"after the demo (success={ok}); black: the TCP path")
ax.plot(*path.T, "k-", lw=1)
plt.show()

# %% [markdown]
# ## The same task on ManiSkill3
#
# ManiSkill3/SAPIEN is the kit's main backend (on a CPU it renders with Mesa's lavapipe). The
# task file is the same; the initial state for the same seed is the same, so the two clouds should
# nearly coincide (their difference is rendering: pixel sampling, depth precision, the robot's
# meshes). The Chamfer distance measures it.

# %%
t0 = time.time()
ms = make_backend("maniskill", spec, SimConfig(num_points=NUM_POINTS))
ms_state = ms.reset(SEED)
ms_obs = ms.capture()
ms_images = camera_images(ms)
print(f"ManiSkill env + first capture: {time.time() - t0:.1f} s")
fig, axs = plt.subplots(1, len(ms_images) + 1, figsize=(4 * (len(ms_images) + 1), 3.6))
for ax, (name, rgb) in zip(axs, ms_images.items()):
    ax.imshow(rgb)
    ax.set_title(f"ManiSkill · {name}")
    ax.axis("off")
axs[-1].imshow(ms_obs.wrist_rgb)
axs[-1].set_title("ManiSkill · wrist")
axs[-1].axis("off")
plt.show()
for name in state.object_poses:
    d = np.linalg.norm(ms_state.object_poses[name].pa - pb.spec.initial_state(SEED).object_poses[name].pa)
    print(f"{name}: initial position differs by {d * 1000:.3f} mm between the backends")
pb.reset(SEED)
cd = G.chamfer_distance(ms_obs.points_xyz, pb.capture().points_xyz)
print(f"Chamfer distance between the two backends' initial clouds: {cd * 1000:.1f} mm")

# %%
fig = plt.figure(figsize=(7, 6))
plot_plan(fig.add_subplot(projection="3d"), ms_obs, spec.solve(ms_state, spec.demo_rng(SEED)), "ManiSkill cloud, same plan")
plt.show()
if BUDGET != "smoke":
    t0 = time.time()
    ok_ms, ks_ms, _ = run_demo(ms, spec, SEED)
    print(f"ManiSkill: success={ok_ms}, k per segment {ks_ms} ({time.time() - t0:.1f} s)")
ms.close()

# %% [markdown]
# ## The other tasks
#
# *Square* (a square nut onto a peg, 5 mm clearance) and *Drawer* (open a drawer by its handle).
# Look at where the salient points are: the nut's handle, the peg, the drawer handle.

# %%
others = [t for t in tasks.names() if t != TASK]
fig = plt.figure(figsize=(7 * len(others), 6))
for i, name in enumerate(others):
    sp = tasks.get(name)
    sim = make_backend("pybullet", sp, SimConfig(num_points=NUM_POINTS))
    st = sim.reset(SEED)
    o = sim.capture()
    plan = [s for s in sp.solve(st, sp.demo_rng(SEED)) if isinstance(s, WaypointSegment)]
    plot_plan(fig.add_subplot(1, len(others), i + 1, projection="3d"), o, plan, f"{name}: {len(plan)} waypoints")
    sim.close()
plt.show()

# %% [markdown]
# **Questions.**
# 1. Why is the wrist camera not part of the point cloud? (Hint: where is it when the arm moves,
#    and what does the dense policy use it for?)
# 2. Which waypoints share a salient point, and why does that make sense?
# 3. The cloud is cropped above z = 0.005 m. What would the table do to the salient map?

# %%
pb.close()
