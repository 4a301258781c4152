"""Benchmark the point-cloud core: FPS 16k -> 1024 points and the fusion of two 128x128 views.

    .venv/bin/python benchmarks/bench_pointcloud.py [--repeats 20]

Writes ``benchmarks/results/pointcloud.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from sphinx_lab import geometry as G
from sphinx_lab import io


def timeit(fn, repeats):
    fn()  # warm-up
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), float(np.min(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "pointcloud.json"))
    a = ap.parse_args()
    rng = np.random.default_rng(0)
    cloud = rng.uniform(-0.3, 0.3, (16384, 3)).astype(np.float32)
    res = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cpus"}
    med, best = timeit(lambda: G.fps(cloud, 1024, rng=rng), a.repeats)
    res["fps_16k_to_1024_random_start_ms"] = {"median": 1e3 * med, "min": 1e3 * best}
    med, best = timeit(lambda: G.fps(cloud, 1024, start=0), a.repeats)
    res["fps_16k_to_1024_exact_start_ms"] = {"median": 1e3 * med, "min": 1e3 * best}
    if a.repeats >= 3:
        t = time.perf_counter()
        G.fps_reference(cloud, 1024)
        res["fps_16k_to_1024_numpy_reference_ms"] = 1e3 * (time.perf_counter() - t)

    K = np.array([[110.0, 0, 64], [0, 110.0, 64], [0, 0, 1]])
    views = []
    for eye in ([0.5, 0.4, 0.5], [-0.3, -0.5, 0.6]):
        T = G.look_at_cv(eye, [0, 0, 0.02])
        depth = rng.uniform(0.5, 0.9, (128, 128))
        rgb = rng.integers(0, 255, (128, 128, 3), dtype=np.uint8)
        views.append((depth, T, rgb))

    def fuse():
        pts = [(G.backproject_depth(d, K, T), rgb) for d, T, rgb in views]
        return G.fuse_and_crop(pts, (-1, -1, -1), (1, 1, 1))

    med, best = timeit(fuse, a.repeats)
    res["fuse_two_128px_views_ms"] = {"median": 1e3 * med, "min": 1e3 * best}
    io.write_json(a.out, res)
    print(io.dumps(res))


if __name__ == "__main__":
    main()
