"""The ManiSkill3 side of the ManiSkill backend: :class:`SphinxLabEnv`, an ordinary ManiSkill
``BaseEnv`` that builds any :class:`sphinx_lab.spec.TaskSpec` from primitives (boxes, cylinders,
convex meshes, compound bodies, a prismatic-drawer articulation), a Panda *without* the stock
wrist-camera mesh (the wrist camera is mounted on the TCP link with no visual, so it costs nothing
to render; ``docs/backends.md``, "Measured facts": the 425k-triangle ``d415.stl`` makes every camera
2-3x slower on CPU), the spec's cameras and its initial-state randomization. Every registered task
(``sphinx_lab.tasks``, ``@register_task``) gets an env ``SphinxLab-<Task>-v1`` (:func:`env_id`),
also one registered after this module is imported, so ManiSkill users can
``gym.make("SphinxLab-Can-v1")``. :mod:`sphinx_lab.sim.maniskill` wraps it as a ``SimBackend``.

Conventions handled here (so task code never sees them): ManiSkill cylinders lie along local x
(spec cylinders along z); SAPIEN cameras look along +x with z up, OpenCV cameras along +z with y down.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from typing import Any, Dict, Optional

import numpy as np

from sphinx_lab.sim import render_device

_DEVICE = render_device.configure()  # must run before sapien / mani_skill are imported

import sapien  # noqa: E402
import torch  # noqa: E402
from gymnasium.utils import seeding  # noqa: E402
from mani_skill import PACKAGE_ASSET_DIR  # noqa: E402
from mani_skill.agents.registration import register_agent  # noqa: E402
from mani_skill.agents.robots.panda.panda import Panda  # noqa: E402
from mani_skill.envs.sapien_env import BaseEnv  # noqa: E402
from mani_skill.sensors.camera import CameraConfig  # noqa: E402
from mani_skill.utils.registration import register_env  # noqa: E402
from mani_skill.utils.structs.pose import Pose as MSPose  # noqa: E402
from mani_skill.utils.structs.types import SimConfig as MSSimConfig  # noqa: E402

from sphinx_lab import tasks as _tasks  # noqa: E402  (importing it registers the task files)
from sphinx_lab.geometry import matrix_to_quat  # noqa: E402
from sphinx_lab.spec import (
    ROBOT_BASE_POS,
    Body,
    Box,
    ConvexMesh,
    Cylinder,
    Pose,
    PrismaticArticulation,  # noqa: E402
    SimState,
    TaskSpec,
    on_task_registered,
)

# OpenCV camera axes (x right, y down, z forward) -> SAPIEN camera axes (x forward, y left, z up):
# the columns are SAPIEN's x, y, z written in OpenCV coordinates.
_CV_TO_SAPIEN = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
# spec cylinder (axis z) -> ManiSkill cylinder (axis x): rotate -90 deg about y, so local x maps to z
_CYL_FIX = Pose.from_arrays((0, 0, 0), (np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0))
_FINGER_OPEN = 0.04  # Panda finger joint position (metres) when fully open


def _sp(p: Pose) -> sapien.Pose:
    return sapien.Pose(p=np.asarray(p.p, dtype=np.float32), q=np.asarray(p.q, dtype=np.float32))


def _from_ms(pose) -> Pose:
    """A (batched, 1 env) ManiSkill Pose -> spec Pose."""
    raw = pose.raw_pose.detach().cpu().numpy().reshape(-1, 7)[0].astype(np.float64)
    return Pose.from_arrays(raw[:3], raw[3:])


def _cv_to_sapien_pose(T_cv: np.ndarray) -> sapien.Pose:
    """4x4 OpenCV camera pose -> SAPIEN camera pose (same optical centre, SAPIEN axes)."""
    R = T_cv[:3, :3] @ _CV_TO_SAPIEN
    return sapien.Pose(p=T_cv[:3, 3].astype(np.float32), q=matrix_to_quat(R).astype(np.float32))


def _shape_volume(s) -> float:
    if isinstance(s, Box):
        return 8.0 * float(np.prod(s.half_size))
    if isinstance(s, Cylinder):
        return float(np.pi * s.radius**2 * 2 * s.half_length)
    if isinstance(s, ConvexMesh):
        import trimesh

        return float(trimesh.Trimesh(np.asarray(s.vertices), np.asarray(s.faces)).convex_hull.volume)
    raise TypeError(f"unsupported shape {type(s).__name__}")


def _mesh_file(s: ConvexMesh) -> str:
    """Write a convex mesh to a content-addressed .obj in the temp dir (atomically); return its path."""
    import trimesh

    blob = np.asarray(s.vertices, dtype=np.float64).tobytes() + np.asarray(s.faces, dtype=np.int64).tobytes()
    d = os.path.join(tempfile.gettempdir(), "sphinx_lab_meshes")
    os.makedirs(d, exist_ok=True)
    path = os.path.join(d, hashlib.sha1(blob).hexdigest()[:16] + ".obj")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp.obj"
        trimesh.Trimesh(np.asarray(s.vertices), np.asarray(s.faces)).export(tmp)
        os.replace(tmp, path)
    return path


def _add_shapes(builder, shapes, density: float, material, collision: bool = True) -> None:
    """Add the spec shapes (collision + visual) to an actor or link builder."""
    for s in shapes:
        col = list(s.color)
        if isinstance(s, Box):
            if collision:
                builder.add_box_collision(pose=_sp(s.pose), half_size=s.half_size, material=material, density=density)
            builder.add_box_visual(pose=_sp(s.pose), half_size=s.half_size, material=sapien.render.RenderMaterial(base_color=col))
        elif isinstance(s, Cylinder):
            p = _sp(s.pose * _CYL_FIX)
            if collision:
                builder.add_cylinder_collision(
                    pose=p, radius=s.radius, half_length=s.half_length, material=material, density=density
                )
            builder.add_cylinder_visual(
                pose=p, radius=s.radius, half_length=s.half_length, material=sapien.render.RenderMaterial(base_color=col)
            )
        elif isinstance(s, ConvexMesh):
            f = _mesh_file(s)
            if collision:
                builder.add_convex_collision_from_file(f, pose=_sp(s.pose), material=material, density=density)
            builder.add_visual_from_file(f, pose=_sp(s.pose), material=sapien.render.RenderMaterial(base_color=col))
        else:
            raise TypeError(f"unsupported shape {type(s).__name__}; use Box, Cylinder or ConvexMesh")


def _density(shapes, mass: Optional[float], density: float) -> float:
    if mass is None:
        return density
    vol = sum(_shape_volume(s) for s in shapes)
    return float(mass) / vol


def _quat_x_to(axis) -> np.ndarray:
    """Quaternion (wxyz) rotating the unit x axis onto ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    x = np.array([1.0, 0.0, 0.0])
    c = float(np.dot(x, a))
    if c < -1 + 1e-9:
        return np.array([0.0, 0.0, 0.0, 1.0])  # 180 deg about z
    v = np.cross(x, a)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


# ----------------------------------------------------------------------------------------------
# A Panda that is cheap to render
# ----------------------------------------------------------------------------------------------


def _light_panda_urdf() -> str:
    """Write (once, atomically) a copy of ManiSkill's ``panda_v2.urdf`` whose link visuals are the
    low-poly collision meshes (about 200 triangles a link instead of ~30k), and return its path.

    Rendering on a CPU (lavapipe) costs in proportion to the triangles drawn, and the stock visual
    meshes dominate every camera image. Joints, collisions and inertias are unchanged."""
    import re
    import shutil

    src_dir = os.path.join(PACKAGE_ASSET_DIR, "robots", "panda")
    with open(os.path.join(src_dir, "panda_v2.urdf")) as f:
        xml = f.read()
    mesh_dir = os.path.join(src_dir, "franka_description", "meshes")
    grey = '<material name="sphinx_grey"><color rgba="0.92 0.92 0.92 1"/></material>'
    xml = re.sub(
        r'<mesh filename="franka_description/meshes/visual/(link\d|hand)\.glb"/>\s*</geometry>',
        lambda m: f'<mesh filename="{mesh_dir}/collision/{m.group(1)}.stl"/></geometry>{grey}',
        xml,
    )
    xml = xml.replace('filename="franka_description/', f'filename="{src_dir}/franka_description/')
    d = os.path.join(tempfile.gettempdir(), "sphinx_lab_assets")
    os.makedirs(d, exist_ok=True)
    path = os.path.join(d, f"panda_light_{hashlib.sha1(xml.encode()).hexdigest()[:10]}.urdf")
    if not os.path.exists(path):
        tmp = f"{path}.{os.getpid()}.tmp"
        with open(tmp, "w") as f:
            f.write(xml)
        os.replace(tmp, path)
        srdf = os.path.join(src_dir, "panda_v2.srdf")
        if os.path.exists(srdf):
            tmp = f"{path[:-5]}.srdf.{os.getpid()}.tmp"
            shutil.copyfile(srdf, tmp)
            os.replace(tmp, path[:-5] + ".srdf")
    return path


@register_agent()
class PandaLight(Panda):
    """ManiSkill's Panda with low-poly visuals and no wrist-camera mesh (see :func:`_light_panda_urdf`).
    The wrist camera is a sensor of :class:`SphinxLabEnv` mounted on the TCP link."""

    uid = "panda_sphinx_light"
    urdf_path = _light_panda_urdf()


# ----------------------------------------------------------------------------------------------
# The ManiSkill environment
# ----------------------------------------------------------------------------------------------


class SphinxLabEnv(BaseEnv):
    """A ManiSkill env built from a sphinx-lab task spec (see the module docstring).

    Pass ``spec=`` (a :class:`TaskSpec`) or use a registered subclass (``SphinxLab-Can-v1`` ...).
    ``camera_size`` / ``wrist_size`` override the spec's camera resolutions. The episode's
    initial state is ``spec.initial_state(seed)`` for the seed given to ``reset``.

    The Gym face (``docs/backends.md``, "The Gym face"):

    * every reset rebuilds the scene (ManiSkill's ``reconfiguration_freq=1``, a fraction of a
      second), so an episode depends on its seed and actions alone, not on the episodes the env ran
      before; pass ``reconfiguration_freq=0`` to trade that for faster resets;
    * seeding follows gymnasium: ``reset(seed=s)`` seeds ``env.np_random`` and builds the scene of
      seed ``s`` (``spec.initial_state(s)``, the very scene the sphinx-lab backend records for
      ``s``); an unseeded ``reset()`` draws a fresh episode seed from ``env.np_random`` (seeded from
      OS entropy until the first seeded reset), so it gives a new scene each time, and the
      sequence ``reset(seed=s), reset(), reset(), ...`` is reproducible. The episode's seed is
      ``env.unwrapped.episode_seed``;
    * in a state observation mode (``"state"``, ``"state_dict"``, ``"state+rgb"`` ...) ``extra``
      holds, besides ``tcp_pose``, the pose (position + wxyz quaternion, world frame) of every
      movable body (``obj_pose/<body>``) and of every articulation's root
      (``articulation_pose/<name>``), and every articulation's joint positions
      (``articulation_qpos/<name>``): what the task's scene randomizes. Image modes leave this
      privileged state out, as ManiSkill's own tasks do.
    """

    SUPPORTED_ROBOTS = ["panda_sphinx_light", "panda"]
    task_name: str = ""

    def __init__(
        self,
        *args,
        spec: Optional[TaskSpec] = None,
        camera_size: Optional[int] = None,
        wrist_size: Optional[int] = None,
        robot_uids="panda_sphinx_light",
        **kwargs,
    ):
        if spec is None:
            if not self.task_name:
                raise ValueError("SphinxLabEnv needs spec=<TaskSpec>, or use a registered env such as SphinxLab-Can-v1")
            spec = _tasks.get(self.task_name)
        self.task_spec = spec
        self.scene_spec = spec.scene()
        self._camera_size = camera_size
        self._wrist_size = wrist_size
        self._episode_init = None
        # rebuild the scene at every reset: PhysX keeps contact and solver state across a reset that
        # only moves bodies, so an episode would depend on the episodes before it (docs/backends.md)
        kwargs.setdefault("reconfiguration_freq", 1)
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        # BaseEnv.__init__ resets with seed 2022; forget that RNG so that the unseeded resets of a
        # new env draw from OS entropy (gymnasium's rule), as ManiSkill's own tasks vary
        self._np_random, self._np_random_seed = None, None

    def reset(self, seed=None, options=None):
        """ManiSkill's reset with gymnasium's seeding (see the class docstring): a seeded reset
        seeds ``self.np_random``; an unseeded one draws its episode seed from it, then resets as if
        that seed was given (so the scene is ``spec.initial_state(drawn seed)``)."""
        if seed is not None:
            first = seed[0] if np.iterable(seed) else seed
            self._np_random, self._np_random_seed = seeding.np_random(int(first))
        elif not (options and "reset_to_env_states" in options):
            seed = int(self.np_random.integers(2**31))
        return super().reset(seed=seed, options=options)

    @property
    def episode_seed(self) -> Optional[int]:
        """The seed of the current episode (its scene is ``spec.initial_state(episode_seed)``)."""
        return None if self._episode_seed is None else int(self._episode_seed[0])

    # -- configuration ---------------------------------------------------------------------
    @property
    def _default_sim_config(self):
        return MSSimConfig(sim_freq=100, control_freq=20)

    @property
    def _default_sensor_configs(self):
        out = []
        for c in self.scene_spec.external_cameras():
            w = h = self._camera_size or None
            out.append(
                CameraConfig(
                    c.name,
                    _cv_to_sapien_pose(c.cam2world_cv()),
                    w or c.width,
                    h or c.height,
                    fov=float(np.deg2rad(c.fov_y_deg)),
                    near=c.near,
                    far=c.far,
                )
            )
        wc = self.scene_spec.wrist_camera()
        if wc is not None:
            s = self._wrist_size
            out.append(
                CameraConfig(
                    wc.name,
                    _cv_to_sapien_pose(wc.mount_pose.matrix()),
                    s or wc.width,
                    s or wc.height,
                    fov=float(np.deg2rad(wc.fov_y_deg)),
                    near=wc.near,
                    far=wc.far,
                    mount=self.agent.tcp,
                )
            )
        return out

    @property
    def _default_human_render_camera_configs(self):
        cams = self.scene_spec.external_cameras()
        c = cams[0]
        return CameraConfig(
            "render_camera",
            _cv_to_sapien_pose(c.cam2world_cv()),
            256,
            256,
            fov=float(np.deg2rad(c.fov_y_deg)),
            near=c.near,
            far=c.far,
        )

    # -- building ---------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE_POS)))

    def _load_scene(self, options: dict):
        self.bodies: Dict[str, Any] = {}
        self.articulations: Dict[str, Any] = {}
        for b in self.scene_spec.bodies:
            self.bodies[b.name] = self._build_body(b)
        for a in self.scene_spec.articulations:
            self.articulations[a.name] = self._build_articulation(a)

    def _build_body(self, b: Body):
        mat = sapien.physx.PhysxMaterial(static_friction=b.friction, dynamic_friction=b.friction, restitution=b.restitution)
        builder = self.scene.create_actor_builder()
        _add_shapes(builder, b.shapes, _density(b.shapes, b.mass, b.density), mat)
        builder.initial_pose = _sp(b.pose)
        if b.kind == "static":
            return builder.build_static(name=b.name)
        if b.kind == "kinematic":
            return builder.build_kinematic(name=b.name)
        if b.kind == "dynamic":
            return builder.build(name=b.name)
        raise ValueError(f"body '{b.name}': kind must be 'dynamic', 'static' or 'kinematic', not '{b.kind}'")

    def _build_articulation(self, a: PrismaticArticulation):
        mat = sapien.physx.PhysxMaterial(static_friction=a.friction, dynamic_friction=a.friction, restitution=0.0)
        ab = self.scene.create_articulation_builder()
        base = ab.create_link_builder()
        base.set_name(f"{a.name}_base")
        _add_shapes(base, a.base_shapes, 1000.0, mat)
        link = ab.create_link_builder(base)
        link.set_name(f"{a.name}_{a.joint_name}")
        link.set_joint_name(a.joint_name)
        _add_shapes(link, a.link_shapes, _density(a.link_shapes, a.link_mass, 1000.0), mat)
        jp = sapien.Pose(p=[0, 0, 0], q=_quat_x_to(a.axis).astype(np.float32))  # joint x axis = spec axis
        link.set_joint_properties(
            "prismatic",
            limits=[[0.0, a.limit]],
            pose_in_parent=jp,
            pose_in_child=jp,
            friction=a.joint_friction,
            damping=a.damping,
        )
        ab.initial_pose = _sp(a.pose)
        return ab.build(name=a.name, fix_root_link=True)

    # -- episodes ---------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        seed = int(self._episode_seed[0]) if self._episode_seed is not None else 0
        init = self.task_spec.initial_state(seed)
        self._episode_init = init
        for name, pose in init.object_poses.items():
            if name not in self.bodies:
                raise KeyError(f"initial state names body '{name}', which the scene of task '{self.task_spec.name}' lacks")
            self.bodies[name].set_pose(MSPose.create_from_pq(p=[list(pose.p)], q=[list(pose.q)]))
            if self.bodies[name].px_body_type == "dynamic":
                self.bodies[name].set_linear_velocity(torch.zeros(1, 3))
                self.bodies[name].set_angular_velocity(torch.zeros(1, 3))
        for a in self.scene_spec.articulations:
            art = self.articulations[a.name]
            pose = init.articulation_poses.get(a.name, a.pose)
            art.set_root_pose(MSPose.create_from_pq(p=[list(pose.p)], q=[list(pose.q)]))
            q = float(init.joint_positions.get(a.joint_name, 0.0))
            art.set_qpos(torch.tensor([[q]], dtype=torch.float32))
            art.set_qvel(torch.zeros(1, 1))
        home = self.task_spec.home_qpos
        self.agent.robot.set_qpos(torch.tensor([list(home)], dtype=torch.float32))
        self.agent.robot.set_qvel(torch.zeros(1, len(home)))
        self.agent.robot.set_pose(sapien.Pose(p=list(ROBOT_BASE_POS)))

    # -- state and evaluation -----------------------------------------------------------------
    def sim_state(self) -> SimState:
        """The task-visible state (object poses, joints, TCP pose, measured gripper)."""
        objs = {b.name: _from_ms(self.bodies[b.name].pose) for b in self.scene_spec.bodies if b.kind != "static"}
        joints, art_poses = {}, {}
        for a in self.scene_spec.articulations:
            art = self.articulations[a.name]
            joints[a.joint_name] = float(art.get_qpos().reshape(-1)[0])
            art_poses[a.name] = _from_ms(art.root.pose)
        qpos = self.agent.robot.get_qpos().reshape(-1).cpu().numpy()
        grip = float(np.clip((qpos[-1] + qpos[-2]) / (2 * _FINGER_OPEN), 0.0, 1.0))
        return SimState(
            object_poses=objs,
            joint_positions=joints,
            articulation_poses=art_poses,
            ee_pose=_from_ms(self.agent.tcp.pose),
            gripper=grip,
            step=int(self.elapsed_steps.reshape(-1)[0]),
        )

    def evaluate(self):
        return {"success": torch.tensor([bool(self.task_spec.success(self.sim_state()))])}

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if self.obs_mode_struct.use_state:  # privileged state, as ManiSkill's tasks do: the scene's poses
            obs["obj_pose"] = {b.name: self.bodies[b.name].pose.raw_pose for b in self.scene_spec.bodies if b.kind != "static"}
            if self.scene_spec.articulations:
                obs["articulation_pose"] = {
                    a.name: self.articulations[a.name].root.pose.raw_pose for a in self.scene_spec.articulations
                }
                obs["articulation_qpos"] = {a.name: self.articulations[a.name].get_qpos() for a in self.scene_spec.articulations}
        return obs

    def compute_dense_reward(self, obs, action, info):
        return info["success"].float()

    def compute_normalized_dense_reward(self, obs, action, info):
        return info["success"].float()


def env_id(task: str) -> str:
    """The ManiSkill env id of task ``task``: ``SphinxLab-<Task>-v1`` (``peg_insert`` -> ``PegInsert``)."""
    return f"SphinxLab-{_camel(task)}-v1"


def _camel(task: str) -> str:
    return "".join(w[:1].upper() + w[1:] for w in re.split(r"[^0-9A-Za-z]+", task) if w)


ENV_IDS: Dict[str, str] = {}
"""Task name -> registered ManiSkill env id, one entry per registered task (kept up to date)."""
ENV_CLASSES: Dict[str, type] = {}
"""Task name -> the :class:`SphinxLabEnv` subclass registered for it."""


def _register_env(task_cls) -> None:
    """Register ``SphinxLab-<Task>-v1`` for a registered task class (once per task name)."""
    task = task_cls.name
    if task in ENV_IDS:
        return
    cls = type(
        f"SphinxLab{_camel(task)}Env",
        (SphinxLabEnv,),
        {"task_name": task, "__doc__": f"The sphinx-lab '{task}' task ({task_cls.__module__}.{task_cls.__qualname__})."},
    )
    ENV_CLASSES[task] = register_env(env_id(task), max_episode_steps=int(task_cls.max_steps))(cls)
    ENV_IDS[task] = env_id(task)


on_task_registered(_register_env)
