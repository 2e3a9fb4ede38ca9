"""Adaptive trees: tree.error is exact and never above the tolerance; smooth and empty regions
cost few leaves."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree
from tests.volumes import centres, gaussians


def exact_l1_error(tree, grid):
    c = np.stack(np.meshgrid(*[(np.arange(n) + 0.5) / n for n in grid.shape], indexing="ij"),
                 -1).reshape(-1, grid.ndim)
    approx = tree.density(c).reshape(grid.shape) / grid.size     # per-voxel probability
    return np.abs(approx - grid / grid.sum()).sum()


def smooth(n):
    g = gaussians(centres(n, unit=True), ((0.4, 0.5, 0.55), 0.03))
    g[g < 1e-3] = 0
    return g


@pytest.mark.parametrize("grid", [smooth(32), np.random.default_rng(0).random((20, 13, 9)),
                                  np.random.default_rng(1).random((64, 64)) ** 4])
@pytest.mark.parametrize("tol", [0.0, 0.001, 0.01, 0.05, 0.2, 1.0])
def test_error_is_exact_and_within_tolerance(grid, tol):
    tree = ProbabilityTree.from_grid(grid, tolerance=tol)
    measured = exact_l1_error(tree, grid)
    assert tree.error == pytest.approx(measured, rel=1e-9, abs=1e-12)
    assert tree.error <= tol + 1e-12
    # Samples still never leave the box, and pdf is the tree's density.
    x, pdf = tree.generate(np.random.default_rng(2).random((20_000, grid.ndim)))
    assert np.all(x >= 0) and np.all(x < 1)
    np.testing.assert_array_equal(pdf, tree.density(x))


def test_leaves_fall_with_tolerance():
    g = smooth(64)
    trees = [ProbabilityTree.from_grid(g, tolerance=t) for t in (0, 0.01, 0.05, 0.2)]
    leaves = [t.n_leaves for t in trees]
    assert leaves == sorted(leaves, reverse=True)
    # Measured on this blob: 108644, 67956, 30788, 1978 leaves (the bottom-up bound used
    # before: 99738, 65114, 19318, with an exact error of 0.077 at tolerance 0.2). The
    # tolerance is an exact error budget now, and spent: a few percent halves the leaves.
    assert leaves[1] < 0.7 * leaves[0] and leaves[2] < leaves[0] / 2, leaves
    assert leaves[3] < leaves[0] / 20, leaves
    for tree in trees[1:]:
        assert 0.9 * tree.tolerance <= tree.error <= tree.tolerance, (tree.tolerance, tree.error)


def test_constant_regions_collapse_exactly():
    g = np.ones((64, 64, 64))
    tree = ProbabilityTree.from_grid(g)
    assert tree.n_leaves == 1 and tree.error == 0
    g[:32] = 2.0
    assert ProbabilityTree.from_grid(g).n_leaves == 2


def test_adaptive_leaf_sampling_matches_the_approximation():
    """With tolerance the samples follow the tree's (approximate) density, not the grid's."""
    from .stats import assert_chi_square
    g = np.random.default_rng(3).random((16, 16)) + 1.0
    tree = ProbabilityTree.from_grid(g, tolerance=0.1)
    assert tree.n_leaves < g.size
    x, _ = tree.generate(np.random.default_rng(4).random((100_000, 2)))
    c = np.stack(np.meshgrid(*[(np.arange(16) + 0.5) / 16] * 2, indexing="ij"), -1).reshape(-1, 2)
    probs = tree.density(c) / g.size
    counts = np.bincount(np.ravel_multi_index(tuple(tree.voxel_index(x).T), g.shape),
                         minlength=g.size)
    assert_chi_square(counts, probs / probs.sum(), "adaptive")
