"""Means with Student-t confidence intervals over the seeds of a benchmark."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np


def t_ppf(p: float, df: float) -> float:
    """Quantile of Student's t distribution with ``df`` > 0 degrees of freedom, 0 < p < 1
    (:func:`scipy.stats.t.ppf`); raises ``ValueError`` outside those ranges (scipy returns
    NaN there)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if not df > 0:
        raise ValueError(f"df must be > 0, got {df}")
    from scipy import stats  # imported on first use: the CLI's other commands do not need it

    return float(stats.t.ppf(p, df))


@dataclass(frozen=True)
class Stat:
    """Mean and 95 % confidence interval of n values (Student t, n - 1 dof).

    half_width = t_{0.975, n-1} s / sqrt(n) with s the sample standard deviation (ddof 1);
    NaN for n < 2. Non-finite or missing values are left out (n counts the others).
    """

    mean: float
    std: float
    half_width: float
    n: int

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width


def mean_ci(values: Iterable[float | None], confidence: float = 0.95) -> Stat:
    """:class:`Stat` of the finite values in ``values``."""
    x = np.array([v for v in values if v is not None], dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return Stat(math.nan, math.nan, math.nan, 0)
    mean = float(x.mean())
    if n < 2:
        return Stat(mean, math.nan, math.nan, 1)
    std = float(x.std(ddof=1))
    t = t_ppf(0.5 + 0.5 * confidence, n - 1)
    return Stat(mean, std, t * std / math.sqrt(n), n)
