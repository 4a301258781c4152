"""The hybrid tasks ``cup_stack`` and ``peg_insert``: geometry, success predicates and the dense
demonstrators without a simulator, then recorded demonstrations on both backends (``sim``).

The simulator tests build one backend per (backend, task) with small cameras (the physics, and so
the demonstration, does not depend on the image sizes) and reuse it.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import Lazy

from sphinx_lab import tasks
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, STEP_FIELDS, validate_episode_arrays
from sphinx_lab.geometry import quat_angle, quat_mul, quat_to_matrix
from sphinx_lab.spec import Box, Cylinder, Pose, SimState, WaypointSegment, yaw_quat
from sphinx_lab.tasks import _common as C
from sphinx_lab.tasks import cup_stack as cup_mod
from sphinx_lab.tasks import peg_insert as peg_mod

NAMES = ["cup_stack", "peg_insert"]
OBJECT = {"cup_stack": "cup", "peg_insert": "peg"}
GOAL = {"cup_stack": "target_cup", "peg_insert": "block"}
MAX_STEP = 0.005
"""The dense phase's bound on the TCP target's change per step (m)."""
MAX_TURN = 0.1
"""... and on its rotation (rad): the waypoint controller's bound."""


HOME_TCP = Pose((0.0, 0.0, 0.17), (0.0, 1.0, 0.0, 0.0))
"""The TCP at the home posture (tool down)."""


def _state(spec, seed: int, objects=None, ee: Pose = HOME_TCP, gripper=1.0) -> SimState:
    init = spec.initial_state(seed)
    objs = dict(init.object_poses)
    objs.update(objects or {})
    return SimState(object_poses=objs, joint_positions={}, articulation_poses={}, ee_pose=ee, gripper=gripper)


# -- registry, geometry -----------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_registered_with_the_docstring_sections_and_an_episode_cap(name):
    spec = tasks.get(name)
    assert name in tasks.names() and spec.name == name
    assert 0 < spec.max_steps <= 400 and spec.demonstrator_version
    doc = type(spec).__doc__
    for sec in ("Task Description", "Randomizations", "Success Conditions", "Salient Points"):
        assert f"**{sec}:**" in doc
    sc = spec.scene()
    assert len(sc.external_cameras()) == 2 and sc.wrist_camera() is not None
    assert sc.crop_min[2] > 0  # the table is cropped away
    lo, hi = np.asarray(sc.crop_min), np.asarray(sc.crop_max)
    for seed in range(50):  # both objects inside the crop box, with a margin
        for p in spec.initial_state(seed).object_poses.values():
            assert (p.pa[:2] > lo[:2] + 0.04).all() and (p.pa[:2] < hi[:2] - 0.04).all(), (name, seed)


def test_cup_geometry_has_a_5_to_6_mm_clearance_and_an_open_top():
    bodies = {b.name: b for b in tasks.get("cup_stack").scene().bodies}
    cup, tgt = bodies["cup"], bodies["target_cup"]
    assert cup.kind == tgt.kind == "dynamic" and len(cup.shapes) > 10 and len(tgt.shapes) > 10  # compound bodies
    pillars = [s for s in cup.shapes if isinstance(s, Cylinder) and s.half_length > 0.02]
    walls = [s for s in tgt.shapes if isinstance(s, Box)]
    crest = max(np.linalg.norm(s.pose.pa[:2]) + s.radius for s in pillars)  # the carried cup's outside
    inner = min(np.linalg.norm(s.pose.pa[:2]) - s.half_size[0] for s in walls)  # the target's inside flats
    assert 0.005 <= inner - crest <= 0.006
    assert abs((inner - crest) - cup_mod.CLEARANCE) < 1e-12
    # open on top: nothing of either cup above its base lies on its axis
    for b, floor in ((cup, cup_mod.CUP_BASE), (tgt, cup_mod.TARGET_BASE)):
        for s in b.shapes:
            if s.pose.pa[2] > floor:
                assert np.linalg.norm(s.pose.pa[:2]) > 0.015
    top = max(s.pose.pa[2] + s.half_size[2] for s in walls)
    assert abs(top - cup_mod.TARGET_HEIGHT) < 1e-12 and cup_mod.CUP_HEIGHT > cup_mod.TARGET_HEIGHT + 0.03


@pytest.mark.parametrize("clearance", [0.003, 0.005])
def test_peg_hole_clearance_is_the_class_attribute(clearance):
    assert peg_mod.Task.clearance == 0.003  # ManiSkill's PegInsertionSide
    cls = type("Wider", (peg_mod.Task,), {"clearance": clearance})  # not registered
    block = {b.name: b for b in cls().scene().bodies}["block"]
    xw, _, yw, _ = block.shapes
    hole_x = xw.pose.pa[0] - xw.half_size[0]  # the +x wall's inner face
    hole_y = yw.pose.pa[1] - yw.half_size[1]
    for h in (hole_x, hole_y):
        assert abs(h - peg_mod.PEG_HALF - clearance) < 1e-12


# -- success predicates -----------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_success_is_false_at_the_initial_state(name):
    spec = tasks.get(name)
    assert not any(spec.success(_state(spec, s)) for s in range(30))


def test_cup_stack_success_needs_the_cup_inside_on_the_axis():
    spec = tasks.get("cup_stack")
    tgt = spec.initial_state(3).object_poses["target_cup"]
    inside = tgt.transform_point([0.002, -0.001, cup_mod.TARGET_BASE])
    assert spec.success(_state(spec, 3, {"cup": Pose(tuple(inside))}))
    # 1.5 cm off the axis (in the target's own rotated frame), at any height: not inside
    for z in (cup_mod.TARGET_BASE, 0.03, cup_mod.TARGET_HEIGHT):
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            off = tgt.transform_point([0.015 * np.cos(a), 0.015 * np.sin(a), z])
            assert not spec.success(_state(spec, 3, {"cup": Pose(tuple(off))}))
    on_rim = tgt.transform_point([0.0, 0.0, cup_mod.TARGET_HEIGHT])  # centred, but resting on top
    assert not spec.success(_state(spec, 3, {"cup": Pose(tuple(on_rim))}))
    tipped = Pose(tgt.p, _tip(tgt))  # knocked over (the carried cup's pose unchanged)
    assert not spec.success(_state(spec, 3, {"cup": Pose(tuple(inside)), "target_cup": tipped}))


def _tip(p: Pose, angle: float = 0.5) -> tuple:
    """``p``'s orientation tipped by ``angle`` about its x axis (wxyz)."""
    return tuple(quat_mul(p.qa, [np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0]))


def test_peg_insert_success_needs_the_peg_in_the_hole():
    spec = tasks.get("peg_insert")
    block = spec.initial_state(4).object_poses["block"]
    bq = block.q
    assert spec.success(_state(spec, 4, {"peg": Pose(tuple(block.transform_point([0.002, -0.001, 0.0])), bq)}))
    on_top = block.transform_point([0.0, 0.0, peg_mod.BLOCK_HEIGHT])
    assert not spec.success(_state(spec, 4, {"peg": Pose(tuple(on_top), bq)}))
    shallow = block.transform_point([0.0, 0.0, peg_mod.BLOCK_HEIGHT - peg_mod.INSERT_DEPTH + 0.002])
    assert not spec.success(_state(spec, 4, {"peg": Pose(tuple(shallow), bq)}))
    beside = block.transform_point([peg_mod.BLOCK_HALF + 0.02, 0.0, 0.0])  # standing on the table next to the block
    assert not spec.success(_state(spec, 4, {"peg": Pose(tuple(beside), bq)}))
    tipped = Pose(tuple(block.transform_point([0.0, 0.0, 0.005])), _tip(block))
    assert not spec.success(_state(spec, 4, {"peg": tipped}))


# -- the demonstrators without a simulator -------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solve_is_waypoints_a_dense_phase_and_a_retreat(name, seed):
    spec = tasks.get(name)
    st = _state(spec, seed)
    segs = spec.solve(st, spec.demo_rng(seed))
    kinds = [type(s).__name__ for s in segs]
    assert kinds == ["WaypointSegment"] * 4 + ["DenseSegment", "WaypointSegment"]
    assert [s.gripper for s in segs[:4]] == [1.0, 0.0, 0.0, 0.0] and segs[5].gripper == 1.0
    assert segs[4].name.startswith("dense_") and segs[4].max_steps <= spec.max_steps
    for s in segs[:4] + segs[5:]:
        assert np.isfinite(s.salient).all() and np.isclose(np.linalg.norm(s.pose.q), 1.0)
    # the hover is deliberately 1-2 cm off where the TCP must end up: over the goal plus the grasp
    # offset (turned with the tool, so of the same length)
    held_offset = np.linalg.norm(segs[1].pose.pa[:2] - st.object_poses[OBJECT[name]].pa[:2])
    miss = np.linalg.norm(segs[3].pose.pa[:2] - st.object_poses[GOAL[name]].pa[:2])
    lo, hi = spec.hover_offset
    assert lo - held_offset - 1e-9 <= miss <= hi + held_offset + 1e-9
    only = spec.solve_waypoint_only(st, spec.demo_rng(seed))
    assert all(isinstance(s, WaypointSegment) for s in only) and only[-2].gripper == 1.0
    assert spec.goal_noise == 0.01  # a point cloud's error, documented on the class


def test_clicks_lie_on_the_objects():
    cup_spec, peg_spec = tasks.get("cup_stack"), tasks.get("peg_insert")
    for seed in range(10):
        st = _state(cup_spec, seed)
        segs = cup_spec.solve(st, cup_spec.demo_rng(seed))
        cup, tgt = st.object_poses["cup"], st.object_poses["target_cup"]
        for s in segs[:3]:  # on the crest of a wall cylinder, below the fingers
            rel = np.asarray(s.salient) - cup.pa
            assert np.isclose(np.linalg.norm(rel[:2]), cup_mod.CUP_OUTER_R) and 0 < rel[2] < segs[1].pose.p[2] - 0.009
        for s in (segs[3], segs[5]):  # on the target's rim
            rel = np.asarray(s.salient) - tgt.pa
            assert (
                cup_mod.TARGET_INNER_R / np.cos(np.pi / 16)
                < np.linalg.norm(rel[:2])
                < cup_mod.TARGET_INNER_R + cup_mod.TARGET_WALL
            )
            assert np.isclose(rel[2], cup_mod.TARGET_HEIGHT)
        st = _state(peg_spec, seed)
        segs = peg_spec.solve(st, peg_spec.demo_rng(seed))
        peg, block = st.object_poses["peg"], st.object_poses["block"]
        for s in segs[:3]:  # on a side face of the peg
            loc = np.abs(quat_to_matrix(peg.qa).T @ (np.asarray(s.salient) - peg.pa))
            assert np.isclose(max(loc[0], loc[1]), peg_mod.PEG_HALF) and min(loc[0], loc[1]) <= peg_mod.PEG_HALF
        for s in (segs[3], segs[5]):  # on the block's top face, off the hole
            loc = np.abs(quat_to_matrix(block.qa).T @ (np.asarray(s.salient) - block.pa))
            assert np.isclose(loc[2], peg_mod.BLOCK_HEIGHT) and peg_spec.hole_half < loc[:2].max() < peg_mod.BLOCK_HALF


def _ideal_arm(name: str, seed: int, lag: float = 0.5):
    """Run the dense segment of ``solve`` on an ideal arm: the TCP closes ``lag`` of its distance to
    the command each step, the held object hangs rigidly below it (turned with the tool), and drops
    to the floor once the gripper opens. Returns (commands, grips, spec, final SimState, last act output)."""
    spec = tasks.get(name)
    st = _state(spec, seed)
    segs = spec.solve(st, spec.demo_rng(seed))
    hover, dense = segs[3].pose, segs[4]
    goal = st.object_poses[GOAL[name]]
    hang = segs[1].pose.p[2]  # the TCP above the held object's bottom: the grasp height (both stand on the table)
    floor = goal.pa[2] + (cup_mod.TARGET_BASE if name == "cup_stack" else 0.0)
    ee_p, ee_yaw = hover.pa.copy(), C.yaw_of(hover.q)
    obj_yaw0 = C.yaw_of(st.object_poses[OBJECT[name]].q) - C.yaw_of(segs[1].pose.q)  # object yaw - tool yaw when held
    held, cmds, grips = True, [hover], []
    obj = None
    for _ in range(dense.max_steps):
        if held:
            obj = Pose(tuple(ee_p - [0, 0, hang]), yaw_quat(ee_yaw + obj_yaw0))
        state = SimState({OBJECT[name]: obj, GOAL[name]: goal}, {}, {}, C.grasp_pose(ee_p, ee_yaw), 1.0 - float(held))
        out = dense.act(state)
        if out is None:
            break
        cmd, g = out
        cmds.append(cmd)
        grips.append(g)
        if g > 0.5 and held:  # let go: the object drops onto the floor below it
            held = False
            obj = Pose((obj.p[0], obj.p[1], floor), obj.q)
        ee_p = ee_p + lag * (cmd.pa - ee_p)
        ee_yaw = C.yaw_of(cmd.q)
    final = SimState({OBJECT[name]: obj, GOAL[name]: goal}, {}, {}, C.grasp_pose(ee_p, ee_yaw), 1.0)
    return cmds, grips, spec, final, out


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 3, 7])
def test_dense_phase_converges_within_the_step_bounds_on_an_ideal_arm(name, seed):
    cmds, grips, spec, final, last = _ideal_arm(name, seed)
    assert last is None, "the dense segment ends by itself"
    P = np.array([c.pa for c in cmds])
    assert np.linalg.norm(np.diff(P, axis=0), axis=1).max() <= MAX_STEP + 1e-9
    assert max(float(quat_angle(a.qa, b.qa)) for a, b in zip(cmds[:-1], cmds[1:])) <= MAX_TURN + 1e-9
    assert grips[0] == 0.0 and grips[-1] == 1.0 and len(cmds) < 100
    assert spec.success(final)
    goal = final.object_poses[GOAL[name]]
    assert np.linalg.norm(final.object_poses[OBJECT[name]].pa[:2] - goal.pa[:2]) < 0.0025


# -- recorded demonstrations on both backends ------------------------------------------------------

BACKENDS = ["pybullet", "maniskill"]


def _need(backend: str) -> None:
    if backend == "maniskill":
        from sphinx_lab.sim import render_device

        dev = render_device.detect()
        if not dev.usable:
            pytest.skip(f"ManiSkill rendering is unavailable: {dev.detail}")


@pytest.fixture(scope="module")
def sims():
    from sphinx_lab.sim.base import SimConfig, make_backend

    cfg = SimConfig(num_points=256, camera_size=64, wrist_size=48)
    out = Lazy(lambda key: make_backend(key[0], tasks.get(key[1]), cfg))
    yield out
    for s in out.values():
        s.close()


@pytest.mark.sim
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", NAMES)
def test_recorded_hybrid_demo_has_a_bounded_dense_phase_and_round_trips(backend, name, sims, tmp_path, capsys):
    _need(backend)
    from sphinx_lab.cli import main
    from sphinx_lab.data.reader import HybridDataset
    from sphinx_lab.data.writer import DatasetWriter
    from sphinx_lab.recorder import record_episode

    sim = sims[backend, name]
    ep, info = record_episode(sim, sim.spec, 0)
    assert info["success"], info["error"]
    assert [s["kind"] for s in info["segments"]] == ["waypoint"] * 4 + ["dense", "waypoint"]
    m, sid = ep["mode"], ep["segment_id"]
    idx = np.flatnonzero(m == MODE_DENSE)
    assert len(idx) >= 10 and (np.diff(idx) == 1).all()  # one contiguous dense run ...
    assert set(sid[idx].tolist()) == {4} and (ep["segment_start"][idx] == idx[0]).all()  # ... of one segment
    assert (ep["segment_len"][idx] == len(idx)).all() and info["segments"][4]["k"] == len(idx)
    assert (np.diff(sid) >= 0).all() and m[-1] == MODE_TERMINATE and sid[-1] == 6
    assert np.isnan(ep["salient"][idx]).all() and np.isfinite(ep["salient"][m == MODE_WAYPOINT]).all()
    # every dense command moves the TCP target <= 5 mm and <= 0.1 rad, the first one from the hover waypoint
    A = ep["action"].astype(np.float64)
    span = np.r_[idx[0] - 1, idx]
    assert np.linalg.norm(np.diff(A[span, :3], axis=0), axis=1).max() <= MAX_STEP + 1e-5
    assert max(float(quat_angle(A[a, 3:7], A[b, 3:7])) for a, b in zip(span[:-1], span[1:])) <= MAX_TURN + 1e-3
    assert A[idx[0], 7] == 0.0 and A[idx[-1], 7] == 1.0  # held in, let go at the end
    validate_episode_arrays(ep.steps, strict_dtype=True)
    path = str(tmp_path / f"{name}.h5")
    DatasetWriter(path, task=name, task_spec_hash=sim.spec.spec_hash(), backend=sim.name).append(ep)
    ds = HybridDataset(path)
    ds.validate()
    back = ds[0]
    for k in STEP_FIELDS:
        assert np.array_equal(back[k], ep[k], equal_nan=True), k
    assert back.success and ds.summary()["steps_per_mode"]["dense"] == len(idx)
    capsys.readouterr()
    assert main(["inspect", path]) == 0
    assert f"dense {len(idx)}," in capsys.readouterr().out


@pytest.mark.sim
@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", NAMES)
def test_hybrid_demos_succeed_on_more_seeds(backend, name, sims):
    _need(backend)
    from sphinx_lab.recorder import record_episode

    sim = sims[backend, name]
    for seed in (1, 2):
        _, info = record_episode(sim, sim.spec, seed, observe=False)
        assert info["success"], (seed, info["error"])


@pytest.mark.sim
@pytest.mark.parametrize("name", NAMES)
def test_waypoint_only_demos_fail_on_most_seeds_on_pybullet(name, sims):
    """With a point cloud's goal error (1 cm) and no dense phase, most placements miss. PyBullet is
    deterministic: seeds 0-7 give 1 (cup_stack) and 3 (peg_insert) successes."""
    from sphinx_lab.recorder import record_episode

    sim = sims["pybullet", name]
    spec = tasks.get(name)
    spec.solve = spec.solve_waypoint_only  # this instance only
    ok = [record_episode(sim, spec, seed, observe=False)[1]["success"] for seed in range(8)]
    assert sum(ok) <= 4, ok
