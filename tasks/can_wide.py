"""Can (wide): the earlier Can distribution, kept as a named variant.

No start bin; the can is sampled over 25 x 22 cm of open table and the target bin moves and turns.
Against ``can`` (``tasks/can.py``, Robomimic's fixed bins) it shows what a moving target costs a
policy. The scene, randomization and success test are those of ``can`` before it became
Robomimic's, and so is the demonstrator (``can``'s, which lifts over the highest wall in the scene).
"""

from __future__ import annotations

import numpy as np

from sphinx_lab.spec import InitialState, Pose, register_task, yaw_quat
from sphinx_lab.tasks import _common as C
from sphinx_lab.tasks import can as cn

CAN_X = (-0.18, 0.07)
"""Range of the can's x position (25 cm)."""
CAN_Y = (-0.26, -0.04)
"""Range of the can's y position (22 cm)."""
BIN_X = (-0.14, 0.06)
"""Range of the bin centre's x position."""
BIN_Y = (0.13, 0.24)
"""Range of the bin centre's y position."""
BIN_YAW = (-0.5, 0.5)
"""Range of the bin's yaw (radians)."""


@register_task
class Task(cn.Task):
    """**Task Description:**
    Pick up a red soda can (a cylinder 6.6 cm across and 12 cm tall) standing on the table and
    place it inside a blue open-top bin (16 x 16 cm inside, 7 cm tall walls). The wide variant of
    ``can``: no start bin, a wider can distribution and a moving, turning bin.

    **Randomizations:**
    - the can's xy position is uniform in x [-0.18, 0.07] x y [-0.26, -0.04] (25 x 22 cm); it stands upright
      (a cylinder's yaw has no visible effect);
    - the bin's centre is uniform in x [-0.14, 0.06] x y [0.13, 0.24] and its yaw in [-0.5, 0.5] rad.

    **Success Conditions:**
    - the can's centre lies inside the bin's inner footprint (in the bin frame, |x|, |y| < 8 cm) and
      below the top of the bin walls, i.e. the can is in the bin.

    **Salient Points:**
    - approach / grasp / lift: a click on the can's side facing the cameras (jittered over +-34 deg
      around it and 5.5 cm in height), where the fingers never cover it;
    - above the bin / release: a click on the top of the bin's far wall (jittered along it), which the
      hovering can never hides from the cameras.
    """

    name = "can_wide"
    demonstrator_version = "1"
    start_bin = False
    bin_default = Pose((0.0, 0.18, 0.0))

    def crop(self):
        return C.CROP_MIN, C.CROP_MAX

    def cameras(self):
        return C.cameras()

    def scene(self):
        import dataclasses

        s = super().scene()
        can = dataclasses.replace(s.bodies[1], pose=Pose((0.0, -0.15, cn.CAN_HALF_HEIGHT)))
        return dataclasses.replace(s, bodies=(s.bodies[0], can, *s.bodies[2:]))

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        can = (C.uniform(rng, *CAN_X), C.uniform(rng, *CAN_Y), cn.CAN_HALF_HEIGHT)
        bin_p = (C.uniform(rng, *BIN_X), C.uniform(rng, *BIN_Y), 0.0)
        bin_q = yaw_quat(C.uniform(rng, *BIN_YAW))
        return InitialState(object_poses={"can": Pose(can), "bin": Pose(bin_p, bin_q)})
