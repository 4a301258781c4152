"""Simulator-free tests of the task specs: registry, randomization, success predicates, demonstrators."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.errors import ConfigError
from sphinx_lab.geometry import quat_to_matrix
from sphinx_lab.spec import (
    PANDA_REST_QPOS,
    Box,
    ConvexMesh,
    Cylinder,
    Pose,
    PrismaticArticulation,
    SimState,
    TaskSpec,
    WaypointSegment,
    yaw_quat,
)
from sphinx_lab.tasks import _common as C
from sphinx_lab.tasks import can as can_mod
from sphinx_lab.tasks import drawer as drawer_mod
from sphinx_lab.tasks import square as square_mod
from sphinx_lab.tasks import square_wide as square_wide_mod

NAMES = ["can", "can_wide", "drawer", "square", "square_wide"]
SQUARES = ["square", "square_wide"]


def _state(spec: TaskSpec, seed: int, **over) -> SimState:
    init = spec.initial_state(seed)
    objs = dict(init.object_poses)
    objs.update(over.pop("objects", {}))
    joints = dict(init.joint_positions)
    joints.update(over.pop("joints", {}))
    return SimState(
        object_poses=objs,
        joint_positions=joints,
        articulation_poses=dict(init.articulation_poses),
        ee_pose=Pose((0.0, 0.0, 0.17), (0.0, 1.0, 0.0, 0.0)),
        gripper=1.0,
    )


# -- registry ---------------------------------------------------------------------------------


def test_registry_lists_and_builds_every_task():
    files = sorted(f.stem for f in Path(tasks.__file__).parent.glob("*.py") if not f.stem.startswith("_"))
    assert tasks.names() == files and set(NAMES) <= set(files)  # one registered task per file
    for n in files:
        spec = tasks.get(n)
        assert isinstance(spec, TaskSpec) and spec.name == n


def test_unknown_task_error_lists_known_names():
    with pytest.raises(ConfigError) as e:  # the CLI catches the SphinxLabError base class
        tasks.get("cupstack")
    assert isinstance(e.value, tasks.UnknownTaskError) and isinstance(e.value, KeyError)
    msg = str(e.value)
    assert "cupstack" in msg and all(n in msg for n in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_task_declares_the_backend_contract(name):
    """Every member a backend reads is declared on TaskSpec and set (or defaulted) by the task."""
    spec = tasks.get(name)
    assert spec.name == name and spec.max_steps > 0
    assert tuple(spec.home_qpos) == PANDA_REST_QPOS == C.HOME_QPOS and len(spec.home_qpos) == 9
    for member in ("scene", "sample_initial_state", "success", "solve"):  # the task implements each
        assert getattr(type(spec), member) is not getattr(TaskSpec, member), member


@pytest.mark.parametrize("name", NAMES)
def test_docstring_has_the_four_sections(name):
    doc = type(tasks.get(name)).__doc__
    for sec in ("Task Description", "Randomizations", "Success Conditions", "Salient Points"):
        assert f"**{sec}:**" in doc


# -- scene ------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_scene_declares_cameras_crop_masses_frictions(name):
    sc = tasks.get(name).scene()
    ext = sc.external_cameras()
    assert len(ext) == 2 and sc.wrist_camera() is not None
    for c in ext:  # both look at the workspace from above the table
        T = c.cam2world_cv()
        assert T[2, 3] > 0.3 and T[2, 2] < -0.2  # camera z axis points down
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert sc.crop_min[2] > 0, "the crop box must cut the table (z = 0) away"
    assert all(lo < hi for lo, hi in zip(sc.crop_min, sc.crop_max))
    table = [b for b in sc.bodies if b.name == "table"][0]
    top = table.pose.pa[2] + table.shapes[0].pose.pa[2] + table.shapes[0].half_size[2]
    assert abs(top) < 1e-12, "the table top is the plane z = 0"
    for b in sc.bodies:
        assert b.friction > 0 and b.kind in ("dynamic", "static", "kinematic")
        if b.kind == "dynamic":
            assert b.mass is not None and b.mass > 0
    for a in sc.articulations:
        assert a.link_mass > 0 and a.limit > 0 and a.friction > 0


def test_scene_primitives_cover_boxes_cylinders_compounds_meshes_and_a_drawer():
    shapes = [s for n in NAMES for b in tasks.get(n).scene().bodies for s in b.shapes]
    assert any(isinstance(s, Cylinder) for s in shapes)
    assert any(isinstance(s, ConvexMesh) for s in shapes)
    assert any(isinstance(s, Box) for s in shapes)
    nut = [b for b in tasks.get("square").scene().bodies if b.name == "nut"][0]
    assert len(nut.shapes) == 5  # compound: four ring walls + handle
    arts = tasks.get("drawer").scene().articulations
    assert len(arts) == 1 and isinstance(arts[0], PrismaticArticulation)


def test_square_wide_clearance_is_at_most_one_centimetre():
    hole = 2 * square_wide_mod.HOLE_HALF
    peg = 2 * square_wide_mod.PEG_HALF
    assert 0 < hole - peg <= 0.01
    # and the ring's hole is really that wide: the inner faces of opposite walls
    walls = tasks.get("square_wide").scene().bodies[1].shapes[:2]
    inner = (walls[0].pose.pa[0] - walls[0].half_size[0]) - (walls[1].pose.pa[0] + walls[1].half_size[0])
    assert abs(inner - hole) < 1e-12


def test_square_has_robomimics_nut_and_peg():
    """The issue's numbers (robosuite's square-nut.xml and pegs_arena.xml), read off the built scene."""
    bodies = {b.name: b for b in tasks.get("square").scene().bodies}
    ring, handle = bodies["nut"].shapes[:4], bodies["nut"].shapes[4]
    xs = [(w.pose.pa[0] - w.half_size[0], w.pose.pa[0] + w.half_size[0]) for w in ring]
    hole = xs[0][0] - xs[1][1]  # inner faces of the +x and -x walls
    outside = xs[0][1] - xs[1][0]
    assert abs(hole - 0.0455) < 1e-9 and abs(outside - 0.0875) < 1e-9
    assert all(abs(2 * w.half_size[2] - 0.02) < 1e-12 for w in ring)  # 2 cm thick
    assert abs(2 * handle.half_size[0] - 0.0505) < 1e-9 and abs(2 * handle.half_size[1] - 0.03175) < 1e-9  # "5 x 3.2 cm"
    (peg,) = bodies["peg"].shapes  # a plain box: 3.2 cm square, 15 cm above the table
    assert np.allclose(2 * np.asarray(peg.half_size[:2]), 0.032)
    top = peg.pose.pa[2] + peg.half_size[2]
    assert abs(top - 0.15) < 1e-12 and abs(peg.pose.pa[2] - peg.half_size[2]) < 1e-12
    # 4.55 - 3.2 = 1.35 cm: 6.75 mm a side
    assert abs((hole - 2 * peg.half_size[0]) / 2 - 0.00675) < 1e-9
    assert abs(square_mod.CLEARANCE / 2 - 0.00675) < 1e-9


def test_convex_mesh_is_a_closed_hull():
    import trimesh

    plate = tasks.get("square_wide").scene().bodies[2].shapes[0]
    m = trimesh.Trimesh(np.asarray(plate.vertices), np.asarray(plate.faces))
    assert m.is_watertight and m.volume > 0
    assert np.isclose(np.asarray(plate.vertices)[:, 2].max(), square_wide_mod.BASE_HEIGHT)


# -- randomization ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_initial_state_is_deterministic_per_seed(name):
    spec = tasks.get(name)
    a, b, c = spec.initial_state(7), tasks.get(name).initial_state(7), spec.initial_state(8)
    assert a == b
    assert a != c


@pytest.mark.parametrize("name,obj", [("can_wide", "can"), ("square_wide", "nut")])
def test_wide_object_position_covers_at_least_20_by_20_cm(name, obj):
    spec = tasks.get(name)
    P = np.array([spec.initial_state(s).object_poses[obj].pa for s in range(300)])  # (300, 3)
    span = P.max(0) - P.min(0)
    assert span[0] >= 0.2 and span[1] >= 0.2, span
    # uniform, not clustered: every 5 cm x 5 cm cell of the inner region gets samples
    H, _, _ = np.histogram2d(P[:, 0], P[:, 1], bins=4)
    assert (H > 0).all()


def test_wide_yaw_is_randomized_where_it_matters():
    sq = tasks.get("square_wide")
    yaws = [C.yaw_of(sq.initial_state(s).object_poses["nut"].q) for s in range(200)]
    assert np.ptp(yaws) > 1.0
    pyaw = [C.yaw_of(sq.initial_state(s).object_poses["peg"].q) for s in range(200)]
    assert np.ptp(pyaw) > 0.5
    cn = tasks.get("can_wide")
    assert np.ptp([C.yaw_of(cn.initial_state(s).object_poses["bin"].q) for s in range(200)]) > 0.6


# The faithful distributions, computed here from the (robosuite's) numbers and our robot
# base at x = -0.615: robosuite's base is at x = -0.56 of its table centre (Square) and at
# (-0.5, -0.1) in its bins arena (Can); positions are kept relative to the base.
SQ_SHIFT = -0.615 - (-0.56)
CAN_SHIFT = (-0.615 - (-0.5), 0.0 - (-0.1))


def test_square_samples_robomimics_strip_with_a_full_circle_yaw():
    spec = tasks.get("square")
    states = [spec.initial_state(s) for s in range(400)]
    P = np.array([st.object_poses["nut"].pa for st in states])
    lo, hi = np.array([-0.115 + SQ_SHIFT, 0.11]), np.array([-0.11 + SQ_SHIFT, 0.225])
    assert (P[:, :2] >= lo - 1e-12).all() and (P[:, :2] <= hi + 1e-12).all()
    assert (np.ptp(P[:, :2], axis=0) > 0.9 * (hi - lo)).all()  # it fills the strip
    assert np.allclose(P[:, 2], 0.01)  # resting on the table (2 cm thick)
    yaws = np.array([C.yaw_of(st.object_poses["nut"].q) for st in states])
    hist, _ = np.histogram(yaws, bins=8, range=(-np.pi, np.pi))
    assert (hist > 0.5 * 400 / 8).all(), hist  # the whole circle, roughly uniformly
    for st in states[:50]:  # the peg is fixed: robosuite's peg1 at (0.23, 0.10), yaw 0
        peg = st.object_poses["peg"]
        assert np.allclose(peg.pa, [0.23 + SQ_SHIFT, 0.10, 0.0]) and abs(C.yaw_of(peg.q)) < 1e-12


def test_can_samples_inside_the_start_bin_and_the_bins_are_fixed():
    spec = tasks.get("can")
    states = [spec.initial_state(s) for s in range(400)]
    P = np.array([st.object_poses["can"].pa for st in states])
    centre = np.array([0.1 + CAN_SHIFT[0], -0.25 + CAN_SHIFT[1]])  # robosuite's bin1
    half = np.array([0.39 / 2 - 0.05, 0.49 / 2 - 0.05]) - can_mod.CAN_RADIUS  # its sampler, boundary kept in
    assert (np.abs(P[:, :2] - centre) <= half + 1e-12).all()
    assert (np.ptp(P[:, :2], axis=0) > 0.9 * 2 * half).all()
    bins = {b.name: b for b in spec.scene().bodies}
    assert np.allclose(bins["start_bin"].pose.pa[:2], centre)
    # inside the start bin's inner walls (if it has them) with the can's radius to spare
    assert (np.abs(P[:, :2] - centre) + can_mod.CAN_RADIUS < np.asarray(can_mod.START_BIN_INNER_HALF)).all()
    b0 = states[0].object_poses["bin"]
    assert all(st.object_poses["bin"] == b0 for st in states) and abs(C.yaw_of(b0.q)) < 1e-12


def test_faithful_crops_keep_the_objects_and_cut_the_table():
    for name, parts in (("can", ("can", "bin")), ("square", ("nut", "peg"))):
        spec = tasks.get(name)
        sc = spec.scene()
        lo, hi = np.asarray(sc.crop_min), np.asarray(sc.crop_max)
        assert lo[2] > 0.0
        for seed in range(100):
            st = spec.initial_state(seed)
            for n in parts:
                p = st.object_poses[n].pa
                assert (p[:2] > lo[:2] + 0.03).all() and (p[:2] < hi[:2] - 0.03).all(), (name, n, seed)


def test_drawer_randomizes_cabinet_pose_and_height():
    spec = tasks.get("drawer")
    poses = [spec.initial_state(s).articulation_poses["cabinet"] for s in range(200)]
    P = np.array([p.pa for p in poses])
    assert np.ptp(P[:, 0]) > 0.1 and np.ptp(P[:, 1]) > 0.2
    assert np.ptp(P[:, 2]) > 0.06  # height
    assert np.ptp([C.yaw_of(p.q) for p in poses]) > 0.4
    assert all(spec.initial_state(s).joint_positions["drawer"] == 0.0 for s in range(5))


@pytest.mark.parametrize("seed", range(40))
@pytest.mark.parametrize("can_name,square_name", [("can", "square"), ("can_wide", "square_wide")])
def test_initial_objects_do_not_overlap(seed, can_name, square_name):
    s = tasks.get(can_name).initial_state(seed)
    d = np.linalg.norm(s.object_poses["can"].pa[:2] - s.object_poses["bin"].pa[:2])
    assert d > can_mod.CAN_RADIUS + np.sqrt(2) * (can_mod.BIN_INNER_HALF + can_mod.BIN_WALL) + 0.01
    spec = tasks.get(square_name)
    g = spec.geometry
    s = spec.initial_state(seed)
    nut, peg = s.object_poses["nut"], s.object_poses["peg"]
    handle_tip = nut.transform_point([g.handle_center - g.handle_half_len, 0, 0])
    for p in (nut.pa, handle_tip):
        assert np.linalg.norm(p[:2] - peg.pa[:2]) > np.sqrt(2) * g.ring_half + 0.06 * np.sqrt(2) * 0.5


# -- success predicates on synthetic states ----------------------------------------------------


def test_can_success_predicate():
    spec = tasks.get("can")
    st = _state(spec, 3)
    assert not spec.success(st)
    b = st.object_poses["bin"]
    inside = b.transform_point([0.03, -0.02, can_mod.BIN_FLOOR + can_mod.CAN_HALF_HEIGHT])
    assert spec.success(_state(spec, 3, objects={"can": Pose(tuple(inside))}))
    above = b.transform_point([0.0, 0.0, 0.25])
    assert not spec.success(_state(spec, 3, objects={"can": Pose(tuple(above))}))
    # just outside the wall in the bin's own (rotated) frame
    outside = b.transform_point([can_mod.BIN_INNER_HALF + 0.01, 0.0, 0.06])
    assert not spec.success(_state(spec, 3, objects={"can": Pose(tuple(outside))}))


@pytest.mark.parametrize("name", SQUARES)
def test_square_success_predicate(name):
    spec = tasks.get(name)
    g = spec.geometry
    st = _state(spec, 5)
    assert not spec.success(st)
    peg = st.object_poses["peg"]
    z = g.base_height + g.nut_half_thick
    assert spec.success(_state(spec, 5, objects={"nut": Pose((peg.p[0] + 0.003, peg.p[1] - 0.002, z), peg.q)}))
    on_top = (peg.p[0], peg.p[1], g.peg_top + 0.006)
    assert not spec.success(_state(spec, 5, objects={"nut": Pose(on_top)}))
    assert not spec.success(_state(spec, 5, objects={"nut": Pose((peg.p[0] + 0.05, peg.p[1], z))}))


def test_square_success_is_robosuites_on_peg():
    """|dx|, |dy| < 3 cm and below table + 5 cm (robosuite's ``on_peg``)."""
    spec = tasks.get("square")
    peg = spec.initial_state(0).object_poses["peg"].pa
    for dx, dy, z, ok in (
        (0.029, 0.029, 0.049, True),
        (0.031, 0.0, 0.01, False),
        (0.0, -0.031, 0.01, False),
        (0.0, 0.0, 0.051, False),
    ):
        assert spec.success(_state(spec, 0, objects={"nut": Pose((peg[0] + dx, peg[1] + dy, z))})) is ok


def test_drawer_success_predicate():
    spec = tasks.get("drawer")
    assert not spec.success(_state(spec, 0))
    assert not spec.success(_state(spec, 0, joints={"drawer": 0.1}))
    assert spec.success(_state(spec, 0, joints={"drawer": 0.13}))


# -- demonstrators ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solve_returns_4_to_6_waypoints_with_grasp_and_release(name, seed):
    spec = tasks.get(name)
    segs = spec.solve(_state(spec, seed), spec.demo_rng(seed))
    assert 4 <= len(segs) <= 6 and all(isinstance(s, WaypointSegment) for s in segs)
    grips = [s.gripper for s in segs]
    assert 0.0 in grips and grips[-1] == 1.0  # grasps, and lets go by the end
    for s in segs:
        assert np.isclose(np.linalg.norm(s.pose.q), 1.0)
        assert len(s.salient) == 3 and np.isfinite(s.salient).all()
    # deterministic for a seed
    again = spec.solve(_state(spec, seed), spec.demo_rng(seed))
    assert [s.pose for s in segs] == [s.pose for s in again]


def _local(pose: Pose, p) -> np.ndarray:
    return quat_to_matrix(pose.qa).T @ (np.asarray(p) - pose.pa)


@pytest.mark.parametrize("seed", range(10))
def test_salient_points_lie_on_the_meaningful_part(seed):
    spec = tasks.get("can")
    st = _state(spec, seed)
    segs = spec.solve(st, spec.demo_rng(seed))
    can = st.object_poses["can"].pa
    for s in segs[:3]:  # on the can's side, on the half facing the cameras (+x)
        rel = np.asarray(s.salient) - can
        assert np.isclose(np.linalg.norm(rel[:2]), can_mod.CAN_RADIUS) and rel[0] > 0
        assert abs(rel[2]) < can_mod.CAN_HALF_HEIGHT
    for s in segs[3:]:  # on the top of the bin's +x wall
        loc = _local(st.object_poses["bin"], s.salient)
        assert np.isclose(loc[0], can_mod.BIN_INNER_HALF + can_mod.BIN_WALL / 2) and abs(loc[1]) < can_mod.BIN_INNER_HALF
        assert np.isclose(loc[2], can_mod.BIN_HEIGHT)

    for name in SQUARES:
        spec = tasks.get(name)
        g = spec.geometry
        st = _state(spec, seed)
        segs = spec.solve(st, spec.demo_rng(seed))
        for s in segs[:3]:  # on the handle's top face
            loc = _local(st.object_poses["nut"], s.salient)
            assert abs(loc[0] - g.handle_center) <= g.handle_half_len and loc[0] <= -g.ring_half
            assert abs(loc[1]) <= g.handle_half_w
            assert np.isclose(loc[2], g.nut_half_thick)
        peg_top = g.peg_top
        for s in (segs[3], segs[5]):  # on the peg's top face
            loc = _local(st.object_poses["peg"], s.salient)
            assert abs(loc[0]) <= g.peg_half and abs(loc[1]) <= g.peg_half
            assert np.isclose(loc[2], peg_top)
        loc = _local(st.object_poses["peg"], segs[4].salient)  # on the peg's +x side face, near the top
        assert np.isclose(loc[0], g.peg_half) and abs(loc[1]) <= g.peg_half
        assert peg_top - 0.05 <= loc[2] <= peg_top - 0.02

    spec = tasks.get("drawer")
    st = _state(spec, seed)
    segs = spec.solve(st, spec.demo_rng(seed))
    cab = st.articulation_poses["cabinet"]
    h = drawer_mod.handle_local()
    for s in segs[:3]:  # on the bar's robot-facing face, drawer closed
        loc = _local(cab, s.salient)
        assert np.isclose(loc[0], h[0] - drawer_mod.HANDLE_HALF[0])
        assert abs(loc[1]) <= drawer_mod.HANDLE_HALF[1] and abs(loc[2]) <= drawer_mod.HANDLE_HALF[2]
    for s in segs[3:]:  # on the front panel's top face, beside the handle, drawer pulled out
        loc = _local(cab, s.salient)
        pulled = -(drawer_mod.CAB_HALF[0] + drawer_mod.WALL / 2) - loc[0]
        assert 0.1 < pulled < drawer_mod.DRAWER_LIMIT
        assert 0.06 <= abs(loc[1]) <= 0.12 and np.isclose(loc[2], drawer_mod.CAB_HALF[2] - 0.002)


def test_demonstrator_varies_like_a_person():
    """Same scene, different demo seeds: clicks, grasp poses and approach heights all change."""
    spec = tasks.get("square")
    st = _state(spec, 0)
    runs = [spec.solve(st, np.random.default_rng(k)) for k in range(20)]
    clicks = np.array([r[0].salient for r in runs])
    grasps = np.array([r[1].pose.pa for r in runs])
    approach_z = np.array([r[0].pose.p[2] for r in runs])
    assert np.ptp(clicks[:, :2], axis=0).max() > 0.01
    assert np.ptp(grasps[:, :2], axis=0).max() > 0.005
    assert np.ptp(approach_z) > 0.02


@pytest.mark.parametrize("name", SQUARES)
def test_square_placement_aligns_the_held_nut_with_the_peg(name):
    """Where the demonstrator releases, the nut (rigidly held as grasped) is centred on the peg."""
    spec = tasks.get(name)
    for seed in range(40):
        st = _state(spec, seed)
        segs = spec.solve(st, spec.demo_rng(seed))
        nut, peg = st.object_poses["nut"], st.object_poses["peg"]
        grasp, place = segs[1].pose, segs[4].pose
        # the nut in the TCP frame at the grasp, with the handle centred by the closing fingers
        rel = _local(grasp, nut.pa)
        rel[1] = 0.0
        nut_at_place = place.transform_point(rel)
        assert np.linalg.norm(nut_at_place[:2] - peg.pa[:2]) < 0.004
        yaw_err = C.wrap_pi(C.yaw_of(place.q) - C.yaw_of(grasp.q) + C.yaw_of(nut.q) - C.yaw_of(peg.q))
        yaw_err = yaw_err - (np.pi / 2) * np.round(yaw_err / (np.pi / 2))
        assert abs(yaw_err) < 0.15


def test_square_grasps_the_handle_from_a_reachable_side_at_any_yaw():
    """Any nut yaw: the fingers close on the free part of the handle, every commanded tool yaw stays
    in the wrist's range, and the TCP over the peg stays within reach of the base."""
    spec = tasks.get("square")
    g = spec.geometry
    base = np.asarray(C.ROBOT_BASE_POS[:2])
    tip, edge = g.handle_free
    for k, yaw in enumerate(np.linspace(-np.pi, np.pi, 73)):
        init = spec.initial_state(k)
        nut = Pose(init.object_poses["nut"].p, yaw_quat(float(yaw)))
        st = _state(spec, k, objects={"nut": nut})
        segs = spec.solve(st, spec.demo_rng(k))
        loc = _local(nut, segs[1].pose.p)
        assert tip + 0.01 <= loc[0] <= edge - 0.01 and abs(loc[1]) < 0.01, (yaw, loc)  # off the ring, on the handle
        tool_yaws = [C.yaw_of(s.pose.q) for s in segs]
        lo, hi = square_mod.TOOL_YAW_RANGE
        # yaw_of wraps to (-pi, pi]; the range reaches past pi, so compare on the circle
        assert all(lo - 0.15 <= y <= hi + 0.15 or y + 2 * np.pi <= hi + 0.15 for y in tool_yaws), (yaw, tool_yaws)
        assert np.linalg.norm(np.asarray(segs[4].pose.p[:2]) - base) <= square_mod.PLACE_REACH + 0.01
