"""Statistics over seeds against hand-computed values (mean, std, t interval, paired t-test)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from fruitnet.ablation.stats import ALPHA, paired_test, summarize, t_interval


def test_mean_std_and_95_percent_t_interval():
    s = summarize([0.80, 0.90, 0.85])
    assert s.n == 3 and s.mean == pytest.approx(0.85)
    assert s.std == pytest.approx(0.05)  # sqrt((0.05² + 0.05² + 0²) / (3 - 1))
    # Student t with 2 degrees of freedom: F(t) = 1/2 + t / (2 sqrt(2 + t²)) = 0.975
    # → t² = 2 · 0.95² / (1 - 0.95²)
    t975 = math.sqrt(2 * 0.95**2 / (1 - 0.95**2))
    assert t975 == pytest.approx(4.302653, abs=1e-6)
    half = t975 * 0.05 / math.sqrt(3)
    assert s.ci == pytest.approx((0.85 - half, 0.85 + half))
    assert t_interval(0.85, 0.05, 3) == pytest.approx(s.ci)


def test_one_value_has_no_spread_and_none_are_no_summary():
    assert summarize([0.7]) == summarize([0.7, None])
    one = summarize([0.7])
    assert (one.mean, one.n, one.std, one.ci) == (0.7, 1, None, None)
    assert summarize([]) is None and summarize([None]) is None


def test_paired_t_test_matches_the_closed_form_and_scipy():
    base = {0: 0.80, 1: 0.90, 2: 0.85}
    variant = {0: 0.81, 1: 0.92, 2: 0.86}  # differences 0.01, 0.02, 0.01: t = 4 with 2 df
    test = paired_test(variant, base)
    assert test.n == 3 and test.diff == pytest.approx(0.04 / 3)
    assert test.p == pytest.approx(1 - 4 / math.sqrt(18))  # two-sided p for 2 df: 1 - t/√(2+t²)
    assert test.p == pytest.approx(stats.ttest_rel([0.81, 0.92, 0.86], [0.80, 0.90, 0.85]).pvalue)
    assert test.p == pytest.approx(0.057191, abs=1e-6) and not test.significant
    half = stats.t.ppf(0.975, 2) * np.std([0.01, 0.02, 0.01], ddof=1) / math.sqrt(3)
    assert test.ci == pytest.approx((0.04 / 3 - half, 0.04 / 3 + half))
    assert test.ci[0] < 0 < test.ci[1]  # p > 0.05 ⇔ the 95 % interval holds 0
    clear = paired_test({0: 0.50, 1: 0.61, 2: 0.55}, {0: 0.40, 1: 0.50, 2: 0.45})  # t = 31
    assert clear.p == pytest.approx(1 - 31 / math.sqrt(2 + 31**2)) and clear.p < ALPHA
    assert clear.significant


def test_paired_test_pairs_by_key_and_needs_two_pairs():
    assert paired_test({0: 1.0, 5: 2.0}, {0: 1.0, 1: 3.0}) is None  # one common seed
    test = paired_test({0: 1.0, 1: 2.0, 7: 9.0}, {1: 1.5, 0: 0.5, 8: 0.0})
    assert test.n == 2 and test.diff == pytest.approx(0.5)  # seeds 0 and 1 only
    assert test.p == 0.0 and test.ci == (0.5, 0.5)  # constant non-zero difference: t infinite
    same = paired_test({0: 0.3, 1: 0.4}, {0: 0.3, 1: 0.4})
    assert same.p is None and same.ci is None and not same.significant  # nothing differs
    assert paired_test({(0, 0): 1.0, (0, 1): None}, {(0, 0): 1.0, (0, 1): 2.0}) is None
