"""Success-rate statistics: Wilson intervals, paired comparisons (McNemar, paired t-test)."""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054
#: below this clean success a policy has little success for a perturbation to take away (a floor):
#: its perturbed rows are read as the drop from its own clean rate, not against another policy's
COMPARABLE_CLEAN = 0.5


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default); (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def mcnemar_exact(a: np.ndarray, b: np.ndarray) -> dict:
    """Exact (binomial) McNemar test of paired binary outcomes a, b (same episodes).

    Returns the discordant counts ``a_only`` (a succeeded, b failed), ``b_only`` and the
    two-sided p-value."""
    from scipy.stats import binomtest

    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes must have the same shape, got {a.shape} and {b.shape}")
    a_only, b_only = int(np.sum(a & ~b)), int(np.sum(~a & b))
    n = a_only + b_only
    p = 1.0 if n == 0 else float(binomtest(a_only, n, 0.5).pvalue)
    return {"a_only": a_only, "b_only": b_only, "p_value": p}


def paired_difference(a: np.ndarray, b: np.ndarray, z: float = Z95) -> dict:
    """Mean paired difference ``a - b`` with a normal-approximation interval and the paired
    t-test p-value (the paper's mixed-perturbation comparison)."""
    from scipy.stats import ttest_rel

    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"paired samples must be non-empty and of equal shape, got {a.shape} and {b.shape}")
    d = a - b
    se = d.std(ddof=1) / math.sqrt(d.size) if d.size > 1 else float("nan")
    p = float(ttest_rel(a, b).pvalue) if d.size > 1 and np.any(d != d[0]) else (1.0 if np.all(d == 0) else 0.0)
    return {"diff": float(d.mean()), "ci_low": float(d.mean() - z * se), "ci_high": float(d.mean() + z * se), "p_value": p, "n": int(d.size)}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error over all the tests given; NaNs are
    left out of the family and stay NaN). Reject test i at level alpha when its adjusted p < alpha."""
    p = np.asarray(p_values, float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    if ok.size == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    m = order.size
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out[order] = adjusted
    return out


def paired_proportion_difference(a: np.ndarray, b: np.ndarray, z: float = Z95) -> dict:
    """Difference ``mean(b) - mean(a)`` of paired binary outcomes with Newcombe's hybrid score
    interval for paired proportions (Newcombe 1998, Stat. Med. 17:2635, method 10: the Wilson
    interval of each margin, combined with the phi correlation of the pairs).

    Returns ``diff``, ``ci_low``, ``ci_high`` and ``n`` (pairs); NaNs when there are no pairs."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"paired outcomes must have the same shape, got {a.shape} and {b.shape}")
    n = int(a.size)
    if n == 0:
        return {"diff": float("nan"), "ci_low": float("nan"), "ci_high": float("nan"), "n": 0}
    both, b_only, a_only, neither = int(np.sum(a & b)), int(np.sum(~a & b)), int(np.sum(a & ~b)), int(np.sum(~a & ~b))
    p1, p2 = (both + b_only) / n, (both + a_only) / n  # b's rate, a's rate
    (l1, u1), (l2, u2) = wilson_interval(both + b_only, n, z), wilson_interval(both + a_only, n, z)
    den = (both + b_only) * (a_only + neither) * (both + a_only) * (b_only + neither)
    phi = (both * neither - b_only * a_only) / math.sqrt(den) if den > 0 else 0.0
    d = p1 - p2
    low = d - math.sqrt(max(0.0, (p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2))
    high = d + math.sqrt(max(0.0, (u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2))
    return {"diff": d, "ci_low": max(-1.0, low), "ci_high": min(1.0, high), "n": n}


def points(x: float | None) -> str:
    """A difference of proportions in signed points, one decimal (``-`` when missing)."""
    return "-" if x is None or math.isnan(x) else f"{100 * x:+.1f}"


def points_text(diff: float, low: float, high: float) -> str:
    """A difference of proportions and its interval in points, as the reports print it.

    >>> points_text(0.05, -0.031, 0.122)
    '+5.0 pts [-3.1, +12.2]'
    """
    return f"{points(diff)} pts [{points(low)}, {points(high)}]"

