"""ManiSkill3 / SAPIEN backend: builds any :class:`sphinx_lab.spec.TaskSpec` as a ManiSkill env.

Two layers:

* :class:`SphinxLabEnv` (in :mod:`sphinx_lab.sim.maniskill_env`) is an ordinary ManiSkill
  ``BaseEnv`` that builds the spec's scene, cameras and randomization; every registered task gets
  an env ``SphinxLab-<Task>-v1``, so ManiSkill users can ``gym.make("SphinxLab-Can-v1")``.
* :class:`ManiSkillBackend` (registered as backend ``"maniskill"``) wraps such an env behind the
  simulator-free :class:`sphinx_lab.sim.base.SimBackend` interface: absolute world-frame TCP
  targets, on-demand capture of the fused/cropped cloud + wrist image, and IK-failure detection.

Conventions handled here (so task code never sees them): ManiSkill cylinders lie along local x
(spec cylinders along z); ``pd_ee_pose`` takes targets in the robot-base frame as intrinsic XYZ
Euler angles (transforms3d ``"rxyz"``, float64) and a gripper in [-1 closed, +1 open]; SAPIEN
cameras look along +x with z up, OpenCV cameras along +z with y down.
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np
import torch
import transforms3d

from sphinx_lab.geometry import fps, fuse_and_crop, quat_to_matrix
from sphinx_lab.sim.base import BackendError, IKError, Observation, SimBackend, SimConfig, StepInfo, register_backend
from sphinx_lab.sim.maniskill_env import _DEVICE, ENV_CLASSES, ENV_IDS, SphinxLabEnv, _from_ms, env_id  # noqa: F401 (it configures the render device; env names re-exported)
from sphinx_lab.spec import Pose, SimState, TaskSpec

# ----------------------------------------------------------------------------------------------
# The SimBackend
# ----------------------------------------------------------------------------------------------


@register_backend("maniskill")
class ManiSkillBackend(SimBackend):
    """ManiSkill3 backend for any task spec. See the module docstring.

    >>> sim = ManiSkillBackend(tasks.get("can"), SimConfig())
    >>> state = sim.reset(0); obs = sim.capture(); info = sim.apply(state.ee_pose, 1.0)
    """

    name = "maniskill"

    def __init__(self, spec: TaskSpec, cfg: Optional[SimConfig] = None):
        super().__init__(spec, cfg)
        c = self.cfg
        if c.sim_freq % c.control_freq:
            raise ValueError(f"sim_freq ({c.sim_freq}) must be a multiple of control_freq ({c.control_freq})")
        self.env = SphinxLabEnv(
            spec=spec,
            obs_mode="none",
            reward_mode="none",
            control_mode="pd_ee_pose",
            sim_backend=_DEVICE.sim_backend,
            render_backend=_DEVICE.render_backend,
            camera_size=c.camera_size,
            wrist_size=c.wrist_size,
            sim_config=dict(sim_freq=c.sim_freq, control_freq=c.control_freq),
        )
        self._scene = self.spec.scene()
        self._ext = [cam.name for cam in self._scene.external_cameras()]
        wc = self._scene.wrist_camera()
        self._wrist = wc.name if wc is not None else None
        self._arm = self.env.agent.controller.controllers["arm"]
        self._base_T = _from_ms(self.env.agent.robot.pose).matrix()
        self._qlimits = self.env.agent.robot.get_qlimits()[0].cpu().numpy().astype(np.float64)  # (dof, 2)
        self._fps_rng = np.random.default_rng(0)
        self._grip_cmd = 1.0

    # -- SimBackend -----------------------------------------------------------------------
    def reset(self, seed: int) -> SimState:
        self.env.reset(seed=int(seed))  # rebuilds the scene (SphinxLabEnv's reconfiguration_freq=1)
        self._arm = self.env.agent.controller.controllers["arm"]  # the rebuilt agent's controller
        self._fps_rng = np.random.default_rng([int(seed), 0xF95])
        self._grip_cmd = 1.0
        return self.get_state()

    def get_state(self) -> SimState:
        return self.env.sim_state()

    def _action(self, ee_target: Pose, gripper: float) -> np.ndarray:
        T = np.linalg.inv(self._base_T) @ ee_target.matrix()  # (4, 4) target in the robot-base frame
        euler = transforms3d.euler.mat2euler(T[:3, :3].astype(np.float64), axes="rxyz")
        g = 2.0 * float(np.clip(gripper, 0.0, 1.0)) - 1.0
        return np.array([*T[:3, 3], *euler, g], dtype=np.float32)

    def apply(self, ee_target: Pose, gripper: float) -> StepInfo:
        if not isinstance(ee_target, Pose):
            raise TypeError(f"ee_target must be a sphinx_lab.spec.Pose, got {type(ee_target).__name__}")
        a = self._action(ee_target, gripper)
        if not np.isfinite(a).all():
            raise ValueError(f"non-finite ee target {ee_target}")
        self.env.step(torch.from_numpy(a)[None])
        self._grip_cmd = float(gripper)
        info = self._ik_check(ee_target)
        if not info.ik_ok and self.cfg.raise_on_ik_failure:
            raise IKError(
                f"IK failed for TCP target p={np.round(ee_target.pa, 4).tolist()} "
                f"q={np.round(ee_target.qa, 4).tolist()} (error {info.ik_error:.4f} m); the target is out of "
                "the arm's reach or in collision with its joint limits: move it closer to the robot"
            )
        return info

    def _ik_check(self, ee_target: Pose) -> StepInfo:
        """Compare the TCP of the IK solution the controller chose with the target."""
        arm = self._arm
        failed = arm._target_qpos is arm._start_qpos  # ManiSkill's controller falls back to holding still
        kin = arm.kinematics
        q_full = self.env.agent.robot.get_qpos()[0, kin.pmodel_active_joint_indices].cpu().numpy().astype(np.float64)
        tq = arm._target_qpos.reshape(-1).cpu().numpy().astype(np.float64)
        # pinocchio's CLIK ignores joint limits; PhysX then stops the joint at its limit
        lim = self._qlimits[arm.active_joint_indices.cpu().numpy()]  # (7, 2)
        if (tq < lim[:, 0] - 1e-3).any() or (tq > lim[:, 1] + 1e-3).any():
            failed = True
        q_full[kin.pmodel_controlled_joint_indices.cpu().numpy()] = tq
        kin.pmodel.compute_forward_kinematics(q_full)
        p = kin.pmodel.get_link_pose(kin.end_link_idx)  # in the robot-base frame
        T = np.eye(4)
        T[:3, :3] = quat_to_matrix(np.asarray(p.q, dtype=np.float64))
        T[:3, 3] = p.p
        Tw = self._base_T @ T
        err = float(np.linalg.norm(Tw[:3, 3] - ee_target.pa))
        ok = (not failed) and err <= self.cfg.ik_tol
        return StepInfo(ik_ok=bool(ok), ik_error=err)

    def capture(self) -> Observation:
        env = self.env
        env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        sensors = env.scene.sensors
        for uid in self._ext + ([self._wrist] if self._wrist else []):
            sensors[uid].capture()
        views = []
        ext: Optional[Dict[str, np.ndarray]] = {} if self.cfg.external_rgb else None
        for uid in self._ext:
            s = sensors[uid]
            o = s.get_obs(rgb=True, depth=False, position=True, segmentation=False)
            pos = o["position"][0].cpu().numpy().astype(np.float64) / 1000.0  # (H, W, 3) OpenGL camera frame
            rgb = o["rgb"][0].cpu().numpy()[..., :3].astype(np.uint8)  # (H, W, 3)
            M = s.camera.get_model_matrix()[0].cpu().numpy().astype(np.float64)  # (4, 4) cam(GL) -> world
            valid = pos[..., 2] < 0  # background has z = 0
            xyz = pos @ M[:3, :3].T + M[:3, 3]
            xyz[~valid] = np.nan
            views.append((xyz, rgb))
            if ext is not None:  # the image the cloud is built from (a fresh array: astype copied it)
                ext[uid] = rgb
        xyz, rgb = fuse_and_crop(views, self._scene.crop_min, self._scene.crop_max)  # (M, 3)
        count = int(len(xyz))
        n = self.cfg.num_points
        if count == 0:
            raise BackendError(
                f"task '{self.spec.name}': the cropped point cloud is empty; check the spec's crop box and cameras"
            )
        idx = fps(xyz, n, rng=self._fps_rng)
        if self._wrist:
            w = sensors[self._wrist].get_obs(rgb=True, depth=False, position=False, segmentation=False)
            wrist = w["rgb"][0].cpu().numpy()[..., :3].astype(np.uint8)
        else:
            wrist = np.zeros((self.cfg.wrist_size, self.cfg.wrist_size, 3), np.uint8)
        st = self.get_state()
        return Observation(
            points_xyz=xyz[idx].astype(np.float32),
            points_rgb=rgb[idx],
            points_count=count,
            wrist_rgb=wrist,
            ee_pos=st.ee_pose.pa.copy(),
            ee_quat=st.ee_pose.qa.copy(),
            gripper=st.gripper,
            external_rgb=ext,
        )

    def camera_info(self) -> Dict[str, Any]:
        out = {}
        for uid, s in self.env.scene.sensors.items():
            p = s.get_params()
            gl = p["cam2world_gl"][0].cpu().numpy().astype(np.float64)
            cv = gl.copy()
            cv[:3, 1:3] *= -1  # OpenGL (y up, z back) -> OpenCV (y down, z forward)
            out[uid] = {
                "intrinsic": p["intrinsic_cv"][0].cpu().numpy().tolist(),
                "cam2world_cv": cv.tolist(),
                "width": int(s.config.width),
                "height": int(s.config.height),
                "mount": "hand" if uid == self._wrist else "world",
            }
        return out

    def render_rgb(self, camera: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of one of the spec's cameras right now (see :class:`SimBackend`)."""
        env = self.env
        if camera not in env.scene.sensors:
            raise KeyError(f"task '{self.spec.name}' has no camera '{camera}'; its cameras: {', '.join(env.scene.sensors)}")
        env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        s = env.scene.sensors[camera]
        s.capture()
        return (
            s.get_obs(rgb=True, depth=False, position=False, segmentation=False)["rgb"][0].cpu().numpy()[..., :3].astype(np.uint8)
        )

    def close(self) -> None:
        if getattr(self, "env", None) is not None:
            self.env.close()
            self.env = None
