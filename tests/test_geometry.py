"""Geometry core: rotations, back-projection/fusion/crop, FPS, nearest point."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sphinx_lab import geometry as G

# ---------------------------------------------------------------- rotations


def test_euler_matches_scipy_extrinsic_xyz():
    rng = np.random.default_rng(0)
    e = rng.uniform([-np.pi, -1.5, -np.pi], [np.pi, 1.5, np.pi], size=(50, 3))
    np.testing.assert_allclose(G.euler_to_matrix(e), Rotation.from_euler("xyz", e).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(G.matrix_to_euler(G.euler_to_matrix(e)), e, atol=1e-9)


def test_quat_matrix_round_trip_and_scipy():
    rng = np.random.default_rng(1)
    q = G.quat_normalize(rng.normal(size=(50, 4)))
    R = G.quat_to_matrix(q)
    np.testing.assert_allclose(R, Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix(), atol=1e-12)
    q2 = G.matrix_to_quat(R)
    np.testing.assert_allclose(np.abs((q2 * q).sum(-1)), 1.0, atol=1e-9)  # same rotation up to sign
    assert np.all(G.quat_angle(G.euler_to_quat(G.quat_to_euler(q)), q) < 1e-7)


def test_quat_mul_is_matrix_product():
    rng = np.random.default_rng(2)
    a, b = G.quat_normalize(rng.normal(size=(2, 10, 4)))
    np.testing.assert_allclose(G.quat_to_matrix(G.quat_mul(a, b)), G.quat_to_matrix(a) @ G.quat_to_matrix(b), atol=1e-12)


def test_slerp_and_average():
    a = G.euler_to_quat([0, 0, 0.0])
    b = G.euler_to_quat([0, 0, 1.0])
    m = G.quat_slerp(a, b, 0.25)
    assert G.quat_angle(a, m) == pytest.approx(0.25, abs=1e-9)
    # averaging a quaternion and its negation (same rotation) must not cancel out
    avg = G.quat_average([b, -b, b])
    assert G.quat_angle(avg, b) < 1e-9
    avg = G.quat_average([G.euler_to_quat([0, 0, 0.2]), G.euler_to_quat([0, 0, 0.4])])
    assert G.quat_to_euler(avg)[2] == pytest.approx(0.3, abs=1e-6)


def test_tool_euler_top_down_is_near_zero_and_invertible():
    for yaw in (-0.7, 0.0, 0.5, 1.2):
        e = G.tool_euler(G.top_down_quat(yaw))
        np.testing.assert_allclose(e, [0, 0, -yaw], atol=1e-9)
        assert G.quat_angle(G.tool_euler_to_quat(e), G.top_down_quat(yaw)) < 1e-9
    R = G.quat_to_matrix(G.top_down_quat(0.3))
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)  # tool z points down


# ---------------------------------------------------------------- back-projection, fusion, crop

BOX_LO = np.array([-0.05, -0.04, 0.0])
BOX_HI = np.array([0.05, 0.04, 0.08])


def _raycast_depth(K, cam2world, W, H):
    """Analytic depth image (z in camera frame) of the plane z=0 plus an axis-aligned box."""
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1
    R, o = cam2world[:3, :3], cam2world[:3, 3]
    d = d_cam @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t_plane = np.where(d[..., 2] < 0, -o[2] / d[..., 2], np.inf)
        t1 = (BOX_LO - o) / d
        t2 = (BOX_HI - o) / d
        tmin = np.minimum(t1, t2).max(-1)
        tmax = np.maximum(t1, t2).min(-1)
    t_box = np.where((tmax >= tmin) & (tmin > 0), tmin, np.inf)
    t = np.minimum(t_plane, t_box)
    return np.where(np.isfinite(t), t, 0.0)  # t is the z-depth because d_cam has z = 1


def _dist_to_box_surface(p):
    inside = np.all((p >= BOX_LO - 1e-9) & (p <= BOX_HI + 1e-9), -1)
    to_faces = np.minimum(np.abs(p - BOX_LO), np.abs(p - BOX_HI))
    return np.where(inside, to_faces.min(-1), np.inf)


def _views():
    out = []
    for eye in ([0.5, 0.4, 0.5], [-0.3, -0.5, 0.6]):
        T = G.look_at_cv(eye, [0, 0, 0.02])
        K = np.array([[110.0, 0, 64], [0, 110.0, 64], [0, 0, 1]])
        out.append((K, T, _raycast_depth(K, T, 128, 128)))
    return out


def test_look_at_axes():
    T = G.look_at_cv([1, 0, 1], [0, 0, 0])
    np.testing.assert_allclose(T[:3, 2], np.array([-1, 0, -1]) / np.sqrt(2), atol=1e-12)  # forward
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert T[2, 1] < 0  # image "down" points down in the world


def test_backprojection_points_lie_on_plane_or_box():
    for K, T, depth in _views():
        pts = G.backproject_depth(depth, K, T).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(1)]
        assert len(pts) > 5000
        on_plane = np.abs(pts[:, 2]) < 1e-6
        on_box = _dist_to_box_surface(pts) < 1e-6
        assert np.all(on_plane | on_box)
        assert on_box.sum() > 200


def test_fuse_and_crop_keeps_only_box_and_both_views():
    views = []
    for K, T, depth in _views():
        xyz = G.backproject_depth(depth, K, T)
        rgb = np.zeros(xyz.shape, np.uint8)
        views.append((xyz, rgb))
    xyz, rgb = G.fuse_and_crop(views, crop_min=(-0.2, -0.2, 0.005), crop_max=(0.2, 0.2, 0.3))
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8 and len(xyz) == len(rgb)
    assert np.all(xyz[:, 2] >= 0.005)  # the table is cropped away
    assert np.all(_dist_to_box_surface(xyz.astype(np.float64)) < 1e-5)
    # fusion: the two cameras see opposite sides of the box
    assert (xyz[:, 0] > 0.0499).sum() > 20 and (xyz[:, 1] < -0.0399).sum() > 20
    n0 = np.isfinite(views[0][0]).all(-1) & (views[0][0][..., 2] >= 0.005)
    assert len(xyz) > n0.sum()


def test_pixel_offset_shifts_points():
    K, T, depth = _views()[0]
    a = G.backproject_depth(depth, K, T, pixel_offset=0.5)
    b = G.backproject_depth(depth, K, T, pixel_offset=0.0)
    m = np.isfinite(a).all(-1)
    assert np.nanmean(np.linalg.norm(a[m] - b[m], axis=-1)) > 1e-4


# ---------------------------------------------------------------- FPS / nearest


def test_fps_matches_brute_force_reference():
    rng = np.random.default_rng(3)
    for N, n, s in ((200, 16, 0), (500, 40, 17), (64, 64, 5)):
        x = rng.normal(size=(N, 3))
        np.testing.assert_array_equal(G.fps(x, n, start=s), G.fps_reference(x, n, s))


def test_fps_random_start_is_a_valid_fps():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(3000, 3))
    starts = set()
    for k in range(5):
        idx = G.fps(x, 64, rng=rng)
        assert len(set(idx.tolist())) == 64
        np.testing.assert_array_equal(np.sort(idx), np.sort(G.fps_reference(x, 64, int(idx[0]))))
        starts.add(int(idx[0]))
    assert len(starts) > 1  # different passes start at different points


def test_fps_covers_better_than_random():
    rng = np.random.default_rng(5)
    x = np.concatenate([rng.normal(0, 0.01, (4000, 3)), rng.uniform(-1, 1, (400, 3))])
    from scipy.spatial import cKDTree

    def coverage(idx):  # max distance from any point to the subset
        return cKDTree(x[idx]).query(x)[0].max()

    f = coverage(G.fps(x, 128, rng=rng))
    r = np.mean([coverage(rng.choice(len(x), 128, replace=False)) for _ in range(5)])
    assert f < 0.6 * r


def test_fps_pads_small_clouds_and_rejects_empty():
    x = np.random.default_rng(0).normal(size=(10, 3))
    idx = G.fps(x, 32, rng=np.random.default_rng(0))
    assert len(idx) == 32 and set(idx[:10].tolist()) == set(range(10))
    with pytest.raises(ValueError, match="empty"):
        G.fps(np.zeros((0, 3)), 4)


def test_nearest_index_and_chamfer():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(100, 3))
    i, d = G.nearest_index(x, x[42] + 1e-4)
    assert i == 42 and d == pytest.approx(np.sqrt(3) * 1e-4)
    assert G.chamfer_distance(x, x) == 0.0
    assert G.chamfer_distance(x, x + [0.01, 0, 0]) == pytest.approx(0.01, rel=1e-6)
