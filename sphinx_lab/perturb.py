"""Evaluation-time perturbations: a task spec wrapped, never a task file edited.

The paper's generalization claims (its OOD table) move the camera, add visual distractors and put
the drawer at an unseen height. Here each of these is a field of :class:`PerturbConfig`, and
:func:`perturb` wraps any :class:`~sphinx_lab.spec.TaskSpec` in a :class:`PerturbedTask`. The
wrapper changes only what a backend reads (its :meth:`scene` and :meth:`initial_state`), so it runs
on every backend (N tasks + M backends, still):

* **viewpoint**: every external camera's eye turns about the vertical axis through its target by
  ``camera_azimuth_deg``, away from the robot (so a camera never swings into the arm; two cameras
  on either side of the workspace both turn towards its front), and tilts by
  ``camera_elevation_deg`` (its distance to the target kept).
  The cloud is fused in the world frame, so a waypoint policy sees the same scene from elsewhere;
  an image policy sees new pixels. The wrist camera rides on the hand and does not move.
* **distractors**: ``distractors`` extra boxes and cylinders with random sizes and colours, put on
  the table inside the task's crop box (so they land in the cloud), at least ``distractor_clearance``
  from every body of the task (its footprint included), fresh positions per episode. They are
  dynamic bodies: the arm can push them, as it could push a real cup.
* **task-parameter shifts**: ``shift`` moves named bodies or articulations of the initial state by
  a fixed (dx, dy, dz), e.g. ``{"cabinet": (0, 0, -0.06)}`` puts the drawer 6 cm lower than any
  training scene (its lift range is 6-14 cm).
* **colour shifts**: ``color_scale`` scales every body's colour (brighter or darker objects) and
  ``hue_shift_deg`` turns its hue; the robot keeps its own colours.

The unperturbed draw is kept: episode ``seed`` starts from the inner task's ``initial_state(seed)``
and the perturbation only adds to it (its own random stream, ``[seed, 0xD157, cfg.seed]``), so the
perturbed and the in-distribution evaluations of a policy are paired, episode by episode.

>>> from sphinx_lab import tasks
>>> spec = perturb(tasks.get("can"), PerturbConfig(camera_azimuth_deg=30, distractors=3))
>>> spec.name, len(spec.scene().bodies) - len(tasks.get("can").scene().bodies)
('can', 3)
"""

from __future__ import annotations

import colorsys
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab.errors import ConfigError
from sphinx_lab.spec import (
    ROBOT_BASE_POS,
    Body,
    Box,
    CameraSpec,
    Cylinder,
    InitialState,
    Pose,
    Scene,
    SimState,
    TaskSpec,
    yaw_quat,
)


@dataclass
class PerturbConfig:
    """What an evaluation changes about a task's scene. The defaults change nothing."""

    camera_azimuth_deg: float = 0.0
    """Turn every external camera about the vertical axis through its target by this many degrees,
    away from the robot (negative: towards it); never past the side facing the robot."""
    camera_elevation_deg: float = 0.0
    """Tilt every external camera's eye up (+) or down (-) about its target (degrees; its elevation stays within 5-85 degrees)."""
    distractors: int = 0
    """Number of distractor objects (random boxes and cylinders, random colours) put on the table."""
    distractor_clearance: float = 0.05
    """Smallest gap (metres) between a distractor's footprint and any task body's footprint."""
    distractor_size: Tuple[float, float] = (0.015, 0.03)
    """Range of a distractor's half size (metres): half extents of a box, radius and half height of a cylinder."""
    shift: Dict[str, Tuple[float, float, float]] = field(default_factory=dict)
    """Fixed (dx, dy, dz) offsets (metres) of named bodies or articulations in every initial state,
    e.g. ``{"cabinet": [0, 0, -0.06]}``: a task parameter moved outside its training range."""
    color_scale: float = 1.0
    """Scale of every task body's RGB colour (0.7 darker, 1.3 brighter; clipped to [0, 1])."""
    hue_shift_deg: float = 0.0
    """Turn every task body's hue by this many degrees."""
    seed: int = 0
    """Seed of the distractors' shapes and colours (fixed per config) and of their positions (with the episode's seed)."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> "PerturbConfig":
        """Raise :class:`ConfigError` on the first bad value."""
        for name in ("camera_azimuth_deg", "camera_elevation_deg", "distractor_clearance", "color_scale", "hue_shift_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f"perturb.{name} must be a finite number, got {v!r}")
        if isinstance(self.distractors, bool) or not isinstance(self.distractors, int) or not 0 <= self.distractors <= 20:
            raise ConfigError(f"perturb.distractors must be an integer in 0..20, got {self.distractors!r}")
        lo, hi = (float(x) for x in self.distractor_size)
        if not 0.005 <= lo <= hi <= 0.08:
            raise ConfigError(
                f"perturb.distractor_size must be (lo, hi) with 0.005 <= lo <= hi <= 0.08 m, got {self.distractor_size!r}"
            )
        if self.distractor_clearance < 0 or self.color_scale < 0:
            raise ConfigError("perturb.distractor_clearance and perturb.color_scale must be >= 0")
        for k, v in self.shift.items():
            if len(tuple(v)) != 3 or not all(math.isfinite(float(x)) for x in v):
                raise ConfigError(f"perturb.shift[{k!r}] must be three finite numbers (dx, dy, dz) in metres, got {v!r}")
        self.distractor_size = (lo, hi)
        self.shift = {str(k): tuple(float(x) for x in v) for k, v in self.shift.items()}
        return self

    @property
    def active(self) -> bool:
        """Whether this config changes anything (the default one does not)."""
        return self != PerturbConfig()

    def describe(self) -> str:
        """A short human-readable summary, e.g. ``azimuth +30°, 3 distractors`` (``none`` for the default)."""
        parts = []
        if self.camera_azimuth_deg:
            parts.append(f"azimuth {self.camera_azimuth_deg:+g}°")
        if self.camera_elevation_deg:
            parts.append(f"elevation {self.camera_elevation_deg:+g}°")
        if self.distractors:
            parts.append(f"{self.distractors} distractor{'s' * (self.distractors > 1)}")
        for k, (dx, dy, dz) in sorted(self.shift.items()):
            parts.append(f"{k} moved ({dx * 100:+.0f}, {dy * 100:+.0f}, {dz * 100:+.0f}) cm")
        if self.color_scale != 1.0:
            parts.append(f"colours x{self.color_scale:g}")
        if self.hue_shift_deg:
            parts.append(f"hue {self.hue_shift_deg:+g}°")
        return ", ".join(parts) or "none"


# ------------------------------------------------------------------------------------------------
# The pieces, each a pure function (tested on its own)
# ------------------------------------------------------------------------------------------------


def orbit_camera(cam: CameraSpec, azimuth_deg: float, elevation_deg: float, away_from=None) -> CameraSpec:
    """``cam`` with its eye turned about the vertical line through its target, then tilted; the
    eye-target distance is kept and the elevation stays within [5, 85] degrees.

    Without ``away_from`` a positive azimuth turns the eye counter-clockwise seen from above. With
    ``away_from`` (an xy point, the robot's base) a positive azimuth turns it *away* from that
    point, never past the side opposite to it (a camera does not swing into the arm)."""
    if cam.mount != "world" or (azimuth_deg == 0 and elevation_deg == 0):
        return cam
    eye, target = np.asarray(cam.eye, float), np.asarray(cam.target, float)
    v = eye - target  # (3,)
    r = float(np.linalg.norm(v))
    phi = math.atan2(v[1], v[0])
    if away_from is None:
        az = phi + math.radians(azimuth_deg)
    else:
        psi = math.atan2(away_from[1] - target[1], away_from[0] - target[0])  # the robot's direction
        d = (phi - psi + math.pi) % (2 * math.pi) - math.pi  # the eye's signed angle from it
        side = 1.0 if d >= 0 else -1.0
        d2 = min(max(abs(d) + math.radians(azimuth_deg), 0.0), math.pi)
        az = psi + side * d2
    el = math.atan2(v[2], math.hypot(v[0], v[1])) + math.radians(elevation_deg)
    el = min(max(el, math.radians(5.0)), math.radians(85.0))
    new = target + r * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    return dataclasses.replace(cam, eye=tuple(float(x) for x in new))


def shift_color(rgba, scale: float, hue_deg: float):
    """An RGBA colour with its RGB scaled by ``scale`` (clipped to [0, 1]) and its hue turned by ``hue_deg``."""
    r, g, b, a = (float(x) for x in rgba)
    if hue_deg:
        h, s, v = colorsys.rgb_to_hsv(r, g, b)
        r, g, b = colorsys.hsv_to_rgb((h + hue_deg / 360.0) % 1.0, s, v)
    return tuple(min(max(c * scale, 0.0), 1.0) for c in (r, g, b)) + (a,)


def _moved(p: Pose, d) -> Pose:
    return p if d is None else Pose(tuple(float(a + b) for a, b in zip(p.p, d)), p.q)


def _recolor_shape(s, scale: float, hue: float):
    return dataclasses.replace(s, color=shift_color(s.color, scale, hue))


def footprint_radius(shapes) -> float:
    """Radius (metres) of a disc about the body origin, in the xy plane, that holds every shape."""
    r = 0.0
    for s in shapes:
        off = math.hypot(*s.pose.p[:2])
        if isinstance(s, Box):
            ext = math.hypot(*s.half_size[:2])
        elif isinstance(s, Cylinder):
            ext = max(s.radius, s.half_length)  # either axis orientation
        else:  # ConvexMesh
            ext = max(math.hypot(v[0], v[1]) for v in s.vertices)
        r = max(r, off + ext)
    return r


def distractor_bodies(n: int, size: Tuple[float, float], rng: np.random.Generator) -> List[Body]:
    """``n`` small dynamic bodies, boxes or cylinders, with random sizes and random saturated colours."""
    out = []
    for i in range(n):
        h, s, v = rng.uniform(0, 1), rng.uniform(0.5, 1.0), rng.uniform(0.4, 1.0)
        color = colorsys.hsv_to_rgb(h, s, v) + (1.0,)
        if rng.uniform() < 0.5:
            half = tuple(float(x) for x in rng.uniform(size[0], size[1], size=3))
            shape = Box(half, color=color)
        else:
            shape = Cylinder(float(rng.uniform(*size)), float(rng.uniform(*size)), color=color)
        out.append(Body(f"distractor_{i}", (shape,), kind="dynamic", density=400.0))
    return out


def _half_height(body: Body) -> float:
    s = body.shapes[0]
    return float(s.half_size[2]) if isinstance(s, Box) else float(s.half_length)


Rect = Tuple[np.ndarray, np.ndarray, float, float, float]
"""A static support or wall seen from above: centre (2,), rotation (2, 2), half extents x / y, top height."""


def static_rects(bodies) -> List[Rect]:
    """The boxes (and cylinders, as squares) of the static bodies other than the table, from above."""
    out = []
    for b in bodies:
        if b.kind != "static" or b.name == "table":
            continue
        for s in b.shapes:
            T = (b.pose * s.pose).matrix()  # (4, 4)
            if isinstance(s, Box):
                hx, hy, hz = s.half_size
            elif isinstance(s, Cylinder):
                hx = hy = s.radius
                hz = s.half_length
            else:
                continue
            out.append((T[:2, 3].copy(), T[:2, :2].copy(), float(hx), float(hy), float(T[2, 3] + hz)))
    return out


def support_height(x: float, y: float, r: float, rects: List[Rect]) -> Optional[float]:
    """Table height (0) or the top of the static box a disc of radius ``r`` at (x, y) rests on
    entirely; None where it would straddle an edge (a wall, the rim of a plate)."""
    top = 0.0
    for c, R, hx, hy, z in rects:
        lx, ly = np.abs(R.T @ (np.array([x, y]) - c))  # the point in the box frame (2,)
        if lx <= hx - r and ly <= hy - r:
            top = max(top, z)
        elif math.hypot(max(lx - hx, 0.0), max(ly - hy, 0.0)) < r + 0.005:
            return None
    return top


def place_distractors(
    bodies: List[Body],
    obstacles: List[Tuple[float, float, float]],
    area: Tuple[Tuple[float, float], Tuple[float, float]],
    clearance: float,
    rng: np.random.Generator,
    supports: Optional[List[Rect]] = None,
    tries: int = 1000,
) -> Dict[str, Pose]:
    """Rest each body at a random xy inside ``area`` ((xmin, xmax), (ymin, ymax)), its footprint at
    least ``clearance`` from every obstacle disc (x, y, radius) and from the bodies placed before
    it, on the table or wholly on one of the static ``supports`` (:func:`support_height`). Raises
    :class:`ConfigError` when no free spot is found."""
    placed = list(obstacles)
    poses = {}
    for b in bodies:
        rad = footprint_radius(b.shapes)
        for _ in range(tries):
            x, y = rng.uniform(*area[0]), rng.uniform(*area[1])
            if not all(math.hypot(x - ox, y - oy) >= rad + orad + clearance for ox, oy, orad in placed):
                continue
            z = support_height(x, y, rad, supports or [])
            if z is not None:
                break
        else:
            raise ConfigError(
                f"no free spot for {b.name} after {tries} tries; use fewer distractors or a smaller distractor_clearance"
            )
        placed.append((x, y, rad))
        poses[b.name] = Pose((float(x), float(y), z + _half_height(b) + 1e-3), yaw_quat(float(rng.uniform(-math.pi, math.pi))))
    return poses


# ------------------------------------------------------------------------------------------------
# The wrapper
# ------------------------------------------------------------------------------------------------


class PerturbedTask(TaskSpec):
    """``inner`` with the scene and initial states changed as ``cfg`` says (see the module docstring).

    Its name, step cap, home pose, success predicate and demonstrator are the inner task's."""

    def __init__(self, inner: TaskSpec, cfg: PerturbConfig):
        self.inner, self.cfg = inner, cfg.validate()
        self.name, self.max_steps = inner.name, inner.max_steps
        self.home_qpos, self.demonstrator_version = inner.home_qpos, inner.demonstrator_version
        base = self._base = inner.scene()  # the inner scene, read once (its initial states use it per episode)
        rng = np.random.default_rng([int(cfg.seed), 0xD157])
        self._distractors = distractor_bodies(cfg.distractors, cfg.distractor_size, rng)
        names = {b.name for b in base.bodies} | {a.name for a in base.articulations}
        unknown = sorted(set(cfg.shift) - names)
        if unknown:
            raise ConfigError(f"perturb.shift names {unknown}, which task '{inner.name}' lacks; its bodies: {sorted(names)}")
        self._scene = self._build_scene(base)
        self._supports = static_rects(self._scene.bodies)

    def _build_scene(self, base: Scene) -> Scene:
        c = self.cfg
        bodies = tuple(
            dataclasses.replace(
                b,
                shapes=tuple(_recolor_shape(s, c.color_scale, c.hue_shift_deg) for s in b.shapes),
                pose=_moved(b.pose, c.shift.get(b.name)) if b.kind == "static" else b.pose,
            )
            for b in base.bodies
        )
        arts = tuple(
            dataclasses.replace(
                a,
                base_shapes=tuple(_recolor_shape(s, c.color_scale, c.hue_shift_deg) for s in a.base_shapes),
                link_shapes=tuple(_recolor_shape(s, c.color_scale, c.hue_shift_deg) for s in a.link_shapes),
            )
            for a in base.articulations
        )
        robot = ROBOT_BASE_POS[:2]
        cams = tuple(orbit_camera(cam, c.camera_azimuth_deg, c.camera_elevation_deg, robot) for cam in base.cameras)
        return dataclasses.replace(base, bodies=bodies + tuple(self._distractors), articulations=arts, cameras=cams)

    def scene(self) -> Scene:
        return self._scene

    def sample_initial_state(self, rng: np.random.Generator) -> InitialState:
        return self.inner.sample_initial_state(rng)

    def initial_state(self, seed: int) -> InitialState:
        st = self.inner.initial_state(seed)
        objs, arts = dict(st.object_poses), dict(st.articulation_poses)
        base = self._base
        for name, d in self.cfg.shift.items():  # static bodies were moved in the scene itself
            table = arts if name in arts else objs if name in objs else None
            if table is not None:
                table[name] = _moved(table[name], d)
        if self._distractors:
            rng = np.random.default_rng([int(seed), 0xD157, int(self.cfg.seed)])
            lo, hi = base.crop_min, base.crop_max
            m = 0.03
            area = ((lo[0] + m, hi[0] - m), (lo[1] + m, hi[1] - m))
            obstacles = self._obstacles(base, objs, arts)
            objs.update(place_distractors(self._distractors, obstacles, area, self.cfg.distractor_clearance, rng, self._supports))
        return InitialState(object_poses=objs, joint_positions=dict(st.joint_positions), articulation_poses=arts)

    def _obstacles(self, base: Scene, objs: Dict[str, Pose], arts: Dict[str, Pose]) -> List[Tuple[float, float, float]]:
        """Footprint discs (x, y, r) of the task's moving and kinematic bodies and its articulations
        (static bodies are supports or walls: :func:`static_rects`)."""
        out = []
        for b in base.bodies:
            if b.kind == "static":
                continue
            p = objs.get(b.name, self._scene_pose(b.name, b.pose)).p
            out.append((float(p[0]), float(p[1]), footprint_radius(b.shapes)))
        for a in base.articulations:
            p = arts.get(a.name, a.pose).p
            out.append((float(p[0]), float(p[1]), footprint_radius(a.base_shapes + a.link_shapes)))
        return out

    def _scene_pose(self, name: str, default: Pose) -> Pose:
        return next((b.pose for b in self._scene.bodies if b.name == name), default)

    def success(self, state: SimState) -> bool:
        return self.inner.success(state)

    def solve(self, state: SimState, rng: np.random.Generator):
        return self.inner.solve(state, rng)

    def __getattr__(self, name):  # task-specific helpers (e.g. ``handle_world``) of the inner task
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)


def perturb(spec: TaskSpec, cfg: Optional[PerturbConfig]) -> TaskSpec:
    """``spec`` itself when ``cfg`` changes nothing, else a :class:`PerturbedTask`."""
    if cfg is None or not cfg.active:
        return spec
    return PerturbedTask(spec, cfg)
