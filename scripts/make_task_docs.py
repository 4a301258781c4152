"""Make ``docs/tasks.md`` and its images: for every task, the two external camera views and the
wrist view at reset, and a 3-D plot of the fused point cloud with the scripted demonstrator's
salient points and waypoints drawn in.

    .venv/bin/python scripts/make_task_docs.py                 # all tasks, seed 0, ManiSkill
    .venv/bin/python scripts/make_task_docs.py --tasks can --seed 3

If ``benchmarks/results/demos.json`` exists, its success rates are quoted in the page.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import List

from sphinx_lab import io

HAND_START, HAND_END = "<!-- hand-written: start -->", "<!-- hand-written: end -->"


def hand_written(path: str) -> List[str]:
    """The lines between the hand-written markers of the existing page (markers included), kept as
    they are; none when the page or the markers are missing."""
    if not os.path.exists(path):
        return []
    text = open(path).read()
    i, j = text.find(HAND_START), text.find(HAND_END)
    if i < 0 or j < i:
        return []
    return text[i : j + len(HAND_END)].split("\n") + [""]


@dataclass
class DocsConfig:
    """Options of the task-docs generator."""

    tasks: List[str] = field(
        default_factory=lambda: ["can", "can_wide", "square", "square_wide", "drawer", "cup_stack", "peg_insert"]
    )
    """Tasks to document."""
    seed: int = 0
    """Seed of the pictured initial state and demonstration."""
    backend: str = "maniskill"
    """Simulator backend that renders the images."""
    out_md: str = "docs/tasks.md"
    """Markdown page to write."""
    img_dir: str = "docs/img"
    """Folder for the PNGs (relative paths in the page point here)."""
    bench: str = "benchmarks/results/demos.json"
    """Benchmark results quoted in the page, if the file exists."""


def _save_fig(fig, path: str, dpi: int = 80) -> None:
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")


def render_task(name: str, seed: int, backend: str, img_dir: str) -> dict:
    """Render one task's images; returns facts for the page."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from sphinx_lab import tasks
    from sphinx_lab.geometry import quat_to_matrix
    from sphinx_lab.sim.base import SimConfig, make_backend
    from sphinx_lab.spec import WaypointSegment

    spec = tasks.get(name)
    sim = make_backend(backend, spec, SimConfig())
    try:
        state = sim.reset(seed)
        sc = spec.scene()
        cams = [c.name for c in sc.external_cameras()] + [sc.wrist_camera().name]
        images = [sim.render_rgb(c) for c in cams]
        obs = sim.capture()
        segs = spec.solve(state, spec.demo_rng(seed))
    finally:
        sim.close()

    fig, axes = plt.subplots(1, 3, figsize=(9, 3.2))
    for ax, im, c in zip(axes, images, cams):
        ax.imshow(im)
        ax.set_title(f"{c} ({im.shape[1]}x{im.shape[0]})", fontsize=9)
        ax.axis("off")
    views = os.path.join(img_dir, f"{name}_views.png")
    _save_fig(fig, views)
    plt.close(fig)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    # a hybrid task's dense segments have no pose or click: the plot shows the waypoints (numbered as
    # in the page's table, which lists the dense segments too)
    numbered = [(i, s) for i, s in enumerate(segs) if isinstance(s, WaypointSegment)]
    wp = np.array([s.pose.pa for _, s in numbered])  # (K, 3)
    sal = np.array([s.salient for _, s in numbered])  # (K, 3)
    # zoom on the task: the box around the waypoints and clicks, plus a margin
    lo = np.minimum(wp.min(0), sal.min(0)) - 0.06
    hi = np.maximum(wp.max(0), sal.max(0)) + 0.06
    keep = ((obs.points_xyz >= lo) & (obs.points_xyz <= hi)).all(1)
    P = obs.points_xyz[keep]  # (M, 3)
    ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=obs.points_rgb[keep] / 255.0, s=3, depthshade=False)
    ax.plot(*np.vstack([state.ee_pose.pa, wp]).T, "k--", lw=1, label="waypoint path")
    for i, s in numbered:
        col = "tab:blue" if s.gripper > 0.5 else "tab:orange"
        ax.scatter(*s.pose.pa, color=col, s=40, marker="o", depthshade=False)
        z = quat_to_matrix(s.pose.qa)[:, 2] * 0.04  # tool approach axis
        ax.plot(*np.stack([s.pose.pa, s.pose.pa + z]).T, color=col, lw=2)
        ax.text(*(s.pose.pa + [0, 0, 0.015]), f"{i + 1}", fontsize=8)
        ax.plot(*np.stack([s.pose.pa, s.salient]).T, color="red", lw=0.6, alpha=0.6)
    ax.scatter(sal[:, 0], sal[:, 1], sal[:, 2], color="red", marker="*", s=90, depthshade=False, label="salient clicks")
    ax.scatter([], [], color="tab:blue", label="waypoint, gripper open")
    ax.scatter([], [], color="tab:orange", label="waypoint, gripper closed")
    lo[2] = 0.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(hi - lo)  # metric: equal scale on all axes
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=30, azim=-160)
    ax.legend(loc="upper left", fontsize=7)
    ax.set_title(f"{name}, seed {seed}: fused cloud ({obs.points_count} points -> FPS {len(obs.points_xyz)}), zoomed", fontsize=9)
    cloud = os.path.join(img_dir, f"{name}_cloud.png")
    _save_fig(fig, cloud, dpi=90)
    plt.close(fig)
    return {"views": views, "cloud": cloud, "segments": segs, "points_count": obs.points_count, "doc": type(spec).__doc__}


def _dedent_doc(doc: str) -> str:
    import textwrap

    lines = doc.splitlines()
    return (lines[0].strip() + "\n" + textwrap.dedent("\n".join(lines[1:]))).strip()


def main(cfg: DocsConfig) -> None:
    import numpy as np

    from sphinx_lab.geometry import tool_euler
    from sphinx_lab.spec import WaypointSegment

    os.makedirs(cfg.img_dir, exist_ok=True)
    bench = {}
    if os.path.exists(cfg.bench):
        bench = io.read_json(cfg.bench)
    rel = os.path.relpath(cfg.img_dir, os.path.dirname(os.path.abspath(cfg.out_md)))
    md = [
        "# Tasks",
        "",
        "Generated by `scripts/make_task_docs.py`, except the part between the `hand-written` markers, which",
        "the generator keeps as it is. Each task is one simulator-free file in",
        "`tasks/`; the ManiSkill backend (`sphinx_lab/sim/maniskill.py`, envs `SphinxLab-<Task>-v1`) builds it.",
        "Images: the two external RGB-D cameras and the wrist camera at reset, then the fused, cropped",
        "world-frame cloud (external cameras only, table cropped away, FPS to 2048 points) with the scripted",
        "demonstrator's waypoints (numbered, with the tool's approach axis) and salient clicks (red stars).",
        "",
    ]
    md += hand_written(cfg.out_md)
    for name in cfg.tasks:
        r = render_task(name, cfg.seed, cfg.backend, cfg.img_dir)
        md += [f"## {name}", "", _dedent_doc(r["doc"]), ""]
        sw = bench.get("sweep", {}).get(name)
        if sw:
            md += [
                f"Scripted demonstrator on {sw['backend']}: **{sw['successes']}/{sw['seeds']}** seeds succeed "
                f"(mean {sw['mean_steps']:.0f} control steps per episode).",
                "",
            ]
        md += [
            f"![{name} camera views]({rel}/{os.path.basename(r['views'])})",
            "",
            f"![{name} point cloud, salient points and waypoints]({rel}/{os.path.basename(r['cloud'])})",
            "",
            "| # | waypoint | position (m) | tool Euler (rad) | gripper | salient click (m) |",
            "|---|---|---|---|---|---|",
        ]
        for i, s in enumerate(r["segments"]):
            if not isinstance(s, WaypointSegment):  # a dense segment: closed loop, no target or click
                md.append(f"| {i + 1} | {s.name} | dense: closed loop, at most {s.max_steps} steps | - | - | - |")
                continue
            e = tool_euler(s.pose.qa)
            md.append(
                f"| {i + 1} | {s.name} | {np.round(s.pose.pa, 3).tolist()} | {np.round(e, 2).tolist()} | "
                f"{s.gripper:.0f} | {np.round(s.salient, 3).tolist()} |"
            )
        md.append("")
    gen = bench.get("generation")
    if gen:
        md += [
            "## Generation cost",
            "",
            f"`sphinx-lab generate --task {gen['task']} --episodes {gen['episodes']} --workers {gen['workers']}`: "
            f"{gen['wall_s']:.0f} s wall time, {gen['size_mb']:.0f} MB ({gen['steps']} steps; "
            f"load average {gen['load_avg_start']:.1f} at the start on {gen['cpus']} CPUs).",
            "",
        ]
    io.write_text(cfg.out_md, "\n".join(md))
    print(f"wrote {cfg.out_md} and {len(cfg.tasks) * 2} images in {cfg.img_dir}")


if __name__ == "__main__":
    import tyro

    main(tyro.cli(DocsConfig))
