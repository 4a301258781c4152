"""Can: pick a soda can out of a start bin and place it in a fixed target bin (Robomimic *Can*,
robosuite's ``PickPlaceCan``), with Robomimic's task distribution: both bins fixed, the can uniform
inside the start bin.

**Frame mapping (robosuite -> ours).** robosuite's bins arena puts the Panda's base at
(-0.5, -0.1) (``base_xpos_offset["bins"]``), the start bin ``bin1`` at (0.1, -0.25) and the target
bin ``bin2`` at (0.1, 0.28). Our base is at :data:`sphinx_lab.spec.ROBOT_BASE_POS` (-0.615, 0), and
positions are kept *relative to the base*:

    ours (x, y) = robosuite (x, y) + (-0.115, +0.10),

heights relative to the bins' floor (our table top, z = 0). The start bin is robosuite's ``bin1``
(40 x 50 cm outside, 38 x 48 cm inside, walls 2 cm thick standing 8 cm above its floor, which here is
the table) at (-0.015, -0.15); the can is uniform where robosuite's sampler puts it, within
+-0.145 x +-0.195 m of the bin's centre less the can's radius. robosuite's target, the can's quarter
of ``bin2`` (its centre 0.70 m ahead and 0.50 m left of the base), is beyond the reach of our Panda,
whose base stands on the table plane rather than on robosuite's mount; the target bin is therefore
our 16 cm bin, fixed right beside the start bin at (-0.015, 0.21), the same 0.60 m ahead of the base
as robosuite's bins (1.2 cm between the two bins' walls; robosuite's are 1 cm apart).
``can_wide`` (``tasks/can_wide.py``) keeps the earlier distribution (no start bin, a moving bin).
"""

from __future__ import annotations

from typing import List

import numpy as np

from sphinx_lab.spec import (
    ROBOT_BASE_POS,
    Body,
    Box,
    Cylinder,
    InitialState,
    Pose,
    Scene,
    Segment,
    SimState,
    TaskSpec,
    WaypointSegment,
    register_task,
)
from sphinx_lab.tasks import _common as C

CAN_RADIUS = 0.033
"""Can radius (6.6 cm across, as a soda can)."""
CAN_HALF_HEIGHT = 0.06
"""Half of the can's 12 cm height."""
CAN_MASS = 0.12
CAN_FRICTION = 1.0

BIN_INNER_HALF = 0.08
"""Half the bin's inner side: a 16 x 16 cm opening."""
BIN_WALL = 0.008
"""Wall thickness."""
BIN_HEIGHT = 0.07
"""Wall height above the table (the floor is included)."""
BIN_FLOOR = 0.008
"""Floor thickness."""

ROBOSUITE_BASE_XY = (-0.5, -0.1)
"""robosuite's Panda base in its bins arena (``base_xpos_offset["bins"]``)."""
TO_WORLD = (ROBOT_BASE_POS[0] - ROBOSUITE_BASE_XY[0], ROBOT_BASE_POS[1] - ROBOSUITE_BASE_XY[1])
"""Add this to a robosuite bins-arena xy to get our world xy (-0.115, +0.10): the base is the common origin."""
START_BIN_XY = (0.1 + TO_WORLD[0], -0.25 + TO_WORLD[1])
"""The start bin's centre: robosuite's ``bin1`` at (0.1, -0.25) -> (-0.015, -0.15)."""
START_BIN_INNER_HALF = (0.19, 0.24)
"""Half the start bin's inside (robosuite's bin1: walls at +-0.2 / +-0.25, 1 cm half-thick)."""
START_BIN_WALL = 0.02
"""The start bin's wall thickness."""
START_BIN_HEIGHT = 0.08
"""robosuite's bin1 walls stand this high above its floor."""
START_BIN_FLOOR = 0.005
"""The start bin's floor: a 5 mm tray on the table (below the crop box, so it takes no points)."""
START_BIN_WALLS = False
"""Whether the start bin has its walls. Off: with them, its 8 cm walls took 77 of the policy's 256
points a step (an exploratory 2-episode ``benchmarks/bench_points.py`` run), three times the can's share; the can is then
sampled inside a floor-only tray, and the lift still clears the target bin's walls."""
CAN_SAMPLER_HALF = (0.39 / 2 - 0.05, 0.49 / 2 - 0.05)
"""robosuite's can sampler around bin1's centre: +-(bin size / 2 - 0.05), bin size 0.39 x 0.49."""
CAN_X = (START_BIN_XY[0] - CAN_SAMPLER_HALF[0] + CAN_RADIUS, START_BIN_XY[0] + CAN_SAMPLER_HALF[0] - CAN_RADIUS)
"""Range of the can's x: robosuite's sampler less the can's radius
(``ensure_object_boundary_in_range``): [-0.127, 0.097] (22.4 cm)."""
CAN_Y = (START_BIN_XY[1] - CAN_SAMPLER_HALF[1] + CAN_RADIUS, START_BIN_XY[1] + CAN_SAMPLER_HALF[1] - CAN_RADIUS)
"""Range of the can's y: [-0.312, 0.012] (32.4 cm)."""
BIN_XY = (START_BIN_XY[0], 0.21)
"""The fixed target bin's centre (yaw 0), beside the start bin (see the module docstring)."""


def start_bin_shapes():
    """The start bin: robosuite's bin1 floor (40 x 50 cm) as a 5 mm tray, and optionally its walls
    (2 cm thick, standing :data:`START_BIN_HEIGHT` above the floor)."""
    (hx, hy), t, H, f = START_BIN_INNER_HALF, START_BIN_WALL, START_BIN_HEIGHT, START_BIN_FLOOR
    col = (0.62, 0.5, 0.36, 1.0)
    floor = (Box((hx + t, hy + t, f / 2), Pose((0, 0, f / 2)), col),)
    if not START_BIN_WALLS:
        return floor
    return floor + (
        Box((t / 2, hy + t, H / 2), Pose((hx + t / 2, 0, H / 2)), col),  # +x wall
        Box((t / 2, hy + t, H / 2), Pose((-hx - t / 2, 0, H / 2)), col),  # -x wall
        Box((hx, t / 2, H / 2), Pose((0, hy + t / 2, H / 2)), col),  # +y wall (between the bins)
        Box((hx, t / 2, H / 2), Pose((0, -hy - t / 2, H / 2)), col),  # -y wall
    )


def _bin_shapes():
    h, t, H, f = BIN_INNER_HALF, BIN_WALL, BIN_HEIGHT, BIN_FLOOR
    col = (0.25, 0.45, 0.75, 1.0)
    wall_h = (H - f) / 2
    zc = f + wall_h
    return (
        Box((h + t, h + t, f / 2), Pose((0, 0, f / 2)), col),  # floor
        Box((t / 2, h + t, wall_h), Pose((h + t / 2, 0, zc)), col),  # +x wall
        Box((t / 2, h + t, wall_h), Pose((-h - t / 2, 0, zc)), col),  # -x wall
        Box((h, t / 2, wall_h), Pose((0, h + t / 2, zc)), col),  # +y wall
        Box((h, t / 2, wall_h), Pose((0, -h - t / 2, zc)), col),  # -y wall
    )


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Pick up a red soda can (a cylinder 6.6 cm across and 12 cm tall) standing in a wooden start bin
    (38 x 48 cm inside, 8 cm walls) and place it inside a blue open-top target bin (16 x 16 cm
    inside, 7 cm tall walls) right beside it: Robomimic's *Can* (robosuite's ``PickPlaceCan``).

    **Randomizations:**
    - the can's xy position is uniform inside the start bin where robosuite samples it:
      x [-0.127, 0.097] x y [-0.312, 0.012] (22.4 x 32.4 cm); it stands upright (a cylinder's yaw
      has no visible effect);
    - both bins are fixed: the start bin at (-0.015, -0.15) (robosuite's ``bin1``, mapped by the
      robot base), the target bin at (-0.015, 0.21), yaw 0.

    **Success Conditions:**
    - the can's centre lies inside the target bin's inner footprint (in the bin frame, |x|, |y| < 8 cm)
      and below the top of the bin walls, i.e. the can is in the bin.

    **Salient Points:**
    - approach / grasp / lift: a click on the can's side facing the cameras (jittered over +-34 deg
      around it and 5.5 cm in height), where the fingers never cover it;
    - above the bin / release: a click on the top of the bin's far wall (jittered along it), which the
      hovering can never hides from the cameras.
    """

    name = "can"
    max_steps = 200
    demonstrator_version = "2"
    start_bin = True
    """Whether the scene has robosuite's start bin around the can."""
    bin_default = Pose((BIN_XY[0], BIN_XY[1], 0.0))

    def crop(self):
        """The workspace crop box (see docs/tasks.md): the start bin's inside and the target bin, the
        table and the start bin's outer walls cut away, and the arm above the hand."""
        return (-0.20, -0.385, 0.012), (0.17, 0.31, 0.28)

    def scene(self) -> Scene:
        can = Body(
            "can",
            (Cylinder(CAN_RADIUS, CAN_HALF_HEIGHT, Pose(), color=(0.85, 0.12, 0.1, 1.0)),),
            kind="dynamic",
            mass=CAN_MASS,
            friction=CAN_FRICTION,
            pose=Pose((float(np.mean(CAN_X)), float(np.mean(CAN_Y)), CAN_HALF_HEIGHT + START_BIN_FLOOR)),
        )
        bin_ = Body("bin", _bin_shapes(), kind="kinematic", friction=0.8, pose=self.bin_default)
        bodies = [C.table_body(), can, bin_]
        if self.start_bin:
            bodies.append(
                Body(
                    "start_bin",
                    start_bin_shapes(),
                    kind="static",
                    friction=0.8,
                    pose=Pose((START_BIN_XY[0], START_BIN_XY[1], 0.0)),
                )
            )
        lo, hi = self.crop()
        return Scene(bodies=tuple(bodies), cameras=self.cameras(), crop_min=lo, crop_max=hi)

    def cameras(self):
        """The standard cameras at 192 px (the tight crop keeps fewer pixels; see ``square``)."""
        return C.cameras(size=192)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        z = CAN_HALF_HEIGHT + (START_BIN_FLOOR if self.start_bin else 0.0)
        can = (C.uniform(rng, *CAN_X), C.uniform(rng, *CAN_Y), z)
        return InitialState(object_poses={"can": Pose(can), "bin": self.bin_default})

    def success(self, state: SimState) -> bool:
        can = state.object_poses["can"]
        b = state.object_poses["bin"]
        local = b.matrix()[:3, :3].T @ (can.pa - b.pa)  # can centre in the bin frame (3,)
        return bool(abs(local[0]) < BIN_INNER_HALF and abs(local[1]) < BIN_INNER_HALF and 0.0 < local[2] < BIN_HEIGHT)

    def wall_clearance(self) -> float:
        """The highest wall the held can must pass over."""
        return max(BIN_HEIGHT, START_BIN_HEIGHT) if self.start_bin and START_BIN_WALLS else BIN_HEIGHT

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Five waypoints: approach above the can, grasp, lift (over the walls), above the bin, lower and release."""
        can = state.object_poses["can"].pa
        b = state.object_poses["bin"]
        top = can[2] + CAN_HALF_HEIGHT
        # the click on the can: its side facing the cameras (world +x), which the fingers never cover
        a = rng.uniform(-0.6, 0.6)
        click_can = can + np.array([CAN_RADIUS * np.cos(a), CAN_RADIUS * np.sin(a), rng.uniform(-0.035, 0.02)])
        yaw = rng.uniform(-0.6, 0.6)  # any yaw grips a cylinder; people vary it
        grip_depth = rng.uniform(0.02, 0.032)  # TCP below the can's top (the hand touches it at ~0.045)
        g_xy = can[:2] + rng.uniform(-0.004, 0.004, 2)  # grasp-pose jitter (7 mm finger clearance a side)
        approach_z = top + rng.uniform(0.04, 0.09)
        grasp_z = top - grip_depth
        lift_z = self.wall_clearance() + 2 * CAN_HALF_HEIGHT - grip_depth + rng.uniform(0.04, 0.08)
        bin_xy = b.pa[:2]
        # the click on the bin: the top of its far (+x) wall, which stays in view while the can hovers
        click_bin = b.transform_point([BIN_INNER_HALF + BIN_WALL / 2, rng.uniform(-0.7, 0.7) * BIN_INNER_HALF, BIN_HEIGHT])
        above_xy = bin_xy + rng.normal(0, 0.008, 2)
        place_z = BIN_FLOOR + 2 * CAN_HALF_HEIGHT - grip_depth + rng.uniform(0.015, 0.03)
        yaw2 = yaw + rng.uniform(-0.3, 0.3)
        return [
            *C.pick(g_xy, yaw, approach_z, grasp_z, lift_z, click_can),
            WaypointSegment(C.grasp_pose([*above_xy, lift_z], yaw2), 0.0, tuple(click_bin), "above_bin"),
            WaypointSegment(C.grasp_pose([*above_xy, place_z], yaw2), 1.0, tuple(click_bin), "release"),
        ]
