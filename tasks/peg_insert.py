"""Peg Insert: pick up a square peg and insert it, from above, into a square hole through a block
fixed on the table (a hybrid task; the hole's clearance is ManiSkill's ``PegInsertionSide`` 3 mm).

The peg is a 2.5 cm square box standing 9 cm tall; the block (9 x 9 cm, 4 cm tall) is four boxes
around a square hole that goes through it, so the table is the hole's floor. The hole is
:attr:`Task.clearance` (3 mm) wider than the peg on every side: a peg put down more than 3 mm off
in x or y, or turned by more than about 0.2 rad, lands on the block's top.

The scripted demonstrator is hybrid: waypoints carry the peg to 1.5-2.5 cm above the block, 1-2 cm
off the hole (what a point cloud resolves), turned square to the hole; then a closed-loop dense
segment (:class:`DenseInsert`) centres the peg's bottom over the hole, squares its yaw, inserts it
3 cm deep and lets go.
"""

from __future__ import annotations

from typing import List, Tuple

import numpy as np

from sphinx_lab.geometry import quat_to_matrix
from sphinx_lab.spec import (
    Body,
    Box,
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

PEG_HALF = 0.0125
"""Half the peg's side (a 2.5 cm square)."""
PEG_HEIGHT = 0.09
"""The peg's height (it stands upright; 5 cm stick out of the hole once inserted, for the fingers)."""
PEG_MASS = 0.06
BLOCK_HALF = 0.045
"""Half the block's outer side (9 x 9 cm)."""
BLOCK_HEIGHT = 0.04
"""The block's height: the depth of the hole."""
CLEARANCE = 0.003
"""Default hole clearance a side (m): ManiSkill's ``PegInsertionSide`` (``_clearance = 0.003``)."""

PEG_X = (-0.13, 0.05)
"""Range of the peg's x."""
PEG_Y = (-0.24, -0.08)
"""Range of the peg's y."""
PEG_YAW = (-np.pi / 4, np.pi / 4)
"""Range of the peg's yaw (a square: this covers every orientation)."""
BLOCK_X = (-0.08, 0.08)
"""Range of the block's (hole's) x."""
BLOCK_Y = (0.07, 0.20)
"""Range of the block's y."""
BLOCK_YAW = (-np.pi / 4, np.pi / 4)
"""Range of the block's yaw."""

INSERT_DEPTH = 0.02
"""Success: the peg's bottom at least this far below the block's top."""
SUCCESS_TILT = 0.3
"""Success: the peg's axis within this (rad) of vertical."""


def block_shapes(hole_half: float) -> Tuple[Box, ...]:
    """The block: four boxes around a square hole of half side ``hole_half`` (body frame at the
    centre of the block's bottom face)."""
    col = (0.3, 0.5, 0.35, 1.0)
    h, B, zc = hole_half, BLOCK_HALF, BLOCK_HEIGHT / 2
    w = (B - h) / 2  # half the wall thickness
    return (
        Box((w, B, zc), Pose((h + w, 0, zc)), col),  # +x wall (full width)
        Box((w, B, zc), Pose((-h - w, 0, zc)), col),  # -x wall
        Box((h, w, zc), Pose((0, h + w, zc)), col),  # +y wall (between the others)
        Box((h, w, zc), Pose((0, -h - w, zc)), col),  # -y wall
    )


def peg_shapes() -> Tuple[Box, ...]:
    """The peg, body frame at the centre of its bottom face."""
    return (Box((PEG_HALF, PEG_HALF, PEG_HEIGHT / 2), Pose((0, 0, PEG_HEIGHT / 2)), (0.85, 0.55, 0.1, 1.0)),)


def tilt(pose: Pose) -> float:
    """Angle (rad) between a body's z axis and the world's z axis."""
    return float(np.arccos(np.clip(quat_to_matrix(pose.qa)[2, 2], -1.0, 1.0)))


def wrap_quarter(a: float) -> float:
    """Wrap an angle to [-pi/4, pi/4): the yaw difference between two squares."""
    return float((a + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def facing_side(yaw: float) -> float:
    """Of a square at ``yaw``, the direction (world yaw) of the side facing the cameras (+x)."""
    return yaw - (np.pi / 2) * np.round(yaw / (np.pi / 2))


class DenseInsert(C.DenseSeat):
    """The closed-loop dense phase of the Peg Insert demonstrator (:class:`~sphinx_lab.tasks._common.DenseSeat`):
    centre the peg's bottom over the hole's axis and square its yaw to the hole's while hovering
    (``align``: 1 mm, 0.03 rad), ``insert`` it 4 mm a step while the errors stay below 2 mm and
    0.06 rad, and let go with its bottom 8 mm above the hole's floor, the table (``release``).
    """

    align_tol = 0.001
    yaw_tol = 0.03
    descend_tol = 0.002
    descend_phase = "insert"
    floor = 0.0
    inside_below = BLOCK_HEIGHT - 0.005

    def __init__(self, start: Pose, start_yaw: float, rng: np.random.Generator, noise: float = 0.001, turn_noise: float = 0.005):
        super().__init__(start, rng, noise, yaw=start_yaw, turn_noise=turn_noise)

    def measure(self, st: SimState) -> Tuple[np.ndarray, float, float]:
        peg, block = st.object_poses["peg"], st.object_poses["block"]
        axis = block.transform_point([0.0, 0.0, BLOCK_HEIGHT])  # the hole's axis at the block's top (3,)
        err = axis[:2] - peg.pa[:2]  # the peg's bottom centre -> the hole's axis (2,)
        e_yaw = wrap_quarter(C.yaw_of(block.q) - C.yaw_of(peg.q))
        return err, e_yaw, float(peg.pa[2] - block.pa[2])  # the peg's bottom above the hole's floor


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Pick up an orange square peg (2.5 x 2.5 cm, 9 cm tall) standing on the table and insert it from
    above into the square hole through a green block (9 x 9 cm, 4 cm tall). The hole is 3 mm wider
    than the peg on every side (the class attribute ``clearance``, as ManiSkill's ``PegInsertionSide``),
    so a placement off by a few millimetres or turned by more than ~0.2 rad lands on the block: the
    insertion needs a precise dense phase.

    **Randomizations:**
    - the peg's xy is uniform in x [-0.13, 0.05] x y [-0.24, -0.08] and its yaw in [-pi/4, pi/4]
      (every orientation of a square);
    - the block's xy is uniform in x [-0.08, 0.08] x y [0.07, 0.20] and its yaw in [-pi/4, pi/4].

    **Success Conditions:**
    - the peg's bottom centre lies inside the hole's footprint (in the block frame, |x|, |y| smaller
      than the hole's half side) at least 2 cm below the block's top, i.e. inserted 2 cm deep;
    - the peg is upright (axis within 0.3 rad of vertical).

    **Salient Points:**
    - approach / grasp / lift: a click on the peg's side facing the cameras (+x), below the fingers
      (jittered across the face, 1-5 cm above its bottom);
    - above the hole: a click on the block's top face between the hole and the block's side facing
      the cameras; the dense phase that follows has no click;
    - retreat: the same block click.
    """

    name = "peg_insert"
    max_steps = 300
    demonstrator_version = "1"
    clearance = CLEARANCE
    """The hole's clearance a side (m); the hole's half side is ``PEG_HALF + clearance``."""
    hover_offset = (0.01, 0.02)
    """Range (m) of the deliberate xy error of the waypoint above the hole (the hybrid demonstrator)."""
    goal_noise = 0.01
    """Standard deviation (m, per axis) of the hole estimate of :meth:`solve_waypoint_only`: the error
    a point cloud resolves the hole's axis to (its yaw is taken as exact)."""
    waypoint_depth = 0.005
    """:meth:`solve_waypoint_only` lowers the peg's bottom this far below the block's top, then lets go."""
    dense_noise = 0.001
    """Standard deviation (m, per axis) of the human-like noise on each dense step's command."""
    grasp_jitter = 0.003
    """Half-range (m) of the grasp position's jitter along the finger pads (across them the closing
    fingers centre the peg, and a first touch off centre would tip the slender peg)."""
    peg_default = Pose((float(np.mean(PEG_X)), float(np.mean(PEG_Y)), 0.0))
    block_default = Pose((float(np.mean(BLOCK_X)), float(np.mean(BLOCK_Y)), 0.0))

    @property
    def hole_half(self) -> float:
        return PEG_HALF + float(self.clearance)

    def crop(self):
        """The workspace crop box: the peg's and the block's ranges with a margin, the table cut away,
        and the arm above the hand (the carried peg's top is below 0.22 m)."""
        return (-0.20, -0.30, 0.004), (0.16, 0.28, 0.26)

    def cameras(self):
        """The standard cameras at 192 px (a small peg in a tight crop; see ``square``)."""
        return C.cameras(size=192)

    def scene(self) -> Scene:
        peg = Body("peg", peg_shapes(), kind="dynamic", mass=PEG_MASS, friction=1.0, pose=self.peg_default)
        block = Body("block", block_shapes(self.hole_half), kind="kinematic", friction=0.5, pose=self.block_default)
        lo, hi = self.crop()
        return Scene(bodies=(C.table_body(), peg, block), cameras=self.cameras(), crop_min=lo, crop_max=hi)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        peg = Pose((C.uniform(rng, *PEG_X), C.uniform(rng, *PEG_Y), 0.0), yaw_quat(C.uniform(rng, *PEG_YAW)))
        block = Pose((C.uniform(rng, *BLOCK_X), C.uniform(rng, *BLOCK_Y), 0.0), yaw_quat(C.uniform(rng, *BLOCK_YAW)))
        return InitialState(object_poses={"peg": peg, "block": block})

    def success(self, state: SimState) -> bool:
        peg, block = state.object_poses["peg"], state.object_poses["block"]
        local = quat_to_matrix(block.qa).T @ (peg.pa - block.pa)  # the peg's bottom centre in the block frame (3,)
        inside = bool(np.abs(local[:2]).max() < self.hole_half) and local[2] < BLOCK_HEIGHT - INSERT_DEPTH
        return bool(inside and tilt(peg) < SUCCESS_TILT)

    # -- the scripted demonstrators ---------------------------------------------------------
    def _carry(self, state: SimState, rng: np.random.Generator):
        """Approach, grasp and lift (shared by both demonstrators): (segments, grasp tool yaw,
        grasp offset TCP - peg axis (2,), TCP height above the peg's bottom)."""
        peg = state.object_poses["peg"]
        pyaw = C.yaw_of(peg.q)
        side = facing_side(pyaw)  # the click: the peg's face towards the cameras, below the fingers
        click = peg.transform_point(
            [*(C.rot2d(side - pyaw) @ [PEG_HALF, rng.uniform(-0.7, 0.7) * PEG_HALF]), rng.uniform(0.01, 0.05)]
        )
        # the fingers close on two opposite faces: the tool yaw is the peg's yaw + k pi/2 nearest a person's choice
        want = rng.uniform(-0.5, 0.5)
        yaw = pyaw + (np.pi / 2) * np.round((want - pyaw) / (np.pi / 2))
        off = C.rot2d(yaw) @ np.array([rng.uniform(-self.grasp_jitter, self.grasp_jitter), 0.0])  # along the pads
        grip_h = PEG_HEIGHT - rng.uniform(0.015, 0.022)  # TCP above the peg's bottom once grasped
        g_xy = peg.pa[:2] + off
        approach_z = PEG_HEIGHT + rng.uniform(0.05, 0.09)
        lift_z = BLOCK_HEIGHT + grip_h + rng.uniform(0.045, 0.07)  # the peg's bottom clears the block
        return C.pick(g_xy, yaw, approach_z, grip_h, lift_z, click), yaw, off, grip_h

    def _block_click(self, block: Pose, rng: np.random.Generator) -> tuple:
        """A click on the block's top face, between the hole and the block's side facing the cameras."""
        byaw = C.yaw_of(block.q)
        side = facing_side(byaw)
        u = rng.uniform(self.hole_half + 0.006, BLOCK_HALF - 0.004)
        v = rng.uniform(-0.7, 0.7) * BLOCK_HALF
        return tuple(block.transform_point([*(C.rot2d(side - byaw) @ [u, v]), BLOCK_HEIGHT]))

    def _place_yaw(self, state: SimState, yaw: float, off: np.ndarray, hole_xy) -> Tuple[float, np.ndarray]:
        """(tool yaw, TCP xy) that put the held peg square to the hole and centred on ``hole_xy``: the
        tool turns by the peg-to-hole yaw difference (within +-pi/4) and the grasp offset turns with it."""
        turn = wrap_quarter(C.yaw_of(state.object_poses["block"].q) - C.yaw_of(state.object_poses["peg"].q))
        return yaw + turn, np.asarray(hole_xy) + C.rot2d(turn) @ off

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """The hybrid demonstrator: approach, grasp, lift and a hover 1.5-2.5 cm above the block,
        1-2 cm off the hole and turned square to it (waypoints), the dense :class:`DenseInsert`
        (centre, square, insert, release), and a retreat waypoint straight up."""
        block = state.object_poses["block"]
        segs, yaw, off, grip_h = self._carry(state, rng)
        t_yaw, goal_xy = self._place_yaw(state, yaw, off, block.pa[:2])
        ang = rng.uniform(0, 2 * np.pi)
        miss = rng.uniform(*self.hover_offset) * np.array([np.cos(ang), np.sin(ang)])
        click = self._block_click(block, rng)
        above = C.grasp_pose([*(goal_xy + miss), BLOCK_HEIGHT + grip_h + rng.uniform(0.015, 0.025)], t_yaw)
        retreat = C.grasp_pose([*goal_xy, grip_h + rng.uniform(0.07, 0.1)], t_yaw)
        dense = DenseInsert(above, t_yaw, rng, self.dense_noise)
        return [
            *segs,
            WaypointSegment(above, 0.0, click, "above_hole"),
            DenseSegment(act=dense, max_steps=150, name="dense_insert"),
            WaypointSegment(retreat, 1.0, click, "retreat"),
        ]

    def solve_waypoint_only(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """The waypoint-only baseline: the same carry, then above the hole, lower the peg
        :attr:`waypoint_depth` into it and let go, at a hole estimate with :attr:`goal_noise` (a point
        cloud's error) in x and y, and retreat."""
        block = state.object_poses["block"]
        segs, yaw, off, grip_h = self._carry(state, rng)
        est = block.pa[:2] + rng.normal(0.0, self.goal_noise, 2)
        t_yaw, xy = self._place_yaw(state, yaw, off, est)
        click = self._block_click(block, rng)
        above = C.grasp_pose([*xy, BLOCK_HEIGHT + grip_h + rng.uniform(0.015, 0.025)], t_yaw)
        low = C.grasp_pose([*xy, BLOCK_HEIGHT - self.waypoint_depth + grip_h], t_yaw)
        retreat = C.grasp_pose([*xy, grip_h + rng.uniform(0.07, 0.1)], t_yaw)
        return [
            *segs,
            WaypointSegment(above, 0.0, click, "above_hole"),
            WaypointSegment(low, 1.0, click, "lower_release"),
            WaypointSegment(retreat, 1.0, click, "retreat"),
        ]
