"""The command-line entry shared by the benchmarks: parse a config dataclass with tyro, run, and turn
a kit error into its one-line message and exit status 2."""

from __future__ import annotations

import sys
from typing import Any, Callable


def run_cli(main: Callable[[Any], Any], config_cls: type) -> None:
    """``main(tyro.cli(config_cls))``; a :class:`sphinx_lab.errors.SphinxLabError` prints
    ``error: <message>`` on stderr and exits with status 2 (no traceback)."""
    import tyro

    from sphinx_lab.errors import SphinxLabError

    try:
        main(tyro.cli(config_cls))
    except SphinxLabError as e:
        print(f"error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
