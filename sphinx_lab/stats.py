"""Statistics of success rates: the one Wilson interval of the project."""

from __future__ import annotations

import math
from typing import Tuple

Z95 = 1.959963984540054
"""The two-sided 95 % normal quantile."""


def wilson(successes: int, n: int, z: float = Z95) -> Tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n``, as fractions in [0, 1].

    With no trials (``n == 0``) nothing is known, so the interval is the whole range (0, 1)."""
    if n <= 0:
        return (0.0, 1.0)
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, n] (got {successes} of {n})")
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends (no 0.99999...)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def two_proportion_test(k1: int, n1: int, k2: int, n2: int) -> Tuple[float, float]:
    """Two-sided two-proportion z-test of ``k1/n1`` against ``k2/n2`` (pooled variance).

    Returns ``(z, p_value)``; ``z > 0`` when the first rate is the larger. With no trials on a side,
    or a pooled rate of 0 or 1 (the two rates are equal), there is no evidence: ``(0.0, 1.0)``."""
    if n1 <= 0 or n2 <= 0:
        return (0.0, 1.0)
    pooled = (k1 + k2) / (n1 + n2)
    var = pooled * (1.0 - pooled) * (1.0 / n1 + 1.0 / n2)
    if var <= 0.0:
        return (0.0, 1.0)
    z = (k1 / n1 - k2 / n2) / math.sqrt(var)
    return (z, math.erfc(abs(z) / math.sqrt(2.0)))


ORDER_VERDICTS = ("reversed (significant)", "reversed within noise", "tied", "holds within noise", "holds (significant)")
"""Verdicts of an ordering ``a ≥ b``, from worst to best (:func:`order_verdict`)."""


def order_verdict(k1: int, n1: int, k2: int, n2: int, alpha: float = 0.05) -> str:
    """Whether the rate ``k1/n1`` is at least ``k2/n2``, honestly: 'holds (significant)' only when
    the two-proportion test rejects equality at level ``alpha``; equal rates (0 ≥ 0 included) are
    'tied', never 'holds'."""
    r1, r2 = k1 / n1, k2 / n2
    if r1 == r2:
        return "tied"
    _, p = two_proportion_test(k1, n1, k2, n2)
    sig = p < alpha
    if r1 > r2:
        return "holds (significant)" if sig else "holds within noise"
    return "reversed (significant)" if sig else "reversed within noise"
