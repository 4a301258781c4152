"""Can: pick a soda can and place it in a bin (the analogue of Robomimic *Can*)."""
from __future__ import annotations

from typing import List

import numpy as np

from sphinx_lab.spec import (Body, Box, Cylinder, InitialState, Pose, Scene, Segment, SimState, TaskSpec,
                             WaypointSegment, register_task, yaw_quat)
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
    Pick up a red soda can (a cylinder 6.6 cm across and 12 cm tall) standing on the table and
    place it inside a blue open-top bin (16 x 16 cm inside, 7 cm tall walls).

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

    name = "can"
    max_steps = 200
    demonstrator_version = "1"

    def scene(self) -> Scene:
        can = Body(
            "can",
            (Cylinder(CAN_RADIUS, CAN_HALF_HEIGHT, Pose(), color=(0.85, 0.12, 0.1, 1.0)),),
            kind="dynamic", mass=CAN_MASS, friction=CAN_FRICTION,
            pose=Pose((0.0, -0.15, CAN_HALF_HEIGHT)),
        )
        bin_ = Body("bin", _bin_shapes(), kind="kinematic", friction=0.8, pose=Pose((0.0, 0.18, 0.0)))
        return Scene(bodies=(C.table_body(), can, bin_), cameras=C.cameras(), crop_min=C.CROP_MIN, crop_max=C.CROP_MAX)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        can = (C.uniform(rng, *CAN_X), C.uniform(rng, *CAN_Y), CAN_HALF_HEIGHT)
        bin_p = (C.uniform(rng, *BIN_X), C.uniform(rng, *BIN_Y), 0.0)
        bin_q = yaw_quat(C.uniform(rng, *BIN_YAW))
        return InitialState(object_poses={"can": Pose(can), "bin": Pose(bin_p, bin_q)})

    def success(self, state: SimState) -> bool:
        can = state.object_poses["can"]
        b = state.object_poses["bin"]
        local = b.matrix()[:3, :3].T @ (can.pa - b.pa)  # can centre in the bin frame (3,)
        return bool(abs(local[0]) < BIN_INNER_HALF and abs(local[1]) < BIN_INNER_HALF and 0.0 < local[2] < BIN_HEIGHT)

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Five waypoints: approach above the can, grasp, lift, above the bin, lower and release."""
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
        lift_z = BIN_HEIGHT + 2 * CAN_HALF_HEIGHT - grip_depth + rng.uniform(0.04, 0.08)
        bin_xy = b.pa[:2]
        # the click on the bin: the top of its far (+x) wall, which stays in view while the can hovers
        click_bin = b.transform_point([BIN_INNER_HALF + BIN_WALL / 2, rng.uniform(-0.7, 0.7) * BIN_INNER_HALF, BIN_HEIGHT])
        above_xy = bin_xy + rng.normal(0, 0.008, 2)
        place_z = BIN_FLOOR + 2 * CAN_HALF_HEIGHT - grip_depth + rng.uniform(0.015, 0.03)
        yaw2 = yaw + rng.uniform(-0.3, 0.3)
        return [
            WaypointSegment(C.grasp_pose([*g_xy, approach_z], yaw), 1.0, tuple(click_can), "approach"),
            WaypointSegment(C.grasp_pose([*g_xy, grasp_z], yaw), 0.0, tuple(click_can), "grasp"),
            WaypointSegment(C.grasp_pose([*g_xy, lift_z], yaw), 0.0, tuple(click_can), "lift"),
            WaypointSegment(C.grasp_pose([*above_xy, lift_z], yaw2), 0.0, tuple(click_bin), "above_bin"),
            WaypointSegment(C.grasp_pose([*above_xy, place_z], yaw2), 1.0, tuple(click_bin), "release"),
        ]
