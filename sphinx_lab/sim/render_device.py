"""Pick a render device for SAPIEN/ManiSkill: a GPU Vulkan ICD if present, else Mesa lavapipe.

:func:`configure` must run before ``sapien`` is imported. It never overrides a
``VK_ICD_FILENAMES`` (or ``VK_DRIVER_FILES``) that the user has set.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
from dataclasses import dataclass
from typing import Optional

from sphinx_lab.errors import BackendError

ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d", "/usr/local/share/vulkan/icd.d")
LVP_FIX = (
    "install Mesa's lavapipe CPU Vulkan driver (Mesa >= 24). On Debian 12: `make setup` does it, or by hand:\n"
    "    echo 'deb http://deb.debian.org/debian bookworm-backports main' > /etc/apt/sources.list.d/backports.list\n"
    "    apt-get update && apt-get install -y -t bookworm-backports mesa-vulkan-drivers\n"
    "  Or use the PyBullet backend, which needs no Vulkan: --backend pybullet"
)


class RenderUnavailableError(BackendError):
    """No usable Vulkan device for SAPIEN/ManiSkill; the message says how to install one."""


@dataclass
class RenderDevice:
    kind: str  # "gpu", "lavapipe" or "none"
    icd: Optional[str]
    detail: str
    user_set: bool = False

    @property
    def usable(self) -> bool:
        return self.kind != "none"

    @property
    def sim_backend(self) -> str:
        return "physx_cpu"

    @property
    def render_backend(self) -> str:
        return "sapien_cpu" if self.kind == "lavapipe" else "gpu"


def _icds():
    out = []
    for d in ICD_DIRS:
        out += sorted(glob.glob(os.path.join(d, "*.json")))
    return out


def _nvidia_present() -> bool:
    return os.path.exists("/dev/nvidia0") or (
        shutil.which("nvidia-smi") is not None and subprocess.run(["nvidia-smi", "-L"], capture_output=True).returncode == 0
    )


def _mesa_version() -> Optional[str]:
    try:
        r = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "mesa-vulkan-drivers"], capture_output=True, text=True)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except FileNotFoundError:
        return None


def detect() -> RenderDevice:
    """Inspect the machine (no Vulkan calls) and say which render device SAPIEN should use."""
    user = os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    icds = _icds()
    if user:
        missing = [p for p in user.split(os.pathsep) if p and not os.path.exists(p)]
        if missing:
            return RenderDevice("none", user, f"VK_ICD_FILENAMES={user} names missing file(s) {missing}", user_set=True)
        kind = "lavapipe" if "lvp" in user else "gpu"
        return RenderDevice(kind, user, f"VK_ICD_FILENAMES set by the user: {user}", user_set=True)
    nv = [p for p in icds if "nvidia" in os.path.basename(p)]
    if nv and _nvidia_present():
        return RenderDevice("gpu", nv[0], f"NVIDIA Vulkan ICD {nv[0]}")
    lvp = [p for p in icds if "lvp" in os.path.basename(p)]
    if lvp:
        ver = _mesa_version()
        major = None
        if ver:
            try:
                major = int(ver.split(":")[-1].split(".")[0])
            except ValueError:
                major = None
        if major is not None and major < 24:
            return RenderDevice("none", lvp[0], f"lavapipe from Mesa {ver} is too old for SAPIEN (needs >= 24)")
        return RenderDevice("lavapipe", lvp[0], f"Mesa lavapipe (CPU) {ver or ''}".strip())
    return RenderDevice("none", None, "no Vulkan ICD found")


_configured: Optional[RenderDevice] = None


def configure() -> RenderDevice:
    """Set up the environment for SAPIEN before it is imported; returns the chosen device.

    Raises :class:`RenderUnavailableError` (a ``BackendError``, and so a ``RuntimeError``) with
    the fix when no usable device exists.
    """
    global _configured
    if _configured is not None:
        return _configured
    dev = detect()
    if not dev.usable:
        raise RenderUnavailableError(f"ManiSkill rendering is unavailable: {dev.detail}.\n  Fix: {LVP_FIX}")
    if dev.kind == "lavapipe" and not dev.user_set:
        os.environ["VK_ICD_FILENAMES"] = dev.icd  # the user set nothing, so this overrides nothing
    _configured = dev
    return dev
