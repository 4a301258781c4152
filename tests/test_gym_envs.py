"""The Gym face: the registered ``SphinxLab-<Task>-v1`` ManiSkill envs as plain gymnasium envs.

The checks of ManiSkill's own CPU env tests (seeded determinism, observations in the observation
space, the state get/set round trip), made to tell scenes apart (issue 15, item 10: the state
observation held no object pose, and an unseeded reset always gave the same scene), and
gymnasium's ``check_env`` through ManiSkill's ``CPUGymWrapper``. One env per task is created once
per module (creation costs seconds) and reused.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import Lazy

from sphinx_lab import tasks
from sphinx_lab.sim import render_device

pytestmark = pytest.mark.sim

# skip only when the machine has no Vulkan device (a real probe); an import error of our own
# modules must fail the run, not skip it
_DEV = render_device.detect()
if not _DEV.usable:
    pytest.skip(f"ManiSkill rendering is unavailable: {_DEV.detail}", allow_module_level=True)
import gymnasium as gym  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402
from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper  # noqa: E402

from sphinx_lab.sim import maniskill as ms  # noqa: E402

NAMES = ["can", "square", "drawer"]
AGENT_DIM = 9 + 9  # Panda qpos + qvel
POSE_DIM = 7  # position + wxyz quaternion


def _make(env_id: str, **kw):
    return CPUGymWrapper(
        gym.make(env_id, obs_mode="state", sim_backend=ms._DEVICE.sim_backend, render_backend=ms._DEVICE.render_backend, **kw)
    )


@pytest.fixture(scope="module")
def envs():
    """Task name -> its registered env, in obs mode ``state``, behind ManiSkill's CPUGymWrapper."""
    out = Lazy(lambda n: _make(ms.ENV_IDS[n]))
    yield out
    for e in out.values():
        e.close()


def _movable(spec):
    return [b.name for b in spec.scene().bodies if b.kind != "static"]


def _random_actions(env, n, seed):
    env.action_space.seed(seed)
    return [env.action_space.sample() for _ in range(n)]


# ----------------------------------------------------------------------------------------------
# What the state observation holds
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_state_obs_holds_the_scene(envs, name):
    """Seeds 123 and 124 give different observations (they are different scenes), the same seed
    twice the very same one, and the observation holds every movable body's pose and every
    articulation's root pose and joint positions, as the task's initial state sets them."""
    env = envs[name]
    spec = tasks.get(name)
    scene = spec.scene()
    o123, _ = env.reset(seed=123)
    o124, _ = env.reset(seed=124)
    again, _ = env.reset(seed=123)
    assert not np.allclose(o123, o124, atol=1e-4), "seeds 123 and 124 give the same observation"
    assert np.array_equal(o123, again)

    n_art = sum(POSE_DIM + 1 for _ in scene.articulations)  # one prismatic joint each
    assert env.observation_space.shape == o123.shape == (AGENT_DIM + POSE_DIM * (1 + len(_movable(spec))) + n_art,)

    extra = env.unwrapped.get_obs(unflattened=True)["extra"]
    init = spec.initial_state(123)
    assert sorted(extra["obj_pose"]) == sorted(_movable(spec))
    for body, pose in init.object_poses.items():
        got = extra["obj_pose"][body][0].numpy()
        assert np.allclose(got[:3], pose.pa, atol=1e-5), body
        assert np.allclose(np.abs(got[3:] @ pose.qa), 1.0, atol=1e-5), body  # q and -q are one rotation
    for a in scene.articulations:
        pose = init.articulation_poses.get(a.name, a.pose)
        assert np.allclose(extra["articulation_pose"][a.name][0, :3].numpy(), pose.pa, atol=1e-5)
        assert np.allclose(
            extra["articulation_qpos"][a.name][0].numpy(), [init.joint_positions.get(a.joint_name, 0.0)], atol=1e-5
        )


def test_unseeded_reset_draws_a_fresh_scene(envs):
    """An unseeded reset gives a new scene each time (stock ManiSkill envs vary too), the scene of
    the seed it drew; after a seeded reset the unseeded ones that follow are reproducible."""
    env = envs["can"]
    base = env.unwrapped
    o1, _ = env.reset()
    s1 = base.episode_seed
    o2, _ = env.reset()
    s2 = base.episode_seed
    assert s1 != s2
    assert not np.allclose(o1, o2, atol=1e-4), "two unseeded resets gave the same scene"
    can = base.get_obs(unflattened=True)["extra"]["obj_pose"]["can"][0, :3].numpy()
    assert np.allclose(can, tasks.get("can").initial_state(s2).object_poses["can"].pa, atol=1e-5)

    def after_seeded(seed):
        env.reset(seed=seed)
        return [env.reset()[0] for _ in range(2)]

    first, second = after_seeded(5), after_seeded(5)
    for a, b in zip(first, second):
        assert np.array_equal(a, b)
    assert not np.allclose(first[0], first[1], atol=1e-4)


# ----------------------------------------------------------------------------------------------
# The checks of ManiSkill's CPU env tests (tests/test_envs.py upstream), ported
# ----------------------------------------------------------------------------------------------


def test_seeded_reset_is_deterministic(envs):
    """A seeded reset gives the same observation whatever came before (steps, an unseeded reset),
    and another seed another one."""
    env = envs["can"]
    obs, _ = env.reset(seed=2000)
    for a in _random_actions(env, 5, 0):
        env.step(a)
    assert np.array_equal(env.reset(seed=2000)[0], obs)
    env.reset()
    assert np.array_equal(env.reset(seed=2000)[0], obs)
    assert not np.allclose(env.reset(seed=2001)[0], obs, atol=1e-4)


def test_seeded_sequence_of_episodes_is_deterministic():
    """Short episodes, each truncated and followed by an unseeded reset: the same seed and actions
    replay the same sequence of observations, and the episodes are different scenes."""
    env = _make(ms.ENV_IDS["can"], max_episode_steps=3)
    try:
        actions = _random_actions(env, 10, 1)

        def run():
            obs, _ = env.reset(seed=2000)
            seen, starts = [obs], [obs]
            for a in actions:
                obs, _, _, truncated, _ = env.step(a)
                if truncated:
                    obs, _ = env.reset()
                    starts.append(obs)
                seen.append(obs)
            return seen, starts

        (seen1, starts1), (seen2, _) = run(), run()
        assert len(starts1) == 4
        for a, b in zip(seen1, seen2):
            assert np.array_equal(a, b)
        for i in range(len(starts1)):
            for j in range(i):
                assert not np.allclose(starts1[i], starts1[j], atol=1e-4), f"episodes {j} and {i} share a scene"
    finally:
        env.close()


def test_obs_in_observation_space(envs):
    """Reset and step observations are flat float32 numpy vectors inside the observation space."""
    env = envs["can"]
    obs, _ = env.reset(seed=7)
    assert isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.ndim == 1
    assert obs in env.observation_space
    for a in _random_actions(env, 5, 2):
        obs, rew, term, trunc, info = env.step(a)
        assert obs in env.observation_space
        assert isinstance(rew, float) and isinstance(term, bool) and isinstance(trunc, bool)
    # the space's size counts the object poses (the observation is not just the robot's)
    assert env.observation_space.shape[0] == AGENT_DIM + POSE_DIM * (1 + len(_movable(tasks.get("can"))))


def test_state_get_set_round_trip(envs):
    """``get_state_dict`` / ``set_state_dict`` (and the flat ``get_state`` / ``set_state``) restore
    the scene: after 20 more steps and another episode, the observation, object poses included, is
    back."""
    env = envs["can"]
    base = env.unwrapped

    def objects():
        return np.concatenate([v[0].numpy() for v in base.get_obs(unflattened=True)["extra"]["obj_pose"].values()])

    env.reset(seed=1000)
    for a in _random_actions(env, 5, 3):
        env.step(a)
    state, flat = base.get_state_dict(), base.get_state()
    obs, objs = base.get_obs()[0].numpy(), objects()
    for a in _random_actions(env, 20, 4):
        env.step(a)
    env.reset(seed=1001)
    assert not np.allclose(objects(), objs, atol=1e-4)  # another scene, visible in the observation
    base.set_state_dict(state)
    assert np.allclose(base.get_obs()[0].numpy(), obs, atol=1e-5)
    assert np.allclose(objects(), objs, atol=1e-5)
    env.reset(seed=1001)
    base.set_state(flat)
    assert np.allclose(base.get_obs()[0].numpy(), obs, atol=1e-5)


# ----------------------------------------------------------------------------------------------
# gymnasium's env checker, through ManiSkill's CPU gym wrapper
# ----------------------------------------------------------------------------------------------

# check_env's render and close checks rebuild the env from ``env.spec`` (``env.spec.make(...)``).
# The render check makes one env per declared render mode, "human" included, which opens a window
# (impossible on a headless machine); the close check fails on ManiSkill's wrappers (see the last
# test). So the checks below run without those two, on our env and on stock PickCube-v1 alike.
_CHECK = dict(skip_render_check=True, skip_close_check=True)


class _KnownUpstreamFailure(Exception):
    """ManiSkill's own failure, the very one the xfail reason names (any other one fails the test)."""


def test_check_env_passes_on_our_env(envs):
    check_env(envs["can"], **_CHECK)


@pytest.mark.xfail(
    strict=True,
    raises=_KnownUpstreamFailure,
    reason=(
        "known upstream issue, ManiSkill 3.0.1: BaseEnv.reset never seeds gymnasium's env.np_random "
        "(no super().reset(seed=seed)), so check_env's reset-seed check fails on stock PickCube-v1 with "
        "'Expects the random number generator to have been generated given a seed was passed to reset'"
    ),
)
def test_check_env_on_stock_pickcube():
    env = _make("PickCube-v1")
    try:
        check_env(env, **_CHECK)
    except AssertionError as e:
        if "random number generator to have been generated" in str(e):
            raise _KnownUpstreamFailure(str(e)) from e
        raise
    finally:
        env.close()


@pytest.mark.xfail(
    strict=True,
    raises=_KnownUpstreamFailure,
    reason=(
        "known upstream issue, ManiSkill 3.0.1: its TimeLimitWrapper and CPUGymWrapper do not inherit "
        "gymnasium.utils.RecordConstructorArgs, so env.spec.make() (check_env's close check) "
        "fails with 'TimeLimitWrapper wrapper does not inherit from `gymnasium.utils.RecordConstructorArgs`'"
    ),
)
def test_check_env_close_check_rebuilds_from_spec(envs):
    try:
        check_env(envs["can"], skip_render_check=True)
    except ValueError as e:
        if "does not inherit from `gymnasium.utils.RecordConstructorArgs`" in str(e):
            raise _KnownUpstreamFailure(str(e)) from e
        raise
