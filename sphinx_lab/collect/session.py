"""The simulator side of hand-collected hybrid demonstrations: a recording state machine, no GUI.

:class:`CollectSession` is what the web page (:mod:`sphinx_lab.collect.app`) drives, and what the
tests drive without a browser. It records exactly what the scripted recorder
(:func:`sphinx_lab.recorder.record_episode`) records, step by step, in the same fields:

* :meth:`~CollectSession.click` picks the cloud point nearest a ray (a click on the page) as the
  salient point ``z``; it stays selected until the next click;
* :meth:`~CollectSession.go` runs the linear :class:`~sphinx_lab.controller.WaypointController` to a
  waypoint ``w`` and records every interpolated step: mode 0, ``waypoint`` = ``w`` (position, tool
  Euler, gripper), ``salient`` = ``z``, ``segment_id`` / ``segment_start`` / ``segment_len`` = k;
* :meth:`~CollectSession.jog` is one dense step (mode 1, ``salient`` NaN, ``waypoint`` = the
  commanded action, a move of at most 1 cm / 0.1 rad); consecutive jogs form one dense segment;
* :meth:`~CollectSession.undo` drops the last segment (a waypoint, or the run of jogs since the
  last Go or mode switch) and restores the simulator by replaying: ``reset(seed)`` and every
  recorded command again (backend-agnostic; bit-identical on PyBullet, whose reset rebuilds the scene);
* :meth:`~CollectSession.done` appends the terminate step and commits the episode (demonstrator
  ``human-gui``) through the crash-safe :class:`~sphinx_lab.data.writer.DatasetWriter`;
  :meth:`~CollectSession.discard` (a new scene) and :meth:`~CollectSession.reset` (the same scene
  again) write nothing.

Each recorded step stores the observation *before* its action. The session keeps the current
observation (``obs``), captured once after every applied step, so a step costs one capture.
A waypoint that hits an IK failure, or that the controller does not reach, is rolled back (undone)
at once: only reached waypoints are recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from sphinx_lab.controller import ControllerConfig, WaypointController
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, Episode
from sphinx_lab.errors import SphinxLabError
from sphinx_lab.geometry import quat_mul
from sphinx_lab.recorder import _Buffer, _wp_vector
from sphinx_lab.sim.base import Observation, SimBackend
from sphinx_lab.spec import Pose, SimState, TaskSpec, yaw_quat

DEMONSTRATOR = "human-gui"
"""The ``demonstrator`` attribute of every episode recorded by hand."""
DEMONSTRATOR_VERSION = "1"
"""Bump when the recording protocol of this module changes."""
MAX_JOG_STEP = 0.01
"""Largest translation of one dense jog step (metres)."""
MAX_JOG_YAW = 0.1
"""Largest rotation of one dense jog step (radians; the controller's ``max_rot``)."""

StepCallback = Callable[[Observation], None]


class CollectError(SphinxLabError):
    """An action the session cannot do now (no click yet, nothing recorded, the task not solved)."""


# ----------------------------------------------------------------------------------------------
# Picking: a click's ray -> a cloud point
# ----------------------------------------------------------------------------------------------


def ray_distances(xyz: np.ndarray, origin, direction) -> Tuple[np.ndarray, np.ndarray]:
    """Per point: distance to the ray ``origin + t * direction`` (t >= 0) and its depth ``t``.
    Points behind the origin are measured to the origin itself (depth 0)."""
    o = np.asarray(origin, np.float64)
    d = np.asarray(direction, np.float64)
    d = d / np.linalg.norm(d)
    v = np.asarray(xyz, np.float64) - o
    t = np.maximum(v @ d, 0.0)
    return np.linalg.norm(v - t[:, None] * d, axis=1), t


def pick_point(xyz: np.ndarray, origin, direction, max_dist: float = 0.03, front_tol: float = 0.004) -> Optional[int]:
    """The index of the cloud point a click on the ray picks, or None if none is within
    ``max_dist`` of it. The nearest point to the ray wins, except that a point nearer the camera
    (smaller depth) within ``front_tol`` of that distance is preferred: a ray through an object
    passes its front and its back surface about equally close, and the click means the front."""
    dist, t = ray_distances(xyz, origin, direction)
    if not len(dist):
        return None
    best = float(dist.min())
    if best > max_dist:
        return None
    near = np.flatnonzero(dist <= best + front_tol)
    return int(near[np.argmin(t[near])])


# ----------------------------------------------------------------------------------------------
# The session
# ----------------------------------------------------------------------------------------------


@dataclass
class _Step:
    obs: Observation
    cmd: Pose
    grip: float
    mode: int
    waypoint: np.ndarray
    salient: np.ndarray


@dataclass
class Segment:
    """One recorded segment: a waypoint (``kind="waypoint"``) or a run of dense jogs."""

    kind: str
    steps: List[_Step] = field(default_factory=list)
    k: int = 0
    target: Optional[Pose] = None
    gripper: float = 1.0
    salient: Optional[np.ndarray] = None
    end_state: Optional[SimState] = None

    def summary(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"kind": self.kind, "steps": len(self.steps), "k": int(self.k)}
        if self.kind == "waypoint":
            out.update(target=[round(float(x), 4) for x in self.target.p], gripper=float(self.gripper))
            out["salient"] = [round(float(x), 4) for x in self.salient]
        return out


def _state_gap(a: SimState, b: SimState) -> float:
    """Largest position difference (metres) of the TCP and the objects between two states."""
    gaps = [float(np.linalg.norm(a.ee_pose.pa - b.ee_pose.pa))]
    gaps += [float(np.linalg.norm(a.object_poses[n].pa - b.object_poses[n].pa)) for n in a.object_poses if n in b.object_poses]
    return max(gaps)


class CollectSession:
    """Record hybrid demonstrations by hand in ``sim`` (see the module docstring).

    ``writer`` (a :class:`~sphinx_lab.data.writer.DatasetWriter`) receives the episodes on
    :meth:`done`; without one, :meth:`done` returns the episode only. Seeds start at ``seed`` and
    skip those already in the file. ``keep_failures``: :meth:`done` also stores an episode whose
    task is not solved (``success`` False); otherwise it refuses with a :class:`CollectError`.
    """

    def __init__(
        self,
        sim: SimBackend,
        spec: TaskSpec,
        seed: int = 0,
        writer=None,
        ctl_cfg: Optional[ControllerConfig] = None,
        keep_failures: bool = False,
    ):
        self.sim, self.spec, self.writer = sim, spec, writer
        self.ctl_cfg = ctl_cfg or ControllerConfig()
        self.keep_failures = bool(keep_failures)
        self._used = set(writer.committed_seeds()) if writer is not None else set()
        self.seed = self._free_seed(int(seed))
        self.saved: List[str] = []
        self.salient: Optional[np.ndarray] = None
        self.last_replay_gap = 0.0
        self._start(self.seed)

    # -- state ---------------------------------------------------------------------------------

    def _free_seed(self, s: int) -> int:
        while s in self._used:
            s += 1
        return s

    def _start(self, seed: int) -> None:
        self.seed = int(seed)
        self.segments: List[Segment] = []
        self.mode = "waypoint"
        self._dense_open = False
        self.state0 = self.sim.reset(self.seed)
        self.obs = self.sim.capture()

    @property
    def num_steps(self) -> int:
        return sum(len(s.steps) for s in self.segments)

    def last_command(self) -> Tuple[Pose, float]:
        """The pose and gripper last commanded (at the start: the measured ones)."""
        for seg in reversed(self.segments):
            if seg.steps:
                return seg.steps[-1].cmd, seg.steps[-1].grip
        return self.state0.ee_pose, (1.0 if self.state0.gripper > 0.5 else 0.0)

    def state(self) -> SimState:
        return self.sim.get_state()

    def task_success(self) -> bool:
        """The task's success predicate on the current state."""
        return bool(self.spec.success(self.sim.get_state()))

    def summary(self) -> List[Dict[str, Any]]:
        return [s.summary() for s in self.segments]

    # -- clicks --------------------------------------------------------------------------------

    def click(self, origin, direction, **kw) -> Optional[np.ndarray]:
        """Pick the current cloud's point nearest the ray; it becomes the salient point.
        Returns the point, or None (the selection unchanged) when the ray misses the cloud."""
        n = int(self.obs.points_count)
        xyz = self.obs.points_xyz[: max(1, min(n, len(self.obs.points_xyz)))]
        i = pick_point(xyz, origin, direction, **kw)
        if i is None:
            return None
        self.salient = np.asarray(xyz[i], np.float32).copy()
        return self.salient

    def set_salient(self, point) -> None:
        self.salient = np.asarray(point, np.float32).reshape(3).copy()

    # -- mode ----------------------------------------------------------------------------------

    def set_mode(self, mode: str) -> None:
        """``"waypoint"`` or ``"dense"``; a switch ends the current run of jogs."""
        if mode not in ("waypoint", "dense"):
            raise CollectError(f"unknown mode {mode!r}; use 'waypoint' or 'dense'")
        self.mode = mode
        self._dense_open = False

    # -- one step ------------------------------------------------------------------------------

    def _step(self, seg: Segment, cmd: Pose, grip: float, mode: int, wp, salient, on_step) -> bool:
        """Record the current observation with this action, apply it, capture the next one."""
        seg.steps.append(_Step(self.obs, cmd, float(grip), mode, np.asarray(wp, np.float32), np.asarray(salient, np.float32)))
        r = self.sim.apply(cmd, grip)
        self.obs = self.sim.capture()
        if on_step is not None:
            on_step(self.obs)
        return bool(r.ik_ok)

    # -- waypoints -----------------------------------------------------------------------------

    def go(self, target: Pose, gripper: float, on_step: Optional[StepCallback] = None) -> Dict[str, Any]:
        """Execute the waypoint ``(target, gripper)`` with the linear controller from the last
        command, recording every step with the current salient point. ``on_step(obs)`` is called
        after each applied step. Returns ``{"ok", "k", "steps", "reached", "error"}``; a waypoint
        with an IK failure or not reached is rolled back (``ok`` False, nothing recorded)."""
        if self.salient is None:
            raise CollectError("click a salient point on the cloud first (the waypoint is anchored to it)")
        gripper = 1.0 if float(gripper) > 0.5 else 0.0
        self._dense_open = False
        start, grip_now = self.last_command()
        ctl = WaypointController(self.ctl_cfg)
        ctl.start(start, target, gripper, grip_now)
        wp = _wp_vector(target, gripper)
        seg = Segment("waypoint", target=target, gripper=gripper, salient=self.salient.copy())
        self.segments.append(seg)
        error = None
        while True:
            out = ctl.step(self.sim.get_state().ee_pose)
            if out is None:
                break
            if not self._step(seg, out[0], out[1], MODE_WAYPOINT, wp, seg.salient, on_step):
                error = "IK failure: the arm cannot reach that pose"
                break
        seg.k = int(ctl.k)
        if error is None and not ctl.reached:
            error = f"the waypoint was not reached within {self.ctl_cfg.max_steps} steps (blocked?)"
        info = {"ok": error is None, "k": seg.k, "steps": len(seg.steps), "reached": bool(ctl.reached), "error": error}
        if error is not None:
            self.undo()
            info["error"] = error + "; rolled back, choose another waypoint"
        else:
            seg.end_state = self.sim.get_state()
        return info

    # -- dense jogs ----------------------------------------------------------------------------

    def jog(
        self, dpos: Sequence[float] = (0.0, 0.0, 0.0), dyaw: float = 0.0, gripper: Optional[float] = None, on_step=None
    ) -> Dict[str, Any]:
        """One dense step: move the last command by ``dpos`` (world frame; at most 1 cm, longer
        moves are shortened), rotate it by ``dyaw`` about world z (at most 0.1 rad) and set the
        gripper (None: unchanged). A zero jog holds the pose for one step (e.g. while the fingers
        close). Returns ``{"ok", "step", "cmd"}``."""
        if self.mode != "dense":
            raise CollectError("switch to Dense mode to jog")
        d = np.asarray(dpos, np.float64).reshape(3)
        n = float(np.linalg.norm(d))
        if n > MAX_JOG_STEP:
            d *= MAX_JOG_STEP / n
        dyaw = float(np.clip(dyaw, -MAX_JOG_YAW, MAX_JOG_YAW))
        last, grip = self.last_command()
        g = grip if gripper is None else (1.0 if float(gripper) > 0.5 else 0.0)
        cmd = Pose.from_arrays(last.pa + d, quat_mul(yaw_quat(dyaw), last.qa))
        if not (self._dense_open and self.segments and self.segments[-1].kind == "dense"):
            self.segments.append(Segment("dense"))
            self._dense_open = True
        seg = self.segments[-1]
        ok = self._step(seg, cmd, g, MODE_DENSE, _wp_vector(cmd, g), np.full(3, np.nan, np.float32), on_step)
        seg.k = len(seg.steps)
        seg.end_state = self.sim.get_state()
        return {"ok": ok, "step": float(np.linalg.norm(d)), "cmd": cmd}

    # -- undo / reset / discard ----------------------------------------------------------------

    def undo(self) -> bool:
        """Drop the last segment and restore the simulator to the state before it: reset(seed)
        and replay every remaining recorded command. Returns False when there was nothing to undo.
        ``last_replay_gap`` is the largest TCP/object position difference (metres) between the
        replayed state and the one recorded after the remaining last segment (0 on PyBullet)."""
        if not self.segments:
            return False
        self.segments.pop()
        self._dense_open = False
        self.sim.reset(self.seed)
        for seg in self.segments:
            for st in seg.steps:
                self.sim.apply(st.cmd, st.grip)
        now = self.sim.get_state()
        ref = self.segments[-1].end_state if self.segments else self.state0
        self.last_replay_gap = _state_gap(now, ref) if ref is not None else 0.0
        self.obs = self.sim.capture()
        return True

    def reset(self) -> None:
        """Start this episode again from scratch (same seed, same scene); nothing is written."""
        self.salient = None
        self._start(self.seed)

    def discard(self) -> None:
        """Drop this episode and start a new one on the next seed; nothing is written."""
        self._used.add(self.seed)
        self.salient = None
        self._start(self._free_seed(self.seed + 1))

    # -- done ----------------------------------------------------------------------------------

    def build_episode(self) -> Episode:
        """The episode so far plus its terminate step (applied in the simulator, as the recorder does)."""
        if not self.segments:
            raise CollectError("nothing recorded yet: click a point and press Go first")
        buf = _Buffer(observe=True)
        last_wp = _wp_vector(self.state0.ee_pose, 1.0 if self.state0.gripper > 0.5 else 0.0)
        last_salient = np.full(3, np.nan, np.float32)
        for sid, seg in enumerate(self.segments):
            t0 = len(buf)
            for st in seg.steps:
                buf.add(st.obs, st.cmd, st.grip, st.mode, st.waypoint, sid, t0, st.salient)
            buf.set_segment_len(t0, seg.k if seg.kind == "waypoint" else len(seg.steps))
            if seg.kind == "waypoint":
                last_wp, last_salient = _wp_vector(seg.target, seg.gripper), seg.salient
        cmd, grip = self.last_command()
        t0 = len(buf)
        buf.add(self.obs, cmd, grip, MODE_TERMINATE, last_wp, len(self.segments), t0, last_salient)
        buf.set_segment_len(t0, 1)
        r = self.sim.apply(cmd, grip)
        self.obs = self.sim.capture()
        success = bool(r.ik_ok and self.task_success())
        return Episode(
            steps=buf.arrays(),
            seed=self.seed,
            success=success,
            task=self.spec.name,
            backend=self.sim.name,
            demonstrator=DEMONSTRATOR,
            demonstrator_version=DEMONSTRATOR_VERSION,
            controller=self.ctl_cfg.to_dict(),
            cameras=self.sim.camera_info(),
        )

    def done(self) -> Tuple[Episode, Optional[str]]:
        """End the episode: append the terminate step, commit it to the writer (if any) and start
        the next episode on a new seed. Returns ``(episode, name in the file or None)``. Refuses
        (:class:`CollectError`, nothing changed) when the task is not solved, unless ``keep_failures``."""
        if not self.segments:
            raise CollectError("nothing recorded yet: click a point and press Go first")
        if not self.keep_failures and not self.task_success():
            raise CollectError(
                "the task is not solved yet: go on, Undo, or Discard (start with --keep-failures to store failures too)"
            )
        ep = self.build_episode()
        name = self.writer.append(ep) if self.writer is not None else None
        if name is not None:
            self.saved.append(name)
        self._used.add(self.seed)
        self.salient = None
        self._start(self._free_seed(self.seed + 1))
        return ep, name
