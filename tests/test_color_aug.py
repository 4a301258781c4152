"""Colour jitter of point colours (sphinx_lab.data.color_aug) and its use by the waypoint dataset
(issue 17, cross-simulator transfer): each operation against an independent computation, the
bounds, greys, one draw per sample, training only, off by default."""

import colorsys

import numpy as np
import pytest

from sphinx_lab.data import color_aug
from sphinx_lab.data.waypoint_dataset import WaypointDataset, WaypointDatasetConfig
from sphinx_lab.errors import ConfigError


def _colors(n=200, seed=0):
    return np.random.default_rng(seed).uniform(0.0, 1.0, (n, 3)).astype(np.float32)


def test_identity_factors_are_bit_exact():
    x = _colors()
    np.testing.assert_array_equal(color_aug.color_jitter(x), x)
    np.testing.assert_array_equal(color_aug.color_jitter(x, hue=0.0), x)
    assert color_aug.color_jitter(x).dtype == np.float32


def test_hsv_round_trip_matches_colorsys():
    x = _colors(100).astype(np.float64)
    hsv = color_aug.rgb_to_hsv(x)
    ref = np.array([colorsys.rgb_to_hsv(*p) for p in x])
    np.testing.assert_allclose(hsv, ref, atol=1e-12)
    np.testing.assert_allclose(color_aug.hsv_to_rgb(hsv), x, atol=1e-12)


def test_hue_turns_against_colorsys_and_full_turn_is_identity():
    x = _colors(100)
    for deg in (17.0, -40.0, 200.0):
        out = color_aug.color_jitter(x, hue=deg)
        ref = []
        for p in x.astype(np.float64):
            h, s, v = colorsys.rgb_to_hsv(*p)
            ref.append(colorsys.hsv_to_rgb((h + deg / 360.0) % 1.0, s, v))
        np.testing.assert_allclose(out, np.array(ref), atol=1e-6)
    np.testing.assert_allclose(color_aug.color_jitter(x, hue=360.0), x, atol=1e-6)
    np.testing.assert_allclose(color_aug.color_jitter(x, hue=-360.0), x, atol=1e-6)
    # a third of a turn moves red to green, green to blue, blue to red: (r, g, b) -> (b, r, g)
    np.testing.assert_allclose(color_aug.color_jitter(x, hue=120.0), np.roll(x, 1, axis=1), atol=1e-6)


def test_brightness_contrast_saturation_exact():
    x = _colors()
    x64 = x.astype(np.float64)
    np.testing.assert_array_equal(color_aug.color_jitter(x, brightness=0.5), (x64 * 0.5).astype(np.float32))
    np.testing.assert_array_equal(color_aug.color_jitter(x, brightness=1.7), np.clip(x64 * 1.7, 0, 1).astype(np.float32))
    grey = x64 @ np.array([0.299, 0.587, 0.114])  # (N,) independent grey levels
    c = 0.6  # lower contrast: no clipping, the mean grey level is kept
    out = color_aug.color_jitter(x, contrast=c).astype(np.float64)
    np.testing.assert_allclose(out, c * x64 + (1 - c) * grey.mean(), atol=1e-6)
    np.testing.assert_allclose((out @ np.array([0.299, 0.587, 0.114])).mean(), grey.mean(), atol=1e-6)
    out = color_aug.color_jitter(x, saturation=0.0)  # fully desaturated: every channel = the point's grey
    np.testing.assert_allclose(out, np.repeat(grey[:, None], 3, axis=1), atol=1e-6)
    s = 0.4
    np.testing.assert_allclose(color_aug.color_jitter(x, saturation=s), s * x64 + (1 - s) * grey[:, None], atol=1e-6)


def test_values_stay_in_unit_range_and_greys_stay_grey():
    rng = np.random.default_rng(1)
    x = _colors(500, seed=2)
    for _ in range(50):
        draw = color_aug.sample_jitter(rng, 2.0, 2.0, 2.0, 180.0)
        out = color_aug.color_jitter(x, **draw)
        assert out.min() >= 0.0 and out.max() <= 1.0 and np.isfinite(out).all()
    g = np.repeat(np.linspace(0, 1, 11, dtype=np.float32)[:, None], 3, axis=1)  # greys, black to white
    for kw in ({"hue": 73.0}, {"saturation": 1.8}, {"saturation": 0.2, "hue": -150.0}):
        np.testing.assert_allclose(color_aug.color_jitter(g, **kw), g, atol=1e-6)


def test_sample_jitter_ranges_and_zero_strength():
    rng = np.random.default_rng(0)
    assert color_aug.sample_jitter(rng, 0, 0, 0, 0) == {"brightness": 1.0, "contrast": 1.0, "saturation": 1.0, "hue": 0.0}
    draws = [color_aug.sample_jitter(rng, 0.3, 1.5, 0.5, 10.0) for _ in range(400)]
    b = np.array([d["brightness"] for d in draws])
    c = np.array([d["contrast"] for d in draws])
    h = np.array([d["hue"] for d in draws])
    assert 0.7 <= b.min() < 0.75 and 1.25 < b.max() <= 1.3
    assert 0.0 <= c.min() < 0.1 and 2.4 < c.max() <= 2.5  # max(0, 1 - 1.5) = 0
    assert -10 <= h.min() < -9 and 9 < h.max() <= 10
    assert not color_aug.enabled(0, 0, 0, 0) and color_aug.enabled(0, 0, 0, 5.0)


def test_config_is_off_by_default_and_checks_values():
    cfg = WaypointDatasetConfig()
    assert (cfg.color_brightness, cfg.color_contrast, cfg.color_saturation, cfg.color_hue) == (0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="color_hue"):
        WaypointDatasetConfig(color_hue=200.0)
    with pytest.raises(ConfigError, match="color_brightness"):
        WaypointDatasetConfig(color_brightness=-0.1)


def test_dataset_one_draw_per_sample_training_only(synthetic_dataset):
    plain = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(alpha=0.0, rgb_noise=0.0), seed=4, num_points=64)
    bright = WaypointDataset(
        synthetic_dataset, WaypointDatasetConfig(alpha=0.0, rgb_noise=0.0, color_brightness=0.4), seed=4, num_points=64
    )
    ratios = []
    for i in range(6):
        a, b = plain[i], bright[i]
        np.testing.assert_array_equal(a["xyz"].numpy(), b["xyz"].numpy())  # same FPS and translation draws
        x, y = a["rgb"].numpy().astype(np.float64), b["rgb"].numpy().astype(np.float64)
        ok = (y < 1.0) & (x > 0)
        r = y[ok] / x[ok]
        np.testing.assert_allclose(r, r[0], rtol=1e-5)  # one factor for every point and channel of the sample
        ratios.append(r[0])
    assert len(set(np.round(ratios, 6))) > 1  # a new draw for each sample
    assert all(0.6 - 1e-6 <= r <= 1.4 + 1e-6 for r in ratios)
    # augment=False (evaluation-style samples): no jitter at all
    cfg = dict(alpha=0.0, rgb_noise=0.0, augment=False)
    off = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(**cfg), num_points=64)
    on = WaypointDataset(synthetic_dataset, WaypointDatasetConfig(**cfg, color_brightness=0.5, color_hue=90.0), num_points=64)
    for i in range(3):
        np.testing.assert_array_equal(off[i]["rgb"].numpy(), on[i]["rgb"].numpy())
    # hue: every point of a sample turned by the same angle (the grey points stay grey)
    hue = WaypointDataset(
        synthetic_dataset, WaypointDatasetConfig(alpha=0.0, rgb_noise=0.0, color_hue=60.0), seed=4, num_points=64
    )
    x, y = plain[2]["rgb"].numpy(), hue[2]["rgb"].numpy()
    dh = (color_aug.rgb_to_hsv(y.astype(np.float64))[:, 0] - color_aug.rgb_to_hsv(x.astype(np.float64))[:, 0]) % 1.0
    coloured = color_aug.rgb_to_hsv(x.astype(np.float64))[:, 1] > 0.1
    assert coloured.any() and (~coloured).any()
    np.testing.assert_allclose(dh[coloured], dh[coloured][0], atol=1e-5)
    np.testing.assert_allclose(y[~coloured], x[~coloured], atol=1e-6)
