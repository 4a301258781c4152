"""Exercise: turn an external camera about the vertical axis through its target (notebook 11).

Goal
    The paper's viewpoint test moves the external cameras; ``sphinx_lab.perturb`` does it by
    turning each camera's eye about the vertical line through the point it looks at (its
    ``target``), at the same height and the same distance from the target. The camera keeps
    looking at the target, so the scene stays in view, seen from elsewhere. Calibration then gives
    the cloud fusion the moved camera's pose, and the fused cloud lands in the same world frame.

What to implement
    ``orbit_eye(eye, target, azimuth_deg) -> new_eye``

    * ``eye``, ``target``: numpy arrays of shape (3,), world frame, metres (z up);
      ``azimuth_deg``: the turn in degrees, + counter-clockwise seen from above (from +x to +y).
      (``PerturbConfig(camera_azimuth_deg=30)`` picks the sign per camera, so that each one turns
      away from the robot's base; your function takes the signed angle.)
    * Rotate the horizontal part of ``v = eye - target`` by the angle, keep its z, and return
      ``target + v_rotated`` as a float numpy array of shape (3,).

Evaluation criterion
    ``python -m sphinx_lab.exercises check orbit_eye`` passes: your eye matches
    ``sphinx_lab.perturb.orbit_camera`` (azimuth only, no tilt) to 1e-7 m on random cameras and on
    the edge cases (0, 180, 360 and negative angles, a target away from the origin, a target above
    the table).

Expected time: 10 minutes.
"""

import numpy as np


def orbit_eye(eye: np.ndarray, target: np.ndarray, azimuth_deg: float) -> np.ndarray:
    """The eye (3,) turned by ``azimuth_deg`` about the vertical axis through ``target``."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # 1. v = eye - target (the eye seen from the target)
    # 2. turn (v_x, v_y) by the angle in radians with a 2-D rotation; keep v_z
    # 3. return target + the turned v
    raise NotImplementedError("YOUR CODE HERE: turn the eye about the target")
    # -----------------------------------------------------------------------------------------
