"""Square: pick a square nut by its handle and fit it over a square peg (Robomimic *Square*)."""
from __future__ import annotations

from typing import List

import numpy as np

from sphinx_lab.spec import (Body, Box, ConvexMesh, InitialState, Pose, Scene, Segment, SimState, TaskSpec,
                             WaypointSegment, register_task, yaw_quat)
from sphinx_lab.tasks import _common as C

PEG_HALF = 0.015
"""Half the peg's side: a 3 cm square peg."""
PEG_HEIGHT = 0.10
"""Peg height above its base plate."""
BASE_HEIGHT = 0.01
"""Height of the peg's base plate (a truncated pyramid, a trimesh convex mesh)."""
CHAMFER = 0.004
"""The peg's top edges are chamfered by this much (a small frustum, a trimesh convex mesh)."""
CLEARANCE = 0.008
"""Hole side minus peg side (<= 1 cm): 4 mm on each side."""
HOLE_HALF = PEG_HALF + CLEARANCE / 2
"""Half the nut's square hole side (1.9 cm)."""
RING_WALL = 0.012
"""Wall thickness of the nut's ring."""
NUT_HALF_THICK = 0.006
"""Half the nut's thickness (1.2 cm thick)."""
HANDLE_LEN = 0.07
"""Handle length, sticking out of the ring along the nut's -x axis."""
HANDLE_HALF_W = 0.01
"""Half the handle's width (2 cm wide, the gripper closes across it)."""
NUT_MASS = 0.08
NUT_FRICTION = 1.0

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

HANDLE_CENTER = -(HOLE_HALF + RING_WALL + HANDLE_LEN / 2)
"""x of the handle's centre in the nut frame."""


def _nut_shapes():
    h, w, t = HOLE_HALF, RING_WALL, NUT_HALF_THICK
    col = (0.75, 0.6, 0.2, 1.0)
    o = h + w / 2  # wall centre offset
    return (
        Box((w / 2, h + w, t), Pose((o, 0, 0)), col),
        Box((w / 2, h + w, t), Pose((-o, 0, 0)), col),
        Box((h, w / 2, t), Pose((0, o, 0)), col),
        Box((h, w / 2, t), Pose((0, -o, 0)), col),
        Box((HANDLE_LEN / 2, HANDLE_HALF_W, t), Pose((HANDLE_CENTER, 0, 0)), (0.85, 0.35, 0.15, 1.0)),
    )


def _frustum(lo_half: float, hi_half: float, z0: float, z1: float):
    """A square truncated pyramid from half-side ``lo_half`` at z0 to ``hi_half`` at z1 (trimesh)."""
    import trimesh  # here, not at module level: importing the task registry stays light

    verts = np.array([[sx * lo_half, sy * lo_half, z0] for sx in (-1, 1) for sy in (-1, 1)]
                     + [[sx * hi_half, sy * hi_half, z1] for sx in (-1, 1) for sy in (-1, 1)])
    return trimesh.Trimesh(vertices=verts).convex_hull


def _peg_shapes():
    top = BASE_HEIGHT + PEG_HEIGHT
    body_h = PEG_HEIGHT - CHAMFER
    grey = (0.55, 0.55, 0.6, 1.0)
    return (
        ConvexMesh.from_trimesh(_frustum(0.06, 0.045, 0.0, BASE_HEIGHT), Pose(), color=(0.35, 0.35, 0.38, 1.0)),  # base plate
        Box((PEG_HALF, PEG_HALF, body_h / 2), Pose((0, 0, BASE_HEIGHT + body_h / 2)), grey),
        ConvexMesh.from_trimesh(_frustum(PEG_HALF, PEG_HALF - CHAMFER, top - CHAMFER, top), Pose(), color=grey),  # tip
    )


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Pick up a square nut (a 6.2 cm ring with a 3.8 cm square hole and a 7 cm handle) by its
    handle and place it over a 3 cm square peg. The clearance between hole and peg is 8 mm in
    total (4 mm a side; the peg's top edges have a 4 mm chamfer), so the placement has to be precise
    in position and in yaw.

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

    name = "square"
    max_steps = 300
    demonstrator_version = "1"

    def scene(self) -> Scene:
        nut = Body("nut", _nut_shapes(), kind="dynamic", mass=NUT_MASS, friction=NUT_FRICTION,
                   pose=Pose((0.0, -0.12, NUT_HALF_THICK)))
        peg = Body("peg", _peg_shapes(), kind="kinematic", friction=0.5, pose=Pose((0.0, 0.17, 0.0)))
        return Scene(bodies=(C.table_body(), nut, peg), cameras=C.cameras(), crop_min=C.CROP_MIN, crop_max=C.CROP_MAX)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        nut = Pose((C.uniform(rng, *NUT_X), C.uniform(rng, *NUT_Y), NUT_HALF_THICK), yaw_quat(C.uniform(rng, *NUT_YAW)))
        peg = Pose((C.uniform(rng, *PEG_X), C.uniform(rng, *PEG_Y), 0.0), yaw_quat(C.uniform(rng, *PEG_YAW)))
        return InitialState(object_poses={"nut": nut, "peg": peg})

    def success(self, state: SimState) -> bool:
        nut = state.object_poses["nut"].pa
        peg = state.object_poses["peg"].pa
        return bool(np.linalg.norm(nut[:2] - peg[:2]) < 0.01 and nut[2] < 0.03)

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Six waypoints: approach above the handle, grasp, lift, above the peg, lower and release,
        retreat."""
        nut = state.object_poses["nut"]
        peg = state.object_poses["peg"]
        nyaw = C.yaw_of(nut.q)
        pyaw = C.yaw_of(peg.q)
        Rn = C.rot2d(nyaw)
        # where along the handle the fingers go (nut frame x), jittered like a person would
        gx = HANDLE_CENTER + rng.uniform(-0.012, 0.012)
        g_xy = nut.pa[:2] + Rn @ np.array([gx, rng.normal(0, 0.002)])  # grasp-pose jitter across the handle
        # the click on the handle: between the fingers and the ring, the part the hand never hides
        cx = min(gx + rng.uniform(0.012, 0.03), -(HOLE_HALF + RING_WALL) - 0.002)
        click_handle = np.array([*(nut.pa[:2] + Rn @ np.array([cx, rng.uniform(-0.6, 0.6) * HANDLE_HALF_W])),
                                 2 * NUT_HALF_THICK])  # on the handle's top face
        g_yaw = nyaw + rng.normal(0, 0.03)
        top = 2 * NUT_HALF_THICK
        approach_z = top + rng.uniform(0.06, 0.12)
        grasp_z = NUT_HALF_THICK + rng.uniform(-0.001, 0.002)
        peg_top = BASE_HEIGHT + PEG_HEIGHT
        lift_z = peg_top + NUT_HALF_THICK + rng.uniform(0.04, 0.07)
        # turn the nut by the smallest multiple-of-90-deg-equivalent angle that aligns it with the peg
        d = C.wrap_pi(pyaw - nyaw)
        d = d - (np.pi / 2) * np.round(d / (np.pi / 2))
        t_yaw = g_yaw + d
        # the closing fingers centre the handle across its width and align it with themselves, so
        # once held the handle axis runs under the TCP along the tool x axis
        off = C.rot2d(t_yaw) @ np.array([gx, 0.0])  # ring centre -> TCP, in the world (2,)
        above_xy = peg.pa[:2] + off
        above_z = peg_top + NUT_HALF_THICK + rng.uniform(0.025, 0.04)
        low_z = peg_top - rng.uniform(0.02, 0.035)
        retreat_z = low_z + rng.uniform(0.05, 0.09)
        click_peg = np.array([*(peg.pa[:2] + C.rot2d(pyaw) @ rng.uniform(-0.7, 0.7, 2) * PEG_HALF), peg_top])
        # while the nut hovers over the peg its top is hidden: click the peg's side facing the cameras
        click_side = peg.transform_point([PEG_HALF, rng.uniform(-0.7, 0.7) * PEG_HALF, peg_top - rng.uniform(0.02, 0.05)])
        return [
            WaypointSegment(C.grasp_pose([*g_xy, approach_z], g_yaw), 1.0, tuple(click_handle), "approach"),
            WaypointSegment(C.grasp_pose([*g_xy, grasp_z], g_yaw), 0.0, tuple(click_handle), "grasp"),
            WaypointSegment(C.grasp_pose([*g_xy, lift_z], g_yaw), 0.0, tuple(click_handle), "lift"),
            WaypointSegment(C.grasp_pose([*above_xy, above_z], t_yaw), 0.0, tuple(click_peg), "above_peg"),
            WaypointSegment(C.grasp_pose([*above_xy, low_z], t_yaw), 1.0, tuple(click_side), "lower_release"),
            WaypointSegment(C.grasp_pose([*above_xy, retreat_z], t_yaw), 1.0, tuple(click_peg), "retreat"),
        ]
