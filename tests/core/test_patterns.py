"""Patterns: nested and reproducible Sobol', jitter for any n, and that both beat random."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError
from ptree_addon.core.patterns import jitter_points, random_points, sobol_points

from .stats import total_variation


def test_sobol_nested_for_every_prefix():
    big = sobol_points(4096, 3, seed=42)
    for n in (1, 2, 3, 100, 1000, 4095):
        np.testing.assert_array_equal(sobol_points(n, 3, seed=42), big[:n])
    tree = ProbabilityTree.from_grid(np.random.default_rng(0).random((9, 4, 6)))
    m = tree.sample(5000, seed=3)
    for n in (1, 17, 4999):
        np.testing.assert_array_equal(tree.sample(n, seed=3), m[:n])


def test_same_seed_same_points_on_every_machine():
    # Pinned values: integer arithmetic of our own, so numpy versions and platforms agree.
    s = sobol_points(3, 2, seed=2024)
    r = random_points(2, 2, seed=2024)
    assert s.tolist() == EXPECTED_SOBOL
    assert r.tolist() == EXPECTED_RANDOM
    assert not np.array_equal(sobol_points(8, 2, seed=1), sobol_points(8, 2, seed=2))


EXPECTED_SOBOL = [[0.6870787838395438, 0.5144433172344149],
                  [0.011860642246187103, 0.015389311218661827],
                  [0.2780351504940508, 0.7828130392061816]]
EXPECTED_RANDOM = [[0.23011702022018832, 0.7670918710004591],
                   [0.6217268775018329, 0.07221619904719778]]


def test_unscrambled_sobol_matches_scipy():
    qmc = pytest.importorskip("scipy.stats.qmc")
    for d in (1, 2, 5, 21, 64):
        ours = sobol_points(512, d, scramble=False)
        ref = qmc.Sobol(d, scramble=False, bits=32).random(512)
        # Gray-code order is a permutation within each power-of-two block: compare as sets.
        key = lambda a: a[np.lexsort(a.T[::-1])]
        np.testing.assert_array_equal(key(ours), key(ref))


def test_sobol_prefixes_are_nets():
    """Every 2^m prefix of a scrambled sequence puts exactly 2^m / 2^j points in each of the
    2^j dyadic intervals of dimension 0 (a (0, m, 1)-net per coordinate)."""
    x = sobol_points(1024, 4, seed=9)
    for d in range(4):
        for j in range(1, 11):
            counts = np.bincount((x[:, d] * 2**j).astype(int), minlength=2**j)
            assert np.all(counts == 1024 // 2**j)


@pytest.mark.parametrize("n", [1, 2, 7, 100, 1023, 1000])
def test_jitter_one_point_per_equal_stratum(n):
    x = jitter_points(n, 3, seed=n)
    assert x.shape == (n, 3)
    assert np.all(x >= 0) and np.all(x < 1)
    # In 1D the strata are exactly [i/n, (i+1)/n): one point in each, for any n.
    x1 = jitter_points(n, 1, seed=n)[:, 0]
    assert np.array_equal(np.sort(np.floor(x1 * n + 1e-9).astype(int)), np.arange(n))


def test_jitter_power_of_two_is_a_dyadic_grid():
    x = jitter_points(512, 3, seed=5)
    cells = np.ravel_multi_index(tuple((x * 8).astype(int).T), (8, 8, 8))
    assert np.array_equal(np.sort(cells), np.arange(512))


def test_stratified_patterns_beat_random():
    """At equal n the histogram error of jitter and sobol is visibly below random's.

    Random: TV on B = 8^3 bins is about sqrt(B / (2 pi n)) = 0.14 for n = 4096 (measured 0.136).
    Sobol' prefixes are nets on every dyadic box, so they stratify through all levels of the
    warp: required below half of random's (measured 0.055). Jitter stratifies only at its own
    16^3 strata, which the warp's thresholds cut across: required below 3/4 (measured 0.083).
    Averaged over 8 seeds, so the margins are many standard errors wide.
    """
    g = np.random.default_rng(1).random((8, 8, 8)) + 0.2
    tree = ProbabilityTree.from_grid(g)
    target = g / g.sum()
    tv = {}
    for pattern in ("random", "jitter", "sobol"):
        errs = []
        for seed in range(8):
            x = tree.sample(4096, seed=seed, pattern=pattern)
            c = np.bincount(np.ravel_multi_index(tuple(tree.voxel_index(x).T), g.shape),
                            minlength=g.size)
            errs.append(total_variation(c, target))
        tv[pattern] = float(np.mean(errs))
    assert tv["jitter"] < 0.75 * tv["random"], tv
    assert tv["sobol"] < 0.5 * tv["random"], tv


def test_pattern_errors():
    tree = ProbabilityTree.from_grid(np.ones(4))
    with pytest.raises(PTreeError, match="unknown pattern 'halton'"):
        tree.sample(10, pattern="halton")
    with pytest.raises(PTreeError, match="n must be >= 0"):
        tree.sample(-1)
    with pytest.raises(PTreeError, match="seed must be an integer"):
        tree.sample(3, seed="x")
    assert tree.sample(0, seed=1).shape == (0, 1)
