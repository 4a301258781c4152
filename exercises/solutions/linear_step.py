"""Solution: one step of the linear waypoint controller (see ``exercises/linear_step.py``)."""

import numpy as np

from sphinx_lab.geometry import quat_angle, quat_slerp


def linear_step(p, q, target_p, target_q, delta: float, max_rot: float):
    """Move the pose ``(p, q)`` one step towards ``(target_p, target_q)``; returns ``(p (3,), q (4,))``."""
    p = np.asarray(p, dtype=np.float64)  # (3,)
    q = np.asarray(q, dtype=np.float64)  # (4,) wxyz
    target_p = np.asarray(target_p, dtype=np.float64)  # (3,)
    target_q = np.asarray(target_q, dtype=np.float64)  # (4,)
    d = float(np.linalg.norm(target_p - p))  # metres to go
    a = float(quat_angle(q, target_q))  # radians to go (sign-agnostic)
    s = max(d / delta, a / max_rot)  # steps the remaining motion needs
    if s <= 1.0:
        return target_p.copy(), target_q.copy()
    f = 1.0 / s  # lock-step fraction: translation and rotation arrive together
    return p + f * (target_p - p), quat_slerp(q, target_q, f)
