"""Adding a fourth toy task needs only the task file (issue 10, section 4).

The test writes a small task module (a cube to lift, built like ``tasks/can.py`` from the spec's
primitives and ``tasks/_common.py``) into a temporary folder that is added to the ``sphinx_lab.tasks``
package path, and runs the package's own module scan. Nothing else is edited: the registry lists
the task, both backends build it, and the ManiSkill backend registers ``SphinxLab-Toy-v1`` for it.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from sphinx_lab import tasks
from sphinx_lab.errors import ConfigError
from sphinx_lab.spec import Body, Box, InitialState, Pose, Scene, TaskSpec, register_task
from sphinx_lab.tasks import _common as C

TOY = "toy"
TOY_SOURCE = textwrap.dedent('''
    """Toy: lift a cube (the fourth task of tests/test_task_registry.py)."""
    from __future__ import annotations

    import numpy as np

    from sphinx_lab.spec import Body, Box, InitialState, Pose, Scene, TaskSpec, WaypointSegment, register_task, yaw_quat
    from sphinx_lab.tasks import _common as C

    HALF = 0.02
    """Half the cube's side (4 cm)."""
    LIFT = 0.05
    """Success: the cube's centre at least this far above its resting height."""


    @register_task
    class Task(TaskSpec):
        """**Task Description:** lift a red 4 cm cube off the table.

        **Randomizations:** the cube's xy is uniform in x [-0.1, 0.05] x y [-0.12, 0.12], its yaw in [-0.6, 0.6] rad.

        **Success Conditions:** the cube's centre is 5 cm above its resting height.

        **Salient Points:** the centre of the cube's top face, for every waypoint.
        """

        name = "toy"
        max_steps = 100

        def scene(self):
            cube = Body("cube", (Box((HALF, HALF, HALF), color=(0.85, 0.12, 0.1, 1.0)),), mass=0.1, friction=1.0,
                        pose=Pose((0.0, 0.0, HALF)))
            return Scene(bodies=(C.table_body(), cube), cameras=C.cameras(), crop_min=C.CROP_MIN, crop_max=C.CROP_MAX)

        def sample_initial_state(self, rng):
            p = (C.uniform(rng, -0.1, 0.05), C.uniform(rng, -0.12, 0.12), HALF)
            return InitialState(object_poses={"cube": Pose(p, yaw_quat(C.uniform(rng, -0.6, 0.6)))})

        def success(self, state):
            return bool(state.object_poses["cube"].p[2] > HALF + LIFT)

        def solve(self, state, rng):
            cube = state.object_poses["cube"]
            yaw = C.yaw_of(cube.q)
            click = tuple(cube.pa + np.array([0.0, 0.0, HALF]))  # the top face's centre
            xy = cube.pa[:2]
            return [
                WaypointSegment(C.grasp_pose([*xy, 0.1], yaw), 1.0, click, "approach"),
                WaypointSegment(C.grasp_pose([*xy, HALF + 0.002], yaw), 0.0, click, "grasp"),
                WaypointSegment(C.grasp_pose([*xy, 0.16], yaw), 0.0, click, "lift"),
            ]
''')


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    """The toy task file dropped beside the real ones (on the package path) and scanned in."""
    folder = tmp_path_factory.mktemp("more_tasks")
    (folder / f"{TOY}.py").write_text(TOY_SOURCE)
    assert TOY not in tasks.names()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(tasks, "__path__", [*tasks.__path__, str(folder)])
        importlib.invalidate_caches()
        tasks._import_task_modules()  # what importing sphinx_lab.tasks does: no list to edit
        try:
            yield sys.modules[f"sphinx_lab.tasks.{TOY}"]
        finally:
            tasks.unregister_task(TOY)
            sys.modules.pop(f"sphinx_lab.tasks.{TOY}", None)
    assert TOY not in tasks.names()


def test_the_registry_lists_and_builds_the_new_task(toy):
    files = [f.stem for f in Path(tasks.__file__).parent.glob("*.py") if not f.stem.startswith("_")]  # one task per file
    assert tasks.names() == sorted(files + [TOY])
    spec = tasks.get(TOY)
    assert type(spec) is toy.Task and spec.name == TOY
    assert tasks.get(TOY) is not spec  # a fresh instance each time
    init = spec.initial_state(3)
    assert init.object_poses["cube"].p[2] == toy.HALF
    assert init.object_poses["cube"].p == tasks.get(TOY).initial_state(3).object_poses["cube"].p


def test_a_duplicate_name_is_an_error(toy):
    with pytest.raises(ConfigError, match="task name 'toy' is taken"):

        @register_task
        class Other(TaskSpec):
            name = TOY

    with pytest.raises(ConfigError, match="taken"):  # a real task's name too

        @register_task
        class Can2(TaskSpec):
            name = "can"

    assert type(tasks.get(TOY)) is toy.Task and type(tasks.get("can")).__module__ == "sphinx_lab.tasks.can"
    register_task(toy.Task)  # the same class again (a re-run notebook cell) is not a duplicate
    # the same file imported under a second module name (``tasks.can`` beside ``sphinx_lab.tasks.can``
    # when the repository root is on sys.path) is not a duplicate either: the first class stays
    spec = importlib.util.spec_from_file_location("toy_second_name", toy.__file__)
    second = importlib.util.module_from_spec(spec)
    sys.modules["toy_second_name"] = second
    try:
        spec.loader.exec_module(second)
    finally:
        sys.modules.pop("toy_second_name", None)
    assert second.Task is not toy.Task and type(tasks.get(TOY)) is toy.Task


def test_registration_checks_the_contract():
    with pytest.raises(ConfigError, match="name"):

        @register_task
        class Nameless(TaskSpec):
            pass

    with pytest.raises(ConfigError, match="home_qpos"):

        @register_task
        class Short(TaskSpec):
            name = "short_home"
            home_qpos = (0.0,) * 7

    with pytest.raises(TypeError):
        register_task(object)
    assert "short_home" not in tasks.names()


def test_unknown_task_is_a_config_error_listing_the_tasks():
    with pytest.raises(tasks.UnknownTaskError) as e:
        tasks.get("nope")
    assert isinstance(e.value, ConfigError)
    assert str(e.value) == f"unknown task 'nope'; known tasks: {', '.join(tasks.names())}"


def test_an_unregistered_spec_still_runs_but_is_not_listed():
    class Local(TaskSpec):  # a backend takes any spec instance; only @register_task lists it
        name = "local"

        def scene(self):
            return Scene((C.table_body(), Body("b", (Box((0.02, 0.02, 0.02)),), mass=0.1)), cameras=C.cameras())

        def sample_initial_state(self, rng):
            return InitialState({"b": Pose((0.0, 0.0, 0.02))})

    assert "local" not in tasks.names()
    assert Local().home_qpos == C.HOME_QPOS


@pytest.mark.sim
def test_pybullet_resets_it_and_the_scripted_demo_succeeds(toy):
    from sphinx_lab.recorder import record_episode
    from sphinx_lab.sim.base import SimConfig, make_backend

    spec = tasks.get(TOY)
    sim = make_backend("pybullet", spec, SimConfig(num_points=256, camera_size=64, wrist_size=32))
    try:
        for seed in (0, 1):
            st = sim.reset(seed)
            assert np.allclose(st.object_poses["cube"].pa, spec.initial_state(seed).object_poses["cube"].pa, atol=1e-6)
            assert not sim.success()
            rgb = sim.render_rgb("cam_left")
            assert rgb.shape == (64, 64, 3) and rgb.dtype == np.uint8
            ep, info = record_episode(sim, spec, seed)
            assert info["success"], f"seed {seed}: {info['error'] or 'cube not lifted'}"
            assert not info["ik_failures"] and not info["unreached"]
            assert [s["name"] for s in info["segments"]] == ["approach", "grasp", "lift"]
            assert ep.steps["points_xyz"].shape[1:] == (256, 3)
    finally:
        sim.close()


@pytest.mark.sim
def test_maniskill_registers_an_env_for_it(toy):
    from sphinx_lab.sim import render_device

    dev = render_device.detect()
    if not dev.usable:
        pytest.skip(f"ManiSkill rendering is unavailable: {dev.detail}")
    import gymnasium as gym

    from sphinx_lab.sim import maniskill as ms

    assert ms.ENV_IDS[TOY] == "SphinxLab-Toy-v1"
    assert gym.spec("SphinxLab-Toy-v1").max_episode_steps == toy.Task.max_steps
    env = gym.make(
        "SphinxLab-Toy-v1",
        obs_mode="state",
        control_mode="pd_ee_pose",
        sim_backend=ms._DEVICE.sim_backend,
        render_backend=ms._DEVICE.render_backend,
    )
    try:
        env.reset(seed=2)
        base = env.unwrapped
        assert base.task_spec.name == TOY
        cube = base.sim_state().object_poses["cube"]
        assert np.allclose(cube.pa, tasks.get(TOY).initial_state(2).object_poses["cube"].pa, atol=1e-5)
        assert not bool(base.evaluate()["success"][0])
    finally:
        env.close()
