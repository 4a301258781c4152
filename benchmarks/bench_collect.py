"""How fast `sphinx-lab collect` streams a Go to the page, on PyBullet (issue target: >= 10 Hz).

    .venv/bin/python benchmarks/bench_collect.py

Starts the collect app's viser server on a free local port (no browser: the server-side cost of
each streamed step, i.e. one control step, one capture of the cloud and wrist image, and one push
to the scene), then executes a few waypoints of the Can demonstrator with Go at ``playback = 1``
(real time: the page sees the motion at the controller's 20 Hz when the machine keeps up) and at
``playback = 0`` (as fast as it goes). Results go to ``benchmarks/results/collect.json`` with the
load average; the browser end to end is tests/test_collect_browser.py.
"""

from __future__ import annotations

import os
import time

import numpy as np

from sphinx_lab import io, tasks
from sphinx_lab.collect.app import CollectApp
from sphinx_lab.collect.session import CollectSession
from sphinx_lab.sim.base import SimConfig, make_backend
from sphinx_lab.spec import WaypointSegment


def main(out: str = "benchmarks/results/collect.json") -> dict:
    load0 = os.getloadavg()
    spec = tasks.get("can")
    sim = make_backend("pybullet", spec, SimConfig())
    res = {"task": "can", "backend": "pybullet", "control_freq": sim.cfg.control_freq, "load_avg_start": load0, "runs": []}
    for playback in (1.0, 0.0):
        session = CollectSession(sim, spec, seed=0)
        app = CollectApp(session, port=0, playback=playback)
        try:
            segs = spec.solve(session.state0, spec.demo_rng(0))
            t0 = time.perf_counter()
            for seg in [s for s in segs if isinstance(s, WaypointSegment)][:3]:
                session.set_salient(seg.salient)
                on_step, times = app._paced()
                info = session.go(seg.pose, seg.gripper, on_step=on_step)
                hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
                res["runs"].append({"playback": playback, "waypoint": seg.name, "steps": len(times), "hz": hz, "ok": info["ok"]})
                print(res["runs"][-1], flush=True)
            res.setdefault("wall_s", {})[str(playback)] = time.perf_counter() - t0
        finally:
            app.close()
    for pb in (1.0, 0.0):
        rows = [r for r in res["runs"] if r["playback"] == pb]
        res[f"mean_hz_playback_{pb:g}"] = float(np.mean([r["hz"] for r in rows]))
    res["load_avg_end"] = os.getloadavg()
    sim.close()
    io.write_json(out, res)
    return res


if __name__ == "__main__":
    main()
