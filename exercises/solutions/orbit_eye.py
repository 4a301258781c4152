"""Solution of the ``orbit_eye`` exercise (see ``exercises/orbit_eye.py``)."""

import math

import numpy as np


def orbit_eye(eye: np.ndarray, target: np.ndarray, azimuth_deg: float) -> np.ndarray:
    """The eye (3,) turned by ``azimuth_deg`` about the vertical axis through ``target``."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    v = eye - target  # (3,)
    a = math.radians(azimuth_deg)
    c, s = math.cos(a), math.sin(a)
    turned = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])  # about z: height kept
    return target + turned
