"""The project's errors. Every error a user can cause derives from :class:`SphinxLabError`.

The command line (``sphinx-lab ...``) and ``python -m ablations.run`` catch the base class, print
its message on one line (no traceback) and exit with status 2. So a message must say what went
wrong *and* what to do about it.

::

    SphinxLabError
    ├── ConfigError        a bad option value, an unknown name (task, preset, ablation, budget)
    │   └── ConfigKeyError a config field that does not exist (a typo in a modifier or override)
    ├── DatasetError       a dataset file is missing, truncated, of the wrong schema or invalid
    │                      (raised by sphinx_lab.data; also importable from sphinx_lab.data.format)
    ├── CheckpointError    a checkpoint is missing or was trained with another config
    ├── TrainingError      training cannot go on (a non-finite loss)
    ├── BackendError       a simulator backend cannot run (no render device, IK failure, ...)
    ├── LockError          a file or folder is in use by another process
    └── DiskFullError      a write hit a full disk or the file-size limit (ENOSPC / EFBIG)
"""

from __future__ import annotations

from typing import Optional


class SphinxLabError(Exception):
    """Base class of every user-facing sphinx-lab error (its message says what to do)."""


class ConfigError(SphinxLabError):
    """A bad option value or an unknown name (task, preset, ablation, budget, backend).

    Deliberately not a ``ValueError``: tyro turns a ``ValueError`` raised while it builds a config
    into its own multi-line box, while a ``ConfigError`` reaches the command line's one-line
    ``error:`` and exit status 2, whether the config is parsed or built in code."""


class ConfigKeyError(ConfigError, AttributeError):
    """A config field that does not exist (a typo in a modifier, a budget or an override)."""


class DatasetError(SphinxLabError):
    """A dataset file is missing, truncated, of the wrong schema or holds invalid values.

    The message names the file, and where it applies the episode and the field, then the hint
    (what to do) on a second line: ``<path>, episode <e>, field '<f>': <msg>\n  -> <hint>``.
    """

    def __init__(self, path, msg: str, episode: Optional[str] = None, field: Optional[str] = None, hint: str = ""):
        where = str(path)
        if episode is not None:
            where += f", episode {episode}"
        if field is not None:
            where += f", field '{field}'"
        text = f"{where}: {msg}"
        if hint:
            text += f"\n  -> {hint}"
        super().__init__(text)
        self.path, self.episode, self.field = str(path), episode, field


class CheckpointError(SphinxLabError):
    """A checkpoint is missing, unreadable, or was trained with a different config."""


class TrainingError(SphinxLabError):
    """Training cannot go on, e.g. a non-finite loss (the message names the step and the episodes)."""


class BackendError(SphinxLabError, RuntimeError):
    """A simulator backend cannot do what was asked (no render device, unreachable target, ...)."""


class LockError(SphinxLabError):
    """A file or folder is locked by another process (a second writer, a running sweep)."""


class DiskFullError(SphinxLabError, OSError):
    """A write hit a full disk (ENOSPC) or the file-size limit (EFBIG, ``ulimit -f``). What was
    committed before is kept; free space (or raise the limit) and re-run to resume."""
