"""Checks for the classroom exercises: compare a student's function with the reference.

Every exercise has a ``check_<name>(student_fn)`` function. It builds a list of *cases* (random
inputs plus hand-made edge cases), calls the reference implementation from the library and the
student's function on identical copies of each input, and compares the results. The first
mismatch raises :class:`ExerciseCheckError`, whose message shows

* which case failed (its name says what is special about it),
* the input values,
* the expected value, what came back, and where they differ first,
* a hint about what usually causes that failure.

On success a one-line ``PASS`` message is printed and the number of cases is returned.

The exercises, their references and the notebooks that use them:

* ``linear_step``: ``sphinx_lab.controller.linear_step`` (notebook 03);
* ``soft_salient_target``: ``sphinx_lab.data.waypoint_dataset.soft_salient_target_np``, the
  dataset's labels, seen through torch (batched tensors in and out) (04);
* ``offset_loss``: ``sphinx_lab.policies.losses.offset_loss`` with ``weighting="mask"``, the
  paper's eq. 3 (05);
* ``topk_readout``: ``sphinx_lab.policies.waypoint.topk_readout`` (05);
* ``temporal_aug_indices``: ``sphinx_lab.data.waypoint_dataset.temporal_aug_indices`` (06);
* ``ddim_step``: ``sphinx_lab.policies.dense.ddim_step``, one DDIM update of the dense diffusion
  policy (08; its cases are in :mod:`sphinx_lab.exercises.cases_dense`);
* ``mode_buffer``: ``sphinx_lab.hybrid.mode_decisions``, the hybrid executor's switching rule (09);
* ``orbit_eye``: ``sphinx_lab.perturb.orbit_camera``, an external camera turned about the vertical
  axis through its target (11; its cases are in :mod:`sphinx_lab.exercises.cases_perturb`).

The cases are generated from a seeded RNG, so a failure is reproducible: ``check_x(fn, seed=s)``.
"""

from __future__ import annotations

from typing import Callable, Dict, List

from sphinx_lab.exercises.cases import (  # noqa: F401 (make_episode_layout is re-exported)
    _eq3_reference,
    _linear_step_cases,
    _linear_step_compare,
    _offset_cases,
    _offset_grad_extra,
    _scalar_compare,
    _soft_salient_cases,
    _soft_salient_compare,
    _ta_cases,
    _ta_compare,
    _topk_cases,
    _topk_compare,
    _torch_soft_target,
    make_episode_layout,
)
from sphinx_lab.exercises.cases_dense import _ddim_cases, _ddim_compare, _mode_cases, _mode_compare
from sphinx_lab.exercises.cases_perturb import _orbit_cases, _orbit_compare, _orbit_eye_reference
from sphinx_lab.exercises.core import (  # noqa: F401 (re-exported: the check machinery)
    Case,
    Exercise,
    ExerciseCheckError,
    ReferenceMissingError,
    _fmt,
    _to_numpy,
    compare_arrays,
    run_check,
)

# ----------------------------------------------------------------------------------------------
# Registry and public check functions
# ----------------------------------------------------------------------------------------------

EXERCISES: Dict[str, Exercise] = {
    "linear_step": Exercise(
        "linear_step",
        "One step of the linear waypoint controller",
        "03_hybrid_episode",
        "sphinx_lab.controller:linear_step",
        _linear_step_cases,
        _linear_step_compare,
    ),
    "soft_salient_target": Exercise(
        "soft_salient_target",
        "The soft salient-point target map",
        "04_salient_points",
        "sphinx_lab.data.waypoint_dataset:soft_salient_target_np",
        _soft_salient_cases,
        _soft_salient_compare,
        prepare_reference=_torch_soft_target,
    ),
    "offset_loss": Exercise(
        "offset_loss",
        "The masked offset loss (paper eq. 3)",
        "05_waypoint_transformer",
        "sphinx_lab.policies.losses:offset_loss",
        _offset_cases,
        _scalar_compare,
        extra=_offset_grad_extra,
        prepare_reference=_eq3_reference,
    ),
    "topk_readout": Exercise(
        "topk_readout",
        "The top-k waypoint read-out",
        "05_waypoint_transformer",
        "sphinx_lab.policies.waypoint:topk_readout",
        _topk_cases,
        _topk_compare,
    ),
    "temporal_aug_indices": Exercise(
        "temporal_aug_indices",
        "Temporal-augmentation index selection",
        "06_temporal_augmentation",
        "sphinx_lab.data.waypoint_dataset:temporal_aug_indices",
        _ta_cases,
        _ta_compare,
    ),
    "ddim_step": Exercise(
        "ddim_step",
        "One deterministic DDIM step of the dense policy",
        "08_dense_policy",
        "sphinx_lab.policies.dense:ddim_step",
        _ddim_cases,
        _ddim_compare,
    ),
    "mode_buffer": Exercise(
        "mode_buffer",
        "The hybrid executor's mode-switching buffer",
        "09_hybrid_execution",
        "sphinx_lab.hybrid:mode_decisions",
        _mode_cases,
        _mode_compare,
    ),
    "orbit_eye": Exercise(
        "orbit_eye",
        "Orbit an external camera about its target",
        "11_why_sphinx_generalizes",
        "sphinx_lab.perturb:orbit_camera",
        _orbit_cases,
        _orbit_compare,
        prepare_reference=_orbit_eye_reference,
    ),
}


def names() -> List[str]:
    """Exercise names in teaching order."""
    return list(EXERCISES)


def get_exercise(name: str) -> Exercise:
    if name not in EXERCISES:
        raise KeyError(f"unknown exercise '{name}'; known exercises: {', '.join(EXERCISES)}")
    return EXERCISES[name]


def check(name: str, student_fn: Callable, seed: int = 0, verbose: bool = True) -> int:
    """Check ``student_fn`` against the reference of exercise ``name`` on every case; raises
    :class:`ExerciseCheckError` on the first mismatch. Returns the number of cases passed (and prints a PASS line)."""
    return run_check(get_exercise(name), student_fn, seed=seed, verbose=verbose)


def check_linear_step(student_fn: Callable, seed: int = 0) -> int:
    """Check ``linear_step(p, q, target_p, target_q, delta, max_rot) -> (p, q)``."""
    return check("linear_step", student_fn, seed)


def check_soft_salient_target(student_fn: Callable, seed: int = 0) -> int:
    """Check ``soft_salient_target(xyz (B,N,3), click (B,3), radius) -> (B,N)``."""
    return check("soft_salient_target", student_fn, seed)


def check_offset_loss(student_fn: Callable, seed: int = 0) -> int:
    """Check ``offset_loss(pred_offset (B,N,3), xyz (B,N,3), waypoint_pos (B,3), target (B,N)) -> scalar``."""
    return check("offset_loss", student_fn, seed)


def check_topk_readout(student_fn: Callable, seed: int = 0) -> int:
    """Check ``topk_readout(xyz (N,3), logits (N,), offsets (N,3), k) -> (3,)``."""
    return check("topk_readout", student_fn, seed)


def check_temporal_aug_indices(student_fn: Callable, seed: int = 0) -> int:
    """Check ``temporal_aug_indices(mode (T,), segment_start (T,), segment_len (T,), alpha) -> (M,) int``."""
    return check("temporal_aug_indices", student_fn, seed)


def check_ddim_step(student_fn: Callable, seed: int = 0) -> int:
    """Check ``ddim_step(x_t (B,H,A), eps (B,H,A), alpha_bar_t, alpha_bar_prev, clip_sample) -> (B,H,A)``."""
    return check("ddim_step", student_fn, seed)


def check_mode_buffer(student_fn: Callable, seed: int = 0) -> int:
    """Check ``mode_buffer(mode_values, window, to_waypoint, to_terminate) -> list of 'dense' / 'waypoint' / 'terminate'``."""
    return check("mode_buffer", student_fn, seed)


def check_orbit_eye(student_fn: Callable, seed: int = 0) -> int:
    """Check ``orbit_eye(eye (3,), target (3,), azimuth_deg) -> (3,)``."""
    return check("orbit_eye", student_fn, seed)
