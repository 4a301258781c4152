"""Evaluation-time perturbations (``sphinx_lab.perturb``): the pure pieces against independent
computations, the wrapper's contract (paired initial states, clear distractors), the eval key, and
real simulator runs on PyBullet and ManiSkill."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.errors import ConfigError
from sphinx_lab.perturb import (
    PerturbConfig,
    PerturbedTask,
    footprint_radius,
    orbit_camera,
    perturb,
    shift_color,
    static_rects,
    support_height,
)
from sphinx_lab.spec import Box, CameraSpec, Cylinder, Pose

TASKS = ["can", "square", "drawer", "cup_stack", "peg_insert"]


def _angle_xy(v) -> float:
    return math.degrees(math.atan2(v[1], v[0]))


def test_orbit_camera_turns_about_the_target_and_keeps_distance():
    cam = CameraSpec("c", eye=(0.5, 0.2, 0.6), target=(0.1, -0.1, 0.1))
    moved = orbit_camera(cam, 30.0, 0.0)
    v0 = np.subtract(cam.eye, cam.target)
    v1 = np.subtract(moved.eye, moved.target)
    assert moved.target == cam.target
    assert np.linalg.norm(v1) == pytest.approx(np.linalg.norm(v0), abs=1e-9)
    assert v1[2] == pytest.approx(v0[2], abs=1e-9)  # a pure azimuth change keeps the height
    d = (_angle_xy(v1) - _angle_xy(v0) + 180) % 360 - 180
    assert d == pytest.approx(30.0, abs=1e-6)
    # elevation: +10 degrees about the target, the distance kept
    up = orbit_camera(cam, 0.0, 10.0)
    v2 = np.subtract(up.eye, up.target)
    el = lambda v: math.degrees(math.atan2(v[2], math.hypot(v[0], v[1])))  # noqa: E731
    assert el(v2) == pytest.approx(el(v0) + 10.0, abs=1e-6)
    assert np.linalg.norm(v2) == pytest.approx(np.linalg.norm(v0), abs=1e-9)
    assert el(np.subtract(orbit_camera(cam, 0.0, 80.0).eye, cam.target)) == pytest.approx(85.0, abs=1e-6)  # clamped
    # away from the robot: the eye's angle from the robot's direction grows, up to the opposite side
    robot = (-0.615, 0.0)
    side = CameraSpec("s", eye=(-0.2, 0.6, 0.62), target=(0.1, 0.0, 0.12))  # the drawer's camera, behind its target

    def from_robot(c):
        v = np.subtract(c.eye, c.target)
        r = np.subtract(robot, c.target[:2])
        return (_angle_xy(v) - math.degrees(math.atan2(r[1], r[0])) + 180) % 360 - 180

    a0 = from_robot(side)
    assert from_robot(orbit_camera(side, 30.0, 0.0, robot)) == pytest.approx(a0 - 30.0)  # clockwise here: away
    mirror = dataclasses.replace(side, eye=(-0.2, -0.6, 0.62))
    assert from_robot(orbit_camera(mirror, 30.0, 0.0, robot)) == pytest.approx(-(a0 - 30.0))  # the mirror turns the other way
    assert abs(from_robot(orbit_camera(side, 170.0, 0.0, robot))) == pytest.approx(180.0)  # stops facing the robot
    assert from_robot(orbit_camera(side, -20.0, 0.0, robot)) == pytest.approx(a0 + 20.0)  # negative: towards it
    wrist = CameraSpec("w", mount="hand")
    assert orbit_camera(wrist, 45.0, 10.0) is wrist


def test_shift_color_against_colorsys_and_identities():
    c = (0.8, 0.2, 0.1, 0.5)
    assert shift_color(c, 1.0, 0.0) == pytest.approx(c)
    assert shift_color(c, 1.0, 360.0) == pytest.approx(c)
    assert shift_color(c, 0.5, 0.0) == pytest.approx((0.4, 0.1, 0.05, 0.5))
    assert shift_color(c, 2.0, 0.0) == pytest.approx((1.0, 0.4, 0.2, 0.5))  # clipped
    grey = (0.4, 0.4, 0.4, 1.0)
    assert shift_color(grey, 1.0, 123.0) == pytest.approx(grey)  # a grey has no hue to turn
    # a hue turn of 120 degrees maps pure red to pure green
    assert shift_color((1.0, 0.0, 0.0, 1.0), 1.0, 120.0) == pytest.approx((0.0, 1.0, 0.0, 1.0))


def test_footprint_and_support_geometry():
    assert footprint_radius([Box((0.03, 0.04, 0.1))]) == pytest.approx(0.05)
    assert footprint_radius([Box((0.01, 0.01, 0.01), Pose((0.1, 0.0, 0.0)))]) == pytest.approx(0.1 + math.sqrt(2) * 0.01)
    assert footprint_radius([Cylinder(0.02, 0.05)]) == pytest.approx(0.05)
    from sphinx_lab.spec import Body

    plate = Body("plate", (Box((0.1, 0.1, 0.01), Pose((0.0, 0.0, 0.01))),), kind="static", pose=Pose((0.5, 0.0, 0.0)))
    rects = static_rects([plate])
    assert support_height(0.5, 0.0, 0.02, rects) == pytest.approx(0.02)  # wholly on the plate: its top
    assert support_height(0.9, 0.0, 0.02, rects) == 0.0  # on the table
    assert support_height(0.6, 0.0, 0.02, rects) is None  # straddling its edge


def test_config_validation_and_describe():
    assert not PerturbConfig().active and PerturbConfig().describe() == "none"
    p = PerturbConfig(camera_azimuth_deg=30, distractors=3, shift={"cabinet": [0, 0, -0.06]})
    assert p.active and p.shift == {"cabinet": (0.0, 0.0, -0.06)}
    assert p.describe() == "azimuth +30°, 3 distractors, cabinet moved (+0, +0, -6) cm"
    for bad in ({"distractors": -1}, {"distractors": 2.5}, {"camera_azimuth_deg": float("nan")}, {"shift": {"x": (1, 2)}}):
        with pytest.raises(ConfigError):
            PerturbConfig(**bad)
    with pytest.raises(ConfigError, match="lacks"):
        perturb(tasks.get("can"), PerturbConfig(shift={"cabinet": (0, 0, 0.1)}))
    assert perturb(tasks.get("can"), PerturbConfig()) is not None
    assert not isinstance(perturb(tasks.get("can"), PerturbConfig()), PerturbedTask)  # no-op: the task itself


@pytest.mark.parametrize("name", TASKS)
def test_initial_states_stay_paired_and_distractors_clear(name):
    inner = tasks.get(name)
    cfg = PerturbConfig(distractors=5, camera_azimuth_deg=30.0)
    spec = perturb(inner, cfg)
    sc = spec.scene()
    lo, hi = sc.crop_min, sc.crop_max
    movers = [b for b in inner.scene().bodies if b.kind != "static"]
    positions = []
    for seed in range(15):
        a, b = inner.initial_state(seed), spec.initial_state(seed)
        for k, pose in a.object_poses.items():  # the task's own draw is untouched: a paired comparison
            assert b.object_poses[k] == pose
        assert b.articulation_poses == a.articulation_poses and b.joint_positions == a.joint_positions
        ds = {k: v for k, v in b.object_poses.items() if k.startswith("distractor_")}
        assert len(ds) == 5
        positions.append(ds["distractor_0"].p)
        for k, v in ds.items():
            body = next(x for x in sc.bodies if x.name == k)
            r = footprint_radius(body.shapes)
            assert lo[0] <= v.p[0] <= hi[0] and lo[1] <= v.p[1] <= hi[1]
            for m in movers:  # independent distance check to every moving / kinematic task body
                mp = a.object_poses.get(m.name, m.pose).p
                assert (
                    math.hypot(v.p[0] - mp[0], v.p[1] - mp[1]) >= r + footprint_radius(m.shapes) + cfg.distractor_clearance - 1e-9
                )
            for art in inner.scene().articulations:
                ap = a.articulation_poses.get(art.name, art.pose).p
                ar = footprint_radius(art.base_shapes + art.link_shapes)
                assert math.hypot(v.p[0] - ap[0], v.p[1] - ap[1]) >= r + ar + cfg.distractor_clearance - 1e-9
        assert spec.initial_state(seed).object_poses == b.object_poses  # deterministic per seed
    assert len({tuple(np.round(p, 6)) for p in positions}) == len(positions)  # fresh positions per episode


def test_shift_moves_the_drawer_and_keeps_the_rest():
    inner = tasks.get("drawer")
    spec = perturb(inner, PerturbConfig(shift={"cabinet": (0.0, 0.0, -0.06)}))
    for seed in range(5):
        a, b = inner.initial_state(seed).articulation_poses["cabinet"], spec.initial_state(seed).articulation_poses["cabinet"]
        assert np.allclose(np.subtract(b.p, a.p), (0.0, 0.0, -0.06)) and b.q == a.q
    assert spec.success is not None and spec.handle_world is not None  # the inner task's helpers pass through


def test_eval_key_unchanged_without_perturbation():
    from sphinx_lab.eval_results import eval_key
    from sphinx_lab.evaluate import EvalConfig

    plain = eval_key(EvalConfig(), "sha", "can", 300, 2048)
    assert "perturb" not in plain["config"]
    moved = eval_key(EvalConfig(perturb=PerturbConfig(camera_azimuth_deg=30)), "sha", "can", 300, 2048)
    assert moved["hash"] != plain["hash"] and moved["config"]["perturb"]["camera_azimuth_deg"] == 30
    assert eval_key(EvalConfig(perturb={"distractors": 2}), "sha", "can", 300, 2048)["config"]["perturb"]["distractors"] == 2


@pytest.mark.sim
def test_pybullet_renders_the_perturbed_scene():
    """The moved cameras and the distractors are in the captured cloud; the distractors rest."""
    from sphinx_lab.sim.base import SimConfig, make_backend

    inner = tasks.get("cup_stack")
    cfg = PerturbConfig(distractors=3, camera_azimuth_deg=30.0)
    spec = perturb(inner, cfg)
    with make_backend("pybullet", inner, SimConfig()) as sim0, make_backend("pybullet", spec, SimConfig()) as sim1:
        sim0.reset(7)
        st = sim1.reset(7)
        info0, info1 = sim0.camera_info(), sim1.camera_info()
        cam = inner.scene().external_cameras()[0].name
        e0, e1 = np.asarray(info0[cam]["cam2world_cv"]), np.asarray(info1[cam]["cam2world_cv"])
        assert np.allclose(e1, spec.scene().external_cameras()[0].cam2world_cv())  # the backend uses the moved eye
        assert not np.allclose(e0[:3, 3], e1[:3, 3])
        for _ in range(10):
            sim1.apply(st.ee_pose, 1.0)
        st2 = sim1.get_state()
        obs = sim1.capture()
        xyz = np.asarray(obs.points_xyz)
        for k in [f"distractor_{i}" for i in range(3)]:
            p0, p1 = np.asarray(st.object_poses[k].p), np.asarray(st2.object_poses[k].p)
            assert np.linalg.norm(p1 - p0) < 5e-3  # placed resting, not dropped or pushed into something
            assert np.min(np.linalg.norm(xyz - p1, axis=1)) < 0.03  # seen in the fused cloud
        assert not sim1.success()


@pytest.mark.sim
def test_maniskill_builds_the_perturbed_scene():
    pytest.importorskip("mani_skill")
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = perturb(tasks.get("can"), PerturbConfig(distractors=2, camera_azimuth_deg=-15.0))
    want = spec.initial_state(3).object_poses
    with make_backend("maniskill", spec, SimConfig()) as sim:
        st = sim.reset(3)
        for k in ("distractor_0", "distractor_1", "can"):
            assert np.allclose(st.object_poses[k].p, want[k].p, atol=2e-3)
        xyz = np.asarray(sim.capture().points_xyz)
        assert np.min(np.linalg.norm(xyz - np.asarray(want["distractor_0"].p), axis=1)) < 0.03


def test_dataset_key_ignores_an_inactive_generation_perturbation():
    """`gen.perturb` at its default leaves every dataset key as it was; an active one makes a new dataset."""
    import ablations
    from sphinx_lab import ablation as ab

    abl = ablations.get("ood")
    cell = ab.expand(abl, abl.budget("teach"), tasks=["can"])[0].cfg
    req = cell.dataset_request()
    assert "perturb" not in req["gen"]
    moved = cell.copy()
    moved.gen.perturb = PerturbConfig(distractors=3, seed=1)
    assert moved.dataset_request()["gen"]["perturb"]["distractors"] == 3
    assert moved.model_key() != cell.model_key()


@pytest.mark.sim
def test_demos_recorded_with_distractors_have_them_in_their_clouds(tmp_path):
    """`generate --perturb.distractors 3`: the task's own demonstrator still succeeds, and the
    stored clouds have points on every distractor, where the plain demo of the same seed has none."""
    from sphinx_lab import generate
    from sphinx_lab.data.reader import HybridDataset

    with_d = PerturbConfig(distractors=3, seed=1)
    eps = {}
    for name, p in (("plain", PerturbConfig()), ("distractors", with_d)):
        out = str(tmp_path / f"{name}.h5")
        s = generate.run(generate.GenerateConfig(task="can", backend="pybullet", episodes=1, out=out, perturb=p, progress=False))
        assert s["stored"] == 1 and s["success_rate"] == 1.0
        assert s.get("perturb") == (None if name == "plain" else "3 distractors")
        eps[name] = HybridDataset(out).load(0)
    assert eps["plain"].demonstrator == eps["distractors"].demonstrator == "sphinx_lab.tasks.can.Task.solve"
    spec = perturb(tasks.get("can"), with_d)
    poses = spec.initial_state(eps["distractors"].seed).object_poses
    for i in range(3):
        p = np.asarray(poses[f"distractor_{i}"].p)
        near = {}
        for name, ep in eps.items():
            xyz = ep.steps["points_xyz"][0][: int(ep.steps["points_count"][0])]
            near[name] = int((np.linalg.norm(xyz[:, :2] - p[:2], axis=1) < 0.015).sum())
        assert near["distractors"] >= 3 and near["plain"] == 0, (i, near)
    # resuming that dataset without its perturbation would mix two scenes: refused, nothing changes
    out = str(tmp_path / "distractors.h5")
    with pytest.raises(ConfigError, match="generated with perturbation '3 distractors' \\(seed 1\\)"):
        generate.run(generate.GenerateConfig(task="can", backend="pybullet", episodes=2, out=out, progress=False))
    assert len(HybridDataset(out)) == 1
