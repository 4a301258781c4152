"""Shared test fixtures.

The repository root goes on ``sys.path`` so the tests can import the folders that are run from the
root and not installed (``ablations/``, ``exercises/``), whichever way pytest was started.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

SYNTHETIC = dict(episodes=3, num_points=256, seg_len=10)
"""The shared synthetic dataset: 3 pick-and-place episodes of 5 waypoints (10 steps, + 3 settle
steps on a gripper change) and one terminate step each, 256 points per cloud, seeds 0, 1, 2."""


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> str:
    """Path of a hybrid dataset file of :data:`SYNTHETIC` episodes, written once per session (read-only)."""
    from sphinx_lab.data.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(str(tmp_path_factory.mktemp("synthetic") / "syn.h5"), **SYNTHETIC)


@pytest.fixture(scope="session")
def synthetic_spec() -> dict:
    """The parameters of :func:`synthetic_dataset` (a copy: episodes, num_points, seg_len)."""
    return dict(SYNTHETIC)


@pytest.fixture
def rng() -> np.random.Generator:
    """A fresh seeded numpy Generator (seed 0)."""
    return np.random.default_rng(0)
