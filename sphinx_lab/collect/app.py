"""The web page of ``sphinx-lab collect``: a viser app around a :class:`~sphinx_lab.collect.session.CollectSession`.

The page shows the fused, cropped cloud (coloured) and the gripper after every step, the wrist
camera, the salient click, the episode's waypoints and clicks so far, and the task's success
predicate. viser serves its own prebuilt client from the installed wheel: nothing is fetched from
the internet. A click in the 3-D view sends a ray; the server picks the cloud point nearest it
(:func:`~sphinx_lab.collect.session.pick_point`), since viser point clouds take no clicks.

All simulator work happens under one lock, one action at a time; Go streams every step to the page
(paced to ``playback`` x real time, ``SimConfig.control_freq`` steps per second; 0 = as fast as possible).
"""

from __future__ import annotations

import threading
import time
from typing import Any, Dict, List, Optional

import numpy as np

from sphinx_lab.collect.session import MAX_JOG_STEP, CollectError, CollectSession
from sphinx_lab.errors import SphinxLabError
from sphinx_lab.geometry import tool_euler, tool_euler_to_quat
from sphinx_lab.spec import Pose

JOG_MOVES = {
    "+x": ((1, 0, 0), 0),
    "-x": ((-1, 0, 0), 0),
    "+y": ((0, 1, 0), 0),
    "-y": ((0, -1, 0), 0),
    "+z": ((0, 0, 1), 0),
    "-z": ((0, 0, -1), 0),
    "+yaw": ((0, 0, 0), 1),
    "-yaw": ((0, 0, 0), -1),
    "hold": ((0, 0, 0), 0),
}
CLICK_RGB = (255, 140, 0)
SALIENT_RGB = (255, 0, 255)


def gripper_lines(opening: float) -> np.ndarray:
    """(5, 2, 3) line segments of a gripper glyph in the TCP frame (tool z = approach, fingers
    along tool y, ``opening`` 1 open .. 0 closed)."""
    w = 0.004 + 0.036 * float(np.clip(opening, 0.0, 1.0))
    L = 0.05
    return np.array(
        [
            [[0, -w, 0], [0, -w, -L]],
            [[0, w, 0], [0, w, -L]],
            [[0, -w, -L], [0, w, -L]],
            [[0, 0, -L], [0, 0, -2 * L]],
            [[0, 0, 0], [0, 0, 0.015]],
        ],
        dtype=np.float32,
    )


class CollectApp:
    """The viser server and page for one session. ``url`` is where to open it; :meth:`close` stops it."""

    def __init__(
        self, session: CollectSession, host: str = "127.0.0.1", port: int = 8080, playback: float = 1.0, point_size=0.006
    ):
        import viser

        self.session, self.playback, self.point_size = session, float(playback), float(point_size)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host = host
        self.lock = threading.Lock()
        self.clicks: List[Dict[str, Any]] = []  # every click: ray origin, direction, picked point (None: missed)
        self.go_stats: List[Dict[str, Any]] = []  # per Go: steps, seconds, streamed frames per second
        self.busy = False
        self._build_scene()
        self._build_gui()
        self._refresh(full=True)

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.server.get_port()}"

    def close(self) -> None:
        self.server.stop()

    # -- layout ----------------------------------------------------------------------------------

    def _build_scene(self) -> None:
        sc, spec = self.server.scene, self.session.spec
        lo, hi = (np.asarray(v, float) for v in (spec.scene().crop_min, spec.scene().crop_max))
        centre = (lo + hi) / 2
        centre[2] = lo[2]
        self.server.initial_camera.look_at = tuple(centre)
        self.server.initial_camera.position = tuple(centre + np.array([0.7, 0.0, 0.5]))
        obs = self.session.obs
        self.cloud = sc.add_point_cloud(
            "/cloud", obs.points_xyz, obs.points_rgb, point_size=self.point_size, point_shape="circle"
        )
        self.gripper = sc.add_frame("/gripper", axes_length=0.04, axes_radius=0.002)
        self.gripper_glyph = sc.add_line_segments("/gripper/glyph", gripper_lines(1.0), (40, 40, 40), thickness=0.003)
        self.gizmo = sc.add_transform_controls("/target", scale=0.12, depth_test=False)
        sc.add_line_segments("/target/glyph", gripper_lines(1.0), (30, 120, 255), thickness=0.003)
        self.salient_marker = sc.add_icosphere("/salient", radius=0.01, color=SALIENT_RGB, visible=False)
        self.history_nodes: List[Any] = []
        sc.on_click()(self._on_click)
        self.gizmo.on_update(self._on_gizmo)

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status = gui.add_markdown("")
        self.wrist = gui.add_image(self.session.obs.wrist_rgb, label="wrist camera")
        self.mode = gui.add_button_group("Mode", ("Waypoint", "Dense"))
        self.mode.on_click(self._on_mode)
        with gui.add_folder("Waypoint") as self.wp_folder:
            self.t_xyz = gui.add_vector3("Target xyz (m)", (0.0, 0.0, 0.2), step=0.001)
            self.t_rpy = gui.add_vector3("Target tool rpy (deg)", (0.0, 0.0, 0.0), step=1.0)
            self.t_open = gui.add_checkbox("Gripper open", True)
            snap = gui.add_button("Target = gripper")
            self.go = gui.add_button("Go", color="green")
        with gui.add_folder("Dense", visible=False) as self.dense_folder:
            self.step_mm = gui.add_slider("Step (mm)", 1.0, MAX_JOG_STEP * 1000, 0.5, 5.0)
            self.yaw_deg = gui.add_slider("Yaw step (deg)", 1.0, 5.0, 0.5, 3.0)
            self.jog_xy = gui.add_button_group("Jog xy", ("+x", "-x", "+y", "-y"))
            self.jog_z = gui.add_button_group("Jog z / yaw", ("+z", "-z", "+yaw", "-yaw"))
            self.jog_g = gui.add_button_group("Gripper", ("open", "close", "hold"))
        with gui.add_folder("Episode"):
            self.undo_btn = gui.add_button("Undo", color="gray")
            self.done_btn = gui.add_button("Done", color="blue")
            self.discard_btn = gui.add_button("Discard", color="red")
            self.reset_btn = gui.add_button("Reset", color="gray")
        self.history_md = gui.add_markdown("")
        self.t_xyz.on_update(self._on_fields)
        self.t_rpy.on_update(self._on_fields)
        snap.on_click(lambda e: self._run(self._snap_target))
        self.go.on_click(lambda e: self._run(self._go, e))
        for g in (self.jog_xy, self.jog_z, self.jog_g):
            g.on_click(lambda e: self._run(self._jog, e.target.value, e))
        self.undo_btn.on_click(lambda e: self._run(self._undo, e))
        self.done_btn.on_click(lambda e: self._run(self._done, e))
        self.discard_btn.on_click(lambda e: self._run(self._discard, e))
        self.reset_btn.on_click(lambda e: self._run(self._reset, e))

    # -- plumbing --------------------------------------------------------------------------------

    def _run(self, fn, *args) -> None:
        """Run one action under the lock; a second action meanwhile is refused, user errors are shown."""
        if not self.lock.acquire(blocking=False):
            self._tell("busy", "wait until the current motion has finished", "yellow")
            return
        self.busy = True
        try:
            fn(*args)
        except SphinxLabError as e:
            self._tell("not done", str(e), "red")
            self._set_status(str(e))
        finally:
            self.busy = False
            self.lock.release()

    def _tell(self, title: str, body: str, color: str = "blue") -> None:
        for client in self.server.get_clients().values():
            client.add_notification(title, body, auto_close_seconds=4.0, color=color)

    def _set_status(self, message: str = "") -> None:
        s = self.session
        lines = [
            f"**{s.spec.name}** on {s.sim.name}, seed {s.seed} · saved this session: {len(s.saved)}",
            f"mode **{s.mode}** · {len(s.segments)} segment(s), {s.num_steps} step(s) · "
            f"task solved: **{'yes' if s.task_success() else 'no'}**",
        ]
        if s.salient is not None:
            lines.append("salient z = (" + ", ".join(f"{v:.3f}" for v in s.salient) + ")")
        if message:
            lines.append(f"_{message}_")
        self.status.content = "  \n".join(lines)

    def _push(self, obs) -> None:
        """Show one observation: the cloud, the gripper, the wrist image."""
        st = self.session.sim.get_state()
        with self.server.atomic():
            self.cloud.points = np.asarray(obs.points_xyz, np.float32)
            self.cloud.colors = np.asarray(obs.points_rgb, np.uint8)
            self.gripper.position = tuple(st.ee_pose.p)
            self.gripper.wxyz = tuple(st.ee_pose.q)
            self.gripper_glyph.points = gripper_lines(obs.gripper)
            self.wrist.image = obs.wrist_rgb
        self.server.flush()

    def _refresh(self, full: bool = False, message: str = "") -> None:
        """Redraw everything from the session: after a reset, an undo, a done."""
        s = self.session
        self._push(s.obs)
        if s.salient is not None:
            self.salient_marker.position = tuple(float(v) for v in s.salient)
        self.salient_marker.visible = s.salient is not None
        for h in self.history_nodes:
            h.remove()
        self.history_nodes = []
        rows = []
        for i, seg in enumerate(s.segments):
            if seg.kind == "waypoint":
                p = seg.target
                self.history_nodes.append(
                    self.server.scene.add_frame(f"/history/wp{i}", axes_length=0.03, axes_radius=0.0015, position=p.p, wxyz=p.q)
                )
                self.history_nodes.append(
                    self.server.scene.add_icosphere(
                        f"/history/click{i}", radius=0.005, color=CLICK_RGB, position=tuple(seg.salient)
                    )
                )
                grip = "open" if seg.gripper > 0.5 else "closed"
                xyz = ", ".join(f"{v:.3f}" for v in p.p)
                click = ", ".join(f"{v:.3f}" for v in seg.salient)
                rows.append(f"{i + 1}. waypoint ({xyz}) {grip}, k={seg.k}, click ({click})")
            else:
                rows.append(f"{i + 1}. dense, {len(seg.steps)} step(s)")
        self.history_md.content = "**Episode so far**  \n" + ("  \n".join(rows) if rows else "_nothing yet_")
        if full:  # a new episode: the target back on the gripper, waypoint mode
            self._snap_target()
            self._show_mode()
        self._set_status(message)

    # -- callbacks -------------------------------------------------------------------------------

    def _on_click(self, event) -> None:
        self._run(self._click, event)

    def _click(self, event) -> None:
        point = self.session.click(event.ray_origin, event.ray_direction)
        self.clicks.append(
            {
                "origin": tuple(event.ray_origin),
                "direction": tuple(event.ray_direction),
                "point": None if point is None else point,
            }
        )
        if point is None:
            self._tell("no point there", "the click missed the cloud; click on a point", "yellow")
            return
        self.salient_marker.position = tuple(float(v) for v in point)
        self.salient_marker.visible = True
        self._set_status("salient point selected")

    def _set_target(self, pose: Pose, fields: bool = True, gizmo: bool = True) -> None:
        if fields:  # a server-side assignment: its update callbacks see no client and are ignored
            self.t_xyz.value = tuple(round(float(v), 4) for v in pose.p)
            self.t_rpy.value = tuple(round(float(v), 2) for v in np.rad2deg(tool_euler(pose.qa)))
        if gizmo:
            self.gizmo.position = tuple(pose.p)
            self.gizmo.wxyz = tuple(pose.q)

    def _fields_pose(self) -> Pose:
        q = tool_euler_to_quat(np.deg2rad(np.asarray(self.t_rpy.value, float)))
        return Pose.from_arrays(np.asarray(self.t_xyz.value, float), q)

    # async: awaited in order on the server's event loop, so the last edit always wins
    async def _on_fields(self, event) -> None:
        if event.client is not None:  # typed on the page
            self._set_target(self._fields_pose(), fields=False)

    async def _on_gizmo(self, event) -> None:
        h = event.target
        self._set_target(Pose.from_arrays(h.position, h.wxyz), gizmo=False)

    def _snap_target(self) -> None:
        _, grip = self.session.last_command()
        self._set_target(self.session.sim.get_state().ee_pose)
        self.t_open.value = grip > 0.5

    def _on_mode(self, event) -> None:
        self._run(self._set_mode, event.target.value.lower())

    def _set_mode(self, mode: str) -> None:
        self.session.set_mode(mode)
        self._show_mode()
        self._set_status(f"{mode} mode")

    def _show_mode(self) -> None:
        mode = self.session.mode
        self.wp_folder.visible = mode == "waypoint"
        self.dense_folder.visible = mode == "dense"
        self.gizmo.visible = mode == "waypoint"

    def _paced(self):
        """An ``on_step`` that shows each step, paced to ``playback`` x real time; counts frames."""
        period = 0.0 if self.playback <= 0 else 1.0 / (self.session.sim.cfg.control_freq * self.playback)
        times: List[float] = []

        def on_step(obs) -> None:
            if times and period:
                wait = times[-1] + period - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            self._push(obs)
            times.append(time.perf_counter())

        return on_step, times

    def _go(self, event=None) -> None:
        if self.session.mode != "waypoint":
            raise CollectError("switch to Waypoint mode to execute a waypoint")
        on_step, times = self._paced()
        t0 = time.perf_counter()
        info = self.session.go(self._fields_pose(), 1.0 if self.t_open.value else 0.0, on_step=on_step)
        secs = time.perf_counter() - t0
        hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        self.go_stats.append({"steps": len(times), "seconds": secs, "hz": hz, **info})
        if not info["ok"]:
            self._tell("waypoint rolled back", info["error"], "red")
        self._refresh(message=info["error"] or f"Go: {info['steps']} steps (k={info['k']}), streamed at {hz:.1f} Hz")

    def _jog(self, label: str, event=None) -> None:
        if label in ("open", "close"):
            self.session.jog(gripper=1.0 if label == "open" else 0.0, on_step=self._push)
        else:
            d, yaw = JOG_MOVES[label]
            step = float(self.step_mm.value) / 1000.0
            self.session.jog(np.asarray(d, float) * step, yaw * np.deg2rad(float(self.yaw_deg.value)), on_step=self._push)
        self._refresh(message=f"dense {label}")

    def _undo(self, event=None) -> None:
        did = self.session.undo()
        msg = "undone" if did else "nothing to undo"
        if did and self.session.last_replay_gap > 1e-3:
            msg += f" (the replayed state differs by {1000 * self.session.last_replay_gap:.1f} mm)"
        self._refresh(message=msg)

    def _done(self, event=None) -> None:
        ep, name = self.session.done()
        solved = "task solved" if ep.success else "task NOT solved"
        msg = f"saved {name or 'episode'} ({ep.num_steps} steps, {solved}); new scene, seed {self.session.seed}"
        self._tell("episode saved", msg, "green")
        self._refresh(full=True, message=msg)

    def _discard(self, event=None) -> None:
        self.session.discard()
        self._refresh(full=True, message=f"discarded; new scene, seed {self.session.seed}")

    def _reset(self, event=None) -> None:
        self.session.reset()
        self._refresh(full=True, message=f"reset; seed {self.session.seed} again")


def serve_forever(app: CollectApp, poll_s: float = 0.5, stop: Optional[threading.Event] = None) -> None:
    """Block until Ctrl-C (or ``stop`` is set); the server runs in its own threads."""
    stop = stop or threading.Event()
    while not stop.wait(poll_s):
        pass
