"""Scene facts shared by the tasks: the table, the cameras, the robot's home posture and small
geometry helpers for the scripted demonstrators. Simulator-free (numpy + ``sphinx_lab.spec``).

Everything a backend needs to rebuild a scene identically lives here or in the task files, never
in a backend: table size, camera poses and intrinsics, crop box (the home joint positions are
``TaskSpec.home_qpos``, by default :data:`sphinx_lab.spec.PANDA_REST_QPOS`).
"""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple

import numpy as np

from sphinx_lab.geometry import top_down_quat
from sphinx_lab.spec import PANDA_REST_QPOS, ROBOT_BASE_POS, Body, Box, CameraSpec, Pose, SimState, WaypointSegment

# ----------------------------------------------------------------------------------------------
# Robot
# ----------------------------------------------------------------------------------------------

HOME_QPOS: Tuple[float, ...] = PANDA_REST_QPOS
"""Panda home joint positions (7 arm joints + 2 finger joints, metres for the fingers): ManiSkill's
``rest`` keyframe, defined once as :data:`sphinx_lab.spec.PANDA_REST_QPOS` and the default
``TaskSpec.home_qpos``. Its TCP sits at about (0.0, 0.0, 0.17) in the world with the tool
pointing straight down (``geometry.TOOL_DOWN``) and the gripper open."""

GRIPPER_OPEN_WIDTH = 0.08
"""Panda finger opening (metres) at gripper = 1.0."""

# ----------------------------------------------------------------------------------------------
# Table
# ----------------------------------------------------------------------------------------------

TABLE_HALF_SIZE = (0.75, 0.8, 0.02)
"""Half extents of the table box; its top face is the plane z = 0."""
TABLE_CENTER_X = -0.25
"""The table extends from x = -1.0 (behind the robot base) to x = 0.5."""


def table_body() -> Body:
    """The static table: one box whose top face is z = 0."""
    hx, hy, hz = TABLE_HALF_SIZE
    return Body(
        name="table",
        shapes=(Box((hx, hy, hz), Pose((0.0, 0.0, -hz)), color=(0.82, 0.74, 0.62, 1.0)),),
        kind="static",
        friction=0.6,
        pose=Pose((TABLE_CENTER_X, 0.0, 0.0)),
    )


# ----------------------------------------------------------------------------------------------
# Cameras and workspace
# ----------------------------------------------------------------------------------------------

CAMERA_TARGET = (-0.05, 0.0, 0.05)
"""Where both external cameras look (the middle of the workspace, just above the table)."""


def external_cameras(size: int = 128, eye=(0.42, 0.52, 0.55), target=CAMERA_TARGET) -> Tuple[CameraSpec, CameraSpec]:
    """Two RGB-D cameras mirrored about the xz plane: ``eye`` and ``eye`` with y negated.

    The default puts them in front of the robot, 45 deg left and right, about 0.9 m from the
    workspace centre."""
    left = CameraSpec("cam_left", width=size, height=size, fov_y_deg=60.0, eye=tuple(eye), target=tuple(target))
    right = CameraSpec("cam_right", width=size, height=size, fov_y_deg=60.0, eye=(eye[0], -eye[1], eye[2]), target=tuple(target))
    return left, right


def wrist_camera(size: int = 96) -> CameraSpec:
    """The hand camera: 8 cm ahead of the fingers along the tool x axis and 11 cm up the tool
    z axis, looking at a point 4 cm beyond the TCP (OpenCV axes, relative to the TCP frame)."""
    from sphinx_lab.geometry import look_at_cv, matrix_to_quat

    T = look_at_cv(eye=(0.08, 0.0, -0.11), target=(0.0, 0.0, 0.04), up=(-1.0, 0.0, 0.0))  # (4, 4) cam -> tcp
    return CameraSpec(
        "wrist",
        width=size,
        height=size,
        fov_y_deg=70.0,
        near=0.01,
        far=2.0,
        mount="hand",
        mount_pose=Pose.from_arrays(T[:3, 3], matrix_to_quat(T[:3, :3])),
    )


def cameras(**kw) -> Tuple[CameraSpec, ...]:
    """The two external cameras (``kw`` goes to :func:`external_cameras`) and the wrist camera."""
    return (*external_cameras(**kw), wrist_camera())


CROP_MIN = (-0.40, -0.45, 0.004)
"""Workspace crop box (world frame), lower corner; z > 0 crops the table away."""
CROP_MAX = (0.45, 0.45, 0.45)
"""Workspace crop box, upper corner."""

# ----------------------------------------------------------------------------------------------
# Demonstrator helpers
# ----------------------------------------------------------------------------------------------


def yaw_of(q) -> float:
    """Rotation about world z of a (mostly upright) body with wxyz quaternion ``q``."""
    w, x, y, z = (float(c) for c in q)
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def rot2d(yaw: float) -> np.ndarray:
    """(2, 2) rotation by ``yaw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def wrap_pi(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def grasp_pose(pos: Sequence[float], yaw: float) -> Pose:
    """A top-down TCP pose at ``pos`` whose tool x axis points along world ``yaw``
    (the fingers then close along the perpendicular direction)."""
    return Pose.from_arrays(pos, top_down_quat(yaw))


def in_box(p, lo, hi) -> bool:
    p = np.asarray(p, dtype=np.float64)
    return bool((p >= np.asarray(lo)).all() and (p <= np.asarray(hi)).all())


def uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def disc_point(rng: np.random.Generator, radius: float) -> np.ndarray:
    """A uniform random point (2,) in a disc of ``radius`` (a human "click" jitter)."""
    r = radius * np.sqrt(rng.uniform())
    a = rng.uniform(0, 2 * np.pi)
    return np.array([r * np.cos(a), r * np.sin(a)])


def pick(xy, yaw: float, approach_z: float, grasp_z: float, lift_z: float, click) -> List[WaypointSegment]:
    """The three waypoints of a top-down pick at ``xy`` with tool ``yaw``: ``approach`` above it
    (gripper open), ``grasp`` (close) and ``lift`` (closed), all anchored to the same ``click``."""
    c = tuple(click)
    return [
        WaypointSegment(grasp_pose([*xy, approach_z], yaw), 1.0, c, "approach"),
        WaypointSegment(grasp_pose([*xy, grasp_z], yaw), 0.0, c, "grasp"),
        WaypointSegment(grasp_pose([*xy, lift_z], yaw), 0.0, c, "lift"),
    ]


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` scaled down to a norm of at most ``limit``."""
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


class DenseSeat:
    """The closed-loop dense phase of a hybrid demonstrator that seats a held part on a target's
    axis (the cup into the cup, the peg into the hole): ``act(state)`` for a
    :class:`~sphinx_lab.spec.DenseSegment`. A subclass says what it measures (:meth:`measure`) and
    sets the tolerances.

    It keeps its own commanded TCP position, starting at the last waypoint's, and moves it by at
    most :attr:`max_step` per control step, human-like Gaussian noise included. Each step it reads
    the held part's and the target's poses: the TCP target that puts the part's bottom centre on
    the target's axis is the *measured* TCP plus that xy error (stable under the arm's tracking
    lag on both backends). With a ``yaw`` at construction it also servos the top-down tool yaw by
    the measured yaw error, at most :attr:`max_turn` per step; without one the orientation stays
    the waypoint's.

    Phases: ``align`` (centre, and square, the part while hovering, :attr:`align_steps` steps in a
    row within tolerance), :attr:`descend_phase` (descend :attr:`descend` a step while the errors
    stay small or the part is already inside, never commanding more than 12 mm below the measured
    TCP, so a jam is not pushed through), ``release`` (open the gripper and wait
    :attr:`release_steps` steps), then ``None``.
    """

    max_step = 0.005
    """Largest TCP target translation per step (m)."""
    max_turn = 0.1
    """Largest TCP target rotation per step (rad): the waypoint controller's bound."""
    descend = 0.004
    """Descent per step (m) in the descending phase."""
    align_tol = 0.0015
    """``align`` ends after :attr:`align_steps` steps with the xy error below this (m) ..."""
    yaw_tol = float("inf")
    """... and the yaw error below this (rad; no bound without a yaw servo)."""
    align_steps = 3
    descend_tol = 0.003
    """The part only descends while the xy error is below this (m) and the yaw error below twice
    :attr:`yaw_tol`, until it is inside."""
    descend_phase = "lower"
    """The descending phase's name."""
    floor = 0.0
    """Height (m) of the target's floor above the target's origin."""
    inside_below = 0.0
    """The part counts as inside once its bottom is below this height (m) above the target's origin."""
    release_gap = 0.008
    """The part is let go with its bottom this far above the target's floor (m)."""
    release_steps = 10
    """Steps the gripper is given to open."""

    def __init__(
        self, start: Pose, rng: np.random.Generator, noise: float = 0.001, yaw: Optional[float] = None, turn_noise: float = 0.005
    ):
        self.p = start.pa.copy()
        self.q = start.qa.copy()
        self.yaw = None if yaw is None else float(yaw)
        self.rng = rng
        self.noise = float(noise)
        self.turn_noise = float(turn_noise)
        self.phase = "align"
        self.count = 0

    def measure(self, st: SimState) -> Tuple[np.ndarray, float, float]:
        """(the xy error from the held part's bottom centre to the target's axis (2,), the yaw
        error target - part (rad, 0 without a yaw servo), the part's bottom above the target's
        origin (m))."""
        raise NotImplementedError

    def __call__(self, st: SimState) -> Optional[Tuple[Pose, float]]:
        err, e_yaw, bottom = self.measure(st)
        ee = st.ee_pose.pa
        e = float(np.linalg.norm(err))
        want = self.p.copy()
        want[:2] = ee[:2] + err
        want_yaw = None if self.yaw is None else yaw_of(st.ee_pose.q) + e_yaw
        grip = 0.0
        if self.phase == "align":
            ok = e < self.align_tol and abs(e_yaw) < self.yaw_tol
            self.count = self.count + 1 if ok else 0
            if self.count >= self.align_steps:
                self.phase, self.count = self.descend_phase, 0
        if self.phase == self.descend_phase:
            stop_z = ee[2] + (self.floor + self.release_gap - bottom)  # the TCP height that puts the bottom there
            inside = bottom < self.inside_below
            if (e < self.descend_tol and abs(e_yaw) < 2 * self.yaw_tol) or inside:
                want[2] = max(self.p[2] - self.descend, stop_z, ee[2] - 0.012)
            if bottom <= self.floor + self.release_gap + 0.002 or (self.p[2] <= stop_z + 1e-4 and abs(ee[2] - stop_z) < 0.002):
                self.phase = "release"
        if self.phase == "release":
            want, want_yaw = self.p.copy(), self.yaw
            grip = 1.0
            self.count += 1
            if self.count > self.release_steps:
                return None
        d = want - self.p + self.rng.normal(0.0, self.noise, 3)
        self.p = self.p + clip_norm(d, self.max_step)
        if self.yaw is None:
            return Pose.from_arrays(self.p, self.q), grip
        turn = wrap_pi(want_yaw - self.yaw) + self.rng.normal(0.0, self.turn_noise)
        self.yaw += float(np.clip(turn, -self.max_turn, self.max_turn))
        return grasp_pose(self.p, self.yaw), grip


__all__ = [
    "HOME_QPOS",
    "GRIPPER_OPEN_WIDTH",
    "ROBOT_BASE_POS",
    "table_body",
    "cameras",
    "external_cameras",
    "wrist_camera",
    "CROP_MIN",
    "CROP_MAX",
    "yaw_of",
    "rot2d",
    "wrap_pi",
    "grasp_pose",
    "in_box",
    "uniform",
    "disc_point",
    "pick",
    "clip_norm",
    "DenseSeat",
]
