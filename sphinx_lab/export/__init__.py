"""Dataset export to (and import from) other tools' formats; see ``docs/export.md``.

``sphinx-lab export <format> ...`` and ``sphinx-lab import <format> ...``; the one format so far is
``lerobot`` (LeRobot v3.0, :mod:`sphinx_lab.export.lerobot`). This module imports nothing heavy:
``pyarrow`` and ``av`` (the ``lerobot`` extra) are imported by the command that needs them.
"""

from __future__ import annotations

from typing import List

from sphinx_lab.errors import ConfigError

FORMATS = ("lerobot",)
EXPORT_USAGE = """usage: sphinx-lab export lerobot PATH --out DIR [--fps 10] [--with-cloud] [--overwrite]

Write the hybrid dataset PATH (.h5) as a LeRobot v3.0 dataset folder DIR (docs/export.md).
Run `sphinx-lab export lerobot --help` for every option."""
IMPORT_USAGE = """usage: sphinx-lab import lerobot DIR --out PATH.h5 [--overwrite]

Rebuild a hybrid dataset from a LeRobot v3.0 folder written by `sphinx-lab export lerobot --with-cloud`.
Run `sphinx-lab import lerobot --help` for every option."""


def _dispatch(argv: List[str], verb: str, usage: str, cls: str, func: str) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return 0 if argv else 2
    if argv[0] not in FORMATS:
        raise ConfigError(f"unknown {verb} format {argv[0]!r}; known formats: {', '.join(FORMATS)} ({usage.splitlines()[0]})")
    import tyro

    from sphinx_lab.export import lerobot

    cfg = tyro.cli(getattr(lerobot, cls), args=argv[1:], prog=f"sphinx-lab {verb} {argv[0]}")
    getattr(lerobot, func)(cfg)
    return 0


def cmd_export(argv: List[str]) -> int:
    """``sphinx-lab export lerobot PATH --out DIR [--fps 10] [--with-cloud]``."""
    return _dispatch(argv, "export", EXPORT_USAGE, "ExportConfig", "run_export")


def cmd_import(argv: List[str]) -> int:
    """``sphinx-lab import lerobot DIR --out PATH.h5``."""
    return _dispatch(argv, "import", IMPORT_USAGE, "ImportConfig", "run_import")
