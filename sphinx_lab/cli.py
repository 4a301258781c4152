"""The ``sphinx-lab`` command line (also ``python -m sphinx_lab``).

Sub-commands::

    sphinx-lab doctor                      versions + which render device works (exit 1 + fix if none)
    sphinx-lab inspect PATH                summary of a hybrid dataset file
    sphinx-lab generate --task can ...     scripted demos -> dataset   (GenerateConfig)
    sphinx-lab train POLICY [PRESET] ...   train a registered policy (waypoint, dense, hybrid, ...; presets smoke/teach/paper)
    sphinx-lab eval --ckpt ...             closed-loop evaluation      (EvalConfig)

Each sub-command's flags come from a ``@dataclass`` config parsed by ``tyro``; ``--help`` lists them
with their docstrings. Known user errors (a bad dataset, an unknown task, a missing render device)
(any :class:`sphinx_lab.errors.SphinxLabError`) print one clear message, no traceback, and exit with
status 2.
"""

from __future__ import annotations

import sys
from typing import Callable, Dict, List, Optional, Tuple

from sphinx_lab.errors import SphinxLabError

USAGE = """usage: sphinx-lab <command> [options]

commands:
  doctor            print versions and the usable render device; exit 1 with the fix if none
  inspect PATH      summarise a hybrid dataset (.h5), after a light validation (--validate: full)
  generate          record scripted hybrid demonstrations into a dataset
  collect           record hybrid demonstrations by hand in a local web page (the [ui] extra; docs/collect.md)
  train POLICY      train a registered policy (waypoint, dense, hybrid, ...: `sphinx-lab train --help`)
  eval              evaluate a trained policy in closed loop in simulation
  export lerobot    write a hybrid dataset as a LeRobot v3.0 dataset folder (docs/export.md)
  import lerobot    rebuild a hybrid dataset (.h5) from a `sphinx-lab export lerobot --with-cloud` folder

run `sphinx-lab <command> --help` for the options of a command.
"""


def _versions() -> Dict[str, str]:
    import platform
    from importlib import metadata

    out = {"python": platform.python_version()}
    for label, pkg in (
        ("sphinx-lab", "sphinx-lab"),
        ("torch", "torch"),
        ("mani_skill", "mani-skill"),
        ("sapien", "sapien"),
        ("pybullet", "pybullet"),
        ("numpy", "numpy"),
        ("h5py", "h5py"),
    ):
        try:
            out[label] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[label] = "not installed"
    return out


def _probe_sapien(timeout: float = 120.0) -> Tuple[bool, str]:
    """Create a SAPIEN render system in a child process (a broken driver can crash the process)."""
    import subprocess

    code = (
        "from sphinx_lab.sim import render_device as r; d = r.configure();\n"
        "import sapien\n"
        "sapien.render.RenderSystem('cpu' if d.kind == 'lavapipe' else 'cuda')\n"
        "print('ok')\n"
    )
    try:
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False, f"SAPIEN render system creation timed out after {timeout:.0f}s"
    if res.returncode == 0 and "ok" in res.stdout:
        return True, "SAPIEN render system created"
    tail = (res.stderr or res.stdout).strip().splitlines()[-3:]
    return False, " | ".join(tail) or f"exit code {res.returncode}"


def cmd_doctor(argv: List[str]) -> int:
    """Print versions and the render device; exit 1 with the exact fix if ManiSkill cannot render."""
    if argv and argv[0] in ("-h", "--help"):
        print(
            "usage: sphinx-lab doctor [--no-probe]\n\nPrint package versions and which render device "
            "ManiSkill/SAPIEN can use (GPU Vulkan, CPU lavapipe, or none).\n  --no-probe  skip creating a SAPIEN renderer"
        )
        return 0
    from sphinx_lab.sim import render_device

    for k, v in _versions().items():
        print(f"{k:12s} {v}")
    dev = render_device.detect()
    print(f"{'render':12s} {dev.kind}: {dev.detail}")
    ok = dev.usable
    if ok and "--no-probe" not in argv:
        ok, msg = _probe_sapien()
        print(f"{'sapien probe':12s} {'ok' if ok else 'FAILED'}: {msg}")
    try:
        import pybullet  # noqa: F401

        print(f"{'pybullet':12s} usable (TinyRenderer, no Vulkan needed)")
    except ImportError:
        print(f"{'pybullet':12s} not installed: pip install pybullet")
    if not ok:
        print(f"\nManiSkill rendering is unavailable.\nFix: {render_device.LVP_FIX}", file=sys.stderr)
        return 1
    sim = "physx_cpu"
    print(f"{'maniskill':12s} usable: sim_backend={sim}, render_backend={dev.render_backend}")
    return 0


def format_summary(s: dict) -> str:
    m = s["steps_per_mode"]
    wp_mean, wp_min, wp_max = s["waypoints_per_episode"]
    lines = [
        f"dataset      {s['path']}",
        f"task         {s['task']}  (backend {s['backend']}, schema v{s['schema_version']}, created {s['created']})",
        f"episodes     {s['episodes']}",
        f"steps        {s['steps']}  (waypoint {m['waypoint']}, dense {m['dense']}, terminate {m['terminate']})",
        f"waypoints    {wp_mean:.2f} per episode (min {wp_min}, max {wp_max})",
        f"demo success {100 * s['success_rate']:.1f}%",
        f"size         {s['size_mb']:.1f} MiB",
    ]
    return "\n".join(lines)


INSPECT_USAGE = """usage: sphinx-lab inspect PATH [--validate] [--digest]

Summarise a hybrid dataset: episodes, steps, steps per mode, waypoints per episode, demo success
rate, size on disk. A light validation always runs first (attributes, shapes, dtypes, the small
per-step arrays, segment bookkeeping, duplicate seeds); a bad file is an error (exit 2).
  --validate  the full validation: also load and check every cloud and image of every episode
  --digest    also print the content digest: a hash of every array of every episode, not of the
              file's bytes, so the same demos written again give the same digest
              (docs/reproducibility.md)
  -h, --help  show this help"""


def cmd_inspect(argv: List[str]) -> int:
    if not argv or "-h" in argv or "--help" in argv:
        print(INSPECT_USAGE)
        return 0 if argv else 2
    from sphinx_lab.errors import ConfigError

    paths = [a for a in argv if not a.startswith("-")]
    flags = [a for a in argv if a.startswith("-")]
    unknown = [a for a in flags if a not in ("--validate", "--digest")]
    if unknown:
        raise ConfigError(
            f"sphinx-lab inspect: unknown option {unknown[0]!r}; the options are --validate, --digest, --help "
            "(usage: sphinx-lab inspect PATH [--validate] [--digest])"
        )
    if len(paths) != 1:
        raise ConfigError(
            f"sphinx-lab inspect takes one PATH, got {len(paths)} ({' '.join(paths) or 'none'}); "
            "usage: sphinx-lab inspect PATH [--validate] [--digest]"
        )
    from sphinx_lab.data.reader import HybridDataset

    ds = HybridDataset(paths[0])
    if "--validate" in flags:
        ds.validate()
    else:
        ds.check()
    print(format_summary(ds.summary()))
    if "--digest" in flags:
        print(f"digest       {ds.content_digest()}  (the content of all {len(ds)} episodes)")
    return 0


def _tyro_command(module: str, cls: str, func: str, prog: str) -> Callable[[List[str]], int]:
    def run(argv: List[str]) -> int:
        import importlib

        import tyro

        mod = importlib.import_module(module)
        cfg = tyro.cli(getattr(mod, cls), args=argv, prog=prog)
        getattr(mod, func)(cfg)
        return 0

    return run


def cmd_train(argv: List[str]) -> int:
    """``sphinx-lab train <policy> [PRESET] [--field value ...]``, through the policy registry."""
    from sphinx_lab import io, registry

    if not argv or argv[0] in ("-h", "--help"):
        lines = [
            f"  {n:10s} {registry.get_policy(n).description}; presets: {', '.join(registry.get_policy(n).presets)}"
            for n in registry.names()
        ]
        print(
            "usage: sphinx-lab train <policy> [PRESET] [options]   (see `sphinx-lab train <policy> --help`)\n\n"
            "policies:\n" + "\n".join(lines)
        )
        return 0 if argv else 2
    entry = registry.get_policy(argv[0])
    cfg = entry.cli(argv[1:])
    print(io.dumps(entry.train(cfg)))
    return 0


COMMANDS: Dict[str, Callable[[List[str]], int]] = {
    "doctor": cmd_doctor,
    "inspect": cmd_inspect,
    "generate": _tyro_command("sphinx_lab.generate", "GenerateConfig", "run", "sphinx-lab generate"),
    "collect": lambda argv: __import__("sphinx_lab.collect", fromlist=["cmd_collect"]).cmd_collect(argv),
    "train": cmd_train,
    "eval": _tyro_command("sphinx_lab.evaluate", "EvalConfig", "run", "sphinx-lab eval"),
    "export": lambda argv: __import__("sphinx_lab.export", fromlist=["cmd_export"]).cmd_export(argv),
    "import": lambda argv: __import__("sphinx_lab.export", fromlist=["cmd_import"]).cmd_import(argv),
}


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"error: unknown command '{name}'; known commands: {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    try:
        return COMMANDS[name](rest)
    except KeyboardInterrupt:
        print("interrupted; completed work is saved and a re-run resumes it", file=sys.stderr)
        return 130
    except SphinxLabError as e:  # every user error of the kit: its message says what to do
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
