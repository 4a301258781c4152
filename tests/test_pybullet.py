"""The PyBullet backend on a small task spec of its own (a box, a cylinder, a static block and a
drawer, two external cameras and a wrist camera), built only from ``sphinx_lab.spec`` types.

Every test runs the real PyBullet simulator (DIRECT mode, TinyRenderer).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sphinx_lab import geometry as G
from sphinx_lab.sim.base import IKError, SimConfig, make_backend
from sphinx_lab.spec import (
    Body,
    Box,
    CameraSpec,
    ConvexMesh,
    Cylinder,
    InitialState,
    Pose,
    PrismaticArticulation,
    Scene,
    TaskSpec,
    yaw_quat,
)

pytestmark = pytest.mark.sim

BOX_HALF = (0.02, 0.02, 0.02)
CYL_R, CYL_HALF = 0.025, 0.04
BLOCK_HALF = (0.05, 0.05, 0.03)
BLOCK_POS = (-0.2, 0.25, 0.03)


class MiniSpec(TaskSpec):
    """A box and a cylinder on the table, a static block, a small drawer; 2 external + 1 wrist camera."""

    name = "mini"
    max_steps = 100

    def scene(self) -> Scene:
        tri = ConvexMesh(
            vertices=((0, 0, 0), (0.04, 0, 0), (0, 0.04, 0), (0, 0, 0.04)),
            faces=((0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)),
            pose=Pose((0.03, 0.0, 0.0)),
        )
        table = Body(
            "table",
            (Box((0.6, 0.7, 0.02), Pose((0.0, 0.0, -0.02)), color=(0.8, 0.75, 0.6, 1.0)),),
            kind="static",
            friction=0.6,
            pose=Pose((-0.2, 0.0, 0.0)),
        )
        bodies = (
            table,
            Body("box", (Box(BOX_HALF, color=(0.8, 0.1, 0.1, 1.0)),), mass=0.1, friction=1.0),
            Body("cyl", (Cylinder(CYL_R, CYL_HALF, color=(0.1, 0.6, 0.1, 1.0)),), density=500.0),
            # a compound body: a bar with a tetrahedron attached (exercises ConvexMesh + compounds)
            Body("bar", (Box((0.03, 0.01, 0.01)), tri), density=800.0),
            Body("block", (Box(BLOCK_HALF, color=(0.2, 0.2, 0.8, 1.0)),), kind="static", pose=Pose(BLOCK_POS)),
        )
        base = (Box((0.1, 0.01, 0.05), pose=Pose((0, 0.1, 0.05))), Box((0.1, 0.01, 0.05), pose=Pose((0, -0.1, 0.05))))
        link = (Box((0.08, 0.08, 0.01), pose=Pose((0, 0, 0.02))), Box((0.01, 0.03, 0.01), pose=Pose((-0.1, 0, 0.05))))
        drawer = PrismaticArticulation(
            "cabinet",
            base,
            link,
            axis=(-1, 0, 0),
            limit=0.2,
            link_mass=0.3,
            joint_friction=0.05,
            damping=1.0,
            pose=Pose((0.2, 0.25, 0.0)),
        )
        cams = (
            CameraSpec("front", 128, 128, fov_y_deg=50, eye=(0.55, 0.0, 0.55), target=(0.0, 0.0, 0.05)),
            CameraSpec("side", 128, 128, fov_y_deg=50, eye=(0.0, -0.6, 0.5), target=(0.0, 0.0, 0.05)),
            CameraSpec(
                "wrist",
                96,
                96,
                fov_y_deg=70,
                mount="hand",
                mount_pose=Pose((0.06, 0.0, -0.12), tuple(G.axis_angle_to_quat((0, 1, 0), -0.4))),
            ),
        )
        return Scene(bodies, (drawer,), cams)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        xy = rng.uniform(-0.08, 0.08, size=2)
        yaw = rng.uniform(-np.pi, np.pi)
        return InitialState(
            object_poses={
                "box": Pose((float(xy[0]), float(xy[1]), BOX_HALF[2]), yaw_quat(yaw)),
                "cyl": Pose((0.1, -0.2, CYL_HALF)),
                "bar": Pose((-0.15, -0.2, 0.01)),
            },
            joint_positions={"drawer": 0.0},
        )

    def success(self, state) -> bool:
        return bool(state.object_poses["box"].p[2] > 0.1)


def make(cfg=None):
    return make_backend("pybullet", MiniSpec(), cfg or SimConfig(num_points=1024))


@pytest.fixture(scope="module")
def sim():
    s = make()
    yield s
    s.close()


def top_down(p, yaw=0.0) -> Pose:
    return Pose.from_arrays(p, G.top_down_quat(yaw))


def drive(sim, target: Pose, gripper: float, steps: int):
    infos = [sim.apply(target, gripper) for _ in range(steps)]
    return infos


def move_linear(sim, target: Pose, gripper: float, step=0.01, hold=15):
    """Drive the TCP along a straight line at ``step`` m per control step, then hold."""
    start = sim.get_state().ee_pose
    n = max(1, int(np.ceil(np.linalg.norm(target.pa - start.pa) / step)))
    for i in range(1, n + 1):
        f = i / n
        sim.apply(Pose.from_arrays(start.pa + f * (target.pa - start.pa), G.quat_slerp(start.qa, target.qa, f)), gripper)
    drive(sim, target, gripper, hold)


# ----------------------------------------------------------------------------------------------


def test_reset_places_bodies_exactly(sim):
    spec = MiniSpec()
    for seed in (0, 1, 7):
        st = sim.reset(seed)
        init = spec.initial_state(seed)
        for name, pose in init.object_poses.items():
            got = st.object_poses[name]
            assert np.allclose(got.pa, pose.pa, atol=1e-6), name
            assert G.quat_angle(got.qa, pose.qa) < 1e-5, name
        assert "block" not in st.object_poses and "table" not in st.object_poses  # static bodies are not reported
        assert st.joint_positions == {"drawer": 0.0}
        assert st.gripper == pytest.approx(1.0, abs=1e-6)


def test_home_pose_is_maniskill_rest(sim):
    """At ManiSkill's rest keyframe the TCP points straight down (tool frame = TOOL_DOWN)."""
    st = sim.reset(0)
    R = G.quat_to_matrix(st.ee_pose.qa)
    assert np.allclose(R, G.TOOL_DOWN, atol=1e-6)  # approach axis down, tool x along world x
    assert np.allclose(G.tool_euler(st.ee_pose.qa), 0.0, atol=1e-6)
    # the rest pose's TCP hangs above the table centre, 0.615 m in front of the base
    assert np.allclose(st.ee_pose.pa, [0.0, 0.0, 0.17], atol=0.01)


def test_bodies_rest_on_table(sim):
    sim.reset(3)
    before = sim.get_state().object_poses
    for _ in range(20):
        sim.apply(sim.get_state().ee_pose, 1.0)
    after = sim.get_state().object_poses
    for name in ("box", "cyl", "bar"):
        assert np.linalg.norm(after[name].pa - before[name].pa) < 2e-3, name


def _known_surface_distance(pts: np.ndarray, st) -> np.ndarray:
    """Distance of each point to the nearest known box / cylinder surface of the scene."""
    d = []
    poses = dict(st.object_poses, block=Pose(BLOCK_POS))
    for name, half in (("box", BOX_HALF), ("block", BLOCK_HALF)):
        T = poses[name]
        local = (pts - T.pa) @ G.quat_to_matrix(T.qa)  # world -> body frame, (M, 3)
        h = np.asarray(half)
        q = np.abs(local) - h
        outside = np.linalg.norm(np.maximum(q, 0), axis=1)
        inside = np.minimum(q.max(1), 0)
        d.append(np.abs(outside + inside))
    T = st.object_poses["cyl"]
    local = (pts - T.pa) @ G.quat_to_matrix(T.qa)
    radial = np.linalg.norm(local[:, :2], axis=1) - CYL_R
    axial = np.abs(local[:, 2]) - CYL_HALF
    q = np.stack([radial, axial], 1)
    d.append(np.abs(np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)))
    return np.min(np.stack(d, 1), axis=1)


def test_cloud_points_lie_on_known_surfaces(sim):
    st = sim.reset(2)
    xyz, rgb = sim.capture_cloud()
    assert xyz.ndim == 2 and xyz.shape[1] == 3 and rgb.shape == xyz.shape and rgb.dtype == np.uint8
    lo, hi = np.asarray(sim._scene.crop_min), np.asarray(sim._scene.crop_max)
    assert np.all(xyz >= lo - 1e-6) and np.all(xyz <= hi + 1e-6)
    # points of the red box, the green cylinder and the blue block (by colour)
    red = (rgb[:, 0] > 120) & (rgb[:, 1] < 60) & (rgb[:, 2] < 60)
    green = (rgb[:, 1] > 80) & (rgb[:, 0] < 60) & (rgb[:, 2] < 60)
    blue = (rgb[:, 2] > 120) & (rgb[:, 0] < 80) & (rgb[:, 1] < 80)
    for mask, name in ((red, "box"), (green, "cyl"), (blue, "block")):
        assert mask.sum() > 30, f"too few {name} points"
        d = _known_surface_distance(xyz[mask].astype(np.float64), st)
        assert np.percentile(d, 95) < 2e-3, f"{name}: 95th percentile distance {np.percentile(d, 95) * 1000:.2f} mm"
        assert np.median(d) < 1e-3


@pytest.mark.parametrize("size", [(128, 128), (96, 72), (127, 101)])
def test_pixel_corner_offset_is_the_right_one(size):
    """TinyRenderer's sampling grid (u + 0, v + 1) puts the block's top face on its plane to
    0.01 mm for any image size; the pixel-centre grid misses by millimetres."""
    from sphinx_lab.sim.pybullet_support import backproject_tiny

    s = make(SimConfig(num_points=256, camera_size=None))
    try:
        s.reset(2)
        cam = dataclasses.replace(next(c for c in s._cameras if c.name == "front"), width=size[0], height=size[1])
        rgb, depth, T = s.render(cam)
        c = rgb.reshape(-1, 3)
        blue = (c[:, 2] > 120) & (c[:, 0] < 80) & (c[:, 1] < 80)
        z_top = 2 * BLOCK_HALF[2]
        errs = {}
        for name, xyz in (
            ("corner", backproject_tiny(depth, cam.intrinsic(), T)),
            ("centre", G.backproject_depth(depth, cam.intrinsic(), T, pixel_offset=0.5)),
        ):
            xyz = xyz.reshape(-1, 3)
            top = blue & np.isfinite(xyz).all(1) & (np.abs(xyz[:, 2] - z_top) < 0.01)
            assert top.sum() > 10
            errs[name] = float(np.median(np.abs(xyz[top, 2] - z_top)))
        assert errs["corner"] < 5e-5 and errs["centre"] > 1e-3, errs
    finally:
        s.close()


def test_capture_observation(sim):
    sim.reset(4)
    obs = sim.capture()
    assert obs.points_xyz.shape == (1024, 3) and obs.points_xyz.dtype == np.float32
    assert obs.points_rgb.shape == (1024, 3) and obs.points_rgb.dtype == np.uint8
    assert obs.points_count > 1024
    assert obs.wrist_rgb.shape == (96, 96, 3) and obs.wrist_rgb.dtype == np.uint8
    assert obs.wrist_rgb.std() > 5  # the wrist camera sees something, not a blank image
    st = sim.get_state()
    assert np.allclose(obs.ee_pos, st.ee_pose.pa) and obs.proprio().shape == (8,)
    # FPS picks distinct points spread over the cloud
    assert len(np.unique(obs.points_xyz, axis=0)) == 1024
    info = sim.camera_info()
    assert set(info) == {"front", "side", "wrist"}
    assert np.allclose(np.array(info["front"]["cam2world_cv"]), sim._cameras[0].cam2world_cv())
    wrist = np.array(info["wrist"]["cam2world_cv"])  # the wrist camera rides on the TCP
    assert np.allclose(wrist, (st.ee_pose * sim._cameras[2].mount_pose).matrix())
    assert info["wrist"]["width"] == 96 and info["front"]["intrinsic"][0][2] == 64.0
    # one camera's RGB image, part of the SimBackend interface (the wrist image is the one in obs)
    assert np.array_equal(sim.render_rgb("wrist"), obs.wrist_rgb)
    front = sim.render_rgb("front")
    assert front.shape == (128, 128, 3) and front.dtype == np.uint8 and front.std() > 5
    with pytest.raises(KeyError, match="no camera 'nope'"):
        sim.render_rgb("nope")


def test_home_posture_comes_from_the_spec():
    from sphinx_lab.spec import PANDA_REST_QPOS

    assert MiniSpec.home_qpos == PANDA_REST_QPOS  # the TaskSpec default: ManiSkill's rest keyframe

    class Bent(MiniSpec):
        home_qpos = (0.3, *PANDA_REST_QPOS[1:])

    s = make_backend("pybullet", Bent(), SimConfig(num_points=256))
    try:
        s.reset(0)
        assert np.allclose(s._joint_positions(), Bent.home_qpos, atol=1e-9)
    finally:
        s.close()


def test_ik_reaches_targets(sim):
    sim.reset(0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        p = np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.2, 0.2), rng.uniform(0.08, 0.3)])
        target = top_down(p, rng.uniform(-1.0, 1.0))
        sol, err = sim.solve_ik(target)
        assert sol.shape == (7,) and err < 1e-3
        move_linear(sim, target, 1.0)
        st = sim.get_state()
        assert np.linalg.norm(st.ee_pose.pa - target.pa) < 3e-3
        assert G.quat_angle(st.ee_pose.qa, target.qa) < 0.02


def test_unreachable_target_is_flagged():
    s = make(SimConfig(num_points=256))
    try:
        s.reset(0)
        far = top_down([1.5, 0.0, 0.3])
        info = s.apply(far, 1.0)
        assert not info.ik_ok and info.ik_error > 0.3
        q_before = s._q_target.copy()
        s.apply(far, 1.0)
        assert np.array_equal(s._q_target, q_before)  # the arm holds its last good target
        near = top_down([0.0, 0.0, 0.2])
        assert s.apply(near, 1.0).ik_ok
    finally:
        s.close()
    s = make(SimConfig(num_points=256, raise_on_ik_failure=True))
    try:
        s.reset(0)
        with pytest.raises(IKError, match="out of the Panda's reach"):
            s.apply(top_down([1.5, 0.0, 0.3]), 1.0)
    finally:
        s.close()


def test_gripper_closes_on_box_and_lifts_it(sim):
    st = sim.reset(5)
    box = st.object_poses["box"]
    yaw = G.quat_to_euler(box.qa)[2]
    move_linear(sim, top_down(box.pa + [0, 0, 0.1], yaw), 1.0)
    move_linear(sim, top_down(box.pa + [0, 0, 0.005], yaw), 1.0)
    drive(sim, top_down(box.pa + [0, 0, 0.005], yaw), 0.0, 15)
    st = sim.get_state()
    # the fingers stop on the 4 cm box: opening ~ 4 cm / 8 cm, both fingers equal (gear constraint)
    q = sim._joint_positions()[7:]
    assert abs(q[0] - q[1]) < 1e-3
    assert st.gripper == pytest.approx(2 * BOX_HALF[0] / 0.08, abs=0.06)
    move_linear(sim, top_down(box.pa + [0, 0, 0.15], yaw), 0.0)
    st = sim.get_state()
    assert st.object_poses["box"].p[2] > 0.12
    assert sim.success()
    # open: the box drops back to the table
    drive(sim, sim.get_state().ee_pose, 1.0, 30)
    assert sim.get_state().object_poses["box"].p[2] < 0.05
    assert sim.get_state().gripper > 0.95


def test_gripper_closes_fully_when_empty(sim):
    sim.reset(0)
    drive(sim, sim.get_state().ee_pose, 0.0, 20)
    assert sim.get_state().gripper < 0.02


def test_same_seed_is_bit_identical():
    def run():
        s = make(SimConfig(num_points=512))
        try:
            st = s.reset(11)
            box = st.object_poses["box"]
            out = []
            for i in range(25):
                tgt = top_down(box.pa + [0.0, 0.0, 0.2 - 0.006 * i], 0.3)
                s.apply(tgt, 1.0 if i < 20 else 0.0)
                out.append(np.concatenate([s.get_state().ee_pose.pa, s.get_state().object_poses["box"].pa]))
            obs = s.capture()
            return np.array(out), obs.points_xyz, obs.wrist_rgb
        finally:
            s.close()

    a, b = run(), run()
    for x, y in zip(a, b):
        assert np.array_equal(x, y)


def test_prismatic_joint_moves_when_pulled(sim):
    """The drawer is not held by a default motor: an external pull opens it, up to its limit."""
    st = sim.reset(0)
    aid, art = sim.arts["cabinet"]
    p, cid = sim.p, sim._cid
    for _ in range(10):
        sim.apply(st.ee_pose, 1.0)
    assert abs(sim.get_state().joint_positions["drawer"]) < 1e-3  # at rest it stays shut
    for _ in range(40):  # pull along -x (the joint axis) with 5 N at the handle for 2 s
        p.applyExternalForce(
            aid, 0, [-5.0, 0, 0], p.getLinkState(aid, 0, physicsClientId=cid)[0], p.WORLD_FRAME, physicsClientId=cid
        )
        sim.apply(st.ee_pose, 1.0)
    q = sim.get_state().joint_positions["drawer"]
    assert 0.02 < q <= art.limit + 5e-3
    for _ in range(200):
        p.applyExternalForce(
            aid, 0, [-20.0, 0, 0], p.getLinkState(aid, 0, physicsClientId=cid)[0], p.WORLD_FRAME, physicsClientId=cid
        )
        p.stepSimulation(physicsClientId=cid)
    assert sim.get_state().joint_positions["drawer"] == pytest.approx(art.limit, abs=5e-3)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="multiple of control_freq"):
        make(SimConfig(sim_freq=100, control_freq=30))
    s = make(SimConfig(num_points=256))
    try:
        with pytest.raises(RuntimeError, match="reset"):
            s.get_state()
        s.reset(0)
        with pytest.raises(TypeError, match="Pose"):
            s.apply([0, 0, 0.2], 1.0)
    finally:
        s.close()


def test_fast_cloud_path_matches_reference(sim):
    """capture_cloud (hit pixels only, out-of-view links skipped) gives exactly the cloud of the
    straightforward path: every link rendered, full back-projection, geometry.fuse_and_crop."""
    from sphinx_lab.sim.pybullet_support import backproject_tiny

    sim.reset(6)
    drive(sim, top_down([0.0, 0.05, 0.1]), 0.5, 10)  # move the arm into the workspace
    xyz, rgb = sim.capture_cloud()
    views = []
    for cam in sim._cameras:
        if cam.mount == "world":
            c, depth, T = sim.render(cam)  # nothing hidden
            views.append((backproject_tiny(depth, cam.intrinsic(), T), c))
    ref_xyz, ref_rgb = G.fuse_and_crop(views, sim._scene.crop_min, sim._scene.crop_max)
    assert xyz.shape == ref_xyz.shape and len(xyz) > 1000
    assert np.allclose(xyz, ref_xyz, atol=1e-6) and np.array_equal(rgb, ref_rgb)
    # the table lies under the crop box and is skipped by the external cameras
    table = sim.bodies["table"][0]
    assert any(b == table for b, _, _ in sim._out_of_view(sim._cameras[0]))


def test_compound_mass_properties():
    """Mass, centre of mass and inertia of a compound body against a hand computation."""
    from sphinx_lab.sim.pybullet_support import compound_mass_props

    a = Box((0.1, 0.05, 0.02), Pose((0.1, 0.0, 0.0)))  # volume 8 * 1e-4 = 8e-4
    b = Box((0.05, 0.05, 0.02), Pose((-0.05, 0.0, 0.0)))  # volume 4e-4
    m, com, I, q = compound_mass_props((a, b), None, 1000.0)
    assert m == pytest.approx(1.2)
    assert np.allclose(com, [(8e-4 * 0.1 + 4e-4 * -0.05) / 12e-4, 0, 0])
    # inertia about z through the COM: each box's own term + parallel axis
    Iz = sum(
        v * 1000 * ((2 * hx) ** 2 + (2 * hy) ** 2) / 12 + v * 1000 * (cx - com[0]) ** 2
        for v, hx, hy, cx in ((8e-4, 0.1, 0.05, 0.1), (4e-4, 0.05, 0.05, -0.05))
    )
    R = G.quat_to_matrix(q)
    I_body = R @ np.diag(I) @ R.T
    assert I_body[2, 2] == pytest.approx(Iz, rel=1e-6)
    with pytest.raises(TypeError, match="Box, Cylinder or ConvexMesh"):
        compound_mass_props(("sphere",), None, 1000.0)
