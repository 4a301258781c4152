"""The simulator-backend interface every backend implements (ManiSkill3, PyBullet).

A backend realizes a :class:`sphinx_lab.spec.TaskSpec` as a live scene with a Franka Panda and
offers exactly these operations, so that the recorder, evaluation and policies never touch a
simulator API::

    sim = make_backend("maniskill", tasks.get("can"), SimConfig())
    state = sim.reset(seed)                  # SimState: object poses, joints, ee pose, gripper
    obs = sim.capture()                      # Observation, rendered only when asked for
                                             # (+ obs.external_rgb with SimConfig(external_rgb=True))
    info = sim.apply(ee_target, gripper)     # one control step (absolute TCP target, world frame)
    rgb = sim.render_rgb("cam_left")         # one camera's RGB image now (docs, notebooks, debugging)
    sim.camera_info()                        # intrinsics + extrinsics of every camera
    sim.close()

Action meaning (identical on every backend): ``ee_target`` is the absolute world-frame TCP pose
to track, ``gripper`` is 1.0 open .. 0.0 closed.

What a backend reads from the task is declared on :class:`sphinx_lab.spec.TaskSpec` (its
docstring lists it). Errors a user can cause derive from :class:`sphinx_lab.errors.BackendError`:
:class:`IKError` and :class:`RenderUnavailableError`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any, Callable, Dict, Optional

import numpy as np

from sphinx_lab.errors import BackendError, ConfigError
from sphinx_lab.sim.render_device import RenderUnavailableError
from sphinx_lab.spec import Pose, SimState, TaskSpec

__all__ = [
    "BackendError",
    "IKError",
    "RenderUnavailableError",
    "SimConfig",
    "Observation",
    "StepInfo",
    "SimBackend",
    "register_backend",
    "backend_names",
    "make_backend",
]


class IKError(BackendError):
    """The arm cannot reach a commanded TCP target (inverse kinematics failed)."""


@dataclass
class SimConfig:
    """Settings shared by every simulator backend."""

    num_points: int = 2048
    """Fixed number of points N stored per step (FPS of the fused, cropped cloud)."""
    control_freq: int = 20
    """Control steps per second."""
    sim_freq: int = 100
    """Physics steps per second."""
    wrist_size: int = 96
    """Wrist camera image side (pixels); overrides the task's wrist camera resolution."""
    camera_size: Optional[int] = None
    """If set, overrides the external cameras' resolution (pixels per side)."""
    ik_tol: float = 0.01
    """An ee target whose IK solution misses by more than this (metres) is an IK failure."""
    raise_on_ik_failure: bool = False
    """Raise :class:`IKError` on an IK failure instead of only flagging it in :class:`StepInfo`."""
    external_rgb: bool = False
    """Also return each external camera's RGB image in :attr:`Observation.external_rgb`: the images
    :meth:`SimBackend.capture` renders for the cloud anyway (no second render), each equal to
    :meth:`SimBackend.render_rgb` of that camera. Off by default: no image is kept or copied."""

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Observation:
    """What the policies see at one step."""

    points_xyz: np.ndarray  # (N, 3) float32, world frame, cropped
    points_rgb: np.ndarray  # (N, 3) uint8
    points_count: int  # real points before padding/FPS to N
    wrist_rgb: np.ndarray  # (H, W, 3) uint8
    ee_pos: np.ndarray  # (3,)
    ee_quat: np.ndarray  # (4,) wxyz
    gripper: float  # 1 open .. 0 closed
    external_rgb: Optional[Dict[str, np.ndarray]] = None
    """Only with ``SimConfig.external_rgb``: camera name -> its (H, W, 3) uint8 image, for every
    external (world-mounted) camera, at the camera's resolution (``SimConfig.camera_size`` included)."""

    def proprio(self) -> np.ndarray:
        """(8,) ee pos, ee quat wxyz, gripper."""
        return np.concatenate([self.ee_pos, self.ee_quat, [self.gripper]]).astype(np.float32)


@dataclass
class StepInfo:
    ik_ok: bool = True
    ik_error: float = 0.0  # metres between the IK solution's TCP and the target


class SimBackend(ABC):
    """Abstract backend. See the module docstring."""

    name: str = ""

    def __init__(self, spec: TaskSpec, cfg: Optional[SimConfig] = None):
        self.spec = spec
        self.cfg = cfg or SimConfig()

    @abstractmethod
    def reset(self, seed: int) -> SimState:
        """Rebuild/reset the scene to ``spec.initial_state(seed)`` with the robot at home."""

    @abstractmethod
    def get_state(self) -> SimState: ...

    @abstractmethod
    def apply(self, ee_target: Pose, gripper: float) -> StepInfo:
        """Run one control step towards ``ee_target`` (world TCP pose) with ``gripper`` command."""

    @abstractmethod
    def capture(self) -> Observation:
        """Render the external cameras + wrist camera now; fused, cropped, FPS'd to N points (and,
        with ``SimConfig.external_rgb``, the external cameras' images from the same renders)."""

    @abstractmethod
    def camera_info(self) -> Dict[str, Any]:
        """JSON-able intrinsics (3x3) and extrinsics (cam2world 4x4, OpenCV axes) per camera."""

    @abstractmethod
    def render_rgb(self, camera: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of camera ``camera`` (a name from the spec's scene) right now,
        at the resolution the backend renders it (``SimConfig`` overrides included)."""

    def success(self) -> bool:
        return bool(self.spec.success(self.get_state()))

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_BACKENDS: Dict[str, Callable[..., SimBackend]] = {}


def register_backend(name: str):
    def deco(factory):
        _BACKENDS[name] = factory
        return factory

    return deco


BACKEND_MODULES = {"maniskill": "sphinx_lab.sim.maniskill", "pybullet": "sphinx_lab.sim.pybullet"}


def backend_names():
    return sorted(BACKEND_MODULES)


def make_backend(name: str, spec: TaskSpec, cfg: Optional[SimConfig] = None) -> SimBackend:
    """Create a backend by name (``maniskill`` or ``pybullet``)."""
    import importlib

    if name not in BACKEND_MODULES:
        raise ConfigError(f"unknown backend '{name}'; known backends: {', '.join(backend_names())}")
    if name not in _BACKENDS:
        importlib.import_module(BACKEND_MODULES[name])
    return _BACKENDS[name](spec, cfg)
