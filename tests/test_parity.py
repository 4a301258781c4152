"""Parity between the ManiSkill and PyBullet backends on the real task specs (issue 4).

* the same task and seed give the same initial object poses on both backends (<= 1 mm);
* clouds captured from the same initial state agree (Chamfer distance <= 1 cm);
* both backends describe the cameras identically;
* the scripted demonstrators succeed on PyBullet.

The ManiSkill tests skip (with the reason) when ManiSkill cannot render on this machine (a device
probe); an import error of the project's own modules fails.
"""

from __future__ import annotations

import numpy as np
import pytest

from sphinx_lab import geometry as G
from sphinx_lab import tasks
from sphinx_lab.sim.base import SimConfig, make_backend

pytestmark = pytest.mark.sim
TASKS = tasks.names()


def _maniskill_reason():
    from sphinx_lab.sim import render_device

    dev = render_device.detect()
    return None if dev.usable else f"ManiSkill rendering unavailable: {dev.detail}"


FULL = SimConfig(num_points=65536)  # more points than any cloud has: FPS keeps every point


@pytest.fixture(scope="module", params=TASKS)
def pair(request):
    """(task name, ManiSkill backend, PyBullet backend) for one task, built once per task."""
    reason = _maniskill_reason()
    if reason:
        pytest.skip(reason)
    spec = tasks.get(request.param)
    ms = make_backend("maniskill", spec, FULL)
    pb = make_backend("pybullet", spec, FULL)
    yield request.param, ms, pb
    ms.close()
    pb.close()


def test_same_initial_state_on_both_backends(pair):
    name, ms, pb = pair
    for seed in range(4):
        a, b = ms.reset(seed), pb.reset(seed)
        assert sorted(a.object_poses) == sorted(b.object_poses), name
        for k in a.object_poses:
            assert np.linalg.norm(a.object_poses[k].pa - b.object_poses[k].pa) <= 1e-3, (name, seed, k)
            assert G.quat_angle(a.object_poses[k].qa, b.object_poses[k].qa) <= 1e-3, (name, seed, k)
        assert sorted(a.articulation_poses) == sorted(b.articulation_poses)
        for k in a.articulation_poses:
            assert np.linalg.norm(a.articulation_poses[k].pa - b.articulation_poses[k].pa) <= 1e-3, (name, seed, k)
        assert a.joint_positions.keys() == b.joint_positions.keys()
        for k in a.joint_positions:
            assert abs(a.joint_positions[k] - b.joint_positions[k]) <= 1e-3
        # the same home posture and the same TCP definition
        assert np.linalg.norm(a.ee_pose.pa - b.ee_pose.pa) <= 1e-3
        assert G.quat_angle(a.ee_pose.qa, b.ee_pose.qa) <= 1e-3
        assert a.gripper == pytest.approx(b.gripper, abs=0.01)
        assert bool(ms.success()) == bool(pb.success())


def test_clouds_agree_between_backends(pair):
    name, ms, pb = pair
    for seed in (0, 5):
        ms.reset(seed)
        pb.reset(seed)
        oa, ob = ms.capture(), pb.capture()
        xa, xb = oa.points_xyz[: oa.points_count], ob.points_xyz[: ob.points_count]  # the full cropped clouds
        assert 0.9 < len(xa) / len(xb) < 1.1, (name, len(xa), len(xb))
        cd = G.chamfer_distance(xa, xb)
        assert cd <= 0.01, f"{name} seed {seed}: Chamfer {cd * 1000:.2f} mm"
        # no systematic shift: the mean nearest-neighbour offset is far below the pixel spacing
        from scipy.spatial import cKDTree

        _, idx = cKDTree(xb).query(xa)
        assert np.linalg.norm((xb[idx] - xa).mean(0)) < 2e-3
        assert oa.wrist_rgb.shape == ob.wrist_rgb.shape


def test_camera_descriptions_agree(pair):
    name, ms, pb = pair
    ms.reset(0)
    pb.reset(0)
    a, b = ms.camera_info(), pb.camera_info()
    assert set(a) == set(b)
    for cam in a:
        assert np.allclose(a[cam]["intrinsic"], b[cam]["intrinsic"], atol=1e-3), cam
        assert np.allclose(a[cam]["cam2world_cv"], b[cam]["cam2world_cv"], atol=2e-3), cam
        assert (a[cam]["width"], a[cam]["height"], a[cam]["mount"]) == (b[cam]["width"], b[cam]["height"], b[cam]["mount"])


@pytest.mark.parametrize("name", TASKS)
def test_scripted_demonstrator_succeeds_on_pybullet(name):
    from sphinx_lab.recorder import record_episode

    spec = tasks.get(name)
    sim = make_backend("pybullet", spec, SimConfig(num_points=256, camera_size=64, wrist_size=32))
    try:
        for seed in range(3):
            ep, info = record_episode(sim, spec, seed)
            assert info["success"], f"{name} seed {seed}: {info['error'] or 'task not solved'}"
            assert not info["ik_failures"] and not info["unreached"]
            assert ep.steps["points_xyz"].shape[1:] == (256, 3)
    finally:
        sim.close()
