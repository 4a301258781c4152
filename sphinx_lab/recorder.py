"""Record one scripted hybrid demonstration into the dataset format. Backend-agnostic.

:func:`record_episode` resets the simulator, asks the task's scripted demonstrator for its
segments, runs every :class:`~sphinx_lab.spec.WaypointSegment` through the linear
:class:`~sphinx_lab.controller.WaypointController` and every
:class:`~sphinx_lab.spec.DenseSegment` closed-loop, and stores an observation at *every* control
step (the observation seen *before* that step's action), because temporal augmentation trains on
the interpolated steps. A last step with mode = terminate (holding the pose) ends the episode.

Per step it fills every field of :data:`sphinx_lab.data.format.STEP_FIELDS`:

* ``mode`` 0 waypoint / 1 dense / 2 terminate;
* ``waypoint`` = the segment's target: position (3), ``geometry.tool_euler`` (3), gripper (1);
  for dense steps the commanded action in the same layout;
* ``salient`` = the demonstrator's click (NaN on dense steps, which have none);
* ``segment_id`` / ``segment_start`` (t') / ``segment_len`` (k_t' = the controller's ``k``);
* and, when the backend returns them (``SimConfig.external_rgb``), the optional ``rgb_<camera>``
  images of the external cameras.

IK failures and waypoints the controller did not reach are never ignored: they end the episode,
are listed in ``info`` and make ``success`` False.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab.controller import ControllerConfig, WaypointController
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, Episode, external_rgb_field
from sphinx_lab.errors import ConfigError
from sphinx_lab.geometry import tool_euler
from sphinx_lab.sim.base import SimBackend
from sphinx_lab.spec import DenseSegment, Pose, TaskSpec, WaypointSegment, check_segments


def _wp_vector(pose: Pose, gripper: float) -> np.ndarray:
    """(7,) position, tool Euler xyz, gripper."""
    return np.concatenate([pose.pa, tool_euler(pose.qa), [float(gripper)]]).astype(np.float32)


class _Buffer:
    """Per-step arrays of one episode, appended step by step."""

    def __init__(self, observe: bool = True):
        self.observe = observe
        self.rows: Dict[str, List[Any]] = {
            k: []
            for k in (
                "points_xyz",
                "points_rgb",
                "points_count",
                "wrist_rgb",
                "ee_pos",
                "ee_quat",
                "gripper",
                "action",
                "mode",
                "waypoint",
                "segment_id",
                "segment_start",
                "segment_len",
                "salient",
            )
        }

    def add(self, obs, cmd: Pose, grip_cmd: float, mode: int, waypoint: np.ndarray, seg_id: int, seg_start: int, salient) -> None:
        r = self.rows
        if self.observe:
            r["points_xyz"].append(obs.points_xyz)
            r["points_rgb"].append(obs.points_rgb)
            r["points_count"].append(obs.points_count)
            r["wrist_rgb"].append(obs.wrist_rgb)
            r["ee_pos"].append(obs.ee_pos)
            r["ee_quat"].append(obs.ee_quat)
            r["gripper"].append(obs.gripper)
            if obs.external_rgb is not None:  # the optional rgb_<camera> fields (every step has the same cameras)
                for cam, img in obs.external_rgb.items():
                    r.setdefault(external_rgb_field(cam), []).append(img)
        r["action"].append(np.concatenate([cmd.pa, cmd.qa, [grip_cmd]]))
        r["mode"].append(mode)
        r["waypoint"].append(waypoint)
        r["segment_id"].append(seg_id)
        r["segment_start"].append(seg_start)
        r["segment_len"].append(0)  # filled when the segment ends
        r["salient"].append(np.asarray(salient, dtype=np.float32))

    def set_segment_len(self, seg_start: int, k: int) -> None:
        for t in range(seg_start, len(self)):
            self.rows["segment_len"][t] = int(k)

    def __len__(self) -> int:
        return len(self.rows["mode"])

    def arrays(self) -> Dict[str, np.ndarray]:
        r = self.rows
        extra = {k: np.stack(v).astype(np.uint8) for k, v in r.items() if k.startswith("rgb_")}  # (T, H, W, 3)
        return {
            **extra,
            "points_xyz": np.stack(r["points_xyz"]).astype(np.float32),  # (T, N, 3)
            "points_rgb": np.stack(r["points_rgb"]).astype(np.uint8),  # (T, N, 3)
            "points_count": np.asarray(r["points_count"], np.int32),  # (T,)
            "wrist_rgb": np.stack(r["wrist_rgb"]).astype(np.uint8),  # (T, H, W, 3)
            "ee_pos": np.stack(r["ee_pos"]).astype(np.float32),  # (T, 3)
            "ee_quat": np.stack(r["ee_quat"]).astype(np.float32),  # (T, 4)
            "gripper": np.asarray(r["gripper"], np.float32),  # (T,)
            "action": np.stack(r["action"]).astype(np.float32),  # (T, 8)
            "mode": np.asarray(r["mode"], np.uint8),  # (T,)
            "waypoint": np.stack(r["waypoint"]).astype(np.float32),  # (T, 7)
            "segment_id": np.asarray(r["segment_id"], np.int32),
            "segment_start": np.asarray(r["segment_start"], np.int32),
            "segment_len": np.asarray(r["segment_len"], np.int32),
            "salient": np.stack(r["salient"]).astype(np.float32),  # (T, 3)
        }


def record_episode(
    sim: SimBackend,
    spec: TaskSpec,
    seed: int,
    ctl_cfg: Optional[ControllerConfig] = None,
    max_steps: Optional[int] = None,
    observe: bool = True,
    demonstrator: str = "hybrid",
) -> Tuple[Optional[Episode], Dict[str, Any]]:
    """Run the scripted demonstrator of ``spec`` for ``seed`` in ``sim`` and record every step.

    ``demonstrator``: ``"hybrid"`` runs the task's ``solve``, ``"waypoint_only"`` its
    ``solve_waypoint_only`` (the tasks with a dense phase have one).
    ``max_steps`` caps the recorded steps (default: ``4 * spec.max_steps``, far above any demo).
    ``observe=False`` runs the very same physics without rendering any observation and returns
    ``(None, info)``: a cheap way to measure the demonstrator's success rate (rendering does not
    influence the simulation).
    Returns ``(episode, info)``; ``info`` holds ``success``, ``task_success``, ``num_steps``,
    ``segments`` (name, kind, k, reached per segment), ``ik_failures`` (step, segment, error),
    ``unreached`` (segment names) and ``error`` (why the episode was cut short, or None).
    """
    ctl_cfg = ctl_cfg or ControllerConfig()
    max_steps = int(max_steps or 4 * spec.max_steps)
    state = sim.reset(seed)
    solver = "solve" if demonstrator == "hybrid" else "solve_waypoint_only"
    if not hasattr(spec, solver):
        raise ConfigError(f"task '{spec.name}' has no {demonstrator} demonstrator ({solver}); use demonstrator='hybrid'")
    segments = getattr(spec, solver)(state, spec.demo_rng(seed))
    check_segments(segments)
    if not segments:
        raise ValueError(f"task '{spec.name}': solve() returned no segments for seed {seed}")
    buf = _Buffer(observe)
    ctl = WaypointController(ctl_cfg)
    info: Dict[str, Any] = {"seed": int(seed), "segments": [], "ik_failures": [], "unreached": [], "error": None}
    last_cmd: Pose = state.ee_pose
    grip_cmd = 1.0 if state.gripper > 0.5 else 0.0
    last_salient = np.full(3, np.nan, np.float32)
    last_wp = _wp_vector(state.ee_pose, grip_cmd)

    def step_once(cmd: Pose, g: float, seg_name: str) -> bool:
        """Apply one command; record IK failures. Returns False when the episode must stop."""
        r = sim.apply(cmd, g)
        if not r.ik_ok:
            info["ik_failures"].append(
                {"step": len(buf) - 1, "segment": seg_name, "ik_error": float(r.ik_error), "target": [float(x) for x in cmd.pa]}
            )
            info["error"] = f"IK failure in segment '{seg_name}' at step {len(buf) - 1} (error {r.ik_error:.3f} m)"
            return False
        return True

    ok = True
    for sid, seg in enumerate(segments):
        t0 = len(buf)
        name = seg.name or f"segment{sid}"
        if isinstance(seg, WaypointSegment):
            ctl.start(last_cmd, seg.pose, seg.gripper, grip_cmd)
            wp = _wp_vector(seg.pose, seg.gripper)
            while True:
                st = sim.get_state()
                out = ctl.step(st.ee_pose)
                if out is None:
                    break
                cmd, g = out
                if len(buf) >= max_steps:
                    info["error"] = f"step cap {max_steps} reached in segment '{name}'"
                    ok = False
                    break
                buf.add(sim.capture() if observe else None, cmd, g, MODE_WAYPOINT, wp, sid, t0, seg.salient)
                if not step_once(cmd, g, name):
                    ok = False
                    break
                last_cmd, grip_cmd = cmd, g
            buf.set_segment_len(t0, ctl.k)
            info["segments"].append({"name": name, "kind": "waypoint", "k": int(ctl.k), "reached": bool(ctl.reached)})
            if ok and not ctl.reached:
                info["unreached"].append(name)
                info["error"] = f"waypoint '{name}' not reached within {ctl_cfg.max_steps} steps"
                ok = False
            last_cmd = seg.pose if ok else last_cmd
            last_salient, last_wp = np.asarray(seg.salient, np.float32), wp
        elif isinstance(seg, DenseSegment):
            n = 0
            while n < seg.max_steps:
                out = seg.act(sim.get_state())
                if out is None:
                    break
                cmd, g = out
                if len(buf) >= max_steps:
                    info["error"] = f"step cap {max_steps} reached in segment '{name}'"
                    ok = False
                    break
                buf.add(sim.capture() if observe else None, cmd, g, MODE_DENSE, _wp_vector(cmd, g), sid, t0, np.full(3, np.nan))
                n += 1
                if not step_once(cmd, g, name):
                    ok = False
                    break
                last_cmd, grip_cmd = cmd, g
            buf.set_segment_len(t0, n)
            info["segments"].append({"name": name, "kind": "dense", "k": n, "reached": True})
        if not ok:
            break
    # terminate: one step holding the last command
    t0 = len(buf)
    buf.add(sim.capture() if observe else None, last_cmd, grip_cmd, MODE_TERMINATE, last_wp, len(segments), t0, last_salient)
    buf.set_segment_len(t0, 1)
    if ok:
        ok = step_once(last_cmd, grip_cmd, "terminate")
    task_success = bool(spec.success(sim.get_state()))
    success = bool(ok and task_success)
    info.update(task_success=task_success, success=success, num_steps=len(buf))
    if not observe:
        return None, info
    task = getattr(spec, "inner", spec)  # a perturbed scene (sphinx_lab.perturb) runs its task's demonstrator
    ep = Episode(
        steps=buf.arrays(),
        seed=int(seed),
        success=success,
        task=spec.name,
        backend=sim.name,
        demonstrator=f"{type(task).__module__}.{type(task).__name__}.{solver}",
        demonstrator_version=str(spec.demonstrator_version),
        controller=ctl_cfg.to_dict(),
        cameras=sim.camera_info(),
    )
    return ep, info
