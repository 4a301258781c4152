"""The hybrid executor (sphinx_lab.hybrid): the mode buffer, delta actions and the state machine.

The state machine runs against a point-mass "simulator" whose TCP goes exactly where it is
commanded, so every step count and pose below is computed by hand. The real-simulator rollouts
of the hybrid tasks are in tests/test_hybrid_eval.py.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from sphinx_lab.controller import ControllerConfig, steps_for
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT
from sphinx_lab.errors import ConfigError
from sphinx_lab.geometry import apply_pose_delta, clip_pose_delta, euler_to_quat, pose_delta, quat_angle, quat_normalize
from sphinx_lab.hybrid import HybridConfig, ModeBuffer, rollout
from sphinx_lab.sim.base import Observation, StepInfo
from sphinx_lab.spec import CameraSpec, Pose, SimState

# ----------------------------------------------------------------------------------------------
# The mode buffer
# ----------------------------------------------------------------------------------------------


def test_mode_buffer_decides_only_on_a_full_window():
    buf = ModeBuffer(window=5, to_waypoint=0.5, to_terminate=1.3)
    assert [buf.push(0.1) for _ in range(4)] == ["dense"] * 4  # not full yet: stay dense
    assert buf.push(0.1) == "waypoint"
    assert buf.values == []  # cleared after every decision
    assert [buf.push(v) for v in (1.4, 1.5, 2.0, 1.31, 1.9)][-1] == "terminate"


@pytest.mark.parametrize(
    "values", [(0.1, 0.1, 0.1, 0.1, 0.5), (1.4, 1.4, 1.4, 1.4, 1.3), (0.2, 1.0, 0.2, 0.2, 0.2), (0.4, 1.9, 1.9, 1.9, 1.9)]
)
def test_mode_buffer_mixed_or_boundary_windows_stay_dense_and_clear(values):
    buf = ModeBuffer()
    assert [buf.push(v) for v in values] == ["dense"] * 5  # thresholds are strict, mixed windows stay
    assert buf.values == []
    assert [buf.push(0.0) for _ in range(5)][-1] == "waypoint"  # the old values are gone


def test_hybrid_config_rejects_bad_values():
    with pytest.raises(ConfigError):
        HybridConfig(to_waypoint=1.5, to_terminate=1.3)
    with pytest.raises(ConfigError):
        HybridConfig(window=0)
    with pytest.raises(ConfigError):
        HybridConfig(start_mode="teleport")


# ----------------------------------------------------------------------------------------------
# Delta actions (the dataset and the executor share these three functions)
# ----------------------------------------------------------------------------------------------


def test_pose_delta_round_trip_and_clip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        q0, q1 = quat_normalize(rng.normal(size=4)), quat_normalize(rng.normal(size=4))
        p0, p1 = rng.normal(size=3), rng.normal(size=3)
        p, q = apply_pose_delta(p0, q0, pose_delta(p0, q0, p1, q1))
        np.testing.assert_allclose(p, p1, atol=1e-9)
        assert quat_angle(q, q1) < 1e-6
    d = np.array([0.3, -0.4, 0.0, 0.0, 0.0, 0.9])  # 50 cm and 0.9 rad about z
    c = clip_pose_delta(d, 0.05, 0.2)
    np.testing.assert_allclose(c[:3], [0.03, -0.04, 0.0], atol=1e-12)  # direction kept
    np.testing.assert_allclose(c[3:], [0.0, 0.0, 0.2], atol=1e-9)
    small = np.array([0.001, 0.0, 0.0, 0.01, 0.0, 0.0])
    np.testing.assert_allclose(clip_pose_delta(small, 0.05, 0.2), small)  # within bounds: unchanged


# ----------------------------------------------------------------------------------------------
# The state machine on a point-mass robot
# ----------------------------------------------------------------------------------------------

DOWN = tuple(float(x) for x in euler_to_quat([np.pi, 0.0, 0.0]))


class PointSim:
    """A TCP that reaches every command exactly; success once it is past ``goal_x``."""

    name = "point"

    def __init__(self, goal_x: float = 10.0):
        self.spec = SimpleNamespace(
            success=lambda st: st.ee_pose.p[0] > goal_x,
            scene=lambda: SimpleNamespace(wrist_camera=lambda: CameraSpec("wrist", mount="hand")),
        )
        self.applied = []

    def reset(self, seed):
        self.pose, self.grip = Pose((0.0, 0.0, 0.2), DOWN), 1.0
        return self.get_state()

    def get_state(self):
        return SimState({}, {}, {}, self.pose, self.grip)

    def apply(self, target, g):
        self.applied.append((np.asarray(target.p), g))
        self.pose, self.grip = target, g
        return StepInfo()

    def capture(self):
        return Observation(
            np.zeros((4, 3), np.float32),
            np.zeros((4, 3), np.uint8),
            4,
            self.render_rgb("wrist"),
            self.pose.pa,
            self.pose.qa,
            self.grip,
        )

    def render_rgb(self, cam):
        return np.zeros((8, 8, 3), np.uint8)


class ScriptedWaypoints:
    """Predicts the given (mode, position) decisions in order."""

    def __init__(self, decisions):
        self.decisions = list(decisions)
        self.calls = 0

    def predict(self, obs, rng=None):
        mode, pos = self.decisions[min(self.calls, len(self.decisions) - 1)]
        self.calls += 1
        return {
            "mode": mode,
            "pos": np.asarray(pos, float),
            "quat": np.asarray(DOWN),
            "euler": [0, 0, 0],
            "gripper": 1.0,
            "mode_probs": [1, 0, 0],
        }


class ScriptedDense:
    """Every call returns a (16, 8) chunk: a +x step of ``dx`` and the next mode values in turn."""

    def __init__(self, modes, dx=0.004):
        self.modes, self.dx, self.i, self.calls = list(modes), dx, 0, 0

    def predict(self, obs, rng=None):
        self.calls += 1
        chunk = np.zeros((16, 8))
        chunk[:, 0] = self.dx
        chunk[:, 6] = 1.0
        for j in range(16):
            chunk[j, 7] = self.modes[min(self.i + j, len(self.modes) - 1)]
        self.i += 8  # the executor runs 8 of the 16 before calling again
        return {"actions": chunk}


def _run(sim, wp, dense, hybrid=None, max_steps=300):
    ctl = ControllerConfig()
    return rollout(sim, wp, ctl, 0, max_steps, 10, np.random.default_rng(0), dense_policy=dense, hybrid=hybrid)


def test_waypoint_then_dense_then_back_then_terminate():
    sim = PointSim()
    wp = ScriptedWaypoints([(MODE_WAYPOINT, (0.05, 0.0, 0.2)), (MODE_DENSE, None), (MODE_TERMINATE, None)])
    dense = ScriptedDense([1.0] * 7 + [0.1] * 5)  # 7 values mixed into the first windows, then 5 lows
    rec = _run(sim, wp, dense)
    k = steps_for(0.05, 0.0, ControllerConfig())  # the controller's interpolation steps
    # the waypoint phase: the controller's steps (plus its settle steps while it checks "reached")
    n_wp = rec["timeline"][0][2]
    assert rec["timeline"][0][:2] == ["waypoint", 0] and n_wp >= k
    # dense: window 1 = 5 values with 1.0 (stay), window 2 = 1.0, 1.0, 0.1, 0.1, 0.1 (stay),
    # window 3 = 0.1, 0.1, then 3 more of 0.1 (the last mode value repeats): switch back after 15 steps
    assert rec["timeline"][1] == ["dense", n_wp, 15]
    assert rec["switches"] == [
        {"step": n_wp, "from": "waypoint", "to": "dense"},
        {"step": n_wp + 15, "from": "dense", "to": "waypoint"},
    ]
    assert rec["mode_steps"] == {"waypoint": n_wp, "dense": 15}
    assert rec["reason"] == "terminate" and rec["decisions"] == 3 and dense.calls == 2
    # each dense step moved the TCP exactly +4 mm in x from where it was
    xs = [p[0] for p, _ in sim.applied[n_wp - 1 :]]
    np.testing.assert_allclose(np.diff(xs), 0.004, atol=1e-9)


def test_a_decision_record_keeps_the_mean_salient_point_when_the_policy_has_one():
    class Salient(ScriptedWaypoints):
        def predict(self, obs, rng=None):
            pts = np.array([[0.0, 0.1, 0.2], [0.2, 0.1, 0.0], [0.1, 0.4, 0.3]]) + self.calls
            return {**super().predict(obs, rng), "salient_xyz": pts, "salient_mean": pts.mean(0)}

    rec = _run(PointSim(), Salient([(MODE_WAYPOINT, (0.05, 0.0, 0.2)), (MODE_TERMINATE, None)]), None)
    got = [np.asarray(d["salient"]) for d in rec["waypoints"]]
    np.testing.assert_allclose(got, [[0.1, 0.2, 0.5 / 3], [1.1, 1.2, 0.5 / 3 + 1]], atol=1e-12)
    plain = _run(PointSim(), ScriptedWaypoints([(MODE_TERMINATE, None)]), None)
    assert all("salient" not in d for d in plain["waypoints"])  # Vanilla has no salient points


def test_dense_mode_terminates_on_high_mode_values_and_clips_deltas():
    sim = PointSim()
    wp = ScriptedWaypoints([(MODE_DENSE, None)])
    dense = ScriptedDense([1.0] * 3 + [1.8] * 5, dx=0.3)  # 30 cm per step asked for: clipped to 5 cm
    rec = _run(sim, wp, dense)
    assert rec["reason"] == "terminate"
    assert rec["timeline"] == [["dense", 0, 10]]  # window 1 mixed (1.0 x3, 1.8 x2), window 2 all 1.8
    xs = [0.0] + [p[0] for p, _ in sim.applied]
    np.testing.assert_allclose(np.diff(xs), 0.05, atol=1e-9)


def test_success_during_dense_ends_the_episode():
    sim = PointSim(goal_x=0.03)
    rec = _run(sim, ScriptedWaypoints([(MODE_DENSE, None)]), ScriptedDense([1.0], dx=0.004))
    assert rec["success"] and rec["reason"] == "success"
    assert rec["steps"] == 8  # 8 x 4 mm = 3.2 cm > 3 cm at the 8th step


def test_without_a_dense_policy_a_dense_prediction_ends_the_episode():
    rec = _run(PointSim(), ScriptedWaypoints([(MODE_DENSE, None)]), None)
    assert rec["reason"] == "dense_requested" and rec["steps"] == 0 and rec["switches"] == []


def test_dense_phase_cap_and_dense_only_start():
    sim = PointSim()
    rec = _run(sim, None, ScriptedDense([1.0], dx=0.001), hybrid=HybridConfig(start_mode="dense", max_dense_steps=20))
    assert rec["reason"] == "dense_cap" and rec["steps"] == 20 and rec["decisions"] == 0
    assert rec["mode_steps"] == {"waypoint": 0, "dense": 20}


def test_step_cap_in_dense_mode():
    rec = _run(PointSim(), None, ScriptedDense([1.0], dx=0.001), hybrid=HybridConfig(start_mode="dense"), max_steps=13)
    assert rec["reason"] == "step_cap" and rec["steps"] == 13


def test_generate_checks_the_demonstrator():
    from sphinx_lab.generate import GenerateConfig

    assert GenerateConfig(task="cup_stack", demonstrator="waypoint_only").demonstrator == "waypoint_only"
    with pytest.raises(ConfigError, match="has no waypoint-only demonstrator"):
        GenerateConfig(task="can", demonstrator="waypoint_only")  # Can has no dense phase to leave out
    with pytest.raises(ConfigError, match="--demonstrator must be"):
        GenerateConfig(task="cup_stack", demonstrator="human")
