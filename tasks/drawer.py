"""Drawer: pull a cabinet drawer open by its vertical handle (the paper's real *Drawer* task)."""

from __future__ import annotations

from typing import List

import numpy as np

from sphinx_lab.geometry import matrix_to_quat
from sphinx_lab.spec import (
    Box,
    InitialState,
    Pose,
    PrismaticArticulation,
    Scene,
    Segment,
    SimState,
    TaskSpec,
    WaypointSegment,
    register_task,
    yaw_quat,
)
from sphinx_lab.tasks import _common as C

CAB_HALF = (0.12, 0.15, 0.08)
"""Half extents of the cabinet's outer box (24 cm deep along x, 30 cm wide, 16 cm tall)."""
WALL = 0.01
"""Wall thickness of the cabinet and of the drawer."""
PEDESTAL_DEPTH = 0.3
"""The pedestal under the cabinet reaches this far down (into the table, so it shows at any height)."""
DRAWER_LIMIT = 0.2
"""Travel of the drawer joint (metres): 0 closed, 0.2 fully open."""
OPEN_DISTANCE = 0.12
"""Success: the drawer is pulled out by more than this (metres)."""
HANDLE_HALF = (0.008, 0.008, 0.045)
"""Half extents of the vertical handle bar (1.6 cm thick, 9 cm tall)."""
HANDLE_STANDOFF = 0.04
"""Gap between the drawer's front panel and the handle bar's centre line."""

CAB_X = (0.19, 0.33)
"""Range of the cabinet centre's x position (its front face is 12 cm nearer the robot)."""
CAB_Y = (-0.12, 0.12)
"""Range of the cabinet centre's y position."""
CAB_YAW = (-0.3, 0.3)
"""Range of the cabinet's yaw (radians); yaw 0 faces the robot."""
CAB_LIFT = (0.06, 0.14)
"""Range of the height of the cabinet's bottom above the table ("raised ~10 cm")."""
CROP_MIN = (-0.30, -0.30, 0.004)
"""The drawer's crop box, lower corner: the pulled drawer and the hand's path."""
CROP_MAX = (0.20, 0.30, 0.31)
"""Upper corner: the handle (x <= 0.19, z <= 0.27 at any cabinet pose) and the front panel's top
(z <= 0.30, the release click) stay inside; the cabinet's far half and the arm above the hand are
cut away."""


def _front_x() -> float:
    return -CAB_HALF[0]


def handle_local() -> np.ndarray:
    """Centre of the handle bar in the cabinet frame with the drawer closed (3,)."""
    return np.array([_front_x() - HANDLE_STANDOFF, 0.0, 0.0])


def _base_shapes():
    hx, hy, hz = CAB_HALF
    t = WALL
    col = (0.55, 0.4, 0.3, 1.0)
    return (
        Box((hx, hy, t / 2), Pose((0, 0, hz - t / 2)), col),  # top
        Box((hx, hy, t / 2), Pose((0, 0, -hz + t / 2)), col),  # bottom
        Box((hx, t / 2, hz - t), Pose((0, hy - t / 2, 0)), col),  # +y side
        Box((hx, t / 2, hz - t), Pose((0, -hy + t / 2, 0)), col),  # -y side
        Box((t / 2, hy - t, hz - t), Pose((hx - t / 2, 0, 0)), col),  # back
        Box((0.08, 0.08, PEDESTAL_DEPTH / 2), Pose((0.02, 0, -hz - PEDESTAL_DEPTH / 2)), (0.3, 0.3, 0.32, 1.0)),  # pedestal
    )


def _drawer_shapes():
    hx, hy, hz = CAB_HALF
    t = WALL
    g = 0.004  # gap to the cabinet walls
    dx = hx - t - g  # drawer box half depth
    dy = hy - t - g
    dz = hz - t - g
    col = (0.8, 0.7, 0.55, 1.0)
    inner_h = dz - 0.02
    return (
        Box((t / 2, hy - 0.002, hz - 0.002), Pose((-hx - t / 2, 0, 0)), (0.85, 0.75, 0.6, 1.0)),  # front panel
        Box((dx - t, dy, t / 2), Pose((-t, 0, -dz + t / 2)), col),  # drawer bottom
        Box((dx - t, t / 2, inner_h / 2), Pose((-t, dy - t / 2, -dz + inner_h / 2)), col),  # drawer sides
        Box((dx - t, t / 2, inner_h / 2), Pose((-t, -dy + t / 2, -dz + inner_h / 2)), col),
        Box((t / 2, dy, inner_h / 2), Pose((dx - 1.5 * t, 0, -dz + inner_h / 2)), col),  # drawer back
        Box(HANDLE_HALF, Pose(tuple(handle_local())), (0.15, 0.15, 0.17, 1.0)),  # vertical bar
        Box((HANDLE_STANDOFF / 2, 0.006, 0.006), Pose((-hx - HANDLE_STANDOFF / 2, 0, 0.03)), (0.15, 0.15, 0.17, 1.0)),
        Box((HANDLE_STANDOFF / 2, 0.006, 0.006), Pose((-hx - HANDLE_STANDOFF / 2, 0, -0.03)), (0.15, 0.15, 0.17, 1.0)),
    )


def bar_grasp_quat(yaw: float, pitch: float) -> np.ndarray:
    """TCP orientation for grasping a vertical bar from the front: tool z points along world
    ``yaw`` (into the cabinet), tilted down by ``pitch``; the fingers close horizontally (tool y),
    so the bar lies in the finger pads' plane. ``pitch = pi/2`` is the top-down home orientation.

    A Panda cannot point its hand straight ahead this close to its base without hitting joint
    limits (joint 6 would need > 3.75 rad), so the demonstrator tilts the tool 35-50 deg down.
    The hand still *moves* horizontally."""
    c, s = np.cos(pitch), np.sin(pitch)
    z = np.array([c * np.cos(yaw), c * np.sin(yaw), -s])
    x = np.array([s * np.cos(yaw), s * np.sin(yaw), c])
    y = np.cross(z, x)
    return matrix_to_quat(np.stack([x, y, z], axis=1))


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Open a drawer: grasp the vertical handle bar on the drawer's front panel with a horizontal
    approach and pull the drawer out of its cabinet (a fixed base with one prismatic joint).

    **Randomizations:**
    - the cabinet's centre is uniform in x [0.19, 0.33] x y [-0.12, 0.12] (14 x 24 cm) and its yaw in
      [-0.3, 0.3] rad (it always faces the robot roughly);
    - the cabinet stands on a pedestal whose height puts its bottom 6 to 14 cm above the table;
    - the drawer starts closed.

    **Success Conditions:**
    - the drawer joint is open by more than 12 cm (of 20 cm travel).

    **Salient Points:**
    - approach / grasp / pull: a click on the handle bar's robot-facing surface, on its lower part
      (2.6-4 cm below its centre, jittered), which stays in view while the fingers hold the upper part;
    - release / back off: a click on the top of the drawer's front panel, 6-12 cm beside the handle (the
      hand hides the handle once the drawer is out), where the drawer now is.
    """

    name = "drawer"
    max_steps = 200
    demonstrator_version = "1"

    def scene(self) -> Scene:
        cab = PrismaticArticulation(
            name="cabinet",
            base_shapes=_base_shapes(),
            link_shapes=_drawer_shapes(),
            axis=(-1.0, 0.0, 0.0),
            limit=DRAWER_LIMIT,
            link_mass=0.6,
            joint_friction=0.05,
            damping=2.0,
            friction=1.0,
            pose=Pose((0.2, 0.0, 0.1 + CAB_HALF[2])),
            joint_name="drawer",
        )
        # the cabinet faces -x, so the cameras sit on the robot's side of the workspace
        cams = C.cameras(eye=(-0.2, 0.6, 0.62), target=(0.1, 0.0, 0.12))
        # the crop (docs/tasks.md): the cabinet's back half and top beyond the handle's reach are cut away
        return Scene(bodies=(C.table_body(),), articulations=(cab,), cameras=cams, crop_min=CROP_MIN, crop_max=CROP_MAX)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        p = (C.uniform(rng, *CAB_X), C.uniform(rng, *CAB_Y), C.uniform(rng, *CAB_LIFT) + CAB_HALF[2])
        return InitialState(
            object_poses={},
            joint_positions={"drawer": 0.0},
            articulation_poses={"cabinet": Pose(p, yaw_quat(C.uniform(rng, *CAB_YAW)))},
        )

    def success(self, state: SimState) -> bool:
        return bool(state.joint_positions["drawer"] > OPEN_DISTANCE)

    def handle_world(self, state: SimState) -> np.ndarray:
        """Centre of the handle bar in the world for the state's drawer opening (3,)."""
        cab = state.articulation_poses["cabinet"]
        q = state.joint_positions.get("drawer", 0.0)
        return cab.transform_point(handle_local() + np.array([-q, 0.0, 0.0]))

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Five waypoints: in front of the handle, grasp, pull, release, back off."""
        cab = state.articulation_poses["cabinet"]
        yaw = C.yaw_of(cab.q)
        R = cab.matrix()[:3, :3]
        out = R @ np.array([-1.0, 0.0, 0.0])  # pull direction (away from the cabinet) (3,)
        h = self.handle_world(state)

        def click(shift: float) -> tuple:
            """A point on the bar's robot-facing side, on its lower part (the fingers take the upper
            part, so it stays in view while held), moved ``shift`` along the pull."""
            local = handle_local() + np.array([-HANDLE_HALF[0], rng.uniform(-0.006, 0.006), rng.uniform(-0.04, -0.026)])
            return tuple(cab.transform_point(local) + shift * out)

        def click_panel(opening: float) -> tuple:
            """A point on the top face of the drawer's front panel, 6-12 cm to one side of the
            handle (the hand hides the handle itself once it has pulled), drawer open by ``opening``."""
            side = rng.choice([-1.0, 1.0]) * rng.uniform(0.06, 0.12)
            local = np.array([-CAB_HALF[0] - WALL / 2 - opening, side, CAB_HALF[2] - 0.002])
            return tuple(cab.transform_point(local))

        g_yaw = yaw + rng.normal(0, 0.04)
        q = bar_grasp_quat(g_yaw, rng.uniform(np.deg2rad(50), np.deg2rad(62)))
        grasp = h + out * rng.uniform(0.0, 0.006) + np.array([0, 0, rng.uniform(0.0, 0.015)])  # upper half of the bar
        pre = grasp + out * rng.uniform(0.08, 0.12)
        pull_d = rng.uniform(0.145, 0.165)
        pulled = grasp + out * pull_d
        back = pulled + out * rng.uniform(0.03, 0.05) + np.array([0, 0, rng.uniform(0.01, 0.04)])
        P = lambda x: Pose.from_arrays(x, q)
        return [
            WaypointSegment(P(pre), 1.0, click(0.0), "approach"),
            WaypointSegment(P(grasp), 0.0, click(0.0), "grasp"),
            WaypointSegment(P(pulled), 0.0, click(0.0), "pull"),
            WaypointSegment(P(pulled), 1.0, click_panel(pull_d), "release"),
            WaypointSegment(P(back), 1.0, click_panel(pull_d), "back_off"),
        ]
