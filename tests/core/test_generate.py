"""generate: histograms against the normalised grid, pdf against density, the voxel invariant."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree

from .stats import assert_chi_square, histogram

SHAPES = [(17,), (64,), (5, 7), (16, 16), (3, 5, 7), (8, 8, 8), (2, 3, 4, 5)]


def random_grid(shape, seed, zero_fraction=0.3):
    rng = np.random.default_rng(seed)
    g = rng.random(shape) ** 2
    g[rng.random(shape) < zero_fraction] = 0.0
    g.reshape(-1)[0] = 1.0          # never all zero
    return g


def voxel_centres(shape, bounds):
    axes = [b[0] + (np.arange(n) + 0.5) * (b[1] - b[0]) / n for n, b in zip(shape, bounds)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, len(shape))


@pytest.mark.parametrize("shape", SHAPES)
def test_histogram_matches_grid(shape):
    g = random_grid(shape, seed=len(shape) * 100 + sum(shape))
    k = len(shape)
    bounds = np.array([[-1.0 - a, 2.0 + 0.5 * a] for a in range(k)])
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    u = np.random.default_rng(7).random((200_000, k))
    x, pdf = tree.generate(u)
    assert np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    # Binning by the tree's own voxel boundaries: np.histogramdd's float edges may differ by an ulp.
    idx = tree.voxel_index(x)
    counts = np.bincount(np.ravel_multi_index(tuple(idx.T), shape), minlength=g.size)
    assert_chi_square(counts, g / g.sum(), f"shape {shape}")
    # Every sample sits in a voxel of positive value, and pdf is that voxel's density.
    vol = np.prod((bounds[:, 1] - bounds[:, 0]) / np.array(shape))
    assert np.all(g[tuple(idx.T)] > 0)
    np.testing.assert_allclose(pdf, g[tuple(idx.T)] / g.sum() / vol, rtol=1e-12)
    np.testing.assert_array_equal(pdf, tree.density(x))


@pytest.mark.parametrize("shape", SHAPES)
def test_density_at_centres_is_normalised_grid(shape):
    g = random_grid(shape, seed=3)
    tree = ProbabilityTree.from_grid(g)
    d = tree.density(voxel_centres(shape, tree.bounds)).reshape(shape)
    np.testing.assert_allclose(d / g.size, g / g.sum(), rtol=1e-12, atol=0)


def test_density_integrates_to_one():
    g = random_grid((6, 10, 3), seed=4)
    bounds = [[0, 3], [-2, 2], [10, 11]]
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    d = tree.density(voxel_centres(g.shape, tree.bounds))
    vol = np.prod(np.diff(tree.bounds, axis=1).ravel() / np.array(g.shape))
    assert abs(d.sum() * vol - 1.0) < 1e-12
    assert tree.density([[3.5, 0, 10.5]])[0] == 0.0     # outside the box


def test_generate_is_monotone_per_axis_in_1d():
    """The warp is the inverse CDF in 1D: sorted u gives sorted x."""
    g = random_grid((1000,), seed=5)
    tree = ProbabilityTree.from_grid(g)
    u = np.linspace(0, 1, 10_001)[:, None]
    x, _ = tree.generate(u)
    assert np.all(np.diff(x[:, 0]) >= 0)
    cdf = np.concatenate([[0], np.cumsum(g) / g.sum()])
    expected = np.interp(u[:-1, 0], cdf, np.linspace(0, 1, 1001))
    np.testing.assert_allclose(x[:-1, 0], expected, atol=1e-9)


def test_anisotropic_shapes_waste_no_levels():
    t = ProbabilityTree.from_grid(np.ones((512, 512, 2)) + np.arange(2))
    assert t.depth == 9 + 9 + 1
    t = ProbabilityTree.from_grid(np.arange(1000.0).reshape(1, 1, 1000) + 1)
    assert t.depth == 10
    x = t.sample(1000, seed=1)
    assert np.all(x[:, :2] >= 0) and np.all(x[:, :2] < 1)
