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
import os
import sys
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple, Type, TypeVar, Union

import numpy as np

from sphinx_lab.errors import ConfigError
from sphinx_lab.io import to_jsonable

ROBOT_BASE_POS = (-0.615, 0.0, 0.0)
"""Panda base position in the world frame (ManiSkill's table-scene placement)."""

PANDA_REST_QPOS: Tuple[float, ...] = (0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.04, 0.04)
"""Panda joint positions at ManiSkill's ``rest`` keyframe (7 arm joints in radians, 2 finger
joints in metres): the TCP sits at about (0.0, 0.0, 0.17) in the world, the tool points straight
down (``geometry.TOOL_DOWN``) and the gripper is open. The default :attr:`TaskSpec.home_qpos`."""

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
    Randomizations / Success Conditions* plus *Salient Points*. A task registers itself with
    :func:`register_task`.

    **The task <-> backend contract.** A simulator backend (``sphinx_lab.sim.*``) reads exactly
    these members of a spec, and nothing else:

    ============================  =================================================================
    :attr:`name`                  error messages; the ManiSkill env id ``SphinxLab-<Name>-v1``
    :attr:`max_steps`             the ManiSkill env's ``max_episode_steps``
    :attr:`home_qpos`             the Panda's joint positions at every ``reset``
    :meth:`scene`                 bodies, articulations, cameras and crop box to build
    :meth:`initial_state`         object poses, joint positions and articulation poses per seed
    :meth:`success`               ``SimBackend.success()`` and ManiSkill's ``evaluate()``
    ============================  =================================================================

    The recorder and evaluation also read :meth:`solve`, :meth:`demo_rng`,
    :attr:`demonstrator_version` and :meth:`spec_hash`. The robot base sits at
    :data:`ROBOT_BASE_POS` for every task (a convention, not a task attribute).
    """

    name: str = ""
    """Registry key (lower case, e.g. ``"can"``); also names the ManiSkill env ``SphinxLab-Can-v1``."""
    max_steps: int = 300
    """Control-step cap for one evaluation episode (and the ManiSkill env's ``max_episode_steps``)."""
    demonstrator_version: str = "1"
    """Bump when :meth:`solve` changes, so datasets recorded with the old demonstrator are told apart."""
    home_qpos: Tuple[float, ...] = PANDA_REST_QPOS
    """Panda joint positions at reset: 7 arm joints (radians) + 2 finger joints (metres). Every
    backend puts the robot here on ``reset`` and PyBullet's IK pulls its null space towards it."""

    def scene(self) -> Scene:
        """The static description of the scene (bodies, articulations, cameras, crop box)."""
        raise NotImplementedError

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        """The randomization: an initial state drawn with ``rng`` (backends call :meth:`initial_state`)."""
        raise NotImplementedError

    def success(self, state: SimState) -> bool:
        """Whether ``state`` solves the task."""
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
        blob = json.dumps(_rounded(to_jsonable(self.scene())), sort_keys=True).encode()
        return hashlib.sha256(blob + self.name.encode() + self.demonstrator_version.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------
# The task registry (``sphinx_lab.tasks.names()/get()`` read it)
# ----------------------------------------------------------------------------------------------

_TASKS: Dict[str, Type[TaskSpec]] = {}
_ON_REGISTER: List[Callable[[Type[TaskSpec]], None]] = []

T = TypeVar("T", bound=Type[TaskSpec])


class DuplicateTaskError(ConfigError):
    """Two different task classes registered the same name."""


def register_task(cls: T) -> T:
    """Class decorator: register a :class:`TaskSpec` subclass under its ``name``.

    ``sphinx_lab.tasks`` imports every module of its package, so a task file that uses this
    decorator is all a new task needs. Registering a second, different class under a taken name
    raises :class:`DuplicateTaskError`; re-running the same definition (same module and
    qualified name, e.g. a re-executed notebook cell or a reloaded module) replaces it, and the
    same file imported under a second module name (``tasks.can`` next to ``sphinx_lab.tasks.can``
    when the repository root is on ``sys.path``) keeps the first.
    """
    if not (isinstance(cls, type) and issubclass(cls, TaskSpec)):
        raise TypeError(f"@register_task decorates a TaskSpec subclass, not {cls!r}")
    name = cls.name
    if not name or not isinstance(name, str):
        raise ConfigError(f"task class {cls.__qualname__} needs a non-empty class attribute `name`")
    if len(cls.home_qpos) != 9:
        raise ConfigError(f"task '{name}': home_qpos must have 9 entries (7 arm + 2 finger joints), got {len(cls.home_qpos)}")
    old = _TASKS.get(name)
    if old is not None and (old.__module__, old.__qualname__) != (cls.__module__, cls.__qualname__):
        if old.__qualname__ == cls.__qualname__ and _source_file(old) is not None and _source_file(old) == _source_file(cls):
            return cls  # one file imported under two module names (``tasks.can`` from the repo root): keep the first
        raise DuplicateTaskError(
            f"task name '{name}' is taken by {old.__module__}.{old.__qualname__}; "
            f"give {cls.__module__}.{cls.__qualname__} another `name`"
        )
    _TASKS[name] = cls
    for hook in list(_ON_REGISTER):
        hook(cls)
    return cls


def _source_file(cls) -> Optional[str]:
    f = getattr(sys.modules.get(cls.__module__), "__file__", None)
    return os.path.realpath(f) if f else None


def unregister_task(name: str) -> None:
    """Remove task ``name`` from the registry (tests and notebooks; unknown names are ignored)."""
    _TASKS.pop(name, None)


def registered_tasks() -> Dict[str, Type[TaskSpec]]:
    """A copy of the registry: task name -> task class (use ``sphinx_lab.tasks.get`` for instances)."""
    return dict(_TASKS)


def on_task_registered(hook: Callable[[Type[TaskSpec]], None]) -> None:
    """Call ``hook(task_class)`` for every registered task now and for every one registered later
    (the ManiSkill backend registers its ``SphinxLab-<Task>-v1`` envs this way)."""
    _ON_REGISTER.append(hook)
    for cls in list(_TASKS.values()):
        hook(cls)


def _rounded(x):
    """JSON types of ``x`` (:func:`sphinx_lab.io.to_jsonable`) with floats rounded to 9 digits,
    so a spec hash does not change with the last bits of a computed coordinate."""
    if isinstance(x, dict):
        return {k: _rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_rounded(v) for v in x]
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
