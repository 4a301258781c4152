"""The cases of the perturbation exercise check (notebook 11); :mod:`sphinx_lab.exercises.checks`
registers them. The reference is :func:`sphinx_lab.perturb.orbit_camera`, seen through plain
arrays: ``orbit_eye(eye, target, azimuth_deg) -> new eye (3,)``."""

from __future__ import annotations

import math
from typing import Callable, List, Optional

import numpy as np

from sphinx_lab.exercises.cases import _fixed
from sphinx_lab.exercises.core import Case, compare_arrays


def _orbit_eye_reference(orbit_camera: Callable) -> Callable:
    """``orbit_camera`` (a :class:`~sphinx_lab.spec.CameraSpec` in and out, azimuth and elevation)
    as the exercise's contract: an eye and a target in, the turned eye out, no tilt."""
    from sphinx_lab.spec import CameraSpec

    def orbit_eye(eye, target, azimuth_deg):
        cam = CameraSpec("exercise", eye=tuple(float(x) for x in eye), target=tuple(float(x) for x in target))
        return np.asarray(orbit_camera(cam, float(azimuth_deg), 0.0).eye, dtype=np.float64)

    return orbit_eye


def _elevated_eye(rng: np.random.Generator, target: np.ndarray) -> np.ndarray:
    """An eye 0.4-1.2 m from ``target``, 15-75 degrees above it (inside the reference's 5-85 degree
    band, where a pure azimuth turn never clamps the elevation)."""
    r, az, el = rng.uniform(0.4, 1.2), rng.uniform(-math.pi, math.pi), math.radians(rng.uniform(15, 75))
    return target + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _orbit_cases(rng: np.random.Generator) -> List[Case]:
    left_eye, left_target = np.array([0.45, -0.45, 0.55]), np.array([-0.05, 0.0, 0.1])  # like the tasks' cam_left
    cases = [
        Case(
            "target at the origin, +90 degrees: x axis -> y axis",
            _fixed(eye=np.array([1.0, 0.0, 0.5]), target=np.zeros(3), azimuth_deg=90.0),
            hint="+ is counter-clockwise seen from above: (1, 0) turns to (0, 1); the height z stays",
        ),
        Case(
            "0 degrees: the eye does not move",
            _fixed(eye=left_eye, target=left_target, azimuth_deg=0.0),
            hint="a turn by 0 degrees returns the eye unchanged",
        ),
        Case(
            "the target is not the origin: turn about the vertical line through the TARGET",
            _fixed(eye=left_eye, target=left_target, azimuth_deg=30.0),
            hint="rotate v = eye - target about the z axis, then add the target back; the origin plays no part",
        ),
        Case(
            "degrees, not radians (a 30-degree turn)",
            _fixed(eye=np.array([0.8, 0.0, 0.4]), target=np.zeros(3), azimuth_deg=30.0),
            hint="convert azimuth_deg with math.radians (or np.deg2rad) before taking cos and sin",
        ),
        Case(
            "a negative angle turns clockwise",
            _fixed(eye=np.array([0.0, 0.7, 0.3]), target=np.array([0.1, 0.1, 0.0]), azimuth_deg=-45.0),
            hint="x' = x cos(a) - y sin(a), y' = x sin(a) + y cos(a) with a < 0",
        ),
        Case(
            "180 degrees: to the far side of the target, at the same height",
            _fixed(eye=left_eye, target=left_target, azimuth_deg=180.0),
            hint="the horizontal offset from the target flips sign; z and the distance to the target stay",
        ),
        Case(
            "a target above the table: the eye's height is kept, not the height above the target",
            _fixed(eye=np.array([0.3, 0.2, 0.9]), target=np.array([0.0, 0.2, 0.3]), azimuth_deg=60.0),
            hint="only x and y of the eye change; the eye's z is exactly what it was",
        ),
        Case(
            "a whole turn (360 degrees) comes back",
            _fixed(eye=np.array([0.5, -0.2, 0.6]), target=np.array([0.0, 0.0, 0.05]), azimuth_deg=360.0),
        ),
    ]
    for i in range(6):
        target = rng.uniform(-0.2, 0.2, 3) * np.array([1.0, 1.0, 0.5])
        eye = _elevated_eye(rng, target)
        az = float(rng.uniform(-120, 120))
        cases.append(Case(f"random {i} ({az:+.0f} degrees)", _fixed(eye=eye, target=target, azimuth_deg=az)))
    return cases


def _orbit_compare(expected, actual, inputs) -> Optional[str]:
    problem = compare_arrays(expected, actual, atol=1e-7, rtol=1e-7, what="the new eye")
    if problem is None:
        return None
    a = np.asarray(actual, dtype=float) if np.shape(actual) == (3,) else None
    if a is not None and np.all(np.isfinite(a)):
        t, e = np.asarray(inputs["target"], float), np.asarray(inputs["eye"], float)
        if abs(a[2] - e[2]) > 1e-7:
            problem += f"; its height changed ({e[2]:.4f} -> {a[2]:.4f} m): a turn about the vertical axis keeps z"
        elif abs(np.linalg.norm(a - t) - np.linalg.norm(e - t)) > 1e-7:
            problem += "; its distance to the target changed: turn about the target, not about the origin"
    return problem
