"""Square: pick a square nut by its handle and fit it over a square peg (Robomimic *Square*,
robosuite's ``NutAssemblySquare``), with Robomimic's task distribution and geometry.

**Frame mapping (robosuite -> ours).** robosuite gives the nut's sampling ranges relative to the
table centre, and puts the Panda's base at x = -0.56 of it (``base_xpos_offset["table"]`` =
-0.16 - 0.8 / 2). Our robot base sits at :data:`sphinx_lab.spec.ROBOT_BASE_POS` x = -0.615 (our
table is bigger and its centre, ``_common.TABLE_CENTER_X`` = -0.25, is not robosuite's). We keep
every position *relative to the robot base*, so

    ours (x, y) = robosuite table frame (x, y) + (ROBOT_BASE_X - (-0.56), 0) = (x - 0.055, y),

heights are kept relative to the table top (z = 0 here; robosuite's table top is z = 0.82, and its
base stands on a mount, ours on the table plane). The square peg (``pegs_arena.xml``'s ``peg1`` at
(0.23, 0.10)) is then fixed at (0.175, 0.10); the nut's ring centre is uniform in robosuite's
x [-0.115, -0.11] x y [0.11, 0.225], here x [-0.170, -0.165] x y [0.11, 0.225].

The geometry is robosuite's (``square-nut.xml``, ``pegs_arena.xml``): a 3.2 cm square peg standing
15 cm above the table, a nut with a 4.55 cm square hole (6.75 mm clearance a side), a ring 8.75 cm
across and 2 cm thick, and a 5.05 x 3.175 cm handle whose outer 3.55 cm stick out of the ring.
``square_wide`` (``tasks/square_wide.py``) keeps the earlier wide distribution and tighter nut.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Tuple

import numpy as np

from sphinx_lab.spec import (
    Body,
    Box,
    ConvexMesh,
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

ROBOSUITE_BASE_X = -0.56
"""robosuite's Panda base x in its table frame (``-0.16 - table_length / 2``, table length 0.8 m)."""
TABLE_TO_WORLD_X = C.ROBOT_BASE_POS[0] - ROBOSUITE_BASE_X
"""Add this to a robosuite table-frame x to get our world x (-0.055): the base is the common origin."""


@dataclass(frozen=True)
class NutPegGeometry:
    """The nut (ring + handle along the nut's -x axis) and the peg, in metres (nut frame: ring centre)."""

    peg_half: float
    """Half the peg's side."""
    peg_height: float
    """Height of the square peg above its base plate (or above the table without one)."""
    base_height: float
    """Height of the peg's base plate (0: no plate)."""
    chamfer: float
    """The peg's top edges are chamfered by this much (0: a plain box)."""
    hole_half: float
    """Half the nut's square hole side."""
    ring_wall: float
    """Wall thickness of the nut's ring."""
    nut_half_thick: float
    """Half the nut's thickness."""
    handle_center: float
    """x of the handle box's centre in the nut frame (negative: the handle sticks out along -x)."""
    handle_half_len: float
    """Half the handle box's length along the nut's x axis."""
    handle_half_w: float
    """Half the handle's width (the gripper closes across it)."""

    @property
    def clearance(self) -> float:
        """Hole side minus peg side (twice the clearance a side)."""
        return 2 * (self.hole_half - self.peg_half)

    @property
    def ring_half(self) -> float:
        """Half the ring's outside."""
        return self.hole_half + self.ring_wall

    @property
    def peg_top(self) -> float:
        return self.base_height + self.peg_height

    @property
    def handle_free(self) -> Tuple[float, float]:
        """The part of the handle outside the ring: nut-frame x from the tip to the ring's edge."""
        return self.handle_center - self.handle_half_len, -self.ring_half


ROBOMIMIC = NutPegGeometry(
    peg_half=0.016,
    peg_height=0.15,
    base_height=0.0,
    chamfer=0.0,
    hole_half=0.02275,
    ring_wall=0.021,
    nut_half_thick=0.01,
    handle_center=-0.054,
    handle_half_len=0.02525,
    handle_half_w=0.015875,
)
"""robosuite's ``square-nut.xml`` (walls at +-0.03325 with half-thickness 0.0105, the handle box at
0.054 with half extents 0.02525 x 0.015875 x 0.01; mirrored to -x here) and ``peg1`` (half extents
0.016 x 0.016, 15 cm above the table top)."""

PEG_HALF = ROBOMIMIC.peg_half
HOLE_HALF = ROBOMIMIC.hole_half
CLEARANCE = ROBOMIMIC.clearance
"""9 mm hole minus peg = 13.5 mm: 6.75 mm a side."""
NUT_MASS = 0.08
NUT_FRICTION = 1.0

PEG_XY = (0.23 + TABLE_TO_WORLD_X, 0.10)
"""The fixed square peg: robosuite's ``peg1`` at (0.23, 0.10) in its table frame."""
NUT_X = (-0.115 + TABLE_TO_WORLD_X, -0.11 + TABLE_TO_WORLD_X)
"""Range of the nut ring centre's x: robosuite's [-0.115, -0.11] (a 5 mm strip)."""
NUT_Y = (0.11, 0.225)
"""Range of the nut ring centre's y: robosuite's [0.11, 0.225] (11.5 cm)."""
NUT_YAW = (-np.pi, np.pi)
"""The nut's yaw: the full circle (robosuite's ``rotation=None``)."""
SUCCESS_XY = 0.03
"""Success: |dx| and |dy| between nut and peg axis below this (robosuite's ``on_peg``)."""
SUCCESS_Z = 0.05
"""Success: the nut's centre below this height above the table (robosuite: table + 0.05)."""

TOOL_YAW_RANGE = (float(np.radians(-95.0)), float(np.radians(170.0)))
"""Tool yaws (rad, world z) the demonstrator may command before its 0.03 rad jitter: PyBullet's
IK reaches -90 .. 170 deg of tool yaw everywhere on this task's path and misses by millimetres
below -100 deg near the nut (the wrist, joint 7, is at its limit); measured, see docs/tasks.md."""
PLACE_REACH = 0.80
"""The demonstrator never asks for a TCP farther than this (xy) from the robot base over the peg."""


def nut_shapes(g: NutPegGeometry):
    h, w, t = g.hole_half, g.ring_wall, g.nut_half_thick
    col = (0.75, 0.6, 0.2, 1.0)
    o = h + w / 2  # wall centre offset
    return (
        Box((w / 2, h + w, t), Pose((o, 0, 0)), col),
        Box((w / 2, h + w, t), Pose((-o, 0, 0)), col),
        Box((h, w / 2, t), Pose((0, o, 0)), col),
        Box((h, w / 2, t), Pose((0, -o, 0)), col),
        Box((g.handle_half_len, g.handle_half_w, t), Pose((g.handle_center, 0, 0)), (0.85, 0.35, 0.15, 1.0)),
    )


def frustum(lo_half: float, hi_half: float, z0: float, z1: float):
    """A square truncated pyramid from half-side ``lo_half`` at z0 to ``hi_half`` at z1 (trimesh)."""
    import trimesh  # here, not at module level: importing the task registry stays light

    verts = np.array(
        [[sx * lo_half, sy * lo_half, z0] for sx in (-1, 1) for sy in (-1, 1)]
        + [[sx * hi_half, sy * hi_half, z1] for sx in (-1, 1) for sy in (-1, 1)]
    )
    return trimesh.Trimesh(vertices=verts).convex_hull


def peg_shapes(g: NutPegGeometry):
    top = g.peg_top
    body_h = g.peg_height - g.chamfer
    grey = (0.55, 0.55, 0.6, 1.0)
    out = []
    if g.base_height > 0:
        out.append(ConvexMesh.from_trimesh(frustum(0.06, 0.045, 0.0, g.base_height), Pose(), color=(0.35, 0.35, 0.38, 1.0)))
    out.append(Box((g.peg_half, g.peg_half, body_h / 2), Pose((0, 0, g.base_height + body_h / 2)), grey))
    if g.chamfer > 0:
        out.append(ConvexMesh.from_trimesh(frustum(g.peg_half, g.peg_half - g.chamfer, top - g.chamfer, top), Pose(), color=grey))
    return tuple(out)


def crop_box(lo_xy, hi_xy, z_max: float) -> Tuple[Tuple[float, float, float], Tuple[float, float, float]]:
    """A crop box from an xy rectangle and a height (the table is cut at z = 0.004)."""
    return (float(lo_xy[0]), float(lo_xy[1]), 0.004), (float(hi_xy[0]), float(hi_xy[1]), float(z_max))


@register_task
class Task(TaskSpec):
    """**Task Description:**
    Pick up a square nut (an 8.75 cm ring, 2 cm thick, with a 4.55 cm square hole and a
    3.2 cm wide handle sticking 3.55 cm out of the ring) by its handle and place it over a fixed
    3.2 cm square peg standing 15 cm above the table: Robomimic's *Square* (robosuite's
    ``NutAssemblySquare``) with its geometry. The clearance is 6.75 mm a side.

    **Randomizations:**
    - the nut's ring centre is uniform in x [-0.170, -0.165] x y [0.11, 0.225] (robosuite's
      x [-0.115, -0.11] x y [0.11, 0.225] from its table centre, moved by -0.055 m in x so the
      positions relative to the robot base are robosuite's);
    - the nut's yaw is uniform over the full circle, so the handle can point anywhere;
    - the peg is fixed at (0.175, 0.10) (robosuite's ``peg1`` at (0.23, 0.10)), yaw 0.

    **Success Conditions:**
    - the nut's centre is within 3 cm of the peg's axis in x and in y and lower than 5 cm above
      the table (robosuite's ``on_peg``), i.e. the nut has slid down around the peg.

    **Salient Points:**
    - approach / grasp / lift: a click on the handle's top face between the fingers and the ring
      (jittered along and across the handle);
    - above the peg / retreat: a click on the peg's top face; lower and release: a click on the peg's
      side facing the cameras, 2-5 cm below its top (the hovering nut hides the top face).
    """

    name = "square"
    max_steps = 300
    demonstrator_version = "2"
    geometry: NutPegGeometry = ROBOMIMIC
    grasp_jitter = 0.005
    """Half-range (m) of the grasp point along the handle (the fingers, ~2.2 cm wide, stay off the ring)."""
    success_xy = SUCCESS_XY
    success_z = SUCCESS_Z
    success_metric = "box"
    """``box``: |dx|, |dy| < success_xy (robosuite); ``disc``: the xy distance < success_xy."""
    peg_default = Pose((PEG_XY[0], PEG_XY[1], 0.0))
    nut_default = Pose((float(np.mean(NUT_X)), float(np.mean(NUT_Y)), ROBOMIMIC.nut_half_thick))
    reach_weight = 3.0
    """rad of extra turn worth 1 m less reach over the peg: prefers the handle towards the robot."""

    def crop(self):
        """The workspace crop box: the nut's strip and the peg, with room for the hand (see docs/tasks.md)."""
        return crop_box((-0.27, 0.0), (0.23, 0.33), 0.28)

    def cameras(self):
        """The standard cameras at 192 px: the tight crop keeps ~1000-2000 real points of a 192 px pair
        (about 700 at 128 px, fewer than the 2048 a dataset stores per step)."""
        return C.cameras(size=192)

    def scene(self) -> Scene:
        g = self.geometry
        nut = Body("nut", nut_shapes(g), kind="dynamic", mass=NUT_MASS, friction=NUT_FRICTION, pose=self.nut_default)
        peg = Body("peg", peg_shapes(g), kind="kinematic", friction=0.5, pose=self.peg_default)
        lo, hi = self.crop()
        return Scene(bodies=(C.table_body(), nut, peg), cameras=self.cameras(), crop_min=lo, crop_max=hi)

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        nut = Pose(
            (C.uniform(rng, *NUT_X), C.uniform(rng, *NUT_Y), self.geometry.nut_half_thick), yaw_quat(C.uniform(rng, *NUT_YAW))
        )
        return InitialState(object_poses={"nut": nut, "peg": self.peg_default})

    def success(self, state: SimState) -> bool:
        nut = state.object_poses["nut"].pa
        peg = state.object_poses["peg"].pa
        d = nut[:2] - peg[:2]
        near = (
            bool(np.abs(d).max() < self.success_xy) if self.success_metric == "box" else bool(np.linalg.norm(d) < self.success_xy)
        )
        return near and bool(nut[2] < self.success_z)

    # -- the scripted demonstrator ----------------------------------------------------------
    def grasp_plan(self, nyaw: float, pyaw: float, peg_xy, gx: float) -> Tuple[float, float]:
        """(grasp tool yaw, nut yaw once on the peg) for a nut at yaw ``nyaw`` over a peg at ``pyaw``.

        The gripper is symmetric, so the handle can be taken with the tool at ``nyaw`` or at
        ``nyaw + pi``, and the square hole fits the peg at ``pyaw + k pi/2``: each of the 8
        combinations turns the tool by ``Delta = wrap(nut yaw on the peg - nyaw)`` on the way.
        Kept are the combinations whose two tool yaws stay inside :data:`TOOL_YAW_RANGE` (the
        wrist's reach) and whose TCP over the peg is within :data:`PLACE_REACH` of the base; of
        those the one with the smallest ``|Delta| + reach_weight * reach`` wins.
        """
        base = np.asarray(C.ROBOT_BASE_POS[:2])
        best, best_cost = None, np.inf
        for k in range(4):
            psi = pyaw + k * np.pi / 2
            delta = C.wrap_pi(psi - nyaw)
            tcp = np.asarray(peg_xy) + C.rot2d(psi) @ np.array([gx, 0.0])
            reach = float(np.linalg.norm(tcp - base))
            for b in (0.0, np.pi):
                g = C.wrap_pi(nyaw + b)
                for g in (g, g + 2 * np.pi, g - 2 * np.pi):
                    t = g + delta
                    lo, hi = TOOL_YAW_RANGE
                    ok = lo <= min(g, t) and max(g, t) <= hi and reach <= PLACE_REACH
                    cost = abs(delta) + self.reach_weight * reach + (0.0 if ok else 100.0)
                    if cost < best_cost:
                        best, best_cost = (g, psi), cost
        return best

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Six waypoints: approach above the handle, grasp, lift, above the peg, lower and release,
        retreat. The handle is taken from whichever side keeps the wrist in range (see
        :meth:`grasp_plan`), so any nut yaw works."""
        g_ = self.geometry
        nut = state.object_poses["nut"]
        peg = state.object_poses["peg"]
        nyaw = C.yaw_of(nut.q)
        pyaw = C.yaw_of(peg.q)
        Rn = C.rot2d(nyaw)
        tip, edge = g_.handle_free
        mid = 0.5 * (tip + edge)
        # where along the handle the fingers go (nut frame x), jittered like a person would
        gx = mid + rng.uniform(-self.grasp_jitter, self.grasp_jitter)
        g_xy = nut.pa[:2] + Rn @ np.array([gx, rng.normal(0, 0.002)])  # grasp-pose jitter across the handle
        # the click on the handle: between the fingers and the ring, the part the hand never hides
        cx = min(gx + rng.uniform(0.012, 0.03), edge - 0.002)
        click_handle = np.array(
            [*(nut.pa[:2] + Rn @ np.array([cx, rng.uniform(-0.6, 0.6) * g_.handle_half_w])), 2 * g_.nut_half_thick]
        )  # on the handle's top face
        grasp_yaw, psi = self.grasp_plan(nyaw, pyaw, peg.pa[:2], gx)
        g_yaw = grasp_yaw + rng.normal(0, 0.03)
        top = 2 * g_.nut_half_thick
        approach_z = top + rng.uniform(0.06, 0.12)
        grasp_z = g_.nut_half_thick + rng.uniform(-0.001, 0.002)
        peg_top = g_.peg_top
        lift_z = peg_top + g_.nut_half_thick + rng.uniform(0.04, 0.07)
        # turning the tool by (psi - nyaw) puts the hole square to the peg
        t_yaw = g_yaw + C.wrap_pi(psi - nyaw)
        # the closing fingers centre the handle across its width and align it with themselves, so
        # once held the handle axis runs under the TCP along the tool x axis (either way round)
        # (with the grasp's yaw jitter: the held nut turns with the fingers)
        off = C.rot2d(psi + (g_yaw - grasp_yaw)) @ np.array([gx, 0.0])  # ring centre -> TCP, in the world (2,)
        above_xy = peg.pa[:2] + off
        above_z = peg_top + g_.nut_half_thick + rng.uniform(0.025, 0.04)
        low_z = peg_top - rng.uniform(0.02, 0.035)
        retreat_z = low_z + rng.uniform(0.05, 0.09)
        click_peg = np.array([*(peg.pa[:2] + C.rot2d(pyaw) @ rng.uniform(-0.7, 0.7, 2) * g_.peg_half), peg_top])
        # while the nut hovers over the peg its top is hidden: click the peg's side facing the cameras
        click_side = peg.transform_point([g_.peg_half, rng.uniform(-0.7, 0.7) * g_.peg_half, peg_top - rng.uniform(0.02, 0.05)])
        return [
            *C.pick(g_xy, g_yaw, approach_z, grasp_z, lift_z, click_handle),
            WaypointSegment(C.grasp_pose([*above_xy, above_z], t_yaw), 0.0, tuple(click_peg), "above_peg"),
            WaypointSegment(C.grasp_pose([*above_xy, low_z], t_yaw), 1.0, tuple(click_side), "lower_release"),
            WaypointSegment(C.grasp_pose([*above_xy, retreat_z], t_yaw), 1.0, tuple(click_peg), "retreat"),
        ]
