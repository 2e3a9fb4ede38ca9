"""A zero-mass half is never reached, not even one ulp away: uniforms on every stored threshold.

The build folds the paper's renormalisation into thresholds T = lo + (hi - lo) * p0 and gives a
node whose upper (lower) half has no mass the exact endpoint T = hi (T = lo). Computed instead,
lo + (hi - lo) * 1 can round one ulp below hi, and u = T then descends into the empty half: a
sample in a zero-valued voxel with pdf 0. Such a u is as likely as any other, but random u never
hits it, so these tests feed u = T, nextafter(T, 0) and nextafter(T, 1) on the node's axis for
every internal node T of the tree, with the other coordinates drawn inside the box of uniforms
that reaches the node (so the sample really meets that threshold). Every sample must land in a
voxel with mass, with pdf > 0 and pdf == tree.density(x); in 1-D the voxel must also be the one
the inverse CDF of the grid gives (computed here from the grid, independently of the tree).

The same for the restricted (slice) trees of ``unify`` and for the smoothed orders 1 and 2
(whose warp is the same descent; the offsets then move samples across voxel faces and, mirrored,
across the box's faces).

``stored_thresholds`` below is the only place this file reads the tree's internals.
"""
import contextlib

import numpy as np
import pytest

hyp = pytest.importorskip("hypothesis")
from hypothesis import example, given, settings, strategies as st  # noqa: E402

from ptree_addon.core import ProbabilityTree, build, heap, smooth  # noqa: E402
from ptree_addon.core.bspline import kernel_cdf  # noqa: E402
from ptree_addon.core.voxel_box import fold  # noqa: E402

ONE_BELOW = float(np.nextafter(1.0, 0.0))
# a threshold-fed sample in a leaf above a band start once drew "divide by zero" from the
# descent's voxel pass (which that sample's leaf-table pass then overwrites): none may
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")


def stored_thresholds(tree, fixed=None, plane=None):
    """Every internal node of ``tree`` (or, with ``fixed`` as for ``unify``, of its restricted
    tree on that plane; or with ``plane`` {axis: voxel index}, of that plane's restricted tree):
    (axis (M,), threshold T (M,), lo (M, k), hi (M, k)), where [lo, hi) is
    the box of uniforms (all k columns; a fixed axis keeps [0, 1)) whose descent reaches the node.

    Walks the nodes top down from the root: each level splits one axis; an internal node sends
    u[axis] < T to its lower child and u[axis] >= T to the upper one (``child``, ``child + 1``);
    a leaf's threshold is NaN.
    """
    if plane is not None:
        lv, _ = tree.plane(plane)
    elif fixed is None:
        lv = tree.levels
    else:
        fixed = np.asarray(fixed, dtype=np.float64)
        j = tree.voxel_index(np.where(np.isnan(fixed), tree.bounds[:, 0], fixed)[None])[0]
        lv, _ = tree.plane({a: int(j[a]) for a in np.flatnonzero(~np.isnan(fixed))})
    k = tree.k
    nodes = np.zeros(1, dtype=np.int64)
    lo, hi = np.zeros((1, k)), np.ones((1, k))
    out = [], [], [], []
    for a in lv.axes.tolist():
        t = lv.threshold[nodes]
        inner = ~np.isnan(t)
        nodes, t, lo, hi = nodes[inner], t[inner], lo[inner], hi[inner]
        for acc, v in zip(out, (np.full(t.size, a), t, lo, hi)):
            acc.append(v)
        first = lv.child[nodes].astype(np.int64)
        nodes = np.stack([first, first + 1], 1).ravel()
        lo, hi = np.repeat(lo, 2, 0), np.repeat(hi, 2, 0)
        lo[1::2, a] = t
        hi[0::2, a] = t
        if nodes.size == 0:
            break
    if not out[0]:                           # a single voxel: no split at all
        return np.zeros(0, np.intp), np.zeros(0), np.zeros((0, k)), np.zeros((0, k))
    axis, T, lo, hi = (np.concatenate(v) for v in out)
    return axis.astype(np.intp), T, lo, hi


# -------------------------------------------------------------------------------- helpers
def threshold_uniforms(tree, rng, fixed=None, plane=None, with_axis=False):
    """(3M, k) uniforms: for each internal node, u[axis] = T, one ulp below and one above,
    the other columns uniform inside the node's box. Values outside [0, 1] are dropped.
    ``with_axis``: also the (3M,) axis and threshold of each row's node."""
    axis, T, lo, hi = stored_thresholds(tree, fixed, plane)
    if T.size == 0:
        u = np.zeros((0, tree.k))
        return (u, np.zeros(0, np.intp), np.zeros(0)) if with_axis else u
    rows = []
    for ua in (T, np.nextafter(T, 0.0), np.nextafter(T, 1.0)):
        u = lo + (hi - lo) * rng.random(lo.shape)
        u[np.arange(T.size), axis] = ua
        rows.append(u)
    u = np.concatenate(rows)
    keep = np.all((u >= 0.0) & (u <= 1.0), axis=1)
    if with_axis:
        return u[keep], np.tile(axis, 3)[keep], np.tile(T, 3)[keep]
    return u[keep]


def check_in_mass(tree, grid, x, pdf, u, what=""):
    """Every sample in a voxel with mass, pdf > 0, pdf == density(x)."""
    assert np.all(np.isfinite(x)) and np.all(x >= tree.bounds[:, 0]) and \
        np.all(x < tree.bounds[:, 1]), what
    j = tree.voxel_index(x)
    bad = np.flatnonzero((grid[tuple(j.T)] == 0) | ~(pdf > 0))
    assert bad.size == 0, (f"{what}: u = {u[bad[0]].tolist()!r} -> voxel {j[bad[0]].tolist()}, "
                           f"value {float(grid[tuple(j[bad[0]])])!r}, pdf {float(pdf[bad[0]])!r}; "
                           f"grid {grid.tolist()!r}")
    np.testing.assert_array_equal(pdf, tree.density(x), err_msg=what)


def check_in_leaf_mass(tree, grid, x, pdf, u, what=""):
    """An adaptive tree's samples: inside the box, in a leaf with mass (pdf > 0; its voxel's
    grid value may be 0), pdf == density(x)."""
    assert np.all(np.isfinite(x)) and np.all(x >= tree.bounds[:, 0]) and \
        np.all(x < tree.bounds[:, 1]), what
    bad = np.flatnonzero(~(pdf > 0))
    assert bad.size == 0, (f"{what}: u = {u[bad[0]].tolist()!r} -> x {x[bad[0]].tolist()!r}, "
                           f"pdf {float(pdf[bad[0]])!r}; grid {grid.tolist()!r}")
    np.testing.assert_array_equal(pdf, tree.density(x), err_msg=what)


def check_inverse_cdf(tree, grid, x, u):
    """1-D: the voxel j of each sample has cdf[j] <= u <= cdf[j+1], to rounding (the grid's own
    cumulative sum: an independent inverse CDF)."""
    cdf = np.concatenate([[0.0], np.cumsum(grid, dtype=np.float64)])
    cdf /= cdf[-1]
    j = tree.voxel_index(x)[:, 0]
    ua = np.minimum(u[:, 0], ONE_BELOW)
    slack = 1e-12
    bad = np.flatnonzero((cdf[j] > ua + slack) | (ua > cdf[j + 1] + slack))
    assert bad.size == 0, (f"u = {ua[bad[0]]!r} gave voxel {int(j[bad[0]])} "
                           f"([{cdf[j[bad[0]]]!r}, {cdf[j[bad[0]] + 1]!r}] of the CDF); "
                           f"grid {grid.tolist()!r}")


# The heap's layout: its dense top is ``heap.BAND0`` = 16 levels, deeper than any grid these
# tests draw, so by default they meet neither the band remaps, nor the negative indices of
# leaves captured above a band start, nor the last band's final tables. "banded" cuts the same
# trees into bands of 2 levels below a dense top of 2 (a depth-7 tree crosses three remaps) and
# reads the grid in chunks of 2^3 voxels (``build.CHUNK_BITS``): ``band_starts`` and the build
# read these at call time, so every tree, plane tree and table made inside ``layout`` has them.
LAYOUTS = ("default", "banded")


@contextlib.contextmanager
def layout(name):
    with pytest.MonkeyPatch.context() as mp:
        if name == "banded":
            mp.setattr(heap, "BAND0", 2)
            mp.setattr(heap, "BAND", 2)
            mp.setattr(build, "CHUNK_BITS", 3)
        yield


def check_layout(lv, name):
    """The layout took: a banded tree deeper than its dense top has a band start at level 2
    and one every 2 levels after it (so a test cannot pass on dense trees only)."""
    if name == "banded" and lv.depth > 2:
        starts = lv.starts.tolist()
        assert len(starts) >= 2 and starts[1] <= 2 and np.all(np.diff(starts[1:]) == 2), starts


# ----------------------------------------------------------------------------- strategies
# Non-zero values: small integers (their sums give the ties and exact fractions where rounding
# bites) and floats over twelve decades.
nonzero = st.one_of(st.integers(1, 9).map(float), st.floats(1e-6, 1e6))
# Runs: zeros, one value repeated (an aligned cell of equal voxels is a leaf above the voxels:
# in a banded tree, the last band's final tables), or values varied along the run.
ZERO, EQUAL, VARIED = 0, 1, 2
runs = st.lists(st.tuples(st.sampled_from([ZERO, ZERO, EQUAL, VARIED, VARIED]),
                          st.integers(1, 8), nonzero), min_size=1, max_size=16)


def grid_of(spec, size=None):
    """A flat grid of zero runs and non-zero runs (one value, or values varied along the run)."""
    out = []
    for kind, length, v in spec:
        out += ([0.0] * length if kind == ZERO else [v] * length if kind == EQUAL
                else [v * (1.0 + 0.37 * i) for i in range(length)])
    g = np.array(out)
    if size is not None:
        g = np.resize(g, size)
    if not g.any():
        g[len(g) // 2] = 1.0
    return g


@st.composite
def grids(draw, k):
    spec = draw(runs)
    if k == 1:
        return grid_of(spec)
    shape = tuple(draw(st.lists(st.integers(1, 6 if k == 2 else 4), min_size=k, max_size=k)))
    return grid_of(spec, int(np.prod(shape))).reshape(shape)


# ---------------------------------------------------------------------------------- tests
# Grids where lo + (hi - lo) * 1 rounds one ulp below hi (found by search with the exact
# endpoints removed): e.g. [0, 1, 5, 0, 1], node {2, 3} has [lo, hi) = [1/7, 6/7), 1/7 + (6/7 -
# 1/7) rounds below 6/7, and u = that value would draw voxel 3 (value 0).
REGRESSION = ([0.0, 1.0, 5.0, 0.0, 1.0], [1.0, 3.0, 5.0, 0.0, 1.0],
              [1.0, 0.0, 9.0, 0.0, 3.0, 0.0], [4.0, 0.0, 5.0, 0.0, 3.0, 8.0, 0.0],
              [0.0, 5.0, 9.0, 0.0, 1.0, 0.0, 9.0, 9.0])


@settings(max_examples=300, deadline=None)
@given(grid=grids(1), seed=st.integers(0, 2**32 - 1), lay=st.sampled_from(LAYOUTS))
@example(grid=np.array(REGRESSION[0]), seed=0, lay="default")
@example(grid=np.array(REGRESSION[1]), seed=0, lay="default")
@example(grid=np.array(REGRESSION[2]), seed=0, lay="default")
@example(grid=np.array(REGRESSION[3]), seed=0, lay="default")
@example(grid=np.array(REGRESSION[4]), seed=0, lay="default")
@example(grid=np.array(REGRESSION[0] * 20), seed=0, lay="banded")
def test_1d_thresholds_never_reach_zero_mass(grid, seed, lay):
    with layout(lay):
        tree = ProbabilityTree.from_grid(grid)
        check_layout(tree.levels, lay)
        u = threshold_uniforms(tree, np.random.default_rng(seed))
        # in 1-D the stored thresholds are the u values themselves
        x, pdf = tree.generate(u)
        check_in_mass(tree, grid, x, pdf, u, "1-D")
        check_inverse_cdf(tree, grid, x, u)


def test_1d_thresholds_on_3000_seeded_grids():
    """The rounding is rare (a few grids in a thousand), so besides hypothesis's few hundred
    examples, a fixed sweep of 3000 grids of 2..64 voxels with runs of zeros."""
    rng = np.random.default_rng(17)
    for i in range(3000):
        n = int(rng.integers(2, 65))
        g = rng.random(n) if i % 2 else rng.integers(1, 10, n).astype(np.float64)
        g[rng.random(n) < rng.uniform(0.2, 0.7)] = 0.0
        if not g.any():
            g[n // 2] = 1.0
        tree = ProbabilityTree.from_grid(g)
        u = threshold_uniforms(tree, rng)
        x, pdf = tree.generate(u)
        check_in_mass(tree, g, x, pdf, u, f"grid {i}")
        check_inverse_cdf(tree, g, x, u)


# The same rounding in 2-D (found by the same search): a node of axis 0 and, on the plane x0 = 0,
# a node of the restricted tree.
REGRESSION_2D = [[0.0, 5.0], [3.0, 7.0], [4.0, 5.0], [0.0, 6.0], [0.0, 3.0]]
REGRESSION_SLICE = [[2.0, 0.0, 7.0, 0.0, 1.0], [8.0, 0.0, 5.0, 5.0, 3.0], [5.0, 0.0, 0.0, 1.0, 5.0]]


@settings(max_examples=200, deadline=None)
@given(grid=st.sampled_from([2, 3]).flatmap(grids), seed=st.integers(0, 2**32 - 1),
       lay=st.sampled_from(LAYOUTS), tol=st.sampled_from([0.0, 0.05]))
@example(grid=np.array(REGRESSION_2D), seed=0, lay="default", tol=0.0)
@example(grid=np.array(REGRESSION_2D * 3), seed=0, lay="banded", tol=0.05)
@example(grid=np.array([[0.0] * 4, [1.0] * 4]), seed=0, lay="banded", tol=0.0)   # warned
def test_kd_thresholds_never_reach_zero_mass(grid, seed, lay, tol):
    """With ``tolerance`` > 0 the adaptive tree's collapsed leaves (placed by the descent's
    leaf table, ``_large_leaves``) are the mean of their cell, which may hold zero voxels: a
    sample may then land in a voxel whose grid value is 0, and that is right. What holds is
    that it lands in a leaf with mass: pdf > 0 and pdf == density(x), the tree's own
    approximation there (the density's lookup is a walk of its own, not the descent)."""
    with layout(lay):
        tree = ProbabilityTree.from_grid(grid, tolerance=tol)
        check_layout(tree.levels, lay)
        u = threshold_uniforms(tree, np.random.default_rng(seed))
        x, pdf = tree.generate(u)
        if tol == 0:
            check_in_mass(tree, grid, x, pdf, u, f"{grid.ndim}-D")
        else:
            check_in_leaf_mass(tree, grid, x, pdf, u, f"{grid.ndim}-D, tolerance {tol}")


@settings(max_examples=150, deadline=None)
@given(grid=st.sampled_from([2, 3]).flatmap(grids), seed=st.integers(0, 2**32 - 1),
       axis_pick=st.integers(0, 2), layer_pick=st.integers(0, 5),
       frac=st.one_of(st.just(0.0), st.floats(0.0, 0.999)), lay=st.sampled_from(LAYOUTS))
@example(grid=np.array(REGRESSION_SLICE), seed=0, axis_pick=0, layer_pick=0, frac=0.0,
         lay="default")
def test_slice_tree_thresholds_never_reach_zero_mass(grid, seed, axis_pick, layer_pick, frac,
                                                     lay):
    """The restricted tree of a plane has its own thresholds, rebuilt from the plane's masses.
    The plane is anywhere in a layer with mass, its lower boundary included (frac = 0)."""
    with layout(lay):
        _slice_tree_thresholds(grid, seed, axis_pick, layer_pick, frac, lay)


def _slice_tree_thresholds(grid, seed, axis_pick, layer_pick, frac, lay):
    tree = ProbabilityTree.from_grid(grid)
    k = grid.ndim
    axis = axis_pick % k
    layers = np.flatnonzero(np.moveaxis(grid, axis, 0).reshape(grid.shape[axis], -1).any(1))
    layer = int(layers[layer_pick % layers.size])
    fixed = np.full(k, np.nan)
    fixed[axis] = (layer + frac) / grid.shape[axis]
    # (layer + 0) / n can round one ulp below the layer's lower face, into the layer beneath
    # (which may be empty): step up to the first coordinate the tree puts in the layer
    while tree.voxel_index(np.where(np.isnan(fixed), 0.0, fixed)[None])[0, axis] < layer:
        fixed[axis] = np.nextafter(fixed[axis], np.inf)
    rng = np.random.default_rng(seed)
    u = threshold_uniforms(tree, rng, fixed)
    if u.shape[0] == 0:                      # a one-voxel plane: nothing to split
        u = rng.random((4, k))
    x, pdf = tree.unify(u, fixed)
    check_layout(tree.plane({axis: layer})[0], lay)
    assert np.all(x[:, axis] == fixed[axis])
    check_in_mass(tree, grid, x, pdf, u, f"slice axis {axis} = {fixed[axis]!r}")


def _inverse_cdf_by_bisection(c, order):
    """t with kernel_cdf(t, order) = c by bisection: an inverse independent of the sampler's.
    On the lower tail mass min(c, 1 - c), by the kernel's symmetry: near c = 1 the CDF itself
    rounds to 1 and could not tell the last 1e-16 of mass apart (the inverse is steep there)."""
    m = np.minimum(c, 1.0 - c)
    lo = np.full(c.shape, -0.5 * (order + 1))
    hi = np.zeros(c.shape)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        below = kernel_cdf(mid, order) < m
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    t = 0.5 * (lo + hi)
    return np.where(c < 0.5, t, -t)


def expected_spread(tree, z, order):
    """Order-0 samples z through the kernel's inverse CDF of their in-voxel position, about
    their voxel's centre, mirrored at the faces (smooth.spread, written out again)."""
    x = z.copy()
    for a in range(tree.k):
        low, high = tree.bounds[a]
        w = (high - low) / tree.shape[a]
        s = (z[:, a] - low) / w
        j = np.clip(np.floor(s), 0, tree.shape[a] - 1)
        # y in [0, 1): a point whose division rounds onto its voxel's upper face stays inside
        t = _inverse_cdf_by_bisection(np.clip(s - j, 0.0, 1.0 - 2.0 ** -53), order)
        xa = low + (j + 0.5 + t) * w
        xa = np.where(xa < low, 2 * low - xa, xa)
        x[:, a] = np.where(xa > high, 2 * high - xa, xa)
    return x


@settings(max_examples=150, deadline=None)
@given(grid=st.sampled_from([1, 1, 2, 3]).flatmap(grids), seed=st.integers(0, 2**32 - 1),
       order=st.sampled_from([1, 2]), lay=st.sampled_from(LAYOUTS))
@example(grid=np.array(REGRESSION[0]), seed=0, order=1, lay="default")
@example(grid=np.array(REGRESSION_2D), seed=0, order=2, lay="default")
def test_smoothed_orders_from_thresholds(grid, seed, order, lay):
    """Orders 1, 2: u on the thresholds. The warped point (order 0, the same descent) is in a
    voxel with mass; spread by the kernel it has pdf > 0 equal to density(x, order) and sits
    where the kernel's inverse CDF of its in-voxel position puts it.

    Thresholds put warped points on voxel faces, i.e. at in-voxel position 0 or just below 1:
    the ends of the kernel's support, where the sample's own voxel has weight 0 unless the
    spread stays strictly inside (test_smoothed_offsets_at_their_ends)."""
    with layout(lay):
        _smoothed_orders(grid, seed, order, lay)


def _smoothed_orders(grid, seed, order, lay):
    tree = ProbabilityTree.from_grid(grid)
    check_layout(tree.levels, lay)
    rng = np.random.default_rng(seed)
    k = grid.ndim
    warp = threshold_uniforms(tree, rng)
    if warp.shape[0] == 0:
        warp = rng.random((4, k))
    z, pdf0 = tree.generate(warp)
    check_in_mass(tree, grid, z, pdf0, warp, "warp")
    x, pdf = tree.generate(warp, order=order)
    assert np.all(x >= tree.bounds[:, 0]) and np.all(x < tree.bounds[:, 1])
    bad = np.flatnonzero(~(pdf > 0))
    assert bad.size == 0, (f"order {order}: u {warp[bad[0]].tolist()!r} -> x "
                           f"{x[bad[0]].tolist()!r}, pdf {float(pdf[bad[0]])!r}; grid "
                           f"{grid.tolist()!r}")
    np.testing.assert_array_equal(pdf, tree.density(x, order=order))
    np.testing.assert_allclose(x, expected_spread(tree, z, order), rtol=0, atol=1e-9)


@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_offsets_at_their_ends(order):
    # Found by this file (then for offsets): the sampler returned pdf 0 here until the spread
    # was kept strictly inside the kernel's support (core/smooth.py spread).
    # voxels 0, 1 empty: u = 0 puts the warped sample at x = 1/2, the lower edge of voxel 2
    # (in-voxel position 0): the kernel's inverse CDF sends it to the lower end of voxel 2's support, 3/8
    # (order 1, the centre of voxel 1) or 1/4 (order 2, voxel 1's lower edge), where no kernel
    # of voxel 2 or 3 reaches but by the margin.
    tree = ProbabilityTree.from_grid([0.0, 0.0, 1.0, 1.0])
    for u in (0.0, float(np.nextafter(1.0, 0.0)), 1.0):
        x, pdf = tree.generate([[u]], order=order)
        assert pdf[0] > 0, f"u = {u!r}: x = {x[0, 0]!r}, pdf = {pdf[0]!r}"


# ------------------------------------------------------------- deep trees, default layout
def runs_grid(rng, n):
    """n voxels (flat) of runs of zeros, of one repeated value (leaves above the voxels where a
    run covers an aligned cell) and of noise with zeros in it, log-uniform lengths 1 .. 4096."""
    g = np.empty(n)
    p = 0
    while p < n:
        length = min(n - p, int(2 ** rng.uniform(0, 12)))
        kind = int(rng.integers(3))
        if kind == 0:
            g[p:p + length] = 0.0
        elif kind == 1:
            g[p:p + length] = float(rng.integers(1, 10))
        else:
            g[p:p + length] = rng.random(length) * (rng.random(length) > 0.3)
        p += length
    return g


def check_deep_layout(lv):
    """The default layout (dense top of 16 levels, bands of 8) past its dense top: a band
    remap holding negative indices (leaves captured above the band start), leaves with mass
    above it, and final tables in the last band (leaves with mass above its last level)."""
    assert lv.depth > 16 and len(lv.starts) >= 2, lv.starts
    assert (lv.remap[1] < 0).any()
    assert (lv.leaf_level[2:] < lv.starts[1]).any()
    assert lv.fin_off is not None and (lv.fin_off >= 0).any()


def test_1d_thresholds_on_a_deep_tree():
    """2^17 voxels: 17 levels, one band below the dense top; every threshold, one ulp either
    side too, against the grid's own inverse CDF."""
    rng = np.random.default_rng(2017)
    g = runs_grid(rng, 1 << 17)
    tree = ProbabilityTree.from_grid(g)
    check_deep_layout(tree.levels)
    u = threshold_uniforms(tree, rng)
    assert u.shape[0] > 10_000
    x, pdf = tree.generate(u)
    check_in_mass(tree, g, x, pdf, u, "2^17 voxels")
    check_inverse_cdf(tree, g, x, u)


@pytest.mark.parametrize("tol", [0.0, 0.05])
def test_3d_thresholds_on_a_deep_tree(tol):
    """64 x 64 x 48 voxels (18 levels) with runs of zeros, an empty block and a constant one;
    exact and adaptive (whose collapsed leaves may hold zero voxels: see the k-D test)."""
    rng = np.random.default_rng(2018)
    g = runs_grid(rng, 64 * 64 * 48).reshape(64, 64, 48)
    g[:32, :32, :16] = 0.0
    g[32:, 32:, 32:] = 2.5
    tree = ProbabilityTree.from_grid(g, tolerance=tol)
    if tol == 0:
        check_deep_layout(tree.levels)
    else:
        assert len(tree.levels.starts) >= 2 and tree.error <= tol
    u = threshold_uniforms(tree, rng)
    x, pdf = tree.generate(u)
    if tol == 0:
        check_in_mass(tree, g, x, pdf, u, "64x64x48")
    else:
        check_in_leaf_mass(tree, g, x, pdf, u, f"64x64x48, tolerance {tol}")
        # why the weaker check: collapsed leaves do hold zero voxels, and samples land in them
        assert (g[tuple(tree.voxel_index(x).T)] == 0).any()


# ---------------------------------------------------------- smoothed slices and slabs
def _ulps(v, steps):
    """v moved by ``steps`` ulps (towards +inf when positive)."""
    v = v.copy()
    for _ in range(abs(steps)):
        v = np.nextafter(v, np.inf if steps > 0 else -np.inf)
    return v


def _picked_layer(grid, axis_pick, layer_pick):
    """(axis, layer): the axis ``axis_pick`` names and, of that axis's layers holding mass, the
    one ``layer_pick`` names (hypothesis draws both as plain integers)."""
    axis = axis_pick % grid.ndim
    layers = np.flatnonzero(np.moveaxis(grid, axis, 0).reshape(grid.shape[axis], -1).any(1))
    return axis, int(layers[layer_pick % layers.size])


@settings(max_examples=120, deadline=None)
@given(grid=st.sampled_from([2, 3]).flatmap(grids), seed=st.integers(0, 2**32 - 1),
       order=st.sampled_from([1, 2]), axis_pick=st.integers(0, 2), layer_pick=st.integers(0, 5),
       frac=st.one_of(st.sampled_from([0.0, 0.5]), st.floats(0.0, 0.999)),
       lay=st.sampled_from(LAYOUTS))
@example(grid=np.array(REGRESSION_SLICE), seed=0, order=1, axis_pick=0, layer_pick=0, frac=0.0,
         lay="default")
def test_smoothed_slice_thresholds(grid, seed, order, axis_pick, layer_pick, frac, lay):
    """``unify(order=1, 2)``: the first free uniform picks one of the neighbouring layers (by
    its kernel weight times plane mass, inverse CDF over them) and is rescaled within the
    picked layer's share, then all free uniforms descend that layer's restricted tree. So for
    every layer and every internal node of its restricted tree, u is that node's threshold
    (the other free columns inside the node's box), the first free column mapped back through
    the layer's share, start + T * width, and 2 ulps either side of that (the rescaled value
    need not hit T exactly, but must fall on both sides of it). Every sample: on the plane,
    in the box, pdf > 0 and pdf == density(x, order)."""
    with layout(lay):
        _smoothed_slice(grid, seed, order, axis_pick, layer_pick, frac, lay)


def _smoothed_slice(grid, seed, order, axis_pick, layer_pick, frac, lay):
    tree = ProbabilityTree.from_grid(grid)
    k = grid.ndim
    axis, layer = _picked_layer(grid, axis_pick, layer_pick)
    fixed = np.full(k, np.nan)
    fixed[axis] = (layer + frac) / grid.shape[axis]
    a0 = [a for a in range(k) if a != axis][0]            # the first free axis
    mixture = [(idx, w * tree.plane(idx)[1])
               for idx, w in smooth.layer_mixture(tree, {axis: fixed[axis]}, order)]
    mixture = [(idx, m) for idx, m in mixture if m > 0]
    probs = np.array([m for _, m in mixture])
    cdf = np.cumsum(probs)
    cdf /= cdf[-1]
    cdf[-1] = 1.0
    rng = np.random.default_rng(seed)
    us, meant = [], []
    for i, (idx, _) in enumerate(mixture):
        check_layout(tree.plane(idx)[0], lay)
        start = cdf[i - 1] if i else 0.0
        width = cdf[i] - start
        ul, ax, T = threshold_uniforms(tree, rng, plane=idx, with_axis=True)
        v = start + ul[:, a0] * width
        # a share narrower than 2^-30 (a layer whose kernel weight is ~0: a plane just off a
        # layer's centre) holds too few doubles to fall on both sides of every T; it may even
        # be empty in floating point (start + width rounds to start): no u picks it at all
        resolved = width > 2.0 ** -30
        for steps in (-2, -1, 0, 1, 2):
            u = ul.copy()
            u[:, a0] = np.clip(_ulps(v, steps), 0.0, 1.0)
            us.append(u)
            meant.append((np.full(T.size, i), np.where((ax == a0) & resolved, T, np.nan)))
    u = np.concatenate(us + [rng.random((4, k))])
    x, pdf = tree.unify(u, fixed, order=order)
    what = f"order {order}, axis {axis} = {fixed[axis]!r}"
    assert np.all(x[:, axis] == fixed[axis]), what
    assert np.all(x >= tree.bounds[:, 0]) and np.all(x < tree.bounds[:, 1]), what
    bad = np.flatnonzero(~(pdf > 0))
    assert bad.size == 0, (f"{what}: u {u[bad[0]].tolist()!r} -> x {x[bad[0]].tolist()!r}, "
                           f"pdf {float(pdf[bad[0]])!r}; grid {grid.tolist()!r}")
    np.testing.assert_array_equal(pdf, tree.density(x, order=order), err_msg=what)
    # the rescaled first uniform fell on both sides of each of its layer's thresholds
    if meant:
        layer_of = np.concatenate([m[0] for m in meant])
        T = np.concatenate([m[1] for m in meant])
        pick, rest = smooth.split_uniform(u[:T.size, a0], probs)
        sel = (T > 0) & (T < 1)
        key = np.unique(np.stack([layer_of[sel], T[sel]], 1), axis=0, return_inverse=True)[1]
        key = key.reshape(-1)
        mine = pick[sel] == layer_of[sel]
        below = np.bincount(key, weights=mine & (rest[sel] < T[sel]))
        above = np.bincount(key, weights=mine & (rest[sel] >= T[sel]))
        assert np.all(below > 0) and np.all(above > 0), what


@settings(max_examples=120, deadline=None)
@given(grid=st.sampled_from([2, 3]).flatmap(grids), seed=st.integers(0, 2**32 - 1),
       order=st.sampled_from([0, 1, 2]), axis_pick=st.integers(0, 2),
       layer_pick=st.integers(0, 5), span=st.integers(1, 2), lay=st.sampled_from(LAYOUTS))
@example(grid=np.array(REGRESSION_SLICE), seed=0, order=0, axis_pick=0, layer_pick=0, span=1,
         lay="default")
# the slab [0.6, 0.8] holds a sliver [0.6, 3 * 0.2) of layer 2, whose coordinate rounded onto
# layer 3 (empty where layer 2's plane tree put the sample): fixed in core/layers.py
@example(grid=np.array([[0.0] * 5, [0.0] * 5, [0.0, 0.0, 0.0, 1.0, 1.37],
                        [1.74, 0.0, 0.0, 0.0, 0.0], [0.0] * 5]),
         seed=0, order=0, axis_pick=0, layer_pick=1, span=1, lay="default")
def test_slab_thresholds(grid, seed, order, axis_pick, layer_pick, span, lay):
    """``slab``: u[:, 0] picks the layer (by its mass inside the slab) and the coordinate on
    the axis, u[:, 1:] descend the picked layer's restricted tree directly. So for every layer
    the slab weighs (computed here from the marginals and the kernel's CDF), u[:, 0] is the
    middle of that layer's share and u[:, 1:] the thresholds of its restricted tree. Every
    sample: in the slab, pdf > 0 and pdf == density(x, order); order 0 also in a voxel with
    mass, in the layer meant."""
    with layout(lay):
        _slab(grid, seed, order, axis_pick, layer_pick, span, lay)


def _slab(grid, seed, order, axis_pick, layer_pick, span, lay):
    tree = ProbabilityTree.from_grid(grid)
    k = grid.ndim
    if k < 2:
        return
    axis, j0 = _picked_layer(grid, axis_pick, layer_pick)
    n = grid.shape[axis]
    lo, hi = j0 / n, min(n, j0 + span) / n
    free = [a for a in range(k) if a != axis]
    w = 1.0 / n

    def plane_mass(j):
        c = np.full(k, np.nan)
        c[axis] = (int(fold(j, n)) + 0.5) * w            # the layer's centre: its plane
        return tree.marginal(c)

    if order == 0:
        Ls = np.arange(n)
        # in index units, exactly: (L + 1) * w against hi = (j0 + span) / n would give a layer
        # just past the slab an overlap of one rounding error (5 * (1/6) < 5/6 by an ulp), and
        # expect glyphs in it (hypothesis found that case)
        j1 = min(n, j0 + span)
        overlap = np.maximum(0, np.minimum(Ls + 1, j1) - np.maximum(Ls, j0)) * w
        mass = np.array([plane_mass(j) for j in Ls]) * overlap
    else:
        reach = 0.5 * (order + 1)
        s_lo, s_hi = lo / w - 0.5, hi / w - 0.5
        Ls = np.arange(int(np.floor(s_lo - reach)), int(np.ceil(s_hi + reach)) + 1)
        mass = np.array([plane_mass(j) for j in Ls]) * w * (
            kernel_cdf(s_hi - Ls, order) - kernel_cdf(s_lo - Ls, order))
    cdf = np.cumsum(mass) / mass.sum()
    rng = np.random.default_rng(seed)
    us, meant = [], []
    for i in np.flatnonzero(mass > 0):
        plane = {axis: int(fold(Ls[i], n))}
        check_layout(tree.plane(plane)[0], lay)
        ul = threshold_uniforms(tree, rng, plane=plane)
        u = np.empty((ul.shape[0], k))
        u[:, 0] = 0.5 * ((cdf[i - 1] if i else 0.0) + cdf[i])
        u[:, 1:] = ul[:, free]
        us.append(u)
        meant.append(np.full(u.shape[0], Ls[i]))
    u = np.concatenate(us)
    meant = np.concatenate(meant)
    x, joint, total = tree.slab(u, axis, lo, hi, order=order)
    what = f"order {order}, slab [{lo!r}, {hi!r}] of axis {axis}"
    assert total == pytest.approx(mass.sum(), rel=1e-9), what
    assert np.all(x[:, axis] >= lo) and np.all(x[:, axis] <= hi), what
    if order == 0:
        check_in_mass(tree, grid, x, joint, u, what)
        np.testing.assert_array_equal(tree.voxel_index(x)[:, axis], meant, err_msg=what)
        return
    assert np.all(x >= tree.bounds[:, 0]) and np.all(x < tree.bounds[:, 1]), what
    bad = np.flatnonzero(~(joint > 0))
    assert bad.size == 0, (f"{what}: u {u[bad[0]].tolist()!r} -> x {x[bad[0]].tolist()!r}, "
                           f"pdf {float(joint[bad[0]])!r}; grid {grid.tolist()!r}")
    np.testing.assert_array_equal(joint, tree.density(x, order=order), err_msg=what)
    inside = (meant >= 0) & (meant < n)                  # a layer of the grid, not an image:
    dist = np.abs(x[inside, axis] - (meant[inside] + 0.5) * w)   # within its kernel's reach
    assert np.all(dist <= 0.5 * (order + 1) * w * (1 + 1e-12)), what
