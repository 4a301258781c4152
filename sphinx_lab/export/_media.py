"""Helpers of the LeRobot export: H.264 video files (PyAV) and LeRobot-style feature statistics.

Kept apart from :mod:`sphinx_lab.export.lerobot` (the layout, the writer and the reader) so that
each file stays short. ``av`` and ``pyarrow`` are imported lazily: the package imports without the
``lerobot`` extra, and a command that needs them says how to install them.
"""

from __future__ import annotations

import os
from fractions import Fraction
from typing import Dict, List, Optional, Tuple

import numpy as np

from sphinx_lab.errors import ConfigError

INSTALL_HINT = "pip install 'sphinx-lab[lerobot]' (or: pip install 'pyarrow>=14' 'av>=12')"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
"""The quantile stats lerobot (>= 0.4) stores next to min/max/mean/std/count (``q01`` ... ``q99``)."""


def require(module: str):
    """Import ``pyarrow`` / ``av`` (or a submodule) or raise one :class:`ConfigError` with the install command."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ConfigError(f"the LeRobot format needs {module.split('.')[0]!r}, which is not installed: {INSTALL_HINT}") from None


# ----------------------------------------------------------------------------------------------
# Video
# ----------------------------------------------------------------------------------------------


class VideoFile:
    """One mp4 file of a video key being written: H.264 frames appended episode after episode.

    Frame ``i`` of the file has the presentation time ``i / fps`` exactly (time base ``1/fps`` in the
    encoder), no B-frames (decoders need no reordering delay), a key frame every ``gop`` frames (as
    lerobot's own encoder, for fast random access while training)."""

    def __init__(self, path: str, fps: int, height: int, width: int, crf: int, gop: int, pix_fmt: str):
        av = require("av")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        self.path, self.fps, self.frames, self.bytes = path, int(fps), 0, 0
        self._c = av.open(path, "w", format="mp4")
        s = self._c.add_stream("libx264", rate=self.fps)
        s.width, s.height, s.pix_fmt = int(width), int(height), pix_fmt
        s.codec_context.time_base = Fraction(1, self.fps)
        s.options = {"crf": str(int(crf)), "g": str(int(gop)), "bf": "0", "preset": "medium"}
        self._s = s
        self._av = av

    def append(self, frames: np.ndarray) -> Tuple[float, float]:
        """Encode ``frames`` (T, H, W, 3) uint8; returns (from_timestamp, to_timestamp) in the file."""
        t0 = self.frames
        for img in frames:
            f = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            f.pts, f.time_base = self.frames, Fraction(1, self.fps)
            self._mux(self._s.encode(f))
            self.frames += 1
        return t0 / self.fps, self.frames / self.fps

    def _mux(self, packets) -> None:
        for p in packets:
            self.bytes += p.size
            self._c.mux(p)

    def close(self) -> None:
        if self._c is not None:
            self._mux(self._s.encode())
            self._c.close()
            self._c = None


def pick_pix_fmt(height: int, width: int, pix_fmt: str) -> str:
    """``pix_fmt``, or ``yuv444p`` where 4:2:0 chroma subsampling needs even sides and a side is odd."""
    if pix_fmt == "yuv420p" and (height % 2 or width % 2):
        return "yuv444p"
    return pix_fmt


def read_video(path: str, fps: int) -> Tuple[Dict[int, np.ndarray], Dict[str, object]]:
    """Decode a whole mp4 file: ``{frame_index: (H, W, 3) uint8}`` (frame index = round(time * fps))
    and the stream's properties (codec, pix_fmt, height, width, frames, time base)."""
    av = require("av")
    out: Dict[int, np.ndarray] = {}
    with av.open(path) as c:
        st = c.streams.video[0]
        props = {
            "codec": st.codec_context.name,
            "pix_fmt": st.codec_context.pix_fmt,
            "height": st.codec_context.height,
            "width": st.codec_context.width,
            "time_base": st.time_base,
        }
        for fr in c.decode(st):
            out[int(round(float(fr.pts * fr.time_base) * fps))] = fr.to_ndarray(format="rgb24")
    props["frames"] = len(out)
    return out, props


def video_info(height: int, width: int, fps: int, pix_fmt: str) -> Dict[str, object]:
    """The ``info`` block of a video feature in ``meta/info.json`` (the keys lerobot's ``get_video_info`` writes)."""
    return {
        "video.height": int(height),
        "video.width": int(width),
        "video.codec": "h264",
        "video.pix_fmt": pix_fmt,
        "video.is_depth_map": False,
        "video.fps": int(fps),
        "video.channels": 3,
        "has_audio": False,
    }


# ----------------------------------------------------------------------------------------------
# Statistics (meta/stats.json and the stats/<key>/<stat> columns of the episodes metadata)
# ----------------------------------------------------------------------------------------------


def feature_stats(x: np.ndarray, image: bool = False, point_axis: bool = False) -> Dict[str, np.ndarray]:
    """LeRobot-style statistics of one feature over frames (axis 0): min, max, mean, std, count and
    the quantiles q01, q10, q50, q90, q99.

    An image feature (T, H, W, 3) uint8 is reduced per channel over frames and pixels and scaled to
    0..1 (shape (3, 1, 1), as lerobot stores image stats); a point-cloud feature (T, N, 6) over
    frames and points (shape (6,)). NaN entries (the salient point of a dense step) are ignored."""
    x = np.asarray(x)
    if image:
        v = np.moveaxis(x, -1, 0).reshape(x.shape[-1], -1).astype(np.float64) / 255.0  # (3, T*H*W)
        axis, keep = 1, (3, 1, 1)
    elif point_axis:
        v = x.reshape(-1, x.shape[-1]).astype(np.float64)
        axis, keep = 0, (x.shape[-1],)
    else:
        v = x.reshape(len(x), -1).astype(np.float64)
        axis, keep = 0, x.shape[1:] or (1,)
    if np.isnan(v).all(axis=axis).any():  # a column with no value at all: zeros (never NaN in the JSON)
        v = np.where(np.isnan(v).all(axis=axis, keepdims=True), 0.0, v)
    out = {
        "min": np.nanmin(v, axis=axis),
        "max": np.nanmax(v, axis=axis),
        "mean": np.nanmean(v, axis=axis),
        "std": np.nanstd(v, axis=axis),
    }
    for q in QUANTILES:
        out[f"q{int(round(q * 100)):02d}"] = np.nanquantile(v, q, axis=axis)
    out = {k: a.reshape(keep) for k, a in out.items()}
    out["count"] = np.array([len(x)], np.int64)
    return out


def aggregate_stats(parts: List[Dict[str, np.ndarray]]) -> Dict[str, np.ndarray]:
    """Combine per-episode stats of one feature (exact for min/max/mean/std/count; the quantiles are
    the count-weighted mean of the episodes', as lerobot aggregates them)."""
    n = np.array([float(p["count"][0]) for p in parts])
    w = (n / n.sum()).reshape((-1,) + (1,) * parts[0]["mean"].ndim)
    means = np.stack([p["mean"] for p in parts])
    mean = (w * means).sum(0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2)).sum(0)
    out = {
        "min": np.min([p["min"] for p in parts], axis=0),
        "max": np.max([p["max"] for p in parts], axis=0),
        "mean": mean,
        "std": np.sqrt(var),
    }
    for k in parts[0]:
        if k.startswith("q"):
            out[k] = (w * np.stack([p[k] for p in parts])).sum(0)
    out["count"] = np.array([int(n.sum())], np.int64)
    return out


def jsonable_stats(stats: Dict[str, Dict[str, np.ndarray]]) -> Dict[str, Dict[str, list]]:
    return {k: {s: np.asarray(a).tolist() for s, a in v.items()} for k, v in stats.items()}


def stats_columns(stats: Dict[str, Dict[str, np.ndarray]], prefix: str = "stats") -> Dict[str, Optional[list]]:
    """Flattened ``stats/<feature>/<stat>`` entries of one episode row (nested lists)."""
    return {f"{prefix}/{k}/{s}": np.asarray(a).tolist() for k, v in stats.items() for s, a in v.items()}
