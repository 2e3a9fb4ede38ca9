"""``ProbabilityTree.slab`` at order 0: bit for bit the algorithm it replaces, and the right law.

``old_pipeline_slab`` is the order-0 branch of ``ptree_addon/sampling/pipeline.py`` ``_slice()`` as it was
at commit bf356ef (the "slab:" part after ``if order:``), copied verbatim but for its arguments:
it ran on the pipeline's trees, whose box is the grid's index space [0, n] per axis, with lo and
hi already clipped to [0, n]. The core's version must give the same bits on such trees.
"""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError
from ptree_addon.core.errors import EmptySlabError
from ptree_addon.core.patterns import jitter_points, random_points, sobol_points

from .stats import assert_chi_square


def old_pipeline_slab(tree, u, a, lo, hi):
    """pipeline._slice order 0 (bf356ef): returns x, joint and the slab's mass ``total``."""
    n = u.shape[0]
    na = tree.shape[a]
    fixed = np.full(tree.k, np.nan)
    # slab: the tree's density is constant along the axis within a voxel layer, so the layer's
    # mass inside the slab is its marginal times the overlap; draw layers, then unify per layer
    layers = np.arange(int(np.floor(lo)), int(np.ceil(hi)))
    overlap = np.minimum(layers + 1.0, hi) - np.maximum(layers.astype(float), lo)
    marg = np.empty(layers.size)
    for i, j in enumerate(layers):
        fixed[a] = j + 0.5
        marg[i] = tree.marginal(fixed)
    mass = marg * overlap
    total = mass.sum()
    if not total > 0:
        raise PTreeError("holds no importance")
    # the first uniform picks the layer and the position inside it (inverse CDF, stratified)
    cdf = np.cumsum(mass) / total
    li = np.minimum(np.searchsorted(cdf, u[:, 0], side="right"), layers.size - 1)
    start = np.where(li > 0, cdf[li - 1], 0.0)
    frac = np.clip((u[:, 0] - start) / np.maximum(cdf[li] - start, 1e-300), 0.0, 1.0)
    layer_lo = np.maximum(layers[li].astype(float), lo)
    coord = layer_lo + frac * overlap[li]
    x = np.empty((n, tree.k))
    joint = np.empty(n)
    for i in np.unique(li):
        rows = np.nonzero(li == i)[0]
        if marg[i] <= 0:
            continue
        fixed[a] = layers[i] + 0.5
        xi, ji = tree.unify(u[rows, 1:], fixed)
        x[rows] = xi
        joint[rows] = ji
    x[:, a] = np.minimum(coord, np.nextafter(float(na), 0.0))
    return x, joint, total


def index_tree(g, tolerance=0.0):
    return ProbabilityTree.from_grid(g, bounds=[[0.0, float(n)] for n in g.shape],
                                     tolerance=tolerance)


def grid(shape, seed, zero_layers=()):
    rng = np.random.default_rng(seed)
    g = rng.random(shape) ** 3
    g[rng.random(shape) < 0.3] = 0.0
    for a, j in zero_layers:
        idx = [slice(None)] * len(shape)
        idx[a] = j
        g[tuple(idx)] = 0.0
    g.reshape(-1)[-1] = 1.0
    return g


CASES = [
    # shape, seed, zero layers, axis, lo, hi, tolerance
    ((6, 5, 10), 1, (), 2, 2.55, 6.05, 0.0),          # partial end layers
    ((6, 5, 10), 1, (), 2, 0.0, 10.0, 0.0),           # the whole axis, both faces
    ((6, 5, 10), 2, (), 0, 3.0, 5.0, 0.0),            # ends on voxel boundaries
    ((6, 5, 10), 2, (), 1, 1.2, 1.7, 0.0),            # inside one layer
    ((9, 7, 4), 3, ((0, 3), (0, 4)), 0, 1.5, 6.25, 0.0),   # empty layers inside the slab
    ((9, 7, 4), 3, ((0, 0),), 0, 0.0, 2.5, 0.0),      # an empty first layer
    ((16, 12, 8), 4, (), 1, 2.3, 9.9, 0.1),           # an adaptive tree
    ((7, 13), 5, ((1, 6),), 1, 4.4, 8.6, 0.0),        # 2-D
]


@pytest.mark.parametrize("shape, seed, zeros, axis, lo, hi, tol", CASES)
@pytest.mark.parametrize("pattern", ["sobol", "random", "jitter"])
def test_order_0_slab_is_the_old_pipeline_slab_bit_for_bit(shape, seed, zeros, axis, lo, hi, tol,
                                                           pattern):
    tree = index_tree(grid(shape, seed, zeros), tol)
    d = len(shape)
    make = {"sobol": sobol_points, "random": random_points, "jitter": jitter_points}[pattern]
    u = make(3000, d, seed=seed + 10)
    want = old_pipeline_slab(tree, u, axis, lo, hi)
    got = tree.slab(u, axis, lo, hi)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
    assert got[2] == want[2] and isinstance(got[2], float)
    np.testing.assert_array_equal(tree.slab(u, axis, lo, hi, order=0)[0], got[0])


def test_order_0_slab_samples_the_restricted_density_in_any_box():
    """Not the index box: x in the slab, joint == density(x), total the slab's exact mass, and
    the histogram (the slab's partial end layers resolved by sub-cells) follows the target."""
    g = grid((5, 6, 4), 7, ((1, 3),))
    bounds = np.array([[-1.0, 2.0], [0.5, 3.5], [10.0, 12.0]])
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    lo, hi = 0.5 + 0.23 * 3.0, 0.5 + 0.71 * 3.0          # axis 1: voxels 1.38 .. 4.26
    u = np.random.default_rng(5).random((120_000, 3))
    x, joint, total = tree.slab(u, 1, lo, hi)
    assert np.all((x[:, 1] >= lo) & (x[:, 1] <= hi))
    assert np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    np.testing.assert_array_equal(joint, tree.density(x))
    p = g / g.sum()
    sub = 8
    e1 = np.arange(6 * sub + 1) / sub                       # voxel units on axis 1
    s_lo, s_hi = 1.38, 4.26
    cover = np.clip(np.minimum(e1[1:], s_hi) - np.maximum(e1[:-1], s_lo), 0, None) * sub
    fine = np.repeat(p, sub, axis=1) * cover[None, :, None]
    assert total == pytest.approx(fine.sum() / sub, rel=1e-12)
    xv = (x - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0]) * np.array(g.shape)
    idx = np.minimum(np.floor(xv * np.array([1, sub, 1])).astype(np.int64),
                     np.array(fine.shape) - 1)
    counts = np.bincount(np.ravel_multi_index(tuple(idx.T), fine.shape), minlength=fine.size)
    assert_chi_square(counts, fine / fine.sum(), "order-0 slab")


def test_slab_errors():
    g = np.zeros((4, 6))
    g[:, :2] = 1.0
    tree = ProbabilityTree.from_grid(g)
    with pytest.raises(EmptySlabError, match="holds no mass") as info:
        tree.slab(np.full((3, 2), 0.5), 1, 0.5, 0.9)
    assert (info.value.axis, info.value.lo, info.value.hi) == (1, 0.5, 0.9)
    for order in (1, 2):                         # one error for every order
        with pytest.raises(EmptySlabError):
            tree.slab(np.full((3, 2), 0.5), 1, 0.7, 0.9, order=order)
    with pytest.raises(PTreeError, match="is empty"):
        tree.slab(np.full((3, 2), 0.5), 1, 0.6, 0.6)
    with pytest.raises(PTreeError, match="axis must be an integer"):
        tree.slab(np.full((3, 2), 0.5), 2, 0.1, 0.6)
    with pytest.raises(PTreeError, match=r"shape \(N, 2\)"):
        tree.slab(np.full((3, 3), 0.5), 1, 0.1, 0.6)
    with pytest.raises(PTreeError, match="2 or more dimensions"):
        ProbabilityTree.from_grid([1.0, 2.0]).slab(np.full((3, 1), 0.5), 0, 0.1, 0.6)


@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_slab_is_smooth_slab(order):
    """``tree.slab`` at orders 1, 2 is ``smooth.slab``."""
    from ptree_addon.core import smooth
    tree = ProbabilityTree.from_grid(grid((5, 6, 4), 9))
    u = np.random.default_rng(2).random((500, 3))
    a = tree.slab(u, 0, 0.2, 0.7, order=order)
    b = smooth.slab(tree, u, 0, 0.2, 0.7, order)
    for p, q in zip(a, b):
        np.testing.assert_array_equal(p, q)


@pytest.mark.parametrize("index_space", [False, True])
def test_order_0_slab_coordinate_stays_in_the_picked_layer(index_space):
    """The coordinate on the axis is the picked layer's start plus frac times its overlap; frac
    within an ulp of 1 (or 1: u0 = 1 is past the last rounded CDF value, and the last layer with
    mass takes it) rounded onto the next layer's lower boundary, so the sample lay in the layer
    above with the picked layer's density. Here the layer above is empty: pdf > 0 in a voxel of
    value 0. u0 at 1 and one ulp below the top of every layer's share (found by
    tests/core/test_thresholds.py)."""
    g = np.zeros((5, 4))
    g[0] = [1.0, 2.0, 0.0, 1.0]
    g[2] = [0.0, 3.0, 3.0, 0.5]
    g[3] = [7.0, 0.0, 0.0, 0.0]                # layers 1 and 4 empty
    tree = index_tree(g) if index_space else ProbabilityTree.from_grid(g)
    n = g.shape[0]
    lo, hi = (0.0, float(n)) if index_space else (0.0, 1.0)
    mass = g.sum(axis=1)
    cdf = np.cumsum(mass) / mass.sum()
    u0 = np.concatenate([[1.0, np.nextafter(1.0, 0.0)], np.nextafter(cdf[mass > 0], 0.0)])
    u = np.stack([np.repeat(u0, 50), np.tile(np.linspace(0.0, 1.0, 50), u0.size)], axis=1)
    x, joint, total = tree.slab(u, 0, lo, hi)
    layer = tree.voxel_index(x)[:, 0]
    assert np.all(mass[layer] > 0), sorted(set(layer.tolist()))
    np.testing.assert_array_equal(joint, tree.density(x))
