"""Collect hybrid demonstrations by hand in a web page: ``sphinx-lab collect`` (see ``docs/collect.md``).

    sphinx-lab collect --task can --backend pybullet --out data/can_human.h5

starts a local web app (viser, the optional ``[ui]`` extra) and prints its URL. The demonstrator
clicks a salient point on the cloud, drags the gizmo (or types a pose) to set a waypoint, presses
Go, switches to Dense mode for jog steps, and ends with Done / Discard / Reset. Episodes go into
the usual hybrid HDF5 format (demonstrator ``human-gui``) through the crash-safe
:class:`~sphinx_lab.data.writer.DatasetWriter`, so ``sphinx-lab inspect`` and training read them
like any scripted dataset.

:mod:`sphinx_lab.collect.session` is the recording state machine (no viser import);
:mod:`sphinx_lab.collect.app` the page. This module imports neither viser nor a simulator.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass, field
from typing import List, Optional

from sphinx_lab.controller import ControllerConfig
from sphinx_lab.errors import ConfigError

UI_INSTALL = "pip install -e .[ui]"
UI_HINT = f"sphinx-lab collect needs the optional [ui] extra (the viser web viewer); install it with `{UI_INSTALL}`"


@dataclass
class CollectConfig:
    """Options of ``sphinx-lab collect``."""

    task: str = "can"
    """Task name (see ``tasks.names()``)."""
    backend: str = "pybullet"
    """Simulator backend: pybullet (fast on a laptop's CPU) or maniskill."""
    out: str = "data/{task}_human.h5"
    """Output HDF5 file; ``{task}`` is replaced by the task name. An existing file is appended to."""
    seed: int = 0
    """First seed (scene); seeds already in ``--out`` are skipped, each new episode takes the next one."""
    host: str = "127.0.0.1"
    """Address the web app listens on (``0.0.0.0``: reachable from other machines of the network)."""
    port: int = 8080
    """Port of the web app (the next free one if taken)."""
    keep_failures: bool = False
    """Done also stores an episode whose task is not solved (``success`` False); otherwise Done refuses it."""
    playback: float = 1.0
    """Speed of Go's motion on the page: 1 = real time (``control_freq`` steps per second), 0 = as fast as possible."""
    num_points: int = 2048
    """Points per stored cloud (FPS of the fused, cropped cloud)."""
    wrist_size: int = 96
    """Wrist camera image side (pixels)."""
    camera_size: Optional[int] = None
    """Override the external cameras' resolution (pixels per side); default: the task's."""
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    """The linear waypoint controller that executes the waypoints."""


def require_viser():
    """Import viser, or raise the one-line :class:`ConfigError` naming the extra to install."""
    try:
        import viser
    except ImportError:
        raise ConfigError(UI_HINT) from None
    return viser


def run(cfg: CollectConfig, ready=None, stop=None) -> List[str]:
    """Serve the page until Ctrl-C (or ``stop``, a ``threading.Event``, is set); returns the names
    of the episodes saved. ``ready(app)`` is called once the page is up (tests)."""
    require_viser()
    from sphinx_lab import tasks
    from sphinx_lab.collect.app import CollectApp, serve_forever
    from sphinx_lab.collect.session import CollectSession
    from sphinx_lab.data.writer import DatasetWriter, check_compatible, writer_lock_path
    from sphinx_lab.generate import check_out
    from sphinx_lab.sim.base import SimConfig, backend_names, make_backend

    spec = tasks.get(cfg.task)
    if cfg.backend not in backend_names():
        raise ConfigError(f"unknown backend '{cfg.backend}'; known backends: {', '.join(backend_names())}")
    if not 0 < cfg.num_points:
        raise ConfigError(f"--num-points must be positive, got {cfg.num_points}")
    out = cfg.out.format(task=spec.name)
    check_out(out)  # a folder, another kind of file, an unwritable place: an error before anything is created
    if os.path.exists(out):
        check_compatible(out, spec.name, spec.spec_hash())
    created = [p for p in (out, writer_lock_path(out)) if not os.path.lexists(p)]
    sim_cfg = SimConfig(num_points=cfg.num_points, wrist_size=cfg.wrist_size, camera_size=cfg.camera_size)
    sim = make_backend(cfg.backend, spec, sim_cfg)
    saved: List[str] = []
    try:
        with DatasetWriter(out, task=spec.name, task_spec_hash=spec.spec_hash(), backend=cfg.backend, lock=True) as writer:
            session = CollectSession(sim, spec, cfg.seed, writer, cfg.controller, cfg.keep_failures)
            app = CollectApp(session, cfg.host, cfg.port, cfg.playback)
            try:
                print(f"sphinx-lab collect: open {app.url} in a browser  (task {spec.name}, {cfg.backend}, saving to {out})")
                print("Ctrl-C stops; every episode saved with Done is already on disk", flush=True)
                if ready is not None:
                    ready(app)
                serve_forever(app, stop=stop)
            finally:
                saved = list(session.saved)
                app.close()
    finally:
        sim.close()
        if not saved:  # nothing recorded: leave nothing behind that this run created
            for p in created:
                with contextlib.suppress(OSError):
                    os.unlink(p)
    print(f"sphinx-lab collect: {len(saved)} episode(s) saved to {out}")
    return saved


def cmd_collect(argv: List[str]) -> int:
    """``sphinx-lab collect --task can --backend pybullet --out data/can_human.h5``."""
    import tyro

    cfg = tyro.cli(CollectConfig, args=argv, prog="sphinx-lab collect")
    run(cfg)
    return 0
