"""PyBullet backend: realizes any :class:`sphinx_lab.spec.TaskSpec` with PyBullet, no Vulkan needed.

The scene (table, Panda, task bodies, drawer articulations) is built from the spec's primitives,
so a new task needs no PyBullet code. Everything the policies see follows the same contract as
the ManiSkill backend (:mod:`sphinx_lab.sim.base`):

* **Action**: an absolute world-frame TCP target each control step (``SimConfig.control_freq``),
  physics at ``SimConfig.sim_freq``; gripper 1 open .. 0 closed.
* **TCP**: the ManiSkill ``panda_hand_tcp`` frame, 0.1034 m below the hand. PyBullet's link 11
  ``panda_grasptarget`` sits 0.105 m below the hand, so the backend shifts it by 1.6 mm.
* **Home**: the spec's ``TaskSpec.home_qpos`` (by default ManiSkill's Panda keyframe ``rest``,
  :data:`sphinx_lab.spec.PANDA_REST_QPOS`).
* **Scene**: exactly the spec's bodies (the table is one of them), as on ManiSkill; no floor
  (a floor box in view costs TinyRenderer ~2.5 ms per image).
* **Cameras**: the spec's intrinsics (``CameraSpec.intrinsic()``) and extrinsics
  (``cam2world_cv()``; the wrist camera rides on the TCP at ``mount_pose``), rendered with
  TinyRenderer in DIRECT mode; the fused cloud is cropped to the spec's box and FPS'd to
  ``SimConfig.num_points``.

Pitfalls measured on a CPU-only machine (``docs/backends.md``, "Pitfalls handled in the PyBullet
backend" and "Measured facts") and how they are handled here:

* IK: ``maxNumIterations=100, residualThreshold=1e-5``, 9-entry null-space arrays, no
  ``currentPositions=``. IK runs in a second, robot-only physics client (seeded by resetting its
  joints to the measured ones), so checking the solution by forward kinematics never disturbs
  the simulated scene. A solution missing the target by more than ``SimConfig.ik_tol`` is an IK
  failure: the arm holds its previous joint targets (as ManiSkill's ``pd_ee_pose`` does), the
  failure is reported in :class:`StepInfo` and raised as :class:`IKError` if asked.
* The finger mimic joint is not enforced by PyBullet: a gear constraint (ratio -1, 500 N) couples
  them. The URDF's soft finger contact is removed, and ManiSkill's finger pad boxes and link
  masses are grafted in when ManiSkill is installed (see :meth:`PyBulletBackend._write_lowpoly_urdf`).
* Arm tracking: position motors with ``positionGain`` 0.05 lag a 1 cm/step line by ~16 mm at 20 Hz,
  as ManiSkill's ``pd_ee_pose`` does, so a waypoint takes about as many steps on both backends.
* IK getting stuck (a wrist joint at its limit) is retried once from the home posture.
* TinyRenderer samples pixel *corners*, so depth is back-projected on the corner grid
  (:data:`TINY_RENDERER_PIXEL_OFFSET`), not the pixel centres.
* Dynamic bodies collide as the convex hull of each shape, so tasks build concave objects from
  several shapes (a compound body, ``createCollisionShapeArray``).
* A prismatic joint is held by PyBullet's default velocity motor; it is replaced by a zero-target
  velocity motor whose force is the joint's friction.
* Grip force is 50 N per finger (pulling a drawer needs >= 40 N).
* ``saveState``/``restoreState`` is not exact with contacts, so every ``reset`` rebuilds the scene;
  a rebuilt scene with the same seed is bit-identical.
* The Panda's visual meshes (~100k triangles) are swapped for its collision meshes (~3.5k), because
  TinyRenderer's cost is set by the triangle count. External cameras also skip every link that can
  neither add a point to the cropped cloud nor hide one (the table, the robot base): the cloud is
  unchanged and each view costs ~40 % less.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab import geometry as G
from sphinx_lab.sim.base import BackendError, IKError, Observation, SimBackend, SimConfig, StepInfo, register_backend
from sphinx_lab.sim.pybullet_scene import (  # noqa: F401 (the Panda constants are re-exported)
    ARM_FORCES,
    ARM_JOINTS,
    FINGER_JOINTS,
    FINGER_MAX,
    MANISKILL_TCP_DEPTH,
    PYBULLET_TCP_DEPTH,
    TCP_LINK,
    PyBulletParams,
    PyBulletScene,
)
from sphinx_lab.sim.pybullet_support import (
    TINY_RENDERER_PIXEL_OFFSET,  # noqa: F401 (documented here, defined with the back-projection)
    _inverse,
    _wxyz,
    _xyzw,
    cropped_points,
    depth_from_zbuffer,
    gl_projection_matrix,
    gl_view_matrix,
)
from sphinx_lab.spec import ROBOT_BASE_POS, CameraSpec, Pose, SimState, TaskSpec


@register_backend("pybullet")
class PyBulletBackend(PyBulletScene, SimBackend):
    """A :class:`SimBackend` on PyBullet (DIRECT mode, TinyRenderer cameras). See the module docstring."""

    name = "pybullet"

    def __init__(self, spec: TaskSpec, cfg: Optional[SimConfig] = None, params: Optional[PyBulletParams] = None):
        super().__init__(spec, cfg)
        import pybullet
        import pybullet_data

        self.p = pybullet
        self.params = params or PyBulletParams()
        c = self.cfg
        if c.sim_freq % c.control_freq != 0:
            raise ValueError(f"sim_freq ({c.sim_freq}) must be a multiple of control_freq ({c.control_freq})")
        self._n_sub = c.sim_freq // c.control_freq
        self._scene = spec.scene()
        self._home = tuple(float(x) for x in spec.home_qpos)
        if len(self._home) != 9:
            raise ValueError(
                f"{type(spec).__name__}.home_qpos must have 9 entries (7 arm + 2 finger joints), got {len(self._home)}"
            )
        self._tmp = tempfile.mkdtemp(prefix="sphinx_pybullet_")
        self._urdf = self._write_lowpoly_urdf(os.path.join(pybullet_data.getDataPath(), "franka_panda", "panda.urdf"))
        self._mesh_files: Dict[tuple, str] = {}
        self._cid = pybullet.connect(pybullet.DIRECT)
        self._ik_cid = pybullet.connect(pybullet.DIRECT)  # robot-only client for IK + FK checks
        self._ik_robot = pybullet.loadURDF(self._urdf, ROBOT_BASE_POS, useFixedBase=True, physicsClientId=self._ik_cid)
        self._ik_limits()
        self._cameras = self._camera_specs()
        self._built = False
        self._step = 0

    # -- robot control -------------------------------------------------------------------------

    def _joint_positions(self) -> np.ndarray:
        st = self.p.getJointStates(self.robot, list(ARM_JOINTS + FINGER_JOINTS), physicsClientId=self._cid)
        return np.array([s[0] for s in st])

    @staticmethod
    def _tcp_from_link11(pos, orn_xyzw) -> Pose:
        link = Pose.from_arrays(pos, _wxyz(orn_xyzw))
        return link * Pose((0.0, 0.0, MANISKILL_TCP_DEPTH - PYBULLET_TCP_DEPTH))

    @staticmethod
    def _link11_from_tcp(tcp: Pose) -> Pose:
        return tcp * Pose((0.0, 0.0, PYBULLET_TCP_DEPTH - MANISKILL_TCP_DEPTH))

    def _fk(self, q_arm: np.ndarray) -> Pose:
        """TCP pose of the IK client's robot with its arm joints set to ``q_arm`` (7,)."""
        p, r, cid = self.p, self._ik_robot, self._ik_cid
        for j, v in zip(ARM_JOINTS, q_arm):
            p.resetJointState(r, j, float(v), 0.0, physicsClientId=cid)
        ls = p.getLinkState(r, TCP_LINK, computeForwardKinematics=True, physicsClientId=cid)
        return self._tcp_from_link11(ls[4], ls[5])

    def solve_ik(self, target: Pose, seed_q: Optional[np.ndarray] = None) -> Tuple[np.ndarray, float]:
        """IK for a world TCP ``target``: (arm joint solution (7,), TCP position error in metres).

        Runs in the robot-only IK client, seeded with ``seed_q`` (9,) (default: the measured joints).
        """
        p, r, cid = self.p, self._ik_robot, self._ik_cid
        q = self._joint_positions() if seed_q is None else np.asarray(seed_q, dtype=np.float64)
        for j, v in zip(ARM_JOINTS + FINGER_JOINTS, q):
            p.resetJointState(r, j, float(v), 0.0, physicsClientId=cid)
        link = self._link11_from_tcp(target)
        # 1) null-space IK (joint limits, pulled towards the rest pose) picks the arm configuration
        sol = p.calculateInverseKinematics(
            r,
            TCP_LINK,
            list(link.p),
            _xyzw(link.q),
            lowerLimits=list(self._lo),
            upperLimits=list(self._hi),
            jointRanges=list(self._range),
            restPoses=list(self._home),
            maxNumIterations=100,
            residualThreshold=1e-5,
            physicsClientId=cid,
        )
        sol = np.clip(np.asarray(sol[:7], dtype=np.float64), self._lo[:7], self._hi[:7])
        # 2) the rest-pose pull leaves a 1-5 mm bias, and PyBullet's default joint damping (0.1)
        #    stalls near a folded elbow; plain solves with light damping (1e-3), seeded from the
        #    solution, converge to ~0.01 mm without leaving that arm configuration
        err = ang = np.inf
        for it in range(4):
            reached = self._fk(sol)
            err = float(np.linalg.norm(reached.pa - target.pa))
            ang = float(G.quat_angle(reached.qa, target.qa))
            if (err < 1e-4 and ang < 1e-3) or it == 3:
                break
            ref = p.calculateInverseKinematics(
                r,
                TCP_LINK,
                list(link.p),
                _xyzw(link.q),
                jointDamping=[1e-3] * 9,
                maxNumIterations=100,
                residualThreshold=1e-5,
                physicsClientId=cid,
            )
            ref = np.clip(np.asarray(ref[:7], dtype=np.float64), self._lo[:7], self._hi[:7])
            if np.max(np.abs(ref - sol)) > 1.0:  # a jump to another configuration: keep the first one
                break
            sol = ref
        # an orientation miss counts too: 0.1 rad at a 10 cm lever arm ~ 1 cm
        return sol, max(err, 0.1 * ang)

    # -- SimBackend API --------------------------------------------------------------------------
    def reset(self, seed: int) -> SimState:
        self._build(int(seed))
        self._fps_rng = np.random.default_rng([int(seed), 0xF95])
        return self.get_state()

    def _need_built(self):
        if not self._built:
            raise RuntimeError("call reset(seed) before using the PyBullet backend")

    def get_state(self) -> SimState:
        self._need_built()
        p, cid = self.p, self._cid
        poses = {}
        for b in self._scene.bodies:
            if b.kind == "static":  # never moves; reported by neither backend
                continue
            bid, com, iq = self.bodies[b.name]
            pos, orn = p.getBasePositionAndOrientation(bid, physicsClientId=cid)
            T_wi = Pose.from_arrays(pos, _wxyz(orn))
            poses[b.name] = T_wi * _inverse(Pose.from_arrays(com, iq))
        joints, art_poses = {}, {}
        for name, (aid, a) in self.arts.items():
            joints[a.joint_name] = float(p.getJointState(aid, 0, physicsClientId=cid)[0])
            pos, orn = p.getBasePositionAndOrientation(aid, physicsClientId=cid)
            art_poses[name] = Pose.from_arrays(pos, _wxyz(orn))
        ls = p.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True, physicsClientId=cid)
        fingers = self._joint_positions()[7:]
        gripper = float(np.clip(fingers.sum() / (2 * FINGER_MAX), 0.0, 1.0))
        return SimState(
            object_poses=poses,
            joint_positions=joints,
            articulation_poses=art_poses,
            ee_pose=self._tcp_from_link11(ls[4], ls[5]),
            gripper=gripper,
            step=self._step,
        )

    def apply(self, ee_target: Pose, gripper: float) -> StepInfo:
        self._need_built()
        if not isinstance(ee_target, Pose):
            raise TypeError(f"ee_target must be a sphinx_lab.spec.Pose, got {type(ee_target).__name__}")
        if not np.all(np.isfinite(ee_target.pa)) or not np.all(np.isfinite(ee_target.qa)):
            raise ValueError(f"ee_target must be finite, got {ee_target}")
        sol, err = self.solve_ik(ee_target)
        if err > self.cfg.ik_tol:
            # the local solution is stuck (e.g. a wrist joint at its limit): try a solve seeded
            # from the home posture, which may pick another arm configuration
            sol2, err2 = self.solve_ik(ee_target, seed_q=np.asarray(self._home))
            if err2 < err:
                sol, err = sol2, err2
        ok = err <= self.cfg.ik_tol
        if ok:
            self._q_target = sol
        self._g_cmd = float(np.clip(gripper, 0.0, 1.0))
        self._motors()
        for _ in range(self._n_sub):
            self.p.stepSimulation(physicsClientId=self._cid)
        self._step += 1
        if not ok and self.cfg.raise_on_ik_failure:
            raise IKError(
                f"IK failed for TCP target p={np.round(ee_target.pa, 4).tolist()}: the best solution misses "
                f"by {err * 1000:.1f} mm (> ik_tol {self.cfg.ik_tol * 1000:.1f} mm); the target is probably "
                f"out of the Panda's reach"
            )
        return StepInfo(ik_ok=bool(ok), ik_error=float(err))

    # -- cameras --------------------------------------------------------------------------------
    def _cam2world(self, cam: CameraSpec) -> np.ndarray:
        if cam.mount == "world":
            return cam.cam2world_cv()
        ls = self.p.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True, physicsClientId=self._cid)
        return (self._tcp_from_link11(ls[4], ls[5]) * cam.mount_pose).matrix()

    def render(self, cam: CameraSpec) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render one camera: rgb (H, W, 3) uint8, depth (H, W) metres (0 = no hit), cam2world (4, 4)."""
        p = self.p
        K = cam.intrinsic()
        T = self._cam2world(cam)
        _, _, rgba, zbuf, _ = p.getCameraImage(
            cam.width,
            cam.height,
            viewMatrix=gl_view_matrix(T),
            projectionMatrix=gl_projection_matrix(K, cam.width, cam.height, cam.near, cam.far),
            renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK,
            physicsClientId=self._cid,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4)[..., :3]
        depth = depth_from_zbuffer(np.asarray(zbuf).reshape(cam.height, cam.width), cam.near, cam.far)
        return rgb, depth, T

    def render_rgb(self, camera: str) -> np.ndarray:
        """RGB image (H, W, 3) uint8 of the spec's camera named ``camera``, now (see :class:`SimBackend`)."""
        self._need_built()
        for cam in self._cameras:
            if cam.name == camera:
                return np.ascontiguousarray(self.render(cam)[0])
        raise KeyError(
            f"task '{self.spec.name}' has no camera '{camera}'; its cameras: {', '.join(c.name for c in self._cameras)}"
        )

    def capture_cloud(self, images: Optional[Dict[str, np.ndarray]] = None) -> Tuple[np.ndarray, np.ndarray]:
        """The fused, cropped cloud of the external cameras before FPS: xyz (M, 3), rgb (M, 3).

        Given a dict ``images``, it also fills it with each external camera's RGB image (H, W, 3)
        from the same render. That render then draws the whole scene, the links that cannot touch
        the cloud included (an image without the table would be no camera's view), so each image
        equals :meth:`render_rgb` and the cloud is the same as without ``images``."""
        self._need_built()
        views = []
        for cam in self._cameras:
            if cam.mount != "world":
                continue
            hidden = self._out_of_view(cam) if images is None else []
            self._set_visible(hidden, False)
            try:
                rgb, depth, T = self.render(cam)
            finally:
                self._set_visible(hidden, True)
            if images is not None:
                images[cam.name] = np.ascontiguousarray(rgb)
            views.append(cropped_points(depth, rgb, cam.intrinsic(), T, self._scene.crop_min, self._scene.crop_max))
        xyz = np.concatenate([v[0] for v in views], 0) if views else np.zeros((0, 3), np.float32)
        rgb = np.concatenate([v[1] for v in views], 0) if views else np.zeros((0, 3), np.uint8)
        return xyz, rgb

    def _visual_items(self) -> List[Tuple[int, int, List[Tuple[int, List[float]]]]]:
        """Every rendered link of the scene: (body id, link index, [(shape index, rgba), ...])."""
        p, cid = self.p, self._cid
        items: Dict[Tuple[int, int], List[Tuple[int, List[float]]]] = {}
        for i in range(p.getNumBodies(physicsClientId=cid)):
            bid = p.getBodyUniqueId(i, physicsClientId=cid)
            for vs in p.getVisualShapeData(bid, physicsClientId=cid):
                shapes = items.setdefault((bid, vs[1]), [])
                shapes.append((len(shapes), list(vs[7])))
        return [(b, l, sh) for (b, l), sh in items.items()]

    def _out_of_view(self, cam: CameraSpec) -> List[Tuple[int, int, List[Tuple[int, List[float]]]]]:
        """The links that can neither add a point to ``cam``'s cropped cloud nor hide one.

        A sight line from the eye to a point in the crop box stays inside the box spanned by the
        eye and the crop box, so a link whose bounding box misses that box is irrelevant to the
        cloud: TinyRenderer then skips it (the table under the crop box alone costs ~1.5 ms a view).
        """
        p, cid = self.p, self._cid
        lo = np.minimum(cam.eye, self._scene.crop_min)
        hi = np.maximum(cam.eye, self._scene.crop_max)
        out = []
        for item in self._render_items:
            a, b = p.getAABB(item[0], item[1], physicsClientId=cid)
            if np.any(np.asarray(b) < lo) or np.any(np.asarray(a) > hi):
                out.append(item)
        return out

    def _set_visible(self, items, visible: bool) -> None:
        for bid, link, shapes in items:
            for i, rgba in shapes:
                c = rgba if visible else [rgba[0], rgba[1], rgba[2], 0.0]
                self.p.changeVisualShape(bid, link, shapeIndex=i, rgbaColor=c, physicsClientId=self._cid)

    def capture(self) -> Observation:
        self._need_built()
        ext: Optional[Dict[str, np.ndarray]] = {} if self.cfg.external_rgb else None
        xyz, rgb = self.capture_cloud(ext)  # (M, 3), (M, 3)
        n = self.cfg.num_points
        if len(xyz) == 0:
            raise BackendError(
                f"task '{self.spec.name}': the cropped point cloud is empty; check the spec's crop box and cameras"
            )
        idx = G.fps(xyz, n, rng=self._fps_rng)  # (N,) random start, a per-episode stream as on ManiSkill
        xyz_n, rgb_n = xyz[idx], rgb[idx]
        wrist = self._scene.wrist_camera()
        if wrist is not None:
            cam = next(c for c in self._cameras if c.mount == "hand")
            wrist_rgb = self.render(cam)[0]
        else:
            s = self.cfg.wrist_size
            wrist_rgb = np.zeros((s, s, 3), np.uint8)
        st = self.get_state()
        return Observation(
            points_xyz=xyz_n.astype(np.float32),
            points_rgb=rgb_n.astype(np.uint8),
            points_count=int(len(xyz)),
            wrist_rgb=np.ascontiguousarray(wrist_rgb),
            ee_pos=st.ee_pose.pa,
            ee_quat=st.ee_pose.qa,
            gripper=st.gripper,
            external_rgb=ext,
        )

    def camera_info(self) -> Dict[str, Any]:
        """Per camera: ``intrinsic`` (3x3), ``cam2world_cv`` (4x4, now; the wrist camera moves),
        ``width``, ``height``, ``mount`` -- the same keys as the ManiSkill backend."""
        out = {}
        for cam in self._cameras:
            T = self._cam2world(cam) if self._built else cam.cam2world_cv() if cam.mount == "world" else None
            out[cam.name] = {
                "intrinsic": cam.intrinsic().tolist(),
                "cam2world_cv": None if T is None else T.tolist(),
                "width": cam.width,
                "height": cam.height,
                "mount": cam.mount,
            }
        return out

    def close(self) -> None:
        for cid in (getattr(self, "_cid", None), getattr(self, "_ik_cid", None)):
            if cid is not None:
                try:
                    self.p.disconnect(physicsClientId=cid)
                except Exception:  # already disconnected
                    pass
        self._cid = self._ik_cid = None
        self._built = False
        if getattr(self, "_tmp", None) and os.path.isdir(self._tmp):
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
