"""Exercise: one step of the linear waypoint controller (notebook 03).

Goal
    Understand how one waypoint becomes ``k`` interpolated dense actions. The controller C of the
    paper moves the commanded end-effector pose towards the waypoint by at most ``delta`` metres
    and ``max_rot`` radians per control step; translation and rotation move in lock-step, so both
    arrive together.

What to implement
    ``linear_step(p, q, target_p, target_q, delta, max_rot) -> (new_p, new_q)``

    * ``p`` (3,) and ``q`` (4,) wxyz: the current commanded pose; ``target_p``, ``target_q``: the
      waypoint.
    * Let ``d = |target_p - p|`` and ``a`` = the rotation angle between ``q`` and ``target_q``
      (``sphinx_lab.geometry.quat_angle``; note q and -q are the same rotation).
    * ``s = max(d / delta, a / max_rot)`` is how many steps the remaining motion needs.
    * If ``s <= 1``: return the target itself.
    * Otherwise move the fraction ``f = 1 / s`` of the way: ``p + f (target_p - p)`` and
      ``slerp(q, target_q, f)`` (``sphinx_lab.geometry.quat_slerp``).

Evaluation criterion
    ``python -m sphinx_lab.exercises check linear_step`` passes: your function matches
    ``sphinx_lab.controller.linear_step`` on random poses and on the edge cases (already at the
    target, within one step, rotation-dominated, q vs -q) to 1e-7 m / 1e-6 in the quaternion.

Expected time: 20 minutes.
"""

import numpy as np

from sphinx_lab.geometry import quat_angle, quat_slerp  # noqa: F401  (you will need these)


def linear_step(p, q, target_p, target_q, delta: float, max_rot: float):
    """Move the pose ``(p, q)`` one step towards ``(target_p, target_q)``; returns ``(p (3,), q (4,))``."""
    p = np.asarray(p, dtype=np.float64)  # (3,)
    q = np.asarray(q, dtype=np.float64)  # (4,) wxyz
    target_p = np.asarray(target_p, dtype=np.float64)  # (3,)
    target_q = np.asarray(target_q, dtype=np.float64)  # (4,)
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. distance d and angle a to the target
    # 2. s = max(d / delta, a / max_rot)
    # 3. s <= 1: return the target; else move the fraction 1 / s in position and rotation
    raise NotImplementedError("YOUR CODE HERE: implement one step of the linear controller")
    # -----------------------------------------------------------------------------------------
