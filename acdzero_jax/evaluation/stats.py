"""Small statistics helpers for comparing score samples (no SciPy dependency).

``welch`` compares two means with unequal variances; ``tost`` is the two one-sided tests
procedure for equivalence within ``+-margin``: equivalence is declared at level ``alpha`` when
both one-sided nulls (difference <= -margin, difference >= +margin) are rejected.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


def summary(x) -> dict:
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    sd = float(x.std(ddof=1)) if n > 1 else 0.0
    return {"n": n, "mean": float(x.mean()), "std": sd, "se": sd / math.sqrt(n) if n else float("nan"),
            "min": float(x.min()), "max": float(x.max())}


def mean_ci(x) -> dict:
    """Mean, standard error and normal 95 % confidence interval of a sample (paired differences)."""
    x = np.asarray(x, np.float64)
    se = float(x.std(ddof=1) / math.sqrt(len(x))) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "se": se, "ci95": [float(x.mean() - 1.96 * se), float(x.mean() + 1.96 * se)],
            "n": int(len(x))}


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the regularized incomplete beta function (modified Lentz)."""
    tiny, qab, qap, qam = 1e-300, a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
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
        if abs(delta - 1.0) < 1e-14:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """CDF of Student's t distribution."""
    if math.isinf(df):
        return 0.5 * math.erfc(-t / math.sqrt(2.0))
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t > 0 else tail


@dataclass
class Comparison:
    mean_a: float
    mean_b: float
    diff: float  # a - b
    se: float
    df: float
    ci95: tuple[float, float]
    margin: float
    p_lower: float  # H0: diff <= -margin
    p_upper: float  # H0: diff >= +margin
    equivalent: bool  # TOST at alpha = 0.05
    p_difference: float  # two-sided Welch test of diff == 0

    def as_dict(self):
        return asdict(self)


def welch_tost(mean_a, sd_a, n_a, mean_b, sd_b, n_b, margin: float, alpha: float = 0.05) -> Comparison:
    va, vb = sd_a ** 2 / n_a, sd_b ** 2 / n_b
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / ((va ** 2) / max(n_a - 1, 1) + (vb ** 2) / max(n_b - 1, 1)) if se > 0 else float("inf")
    diff = mean_a - mean_b
    if se == 0:
        inside = abs(diff) < margin or diff == 0  # identical constant samples are equivalent
        return Comparison(mean_a, mean_b, diff, 0.0, df, (diff, diff), margin, 0.0 if inside else 1.0,
                          0.0 if inside else 1.0, inside, 0.0 if diff else 1.0)
    # crit for 95 % two-sided CI
    lo, hi = 0.0, 50.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if t_cdf(mid, df) < 0.975 else (lo, mid)
    crit = (lo + hi) / 2
    p_lower = 1.0 - t_cdf((diff + margin) / se, df)
    p_upper = t_cdf((diff - margin) / se, df)
    p_diff = 2.0 * (1.0 - t_cdf(abs(diff) / se, df))
    return Comparison(mean_a, mean_b, diff, se, df, (diff - crit * se, diff + crit * se), margin, p_lower, p_upper,
                      bool(p_lower < alpha and p_upper < alpha), p_diff)


def roc_auc(scores, labels) -> float:
    """Area under the ROC curve of ``scores`` for the bool ``labels`` (Mann-Whitney U, ties counted
    half); NaN without both classes."""
    scores, labels = np.asarray(scores, np.float64), np.asarray(labels, bool)
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    allv = np.concatenate([pos, neg])
    order = np.argsort(allv, kind="mergesort")
    ranks = np.empty(len(order))
    ranks[order] = np.arange(1, len(order) + 1)
    # average ranks over ties
    _, inv, counts = np.unique(allv[order], return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks[order])
    ranks[order] = (sums / counts)[inv]
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))
