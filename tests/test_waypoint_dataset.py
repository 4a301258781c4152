"""Temporal augmentation, the soft salient target and the WaypointDataset view, on synthetic
episodes with known structure."""

import math

import numpy as np
import pytest
import torch

from sphinx_lab import geometry
from sphinx_lab.data.format import DatasetError
from sphinx_lab.data.synthetic import synthetic_episode
from sphinx_lab.data.waypoint_dataset import (
    WaypointDataset,
    WaypointDatasetConfig,
    collate,
    count_samples,
    soft_salient_target_np,
    temporal_aug_indices,
)
from sphinx_lab.policies import processor

WPS = 5  # waypoints per synthetic episode (default plan)


def _soft_target_loop(xyz, click, r):
    """Independent per-point loop: w = r - d inside r, / max, / sum; one-hot on the nearest if none."""
    out = np.zeros(xyz.shape[:2])
    for b in range(xyz.shape[0]):
        w = np.array([max(r - math.dist(p, click[b]), 0.0) for p in xyz[b]])
        if w.max() == 0:
            w[np.argmin([math.dist(p, click[b]) for p in xyz[b]])] = 1.0
        w = w / w.max()
        out[b] = w / w.sum()
    return out


def test_soft_target_matches_loop_and_is_normalised():
    g = np.random.default_rng(0)
    xyz = g.uniform(-0.1, 0.1, size=(3, 50, 3))
    click = xyz[:, 0] + g.normal(0, 0.01, size=(3, 3))
    xyz[2] += 1.0  # third cloud: no point within r -> one-hot fallback on the nearest point
    got = soft_salient_target_np(xyz, click, 0.05)  # batched (B, M, 3)
    assert got.dtype == np.float64 and got.shape == (3, 50)
    np.testing.assert_allclose(got, _soft_target_loop(xyz, click, 0.05), atol=1e-12)
    np.testing.assert_allclose(got.sum(1), 1.0, atol=1e-12)
    d = np.linalg.norm(xyz - click[:, None], axis=-1)
    assert (got[:2][d[:2] > 0.05] == 0).all()  # zero outside the radius
    assert got[2].max() == 1.0 and (got[2] > 0).sum() == 1
    inside = d[0] <= 0.05  # weights decrease with distance inside r
    order = np.argsort(d[0][inside])
    assert np.all(np.diff(got[0][inside][order]) <= 1e-12)
    for b in range(3):  # one cloud (M, 3) at a time: the same map, float32 for float32 points
        one = soft_salient_target_np(xyz[b].astype(np.float32), click[b].astype(np.float32), 0.05)
        assert one.dtype == np.float32
        np.testing.assert_allclose(one, got[b], atol=1e-6)


def test_soft_target_without_fallback_and_errors():
    xyz = np.random.default_rng(1).uniform(-0.1, 0.1, size=(1, 20, 3)) + 1.0
    assert soft_salient_target_np(xyz, np.zeros((1, 3)), 0.05, fallback_nearest=False).sum() == 0.0
    with pytest.raises(ValueError, match="expects xyz"):
        soft_salient_target_np(np.zeros((2, 5)), np.zeros((2, 3)), 0.05)
    with pytest.raises(ValueError, match="radius"):
        soft_salient_target_np(np.zeros((5, 3)), np.zeros(3), radius=0.0)


def _layout(segs):
    mode, start, length = [], [], []
    t = 0
    for m, k in segs:
        mode += [m] * k
        start += [t] * k
        length += [k] * k
        t += k
    return np.array(mode), np.array(start), np.array(length)


def test_temporal_aug_indices_rule():
    mode, start, length = _layout([(0, 10), (0, 8), (1, 5), (0, 4), (2, 1)])
    np.testing.assert_array_equal(temporal_aug_indices(mode, start, length, 0.0), [0, 10, 23])
    # alpha=0.25: seg 1 keeps rel <= 2.5 -> 0,1,2; seg 2 (k=8) rel <= 2 -> 10,11,12; seg 4 (k=4) rel <= 1
    np.testing.assert_array_equal(temporal_aug_indices(mode, start, length, 0.25), [0, 1, 2, 10, 11, 12, 23, 24])
    np.testing.assert_array_equal(temporal_aug_indices(mode, start, length, 1.0), np.nonzero(mode == 0)[0])
    np.testing.assert_array_equal(temporal_aug_indices(mode, start, length, 0.0, modes=(1,)), [18])
    for a in np.linspace(0, 1, 11):  # independent check, step by step
        ref = [t for t in range(len(mode)) if mode[t] == 0 and (t - start[t]) / length[t] <= a + 1e-12]
        np.testing.assert_array_equal(temporal_aug_indices(mode, start, length, a), ref)
    with pytest.raises(ValueError, match="alpha"):
        temporal_aug_indices(mode, start, length, 1.5)


def test_counts_alpha0_and_alpha02(synthetic_dataset, synthetic_spec):
    n = synthetic_spec["episodes"]
    d0 = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.0), num_points=64)
    assert d0.describe()["waypoints"] == n * WPS
    assert d0.num_waypoint_samples == n * WPS  # the paper's "demos x waypoints" count
    assert d0.describe()["terminate_mode_only"] == n
    assert len(d0) == n * WPS + n
    d2 = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.2), num_points=64)
    # k = 10 or 13 steps: rel <= 2 (or 2.6) kept -> 3 steps per waypoint = 3x
    assert d2.num_waypoint_samples == 3 * n * WPS
    d_no = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.2, mode_only_samples=False), num_points=64)
    assert len(d_no) == d2.num_waypoint_samples


@pytest.mark.parametrize("alpha,mode_only", [(0.0, True), (0.2, True), (1.0, True), (0.2, False)])
def test_count_samples_is_the_datasets_length_without_reading_clouds(synthetic_dataset, alpha, mode_only):
    """The cost estimate sizes a run from ``count_samples``; it must be the length training sees."""
    cfg = WaypointDatasetConfig(alpha=alpha, mode_only_samples=mode_only)
    assert count_samples(synthetic_dataset, cfg) == len(WaypointDataset(synthetic_dataset, cfg, num_points=64))
    two = WaypointDatasetConfig(alpha=alpha, mode_only_samples=mode_only, max_episodes=2)
    assert count_samples(synthetic_dataset, two) == len(WaypointDataset(synthetic_dataset, two, num_points=64))


def test_sample_fields_labels_and_translation(synthetic_dataset, synthetic_spec):
    cfg = WaypointDatasetConfig(alpha=0.2, rgb_noise=0.0)
    ds = WaypointDataset(synthetic_dataset, cfg, seed=3, num_points=64)
    ep = synthetic_episode(0, num_points=synthetic_spec["num_points"], seg_len=synthetic_spec["seg_len"])
    for i in range(12):
        s = ds[i]
        assert s["xyz"].shape == (64, 3) and s["rgb"].shape == (64, 3) and s["proprio"].shape == (7,)
        assert s["salient_target"].shape == (64,)
        if s["valid"]:
            assert float(s["salient_target"].sum()) == pytest.approx(1.0, abs=1e-5)
            # the gathered + renormalised label equals the target recomputed on the sampled cloud
            ref = soft_salient_target_np(s["xyz"].double().numpy(), s["click"].double().numpy(), cfg.radius)
            np.testing.assert_allclose(s["salient_target"].numpy(), ref, atol=1e-5, rtol=1e-4)
    # one translation for points, target, click and proprio: relative geometry is preserved
    aug = ds[0]
    t0 = 0  # sample 0 is step 0 of episode 0
    rel_target = ep["waypoint"][t0, :3] - ep["ee_pos"][t0]
    np.testing.assert_allclose((aug["target_pos"] - aug["proprio"][:3]).numpy(), rel_target, atol=1e-6)
    np.testing.assert_allclose((aug["target_pos"] - aug["click"]).numpy(), ep["waypoint"][t0, :3] - ep["salient"][t0], atol=1e-6)
    shift = (aug["click"] - torch.tensor(ep["salient"][t0])).numpy()
    assert np.abs(shift).max() <= 0.05 and np.abs(shift).max() > 0
    stored = ep["points_xyz"][t0] + shift  # every sampled point is a shifted stored point
    d = np.linalg.norm(aug["xyz"].numpy()[:, None] - stored[None], axis=-1).min(1)
    assert d.max() < 1e-5
    np.testing.assert_allclose(aug["proprio"][3:6].numpy(), geometry.tool_euler(ep["ee_quat"][t0].astype(np.float64)), atol=1e-5)
    # same epoch -> same sample; new epoch -> new augmentation
    torch.testing.assert_close(ds[0]["xyz"], aug["xyz"])
    ds.set_epoch(1)
    assert not torch.allclose(ds[0]["xyz"], aug["xyz"])


def test_rgb_noise_and_no_augment(synthetic_dataset, synthetic_spec):
    ds = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.0, augment=False), num_points=64)
    a, b = ds[1], ds[1]
    torch.testing.assert_close(a["xyz"], b["xyz"])
    ep = synthetic_episode(0, num_points=synthetic_spec["num_points"], seg_len=synthetic_spec["seg_len"])
    t = int(np.nonzero(ep["segment_start"] == synthetic_spec["seg_len"])[0][0])  # second waypoint's first step
    np.testing.assert_allclose(a["target_pos"].numpy(), ep["waypoint"][t, :3], atol=1e-7)
    assert set(np.unique(a["rgb"].numpy() * 255).round().astype(int)) <= {30, 120, 200}
    noisy = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.0, translate=0.0), num_points=64)[1]
    palette = torch.tensor([[200, 30, 30], [30, 30, 200], [120, 120, 120]], dtype=torch.float32) / 255  # the 3 clean colours
    clean = palette[torch.cdist(noisy["rgb"], palette).argmin(1)]  # (64, 3)
    resid = (noisy["rgb"] - clean).flatten()
    assert 0.02 < float(resid.std()) < 0.04 and abs(float(resid.mean())) < 0.01  # N(0, 0.03)
    batch = collate([ds[i] for i in range(5)])
    assert batch["xyz"].shape == (5, 64, 3) and batch["mode"].dtype == torch.int64
    term = [i for i in range(len(ds)) if ds.kind[i] == "term"]
    assert term and all(ds[i]["mode"] == 2 and ds[i]["valid"] == 0 for i in term)


def test_bad_files(tmp_path):
    with pytest.raises(DatasetError, match="not found"):
        WaypointDataset(str(tmp_path / "missing.h5"))
    p = tmp_path / "junk.h5"
    p.write_bytes(b"not hdf5")
    with pytest.raises(DatasetError, match="HDF5"):
        WaypointDataset(str(p))


def test_samples_use_the_inference_encoder(synthetic_dataset, synthetic_spec):
    """Without augmentation a sample's xyz, rgb and proprio are exactly what the policy's
    observation encoder makes of the same step (training and inference see the same inputs)."""
    ds = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.0, augment=False), num_points=64)
    ep = synthetic_episode(0, num_points=synthetic_spec["num_points"], seg_len=synthetic_spec["seg_len"])
    for i, t in enumerate(np.nonzero(ep["segment_start"] == np.arange(len(ep["mode"])))[0][:WPS]):
        obs = processor.read_observation(
            {k: ep[k][t] for k in ("points_xyz", "points_rgb", "points_count", "ee_pos", "ee_quat", "gripper")}
        )
        idx = geometry.fps(obs["points_xyz"], 64, rng=None)  # the deterministic FPS of augment=False
        enc = processor.encode_observation(**obs, idx=idx)
        s = ds[i]
        for k in ("xyz", "rgb", "proprio"):
            np.testing.assert_array_equal(s[k].numpy(), enc[k], err_msg=k)
        np.testing.assert_allclose(
            enc["proprio"],
            np.r_[ep["ee_pos"][t], geometry.tool_euler(ep["ee_quat"][t].astype(float)), ep["gripper"][t]],
            atol=1e-6,
        )
