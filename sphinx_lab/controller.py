"""The linear waypoint controller, C in the paper. Pure: no simulator inside.

Given the measured TCP pose each step, it commands an ee target that moves from the segment's
start pose towards the waypoint by at most ``delta`` metres and ``max_rot`` radians per step
(linear in position, slerp in rotation). Once the commanded pose has arrived it holds the waypoint
until the measured pose is within ``pos_tol``/``rot_tol`` (the *reached* test) or ``max_steps``
is hit, then changes the gripper and waits ``settle_steps`` for the fingers.

``k`` (the paper's k_t') is the number of control steps the segment took, gripper steps included.
The speed factor scales ``delta`` and ``max_rot`` (speed 2 = 2 cm per step, the paper's 2x).

Usage::

    ctl = WaypointController(ControllerConfig())
    ctl.start(current_pose, target_pose, gripper_target, gripper_now)
    while (cmd := ctl.step(measured_pose)) is not None:
        sim.apply(*cmd)               # cmd = (ee target Pose, gripper)
    ctl.k, ctl.reached
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional, Tuple

import numpy as np

from sphinx_lab.geometry import quat_angle, quat_slerp
from sphinx_lab.spec import Pose


@dataclass
class ControllerConfig:
    """Parameters of the linear waypoint controller."""

    delta: float = 0.01
    """Max translation of the commanded target per control step (metres)."""
    max_rot: float = 0.1
    """Max rotation of the commanded target per control step (radians)."""
    speed: float = 1.0
    """Speed factor multiplying ``delta`` and ``max_rot`` (2.0 = twice as fast)."""
    pos_tol: float = 0.005
    """Reached test: position tolerance (metres)."""
    rot_tol: float = 0.05
    """Reached test: rotation tolerance (radians)."""
    max_steps: int = 80
    """Step cap of the motion phase of one waypoint (before the gripper phase)."""
    settle_steps: int = 6
    """Steps to wait after a gripper change so the fingers settle."""
    gripper_eps: float = 0.25
    """A gripper target differing from the current command by more than this is a change."""

    def to_dict(self) -> dict:
        return asdict(self)


def steps_for(distance: float, angle: float, cfg: ControllerConfig) -> int:
    """Interpolation steps the commanded target needs: ``ceil(max(d/delta, angle/max_rot))``."""
    d = cfg.delta * cfg.speed
    r = cfg.max_rot * cfg.speed
    return int(max(math.ceil(distance / d - 1e-9), math.ceil(angle / r - 1e-9), 1 if (distance > 0 or angle > 0) else 0))


def linear_step(p, q, target_p, target_q, delta: float, max_rot: float):
    """One step of the linear controller: move the commanded pose ``(p, q)`` towards the target by
    at most ``delta`` metres and ``max_rot`` radians, translation and rotation in lock-step.

    With ``s = max(|target_p - p| / delta, angle(q, target_q) / max_rot)``: if ``s <= 1`` the
    target is returned; otherwise both move the fraction ``1/s`` of the way (position linearly,
    rotation by slerp). Repeated calls reach the target in exactly ``ceil(s)`` steps.
    Returns ``(p (3,), q (4,) wxyz)``.
    """
    p = np.asarray(p, dtype=np.float64)
    tp = np.asarray(target_p, dtype=np.float64)
    d = float(np.linalg.norm(tp - p))
    ang = float(quat_angle(q, target_q))
    s = max(d / delta, ang / max_rot)
    if s <= 1.0 + 1e-9:
        return tp.copy(), np.asarray(target_q, dtype=np.float64).copy()
    f = 1.0 / s
    return p + f * (tp - p), quat_slerp(q, target_q, f)


class WaypointController:
    """Steps one waypoint segment. See the module docstring."""

    def __init__(self, cfg: Optional[ControllerConfig] = None):
        self.cfg = cfg or ControllerConfig()
        self.done = True
        self.k = 0
        self.reached = False

    def start(self, current: Pose, target: Pose, gripper_target: float, gripper_cmd: float) -> None:
        self._p0 = current.pa
        self._q0 = current.qa
        self.target = target
        self._n = steps_for(float(np.linalg.norm(target.pa - self._p0)), float(quat_angle(self._q0, target.qa)), self.cfg)
        self._i = 0  # interpolation index
        self._cp, self._cq = self._p0.copy(), self._q0.copy()  # commanded pose
        self._motion_steps = 0
        self._grip_target = float(gripper_target)
        self._grip_cmd = float(gripper_cmd)
        self._grip_change = abs(self._grip_target - self._grip_cmd) > self.cfg.gripper_eps
        self._settle = 0
        self.phase = "move"
        self.k = 0
        self.reached = False
        self.done = False

    def is_reached(self, measured: Pose) -> bool:
        c = self.cfg
        return bool(
            np.linalg.norm(measured.pa - self.target.pa) <= c.pos_tol and quat_angle(measured.qa, self.target.qa) <= c.rot_tol
        )

    def step(self, measured: Pose, measured_gripper: Optional[float] = None) -> Optional[Tuple[Pose, float]]:
        """One control step from the measured TCP pose.

        Returns the (commanded ee target, commanded gripper) to apply, or ``None`` when the segment
        has finished (nothing to apply; ``done`` is then True). Only returned commands count in ``k``.
        """
        if self.done:
            raise RuntimeError("controller segment is done; call start() first")
        if self.phase == "move":
            arrived = self._i >= self._n
            if arrived and (self.is_reached(measured) or self._motion_steps >= self.cfg.max_steps):
                self.reached = self.is_reached(measured)
                if not self._grip_change:
                    self.done = True
                    return None
                self.phase = "grip"
            else:
                self._motion_steps += 1
                self.k += 1
                if self._i < self._n:
                    self._i += 1
                    c = self.cfg
                    self._cp, self._cq = linear_step(
                        self._cp, self._cq, self.target.pa, self.target.qa, c.delta * c.speed, c.max_rot * c.speed
                    )
                    return Pose.from_arrays(self._cp, self._cq), self._grip_cmd
                return self.target, self._grip_cmd
        # gripper phase: hold the pose, command the new gripper, wait for the fingers to settle
        if self._settle >= self.cfg.settle_steps:
            self.done = True
            return None
        self._grip_cmd = self._grip_target
        self._settle += 1
        self.k += 1
        return self.target, self._grip_cmd

    def interpolation_steps(self) -> int:
        return self._n
