"""ptree_addon.sampling.convergence: the estimated and the measured distribution error (TV at bins^k).

The laws are checked against their closed forms, against samples drawn from real trees (means
over fixed seeds, so the tests are deterministic), and every bad input raises PTreeError.
"""
import math

import numpy as np
import pytest

from ptree_addon.sampling import convergence
from ptree_addon.core import ProbabilityTree, PTreeError
from tests.core.stats import binomial_expected_tv as exact_random_tv
from tests.volumes import centres, gaussians


def _blob(n=24, k=3):
    v = gaussians(centres((n,) * k, unit=True), ((0.45,) * k, 2 * 0.15 ** 2))
    v[v < 1e-2] = 0.0
    return v


def _mean_tv(tree, n, pattern, bins, seeds=8):
    masses = convergence.tree_bin_masses(tree, bins)
    return float(np.mean([convergence.measured_tv(tree, tree.sample(n, seed=s, pattern=pattern),
                                                  bins, masses=masses) for s in range(seeds)]))


# ------------------------------------------------------------------------------ the estimate
@pytest.mark.parametrize("k,bins", [(1, 32), (2, 8), (3, 8), (3, 32)])
def test_random_follows_the_binomial_law_on_even_mass(k, bins):
    m = bins ** k
    for n in (20 * m, 100 * m, 10**7):
        want = math.sqrt(m / (2 * math.pi * n))
        assert convergence.estimated_tv(n, "random", k, bins) == pytest.approx(want, rel=0.02)


def test_random_estimate_matches_samples_of_an_even_grid():
    tree = ProbabilityTree.from_grid(np.ones((16, 16, 16)))
    n = 40 * 8 ** 3
    measured = _mean_tv(tree, n, "random", 8, seeds=12)
    assert measured == pytest.approx(convergence.estimated_tv(n, "random"), rel=0.1)


def test_estimate_with_the_volumes_masses_tracks_the_measured_tv():
    v = _blob()
    tree = ProbabilityTree.from_grid(v)
    masses = convergence.bin_masses(v, 8)
    n = 20000
    for pattern in ("random", "sobol", "jitter"):
        est = convergence.estimated_tv(n, pattern, 3, 8, masses=masses)
        measured = _mean_tv(tree, n, pattern, 8)
        assert 0.7 < measured / est < 1.4, (pattern, measured, est)
    # mass in part of the box only: lower than the even-mass worst case
    assert convergence.estimated_tv(n, "random", masses=masses) < \
        convergence.estimated_tv(n, "random")


def test_sobol_is_smaller_than_random_at_equal_n():
    for k in (1, 2, 3):
        for n in (10**3, 10**4, 10**5, 10**6):
            assert convergence.estimated_tv(n, "sobol", k, 8) < \
                convergence.estimated_tv(n, "random", k, 8)
            assert convergence.estimated_tv(n, "jitter", k, 8) <= \
                convergence.estimated_tv(n, "random", k, 8)
    tree = ProbabilityTree.from_grid(_blob())
    assert _mean_tv(tree, 20000, "sobol", 8) < 0.5 * _mean_tv(tree, 20000, "random", 8)


def test_estimate_falls_with_n_and_never_below_the_floor_of_few_points():
    # n points occupy at most n of the m = bins^k bins, so at even mass the empty bins alone
    # put TV >= (m - n) / m: below the bins the estimate, which is then only a bound, must not
    # fall under that floor (true for any point set, whatever the pattern).
    m = 32 ** 3
    for pattern in ("random", "jitter", "sobol"):
        ns = (1, 10, 50, 10**3, 5000, 20000, 10**5, 10**7)
        e = [convergence.estimated_tv(n, pattern, 3, 32) for n in ns]
        assert all(0 < x <= 1 for x in e)
        assert e == sorted(e, reverse=True)
        for n, x in zip(ns, e):
            if n < m:
                assert x >= 1 - n / m, (pattern, n, x)
    # and at 8^3 bins, where random's law (0.64 at n = 200) is below sobol's (0.74)
    for pattern in ("random", "jitter", "sobol"):
        for n in (100, 200, 300, 500):
            assert convergence.estimated_tv(n, pattern, 3, 8) >= 1 - n / 512, (pattern, n)



@pytest.mark.parametrize("k,bins", [(1, 32), (2, 8), (3, 8)])
def test_random_constants_give_the_exact_binomial_error(k, bins):
    # The law's constants for random against the exact expectation, not against themselves:
    # C n^-1/2 sum sqrt(p (1 - p)) is the normal approximation of each bin's binomial mean
    # absolute deviation, whose relative error is about 1 / (12 n p); allow twice that.
    m = bins ** k
    for per_bin in (20, 100):
        n = per_bin * m
        want = exact_random_tv(n, np.full(m, 1.0 / m))
        got = convergence.estimated_tv(n, "random", k, bins)
        assert got == pytest.approx(want, rel=2.0 / (12 * per_bin)), (n, got, want)


@pytest.mark.parametrize("pattern", ["jitter", "sobol"])
@pytest.mark.parametrize("k,n_vox,bins,seeds", [(1, 256, 32, 64), (2, 64, 8, 64), (3, 24, 8, 16)])
def test_fitted_constants_give_the_measured_error(pattern, k, n_vox, bins, seeds):
    """The fitted (C, alpha) of each stratified pattern and dimension against the mean TV of
    real samples, at n = 32 x the occupied bins (inside the fit's range, n >= 4 x)."""
    tree = ProbabilityTree.from_grid(_blob(n_vox, k))
    masses = convergence.tree_bin_masses(tree, bins)
    n = 32 * int((masses > 0).sum())
    tv = np.array([convergence.measured_tv(tree, tree.sample(n, seed=s, pattern=pattern), bins,
                                           masses=masses) for s in range(seeds)])
    est = convergence.estimated_tv(n, pattern, k, bins, masses=masses)
    # Two allowances, on the log of measured / estimated: the law's own misfit, which the study
    # found to be an RMS factor of at most 1.16 over its volumes (docs/error_vs_time.md), taken
    # twice (x1.35); and the seed noise of the mean, 5 standard errors, sd / sqrt(seeds) with the
    # sd of the seeds' own TVs (per seed 5-25% here: 0.06-0.1 on the log, 0.36-0.40 in all). A C
    # wrong by x1.5, or an exponent off by 0.2 (with the masses' term, a factor (n / occupied
    # bins)^0.2 = 32^0.2 = 2), is outside both.
    stderr = tv.std(ddof=1) / np.sqrt(seeds) / tv.mean()
    allowed = np.log(1.16 ** 2) + 5 * stderr
    assert abs(np.log(tv.mean() / est)) < allowed, (pattern, k, tv.mean(), est, allowed)


# --------------------------------------------------------------------------- measurements
def test_bin_masses_are_exact_for_bins_that_cut_voxels():
    v = np.random.default_rng(0).random((5, 7, 3))
    got = convergence.bin_masses(v, 8)
    fine = np.repeat(np.repeat(np.repeat(v, 8, 0), 8, 1), 8, 2)   # 8 sub-voxels per voxel
    want = fine.reshape(8, 5, 8, 7, 8, 3).sum(axis=(1, 3, 5))
    np.testing.assert_allclose(got, want / want.sum(), rtol=1e-12, atol=1e-15)
    assert got.shape == (8, 8, 8) and got.sum() == pytest.approx(1.0)
    line = convergence.bin_masses(np.arange(1.0, 101.0), 7)        # 1D, 100 voxels on 7 bins
    assert line.shape == (7,) and line.sum() == pytest.approx(1.0)


def test_tree_bin_masses_follow_the_tree_not_the_grid():
    v = _blob(16)
    exact = ProbabilityTree.from_grid(v)
    np.testing.assert_allclose(convergence.tree_bin_masses(exact, 4),
                               convergence.bin_masses(v, 4), atol=1e-12)
    coarse = ProbabilityTree.from_grid(v, tolerance=0.2)
    bias = convergence.total_variation(convergence.tree_bin_masses(coarse, 8),
                                       convergence.bin_masses(v, 8))
    assert 0 < bias <= coarse.error / 2 + 1e-12       # TV <= L1 / 2


def test_measured_tv_is_the_histograms_distance_in_world_bounds():
    v = _blob(12, k=2)
    tree = ProbabilityTree.from_grid(v, bounds=[[-2.0, 2.0], [10.0, 11.0]])
    x = tree.sample(5000, seed=3, pattern="random")
    counts = convergence.histogram(x, tree.bounds, 4)
    assert counts.sum() == 5000 and counts.shape == (4, 4)
    want = 0.5 * np.abs(counts / 5000 - convergence.bin_masses(v, 4)).sum()
    assert convergence.measured_tv(tree, x, 4) == pytest.approx(want, abs=1e-12)
    masses = convergence.tree_bin_masses(tree, 4)
    assert convergence.measured_tv(tree, x, 4, masses=masses) == pytest.approx(want, abs=1e-12)


def test_measured_sobol_error_falls_faster_than_random():
    tree = ProbabilityTree.from_grid(_blob())
    r = [_mean_tv(tree, n, "random", 8, 4) for n in (2000, 32000)]
    s = [_mean_tv(tree, n, "sobol", 8, 4) for n in (2000, 32000)]
    slope_r = math.log(r[0] / r[1]) / math.log(16)
    slope_s = math.log(s[0] / s[1]) / math.log(16)
    assert 0.35 < slope_r < 0.65
    assert slope_s > slope_r + 0.1


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kwargs,match", [
    (dict(n=0), "n must be >= 1"),
    (dict(n=-5), "n must be >= 1"),
    (dict(n=10.5), "n must be an integer"),
    (dict(n=True), "n must be an integer"),
    (dict(pattern="halton"), "unknown pattern 'halton'"),
    (dict(k=0), "k must be >= 1"),
    (dict(k=4), "k must be 1, 2 or 3"),
    (dict(bins=0), "bins must be >= 1"),
    (dict(bins=2.0), "bins must be an integer"),
    (dict(bins=10**5), "over the limit"),
    (dict(masses=np.ones((4, 4, 4))), r"shape \(8, 8, 8\)"),
    (dict(masses=-np.ones((8, 8, 8))), "finite and >= 0"),
    (dict(masses=np.zeros((8, 8, 8))), "all zero"),
    (dict(masses=np.full((8, 8, 8), np.nan)), "finite"),
])
def test_estimate_rejects_bad_input(kwargs, match):
    args = dict(n=1000, pattern="sobol", k=3, bins=8)
    args.update(kwargs)
    with pytest.raises(PTreeError, match=match):
        convergence.estimated_tv(**args)


def test_measurements_reject_bad_input():
    tree = ProbabilityTree.from_grid(_blob(8))
    x = tree.sample(100, seed=0)
    with pytest.raises(PTreeError, match=r"shape \(N, 3\)"):
        convergence.measured_tv(tree, x[:, :2])
    with pytest.raises(PTreeError, match="no points"):
        convergence.measured_tv(tree, np.zeros((0, 3)))
    with pytest.raises(PTreeError, match="outside the box"):
        convergence.measured_tv(tree, x + 2.0)
    with pytest.raises(PTreeError, match="NaN"):
        convergence.measured_tv(tree, np.full((3, 3), np.nan))
    with pytest.raises(PTreeError, match="bins must be >= 1"):
        convergence.measured_tv(tree, x, bins=0)
    with pytest.raises(PTreeError, match=r"shape \(8, 8, 8\)"):
        convergence.measured_tv(tree, x, 8, masses=np.ones(8))
    with pytest.raises(PTreeError, match=">= 0"):
        convergence.bin_masses(-np.ones((4, 4)))
    with pytest.raises(PTreeError, match="1-D to 3-D"):
        convergence.bin_masses(np.ones((2, 2, 2, 2)))
    with pytest.raises(PTreeError, match="all zero"):
        convergence.bin_masses(np.zeros(5))
    with pytest.raises(PTreeError, match="differ in size"):
        convergence.total_variation(np.ones(4), np.ones(5))
    with pytest.raises(PTreeError, match=r"\(k, 2\)"):
        convergence.histogram(x, [[0, 1, 2]], 4)
