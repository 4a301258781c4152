"""The task's scripted demonstrator, wrapped as the two policies the hybrid executor expects.

:class:`ScriptedPolicies` replays ``spec.solve`` through the executor's interfaces: its
``waypoint`` policy predicts the demonstrator's next waypoint (and the dense mode where the
demonstrator has a dense segment), its ``dense`` policy turns the dense segment's closed-loop
commands into 8-D delta actions with mode values. An episode of it is a real simulator rollout
of :func:`sphinx_lab.hybrid.rollout` with perfect policies, which is what notebook 09 steps
through and what the executor's integration test checks: it must succeed as often as the
demonstrator does, so the executor's conventions (delta actions on the measured pose, gripper,
mode switching) match the recorder's.

It reads the simulator's state (object poses), which a learned policy never sees: it is a
teaching and testing tool, not a baseline. Run it with ``HybridConfig(action_steps=1)``, so the
dense segment is asked once per control step, as during recording.
"""

from __future__ import annotations

from typing import Dict, Optional

import numpy as np

from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT
from sphinx_lab.geometry import pose_delta, tool_euler
from sphinx_lab.spec import DenseSegment, WaypointSegment


class ScriptedPolicies:
    """Perfect waypoint and dense policies for one episode of ``spec`` with ``seed`` on ``sim``."""

    def __init__(self, sim, spec, seed: int, horizon: int = 16, window: int = 5):
        self.sim, self.spec, self.seed = sim, spec, int(seed)
        self.horizon, self.window = int(horizon), int(window)
        self.segments = None
        self.next = 0
        self.act = None  # the running dense segment's controller
        self.salient = []  # the click of every waypoint predicted so far (world frame)

    # -- the waypoint policy -----------------------------------------------------------------
    def _plan(self) -> None:
        if self.segments is None:  # the demonstrator plans from the episode's initial state
            self.segments = self.spec.solve(self.sim.get_state(), self.spec.demo_rng(self.seed))

    def predict_waypoint(self, obs=None, rng=None) -> Dict[str, object]:
        self._plan()
        out = {"pos": np.zeros(3), "quat": np.array([1.0, 0, 0, 0]), "euler": [0.0, 0.0, 0.0], "gripper": 1.0}
        if self.next >= len(self.segments):
            return {**out, "mode": MODE_TERMINATE, "mode_probs": [0.0, 0.0, 1.0]}
        seg = self.segments[self.next]
        self.next += 1
        if isinstance(seg, DenseSegment):
            self.act = seg.act
            return {**out, "mode": MODE_DENSE, "mode_probs": [0.0, 1.0, 0.0]}
        assert isinstance(seg, WaypointSegment)
        self.salient.append(np.asarray(seg.salient, float))
        return {
            "mode": MODE_WAYPOINT,
            "mode_probs": [1.0, 0.0, 0.0],
            "pos": seg.pose.pa,
            "quat": seg.pose.qa,
            "euler": [float(x) for x in tool_euler(seg.pose.qa)],
            "gripper": float(seg.gripper),
        }

    # -- the dense policy --------------------------------------------------------------------
    def predict_dense(self, obs=None, rng=None) -> Dict[str, np.ndarray]:
        st = self.sim.get_state()
        out: Optional[tuple] = self.act(st) if self.act is not None else None
        chunk = np.zeros((self.horizon, 8))
        if out is None:  # the segment is over: hold still and vote for waypoint mode
            self.act = None
            chunk[:, 6] = 1.0 if st.gripper > 0.5 else 0.0
            chunk[:, 7] = 0.0
            return {"actions": chunk}
        pose, g = out
        chunk[:, :6] = pose_delta(st.ee_pose.pa, st.ee_pose.qa, pose.pa, pose.qa)
        chunk[:, 6] = g
        chunk[:, 7] = 1.0
        return {"actions": chunk}

    def rollout(self, frames: Optional[list] = None) -> Dict[str, object]:
        """One episode of the hybrid executor with these policies, run as the recorder runs the
        demonstrator: the default controller, one dense call per control step, 30 decisions at most
        (``frames``: a list to collect the wrist images in, for a GIF)."""
        from sphinx_lab.controller import ControllerConfig
        from sphinx_lab.hybrid import HybridConfig, rollout

        ctl, hyb, rng = ControllerConfig(), HybridConfig(action_steps=1), np.random.default_rng(0)
        return rollout(self.sim, self.waypoint, ctl, self.seed, self.spec.max_steps, 30, rng, frames, False, self.dense, hyb)

    @property
    def waypoint(self):
        """An object with the waypoint policy's ``predict(obs, rng)``."""
        return _Bound(self.predict_waypoint)

    @property
    def dense(self):
        """An object with the dense policy's ``predict(obs, rng)``."""
        return _Bound(self.predict_dense)


class _Bound:
    def __init__(self, fn):
        self.predict = fn
