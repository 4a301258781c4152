"""Cup Stack: pick up a cup and put it into a wider cup standing on the table (the SPHINX paper's
*Cup Stack*, a hybrid task).

Both cups are compound bodies built from primitives, open on top. The target cup is a base disk
and a wall of :data:`TARGET_SIDES` thin boxes (a regular polygon, 6.7 cm across inside, 6 cm tall).
The carried cup is a base disk and a fluted wall of :data:`CUP_PILLARS` overlapping vertical
cylinders (5.6 cm across, 10 cm tall): PyBullet's box-box contacts let the closing fingers sink into
a wall of thin boxes and tip the cup, while a wall of cylinders is held as firmly as the *can*. The
clearance is 5.5 mm a side (:data:`CLEARANCE`): off by about a centimetre, the carried cup lands
on the target's 6 mm rim and tips or knocks the target over, which a waypoint-only demonstration
with a point cloud's error (~1 cm) mostly does.

The scripted demonstrator is hybrid: waypoints carry the cup to 1.5-2.5 cm above the rim with a
deliberately imprecise xy (1-2 cm off, what a cloud resolves), then a closed-loop dense segment
(:class:`DenseStack`) centres the held cup over the target, lowers it in and lets go.
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np

from sphinx_lab.geometry import quat_to_matrix
from sphinx_lab.spec import (
    Body,
    Box,
    Cylinder,
    DenseSegment,
    InitialState,
    Pose,
    Scene,
    Segment,
    SimState,
    TaskSpec,
    WaypointSegment,
    register_task,
    yaw_quat,
)
from sphinx_lab.tasks import _common as C

TARGET_SIDES = 16
"""Boxes in the target cup's wall (a regular 16-gon)."""
CUP_PILLARS = 16
"""Vertical cylinders in the carried cup's wall."""

CUP_OUTER_R = 0.028
"""The carried cup: distance from its axis to the crests of its fluted wall (5.6 cm across)."""
CUP_PILLAR_R = 0.005
"""The carried cup's wall: :data:`CUP_PILLARS` vertical cylinders of this radius whose axes stand on a
circle 2.3 cm from the cup's axis, neighbours overlapping by 1 mm (a fluted wall, 3.6 cm across inside)."""
CUP_HEIGHT = 0.10
"""The carried cup's height (taller than the target, so the fingers stay above the target's rim)."""
CUP_BASE = 0.005
"""The carried cup's base disk thickness."""
CUP_MASS = 0.08

TARGET_INNER_R = 0.0335
"""The target cup: distance from its axis to the inside of its wall's flats (6.7 cm across)."""
TARGET_WALL = 0.006
"""The target cup's wall (and rim) thickness."""
TARGET_HEIGHT = 0.06
"""The target cup's height: its rim is this high above the table."""
TARGET_BASE = 0.008
"""The target cup's base disk thickness (the carried cup comes to rest on it)."""
TARGET_MASS = 0.25

CLEARANCE = TARGET_INNER_R - CUP_OUTER_R
"""Radial clearance between the carried cup's crests and the target's inner flats: 5.5 mm."""

CUP_X = (-0.13, 0.05)
"""Range of the carried cup's x (its axis)."""
CUP_Y = (-0.24, -0.07)
"""Range of the carried cup's y."""
TARGET_X = (-0.10, 0.07)
"""Range of the target cup's x."""
TARGET_Y = (0.06, 0.21)
"""Range of the target cup's y (at least 13 cm from the carried cup's range)."""

SUCCESS_XY = 0.008
"""Success: the carried cup's bottom centre within this of the target cup's axis (the clearance is 5.5 mm)."""
SUCCESS_DEPTH = 0.02
"""Success: the carried cup's bottom at least this far below the target's rim."""
SUCCESS_TILT = 0.3
"""Success: both cups' axes within this (rad) of vertical."""


def wall_shapes(r_in: float, t: float, z0: float, z1: float, color) -> Tuple[Box, ...]:
    """A polygonal wall of :data:`TARGET_SIDES` boxes: inside flats at ``r_in``, ``t`` thick, from
    ``z0`` to ``z1`` (body frame). Neighbouring boxes meet at the outside corners and overlap inside."""
    n = TARGET_SIDES
    half_t = (r_in + t) * np.tan(np.pi / n)
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        rc = r_in + t / 2
        pose = Pose((float(rc * np.cos(a)), float(rc * np.sin(a)), (z0 + z1) / 2), yaw_quat(a))
        out.append(Box((t / 2, float(half_t), (z1 - z0) / 2), pose, color))
    return tuple(out)


def pillar_angles(pose: Pose) -> np.ndarray:
    """World directions (rad) of the carried cup's wall cylinders from its axis (CUP_PILLARS,)."""
    return C.yaw_of(pose.q) + 2 * np.pi * np.arange(CUP_PILLARS) / CUP_PILLARS


def cup_shapes() -> Tuple:
    """The carried cup, body frame at the centre of its bottom face: a base disk and a fluted wall."""
    col = (0.85, 0.2, 0.15, 1.0)
    rc = CUP_OUTER_R - CUP_PILLAR_R  # the wall cylinders' axes lie on this circle
    base = Cylinder(CUP_OUTER_R, CUP_BASE / 2, Pose((0, 0, CUP_BASE / 2)), col)
    h = (CUP_HEIGHT - CUP_BASE) / 2
    wall = tuple(
        Cylinder(CUP_PILLAR_R, h, Pose((float(rc * np.cos(a)), float(rc * np.sin(a)), CUP_BASE + h)), col)
        for a in 2 * np.pi * np.arange(CUP_PILLARS) / CUP_PILLARS
    )
    return (base, *wall)


def target_shapes() -> Tuple:
    """The target cup, body frame at the centre of its bottom face."""
    col = (0.2, 0.45, 0.8, 1.0)
    base = Cylinder(TARGET_INNER_R + TARGET_WALL, TARGET_BASE / 2, Pose((0, 0, TARGET_BASE / 2)), col)
    return (base, *wall_shapes(TARGET_INNER_R, TARGET_WALL, TARGET_BASE, TARGET_HEIGHT, col))


def tilt(pose: Pose) -> float:
    """Angle (rad) between a body's z axis and the world's z axis."""
    return float(np.arccos(np.clip(quat_to_matrix(pose.qa)[2, 2], -1.0, 1.0)))


def crest_point(pose: Pose, angle: float, z: float) -> np.ndarray:
    """The point on the carried cup's wall crest nearest the world direction ``angle`` from its axis,
    ``z`` above its bottom (3,): the outermost line of one wall cylinder."""
    a = pillar_angles(pose)
    k = int(np.argmin([abs(C.wrap_pi(x - angle)) for x in a]))
    local = 2 * np.pi * k / CUP_PILLARS
    return pose.transform_point([CUP_OUTER_R * np.cos(local), CUP_OUTER_R * np.sin(local), z])


class DenseStack(C.DenseSeat):
    """The closed-loop dense phase of the Cup Stack demonstrator (:class:`~sphinx_lab.tasks._common.DenseSeat`):
    centre the held cup's bottom over the target cup's axis while hovering (``align``), ``lower``
    it in 4 mm a step while the xy error stays below 3 mm, and let go with its bottom 8 mm above
    the target's base (``release``). The tool's orientation stays the last waypoint's.
    """

    align_tol = 0.0015
    descend_tol = 0.003
    descend_phase = "lower"
    floor = TARGET_BASE
    inside_below = TARGET_HEIGHT - 0.01

    def measure(self, st: SimState) -> Tuple[np.ndarray, float, float]:
        cup, tgt = st.object_poses["cup"], st.object_poses["target_cup"]
        axis = tgt.transform_point([0.0, 0.0, TARGET_HEIGHT])  # the target's axis at its rim (3,)
        err = axis[:2] - cup.pa[:2]  # the held cup's bottom centre -> the target's axis (2,)
        return err, 0.0, float(cup.pa[2] - tgt.pa[2])  # the held cup's bottom above the target's bottom


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Pick up a red cup (5.6 cm across, 10 cm tall, open on top) and put it into a blue cup
    (6.7 cm across inside, 6 cm tall) standing on the table: the SPHINX paper's *Cup Stack*. Both
    cups are compound bodies: a base disk and a wall of 16 thin boxes (blue) or of 16 overlapping
    vertical cylinders (red). The clearance is 5.5 mm a side; a cup put down about 1 cm off the axis
    lands on the 6 mm rim and tips or knocks the target over, so the placement needs a precise
    dense phase.

    **Randomizations:**
    - the red cup's axis is uniform in x [-0.13, 0.05] x y [-0.24, -0.07];
    - the blue cup's axis is uniform in x [-0.10, 0.07] x y [0.06, 0.21];
    - both yaws are uniform over the full circle (they only turn the walls' facets and flutes).

    **Success Conditions:**
    - the red cup's bottom centre is within 8 mm (xy) of the blue cup's axis and at least 2 cm
      below its rim, i.e. the red cup stands inside the blue one;
    - both cups are upright (axes within 0.3 rad of vertical).

    **Salient Points:**
    - approach / grasp / lift: a click on the red cup's outer wall on the side facing the cameras
      (+x, on the crest of the wall cylinder nearest a direction jittered over +-34 deg, 1.5-6 cm
      above its bottom), below the fingers;
    - above the target: a click on the blue cup's rim (the top face of its wall), on the side facing
      the cameras; the dense phase that follows has no click;
    - retreat: the same rim click.
    """

    name = "cup_stack"
    max_steps = 300
    demonstrator_version = "1"
    hover_offset = (0.01, 0.02)
    """Range (m) of the deliberate xy error of the waypoint above the target (the hybrid demonstrator)."""
    goal_noise = 0.01
    """Standard deviation (m, per axis) of the target estimate of :meth:`solve_waypoint_only`: the
    error a point cloud resolves the target cup's axis to."""
    grasp_jitter = 0.003
    """Half-range (m) of the grasp position's jitter around the cup's axis, in x and in y."""
    waypoint_depth = 0.005
    """:meth:`solve_waypoint_only` lowers the cup's bottom this far below the target's rim, then lets go."""
    dense_noise = 0.001
    """Standard deviation (m, per axis) of the human-like noise on each dense step's command."""
    cup_default = Pose((float(np.mean(CUP_X)), float(np.mean(CUP_Y)), 0.0))
    target_default = Pose((float(np.mean(TARGET_X)), float(np.mean(TARGET_Y)), 0.0))

    def crop(self):
        """The workspace crop box: both cups' ranges with a margin, the table cut away, and the arm
        above the hand (the carried cup's top is below 0.24 m)."""
        return (-0.20, -0.31, 0.004), (0.15, 0.28, 0.27)

    def cameras(self):
        """The standard cameras at 192 px (the small cups in a tight crop; see ``square``)."""
        return C.cameras(size=192)

    def scene(self) -> Scene:
        cup = Body("cup", cup_shapes(), kind="dynamic", mass=CUP_MASS, friction=1.0, pose=self.cup_default)
        target = Body("target_cup", target_shapes(), kind="dynamic", mass=TARGET_MASS, friction=0.8, pose=self.target_default)
        lo, hi = self.crop()
        return Scene(bodies=(C.table_body(), cup, target), cameras=self.cameras(), crop_min=lo, crop_max=hi)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        cup = Pose((C.uniform(rng, *CUP_X), C.uniform(rng, *CUP_Y), 0.0), yaw_quat(C.uniform(rng, -np.pi, np.pi)))
        tgt = Pose((C.uniform(rng, *TARGET_X), C.uniform(rng, *TARGET_Y), 0.0), yaw_quat(C.uniform(rng, -np.pi, np.pi)))
        return InitialState(object_poses={"cup": cup, "target_cup": tgt})

    def success(self, state: SimState) -> bool:
        cup, tgt = state.object_poses["cup"], state.object_poses["target_cup"]
        local = quat_to_matrix(tgt.qa).T @ (cup.pa - tgt.pa)  # the cup's bottom centre in the target frame (3,)
        inside = float(np.linalg.norm(local[:2])) < SUCCESS_XY and local[2] < TARGET_HEIGHT - SUCCESS_DEPTH
        return bool(inside and tilt(cup) < SUCCESS_TILT and tilt(tgt) < SUCCESS_TILT)

    # -- the scripted demonstrators ---------------------------------------------------------
    def _carry(self, state: SimState, rng: np.random.Generator):
        """Approach, grasp and lift (shared by both demonstrators): (segments, grasp yaw, grasp
        offset TCP - cup axis (2,), TCP height minus the cup's bottom)."""
        cup = state.object_poses["cup"]
        a = rng.uniform(-0.6, 0.6)  # the click: the wall's side facing the cameras, below the fingers
        click_cup = crest_point(cup, a, rng.uniform(0.015, 0.06))
        # each finger pad closes on two neighbouring wall cylinders (a pad on a single one lets the cup
        # pivot): the tool yaw is half a cylinder spacing off the cup's, the pair nearest a person's choice
        step = 2 * np.pi / CUP_PILLARS
        want = rng.uniform(-0.6, 0.6)
        y0 = C.yaw_of(cup.q) + step / 2
        yaw = y0 + step * np.round((want - y0) / step)
        off = C.rot2d(yaw) @ np.array([rng.uniform(-self.grasp_jitter, self.grasp_jitter), 0.0])  # along the finger pads
        grip_h = CUP_HEIGHT - rng.uniform(0.02, 0.03)  # TCP above the cup's bottom once grasped
        g_xy = cup.pa[:2] + off
        approach_z = CUP_HEIGHT + rng.uniform(0.05, 0.09)
        lift_z = TARGET_HEIGHT + grip_h + rng.uniform(0.045, 0.07)  # the cup's bottom clears the rim
        return C.pick(g_xy, yaw, approach_z, grip_h, lift_z, click_cup), yaw, off, grip_h

    def _rim_click(self, tgt: Pose, rng: np.random.Generator) -> tuple:
        """A click on the target cup's rim (its wall's top face) on the side facing the cameras."""
        a = rng.uniform(-0.7, 0.7)
        r = TARGET_INNER_R + TARGET_WALL / 2 + rng.uniform(-0.0015, 0.0015)
        return tuple(tgt.pa + np.array([r * np.cos(a), r * np.sin(a), TARGET_HEIGHT]))

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """The hybrid demonstrator: approach, grasp, lift and a hover 1.5-2.5 cm above the rim
        1-2 cm off the target's axis (waypoints), the dense :class:`DenseStack` (centre, lower,
        release), and a retreat waypoint straight up."""
        tgt = state.object_poses["target_cup"]
        segs, yaw, off, grip_h = self._carry(state, rng)
        ang = rng.uniform(0, 2 * np.pi)
        miss = rng.uniform(*self.hover_offset) * np.array([np.cos(ang), np.sin(ang)])
        click = self._rim_click(tgt, rng)
        turn = rng.uniform(-0.2, 0.2)  # people turn the wrist a little on the way
        yaw2 = yaw + turn
        goal_xy = tgt.pa[:2] + C.rot2d(turn) @ off  # the TCP over the target with the cup on its axis (the offset turns too)
        above = C.grasp_pose([*(goal_xy + miss), TARGET_HEIGHT + grip_h + rng.uniform(0.015, 0.025)], yaw2)
        retreat = C.grasp_pose([*goal_xy, TARGET_BASE + grip_h + rng.uniform(0.06, 0.09)], yaw2)
        dense = DenseStack(above, rng, self.dense_noise)
        return [
            *segs,
            WaypointSegment(above, 0.0, click, "above_target"),
            DenseSegment(act=dense, max_steps=150, name="dense_stack"),
            WaypointSegment(retreat, 1.0, click, "retreat"),
        ]

    def solve_waypoint_only(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """The waypoint-only baseline: the same carry, then above the target, lower the cup's
        bottom :attr:`waypoint_depth` below the rim and let go, at a target estimate with
        :attr:`goal_noise` (a point cloud's error) in x and y, and retreat."""
        tgt = state.object_poses["target_cup"]
        segs, yaw, off, grip_h = self._carry(state, rng)
        est = tgt.pa[:2] + rng.normal(0.0, self.goal_noise, 2)
        click = self._rim_click(tgt, rng)
        turn = rng.uniform(-0.2, 0.2)
        yaw2 = yaw + turn
        xy = est + C.rot2d(turn) @ off
        above = C.grasp_pose([*xy, TARGET_HEIGHT + grip_h + rng.uniform(0.015, 0.025)], yaw2)
        low = C.grasp_pose([*xy, TARGET_HEIGHT - self.waypoint_depth + grip_h], yaw2)
        retreat = C.grasp_pose([*xy, TARGET_BASE + grip_h + rng.uniform(0.06, 0.09)], yaw2)
        return [
            *segs,
            WaypointSegment(above, 0.0, click, "above_target"),
            WaypointSegment(low, 1.0, click, "lower_release"),
            WaypointSegment(retreat, 1.0, click, "retreat"),
        ]
