"""The pure linear waypoint controller, driven by an ideal (perfect-tracking) and a lagging arm."""

import math

import numpy as np
import pytest

from sphinx_lab.controller import ControllerConfig, WaypointController, linear_step, steps_for
from sphinx_lab.geometry import euler_to_quat, quat_angle, top_down_quat
from sphinx_lab.spec import Pose


def run(ctl, start: Pose, target: Pose, g_target=1.0, g_now=1.0, lag=0.0, max_iter=1000):
    """Execute a segment; the arm reaches a fraction (1-lag) of each commanded move."""
    ctl.start(start, target, g_target, g_now)
    cur = start
    cmds = []
    for _ in range(max_iter):
        out = ctl.step(cur)
        if out is None:
            break
        cmds.append(out)
        p = cur.pa + (1 - lag) * (out[0].pa - cur.pa)
        cur = Pose.from_arrays(p, out[0].qa)
    return cmds, cur


@pytest.mark.parametrize("dist", [0.003, 0.01, 0.0101, 0.137, 0.5])
def test_k_equals_ceil_distance_over_delta_for_pure_translation(dist):
    rng = np.random.default_rng(int(dist * 1e4))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    q = top_down_quat(0.3)
    start = Pose.from_arrays([0.1, 0.0, 0.2], q)
    target = Pose.from_arrays(start.pa + dist * d, q)
    ctl = WaypointController(ControllerConfig(delta=0.01))
    cmds, cur = run(ctl, start, target)
    assert ctl.k == math.ceil(dist / 0.01 - 1e-12) == len(cmds)
    assert ctl.reached and np.allclose(cur.pa, target.pa)


def test_never_exceeds_delta_or_max_rot_per_step():
    rng = np.random.default_rng(0)
    cfg = ControllerConfig(delta=0.01, max_rot=0.1)
    for _ in range(20):
        start = Pose.from_arrays(rng.uniform(-0.3, 0.3, 3), euler_to_quat(rng.uniform(-1, 1, 3)))
        target = Pose.from_arrays(rng.uniform(-0.3, 0.3, 3), euler_to_quat(rng.uniform(-1, 1, 3)))
        cmds, _ = run(WaypointController(cfg), start, target)
        prev = start
        for c, _g in cmds:
            assert np.linalg.norm(c.pa - prev.pa) <= 0.01 + 1e-9
            assert quat_angle(c.qa, prev.qa) <= 0.1 + 1e-9
            prev = c
        assert np.allclose(prev.pa, target.pa) and quat_angle(prev.qa, target.qa) < 1e-6


def test_speed_factor_halves_k():
    q = top_down_quat(0.0)
    start = Pose.from_arrays([0, 0, 0.3], q)
    target = Pose.from_arrays([0.2, 0.1, 0.1], q)
    c1 = WaypointController(ControllerConfig(speed=1.0))
    c2 = WaypointController(ControllerConfig(speed=2.0))
    run(c1, start, target)
    run(c2, start, target)
    d = np.linalg.norm(target.pa - start.pa)
    assert c1.k == math.ceil(d / 0.01) and c2.k == math.ceil(d / 0.02)
    assert c2.k == math.ceil(c1.k / 2)


def test_rotation_bound_dominates_pure_rotation():
    start = Pose.from_arrays([0, 0, 0.3], top_down_quat(0.0))
    target = Pose.from_arrays([0, 0, 0.3], top_down_quat(1.0))
    ctl = WaypointController(ControllerConfig(max_rot=0.1))
    run(ctl, start, target)
    assert ctl.k == 10


def test_gripper_change_adds_settle_steps_and_comes_last():
    q = top_down_quat(0.0)
    start = Pose.from_arrays([0, 0, 0.3], q)
    target = Pose.from_arrays([0, 0, 0.25], q)
    cfg = ControllerConfig(settle_steps=4)
    ctl = WaypointController(cfg)
    cmds, _ = run(ctl, start, target, g_target=0.0, g_now=1.0)
    assert ctl.k == 5 + 4
    assert [g for _, g in cmds] == [1.0] * 5 + [0.0] * 4
    assert all(np.allclose(c.pa, target.pa) for c, _ in cmds[5:])


def test_lagging_arm_waits_for_reached_then_stops():
    q = top_down_quat(0.0)
    start = Pose.from_arrays([0, 0, 0.3], q)
    target = Pose.from_arrays([0.1, 0, 0.3], q)
    cfg = ControllerConfig(pos_tol=0.002)
    ctl = WaypointController(cfg)
    _, cur = run(ctl, start, target, lag=0.5)
    assert ctl.reached and ctl.k > 10
    assert np.linalg.norm(cur.pa - target.pa) <= 0.002


def test_step_cap_reports_not_reached():
    """An arm that cannot move (e.g. IK failure) exhausts the cap and is reported, not hidden."""
    q = top_down_quat(0.0)
    start = Pose.from_arrays([0, 0, 0.3], q)
    target = Pose.from_arrays([0.1, 0, 0.3], q)
    ctl = WaypointController(ControllerConfig(max_steps=30))
    run(ctl, start, target, lag=1.0)
    assert not ctl.reached and ctl.k == 30


def test_linear_step_reaches_in_ceil_steps():
    p, q = np.zeros(3), top_down_quat(0.0)
    tp, tq = np.array([0.035, 0.0, 0.0]), top_down_quat(0.05)
    n = 0
    while not (np.allclose(p, tp) and quat_angle(q, tq) < 1e-9):
        p2, q2 = linear_step(p, q, tp, tq, 0.01, 0.1)
        assert np.linalg.norm(p2 - p) <= 0.01 + 1e-12
        p, q = p2, q2
        n += 1
    assert n == 4 == steps_for(0.035, 0.05, ControllerConfig())
