"""Temporal augmentation and the WaypointDataset view, on synthetic episodes with known structure."""
import h5py
import numpy as np
import pytest
import torch

from sphinx_lab import geometry
from sphinx_lab.data.format import DatasetError
from sphinx_lab.data.waypoint_dataset import (WaypointDataset, WaypointDatasetConfig, collate, synthetic_episode,
                                              temporal_aug_indices, write_synthetic_dataset)
from sphinx_lab.policies.losses import soft_salient_target

EPISODES, WPS, SEG = 3, 5, 10  # the synthetic episode has 5 waypoints of 10 (+3 gripper) steps


@pytest.fixture(scope="module")
def syn_path(tmp_path_factory):
    return write_synthetic_dataset(str(tmp_path_factory.mktemp("wd") / "syn.h5"), episodes=EPISODES, num_points=256, seg_len=SEG)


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


def test_counts_alpha0_and_alpha02(syn_path):
    d0 = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.0, num_points=64))
    assert d0.describe()["waypoints"] == EPISODES * WPS
    assert d0.num_waypoint_samples == EPISODES * WPS  # the paper's "demos x waypoints" count
    assert d0.describe()["terminate_mode_only"] == EPISODES
    assert len(d0) == EPISODES * WPS + EPISODES
    d2 = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.2, num_points=64))
    # k = 10 or 13 steps: rel <= 2 (or 2.6) kept -> 3 steps per waypoint = 3x
    assert d2.num_waypoint_samples == 3 * EPISODES * WPS
    d_no = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.2, num_points=64, mode_only_samples=False))
    assert len(d_no) == d2.num_waypoint_samples


def test_sample_fields_labels_and_translation(syn_path):
    cfg = WaypointDatasetConfig(alpha=0.2, num_points=64, rgb_noise=0.0)
    ds = WaypointDataset(syn_path, cfg, seed=3)
    ep = synthetic_episode(0, num_points=256, seg_len=SEG)
    for i in range(12):
        s = ds[i]
        assert s["xyz"].shape == (64, 3) and s["rgb"].shape == (64, 3) and s["proprio"].shape == (7,)
        assert s["salient_target"].shape == (64,)
        if s["valid"]:
            assert float(s["salient_target"].sum()) == pytest.approx(1.0, abs=1e-5)
            # the gathered + renormalised label equals the target recomputed on the sampled cloud
            ref = soft_salient_target(s["xyz"][None].double(), s["click"][None].double(), cfg.radius)[0]
            torch.testing.assert_close(s["salient_target"].double(), ref, atol=1e-5, rtol=1e-4)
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


def test_rgb_noise_and_no_augment(syn_path):
    ds = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.0, num_points=64, augment=False))
    a, b = ds[1], ds[1]
    torch.testing.assert_close(a["xyz"], b["xyz"])
    ep = synthetic_episode(0, num_points=256, seg_len=SEG)
    t = int(np.nonzero(ep["segment_start"] == SEG)[0][0])  # second waypoint's first step
    np.testing.assert_allclose(a["target_pos"].numpy(), ep["waypoint"][t, :3], atol=1e-7)
    assert set(np.unique(a["rgb"].numpy() * 255).round().astype(int)) <= {30, 120, 200}
    noisy = WaypointDataset(syn_path, WaypointDatasetConfig(alpha=0.0, num_points=64, translate=0.0))[1]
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
