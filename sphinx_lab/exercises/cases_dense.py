"""The cases of the dense-policy exercise checks (kept apart from :mod:`sphinx_lab.exercises.cases`,
which holds the waypoint pipeline's); :mod:`sphinx_lab.exercises.checks` registers them."""

from __future__ import annotations

from typing import List, Optional

import numpy as np

from sphinx_lab.exercises.cases import _fixed_torch
from sphinx_lab.exercises.core import Case, compare_arrays

# ----------------------------------------------------------------------------------------------
# Exercise: one deterministic DDIM step
# ----------------------------------------------------------------------------------------------


def _schedule_alpha_bars(train_steps: int = 100) -> np.ndarray:
    """ᾱ_k of the dense policy's noise schedule (diffusers' squaredcos_cap_v2), float64 (train_steps,)."""
    from diffusers import DDIMScheduler

    return DDIMScheduler(num_train_timesteps=train_steps, beta_schedule="squaredcos_cap_v2").alphas_cumprod.double().numpy()


def _ddim_cases(rng: np.random.Generator) -> List[Case]:
    abar = _schedule_alpha_bars()
    cases: List[Case] = []
    for i in range(8):
        B = int(rng.integers(1, 4))
        k = int(rng.choice(np.arange(0, 100, 10)))  # the 10 inference steps 0, 10, ..., 90
        a_t, a_prev = float(abar[k]), float(abar[k - 10]) if k >= 10 else 1.0
        x0 = rng.uniform(-1.0, 1.0, size=(B, 16, 8))
        eps = rng.normal(size=(B, 16, 8))
        x_t = np.sqrt(a_t) * x0 + np.sqrt(1 - a_t) * (eps + rng.normal(scale=0.3, size=eps.shape) * (i % 2))
        cases.append(
            Case(
                f"random {i} (B={B}, step {k} -> {k - 10}, clip {bool(i % 3)})",
                _fixed_torch(x_t=x_t, eps=eps, alpha_bar_t=a_t, alpha_bar_prev=a_prev, clip_sample=bool(i % 3)),
                hint="x0 = (x_t - sqrt(1 - alpha_bar_t) eps) / sqrt(alpha_bar_t); "
                "x_prev = sqrt(alpha_bar_prev) x0 + sqrt(1 - alpha_bar_prev) eps",
            )
        )
    big = np.linspace(-3.0, 3.0, 16 * 8).reshape(1, 16, 8)  # a clean estimate well outside [-1, 1]
    eps1 = np.cos(np.arange(16 * 8)).reshape(1, 16, 8)
    a50, a40 = float(abar[50]), float(abar[40])
    x_big = np.sqrt(a50) * big + np.sqrt(1 - a50) * eps1
    cases += [
        Case(
            "last step (alpha_bar_prev = 1): the clipped clean estimate",
            _fixed_torch(
                x_t=np.sqrt(abar[0]) * big + np.sqrt(1 - abar[0]) * eps1,
                eps=eps1,
                alpha_bar_t=float(abar[0]),
                alpha_bar_prev=1.0,
                clip_sample=True,
            ),
            hint="with alpha_bar_prev = 1 the result is x0 itself, clipped to [-1, 1]",
        ),
        Case(
            "clip on: clip x0, not x_prev",
            _fixed_torch(x_t=x_big, eps=eps1, alpha_bar_t=a50, alpha_bar_prev=a40, clip_sample=True),
            hint="clip the clean estimate x0 to [-1, 1] BEFORE noising it again; x_prev itself may leave [-1, 1]. "
            "The direction term uses the eps you were given, not one recomputed from the clipped x0",
        ),
        Case(
            "clip off: x0 outside [-1, 1] is kept",
            _fixed_torch(x_t=x_big, eps=eps1, alpha_bar_t=a50, alpha_bar_prev=a40, clip_sample=False),
            hint="clip only when clip_sample is True",
        ),
        Case(
            "eps = 0: x_prev = sqrt(alpha_bar_prev / alpha_bar_t) x_t",
            _fixed_torch(x_t=0.5 * big, eps=np.zeros_like(big), alpha_bar_t=a50, alpha_bar_prev=a40, clip_sample=False),
            hint="the signal is scaled by sqrt(alpha_bar), not alpha_bar",
        ),
        Case(
            "a very noisy step (step 90 -> 80)",
            _fixed_torch(x_t=eps1 * 1.1, eps=eps1, alpha_bar_t=float(abar[90]), alpha_bar_prev=float(abar[80]), clip_sample=True),
            hint="the direction term is sqrt(1 - alpha_bar_prev) * eps: the noise level of the step you go TO",
        ),
        Case(
            "almost clean (step 10 -> 0)",
            _fixed_torch(x_t=0.3 * big, eps=eps1, alpha_bar_t=float(abar[10]), alpha_bar_prev=float(abar[0]), clip_sample=True),
        ),
    ]
    return cases


def _ddim_compare(expected, actual, inputs) -> Optional[str]:
    return compare_arrays(expected, actual, atol=1e-5, rtol=1e-4, what="x_prev")


# ----------------------------------------------------------------------------------------------
# Exercise: the mode buffer of the hybrid executor
# ----------------------------------------------------------------------------------------------


def _mode_cases(rng: np.random.Generator) -> List[Case]:
    def fixed(values, **kw):
        return lambda: {"mode_values": list(values), **kw}

    cases = [
        Case("fewer values than the window: stay dense", fixed([0.1, 0.1, 0.1]), hint="decide only once `window` values are in"),
        Case("five lows: back to waypoint at the fifth", fixed([0.1] * 5), hint="all below to_waypoint -> 'waypoint'"),
        Case("five highs: terminate at the fifth", fixed([1.9] * 5), hint="all above to_terminate -> 'terminate'"),
        Case(
            "a mixed window stays dense and is cleared",
            fixed([0.1, 0.1, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]),
            hint="after a full window that decides nothing, clear the buffer and start a new window",
        ),
        Case("the thresholds are strict (0.5 is not below 0.5)", fixed([0.5] * 5 + [1.3] * 5), hint="use < and >, not <= and >="),
        Case(
            "no sliding window: windows do not overlap",
            fixed([1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]),
            hint="the buffer is cleared after every full window; it is not a moving window",
        ),
        Case("window 3, other thresholds", fixed([0.7, 0.6, 0.2, 2.5, 2.6, 2.7], window=3, to_waypoint=0.8, to_terminate=2.4)),
        Case("window 1: every value decides", fixed([0.2, 1.0, 1.5], window=1)),
    ]
    for i in range(6):
        n = int(rng.integers(8, 30))
        vals = rng.choice([0.1, 0.3, 0.9, 1.0, 1.2, 1.6, 2.0], size=n).round(2).tolist()
        cases.append(Case(f"random {i} ({n} values)", fixed(vals, window=int(rng.integers(2, 6)))))
    return cases


def _mode_compare(expected, actual, inputs) -> Optional[str]:
    if not isinstance(actual, (list, tuple)):
        return f"expected a list of decisions, got {type(actual).__name__}"
    actual = list(actual)
    if actual == list(expected):
        return None
    if len(actual) != len(expected):
        return f"{len(actual)} decisions for {len(expected)} values; return one decision per value"
    i = next(j for j, (a, b) in enumerate(zip(expected, actual)) if a != b)
    return f"first difference after value {i} ({inputs['mode_values'][i]}): expected {expected[i]!r}, got {actual[i]!r}"
