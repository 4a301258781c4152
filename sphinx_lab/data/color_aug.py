"""Colour jitter of point colours: brightness, contrast, saturation and hue (pure numpy).

The waypoint dataset applies it to each training sample (``WaypointDatasetConfig.color_*``; off
by default), with one random draw per sample shared by all of that sample's points, so a policy
trained on one simulator's colours has seen the other's (docs/transfer.md). Inference never calls it.

The operations follow torchvision's ``ColorJitter`` (in a fixed order, on float colours in 0..1,
each result clipped to 0..1)::

    brightness  b:  x <- x * b
    contrast    c:  x <- c * x + (1 - c) * m       m = the mean grey level of the sample's points
    saturation  s:  x <- s * x + (1 - s) * grey(x)  per point; grey = 0.299 r + 0.587 g + 0.114 b
    hue         h:  the HSV hue of each point turned by h degrees (greys stay grey)

A draw (:func:`sample_jitter`) takes ``b, c, s`` uniformly from ``[max(0, 1 − j), 1 + j]`` for the
jitter strength ``j`` of each, and ``h`` uniformly from ``[−H, H]`` degrees.
"""

from __future__ import annotations

from typing import Dict

import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], np.float64)
"""Grey-level weights of r, g, b (ITU-R BT.601, torchvision's ``rgb_to_grayscale``)."""


def sample_jitter(
    rng: np.random.Generator, brightness: float, contrast: float, saturation: float, hue: float
) -> Dict[str, float]:
    """One draw of jitter factors (the keyword arguments of :func:`color_jitter`).

    Args:
        rng: the random source (four uniform draws, always, whichever strengths are 0).
        brightness, contrast, saturation: jitter strengths ``j >= 0``; the factor is drawn from
            ``U(max(0, 1 − j), 1 + j)`` (0: the factor is exactly 1).
        hue: the largest hue turn in degrees (``0 <= hue <= 180``); the turn is ``U(−hue, hue)``.
    """
    u = rng.uniform(0.0, 1.0, size=4)

    def factor(j: float, x: float) -> float:
        lo, hi = max(0.0, 1.0 - float(j)), 1.0 + float(j)
        return 1.0 if j == 0 else float(lo + (hi - lo) * x)

    return {
        "brightness": factor(brightness, u[0]),
        "contrast": factor(contrast, u[1]),
        "saturation": factor(saturation, u[2]),
        "hue": 0.0 if hue == 0 else float(hue * (2.0 * u[3] - 1.0)),
    }


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) rgb in 0..1 -> (..., 3) hsv in 0..1 (hue as a fraction of the circle; grey: h = 0)."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    maxc, minc = rgb.max(axis=-1), rgb.min(axis=-1)
    delta = maxc - minc
    safe = np.where(delta > 0, delta, 1.0)
    rc, gc, bc = (maxc - r) / safe, (maxc - g) / safe, (maxc - b) / safe
    h = np.where(r == maxc, bc - gc, np.where(g == maxc, 2.0 + rc - bc, 4.0 + gc - rc))
    h = np.where(delta > 0, (h / 6.0) % 1.0, 0.0)
    s = np.where(maxc > 0, delta / np.where(maxc > 0, maxc, 1.0), 0.0)
    return np.stack([h, s, maxc], axis=-1)


def hsv_to_rgb(hsv: np.ndarray) -> np.ndarray:
    """(..., 3) hsv in 0..1 -> (..., 3) rgb in 0..1 (the inverse of :func:`rgb_to_hsv`)."""
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    i = np.floor(h * 6.0)
    f = h * 6.0 - i
    p, q, t = v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f))
    i = i.astype(np.int64) % 6
    choices = [np.stack(c, axis=-1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))]
    return np.choose(i[..., None], choices)


def color_jitter(
    rgb: np.ndarray, brightness: float = 1.0, contrast: float = 1.0, saturation: float = 1.0, hue: float = 0.0
) -> np.ndarray:
    """Jitter the colours of one sample's points (see the module docstring for each operation).

    Args:
        rgb: (N, 3) colours in 0..1 (float); all N points get the same factors. The contrast's
            mean grey level is taken over these N points.
        brightness, contrast, saturation: factors (1 = unchanged, >= 0).
        hue: hue turn in degrees (0 = unchanged; 360 turns a full circle).
    Returns:
        (N, 3) jittered colours in 0..1, the dtype of ``rgb``. A factor of exactly 1 (hue 0)
        leaves the colours bit for bit unchanged.
    """
    x = np.asarray(rgb)
    if x.ndim != 2 or x.shape[-1] != 3:
        raise ValueError(f"color_jitter expects rgb of shape (N, 3), got {x.shape}")
    dtype = x.dtype if np.issubdtype(x.dtype, np.floating) else np.float32
    out = x.astype(np.float64)
    if brightness != 1.0:
        out = np.clip(out * brightness, 0.0, 1.0)
    if contrast != 1.0:
        m = float((out @ LUMA).mean())
        out = np.clip(contrast * out + (1.0 - contrast) * m, 0.0, 1.0)
    if saturation != 1.0:
        grey = (out @ LUMA)[:, None]  # (N, 1)
        out = np.clip(saturation * out + (1.0 - saturation) * grey, 0.0, 1.0)
    if hue != 0.0:
        hsv = rgb_to_hsv(out)
        hsv[:, 0] = (hsv[:, 0] + hue / 360.0) % 1.0
        out = np.clip(hsv_to_rgb(hsv), 0.0, 1.0)
    return out.astype(dtype)


def enabled(brightness: float, contrast: float, saturation: float, hue: float) -> bool:
    """Whether any jitter strength is non-zero."""
    return any(v != 0 for v in (brightness, contrast, saturation, hue))
