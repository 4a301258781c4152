"""Helpers of the PyBullet backend that hold no simulator state: quaternion order, GL camera
matrices and TinyRenderer's depth back-projection, compound-body mass properties, and grafting
ManiSkill's Panda links into PyBullet's URDF. :mod:`sphinx_lab.sim.pybullet` uses them.
"""

from __future__ import annotations

import os
import re
from typing import List, Optional, Sequence, Tuple

import numpy as np

from sphinx_lab import geometry as G
from sphinx_lab.spec import Box, ConvexMesh, Cylinder, Pose

TINY_RENDERER_PIXEL_OFFSET = (0.0, 1.0)
"""Where TinyRenderer samples pixel (u, v) of the returned (top row first) image, as offsets
(du, dv): the ray through (u + 0, v + 1). It samples pixel corners in OpenGL's bottom-up rows,
which become the lower-left corners after the flip to top-down rows. The usual centre sampling
(+0.5, +0.5) would bias points by 2-3 mm (measured in ``tests/test_pybullet.py``)."""


def _xyzw(q_wxyz) -> List[float]:
    w, x, y, z = (float(c) for c in q_wxyz)
    return [x, y, z, w]


def _wxyz(q_xyzw) -> np.ndarray:
    x, y, z, w = q_xyzw
    return np.array([w, x, y, z], dtype=np.float64)


def gl_view_matrix(cam2world_cv: np.ndarray) -> List[float]:
    """PyBullet view matrix (column-major list of 16) from an OpenCV-axes camera-to-world pose."""
    T_gl = cam2world_cv @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL camera: y up, z backwards
    view = np.linalg.inv(T_gl)
    return view.flatten(order="F").tolist()


def gl_projection_matrix(K: np.ndarray, width: int, height: int, near: float, far: float) -> List[float]:
    """PyBullet projection matrix (column-major list of 16) from a pinhole intrinsic matrix ``K``."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.array(
        [
            [2 * fx / width, 0.0, 1.0 - 2 * cx / width, 0.0],
            [0.0, 2 * fy / height, 2 * cy / height - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return P.flatten(order="F").tolist()


def depth_from_zbuffer(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric z-depth (H, W) from an OpenGL depth buffer in [0, 1]; the far plane becomes 0 (no hit)."""
    zbuf = np.asarray(zbuf, dtype=np.float64)
    depth = far * near / (far - (far - near) * zbuf)
    depth[zbuf >= 1.0 - 1e-7] = 0.0
    return depth


def backproject_tiny(depth: np.ndarray, K: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
    """:func:`sphinx_lab.geometry.backproject_depth` on TinyRenderer's sampling grid: world points
    (H, W, 3), NaN where there is no hit. The per-axis offsets of :data:`TINY_RENDERER_PIXEL_OFFSET`
    are folded into the principal point, so the shared helper runs with ``pixel_offset=0``."""
    du, dv = TINY_RENDERER_PIXEL_OFFSET
    K = np.array(K, dtype=np.float64)
    K[0, 2] -= du
    K[1, 2] -= dv
    return G.backproject_depth(depth, K, cam2world, pixel_offset=0.0)


def cropped_points(
    depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, cam2world: np.ndarray, crop_min, crop_max
) -> Tuple[np.ndarray, np.ndarray]:
    """World points (M, 3) float32 and colours (M, 3) uint8 of one view inside the crop box.

    The same result as :func:`backproject_tiny` followed by :func:`sphinx_lab.geometry.fuse_and_crop`
    (row-major pixel order), computed on the pixels with a hit only: with the table skipped, most
    pixels of an external view are background."""
    v, u = np.nonzero(depth > 0)  # (M,) rows, cols of the pixels with a hit
    z = depth[v, u]
    du, dv = TINY_RENDERER_PIXEL_OFFSET
    pc = np.stack([(u + du - K[0, 2]) / K[0, 0] * z, (v + dv - K[1, 2]) / K[1, 1] * z, z], axis=1)  # (M, 3) camera
    pw = pc @ cam2world[:3, :3].T + cam2world[:3, 3]  # (M, 3) world
    keep = (pw >= np.asarray(crop_min)).all(1) & (pw <= np.asarray(crop_max)).all(1)
    return pw[keep].astype(np.float32), np.asarray(rgb)[v[keep], u[keep]].astype(np.uint8)


def _shape_mass_props(shape) -> Tuple[float, np.ndarray, np.ndarray]:
    """Volume, centroid (3,) and inertia tensor about the centroid per unit density (3, 3), in the
    body frame (i.e. with the shape's ``pose`` applied)."""
    if isinstance(shape, Box):
        hx, hy, hz = shape.half_size
        vol = 8 * hx * hy * hz
        I = vol / 3.0 * np.diag([hy * hy + hz * hz, hx * hx + hz * hz, hx * hx + hy * hy])
        c = np.zeros(3)
    elif isinstance(shape, Cylinder):
        r, h = shape.radius, 2 * shape.half_length
        vol = np.pi * r * r * h
        ixx = vol * (3 * r * r + h * h) / 12.0
        I = np.diag([ixx, ixx, vol * r * r / 2.0])
        c = np.zeros(3)
    elif isinstance(shape, ConvexMesh):
        import trimesh

        m = trimesh.Trimesh(np.asarray(shape.vertices), np.asarray(shape.faces), process=True)
        m = m.convex_hull
        vol = float(m.volume)
        c = np.asarray(m.center_mass, dtype=np.float64)
        I = np.asarray(m.moment_inertia, dtype=np.float64)  # about the centroid, density 1
    else:
        raise TypeError(f"unsupported shape type {type(shape).__name__}; use Box, Cylinder or ConvexMesh")
    R = G.quat_to_matrix(shape.pose.qa)
    return vol, R @ c + shape.pose.pa, R @ I @ R.T


def compound_mass_props(shapes: Sequence, mass: Optional[float], density: float):
    """Mass, centre of mass (3,), principal inertia (3,) and principal-axes quaternion (wxyz) of a
    compound body (body frame)."""
    props = [_shape_mass_props(s) for s in shapes]
    vols = np.array([v for v, _, _ in props])
    vtot = float(vols.sum())
    if vtot <= 0:
        raise ValueError("a body's shapes have zero volume; give every shape a positive size")
    com = sum(v * c for v, c, _ in props) / vtot
    I = np.zeros((3, 3))
    for v, c, Ic in props:  # parallel-axis theorem, per unit density
        d = c - com
        I += Ic + v * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    m = float(mass) if mass is not None else density * vtot
    I *= m / vtot
    evals, evecs = np.linalg.eigh(I)
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] *= -1
    return m, com, np.maximum(evals, 1e-9), G.matrix_to_quat(evecs)


def maniskill_panda_urdf() -> Optional[str]:
    """Path of ManiSkill's ``panda_v2.urdf`` if ManiSkill is installed (found without importing it,
    which would load torch and SAPIEN), else None."""
    import importlib.util

    try:
        spec = importlib.util.find_spec("mani_skill")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    path = os.path.join(list(spec.submodule_search_locations)[0], "assets", "robots", "panda", "panda_v2.urdf")
    return path if os.path.exists(path) else None


def _link_block(text: str, link: str) -> Optional[re.Match]:
    return re.search(r'<link name="%s">.*?</link>' % re.escape(link), text, flags=re.S)


def _graft_link(dst: str, src: str, link: str, inertial: bool, collisions: bool) -> str:
    """Copy link ``link``'s ``<inertial>`` (and, if ``collisions``, its ``<collision>`` elements)
    from URDF text ``src`` into URDF text ``dst``; links missing in either are left as they are."""
    d, s = _link_block(dst, link), _link_block(src, link)
    if d is None or s is None:
        return dst
    block, sblock = d.group(0), s.group(0)
    si = re.search(r"<inertial>.*?</inertial>", sblock, flags=re.S)
    if inertial and si is not None:
        block = re.sub(r"<inertial>.*?</inertial>", lambda _: si.group(0), block, count=1, flags=re.S)
    if collisions:
        cols = re.findall(r"<collision>.*?</collision>", sblock, flags=re.S)
        if cols:
            block = re.sub(r"\s*<collision>.*?</collision>", "", block, flags=re.S)
            block = block.replace("</link>", "\n    " + "\n    ".join(cols) + "\n  </link>")
    return dst[: d.start()] + block + dst[d.end() :]


def _inverse(T: Pose) -> Pose:
    qi = G.quat_conj(T.qa)
    return Pose.from_arrays(-(G.quat_to_matrix(qi) @ T.pa), qi)
