"""The hybrid executor: SPHINX's mode-switching state machine (paper section 3.3, appendix C).

::

             ┌─────────────── waypoint mode ───────────────┐
   reset ──► │ capture cloud ─► waypoint policy ─► mode?    │
             │      ▲                │ waypoint             │── terminate ──► stop
             │      └── controller ◄─┘ (≤ 1 cm per step)    │
             └──────────────────────┬───────────────────────┘
                                    │ dense
             ┌──────────────── dense mode ─────────────────┐
             │ wrist image + proprio ─► dense policy ─► a chunk of 16 actions;
             │ the first 8 run open-loop (Δ clipped to 5 cm / 0.2 rad);
             │ each action's mode value goes into the ModeBuffer:
             │   5 values all < 0.5 ─► back to waypoint mode
             │   5 values all > 1.3 ─► terminate
             │   otherwise           ─► clear the buffer, stay dense
             └─────────────────────────────────────────────┘

Everything the state machine decides by is a field of :class:`HybridConfig`. :func:`rollout`
records, per episode, the mode of every control step (the *timeline*), the steps spent in each
mode, and every switch with the step it happened at.

A dense action is 8-D: Δposition (3, metres, world frame), Δrotation (3, world-frame Euler xyz of
``R_target · R_ee⁻¹``), gripper (1 open .. 0 closed), mode (0 waypoint, 1 dense, 2 terminate, as
a real number). It is applied to the TCP pose *measured* at the step it runs, the same way the
dense dataset computed it from the demonstrations (``sphinx_lab.data.dense_dataset``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

import numpy as np

from sphinx_lab.errors import ConfigError

WAYPOINT, DENSE, TERMINATE = "waypoint", "dense", "terminate"
"""The three modes, as the executor names them (``sphinx_lab.data.format.MODE_NAMES`` order)."""


@dataclass
class HybridConfig:
    """The hybrid executor's thresholds, window, chunking, clipping and caps (paper appendix C)."""

    window: int = 5
    """Mode values collected before the buffer decides (paper: 5)."""
    to_waypoint: float = 0.5
    """All ``window`` values below this: switch back to waypoint mode (paper: 0.5)."""
    to_terminate: float = 1.3
    """All ``window`` values above this: terminate the episode (paper: 1.3)."""
    action_steps: int = 8
    """Actions of each predicted chunk executed open-loop before the next dense policy call (paper: 8)."""
    max_delta_pos: float = 0.05
    """A dense action's translation is clipped to this norm (metres; paper: 5 cm)."""
    max_delta_rot: float = 0.2
    """A dense action's rotation is clipped to this angle (radians; paper: 0.2)."""
    max_dense_steps: int = 400
    """Cap on the control steps of one dense phase (a policy that never leaves dense mode)."""
    start_mode: str = WAYPOINT
    """``waypoint`` (SPHINX) or ``dense`` (a dense-only policy such as DP runs the whole episode)."""

    def __post_init__(self):
        if self.window < 1 or self.action_steps < 1 or self.max_dense_steps < 1:
            raise ConfigError("hybrid.window, hybrid.action_steps and hybrid.max_dense_steps must be >= 1")
        if not self.to_waypoint < self.to_terminate:
            raise ConfigError(f"hybrid.to_waypoint ({self.to_waypoint}) must be below hybrid.to_terminate ({self.to_terminate})")
        if self.start_mode not in (WAYPOINT, DENSE):
            raise ConfigError(f"hybrid.start_mode must be 'waypoint' or 'dense', got {self.start_mode!r}")
        if self.max_delta_pos <= 0 or self.max_delta_rot <= 0:
            raise ConfigError("hybrid.max_delta_pos and hybrid.max_delta_rot must be > 0")


@dataclass
class ModeBuffer:
    """The dense phase's switching rule: buffer the predicted mode values; once ``window`` of
    them are in, decide and clear.

    >>> buf = ModeBuffer(window=3)
    >>> [buf.push(v) for v in (1.0, 0.2, 0.1)]          # mixed: stay dense
    ['dense', 'dense', 'dense']
    >>> [buf.push(v) for v in (0.1, 0.3, 0.4)]          # all below 0.5: back to waypoint mode
    ['dense', 'dense', 'waypoint']
    >>> [buf.push(v) for v in (1.9, 2.0, 1.4)]          # all above 1.3: terminate
    ['dense', 'dense', 'terminate']
    """

    window: int = 5
    to_waypoint: float = 0.5
    to_terminate: float = 1.3
    values: List[float] = field(default_factory=list)

    def push(self, mode_value: float) -> str:
        """Add one predicted mode value; return the mode to be in next: 'dense', 'waypoint' or 'terminate'."""
        self.values.append(float(mode_value))
        if len(self.values) < self.window:
            return DENSE
        full, self.values = self.values, []
        if all(v < self.to_waypoint for v in full):
            return WAYPOINT
        if all(v > self.to_terminate for v in full):
            return TERMINATE
        return DENSE


def mode_decisions(mode_values, window: int = 5, to_waypoint: float = 0.5, to_terminate: float = 1.3) -> List[str]:
    """The :class:`ModeBuffer`'s answer after each of ``mode_values`` in turn (the reference of the
    ``mode_buffer`` exercise); a dense phase ends at the first answer that is not 'dense'.

    >>> mode_decisions([1.0, 0.2, 0.3, 0.1, 0.4, 0.2], window=3)
    ['dense', 'dense', 'dense', 'dense', 'dense', 'waypoint']
    """
    buf = ModeBuffer(window, to_waypoint, to_terminate)
    return [buf.push(float(v)) for v in mode_values]


OBSERVATIONS = ("wrist", "cameras", "cloud")
"""What a dense-mode policy can ask the executor to render (its ``observation`` attribute):
``wrist`` the wrist image and proprio (SPHINX's dense policy), ``cameras`` every camera's image
(``Observation.external_rgb`` for the external ones; image baselines such as DP), ``cloud`` the
full capture with the fused point cloud (point-cloud baselines such as DP3)."""


def dense_observation(sim, wrist_camera: str, needs: str = "wrist", external: Optional[List[str]] = None):
    """What a dense-mode policy sees, rendered as cheaply as its ``needs`` allow: ``wrist`` renders
    only the wrist camera (an :class:`~sphinx_lab.sim.base.Observation` with no points),
    ``cameras`` adds every external camera's image (``external``: their names, default the
    scene's), ``cloud`` is the full :meth:`capture`."""
    from sphinx_lab.sim.base import Observation

    if needs == "cloud":
        return sim.capture()
    st = sim.get_state()
    ext = None
    if needs == "cameras":
        names = external if external is not None else [c.name for c in sim.spec.scene().external_cameras()]
        ext = {n: sim.render_rgb(n) for n in names}
    return Observation(
        points_xyz=np.zeros((0, 3), np.float32),
        points_rgb=np.zeros((0, 3), np.uint8),
        points_count=0,
        wrist_rgb=sim.render_rgb(wrist_camera),
        ee_pos=st.ee_pose.pa.astype(np.float32),
        ee_quat=st.ee_pose.qa.astype(np.float32),
        gripper=float(st.gripper),
        external_rgb=ext,
    )


class _Timeline:
    """The mode of every control step, kept run-length encoded: ``[[mode, first_step, n_steps], ...]``."""

    def __init__(self):
        self.runs: List[List[Any]] = []

    def add(self, mode: str, step: int) -> None:
        if self.runs and self.runs[-1][0] == mode:
            self.runs[-1][2] += 1
        else:
            self.runs.append([mode, int(step), 1])

    def steps_per_mode(self) -> Dict[str, int]:
        out = {WAYPOINT: 0, DENSE: 0}
        for m, _, n in self.runs:
            out[m] = out.get(m, 0) + n
        return out


def rollout(
    sim,
    waypoint_policy,
    ctl_cfg,
    seed: int,
    max_steps: int,
    max_decisions: int,
    rng: np.random.Generator,
    frames: Optional[list] = None,
    keep_obs: bool = False,
    dense_policy=None,
    hybrid: Optional[HybridConfig] = None,
) -> Dict[str, Any]:
    """One closed-loop episode of the hybrid executor; returns a JSON-able record.

    ``waypoint_policy.predict(obs, rng)`` returns a dict with ``mode`` (an int of
    ``sphinx_lab.data.format``), ``pos``, ``quat``, ``euler``, ``gripper`` and ``mode_probs``, and
    for salient variants ``salient_mean`` (3,), which each decision's record keeps as ``salient``;
    ``dense_policy.predict(obs, rng)`` returns ``{"actions": (H, 8)}`` (see the module docstring);
    its optional ``observation`` attribute (one of :data:`OBSERVATIONS`, default ``wrist``) says
    what ``obs`` must hold.
    Without a dense policy a predicted dense mode ends the episode (``reason = "dense_requested"``):
    the waypoint-only SPHINX. An episode ends on success (checked after every control step), on
    terminate, at ``max_steps`` control steps, after ``max_decisions`` waypoint predictions, or
    after ``hybrid.max_dense_steps`` steps of one dense phase. With ``waypoint_policy=None`` and
    ``hybrid.start_mode = "dense"`` the dense policy runs the whole episode (a dense-only policy:
    a vote for waypoint mode keeps it dense, a vote to terminate ends the episode).

    ``frames``: if a list, the wrist image is appended every control step (a GIF).
    ``keep_obs``: keep the first observation and prediction (for plotting) under ``_first``.
    """
    from sphinx_lab.controller import WaypointController
    from sphinx_lab.data.format import MODE_DENSE, MODE_NAMES, MODE_TERMINATE
    from sphinx_lab.geometry import apply_pose_delta, clip_pose_delta
    from sphinx_lab.spec import Pose

    h = hybrid or HybridConfig()
    t0 = time.time()
    state = sim.reset(seed)
    ctl = WaypointController(ctl_cfg)
    scene = sim.spec.scene()  # camera names once per episode, not at every dense call
    wrist = scene.wrist_camera()
    wrist_name = wrist.name if wrist is not None else "wrist"
    needs = getattr(dense_policy, "observation", "wrist")
    external = [c.name for c in scene.external_cameras()] if needs == "cameras" else None
    grip_cmd = 1.0
    steps, renders, ik_fail, dense_calls = 0, 0, 0, 0
    success, reason = False, "step_cap"
    decisions: List[dict] = []
    switches: List[dict] = []
    timeline = _Timeline()
    first = None
    t_render = t_policy = 0.0
    mode = h.start_mode if dense_policy is not None else WAYPOINT

    def after_step(info, g: float, m: str) -> bool:
        """Book-keeping after one control step; True when the task is solved."""
        nonlocal steps, grip_cmd, ik_fail, state
        grip_cmd = g
        ik_fail += int(not info.ik_ok)
        timeline.add(m, steps)
        steps += 1
        state = sim.get_state()
        if frames is not None:
            frames.append(sim.capture().wrist_rgb)
        return bool(sim.spec.success(state))

    def switch(to: str) -> None:
        nonlocal mode
        switches.append({"step": steps, "from": mode, "to": to})
        mode = to

    while steps < max_steps and not success:
        if mode == WAYPOINT:
            if len(decisions) >= max_decisions:
                reason = "decision_cap"
                break
            tr = time.time()
            obs = sim.capture()
            renders += 1
            tp = time.time()
            pred = waypoint_policy.predict(obs, rng=rng)
            t_render += tp - tr
            t_policy += time.time() - tp
            if keep_obs and first is None:
                first = {"obs": obs, "pred": pred, "state": state}
            decisions.append(
                {
                    "step": steps,
                    "mode": MODE_NAMES[pred["mode"]],
                    "pos": pred["pos"],
                    "euler": pred["euler"],
                    "gripper": pred["gripper"],
                    "mode_probs": pred["mode_probs"],
                }
            )
            if "salient_mean" in pred:  # the mean of the selected salient points (3,), world frame
                decisions[-1]["salient"] = np.asarray(pred["salient_mean"])
            if pred["mode"] == MODE_TERMINATE:
                reason = "terminate"
                break
            if pred["mode"] == MODE_DENSE:
                if dense_policy is None:
                    reason = "dense_requested"  # waypoint-only: no dense policy to hand over to
                    break
                switch(DENSE)
                continue
            ctl.start(state.ee_pose, Pose.from_arrays(pred["pos"], pred["quat"]), pred["gripper"], grip_cmd)
            k = 0
            while steps < max_steps:
                cmd = ctl.step(state.ee_pose)
                if cmd is None:
                    break
                k += 1
                if after_step(sim.apply(*cmd), cmd[1], WAYPOINT):
                    success = True
                    break
            decisions[-1]["k"] = k
            decisions[-1]["reached"] = bool(ctl.reached)
        else:  # dense mode: chunks of open-loop delta actions, the mode buffer decides when to leave
            buf = ModeBuffer(h.window, h.to_waypoint, h.to_terminate)
            phase_steps = 0
            while mode == DENSE and steps < max_steps and not success:
                if phase_steps >= h.max_dense_steps:
                    reason = "dense_cap"
                    break
                tr = time.time()
                obs = dense_observation(sim, wrist_name, needs, external)
                tp = time.time()
                chunk = np.asarray(dense_policy.predict(obs, rng=rng)["actions"], np.float64)  # (H, 8)
                t_render += tp - tr
                t_policy += time.time() - tp
                dense_calls += 1
                for a in chunk[: h.action_steps]:
                    ee = state.ee_pose
                    d = clip_pose_delta(a[:6], h.max_delta_pos, h.max_delta_rot)
                    p, q = apply_pose_delta(ee.pa, ee.qa, d)
                    g = 1.0 if a[6] > 0.5 else 0.0  # the demos command the gripper fully open or closed
                    phase_steps += 1
                    if after_step(sim.apply(Pose.from_arrays(p, q), g), g, DENSE):
                        success = True
                        break
                    nxt = buf.push(a[7])
                    if nxt == WAYPOINT and waypoint_policy is None:
                        nxt = DENSE  # a dense-only policy has no waypoint mode to return to
                    if nxt != DENSE:
                        switch(nxt)
                        break
                    if steps >= max_steps or phase_steps >= h.max_dense_steps:
                        break
            if reason == "dense_cap" or mode == TERMINATE:
                reason = "terminate" if mode == TERMINATE else reason
                break
    if success:
        reason = "success"
    return {
        "seed": int(seed),
        "success": bool(success),
        "steps": steps,
        "decisions": len(decisions),
        "renders": renders,
        "dense_calls": dense_calls,
        "reason": reason,
        "ik_failures": ik_fail,
        "wall_s": time.time() - t0,
        "render_s": t_render,
        "policy_s": t_policy,
        "waypoints": decisions,
        "mode_steps": timeline.steps_per_mode(),
        "timeline": timeline.runs,
        "switches": switches,
        **({"_first": first} if keep_obs else {}),
    }
