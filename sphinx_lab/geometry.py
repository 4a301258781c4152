"""Geometry core: rotations, camera back-projection, fusion and cropping, farthest-point sampling,
nearest-point look-up and Chamfer distance.

All functions are pure numpy (float64 unless stated) and simulator-free.

Rotation conventions
--------------------
* Quaternions are ``wxyz`` and unit-norm.
* ``euler`` means *extrinsic* x-y-z angles (roll about world x, then pitch about world y, then yaw
  about world z): ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.
* The policy's rotation target is :func:`tool_euler`, the Euler angles of the TCP rotation relative
  to the top-down tool orientation :data:`TOOL_DOWN` (``R = TOOL_DOWN @ R_rel``). A top-down grasp
  with yaw psi is then ``(0, 0, -psi)`` instead of ``(pi, 0, psi)``, which keeps the paper's raw
  Euler MSE away from the +-pi wrap-around for every task in this kit.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

# ----------------------------------------------------------------------------------------------
# Rotations
# ----------------------------------------------------------------------------------------------


def quat_normalize(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of wxyz quaternions (broadcasts over leading dims)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_matrix(q) -> np.ndarray:
    """(…,4) wxyz -> (…,3,3)."""
    q = quat_normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - z * w),
            2 * (x * z + y * w),
            2 * (x * y + z * w),
            1 - 2 * (x * x + z * z),
            2 * (y * z - x * w),
            2 * (x * z - y * w),
            2 * (y * z + x * w),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quat(R) -> np.ndarray:
    """(…,3,3) -> (…,4) wxyz with w >= 0 (Shepperd's method, numerically stable)."""
    R = np.asarray(R, dtype=np.float64)
    flat = R.reshape(-1, 3, 3)
    out = np.empty((flat.shape[0], 4))
    for i, m in enumerate(flat):
        tr = m[0, 0] + m[1, 1] + m[2, 2]
        if tr > 0:
            s = np.sqrt(tr + 1.0) * 2
            out[i] = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
            s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
            out[i] = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        elif m[1, 1] > m[2, 2]:
            s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
            out[i] = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        else:
            s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
            out[i] = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = quat_normalize(out)
    out[out[:, 0] < 0] *= -1
    return out.reshape(R.shape[:-2] + (4,))


def euler_to_matrix(e) -> np.ndarray:
    """Extrinsic xyz Euler (…,3) -> (…,3,3): ``Rz(e2) @ Ry(e1) @ Rx(e0)``."""
    e = np.asarray(e, dtype=np.float64)
    cr, cp, cy = np.cos(e[..., 0]), np.cos(e[..., 1]), np.cos(e[..., 2])
    sr, sp, sy = np.sin(e[..., 0]), np.sin(e[..., 1]), np.sin(e[..., 2])
    R = np.stack(
        [
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        ],
        axis=-1,
    )
    return R.reshape(e.shape[:-1] + (3, 3))


def matrix_to_euler(R) -> np.ndarray:
    """(…,3,3) -> extrinsic xyz Euler (…,3) in (-pi, pi] x [-pi/2, pi/2] x (-pi, pi]."""
    R = np.asarray(R, dtype=np.float64)
    sp = -np.clip(R[..., 2, 0], -1.0, 1.0)
    pitch = np.arcsin(sp)
    cp = np.cos(pitch)
    gimbal = cp < 1e-9
    roll = np.where(gimbal, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(gimbal, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return np.stack([roll, pitch, yaw], axis=-1)


def euler_to_quat(e) -> np.ndarray:
    return matrix_to_quat(euler_to_matrix(e))


def quat_to_euler(q) -> np.ndarray:
    return matrix_to_euler(quat_to_matrix(q))


def axis_angle_to_quat(axis, angle) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def quat_angle(a, b) -> np.ndarray:
    """Geodesic angle (radians) between two rotations given as wxyz quaternions."""
    d = np.abs(np.sum(quat_normalize(a) * quat_normalize(b), axis=-1))
    return 2 * np.arccos(np.clip(d, -1.0, 1.0))


def quat_slerp(a, b, t: float) -> np.ndarray:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1) along the short arc."""
    a = quat_normalize(a)
    b = quat_normalize(b)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        return quat_normalize(a + t * (b - a))
    th = np.arccos(d)
    return (np.sin((1 - t) * th) * a + np.sin(t * th) * b) / np.sin(th)


def quat_average(qs, weights=None) -> np.ndarray:
    """Average of rotations: align signs to the first quaternion, weighted mean, renormalise."""
    qs = quat_normalize(np.asarray(qs, dtype=np.float64).reshape(-1, 4))
    ref = qs[0]
    signs = np.where(qs @ ref < 0, -1.0, 1.0)
    w = np.ones(len(qs)) if weights is None else np.asarray(weights, dtype=np.float64)
    m = (qs * (signs * w)[:, None]).sum(0)
    return quat_normalize(m)


TOOL_DOWN = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
"""Rotation of the top-down tool frame (TCP z pointing down, world x = tool x)."""


def tool_euler(q) -> np.ndarray:
    """Policy rotation target: Euler xyz of ``TOOL_DOWN.T @ R(q)`` (see module docstring)."""
    return matrix_to_euler(TOOL_DOWN.T @ quat_to_matrix(q))


def tool_euler_to_quat(e) -> np.ndarray:
    """Inverse of :func:`tool_euler`."""
    return matrix_to_quat(TOOL_DOWN @ euler_to_matrix(e))


def top_down_quat(yaw: float) -> np.ndarray:
    """TCP orientation for a top-down grasp whose fingers close along world ``(cos yaw, sin yaw)``
    rotated by 90 deg, i.e. tool x-axis along ``(cos yaw, sin yaw, 0)``."""
    Rz = euler_to_matrix([0.0, 0.0, yaw])
    return matrix_to_quat(Rz @ TOOL_DOWN)


# ----------------------------------------------------------------------------------------------
# Cameras
# ----------------------------------------------------------------------------------------------


def look_at_cv(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """4x4 camera-to-world pose with OpenCV axes (x right, y down, z forward) looking at target."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-8:  # looking straight along up: pick another up
        x = np.cross(z, np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def backproject_depth(depth, K, cam2world, pixel_offset: float = 0.5) -> np.ndarray:
    """Back-project a depth image (H,W) of z-distances (metres, 0 or inf = no hit) to world points.

    ``pixel_offset`` is the sub-pixel position a renderer samples (0.5 = pixel centres; TinyRenderer
    samples corners, 0.0). Returns (H,W,3) world points, NaN where depth is invalid.
    """
    depth = np.asarray(depth, dtype=np.float64)
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W) + pixel_offset, np.arange(H) + pixel_offset)
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    pc = np.stack([x, y, depth], axis=-1)
    valid = np.isfinite(depth) & (depth > 0)
    pw = pc @ cam2world[:3, :3].T + cam2world[:3, 3]
    pw[~valid] = np.nan
    return pw


def fuse_and_crop(views: Sequence[Tuple[np.ndarray, np.ndarray]], crop_min, crop_max) -> Tuple[np.ndarray, np.ndarray]:
    """Fuse several views of (world xyz (H,W,3) or (M,3), rgb uint8 same leading shape) and keep the
    finite points inside the axis-aligned crop box. Returns xyz (M,3) float32, rgb (M,3) uint8."""
    lo = np.asarray(crop_min, dtype=np.float64)
    hi = np.asarray(crop_max, dtype=np.float64)
    xs, cs = [], []
    for xyz, rgb in views:
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        rgb = np.asarray(rgb).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            keep = np.isfinite(xyz).all(1) & (xyz >= lo).all(1) & (xyz <= hi).all(1)
        xs.append(xyz[keep])
        cs.append(rgb[keep])
    xyz = np.concatenate(xs, 0) if xs else np.zeros((0, 3))
    rgb = np.concatenate(cs, 0) if cs else np.zeros((0, 3), np.uint8)
    return xyz.astype(np.float32), rgb.astype(np.uint8)


# ----------------------------------------------------------------------------------------------
# Sampling and nearest points
# ----------------------------------------------------------------------------------------------


def fps_reference(xyz: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Brute-force farthest-point sampling, O(N*n). Reference for tests; use :func:`fps`."""
    xyz = np.asarray(xyz, dtype=np.float64)
    N = len(xyz)
    idx = np.empty(n, dtype=np.int64)
    idx[0] = start
    d = np.full(N, np.inf)
    for i in range(1, n):
        d = np.minimum(d, ((xyz - xyz[idx[i - 1]]) ** 2).sum(1))
        idx[i] = int(np.argmax(d))
    return idx


def fps(xyz: np.ndarray, n: int, rng: Optional[np.random.Generator] = None, start: Optional[int] = None) -> np.ndarray:
    """Farthest-point sampling of ``n`` indices from ``xyz`` (N,3); the first index is the start.

    * ``start`` given: exact FPS from that point (``fpsample.fps_sampling``, C++).
    * else: FPS from a random start point drawn with ``rng`` (or a fixed one without ``rng``),
      using ``fpsample``'s bucket KD-tree "QuickFPS" (about 8x faster). Its ``start_idx`` indexes
      the tree's internal order, which is a bijection, so a uniform draw is still a uniform start.

    When ``N < n`` the result holds every index, then random repeats, so it always has ``n``.
    """
    xyz = np.asarray(xyz)
    N = len(xyz)
    if N == 0:
        raise ValueError("fps() got an empty point cloud")
    if N < n:
        extra = (rng or np.random.default_rng(0)).integers(0, N, size=n - N)
        return np.concatenate([np.arange(N), extra]).astype(np.int64)
    import fpsample

    pts = np.ascontiguousarray(xyz, dtype=np.float32)
    if start is not None:
        return np.asarray(fpsample.fps_sampling(pts, n, start_idx=int(start)), dtype=np.int64)
    s = int(rng.integers(N)) if rng is not None else 0
    h = 7 if N > 8192 else 5
    return np.asarray(fpsample.bucket_fps_kdline_sampling(pts, n, h=h, start_idx=s), dtype=np.int64)


def nearest_index(xyz: np.ndarray, point) -> Tuple[int, float]:
    """Index of the cloud point nearest to ``point`` and its distance."""
    d = np.linalg.norm(np.asarray(xyz, dtype=np.float64) - np.asarray(point, dtype=np.float64), axis=1)
    i = int(np.argmin(d))
    return i, float(d[i])


def chamfer_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance between clouds (metres)."""
    from scipy.spatial import cKDTree

    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float(0.5 * (da.mean() + db.mean()))


# ----------------------------------------------------------------------------------------------
# Dense (delta) actions: the one definition the dense dataset and the hybrid executor share
# ----------------------------------------------------------------------------------------------

_IDENTITY_Q = np.array([1.0, 0.0, 0.0, 0.0])


def pose_delta(ee_pos, ee_quat, target_pos, target_quat) -> np.ndarray:
    """(…,6) dense action from the measured TCP pose to a target: Δposition (world frame, metres)
    and Δrotation as the world-frame extrinsic Euler xyz of ``R_target · R_ee⁻¹``."""
    dp = np.asarray(target_pos, np.float64) - np.asarray(ee_pos, np.float64)
    R = quat_to_matrix(target_quat) @ np.swapaxes(quat_to_matrix(ee_quat), -1, -2)
    return np.concatenate([dp, matrix_to_euler(R)], axis=-1)


def apply_pose_delta(ee_pos, ee_quat, delta) -> Tuple[np.ndarray, np.ndarray]:
    """The target (position, wxyz quaternion) that a 6-D :func:`pose_delta` reaches from the
    measured TCP pose: the inverse of :func:`pose_delta`."""
    d = np.asarray(delta, np.float64)
    R = euler_to_matrix(d[..., 3:6]) @ quat_to_matrix(ee_quat)
    return np.asarray(ee_pos, np.float64) + d[..., :3], matrix_to_quat(R)


def clip_pose_delta(delta, max_pos: float, max_rot: float) -> np.ndarray:
    """A copy of a 6-D :func:`pose_delta` with its translation norm clipped to ``max_pos`` and its
    rotation angle clipped to ``max_rot``, directions kept."""
    d = np.array(delta, dtype=np.float64, copy=True)
    n = float(np.linalg.norm(d[:3]))
    if n > max_pos:
        d[:3] *= max_pos / n
    q = euler_to_quat(d[3:6])
    ang = float(quat_angle(q, _IDENTITY_Q))
    if ang > max_rot:
        d[3:6] = quat_to_euler(quat_slerp(_IDENTITY_Q, q, max_rot / ang))
    return d
