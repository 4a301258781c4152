"""The ``orbit_eye`` exercise (notebook 11): wrong solutions fail its check, the solution turns the
cameras as ``sphinx_lab.perturb`` does in a perturbed scene."""

from __future__ import annotations

import numpy as np
import pytest

from sphinx_lab.exercises import EXERCISES, ExerciseCheckError, check, load


def _need_reference(name):
    """The library reference imports (an import error fails the test, never skips it)."""
    EXERCISES[name].reference()


# ----------------------------------------------------------------------------------------------
# orbit_eye
# ----------------------------------------------------------------------------------------------


def _rot_z(v, deg):
    a = np.radians(deg)
    return np.array([np.cos(a) * v[0] - np.sin(a) * v[1], np.sin(a) * v[0] + np.cos(a) * v[1], v[2]])


ORBIT_WRONG = {
    "about the origin": lambda eye, target, azimuth_deg: _rot_z(np.asarray(eye, float), azimuth_deg),
    "radians": lambda eye, target, azimuth_deg: target + _rot_z(eye - target, np.degrees(azimuth_deg)),
    "clockwise": lambda eye, target, azimuth_deg: target + _rot_z(eye - target, -azimuth_deg),
    "offset only": lambda eye, target, azimuth_deg: _rot_z(eye - target, azimuth_deg),
    "height above the target lost": lambda eye, target, azimuth_deg: _rot_z(eye - target, azimuth_deg) + target * [1, 1, 0],
}


@pytest.mark.parametrize("seed", range(3))
@pytest.mark.parametrize("wrong", list(ORBIT_WRONG))
def test_orbit_eye_catches_wrong(wrong, seed):
    _need_reference("orbit_eye")
    with pytest.raises(ExerciseCheckError, match="expected:"):
        check("orbit_eye", ORBIT_WRONG[wrong], seed=seed, verbose=False)


def test_orbit_eye_solution_by_hand_and_in_the_perturbed_scene():
    from sphinx_lab import tasks
    from sphinx_lab.perturb import PerturbConfig, perturb

    f = load("orbit_eye", solution=True)
    assert np.allclose(f(np.array([1.0, 0, 0.5]), np.zeros(3), 90.0), [0.0, 1.0, 0.5])
    assert np.allclose(f(np.array([1.0, 1, 2]), np.array([0.0, 1, 1]), 180.0), [-1.0, 1.0, 2.0])
    cams = [c for c in tasks.get("can").scene().cameras if c.mount == "world"]
    moved = perturb(tasks.get("can"), PerturbConfig(camera_azimuth_deg=30)).scene().cameras
    for c, m in zip(cams, [c for c in moved if c.mount == "world"]):  # each camera turns +-30 degrees (away from the robot)
        assert min(np.abs(f(np.array(c.eye), np.array(c.target), s * 30.0) - m.eye).max() for s in (1, -1)) < 1e-9
