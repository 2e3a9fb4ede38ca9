"""Goodness-of-fit helpers for the sampler tests, without scipy.

chi_square_check pools cells whose expected count is under 5 (the usual validity rule, as pbrt's
tests do), and compares Pearson's statistic with the chi-square quantile at significance ALPHA by
the Wilson-Hilferty approximation (accurate to a fraction of a percent for df >= 3). With fixed
seeds each test is deterministic; ALPHA = 1e-6 means a correct sampler would fail about once in a
million seeds, while a real bug (a wrong conditional, a biased leaf) gives statistics hundreds of
standard deviations out.
"""
import math

import numpy as np

ALPHA_Z = 4.753   # one-sided normal quantile for 1e-6


def chi2_quantile(df: int, z: float = ALPHA_Z) -> float:
    h = 2.0 / (9.0 * df)
    return df * (1.0 - h + z * math.sqrt(h)) ** 3


def chi_square(counts, probs):
    counts = np.asarray(counts, dtype=np.float64).ravel()
    probs = np.asarray(probs, dtype=np.float64).ravel()
    n = counts.sum()
    expected = probs * n
    # Observed counts where nothing is expected are an outright failure, not a large statistic.
    assert counts[expected == 0].sum() == 0, "samples landed in cells of zero probability"
    keep = expected > 0
    counts, expected = counts[keep], expected[keep]
    order = np.argsort(expected)
    counts, expected = counts[order], expected[order]
    small = expected < 5
    if small.any():
        pooled_e, pooled_c = expected[small].sum(), counts[small].sum()
        counts = np.append(counts[~small], pooled_c)
        expected = np.append(expected[~small], pooled_e)
    stat = float(((counts - expected) ** 2 / expected).sum())
    return stat, max(1, counts.size - 1)


def assert_chi_square(counts, probs, label=""):
    stat, df = chi_square(counts, probs)
    limit = chi2_quantile(df)
    assert stat < limit, f"{label}: chi-square {stat:.1f} > {limit:.1f} (df={df})"
    return stat, df


def histogram(x, bounds, shape):
    h, _ = np.histogramdd(x, bins=shape, range=[tuple(b) for b in bounds])
    return h


def total_variation(counts, probs) -> float:
    c = np.asarray(counts, dtype=np.float64).ravel()
    return 0.5 * float(np.abs(c / c.sum() - np.asarray(probs).ravel()).sum())


def binomial_expected_tv(n, p):
    """E TV = 1/2 sum_i E|c_i / n - p_i| of n independent points, c_i ~ Binomial(n, p_i): summed
    exactly over every count (log pmf from a log-factorial table), no normal approximation."""
    p = np.asarray(p, dtype=np.float64).ravel()
    p = p[p > 0]
    logfact = np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, n + 1)))])
    x = np.arange(n + 1)[None, :]
    q = p[:, None]
    with np.errstate(divide="ignore"):
        logpmf = (logfact[n] - logfact[x] - logfact[n - x] + x * np.log(q)
                  + (n - x) * np.log1p(-q))
    mad = (np.abs(x - n * q) * np.exp(logpmf)).sum(axis=1)
    return 0.5 * float(mad.sum()) / n
