"""Statistics over independent runs (seeds): mean, sample standard deviation, t-based confidence intervals.

Pure Python + math (no scipy): the Student t quantile comes from the regularised incomplete beta
function (continued fraction, Numerical Recipes 6.4) inverted by bisection, accurate to ~1e-10.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass


@dataclass(frozen=True)
class Summary:
    """Mean, spread and 95% confidence interval of n values (None where undefined)."""

    n: int
    """Number of finite values summarised."""
    mean: float | None
    std: float | None
    """Sample standard deviation (ddof = 1); None for n < 2."""
    ci_low: float | None
    """Lower end of the two-sided confidence interval of the mean (t distribution, n - 1 dof)."""
    ci_high: float | None
    level: float = 0.95

    @property
    def half_width(self) -> float | None:
        return None if self.ci_high is None or self.mean is None else self.ci_high - self.mean

    def fmt(self, spec: str = ".2f") -> str:
        """'mean ± std' (or just the mean with one value, '–' with none)."""
        if self.mean is None:
            return "–"
        if self.std is None:
            return format(self.mean, spec)
        return f"{format(self.mean, spec)} ± {format(self.std, spec)}"


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny = 1e-300
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < 1e-15:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta function I_x(a, b) for a, b > 0 and x in [0, 1]."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    front = math.exp(ln)
    # the continued fraction converges fast for x < (a + 1) / (a + b + 2); use the symmetry otherwise
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with df degrees of freedom."""
    tail = 0.5 * betainc(0.5 * df, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_ppf(p: float, df: float) -> float:
    """The p-quantile of Student's t with df degrees of freedom (e.g. t_ppf(0.975, 5) = 2.5706)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"p must be in (0, 1), got {p}")
    if df <= 0:
        raise ValueError(f"df must be positive, got {df}")
    if p < 0.5:
        return -t_ppf(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:  # the quantile grows without bound as df -> 0
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, hi):
            break
    return 0.5 * (lo + hi)


def finite(values: Iterable[float | None]) -> list[float]:
    """The values that are numbers and finite (None, NaN and inf dropped)."""
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def mean(values: Iterable[float | None]) -> float | None:
    """Mean of the finite values; None when there are none."""
    v = finite(values)
    return math.fsum(v) / len(v) if v else None


def std(values: Iterable[float | None]) -> float | None:
    """Sample standard deviation (ddof = 1) of the finite values; None for fewer than two."""
    v = finite(values)
    if len(v) < 2:
        return None
    m = math.fsum(v) / len(v)
    return math.sqrt(math.fsum((x - m) ** 2 for x in v) / (len(v) - 1))


def summarize(values: Iterable[float | None], level: float = 0.95) -> Summary:
    """Mean, sample std and the two-sided t confidence interval of the mean, mean ± t * s / sqrt(n)."""
    v = finite(values)
    n = len(v)
    m = mean(v)
    s = std(v)
    if n < 2 or m is None or s is None:
        return Summary(n=n, mean=m, std=s, ci_low=None, ci_high=None, level=level)
    half = t_ppf(0.5 + 0.5 * level, n - 1) * s / math.sqrt(n)
    return Summary(n=n, mean=m, std=s, ci_low=m - half, ci_high=m + half, level=level)


def ranks(values: dict[str, float | None], lower_is_better: bool) -> list[str]:
    """Keys ordered best first (keys without a finite value are left out)."""
    items = [(k, float(v)) for k, v in values.items() if v is not None and math.isfinite(float(v))]
    return [k for k, _ in sorted(items, key=lambda kv: kv[1] if lower_is_better else -kv[1])]


def kendall_tau(order_a: list[str], order_b: list[str]) -> float | None:
    """Kendall's tau-a between two rankings over their common items (None with fewer than two)."""
    common = [k for k in order_a if k in order_b]
    if len(common) < 2:
        return None
    pos_b = {k: i for i, k in enumerate(x for x in order_b if x in common)}
    conc = disc = 0
    for i in range(len(common)):
        for j in range(i + 1, len(common)):
            # common is in order_a's order, so i < j means a ranks common[i] first
            if pos_b[common[i]] < pos_b[common[j]]:
                conc += 1
            else:
                disc += 1
    return (conc - disc) / (conc + disc)
