"""ManiSkill3 backend + recorder, in the real simulator (CPU PhysX, lavapipe rendering).

One backend per task is created once per module (env creation costs 5-9 s) and reused.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import Lazy

from sphinx_lab import tasks
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.data.format import STEP_FIELDS
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.writer import DatasetWriter
from sphinx_lab.errors import ConfigError
from sphinx_lab.geometry import tool_euler
from sphinx_lab.recorder import record_episode
from sphinx_lab.sim import render_device
from sphinx_lab.sim.base import IKError, SimConfig, make_backend
from sphinx_lab.spec import ROBOT_BASE_POS, Pose, WaypointSegment

pytestmark = pytest.mark.sim

# skip only when the machine has no Vulkan device (a real probe); an import error of our own
# backend module must fail the run, not skip it
_DEV = render_device.detect()
if not _DEV.usable:
    pytest.skip(f"ManiSkill rendering is unavailable: {_DEV.detail}", allow_module_level=True)
from sphinx_lab.sim import maniskill as ms  # noqa: E402

NAMES = ["can", "square", "drawer"]
SEEDS = {"can": [0, 1], "square": [0, 1], "drawer": [0, 1]}


def test_one_env_per_registered_task():
    import gymnasium as gym

    assert set(tasks.names()) <= set(ms.ENV_IDS)  # a test may have added (and removed) a toy task
    for name in NAMES:
        assert ms.ENV_IDS[name] == f"SphinxLab-{name.capitalize()}-v1" == ms.env_id(name)
        assert ms.ENV_CLASSES[name].task_name == name
        assert gym.spec(ms.ENV_IDS[name]).max_episode_steps == tasks.get(name).max_steps
    assert ms.env_id("peg_insert") == "SphinxLab-PegInsert-v1"


@pytest.fixture(scope="module")
def sims():
    out = Lazy(lambda n: make_backend("maniskill", tasks.get(n), SimConfig()))
    yield out
    for s in out.values():
        s.close()


@pytest.fixture(scope="module")
def episodes(sims):
    """Recorded scripted demos, (task, seed) -> (episode, info), recorded on first use."""
    return Lazy(lambda key: record_episode(sims[key[0]], sims[key[0]].spec, key[1], ControllerConfig()))


def _same_state(a, b, atol=1e-6):
    for k in a.object_poses:
        assert np.allclose(a.object_poses[k].pa, b.object_poses[k].pa, atol=atol), k
        assert np.allclose(a.object_poses[k].qa, b.object_poses[k].qa, atol=atol), k
    for k in a.joint_positions:
        assert abs(a.joint_positions[k] - b.joint_positions[k]) <= atol, k
    for k in a.articulation_poses:
        assert np.allclose(a.articulation_poses[k].pa, b.articulation_poses[k].pa, atol=atol), k
    assert np.allclose(a.ee_pose.pa, b.ee_pose.pa, atol=atol)
    assert abs(a.gripper - b.gripper) <= atol


@pytest.mark.parametrize("name", NAMES)
def test_reset_with_the_same_seed_is_identical(sims, name):
    sim = sims[name]
    a = sim.reset(4)
    oa = sim.capture()
    for _ in range(3):  # disturb the scene in between
        sim.apply(Pose.from_arrays(a.ee_pose.pa + [0.02, 0.0, -0.03], a.ee_pose.qa), 0.0)
    sim.reset(9)
    b = sim.reset(4)
    ob = sim.capture()
    _same_state(a, b)
    init = sim.spec.initial_state(4)
    for k, p in init.object_poses.items():  # and it is the spec's initial state
        assert np.allclose(b.object_poses[k].pa, p.pa, atol=1e-5)
    for k, p in init.articulation_poses.items():
        assert np.allclose(b.articulation_poses[k].pa, p.pa, atol=1e-5)
    assert oa.points_count == ob.points_count
    assert np.array_equal(oa.points_xyz, ob.points_xyz) and np.array_equal(oa.wrist_rgb, ob.wrist_rgb)
    # a different seed gives a different scene
    c = sim.reset(5)
    assert any(not np.allclose(c.object_poses[k].pa, b.object_poses[k].pa) for k in b.object_poses) or any(
        not np.allclose(c.articulation_poses[k].pa, b.articulation_poses[k].pa) for k in b.articulation_poses
    )


@pytest.mark.parametrize("name", NAMES)
def test_capture_is_a_cropped_world_cloud_of_fixed_size(sims, name):
    sim = sims[name]
    sim.reset(2)
    o = sim.capture()
    sc = sim.spec.scene()
    N = sim.cfg.num_points
    assert o.points_xyz.shape == (N, 3) and o.points_xyz.dtype == np.float32
    assert o.points_rgb.shape == (N, 3) and o.points_rgb.dtype == np.uint8
    assert o.points_count > 1000
    assert (o.points_xyz >= np.asarray(sc.crop_min) - 1e-6).all() and (o.points_xyz <= np.asarray(sc.crop_max) + 1e-6).all()
    assert o.wrist_rgb.shape == (96, 96, 3)
    st = sim.get_state()
    assert np.allclose(o.ee_pos, st.ee_pose.pa) and 0.0 <= o.gripper <= 1.0
    info = sim.camera_info()
    assert set(info) == {c.name for c in sc.cameras}
    for c in sc.external_cameras():  # the cameras are where the spec says
        assert np.allclose(np.asarray(info[c.name]["cam2world_cv"]), c.cam2world_cv(), atol=1e-4)
        assert np.allclose(np.asarray(info[c.name]["intrinsic"]), c.intrinsic(), atol=1e-3)


def test_cloud_lies_on_the_can_surface(sims):
    """Points near the can are on its cylinder surface (the geometry and conversions are right)."""
    sim = sims["can"]
    st = sim.reset(3)
    o = sim.capture()
    c = st.object_poses["can"].pa
    from sphinx_lab.tasks.can import CAN_HALF_HEIGHT, CAN_RADIUS

    rel = o.points_xyz.astype(np.float64) - c
    r = np.linalg.norm(rel[:, :2], axis=1)
    near = (r < CAN_RADIUS + 0.01) & (np.abs(rel[:, 2]) < CAN_HALF_HEIGHT + 0.005)
    assert near.sum() > 30
    side = near & (np.abs(rel[:, 2]) < CAN_HALF_HEIGHT - 0.004)
    top = near & (rel[:, 2] > CAN_HALF_HEIGHT - 0.003)
    assert np.abs(r[side] - CAN_RADIUS).max() < 0.004
    assert np.abs(rel[top, 2] - CAN_HALF_HEIGHT).max() < 0.003


@pytest.mark.parametrize("name", NAMES)
def test_success_false_at_reset_true_after_the_scripted_demo(sims, episodes, name):
    for s in SEEDS[name]:
        sim = sims[name]
        ep, info = episodes[(name, s)]
        assert info["success"] and info["task_success"], info
        assert not info["ik_failures"] and not info["unreached"]
        assert ep.success
        st0 = sim.reset(s)
        assert not sim.spec.success(st0)


@pytest.mark.parametrize("name", NAMES)
def test_every_waypoint_salient_point_is_near_the_captured_cloud(episodes, name):
    for s in SEEDS[name]:
        ep, _ = episodes[(name, s)]
        m = ep["mode"]
        for sid in np.unique(ep["segment_id"][m == 0]):
            t = int(np.argmax((ep["segment_id"] == sid) & (m == 0)))
            assert ep["segment_start"][t] == t
            d = np.linalg.norm(ep["points_xyz"][t].astype(np.float64) - ep["salient"][t], axis=1).min()
            assert d <= 0.01, f"{name} seed {s} segment {sid}: salient point {d * 100:.2f} cm from the cloud"


@pytest.mark.parametrize("name", NAMES)
def test_recorded_episode_fields(sims, episodes, name):
    seed = SEEDS[name][0]
    ep, info = episodes[(name, seed)]
    spec = sims[name].spec
    segs = spec.solve(sims[name].reset(seed), spec.demo_rng(seed))  # what the recorder executed
    T = ep.num_steps
    m = ep["mode"]
    assert m[-1] == 2 and (m[:-1] == 0).all()
    ids = ep["segment_id"][:-1]
    assert list(np.unique(ids)) == list(range(len(segs)))
    for sid, seg in enumerate(segs):
        rows = np.flatnonzero(ep["segment_id"] == sid)
        assert np.array_equal(rows, np.arange(rows[0], rows[-1] + 1))  # contiguous
        assert (ep["segment_start"][rows] == rows[0]).all()
        assert (ep["segment_len"][rows] == len(rows)).all()  # k counts every controller step
        assert info["segments"][sid]["k"] == len(rows)
        wp = np.concatenate([seg.pose.pa, tool_euler(seg.pose.qa), [seg.gripper]])
        assert np.allclose(ep["waypoint"][rows], wp, atol=1e-5)
        assert np.allclose(ep["salient"][rows], seg.salient, atol=1e-6)
    # the observation is taken before the action: step 0 sees the home pose
    assert np.allclose(ep["ee_pos"][0], sims[name].reset(SEEDS[name][0]).ee_pose.pa, atol=1e-5)
    # commanded positions move at most 1 cm per step (the linear controller)
    dp = np.linalg.norm(np.diff(ep["action"][:, :3], axis=0), axis=1)
    assert dp.max() <= 0.01 + 1e-5
    assert T == info["num_steps"]


def test_recorded_episode_round_trips_through_the_dataset(episodes, tmp_path):
    ep, _ = episodes[("square", SEEDS["square"][0])]
    spec = tasks.get("square")
    path = tmp_path / "sq.h5"
    w = DatasetWriter(str(path), task="square", task_spec_hash=spec.spec_hash(), backend="maniskill")
    w.append(ep)
    assert w.committed_seeds() == [ep.seed]
    ds = HybridDataset(str(path))
    back = ds[0]
    for k in STEP_FIELDS:
        assert np.array_equal(back[k], np.asarray(ep[k], dtype=STEP_FIELDS[k][0]), equal_nan=True), k
    assert back.success and back.seed == ep.seed and back.cameras == ep.cameras
    assert ds.summary()["waypoints_per_episode"][1] == 6


def test_unreachable_waypoint_is_detected(sims):
    sim = sims["can"]
    st = sim.reset(0)
    far = Pose.from_arrays([0.9, 0.0, 0.2], st.ee_pose.qa)  # 1.5 m from the robot base
    info = sim.apply(far, 1.0)
    assert not info.ik_ok and info.ik_error > 0.1
    sim.cfg.raise_on_ik_failure = True
    try:
        with pytest.raises(IKError, match="reach"):
            sim.apply(far, 1.0)
    finally:
        sim.cfg.raise_on_ik_failure = False

    class Unreachable(type(sim.spec)):
        def solve(self, state, rng):
            segs = super().solve(state, rng)
            bad = WaypointSegment(Pose.from_arrays([0.9, 0.3, 0.1], segs[0].pose.qa), 1.0, segs[0].salient, "too_far")
            return [segs[0], bad] + segs[1:]

    spec = Unreachable()
    ep, info = record_episode(sim, spec, 0, ControllerConfig())
    assert not info["success"] and not ep.success
    assert info["ik_failures"] and info["ik_failures"][0]["segment"] == "too_far"
    assert "IK failure" in info["error"]
    assert ep["mode"][-1] == 2  # the episode still ends with a terminate step


def test_registered_env_works_with_gym_make():
    import gymnasium as gym

    env = gym.make(
        ms.ENV_IDS["drawer"],
        obs_mode="state",
        control_mode="pd_ee_pose",
        sim_backend=ms._DEVICE.sim_backend,
        render_backend=ms._DEVICE.render_backend,
    )
    try:
        obs, info = env.reset(seed=3)
        base = env.unwrapped
        assert base.task_spec.name == "drawer"
        st = base.sim_state()
        assert np.allclose(
            st.articulation_poses["cabinet"].pa, tasks.get("drawer").initial_state(3).articulation_poses["cabinet"].pa, atol=1e-5
        )
        a = env.action_space.sample() * 0
        tcp = base.agent.tcp.pose.raw_pose[0].numpy()
        a[:3] = tcp[:3] - np.asarray(ROBOT_BASE_POS)
        a[3:6] = np.array([np.pi, 0.0, 0.0])
        a[6] = 1.0
        obs, rew, term, trunc, info = env.step(a)
        assert not bool(info["success"])
    finally:
        env.close()


def test_generate_keeps_successes_and_resumes_without_redoing(tmp_path):
    import json

    from sphinx_lab.generate import GenerateConfig, run

    out = str(tmp_path / "can.h5")
    s1 = run(GenerateConfig(task="can", episodes=2, seed=10, out=out, progress=False))
    assert s1["complete"] and s1["stored"] == 2 and s1["attempts"] == 2
    ds = HybridDataset(out)
    assert sorted(m["seed"] for m in ds.meta) == [10, 11] and all(m["success"] for m in ds.meta)
    # resume with a larger target: only the missing seed is run
    s2 = run(GenerateConfig(task="can", episodes=3, seed=10, out=out, progress=False))
    assert s2["resumed_from"] == 2 and s2["stored"] == 3 and s2["attempts"] == 3
    assert sorted(m["seed"] for m in HybridDataset(out).meta) == [10, 11, 12]
    with open(out + ".attempts.json") as f:
        att = json.load(f)["attempts"]
    assert set(att) == {"10", "11", "12"} and all(v["committed"] for v in att.values())
    # asking for what is already there runs nothing
    s3 = run(GenerateConfig(task="can", episodes=3, seed=10, out=out, progress=False))
    assert s3["stored"] == 3 and s3["attempts"] == 3
    with pytest.raises(ConfigError, match="known tasks"):
        run(GenerateConfig(task="nope", out=str(tmp_path / "x.h5"), progress=False))
