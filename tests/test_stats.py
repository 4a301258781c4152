"""The one Wilson interval (sphinx_lab.stats.wilson) against scipy and hand-derived values."""

import math

import pytest
from scipy.stats import binomtest, norm

from sphinx_lab.stats import Z95, wilson


def test_z95_is_the_normal_quantile():
    assert Z95 == pytest.approx(norm.ppf(0.975), abs=1e-12)


@pytest.mark.parametrize("k,n", [(0, 1), (1, 1), (0, 10), (3, 10), (8, 10), (10, 10), (17, 50), (40, 50), (1, 100), (99, 100)])
def test_wilson_matches_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = wilson(k, n)
    assert lo == pytest.approx(ci.low, abs=1e-12) and hi == pytest.approx(ci.high, abs=1e-12)
    assert 0.0 <= lo <= k / n + 1e-12 and k / n <= hi + 1e-12 and hi <= 1.0  # (k = n: hi is 1 - 1 ulp)


def test_wilson_hand_values():
    # 8 of 10, z = 1.96: centre (0.8 + z^2/20) / (1 + z^2/10), half-width z sqrt(0.016 + z^2/400) / (1 + z^2/10)
    z = 1.959963984540054
    den = 1 + z * z / 10
    centre, half = (0.8 + z * z / 20) / den, z * math.sqrt(0.8 * 0.2 / 10 + z * z / 400) / den
    assert wilson(8, 10) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert wilson(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson(0, 10)[0] == 0.0 and wilson(0, 10)[1] == pytest.approx(0.2775, abs=1e-4)
    assert wilson(10, 10)[1] == 1.0 and wilson(0, 10)[0] == 0.0 and wilson(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)


def test_wilson_without_trials_is_the_whole_range():
    assert wilson(0, 0) == (0.0, 1.0)


def test_wilson_rejects_impossible_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson(11, 10)
    with pytest.raises(ValueError, match="successes"):
        wilson(-1, 10)


def test_two_proportion_test_against_a_hand_computation():
    from sphinx_lab.stats import order_verdict, two_proportion_test

    # 45/50 vs 20/50: pooled 0.65, se = sqrt(0.65 * 0.35 * (2 / 50)) = 0.095394, z = 0.5 / se = 5.2414
    z, p = two_proportion_test(45, 50, 20, 50)
    assert z == pytest.approx(5.2414, abs=1e-3)
    assert p == pytest.approx(math.erfc(5.2414 / math.sqrt(2)), rel=1e-3)
    assert two_proportion_test(20, 50, 45, 50)[0] == pytest.approx(-z)
    assert two_proportion_test(0, 50, 0, 50) == (0.0, 1.0) and two_proportion_test(3, 0, 1, 5) == (0.0, 1.0)
    assert order_verdict(45, 50, 20, 50) == "holds (significant)"
    assert order_verdict(26, 50, 25, 50) == "holds within noise"
    assert order_verdict(0, 50, 0, 50) == "tied"
    assert order_verdict(20, 50, 45, 50) == "reversed (significant)"
    assert order_verdict(24, 50, 25, 50) == "reversed within noise"
