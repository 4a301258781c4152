"""Simulator-free task specification types.

A task (``tasks/can.py`` ...) describes its scene, cameras, randomization, success predicate and
scripted demonstrator with the types in this module only. Simulator backends
(``sphinx_lab.sim.maniskill``, ``sphinx_lab.sim.pybullet``) turn a :class:`TaskSpec` into a live
scene, so adding a task needs no backend code (N tasks + M backends, not N x M).

Conventions (shared by every backend):

* World frame: z up, the table top is the plane z = 0, the robot base sits at
  :data:`ROBOT_BASE_POS` facing +x.
* Poses are position (metres) + quaternion ``wxyz``.
* The end-effector pose is the Panda TCP (between the fingertips), tool z-axis pointing along the
  approach direction (down for a top grasp).
* Gripper: 1.0 = open, 0.0 = closed (the paper's convention).
* Cylinders and capsules have their axis along the shape's local **z** axis.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, is_dataclass
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

ROBOT_BASE_POS = (-0.615, 0.0, 0.0)
"""Panda base position in the world frame (ManiSkill's table-scene placement)."""

# ----------------------------------------------------------------------------------------------
# Poses
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Pose:
    """A rigid transform: position ``p`` (3,) in metres and unit quaternion ``q`` (4,) as wxyz."""

    p: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    q: Tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)

    @staticmethod
    def from_arrays(p, q=(1.0, 0.0, 0.0, 0.0)) -> "Pose":
        p = np.asarray(p, dtype=np.float64).reshape(3)
        q = np.asarray(q, dtype=np.float64).reshape(4)
        q = q / np.linalg.norm(q)
        return Pose(tuple(float(x) for x in p), tuple(float(x) for x in q))

    @property
    def pa(self) -> np.ndarray:
        return np.asarray(self.p, dtype=np.float64)

    @property
    def qa(self) -> np.ndarray:
        return np.asarray(self.q, dtype=np.float64)

    def matrix(self) -> np.ndarray:
        from sphinx_lab.geometry import quat_to_matrix

        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(self.qa)
        T[:3, 3] = self.pa
        return T

    def __mul__(self, other: "Pose") -> "Pose":
        from sphinx_lab.geometry import quat_mul, quat_to_matrix

        p = self.pa + quat_to_matrix(self.qa) @ other.pa
        return Pose.from_arrays(p, quat_mul(self.qa, other.qa))

    def transform_point(self, x) -> np.ndarray:
        from sphinx_lab.geometry import quat_to_matrix

        return quat_to_matrix(self.qa) @ np.asarray(x, dtype=np.float64) + self.pa


# ----------------------------------------------------------------------------------------------
# Scene primitives
# ----------------------------------------------------------------------------------------------

Color = Tuple[float, float, float, float]


@dataclass(frozen=True)
class Box:
    """A box with ``half_size`` (3,) placed at ``pose`` in its body frame."""

    half_size: Tuple[float, float, float]
    pose: Pose = Pose()
    color: Color = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class Cylinder:
    """A cylinder of ``radius`` and ``half_length`` along the local z axis, at ``pose``."""

    radius: float
    half_length: float
    pose: Pose = Pose()
    color: Color = (0.7, 0.7, 0.7, 1.0)


@dataclass(frozen=True)
class ConvexMesh:
    """A convex mesh (vertices (V,3), faces (F,3)), e.g. made with ``trimesh``; at ``pose``."""

    vertices: Tuple[Tuple[float, float, float], ...]
    faces: Tuple[Tuple[int, int, int], ...]
    pose: Pose = Pose()
    color: Color = (0.7, 0.7, 0.7, 1.0)

    @staticmethod
    def from_trimesh(mesh, pose: Pose = Pose(), color: Color = (0.7, 0.7, 0.7, 1.0)) -> "ConvexMesh":
        hull = mesh.convex_hull
        return ConvexMesh(
            vertices=tuple(tuple(float(c) for c in v) for v in hull.vertices),
            faces=tuple(tuple(int(c) for c in f) for f in hull.faces),
            pose=pose,
            color=color,
        )


Shape = Union[Box, Cylinder, ConvexMesh]


@dataclass(frozen=True)
class Body:
    """A rigid body made of one or more shapes (several shapes = a compound body).

    ``kind`` is ``"dynamic"`` (simulated), ``"static"`` (fixed to the world) or ``"kinematic"``.
    ``density`` is used when ``mass`` is None.
    """

    name: str
    shapes: Tuple[Shape, ...]
    kind: str = "dynamic"
    mass: Optional[float] = None
    density: float = 1000.0
    friction: float = 1.0
    restitution: float = 0.0
    pose: Pose = Pose()
    """Default pose (static bodies keep it; dynamic ones are re-placed by the randomization)."""


@dataclass(frozen=True)
class PrismaticArticulation:
    """A fixed base with one link on a prismatic joint (a cabinet with a drawer).

    The joint axis is expressed in the base frame; joint position 0 = closed, ``limit`` = fully
    open. ``joint_friction`` and ``damping`` resist the motion (no motor holds it shut).
    """

    name: str
    base_shapes: Tuple[Shape, ...]
    link_shapes: Tuple[Shape, ...]
    axis: Tuple[float, float, float] = (-1.0, 0.0, 0.0)
    limit: float = 0.25
    link_mass: float = 0.5
    joint_friction: float = 0.05
    damping: float = 1.0
    friction: float = 1.0
    pose: Pose = Pose()
    joint_name: str = "drawer"


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera. External cameras use ``eye``/``target``/``up`` in the world frame; the
    wrist camera (``mount="hand"``) uses ``mount_pose`` relative to the TCP frame, looking along
    its local +z axis with +y down (OpenCV convention)."""

    name: str
    width: int = 128
    height: int = 128
    fov_y_deg: float = 60.0
    near: float = 0.01
    far: float = 4.0
    eye: Tuple[float, float, float] = (0.0, 0.0, 1.0)
    target: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: Tuple[float, float, float] = (0.0, 0.0, 1.0)
    mount: str = "world"  # "world" or "hand"
    mount_pose: Pose = Pose()

    def intrinsic(self) -> np.ndarray:
        """3x3 pinhole intrinsic matrix (pixel centres at integer + 0.5)."""
        fy = 0.5 * self.height / np.tan(np.deg2rad(self.fov_y_deg) / 2)
        fx = fy
        return np.array([[fx, 0, self.width / 2.0], [0, fy, self.height / 2.0], [0, 0, 1.0]])

    def cam2world_cv(self) -> np.ndarray:
        """4x4 camera-to-world transform, OpenCV axes (x right, y down, z forward).

        Only for world-mounted cameras; hand cameras move with the robot.
        """
        from sphinx_lab.geometry import look_at_cv

        return look_at_cv(self.eye, self.target, self.up)


@dataclass(frozen=True)
class Scene:
    bodies: Tuple[Body, ...]
    articulations: Tuple[PrismaticArticulation, ...] = ()
    cameras: Tuple[CameraSpec, ...] = ()
    crop_min: Tuple[float, float, float] = (-0.35, -0.4, 0.005)
    crop_max: Tuple[float, float, float] = (0.35, 0.4, 0.5)
    """Workspace crop box in the world frame; ``crop_min[2] > 0`` crops the table away."""

    def external_cameras(self) -> List[CameraSpec]:
        return [c for c in self.cameras if c.mount == "world"]

    def wrist_camera(self) -> Optional[CameraSpec]:
        for c in self.cameras:
            if c.mount == "hand":
                return c
        return None


# ----------------------------------------------------------------------------------------------
# State, segments, specs
# ----------------------------------------------------------------------------------------------


@dataclass
class InitialState:
    """What a task's randomization produces for one seed."""

    object_poses: Dict[str, Pose]
    joint_positions: Dict[str, float] = field(default_factory=dict)
    articulation_poses: Dict[str, Pose] = field(default_factory=dict)


@dataclass
class SimState:
    """A snapshot of the simulator that task code may read (no simulator handles inside)."""

    object_poses: Dict[str, Pose]
    joint_positions: Dict[str, float]
    articulation_poses: Dict[str, Pose]
    ee_pose: Pose
    gripper: float  # measured opening in [0, 1] (1 = fully open)
    step: int = 0


@dataclass
class WaypointSegment:
    """Move the TCP to ``pose`` with the linear controller, then set the gripper.

    ``salient`` is the demonstrator's 3-D salient "click" (world frame) that this waypoint is
    anchored to; it must lie on the object's surface (it is matched to the captured cloud).
    """

    pose: Pose
    gripper: float
    salient: Tuple[float, float, float]
    name: str = ""


@dataclass
class DenseSegment:
    """A closed-loop dense phase. ``act(state) -> (ee_target Pose, gripper) or None`` is called
    every control step with the current :class:`SimState`; returning None ends the segment."""

    act: Callable[[SimState], Optional[Tuple[Pose, float]]]
    max_steps: int = 200
    name: str = "dense"


Segment = Union[WaypointSegment, DenseSegment]


class TaskSpec:
    """Base class of every task. Subclasses set the class attributes and implement the methods.

    The class docstring of a task follows ManiSkill's convention: *Task Description /
    Randomizations / Success Conditions* plus *Salient Points*.
    """

    name: str = ""
    max_steps: int = 300
    """Control-step cap for one evaluation episode."""
    demonstrator_version: str = "1"

    def scene(self) -> Scene:
        raise NotImplementedError

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        raise NotImplementedError

    def success(self, state: SimState) -> bool:
        raise NotImplementedError

    def solve(self, state: SimState, rng: np.random.Generator) -> List[Segment]:
        """Scripted hybrid demonstrator: the segments to execute from ``state``."""
        raise NotImplementedError

    # -- helpers ---------------------------------------------------------------------------
    def initial_state(self, seed: int) -> InitialState:
        """The deterministic initial state for ``seed`` (the same on every backend)."""
        return self.sample_initial_state(np.random.default_rng([int(seed), 0x5EED]))

    def demo_rng(self, seed: int) -> np.random.Generator:
        """The demonstrator's own RNG stream for ``seed`` (independent of the randomization)."""
        return np.random.default_rng([int(seed), 0xDE30])

    def spec_hash(self) -> str:
        """A short hash of the scene description, recorded in datasets for provenance."""
        blob = json.dumps(_jsonable(self.scene()), sort_keys=True).encode()
        return hashlib.sha256(blob + self.name.encode() + self.demonstrator_version.encode()).hexdigest()[:16]


def _jsonable(x):
    if is_dataclass(x):
        return {k: _jsonable(v) for k, v in asdict(x).items()}
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float):
        return round(x, 9)
    return x


def yaw_quat(yaw: float) -> Tuple[float, float, float, float]:
    """Quaternion (wxyz) of a rotation by ``yaw`` about world z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def check_segments(segments: Sequence[Segment]) -> None:
    for s in segments:
        if not isinstance(s, (WaypointSegment, DenseSegment)):
            raise TypeError(f"solve() returned {type(s).__name__}, expected WaypointSegment or DenseSegment")
