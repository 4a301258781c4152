"""The scene side of the PyBullet backend: the Panda and the spec's bodies and drawers built
from primitives, the low-poly URDF, motors and IK limits. :class:`PyBulletScene` is a mixin of
:class:`sphinx_lab.sim.pybullet.PyBulletBackend`; it holds no state of its own (the backend's
``__init__`` sets ``self.p``, ``self._cid``, ``self.params`` and the rest).
"""

from __future__ import annotations

import dataclasses
import os
import re
from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

import numpy as np

from sphinx_lab.sim.pybullet_support import (
    TINY_RENDERER_PIXEL_OFFSET,  # noqa: F401 (documented here, defined with the back-projection)
    _graft_link,
    _xyzw,
    compound_mass_props,
    maniskill_panda_urdf,
)
from sphinx_lab.spec import ROBOT_BASE_POS, Body, Box, CameraSpec, ConvexMesh, Cylinder, Pose, PrismaticArticulation

ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
TCP_LINK = 11
MANISKILL_TCP_DEPTH = 0.1034
"""Distance hand -> TCP in ManiSkill's ``panda_v2.urdf``."""
PYBULLET_TCP_DEPTH = 0.105
"""Distance hand -> ``panda_grasptarget`` (link 11) in ``pybullet_data``'s ``panda.urdf``."""
FINGER_MAX = 0.04
"""Finger joint travel (metres); the opening is twice this."""
ARM_FORCES = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
"""Joint torque limits (N m) of the Panda arm, from the URDF."""


@dataclass
class PyBulletParams:
    """PyBullet-specific physics settings (the shared ones are in :class:`SimConfig`)."""

    grip_force: float = 50.0
    """Maximum force of each finger motor (N); >= 40 N is needed to pull the drawer."""
    gear_force: float = 500.0
    """Maximum force of the gear constraint that keeps the two fingers symmetric (N). At 50 N a
    finger dragging on the table stalls while the other closes alone, shoving a thin handle."""
    finger_friction: float = 2.0
    """Lateral friction of the finger pads (ManiSkill's gripper material uses 2.0)."""
    spinning_friction: float = 0.001
    """Torsional friction of every task body (stops grasped objects from pivoting freely)."""
    arm_position_gain: float = 0.05
    """``positionGain`` of the arm joints' position motors. 0.05 reproduces ManiSkill's
    ``pd_ee_pose`` tracking: ~16 mm lag behind a 1.1 cm/step line at 20 Hz, ~1 mm after 5 hold steps."""
    arm_velocity_gain: float = 1.0
    """``velocityGain`` of the arm joints' position motors."""
    finger_position_gain: float = 0.2
    """``positionGain`` of the finger motors."""
    substeps: int = 2
    """Internal substeps per physics step (``numSubSteps``) for contact stability."""
    solver_iterations: int = 100
    """Constraint solver iterations per substep."""
    gravity: float = -9.81
    """Gravity along world z (m/s^2)."""


# ----------------------------------------------------------------------------------------------
# The backend
# ----------------------------------------------------------------------------------------------


class PyBulletScene:
    """Scene building for :class:`~sphinx_lab.sim.pybullet.PyBulletBackend` (a mixin)."""

    # -- assets --------------------------------------------------------------------------------
    def _write_lowpoly_urdf(self, src: str) -> str:
        """Write this backend's Panda: ``pybullet_data``'s URDF with

        * every visual mesh replaced by its collision mesh (low poly, for TinyRenderer speed);
        * the fingers' soft contact (``<contact>`` stiffness 3e4) removed, which let a 50 N grip
          sink 1.7 mm into objects and let held objects turn in the fingers;
        * if ManiSkill is installed, its ``panda_v2.urdf`` ``<inertial>`` blocks of the arm links and
          the hand (masses and centres of mass; PyBullet recomputes the inertia tensors from the
          collision shapes) and its finger collision boxes (flat rubber pads), so both backends
          simulate nearly the same robot. The fingers keep PyBullet's 0.1 kg: at ManiSkill's
          0.015 kg the gear-coupled fingers go unstable.
        """
        mesh_dir = os.path.join(os.path.dirname(src), "meshes")
        with open(src) as f:
            text = f.read()
        text = text.replace("package://meshes/visual/", "package://meshes/collision/")
        text = text.replace("package://meshes/", mesh_dir + os.sep)
        text = re.sub(r"\s*<contact>.*?</contact>", "", text, flags=re.S)
        ms = maniskill_panda_urdf()
        if ms is not None:
            with open(ms) as f:
                ms_text = f.read()
            for link in [f"panda_link{i}" for i in range(8)] + ["panda_hand"]:
                text = _graft_link(text, ms_text, link, inertial=True, collisions=False)
            for link in ("panda_leftfinger", "panda_rightfinger"):
                text = _graft_link(text, ms_text, link, inertial=False, collisions=True)
        dst = os.path.join(self._tmp, "panda_lowpoly.urdf")
        tmp = dst + ".tmp"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, dst)
        return dst

    def _mesh_file(self, shape: ConvexMesh) -> str:
        """An OBJ file for a convex mesh shape (written once per backend, atomically)."""
        key = (shape.vertices, shape.faces)
        if key not in self._mesh_files:
            path = os.path.join(self._tmp, f"mesh_{len(self._mesh_files)}.obj")
            lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in shape.vertices]
            lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in shape.faces]
            with open(path + ".tmp", "w") as f:
                f.write("\n".join(lines) + "\n")
            os.replace(path + ".tmp", path)
            self._mesh_files[key] = path
        return self._mesh_files[key]

    def _camera_specs(self) -> List[CameraSpec]:
        cams = []
        for cam in self._scene.cameras:
            if cam.mount == "hand":
                cam = dataclasses.replace(cam, width=self.cfg.wrist_size, height=self.cfg.wrist_size)
            elif self.cfg.camera_size is not None:
                cam = dataclasses.replace(cam, width=self.cfg.camera_size, height=self.cfg.camera_size)
            if cam.mount not in ("world", "hand"):
                raise ValueError(f"camera '{cam.name}': mount must be 'world' or 'hand', got '{cam.mount}'")
            cams.append(cam)
        return cams

    # -- scene building ------------------------------------------------------------------------
    def _shape_arrays(self, shapes: Sequence):
        """Collision + visual shape ids for a compound (one or more shapes, poses in the body frame)."""
        p, cid = self.p, self._cid
        kw_c: Dict[str, list] = dict(
            shapeTypes=[],
            halfExtents=[],
            radii=[],
            lengths=[],
            fileNames=[],
            meshScales=[],
            collisionFramePositions=[],
            collisionFrameOrientations=[],
        )
        for s in shapes:
            he, rad, ln, fn = [0.0, 0.0, 0.0], 0.0, 0.0, ""
            if isinstance(s, Box):
                t, he = p.GEOM_BOX, [float(x) for x in s.half_size]
            elif isinstance(s, Cylinder):
                t, rad, ln = p.GEOM_CYLINDER, float(s.radius), 2.0 * float(s.half_length)
            elif isinstance(s, ConvexMesh):
                t, fn = p.GEOM_MESH, self._mesh_file(s)
            else:
                raise TypeError(f"unsupported shape type {type(s).__name__}; use Box, Cylinder or ConvexMesh")
            kw_c["shapeTypes"].append(t)
            kw_c["halfExtents"].append(he)
            kw_c["radii"].append(rad)
            kw_c["lengths"].append(ln)
            kw_c["fileNames"].append(fn)
            kw_c["meshScales"].append([1.0, 1.0, 1.0])
            kw_c["collisionFramePositions"].append(list(s.pose.p))
            kw_c["collisionFrameOrientations"].append(_xyzw(s.pose.q))
        col = p.createCollisionShapeArray(physicsClientId=cid, **kw_c)
        kw_v = {k: v for k, v in kw_c.items() if not k.startswith("collisionFrame")}
        vis = p.createVisualShapeArray(
            visualFramePositions=kw_c["collisionFramePositions"],
            visualFrameOrientations=kw_c["collisionFrameOrientations"],
            physicsClientId=cid,
            **kw_v,
        )
        return col, vis

    def _color_shapes(self, body_id: int, link: int, shapes: Sequence) -> None:
        for i, s in enumerate(shapes):
            self.p.changeVisualShape(body_id, link, shapeIndex=i, rgbaColor=list(s.color), physicsClientId=self._cid)

    def _build(self, seed: int) -> None:
        p, cid, prm = self.p, self._cid, self.params
        init = self.spec.initial_state(seed)
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=1.0 / self.cfg.sim_freq,
            numSubSteps=prm.substeps,
            numSolverIterations=prm.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=cid,
        )
        p.setGravity(0, 0, prm.gravity, physicsClientId=cid)

        # robot
        self.robot = p.loadURDF(
            self._urdf, ROBOT_BASE_POS, useFixedBase=True, flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES, physicsClientId=cid
        )
        for j, q in zip(ARM_JOINTS + FINGER_JOINTS, self._home):
            p.resetJointState(self.robot, j, q, 0.0, physicsClientId=cid)
        gear = p.createConstraint(
            self.robot,
            FINGER_JOINTS[0],
            self.robot,
            FINGER_JOINTS[1],
            p.JOINT_GEAR,
            [1, 0, 0],
            [0, 0, 0],
            [0, 0, 0],
            physicsClientId=cid,
        )
        p.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=prm.gear_force, physicsClientId=cid)
        for j in FINGER_JOINTS:
            p.changeDynamics(self.robot, j, lateralFriction=prm.finger_friction, physicsClientId=cid)
        self._q_target = np.array(self._home[:7])
        self._g_cmd = 1.0
        self._motors()

        # task bodies
        self.bodies: Dict[str, Tuple[int, np.ndarray, np.ndarray]] = {}
        for b in self._scene.bodies:
            if b.kind not in ("dynamic", "static", "kinematic"):
                raise ValueError(f"body '{b.name}': kind must be dynamic, static or kinematic, got '{b.kind}'")
            pose = init.object_poses.get(b.name, b.pose)
            self.bodies[b.name] = self._make_body(b, pose)
        missing = set(init.object_poses) - {b.name for b in self._scene.bodies}
        if missing:
            raise ValueError(f"initial state places unknown bodies {sorted(missing)}; every name must be a scene body")

        # articulations
        self.arts: Dict[str, Tuple[int, PrismaticArticulation]] = {}
        for a in self._scene.articulations:
            self._make_articulation(
                a, init.articulation_poses.get(a.name, a.pose), float(init.joint_positions.get(a.joint_name, 0.0))
            )
        self._step = 0
        self._built = True
        self._render_items = self._visual_items()

    def _make_body(self, b: Body, pose: Pose) -> Tuple[int, np.ndarray, np.ndarray]:
        """Create a rigid body at ``pose``; returns (body id, centre of mass (3,), inertial quat (4,))."""
        p, cid = self.p, self._cid
        col, vis = self._shape_arrays(b.shapes)
        static = b.kind != "dynamic"
        if static:
            mass, com, inertia, iq = 0.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0])
        else:
            mass, com, inertia, iq = compound_mass_props(b.shapes, b.mass, b.density)
        # createMultiBody places the body (link) frame; getBasePositionAndOrientation reports the
        # inertial frame (body frame * (com, iq)), which get_state converts back.
        bid = p.createMultiBody(
            baseMass=mass,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=list(pose.p),
            baseOrientation=_xyzw(pose.q),
            baseInertialFramePosition=list(com),
            baseInertialFrameOrientation=_xyzw(iq),
            physicsClientId=cid,
        )
        kw = dict(lateralFriction=b.friction, restitution=b.restitution, physicsClientId=cid)
        if not static:
            kw.update(localInertiaDiagonal=list(inertia), spinningFriction=self.params.spinning_friction)
        p.changeDynamics(bid, -1, **kw)
        self._color_shapes(bid, -1, b.shapes)
        return bid, com, iq

    def _make_articulation(self, a: PrismaticArticulation, pose: Pose, q0: float) -> None:
        p, cid = self.p, self._cid
        axis = np.asarray(a.axis, dtype=np.float64)
        if np.linalg.norm(axis) < 1e-9:
            raise ValueError(f"articulation '{a.name}': joint axis must be non-zero")
        axis = axis / np.linalg.norm(axis)
        bcol, bvis = self._shape_arrays(a.base_shapes)
        lcol, lvis = self._shape_arrays(a.link_shapes)
        _, com, inertia, iq = compound_mass_props(a.link_shapes, a.link_mass, 1000.0)
        aid = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=bcol,
            baseVisualShapeIndex=bvis,
            basePosition=[float(x) for x in pose.p],
            baseOrientation=_xyzw(pose.q),
            linkMasses=[a.link_mass],
            linkCollisionShapeIndices=[lcol],
            linkVisualShapeIndices=[lvis],
            linkPositions=[[0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1]],
            linkInertialFramePositions=[list(com)],
            linkInertialFrameOrientations=[_xyzw(iq)],
            linkParentIndices=[0],
            linkJointTypes=[p.JOINT_PRISMATIC],
            linkJointAxis=[list(axis)],
            physicsClientId=cid,
        )
        p.changeDynamics(
            aid,
            0,
            jointLowerLimit=0.0,
            jointUpperLimit=float(a.limit),
            jointLimitForce=1e4,
            jointDamping=float(a.damping),
            localInertiaDiagonal=list(inertia),
            lateralFriction=a.friction,
            linearDamping=0.0,
            angularDamping=0.0,
            physicsClientId=cid,
        )
        p.changeDynamics(aid, -1, lateralFriction=a.friction, physicsClientId=cid)
        self._color_shapes(aid, -1, a.base_shapes)
        self._color_shapes(aid, 0, a.link_shapes)
        # replace the default velocity motor (which holds the joint) by joint friction
        p.setJointMotorControl2(
            aid, 0, p.VELOCITY_CONTROL, targetVelocity=0.0, force=float(a.joint_friction), physicsClientId=cid
        )
        p.resetJointState(aid, 0, q0, 0.0, physicsClientId=cid)
        self.arts[a.name] = (aid, a)

    # -- robot control -------------------------------------------------------------------------
    def _ik_limits(self) -> None:
        p = self.p
        lo, hi = [], []
        for j in ARM_JOINTS + FINGER_JOINTS:
            info = p.getJointInfo(self._ik_robot, j, physicsClientId=self._ik_cid)
            lo.append(info[8])
            hi.append(info[9])
        self._lo, self._hi = np.array(lo), np.array(hi)
        self._range = self._hi - self._lo

    def _motors(self) -> None:
        p, prm = self.p, self.params
        p.setJointMotorControlArray(
            self.robot,
            list(ARM_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=list(self._q_target),
            targetVelocities=[0.0] * 7,
            forces=list(ARM_FORCES),
            positionGains=[prm.arm_position_gain] * 7,
            velocityGains=[prm.arm_velocity_gain] * 7,
            physicsClientId=self._cid,
        )
        g = float(np.clip(self._g_cmd, 0.0, 1.0)) * FINGER_MAX
        p.setJointMotorControlArray(
            self.robot,
            list(FINGER_JOINTS),
            p.POSITION_CONTROL,
            targetPositions=[g, g],
            forces=[prm.grip_force] * 2,
            positionGains=[prm.finger_position_gain] * 2,
            physicsClientId=self._cid,
        )
