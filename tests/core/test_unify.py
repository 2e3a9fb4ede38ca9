"""unify: the exact conditional on a plane; the paper's one-pass version fails where it should."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError

from tests.volumes import centres, gaussians

from .stats import assert_chi_square, chi2_quantile, chi_square, total_variation


def two_blobs(n=8):
    return gaussians(centres(n, unit=True), ((0.25, 0.25, 0.25), 0.02), ((0.75, 0.75, 0.75), 0.02))


def separable(n=8):
    c = (np.arange(n) + 0.5) / n
    fx, fy, fz = 1 + np.sin(6 * c) ** 2, np.exp(-((c - 0.3) ** 2) / 0.05), 0.2 + c
    return fx[:, None, None] * fy[None, :, None] * fz[None, None, :]


def conditional_counts(tree, x, free, shape):
    idx = tree.voxel_index(x)[:, free]
    return np.bincount(np.ravel_multi_index(tuple(idx.T), [shape[a] for a in free]),
                       minlength=int(np.prod([shape[a] for a in free])))


@pytest.mark.parametrize("grid", [two_blobs(), np.random.default_rng(3).random((8, 8, 8)),
                                  np.random.default_rng(4).random((5, 9, 6)) ** 3])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_exact_unify_matches_conditional(grid, axis):
    tree = ProbabilityTree.from_grid(grid)
    layer = grid.shape[axis] // 3
    fixed = np.full(3, np.nan)
    fixed[axis] = (layer + 0.4) / grid.shape[axis]
    free = [a for a in range(3) if a != axis]
    u = np.random.default_rng(11).random((100_000, 3))
    x, pdf = tree.unify(u, fixed)
    assert np.all(x[:, axis] == fixed[axis])
    target = np.take(grid, layer, axis=axis)
    assert_chi_square(conditional_counts(tree, x, free, grid.shape), target / target.sum())
    np.testing.assert_array_equal(pdf, tree.density(x))
    # marginal: the joint integrated over the free axes, so conditional = joint / marginal
    expected_marginal = target.sum() / grid.sum() * grid.shape[axis]
    assert tree.marginal(fixed) == pytest.approx(expected_marginal, rel=1e-12)


def test_paper_unify_fails_on_blobs_and_passes_on_separable():
    u = np.random.default_rng(5).random((100_000, 3))
    fixed = [np.nan, np.nan, 0.3]          # a slice through the lower blob
    blobs = two_blobs()
    tree = ProbabilityTree.from_grid(blobs)
    target = blobs[:, :, 2] / blobs[:, :, 2].sum()
    x_exact, _ = tree.unify(u, fixed)
    x_paper, _ = tree.unify(u, fixed, exact=False)
    tv_exact = total_variation(conditional_counts(tree, x_exact, [0, 1], blobs.shape), target)
    tv_paper = total_variation(conditional_counts(tree, x_paper, [0, 1], blobs.shape), target)
    # With 1e5 samples in 64 cells the sampling noise in TV is about sqrt(64 / (2 pi 1e5)) = 0.01.
    assert tv_exact < 0.02
    assert tv_paper > 0.3, tv_paper    # about half the samples go to the other blob
    stat, df = chi_square(conditional_counts(tree, x_paper, [0, 1], blobs.shape), target)
    assert stat > 100 * chi2_quantile(df)

    sep = separable()
    tree = ProbabilityTree.from_grid(sep)
    target = sep[:, :, 2] / sep[:, :, 2].sum()
    x_paper, _ = tree.unify(u, fixed, exact=False)
    assert_chi_square(conditional_counts(tree, x_paper, [0, 1], sep.shape), target, "separable")


def test_two_fixed_axes_and_k4():
    g = np.random.default_rng(8).random((3, 5, 7, 11)) ** 2
    tree = ProbabilityTree.from_grid(g)
    fixed = [np.nan, 0.5, np.nan, 0.95]
    u = np.random.default_rng(9).random((50_000, 2))       # only the free axes' uniforms
    x, pdf = tree.unify(u, fixed)
    assert np.all(x[:, 1] == 0.5) and np.all(x[:, 3] == 0.95)
    target = g[:, 2, :, 10]
    assert_chi_square(conditional_counts(tree, x, [0, 2], g.shape), target / target.sum())


def test_zero_mass_plane_is_an_error():
    g = np.ones((4, 4, 4))
    g[:, :, 1] = 0
    tree = ProbabilityTree.from_grid(g)
    with pytest.raises(PTreeError, match="zero mass"):
        tree.unify(np.full((10, 3), 0.5), [np.nan, np.nan, 0.3])
    with pytest.raises(PTreeError, match="zero mass"):
        tree.unify(np.full((10, 3), 0.5), [np.nan, np.nan, 0.3], exact=False)
    assert tree.marginal([np.nan, np.nan, 0.3]) == 0.0


def test_fixed_on_split_plane_and_box_faces():
    """A coordinate on a voxel boundary belongs to the upper voxel; high to the last voxel."""
    g = np.zeros((4, 4))
    g[:, 1] = 1.0        # layer y in [0.25, 0.5)
    g[:, 2] = 3.0        # layer y in [0.5, 0.75)
    g[0, 3] = 5.0
    g[3, 0] = 7.0
    tree = ProbabilityTree.from_grid(g)
    u = np.random.default_rng(1).random((20_000, 1))
    x, _ = tree.unify(u, [np.nan, 0.5])         # the root's split plane
    assert tree.marginal([np.nan, 0.5]) == pytest.approx(3.0 * 4 / g.sum() * 4)
    x, _ = tree.unify(u, [np.nan, 1.0])         # the top face: last layer
    assert np.all(tree.voxel_index(x)[:, 0] == 0)
    x, _ = tree.unify(u, [np.nan, 0.0])         # the bottom face: first layer
    assert np.all(tree.voxel_index(x)[:, 0] == 3)


def test_fixed_outside_the_box_is_an_error():
    tree = ProbabilityTree.from_grid(np.ones((2, 2)))
    with pytest.raises(PTreeError, match="outside the box"):
        tree.unify(np.zeros((1, 2)), [1.5, np.nan])
    with pytest.raises(PTreeError, match="length 2"):
        tree.unify(np.zeros((1, 2)), [0.5])


def test_plane_trees_are_cached_and_counted():
    tree = ProbabilityTree.from_grid(two_blobs(16))
    before = tree.nbytes
    tree.unify(np.full((5, 3), 0.5), [0.5, np.nan, np.nan])
    assert tree.nbytes > before
    assert len(tree._planes) == 1
    tree.unify(np.full((5, 3), 0.5), [0.51, np.nan, np.nan])  # same voxel layer: same plane
    assert len(tree._planes) == 1
