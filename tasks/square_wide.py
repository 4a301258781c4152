"""Square (wide): the earlier Square distribution and tighter nut, kept as a named variant.

It samples the nut over 22 x 22 cm (about 80 times Robomimic's strip), moves and turns the peg, and
uses a smaller nut with 4 mm of clearance a side. Against ``square`` (``tasks/square.py``,
Robomimic's distribution and geometry) it shows what distribution width and clearance cost a
policy. The scene, randomization and success test are those of ``square`` before it became
Robomimic's; the demonstrator is ``square``'s (with this variant's ranges it makes the same choices
as before: the handle is taken with the tool along the nut's yaw and turned by less than 45 deg).
"""

from __future__ import annotations

import numpy as np

from sphinx_lab.spec import InitialState, Pose, register_task, yaw_quat
from sphinx_lab.tasks import _common as C
from sphinx_lab.tasks import square as sq

TIGHT = sq.NutPegGeometry(
    peg_half=0.015,
    peg_height=0.10,
    base_height=0.01,
    chamfer=0.004,
    hole_half=0.015 + 0.008 / 2,
    ring_wall=0.012,
    nut_half_thick=0.006,
    handle_center=-(0.019 + 0.012 + 0.07 / 2),
    handle_half_len=0.035,
    handle_half_w=0.01,
)
"""A 3 cm square peg 10 cm tall on a 1 cm base plate (4 mm chamfer), a nut with a 3.8 cm hole
(8 mm clearance in total, 4 mm a side), a 6.2 cm ring 1.2 cm thick and a 7 x 2 cm handle."""

PEG_HALF = TIGHT.peg_half
PEG_HEIGHT = TIGHT.peg_height
BASE_HEIGHT = TIGHT.base_height
CHAMFER = TIGHT.chamfer
CLEARANCE = TIGHT.clearance
HOLE_HALF = TIGHT.hole_half
RING_WALL = TIGHT.ring_wall
NUT_HALF_THICK = TIGHT.nut_half_thick
HANDLE_LEN = 2 * TIGHT.handle_half_len
HANDLE_HALF_W = TIGHT.handle_half_w
HANDLE_CENTER = TIGHT.handle_center

NUT_X = (-0.10, 0.12)
"""Range of the nut ring centre's x position (22 cm)."""
NUT_Y = (-0.24, -0.02)
"""Range of the nut ring centre's y position (22 cm)."""
NUT_YAW = (-0.7, 0.7)
"""Range of the nut's yaw (radians); yaw 0 points the handle at the robot."""
PEG_X = (-0.08, 0.08)
"""Range of the peg's x position."""
PEG_Y = (0.12, 0.22)
"""Range of the peg's y position."""
PEG_YAW = (-0.4, 0.4)
"""Range of the peg's yaw (radians)."""


@register_task
class Task(sq.Task):
    """**Task Description:**
    Pick up a square nut (a 6.2 cm ring with a 3.8 cm square hole and a 7 cm handle) by its
    handle and place it over a 3 cm square peg. The clearance between hole and peg is 8 mm in
    total (4 mm a side; the peg's top edges have a 4 mm chamfer), so the placement has to be precise
    in position and in yaw. The wide variant of ``square``: a distribution about 80 times the area of
    Robomimic's, a moving peg and a tighter nut.

    **Randomizations:**
    - the nut's ring centre is uniform in x [-0.10, 0.12] x y [-0.24, -0.02] (22 x 22 cm) and its
      yaw in [-0.7, 0.7] rad (the handle always points roughly at the robot);
    - the peg is uniform in x [-0.08, 0.08] x y [0.12, 0.22] with yaw in [-0.4, 0.4] rad.

    **Success Conditions:**
    - the nut's centre is within 1 cm (xy) of the peg's axis and lower than 3 cm above the table,
      i.e. the nut has slid down around the peg.

    **Salient Points:**
    - approach / grasp / lift: a click on the handle's top face between the grasp and the ring (jittered
      along and across the handle);
    - above the peg / retreat: a click on the peg's top face; lower and release: a click on the peg's
      side facing the cameras, 2-5 cm below its top (the hovering nut hides the top face).
    """

    name = "square_wide"
    demonstrator_version = "1"
    geometry = TIGHT
    grasp_jitter = 0.012
    success_xy = 0.01
    success_z = 0.03
    success_metric = "disc"
    reach_weight = 0.0
    peg_default = Pose((0.0, 0.17, 0.0))
    nut_default = Pose((0.0, -0.12, NUT_HALF_THICK))

    def crop(self):
        return C.CROP_MIN, C.CROP_MAX

    def cameras(self):
        return C.cameras()

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        nut = Pose((C.uniform(rng, *NUT_X), C.uniform(rng, *NUT_Y), NUT_HALF_THICK), yaw_quat(C.uniform(rng, *NUT_YAW)))
        peg = Pose((C.uniform(rng, *PEG_X), C.uniform(rng, *PEG_Y), 0.0), yaw_quat(C.uniform(rng, *PEG_YAW)))
        return InitialState(object_poses={"nut": nut, "peg": peg})
