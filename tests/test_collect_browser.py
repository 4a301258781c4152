"""Issue 14: the collect page end to end in a real browser (headless Chromium via Playwright).

Open the page, click on the cloud, type the waypoint, press Go, then Done; the dataset then holds
an episode whose first waypoint is anchored at the clicked point, and the page requested nothing
outside localhost. Playwright drives the system's ``chromium`` (``executable_path``; Playwright's
own browser download is never used). Skipped when either is missing here; CI installs both
(``.ci/run``, the dev extra) and sets ``SPHINX_LAB_REQUIRE_BROWSER=1``, which turns the skip
into a failure.
"""

from __future__ import annotations

import os
import shutil
import time
from unittest import mock
from urllib.parse import urlparse

import numpy as np
import pytest

from sphinx_lab import tasks

pytestmark = [pytest.mark.sim, pytest.mark.slow]

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REQUIRED = os.environ.get("SPHINX_LAB_REQUIRE_BROWSER") == "1"
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}


def _need(ok: bool, why: str) -> None:
    if not ok:
        (pytest.fail if REQUIRED else pytest.skip)(why)


def _wait(cond, timeout: float, what: str, page=None, poll: float = 0.05):
    """Poll ``cond`` (letting Playwright dispatch the page's events meanwhile)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        v = cond()
        if v:
            return v
        page.wait_for_timeout(poll * 1000) if page is not None else time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _is_local(url: str) -> bool:
    if url.startswith(("blob:", "data:")):  # in-page objects; a blob URL names its page's origin
        inner = url.split(":", 1)[1]
        return url.startswith("data:") or urlparse(inner).hostname in LOCAL_HOSTS
    return urlparse(url).hostname in LOCAL_HOSTS


def test_click_go_done_in_headless_chromium(tmp_path):
    try:
        import viser
        import viser._client_autobuild
        from playwright.sync_api import sync_playwright
    except ImportError as e:
        _need(False, f"needs viser and playwright (pip install -e .[dev]): {e}")
    _need(CHROMIUM is not None, "needs a system Chromium (`apt-get install -y chromium`); Playwright's download is not used")

    from sphinx_lab.collect.app import CollectApp
    from sphinx_lab.collect.session import CollectSession, pick_point
    from sphinx_lab.data.format import MODE_WAYPOINT
    from sphinx_lab.data.reader import HybridDataset
    from sphinx_lab.data.writer import DatasetWriter
    from sphinx_lab.sim.base import SimConfig, make_backend

    t_start = time.time()
    spec = tasks.get("can")
    sim = make_backend("pybullet", spec, SimConfig())
    path = tmp_path / "can_human.h5"
    writer = DatasetWriter(str(path), task="can", task_spec_hash=spec.spec_hash(), backend="pybullet", lock=True)
    session = CollectSession(sim, spec, seed=0, writer=writer, keep_failures=True)
    # as viser's own tests do: never let the client auto-build run (it would try npm)
    with mock.patch.object(viser._client_autobuild, "ensure_client_is_built", lambda: None):
        app = CollectApp(session, host="127.0.0.1", port=0, playback=1.0)
    urls, frames = [], []  # every request URL the page made (websockets included); (time, bytes) per websocket message
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("request", lambda r: urls.append(r.url))
            # (viser's websocket lives in a web worker; Playwright still sees its frames, stamped when
            # dispatched: every wait below lets Playwright dispatch, so the stamps are timely)
            page.on(
                "websocket",
                lambda ws: (urls.append(ws.url), ws.on("framereceived", lambda f: frames.append((time.time(), len(f))))),
            )
            # the page opens looking at the can's top from the front; a click in the middle of the view
            obs = session.obs
            xyz = obs.points_xyz[: obs.points_count]
            can = session.state().object_poses["can"].pa
            aim = xyz[np.argmin(np.linalg.norm(xyz - (can + [0.0, 0.0, 0.06]), axis=1))].astype(float)
            eye = aim + [0.35, 0.0, 0.3]
            app.server.initial_camera.position = tuple(eye)  # the page opens looking at it (position first, then look-at)
            app.server.initial_camera.look_at = tuple(aim)
            page.goto(app.url)
            client = _wait(lambda: next(iter(app.server.get_clients().values()), None), 30, "the page to connect", page)

            # the page applies the initial camera once it has the scene: wait until it reports that view
            # (client.camera holds what the page last reported, until the server assigns it)
            on_can = lambda: (
                np.allclose(client.camera.position, eye, atol=2e-3) and np.allclose(client.camera.look_at, aim, atol=2e-3)
            )
            _wait(on_can, 30, "the page's camera to look at the can", page)
            page.wait_for_timeout(300)
            box = page.locator("canvas").first.bounding_box()
            page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
            _wait(lambda: app.clicks, 15, "the click to reach the server", page)
            click = app.clicks[0]
            z = session.salient
            assert z is not None, f"the click missed the cloud: {click}"
            want = pick_point(xyz, click["origin"], click["direction"])
            np.testing.assert_array_equal(z, xyz[want])
            assert np.linalg.norm(z - aim) < 0.02, (z, aim)  # the point under the middle of the view

            # type the waypoint: 8 cm above the clicked point, gripper open
            target = np.round(z + [0.0, 0.0, 0.08], 3)
            row = page.locator("xpath=//label[text()='Target xyz (m)']/ancestor::*[count(.//input)>=3][1]//input")
            assert row.count() == 3
            for i in range(3):
                row.nth(i).fill(f"{target[i]:.3f}")
                row.nth(i).press("Tab")
            _wait(lambda: np.allclose(app.t_xyz.value, target, atol=1e-4), 10, "the typed waypoint to reach the server", page)
            _wait(lambda: np.allclose(app.gizmo.position, target, atol=1e-4), 5, "the gizmo to follow the typed pose", page)

            n0 = len(frames)
            page.get_by_role("button", name="Go", exact=True).click()
            _wait(lambda: app.go_stats and not app.busy, 60, "Go to finish", page)
            stats = app.go_stats[0]
            assert stats["ok"], stats
            go_frames = [t for t, n in frames[n0:] if n > 5000]  # messages carrying a cloud (2048 points: ~20 kB)
            page_hz = (len(go_frames) - 1) / (go_frames[-1] - go_frames[0]) if len(go_frames) > 1 else 0.0
            print(
                f"\nGo: {stats['steps']} steps in {stats['seconds']:.2f} s, pushed at {stats['hz']:.1f} Hz; "
                f"page received {len(go_frames)} cloud frames at {page_hz:.1f} Hz"
            )
            # the motion streams to the page as it runs (a frame per step); the >= 10 Hz target is a
            # speed target, measured by benchmarks/bench_collect.py, not asserted on a shared CI machine
            assert len(go_frames) >= stats["steps"] // 2 and page_hz > 0

            page.get_by_role("button", name="Done", exact=True).click()
            _wait(lambda: session.saved, 30, "Done to save the episode", page)
            browser.close()
    finally:
        app.close()
        writer.close()
        sim.close()

    ds = HybridDataset(str(path))
    ds.check()
    assert len(ds) == 1
    ep = ds[0]
    assert ep.demonstrator == "human-gui"
    first = int(np.argmax(ep["mode"] == MODE_WAYPOINT))
    np.testing.assert_array_equal(ep["salient"][first], z)
    np.testing.assert_allclose(ep["waypoint"][first, :3], target, atol=1e-5)
    outside = sorted({u for u in urls if not _is_local(u)})
    kinds = {k: sum(u.startswith(k) for u in urls) for k in ("http:", "ws:", "blob:", "data:")}
    print(
        f"requests: {len(urls)} {kinds}: {sorted({u for u in urls if not u.startswith('blob:')})} and blob: URLs of the page; "
        f"outside localhost: {outside}"
    )
    assert urls and not outside, outside
    print(f"browser test: {time.time() - t_start:.1f} s")
