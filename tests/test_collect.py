"""Issue 14: hand-collected hybrid demonstrations, the simulator side (no browser).

The pick of a click's ray, and the recording session (:class:`sphinx_lab.collect.session.CollectSession`)
on the real PyBullet backend: Go, dense jogs, Undo / Discard / Reset, Done into a dataset file.
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.cli import main
from sphinx_lab.collect.session import DEMONSTRATOR, MAX_JOG_STEP, CollectError, CollectSession, pick_point
from sphinx_lab.controller import ControllerConfig
from sphinx_lab.data.format import MODE_DENSE, MODE_TERMINATE, MODE_WAYPOINT, validate_episode_arrays
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.geometry import tool_euler
from sphinx_lab.spec import Pose

SIM_CFG = dict(num_points=1024, camera_size=96, wrist_size=32)


# ----------------------------------------------------------------------------------------------
# The pick (no simulator)
# ----------------------------------------------------------------------------------------------


def _brute_ray_distance(p, o, d):
    """Distance of point p to the ray o + t d, t >= 0, written independently: |d x (p - o)| / |d|
    for points in front, |p - o| behind."""
    v = p - o
    if np.dot(v, d) <= 0:
        return float(np.linalg.norm(v))
    return float(np.linalg.norm(np.cross(d, v)) / np.linalg.norm(d))


def test_pick_is_the_point_nearest_the_ray(rng):
    xyz = rng.uniform(-0.3, 0.3, (500, 3))
    for _ in range(20):
        o = rng.normal(size=3)
        o = 1.5 * o / np.linalg.norm(o)
        d = rng.uniform(-0.1, 0.1, 3) - o  # towards the cloud, unnormalized
        want = int(np.argmin([_brute_ray_distance(p, o, d) for p in xyz]))
        assert pick_point(xyz, o, d, max_dist=1.0, front_tol=0.0) == want


def test_pick_prefers_the_front_surface_and_can_miss():
    o, d = np.zeros(3), np.array([0.0, 0.0, -1.0])
    front, back = [0.002, 0.0, -0.5], [0.001, 0.0, -0.6]  # the back point is nearer the ray
    xyz = np.array([back, front, [0.2, 0.0, -0.5]])
    assert pick_point(xyz, o, d, front_tol=0.0) == 0
    assert pick_point(xyz, o, d) == 1  # within 4 mm of the nearest: the one nearer the camera
    assert pick_point(xyz, o, d, front_tol=0.0005) == 0
    assert pick_point(xyz + [0.1, 0.0, 0.0], o, d) is None  # nothing within 3 cm of the ray


# ----------------------------------------------------------------------------------------------
# The session on PyBullet
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def can_sim():
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get("can")
    sim = make_backend("pybullet", spec, SimConfig(**SIM_CFG))
    yield spec, sim
    sim.close()


def _writer(path, spec):
    from sphinx_lab.data.writer import DatasetWriter

    return DatasetWriter(str(path), task=spec.name, task_spec_hash=spec.spec_hash(), backend="pybullet")


def _click_can(s: CollectSession):
    """Click straight down onto the can's top: returns the picked point."""
    can = s.state().object_poses["can"].pa
    return s.click(can + [0.0, 0.0, 0.5], [0.0, 0.0, -1.0])


def _above(s: CollectSession, dz=0.08, dxy=(0.0, 0.0)) -> Pose:
    can = s.state().object_poses["can"].pa
    ee = s.state().ee_pose
    return Pose.from_arrays([can[0] + dxy[0], can[1] + dxy[1], can[2] + dz], ee.qa)


@pytest.mark.sim
def test_click_picks_a_cloud_point(can_sim):
    spec, sim = can_sim
    s = CollectSession(sim, spec, seed=3)
    z = _click_can(s)
    xyz = s.obs.points_xyz[: s.obs.points_count]
    assert z is not None and np.any(np.all(xyz == z, axis=1)), "the salient point is a point of the cloud"
    can = s.state().object_poses["can"].pa
    assert np.linalg.norm(z[:2] - can[:2]) < 0.03 and z[2] > can[2]  # on the can's top
    assert s.click([5.0, 5.0, 5.0], [1.0, 0.0, 0.0]) is None and np.array_equal(s.salient, z)  # a miss keeps it


@pytest.mark.sim
def test_go_records_every_interpolated_step(can_sim):
    spec, sim = can_sim
    s = CollectSession(sim, spec, seed=3)
    with pytest.raises(CollectError, match="click a salient point"):
        s.go(_above(s), 1.0)
    z = _click_can(s)
    home = s.state().ee_pose
    t1 = _above(s, 0.10)
    seen = []
    info = s.go(t1, 1.0, on_step=seen.append)
    assert info["ok"] and info["reached"] and info["steps"] == info["k"] == len(seen) > 5
    t2 = _above(s, 0.05)
    info2 = s.go(t2, 0.0)  # closes the gripper: k includes the settle steps
    assert info2["ok"] and info2["k"] >= ControllerConfig().settle_steps
    ep = s.build_episode()
    st = ep.steps
    k1, k2 = info["k"], info2["k"]
    assert ep.num_steps == k1 + k2 + 1
    assert list(st["mode"]) == [MODE_WAYPOINT] * (k1 + k2) + [MODE_TERMINATE]
    assert list(st["segment_id"]) == [0] * k1 + [1] * k2 + [2]
    assert list(st["segment_start"]) == [0] * k1 + [k1] * k2 + [k1 + k2]
    assert list(st["segment_len"]) == [k1] * k1 + [k2] * k2 + [1]
    for rows, tgt, g in ((slice(0, k1), t1, 1.0), (slice(k1, k1 + k2), t2, 0.0)):
        want = np.concatenate([tgt.pa, tool_euler(tgt.qa), [g]]).astype(np.float32)
        np.testing.assert_allclose(st["waypoint"][rows], np.broadcast_to(want, (len(st["mode"][rows]), 7)), atol=1e-6)
        np.testing.assert_array_equal(st["salient"][rows], np.broadcast_to(z, (len(st["mode"][rows]), 3)))
    np.testing.assert_allclose(st["ee_pos"][0], home.pa, atol=1e-6)  # the observation before the first action
    steps = np.linalg.norm(np.diff(st["action"][: k1 + k2, :3], axis=0), axis=1)
    assert steps.max() <= ControllerConfig().delta + 1e-6
    assert st["action"][k1 + k2 - 1, 7] == 0.0 and st["action"][0, 7] == 1.0
    validate_episode_arrays(st, strict_dtype=False)


@pytest.mark.sim
def test_dense_jogs(can_sim):
    spec, sim = can_sim
    s = CollectSession(sim, spec, seed=3)
    with pytest.raises(CollectError, match="Dense mode"):
        s.jog((0.01, 0, 0))
    s.set_mode("dense")
    out = s.jog((0.05, 0.0, 0.0))  # asks for 5 cm: one step moves 1 cm at most
    assert out["step"] == pytest.approx(MAX_JOG_STEP)
    for d in ((0, 0.004, 0), (0, 0, -0.01), (0.003, 0.003, 0.003)):
        s.jog(d)
    s.jog(dyaw=0.5)  # clipped to 0.1 rad
    s.jog(gripper=0.0)
    s.jog()  # hold
    assert [seg.kind for seg in s.segments] == ["dense"] and len(s.segments[0].steps) == 7
    s.set_mode("waypoint")
    s.set_mode("dense")
    s.jog((0, 0, 0.005))  # a new run of jogs after a switch: a new segment
    ep = s.build_episode()
    st = ep.steps
    assert list(st["mode"]) == [MODE_DENSE] * 8 + [MODE_TERMINATE]
    assert list(st["segment_id"]) == [0] * 7 + [1, 2] and list(st["segment_len"][:8]) == [7] * 7 + [1]
    assert np.isnan(st["salient"]).all()
    act = np.concatenate([ep.steps["ee_pos"][:1], st["action"][:8, :3]])  # start from the measured home
    assert np.linalg.norm(np.diff(act, axis=0), axis=1).max() <= MAX_JOG_STEP + 1e-6
    np.testing.assert_allclose(st["waypoint"][:8, :3], st["action"][:8, :3], atol=1e-6)  # waypoint = the action
    for t in range(8):
        np.testing.assert_allclose(st["waypoint"][t, 3:6], tool_euler(st["action"][t, 3:7]), atol=1e-5)
    assert list(st["waypoint"][:8, 6]) == [1.0] * 5 + [0.0] * 3
    yaw = np.arccos(np.clip(abs(np.sum(st["action"][4, 3:7] * st["action"][3, 3:7])), 0, 1)) * 2
    assert yaw == pytest.approx(0.1, abs=1e-4)
    validate_episode_arrays(st)


def _full_state(s):
    st = s.state()
    return np.concatenate([st.ee_pose.pa, st.ee_pose.qa, [st.gripper]] + [p.pa for p in st.object_poses.values()])


@pytest.mark.sim
def test_undo_discard_reset_leave_no_trace(can_sim, tmp_path):
    spec, sim = can_sim
    path = tmp_path / "human.h5"
    s = CollectSession(sim, spec, seed=5, writer=_writer(path, spec), keep_failures=True)
    start = _full_state(s)
    _click_can(s)
    t1 = _above(s, 0.10)
    k1 = s.go(t1, 1.0)["k"]
    after1 = _full_state(s)
    s.set_mode("dense")
    s.jog((0, 0, -0.01))
    s.jog((0, 0, -0.01))
    s.set_mode("waypoint")
    s.go(_above(s, 0.04, (0.02, 0.0)), 0.0)
    assert s.undo() and s.undo()  # the second waypoint, then the run of jogs
    np.testing.assert_array_equal(_full_state(s), after1)  # replayed: bit-identical on PyBullet
    assert s.last_replay_gap == 0.0 and len(s.segments) == 1
    # an unreachable waypoint is rolled back at once
    info = s.go(Pose.from_arrays([1.5, 0.0, 0.2], t1.qa), 1.0)
    assert not info["ok"] and "rolled back" in info["error"] and len(s.segments) == 1
    np.testing.assert_array_equal(_full_state(s), after1)
    ep, name = s.done()
    ds = HybridDataset(str(path))
    assert len(ds) == 1 and ds[0].num_steps == k1 + 1
    wp = np.concatenate([t1.pa, tool_euler(t1.qa), [1.0]]).astype(np.float32)
    np.testing.assert_allclose(ds[0]["waypoint"], np.broadcast_to(wp, (k1 + 1, 7)), atol=1e-6)
    # Discard: a new scene, nothing written; Reset: the same scene from scratch
    seed = s.seed
    _click_can(s)
    s.go(_above(s, 0.10), 1.0)
    s.discard()
    assert s.seed == seed + 1 and not s.segments and s.salient is None and len(HybridDataset(str(path))) == 1
    _click_can(s)
    s.go(_above(s, 0.10), 1.0)
    s.reset()
    assert s.seed == seed + 1 and not s.segments and s.undo() is False
    with pytest.raises(CollectError, match="nothing recorded"):
        s.done()
    assert len(HybridDataset(str(path))) == 1
    s0 = CollectSession(sim, spec, seed=5)
    np.testing.assert_array_equal(_full_state(s0), start)


@pytest.mark.sim
def test_done_writes_a_valid_human_episode(can_sim, tmp_path, capsys):
    """The scripted Can waypoints, entered as a person would: the recorded steps equal the
    recorder's, and the episode is a valid, successful `human-gui` episode in the file."""
    from sphinx_lab.recorder import record_episode

    spec, sim = can_sim
    path = tmp_path / "can_human.h5"
    s = CollectSession(sim, spec, seed=0, writer=_writer(path, spec))
    segs = spec.solve(s.state0, spec.demo_rng(0))
    for seg in segs:
        s.set_salient(seg.salient)
        assert s.go(seg.pose, seg.gripper)["ok"]
    assert s.task_success()
    ep, name = s.done()
    assert name == "ep_000000" and ep.success and s.seed == 1
    ds = HybridDataset(str(path))
    ds.validate()
    got = ds[0]
    assert got.demonstrator == DEMONSTRATOR == "human-gui" and got.success and got.seed == 0 and got.backend == "pybullet"
    ref, info = record_episode(sim, spec, 0)
    assert info["success"] and ref.num_steps == got.num_steps
    for k in ("mode", "segment_id", "segment_start", "segment_len", "action", "waypoint", "salient", "ee_pos", "gripper"):
        np.testing.assert_allclose(got[k], ref[k], atol=1e-6, err_msg=k)
    # a second session on the file takes a new seed; inspect lists the episode like any other
    assert CollectSession(sim, spec, seed=0, writer=_writer(path, spec)).seed == 1
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "episodes     1" in out and "demo success 100.0%" in out


@pytest.mark.sim
def test_done_refuses_an_unsolved_task(can_sim, tmp_path):
    spec, sim = can_sim
    path = tmp_path / "h.h5"
    s = CollectSession(sim, spec, seed=2, writer=_writer(path, spec))
    _click_can(s)
    s.go(_above(s, 0.10), 1.0)
    with pytest.raises(CollectError, match="not solved"):
        s.done()
    assert len(s.segments) == 1 and len(HybridDataset(str(path))) == 0


def test_collect_without_the_ui_extra_is_one_line_exit_2(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "viser", None)  # `import viser` raises ImportError
    out = tmp_path / "x.h5"
    assert main(["collect", "--task", "can", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install -e .[ui]" in err and not out.exists()


@pytest.mark.sim
def test_collect_run_serves_and_leaves_nothing_when_nothing_is_saved(tmp_path, capsys):
    """``sphinx-lab collect``'s run(): the page is served on localhost; stopped with no episode
    saved, it removes the file (and lock) it created."""
    pytest.importorskip("viser")
    import threading
    import urllib.request
    from unittest import mock

    import viser._client_autobuild

    from sphinx_lab.collect import CollectConfig, run

    out = tmp_path / "sub" / "can_human.h5"
    stop, seen = threading.Event(), {}

    def ready(app):
        seen["html"] = urllib.request.urlopen(app.url, timeout=10).read().decode()
        seen["url"] = app.url
        stop.set()

    cfg = CollectConfig(task="can", out=str(out), port=0, num_points=512, camera_size=64, wrist_size=32)
    with mock.patch.object(viser._client_autobuild, "ensure_client_is_built", lambda: None):
        assert run(cfg, ready=ready, stop=stop) == []
    assert seen["url"].startswith("http://127.0.0.1:") and "<html" in seen["html"].lower()
    assert f"open {seen['url']}" in capsys.readouterr().out
    assert not out.exists() and not os.path.exists(str(out) + ".writer.lock")
