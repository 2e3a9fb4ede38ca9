"""The ``curve`` pattern (ptree_addon.core.curve): the Hilbert tables, an exact density and pdf,
stratified bin counts, nesting, reproducibility, slices and their fall-backs."""
import itertools
import math

import numpy as np
import pytest

from ptree_addon.sampling import convergence
from ptree_addon.core import ProbabilityTree, PTreeError, curve, patterns
from tests.volumes import centres, gaussians

from .stats import assert_chi_square, histogram


def _grid(shape, seed=0, zeros=0.3):
    rng = np.random.default_rng(seed)
    v = rng.random(shape) + 0.05
    v[rng.random(shape) < zeros] = 0.0
    return v


def _tree(values, **kw):
    return ProbabilityTree.from_grid(values, bounds=[[0, n] for n in values.shape], **kw)


# ------------------------------------------------------------------------------ the curve
@pytest.mark.parametrize("k, bits", [(1, 5), (2, 1), (2, 4), (3, 1), (3, 3)])
def test_hilbert_key_is_a_continuous_bijection(k, bits):
    n = 1 << bits
    c = np.array(list(itertools.product(range(n), repeat=k))).T
    key, _ = curve.hilbert_key(c, bits)
    assert sorted(key.tolist()) == list(range(n ** k))
    back = np.array(curve.hilbert_coords(key, bits, k))
    np.testing.assert_array_equal(back, c)
    walk = c[:, np.argsort(key)]
    # one unit step between consecutive cells: the curve is continuous
    assert (np.abs(np.diff(walk, axis=1)).sum(axis=0) == 1).all()
    if bits > 1:
        # nested: the top k bits of a key are its parent cell's key (a sub-box is one run)
        coarse, _ = curve.hilbert_key(c >> 1, bits - 1)
        np.testing.assert_array_equal(coarse, key >> k)


# ------------------------------------------------------------------------- exact density
@pytest.mark.parametrize("shape", [(9, 6, 7), (13, 5), (23,)])
def test_pdf_is_the_trees_density_and_no_point_in_zero_mass(shape):
    v = _grid(shape, seed=len(shape))
    tree = _tree(v)
    x, pdf = tree.sample(20000, seed=4, pattern="curve", return_pdf=True)
    assert x.shape == (20000, len(shape))
    np.testing.assert_array_equal(pdf, tree.density(x))
    assert (pdf > 0).all()
    j = tree.voxel_index(x)
    assert (v[tuple(j.T)] > 0).all()


def test_pdf_with_tolerance_and_order():
    v = _grid((12, 10, 9), seed=7, zeros=0.1)
    tree = _tree(v, tolerance=0.05)
    assert not tree.levels.grid_exact          # big leaves: densities from the walk
    x, pdf = tree.sample(5000, seed=1, pattern="curve", return_pdf=True)
    np.testing.assert_array_equal(pdf, tree.density(x))
    for order in (1, 2):
        x, pdf = _tree(v).sample(3000, seed=2, pattern="curve", return_pdf=True, order=order)
        np.testing.assert_allclose(pdf, _tree(v).density(x, order=order), rtol=1e-12)


def test_the_warp_samples_the_density_exactly():
    """Chi-square of the curve's warp fed with independent uniforms (``random`` rows), on half
    voxels (2^3 bins a voxel, each expecting an eighth of its voxel's mass): this tests the
    inverse CDF along the curve *and* the in-cell warp across the parts of cells that straddle
    voxel boundaries (the shape is no power of two). Independent inputs, so the ordinary
    chi-square law holds (the Sobol' prefix only makes the counts closer to their mean); every
    scrambled Sobol' point is uniform on its own, so the pattern's points have this law too."""
    v = _grid((9, 6, 7), seed=11)
    tree = _tree(v)
    table = curve.full_table(tree)
    u = patterns.random_rows(300000, curve.dims(3), seed=5)
    x, _ = curve.place(tree, table, u, range(3))
    h = histogram(x, tree.bounds, (18, 12, 14))
    p = np.repeat(np.repeat(np.repeat(v, 2, 0), 2, 1), 2, 2)
    assert_chi_square(h, p / p.sum(), "curve warp, half voxels")


# ------------------------------------------------------------------------- stratification
def test_bin_counts_stay_within_the_sequences_discrepancy():
    """Each of the box's 8^3 bins is one run of the curve (its cells nest in the dyadic bins
    whatever the grid's size), so its count is the number of the first N points of Sobol'
    dimension 0 (a (0, 1)-sequence in base 2) in one interval of length = its mass. That count
    is within 2 (log2(N) / 3 + 1) of N * mass (twice the star-discrepancy bound of van der
    Corput-type sequences, N D*_N <= log2(N) / 3 + 1), and within one point on average.
    Measured here (N = 10^3, 10^4, 31623): mean |error| 0.34, 0.59, 0.53 and max 1.8, 3.7, 2.9
    for the curve; 0.47, 0.94, 1.27 (max 7.1) for the descent with Sobol' points; 0.76, 2.5,
    4.4 (max 51) for random ones. The TV margin against Sobol' (< 0.8x) is 0.71x, 0.62x, 0.42x."""
    shape = (54, 47, 38)
    g = gaussians(centres(shape, unit=True), ((0.4, 0.55, 0.5), 0.05))
    g[g < 1e-3] = 0
    tree = _tree(g)
    masses = convergence.bin_masses(g, 8).ravel()
    for n, seed in ((1000, 1), (10000, 2), (31623, 3)):
        x = tree.sample(n, seed=seed, pattern="curve")
        counts = convergence.histogram(x, tree.bounds, 8).ravel()
        err = np.abs(counts - n * masses)
        assert err.max() <= 2 * (math.log2(n) / 3 + 1), (n, err.max())
        assert err[masses > 0].mean() <= 1.0, (n, err[masses > 0].mean())
        # and so the TV is far below the descent's with Sobol' points at the same n
        tv_curve = convergence.total_variation(counts / n, masses)
        xs = tree.sample(n, seed=seed, pattern="sobol")
        tv_sobol = convergence.total_variation(convergence.histogram(xs, tree.bounds, 8),
                                               masses)
        assert tv_curve < 0.8 * tv_sobol, (n, tv_curve, tv_sobol)


# ------------------------------------------------------------------ nested, reproducible
def test_nested_and_reproducible():
    tree = _tree(_grid((9, 6, 7), seed=3))
    big = tree.sample(4000, seed=8, pattern="curve")
    for n in (1, 5, 1000, 3999):
        np.testing.assert_array_equal(tree.sample(n, seed=8, pattern="curve"), big[:n])
    fresh = _tree(_grid((9, 6, 7), seed=3))                 # a new tree builds a new table
    np.testing.assert_array_equal(fresh.sample(4000, seed=8, pattern="curve"), big)
    assert not np.array_equal(tree.sample(50, seed=9, pattern="curve"), big[:50])
    # pinned: integer tables and Sobol' bits of our own, the same on numpy 1.26 and 2.x
    assert big[:2].tolist() == EXPECTED_CURVE


EXPECTED_CURVE = [[4.249260210534422, 3.1365755536365914, 2.979305224979248],
                  [5.282434523944252, 1.4458913690889652, 6.1744920883671774]]


def test_table_is_kept_and_counted():
    tree = _tree(_grid((9, 6, 7), seed=3))
    before = tree.nbytes
    tree.sample(10, seed=1, pattern="curve")
    assert tree.nbytes > before
    table = tree.table("curve", None)
    tree.sample(10, seed=2, pattern="curve")
    assert tree.table("curve", None) is table
    # a tree holding its tables pickles (the farm ships trees) and draws the same points
    import pickle
    tree.sample(10, seed=2, pattern="curve", fixed=[np.nan, 2.5, np.nan])
    copy = pickle.loads(pickle.dumps(tree))
    assert copy.nbytes == tree.nbytes
    np.testing.assert_array_equal(copy.sample(300, seed=4, pattern="curve"),
                                  tree.sample(300, seed=4, pattern="curve"))


def test_uniform_rows_of_curve_are_sobols():
    """Callers that warp a pattern's uniforms themselves (regions, plane slices, slabs) get
    Sobol' points for ``curve``: the curve is a warp of the tree, not a point set."""
    np.testing.assert_array_equal(patterns.points("curve", 64, 3, 5),
                                  patterns.points("sobol", 64, 3, 5))
    np.testing.assert_array_equal(patterns.rows("curve", 64, 2, 5),
                                  patterns.rows("sobol", 64, 2, 5))


# ------------------------------------------------------------------------------- slices
def test_slice_samples_the_layers_conditional():
    v = _grid((9, 6, 7), seed=5)
    tree = _tree(v)
    fixed = [np.nan, 3.25, np.nan]
    x, pdf = tree.sample(6000, seed=3, pattern="curve", fixed=fixed, return_pdf=True)
    assert (x[:, 1] == 3.25).all()
    np.testing.assert_array_equal(pdf, tree.density(x))
    # the exact conditional: the layer's densities; chi-square with independent inputs
    table = curve.plane_table(tree, {1: 3})
    u = patterns.random_rows(100000, curve.dims(2), seed=6)
    xi, _ = curve.place(tree, table, u, [0, 2], {1: 3})
    h = histogram(xi[:, [0, 2]], tree.bounds[[0, 2]], (9, 7))
    layer = v[:, 3, :]
    assert_chi_square(h, layer / layer.sum(), "curve slice")
    # and a stratified sample's counts per voxel are close to N * mass
    hs = histogram(x[:, [0, 2]], tree.bounds[[0, 2]], (9, 7))
    assert np.abs(hs - 6000 * layer / layer.sum()).max() <= 2 * (math.log2(6000) / 3 + 1)


def test_slice_fall_backs_are_sobols():
    """The paper's one-pass unify and smoothed slices have no curve: the same seed's Sobol'."""
    tree = _tree(_grid((9, 6, 7), seed=5))
    fixed = [np.nan, 3.25, np.nan]
    for kw in (dict(exact=False), dict(order=1)):
        a = tree.sample(500, seed=3, pattern="curve", fixed=fixed, return_pdf=True, **kw)
        b = tree.sample(500, seed=3, pattern="sobol", fixed=fixed, return_pdf=True, **kw)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_no_fixed_axis_is_the_whole_grid():
    tree = _tree(_grid((9, 6, 7), seed=5))
    a = tree.sample(500, seed=3, pattern="curve", fixed=[np.nan] * 3, return_pdf=True)
    b = tree.sample(500, seed=3, pattern="curve", return_pdf=True)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_slice_through_zero_mass_raises():
    v = _grid((9, 6, 7), seed=5)
    v[:, 2, :] = 0
    tree = _tree(v)
    with pytest.raises(PTreeError, match="zero mass"):
        tree.sample(10, seed=1, pattern="curve", fixed=[np.nan, 2.5, np.nan])
