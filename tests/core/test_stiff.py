"""Numerical stability on stiff and extreme grids: no NaN, nothing outside bounds, every sample
in the voxel and leaf it was drawn in (so never in a zero-density cell), histograms in bounds."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree

from .stats import assert_chi_square

ONE_BELOW = float(np.nextafter(1.0, 0.0))


def check_samples(tree, grid, x, pdf):
    assert not np.isnan(x).any() and not np.isnan(pdf).any()
    assert np.all(x >= tree.bounds[:, 0]) and np.all(x < tree.bounds[:, 1])
    idx = tuple(tree.voxel_index(x).T)
    assert np.all(grid[idx] > 0), "a sample landed in a zero-value voxel"
    assert np.all(pdf > 0)
    np.testing.assert_array_equal(pdf, tree.density(x))


def test_single_nonzero_voxel_in_256_cubed():
    g = np.zeros((256, 256, 256), dtype=np.float32)
    g[200, 3, 77] = 1.0
    tree = ProbabilityTree.from_grid(g, bounds=[[-1, 1], [0, 10], [5, 6]])
    x, pdf = tree.generate(np.random.default_rng(0).random((10_000, 3)))
    check_samples(tree, g, x, pdf)
    assert tree.n_leaves <= 2 * tree.depth + 1     # empty space costs one leaf per level


def test_values_from_1e_minus_30_to_1e30():
    rng = np.random.default_rng(1)
    g = 10.0 ** rng.uniform(-30, 30, size=(16, 16, 16))
    tree = ProbabilityTree.from_grid(g)
    x, pdf = tree.generate(rng.random((50_000, 3)))
    check_samples(tree, g, x, pdf)
    c = np.stack(np.meshgrid(*[(np.arange(16) + 0.5) / 16] * 3, indexing="ij"), -1).reshape(-1, 3)
    np.testing.assert_allclose(tree.density(c) / 16**3, (g / g.sum()).ravel(), rtol=1e-12)


def test_huge_and_denormal_values():
    for scale in (1e308, 5e-324, 1e-310):
        # sums of 1e308s overflow float64 unless the build rescales first
        g = np.array([[1.0, 0.0, 1.7], [0.5, 1.5, 1.0]]) * scale
        tree = ProbabilityTree.from_grid(g)
        x, pdf = tree.generate(np.random.default_rng(2).random((100_000, 2)))
        check_samples(tree, g, x, pdf)
        counts = np.bincount(np.ravel_multi_index(tuple(tree.voxel_index(x).T), g.shape),
                             minlength=g.size)
        probs = (g / g.max()) / (g / g.max()).sum()
        assert_chi_square(counts, probs, f"scale {scale}")
    denormal = np.full((4, 4), 5e-324)
    tree = ProbabilityTree.from_grid(denormal)
    assert np.allclose(tree.density([[0.5, 0.5]]), 1.0)


def test_deep_1d_tree_of_2_to_the_24_bins():
    n = 1 << 24
    rng = np.random.default_rng(3)
    g = rng.random(n).astype(np.float32)
    g[rng.random(n) < 0.5] = 0
    tree = ProbabilityTree.from_grid(g)
    assert tree.depth == 24
    u = np.concatenate([rng.random(200_000), [0.0, ONE_BELOW, 1.0]])[:, None]
    x, pdf = tree.generate(u)
    check_samples(tree, g, x, pdf)
    # Coarse histogram (1024 bins of 2^14 voxels) against the exact mass: no drift at depth 24.
    counts = np.bincount(tree.voxel_index(x)[:, 0] >> 14, minlength=1024)
    mass = g.astype(np.float64).reshape(1024, -1).sum(1)
    assert_chi_square(counts, mass / mass.sum(), "2^24 bins")
    # And the warp stays the inverse CDF to near double precision, deep down.
    cdf = np.concatenate([[0.0], np.cumsum(g, dtype=np.float64)])
    cdf /= cdf[-1]
    j = tree.voxel_index(x)[:, 0]
    assert np.all((cdf[j] <= u[:, 0] + 1e-12) & (u[:, 0] - 1e-12 <= cdf[j + 1]))


# The 3x3 grid below has one non-zero voxel per row: rows 0, 1, 2 hold 1, 2, 3 of its mass 6, so
# u0 picks the row on the steps 1/6 and 1/2 of the rows' CDF (in this grid every split of axis 0
# sees only these rows' masses), and the column is the row's only non-zero voxel.
STEPS_3X3 = (1.0 / 6.0, 0.5)
U_3X3 = sorted({0.0, float(np.nextafter(0.0, 1.0)), ONE_BELOW, 1.0}
               | {float(np.nextafter(c, d)) for c in STEPS_3X3 for d in (0.0, 1.0)}
               | set(STEPS_3X3))


@pytest.mark.parametrize("u1", U_3X3)
@pytest.mark.parametrize("u0", U_3X3)
def test_u_at_the_ends_and_one_ulp_around_each_step(u0, u1):
    g = np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 3.0]])
    tree = ProbabilityTree.from_grid(g)
    x, pdf = tree.generate(np.tile([u0, u1], (4, 1)))
    check_samples(tree, g, x, pdf)
    # the row: where the CDF steps (0, 1/6, 1/2, 1) put u0; within one ulp of a step either
    # neighbour is right (the stored threshold is the step rounded)
    row = int(tree.voxel_index(x)[0, 0])
    cdf = (0.0, 1.0 / 6.0, 0.5, 1.0)
    ulp = float(np.spacing(1.0))
    assert cdf[row] - ulp <= min(u0, ONE_BELOW) <= cdf[row + 1] + ulp, (row, u0)


def test_node_probabilities_exactly_zero_and_one():
    # Only the upper half (p0 = 0) and, inside it, only the lower quarter (p0 = 1): the root's
    # threshold is exactly 0 and the others exactly 1, so u one ulp above 0 and one below 1 too.
    g = np.zeros(8)
    g[4] = 1.0
    tree = ProbabilityTree.from_grid(g)
    for v in (0.0, float(np.nextafter(0.0, 1.0)), 0.5, float(np.nextafter(ONE_BELOW, 0.0)),
              ONE_BELOW, 1.0):
        x, pdf = tree.generate([[v]])
        assert 0.5 <= x[0, 0] < 0.625, v
        assert pdf[0] == 8.0, v                 # all the mass in one voxel of width 1/8


def test_one_ulp_around_every_cdf_step_of_a_grid_with_zero_runs():
    """u on each step of the grid's CDF (computed exactly, in fractions, then rounded) and one
    ulp either side: the sample is in a voxel with mass, the voxel whose CDF interval holds u.
    On this grid a build that computed the threshold of a node with an empty upper half, instead
    of taking its interval's end, would round it one ulp low and send one of these u into an
    empty voxel."""
    from fractions import Fraction
    vals = [0, 4, 0, 1, 0, 0, 9, 0, 0, 0, 10, 0, 6, 0, 10, 0, 0, 0, 0, 7, 0, 7, 12, 0]
    g = np.array(vals, dtype=np.float64)
    total = sum(vals)
    steps = np.array([float(Fraction(sum(vals[:j]), total)) for j in range(len(vals) + 1)])
    u = sorted({float(np.nextafter(c, d)) for c in steps for d in (0.0, 1.0)} | set(steps))
    u = np.array([v for v in u if 0.0 <= v <= 1.0])
    tree = ProbabilityTree.from_grid(g)
    x, pdf = tree.generate(u[:, None])
    check_samples(tree, g, x, pdf)
    j = tree.voxel_index(x)[:, 0]
    ua = np.minimum(u, ONE_BELOW)
    ulp = float(np.spacing(1.0))
    inside = (steps[j] - ulp <= ua) & (ua <= steps[j + 1] + ulp)
    assert inside.all(), list(zip(u[~inside], j[~inside]))


@pytest.mark.parametrize("shape", [(1,), (1, 1, 1), (7, 1, 13), (3, 5, 7, 11)])
def test_degenerate_and_odd_shapes(shape):
    rng = np.random.default_rng(sum(shape))
    g = rng.random(shape) + 0.01
    tree = ProbabilityTree.from_grid(g)
    x, pdf = tree.generate(rng.random((100_000, len(shape))))
    check_samples(tree, g, x, pdf)
    counts = np.bincount(np.ravel_multi_index(tuple(tree.voxel_index(x).T), shape),
                         minlength=g.size)
    assert_chi_square(counts, g / g.sum(), str(shape))


def test_2x2x2_with_one_zero_corner():
    g = np.ones((2, 2, 2))
    g[1, 1, 1] = 0
    tree = ProbabilityTree.from_grid(g)
    x, pdf = tree.generate(np.random.default_rng(4).random((70_000, 3)))
    check_samples(tree, g, x, pdf)
    counts = np.bincount(np.ravel_multi_index(tuple(tree.voxel_index(x).T), g.shape), minlength=8)
    assert_chi_square(counts, g.ravel() / 7)
    # a slice through the zero corner still works; through the corner's layer it is 3/4 mass
    x, _ = tree.unify(np.random.default_rng(5).random((20_000, 2)), [0.75, np.nan, np.nan])
    assert not np.any((x[:, 1] >= 0.5) & (x[:, 2] >= 0.5))


def test_float32_input_and_float32_u():
    g = np.random.default_rng(6).random((32, 32)).astype(np.float32)
    tree = ProbabilityTree.from_grid(g)
    u = np.random.default_rng(7).random((10_000, 2)).astype(np.float32)
    x, pdf = tree.generate(u)
    check_samples(tree, g, x, pdf)
