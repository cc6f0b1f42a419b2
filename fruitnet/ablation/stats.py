"""Statistics of an ablation over seeds: mean, sample std, 95 % confidence interval, paired test.

* :func:`summarize`: mean, sample standard deviation (``ddof=1``) and the 95 % confidence
  interval of the mean from Student's t distribution, ``mean ± t(0.975, n-1) · s / √n``
  (``scipy.stats.t``). One value gives the value alone (no std, no interval).
* :func:`paired_test`: the difference of a variant to the baseline over the samples both have
  (the same seeds; for FPS the same seed and timing round) and the two-sided paired t-test
  ``scipy.stats.ttest_rel``, with the 95 % confidence interval of the mean difference from the
  same test (``confidence_interval``: ``d̄ ± t(0.975, n-1) · s_d / √n``). Pairing removes what a
  seed does to every variant alike (its initialisation, its data order), so it detects smaller
  differences than comparing two means. Fewer than two pairs give no test.

Example:
    >>> s = summarize([0.80, 0.90])
    >>> round(s.mean, 3), round(s.std, 4), [round(v, 3) for v in s.ci]
    (0.85, 0.0707, [0.215, 1.485])
    >>> t = paired_test({0: 0.81, 1: 0.92, 2: 0.86}, {0: 0.80, 1: 0.90, 2: 0.85})
    >>> round(t.diff, 4), round(t.p, 3), t.significant, [round(v, 4) for v in t.ci]
    (0.0133, 0.057, False, [-0.001, 0.0277])
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import stats

#: Level of the confidence intervals.
CONFIDENCE = 0.95
#: A difference is marked significant when the paired test's p-value is below this.
ALPHA = 0.05
TEST_NAME = "paired t-test (scipy.stats.ttest_rel, two-sided)"


@dataclass(frozen=True)
class Summary:
    """Mean of ``n`` values; ``std`` (sample, ``ddof=1``) and ``ci`` are ``None`` when n < 2."""

    mean: float
    n: int
    std: float | None = None
    ci: tuple[float, float] | None = None


@dataclass(frozen=True)
class Paired:
    """Variant minus baseline over ``n`` paired samples, with the paired t-test's p-value and
    the 95 % confidence interval of the mean difference.

    ``p`` and ``ci`` are ``None`` when every difference is zero (the test is undefined: nothing
    differs); a constant non-zero difference has ``p`` 0 and the interval ``(diff, diff)``.
    """

    diff: float
    n: int
    p: float | None
    ci: tuple[float, float] | None = None

    @property
    def significant(self) -> bool:
        return self.p is not None and self.p < ALPHA


def _finite(values: Iterable[float | None]) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def t_interval(
    mean: float, std: float, n: int, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """``mean ± t((1 + confidence) / 2, n - 1) · std / √n``, the interval of the mean."""
    half = float(stats.t.ppf((1 + confidence) / 2, n - 1)) * std / math.sqrt(n)
    return mean - half, mean + half


def summarize(values: Iterable[float | None]) -> Summary | None:
    """Mean, sample std and 95 % t interval of the finite values (``None`` when there are none)."""
    values = _finite(values)
    if not values:
        return None
    mean, n = float(np.mean(values)), len(values)
    if n < 2:
        return Summary(mean, 1)
    std = float(np.std(values, ddof=1))
    return Summary(mean, n, std, t_interval(mean, std, n))


def paired_test(
    variant: Mapping[Hashable, float | None], baseline: Mapping[Hashable, float | None]
) -> Paired | None:
    """Difference to the baseline over the keys both have, with ``scipy.stats.ttest_rel``.

    Args:
        variant: Sample key (seed, or ``(seed, round)``) → value of the variant.
        baseline: The same for the baseline.

    Returns:
        ``None`` with fewer than two pairs.
    """
    keys = [k for k in variant if k in baseline]
    pairs = [(float(variant[k]), float(baseline[k])) for k in keys
             if variant[k] is not None and baseline[k] is not None]  # fmt: skip
    pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
    if len(pairs) < 2:
        return None
    a, b = np.array(pairs).T
    diff = float(np.mean(a - b))
    if np.all(a == b):
        return Paired(diff, len(pairs), None)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # near-constant differences
        test = stats.ttest_rel(a, b)
        p = float(test.pvalue)
        low, high = (float(v) for v in test.confidence_interval(CONFIDENCE))
    if not (math.isfinite(low) and math.isfinite(high)):  # constant difference: no spread
        low = high = diff
    return Paired(diff, len(pairs), p if math.isfinite(p) else None, (low, high))
