"""The brick tree (``ptree_addon.core.bricks``): the dense tree's samples, to the bit, from bricks.

The key property: ``BrickTree.from_bricks(shape, read, bounds=b)`` gives the same order-0
positions and pdfs as ``ProbabilityTree.from_grid(grid, bounds=b)``, bit for bit (array_equal,
not allclose), for the same uniforms, seed and pattern; on 1D-4D grids, shapes that are no powers
of two, bricks at the faces, empty bricks never read, a single occupied brick, an offset box,
float32 and float64 grids, constant regions (leaves above the voxels: above the bricks, at a
brick's root, in a brick's kept levels, in the cells rebuilt per sample), and every brick and
leaf size; orders 1 and 2 (the B-spline reconstructions), ``density``, slices (``fixed``,
``unify``, ``marginal``) and slabs of every order too. Then the law itself (chi-square and
total variation against the grid), the cache, and every refusal.
"""
import math

import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError
from ptree_addon.core.bricks import BrickError, BrickLayout, BrickTree, BrickUnsupportedError

from .stats import assert_chi_square, total_variation


def noisy(shape, seed, zero_fraction=0.3, dtype=np.float32):
    rng = np.random.default_rng(seed)
    g = rng.random(shape) ** 2
    g[rng.random(shape) < zero_fraction] = 0.0
    g.reshape(-1)[0] = 1.0
    return np.ascontiguousarray(g, dtype=dtype)


def blocky(shape, seed, block):
    """Piecewise constant on blocks of ``block`` voxels (0-3, many zero), a few voxels of noise:
    leaves of every size above the voxels."""
    rng = np.random.default_rng(seed)
    g = rng.integers(0, 4, size=tuple(-(-n // block) for n in shape)).astype(np.float32)
    for a in range(len(shape)):
        g = np.repeat(g, block, axis=a)
    g = np.ascontiguousarray(g[tuple(slice(0, n) for n in shape)])
    speck = rng.random(shape) < 0.01
    g[speck] = rng.random(int(speck.sum()))
    g.reshape(-1)[0] = 1.0
    return g


def reader(grid, layout, log=None):
    """``read_brick`` over a numpy grid: the brick's part inside the grid (a view)."""
    def read(origin):
        if log is not None:
            log.append(origin)
        return grid[tuple(slice(o, o + e) for o, e in zip(origin, layout.extent))]
    return read


def occupied(grid, layout):
    """The origins of the bricks holding a non-zero voxel."""
    origins = layout.origins(layout.grid_positions())
    read = reader(grid, layout)
    return [tuple(o) for o in origins if read(tuple(int(v) for v in o)).any()]


def both(grid, bounds=None, brick_bits=6, leaf_bits=3, sparse=True, **kw):
    layout = BrickLayout(grid.shape, brick_bits, leaf_bits)
    occ = occupied(grid, layout) if sparse else None
    bricks = BrickTree.from_bricks(grid.shape, reader(grid, layout), occupied=occ, bounds=bounds,
                                   brick_bits=brick_bits, leaf_bits=leaf_bits, **kw)
    return ProbabilityTree.from_grid(grid, bounds=bounds), bricks


def assert_same(dense, bricks, u):
    x0, p0 = dense.generate(u)
    x1, p1 = bricks.generate(u)
    assert np.array_equal(x0, x1), f"{int(np.sum(x0 != x1))} coordinates differ"
    assert np.array_equal(p0, p1), f"{int(np.sum(p0 != p1))} pdfs differ"


def offset_bounds(k):
    return np.array([[-1.0 - 0.3 * a, 2.0 + 0.7 * a] for a in range(k)])


SHAPES = [(17,), (64,), (1,), (5, 7), (33, 20), (3, 5, 7), (13, 22, 9), (40, 1, 33),
          (16, 16, 16), (2, 3, 4, 5)]


# ------------------------------------------------------------------------------- bit identity
@pytest.mark.parametrize("shape", SHAPES)
@pytest.mark.parametrize("brick_bits,leaf_bits", [(0, 1), (1, 1), (3, 2), (6, 3), (9, 5),
                                                  (20, 24)])
def test_generate_is_the_dense_trees_to_the_bit(shape, brick_bits, leaf_bits):
    grid = noisy(shape, seed=sum(shape) + brick_bits)
    dense, bricks = both(grid, offset_bounds(len(shape)), brick_bits, leaf_bits)
    u = np.random.default_rng(brick_bits).random((20_000, len(shape)))
    u[:5] = 0.0
    u[5:10] = 1.0                                 # clamped to 1 - eps by both
    assert_same(dense, bricks, u)


@pytest.mark.parametrize("shape,block,brick_bits,leaf_bits", [
    ((64, 64, 64), 16, 9, 3),       # constant 16^3 blocks: leaves above the 2^9-voxel bricks
    ((64, 64, 64), 8, 9, 5),        # 8^3 blocks: leaves at the bricks' roots
    ((100, 37, 70), 4, 12, 3),      # faces in the middle of bricks
    ((256, 256), 32, 6, 3),
    ((96, 80, 200), 4, 12, 1),
    ((160, 200, 100), 8, 15, 5),    # 23 levels: the dense build cuts it in chunks and bands
])
def test_constant_regions_at_every_level(shape, block, brick_bits, leaf_bits):
    grid = blocky(shape, seed=block, block=block)
    grid.setflags(write=False)
    dense, bricks = both(grid, None, brick_bits, leaf_bits)
    x0, p0 = dense.sample(100_000, seed=3, return_pdf=True)
    x1, p1 = bricks.sample(100_000, seed=3, return_pdf=True)
    assert np.array_equal(x0, x1) and np.array_equal(p0, p1)
    assert bricks.stats["top_leaves"] + bricks.stats["kept_leaves"] \
        + bricks.stats["cell_leaves"] > 0


def test_leaves_in_each_part_of_the_brick_tree_are_reached():
    # blocks of 2^9 (above 2^6-voxel bricks), 2^3 (in the bricks' kept levels: cells of 2^2) and
    # pairs (rebuilt cells), side by side in one grid
    g = blocky((64, 64, 64), seed=1, block=8)
    g[:32] = blocky((32, 64, 64), seed=2, block=16)
    g[:, :16] = blocky((64, 16, 64), seed=3, block=2)
    dense, bricks = both(g, None, brick_bits=6, leaf_bits=2)
    assert_same(dense, bricks, np.random.default_rng(0).random((100_000, 3)))
    s = bricks.stats
    assert s["top_leaves"] > 0 and s["kept_leaves"] > 0 and s["cell_leaves"] > 0, s


@pytest.mark.parametrize("shape,brick_bits,leaf_bits", [((17,), 3, 2), ((33, 20), 6, 3),
                                                         ((13, 22, 9), 6, 3),
                                                         ((40, 1, 33), 9, 5), ((2, 3, 4, 5), 3, 1)])
@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_samples_and_pdfs_are_the_dense_trees(shape, brick_bits, leaf_bits, order):
    # positions: the order-0 warp spread by smooth.spread; pdfs: smooth.density over the bricks
    # around the points (a halo of one voxel), both the dense tree's bits
    grid = noisy(shape, seed=21 + order)
    dense, bricks = both(grid, offset_bounds(len(shape)), brick_bits, leaf_bits)
    assert dense.levels.grid_exact       # the premise: voxel densities are the grid's formula
    assert_same_orders(dense, bricks, order, np.random.default_rng(order).random((20_000,
                                                                                 len(shape))))


def assert_same_orders(dense, bricks, order, u):
    x0, p0 = dense.generate(u, order=order)
    x1, p1 = bricks.generate(u, order=order)
    assert np.array_equal(x0, x1) and np.array_equal(p0, p1)
    a = dense.sample(3000, seed=4, order=order, return_pdf=True)
    b = bricks.sample(3000, seed=4, order=order, return_pdf=True)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_smoothing_across_brick_faces_with_constant_regions():
    g = blocky((64, 64, 64), seed=22, block=4)
    g[20:40] = 0.0                                   # empty bricks between occupied ones
    dense, bricks = both(g, None, brick_bits=9, leaf_bits=3)
    for order in (1, 2):
        assert_same_orders(dense, bricks, order, np.random.default_rng(5).random((40_000, 3)))


@pytest.mark.parametrize("order", [0, 1, 2])
def test_density_anywhere(order):
    grid = noisy((21, 30, 12), seed=23)
    bounds = offset_bounds(3)
    dense, bricks = both(grid, bounds, brick_bits=7, leaf_bits=2)
    x = np.random.default_rng(6).uniform(bounds[:, 0] - 0.2, bounds[:, 1] + 0.2, (20_000, 3))
    x[:3] = bounds[:, 0]
    x[3:6] = bounds[:, 1]                            # on the faces: the box is closed there
    assert np.array_equal(dense.density(x, order), bricks.density(x, order))


SLICED = [((33, 20), 6, 3), ((13, 22, 9), 6, 3), ((40, 1, 33), 9, 5), ((2, 3, 4, 5), 3, 1)]


@pytest.mark.parametrize("shape,brick_bits,leaf_bits", SLICED)
@pytest.mark.parametrize("order", [0, 1, 2])
def test_slices_and_marginals_are_the_dense_trees(shape, brick_bits, leaf_bits, order):
    # the plane trees rebuilt from the bricks the plane cuts (order 0: restrict's inputs;
    # orders 1, 2: smooth.unify's layer mixtures of them)
    grid = noisy(shape, seed=31 + order)
    k = len(shape)
    bounds = offset_bounds(k)
    dense, bricks = both(grid, bounds, brick_bits, leaf_bits)
    rng = np.random.default_rng(order)
    for t in range(4):
        fixed = np.full(k, np.nan)
        for a in rng.choice(k, size=int(rng.integers(1, k + 1)), replace=False):
            fixed[a] = rng.uniform(bounds[a, 0], bounds[a, 1])
        a = dense.sample(3000, seed=t, fixed=fixed, return_pdf=True, order=order)
        b = bricks.sample(3000, seed=t, fixed=fixed, return_pdf=True, order=order)
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]), fixed
        assert dense.marginal(fixed, order) == bricks.marginal(fixed, order)
        u = rng.random((2000, k))
        assert all(np.array_equal(p, q) for p, q in zip(dense.unify(u, fixed, order=order),
                                                         bricks.unify(u, fixed, order=order)))


@pytest.mark.parametrize("order", [0, 1, 2])
def test_slabs_are_the_dense_trees(order):
    g = blocky((64, 64, 64), seed=32, block=4)
    dense, bricks = both(g, offset_bounds(3), brick_bits=9, leaf_bits=3)
    u = np.random.default_rng(7).random((5000, 3))
    for axis, lo, hi in [(0, -0.9, 0.3), (1, 0.0, 2.5), (2, -2.0, 9.0)]:
        a = dense.slab(u, axis, lo, hi, order)
        b = bricks.slab(u, axis, lo, hi, order)
        assert all(np.array_equal(p, q) for p, q in zip(a, b))


def test_a_slice_through_zero_mass_is_refused_as_by_the_dense_tree():
    g = noisy((20, 16, 12), seed=33)
    g[5] = 0.0
    dense, bricks = both(g, None, brick_bits=6)
    fixed = [5.5 / 20, np.nan, np.nan]
    for tree in (dense, bricks):
        with pytest.raises(PTreeError, match="zero mass"):
            tree.sample(10, seed=1, fixed=fixed)


@pytest.mark.parametrize("pattern", ["sobol", "jitter", "random"])
def test_sample_matches_for_every_pattern(pattern):
    grid = noisy((30, 41, 17), seed=5)
    dense, bricks = both(grid, offset_bounds(3), brick_bits=7)
    for pdf in (True, False):
        a = dense.sample(5000, seed=11, pattern=pattern, return_pdf=pdf)
        b = bricks.sample(5000, seed=11, pattern=pattern, return_pdf=pdf)
        for x, y in zip(a if pdf else [a], b if pdf else [b]):
            assert np.array_equal(x, y)


def test_float64_grid():
    grid = noisy((20, 30, 10), seed=6, dtype=np.float64)
    dense, bricks = both(grid, None, brick_bits=8)
    assert_same(dense, bricks, np.random.default_rng(1).random((20_000, 3)))


def test_empty_bricks_are_never_read():
    g = np.zeros((48, 64, 40), np.float32)
    g[3:20, 40:63, 5:9] = noisy((17, 23, 4), seed=7)
    g[30:31, 2:3, 30:40] = 2.5
    layout = BrickLayout(g.shape, 9)
    log = []
    occ = occupied(g, layout)
    bricks = BrickTree.from_bricks(g.shape, reader(g, layout, log), occupied=occ, brick_bits=9)
    assert sorted(log) == sorted(tuple(int(v) for v in o) for o in occ)
    assert len(occ) < 0.1 * np.prod(layout.count)
    assert_same(ProbabilityTree.from_grid(g), bricks, np.random.default_rng(2).random((30000, 3)))
    # every brick listed, the empty ones read and found without mass: the same tree again
    _, every = both(g, None, brick_bits=9, sparse=False)
    assert every.n_read == np.prod(layout.count) and every.n_massive == bricks.n_massive
    assert_same(ProbabilityTree.from_grid(g), every, np.random.default_rng(2).random((30000, 3)))


@pytest.mark.parametrize("where", [(0, 0, 0), (32, 48, 16), (40, 40, 40)])
def test_a_single_occupied_brick(where):
    g = np.zeros((45, 50, 47), np.float32)
    layout = BrickLayout(g.shape, 12)
    o = np.array(where) // layout.extent * layout.extent
    box = tuple(slice(int(a), int(a) + e) for a, e in zip(o, layout.extent))
    g[box] = noisy(g[box].shape, seed=8)            # at the far faces: a clipped brick
    dense, bricks = both(g, offset_bounds(3), brick_bits=12)
    assert bricks.n_read == 1 and bricks.n_massive == 1
    assert_same(dense, bricks, np.random.default_rng(3).random((20_000, 3)))


def test_a_box_offset_in_a_larger_array_and_in_the_world():
    # what a VDB reader does: the grid is the active box [lo, hi] of a larger index space
    big = np.zeros((90, 80, 70), np.float32)
    lo = np.array([17, 5, 33])
    big[17:77, 5:80, 33:61] = noisy((60, 75, 28), seed=9)
    grid = big[17:77, 5:80, 33:61]
    layout = BrickLayout(grid.shape, 10)

    def read(origin):
        a = lo + np.array(origin)
        return big[tuple(slice(int(s), int(s) + min(e, n - o))
                         for s, e, n, o in zip(a, layout.extent, grid.shape, origin))].copy()
    bounds = np.stack([lo - 0.5, lo - 0.5 + grid.shape], 1) * 0.25 + 1000.0
    bricks = BrickTree.from_bricks(grid.shape, read, bounds=bounds, brick_bits=10)
    dense = ProbabilityTree.from_grid(np.ascontiguousarray(grid), bounds=bounds)
    assert_same(dense, bricks, np.random.default_rng(4).random((20_000, 3)))


# -------------------------------------------------------------------------------- the law
def test_histogram_matches_the_grid():
    """Chi-square per voxel and total variation on 4^3-voxel bins, iid points.

    Chi-square: Pearson's statistic with cells of expected count < 5 pooled, against the
    chi-square quantile at significance 1e-6 (tests/core/stats.py). TV: a bin's count c_i of n
    iid points is Binomial(n, p_i), so E|c_i / n - p_i| <= sqrt(p_i (1 - p_i) / n) (Jensen) and
    E TV <= 1/2 sum_i sqrt(p_i (1 - p_i) / n); TV is a function of n independent points that
    moves by at most 1/n when one point moves, so by McDiarmid's inequality P(TV >= E TV + t)
    <= exp(-2 n t^2): with t = sqrt(ln(1e6) / (2n)) a correct sampler fails once in a million
    seeds. Both bounds follow from n and the grid alone; the seed is fixed, so the test is
    deterministic.
    """
    shape = (40, 36, 28)
    c = [(np.arange(n) + 0.5) / n for n in shape]
    x, y, z = np.meshgrid(*c, indexing="ij")
    cloud = np.exp(-((x - 0.4) ** 2 + (y - 0.6) ** 2 + (z - 0.5) ** 2) / 0.03)
    cloud *= 0.5 + np.random.default_rng(10).random(shape)
    cloud[cloud < 0.05] = 0.0
    grid = cloud.astype(np.float32)
    _, bricks = both(grid, None, brick_bits=9, leaf_bits=3)
    n = 400_000
    pts = bricks.sample(n, seed=12, pattern="random")
    idx = bricks.voxel_index(pts)
    counts = np.bincount(np.ravel_multi_index(tuple(idx.T), shape), minlength=grid.size)
    p = grid.astype(np.float64).ravel() / grid.sum(dtype=np.float64)
    assert_chi_square(counts, p, "brick tree per voxel")
    bins = np.add.reduceat(np.add.reduceat(np.add.reduceat(
        counts.reshape(shape), np.arange(0, 40, 4), 0), np.arange(0, 36, 4), 1),
        np.arange(0, 28, 4), 2)
    pb = np.add.reduceat(np.add.reduceat(np.add.reduceat(
        p.reshape(shape), np.arange(0, 40, 4), 0), np.arange(0, 36, 4), 1), np.arange(0, 28, 4), 2)
    tv = total_variation(bins, pb)
    pb = pb.ravel()
    bound = 0.5 * float(np.sqrt(pb * (1 - pb) / n).sum()) + math.sqrt(math.log(1e6) / (2 * n))
    assert tv < bound, f"TV {tv:.5f} over {bound:.5f}"


def test_pdf_is_the_voxel_density():
    grid = noisy((21, 18, 11), seed=13)
    bounds = offset_bounds(3)
    _, bricks = both(grid, bounds, brick_bits=6)
    x, pdf = bricks.sample(20_000, seed=1, return_pdf=True)
    idx = bricks.voxel_index(x)
    vol = np.prod((bounds[:, 1] - bounds[:, 0]) / np.array(grid.shape))
    v = grid[tuple(idx.T)].astype(np.float64)
    assert np.all(v > 0) and np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    np.testing.assert_allclose(pdf, v / grid.sum(dtype=np.float64) / vol, rtol=1e-12)


def test_read_box_and_the_lazy_grid():
    # what a caller that crops the importance reads (sampling.regions.crop_tree indexes it)
    g = np.zeros((50, 41, 30), np.float32)
    g[3:40, 10:41, 2:25] = noisy((37, 31, 23), seed=25)
    _, tree = both(g, None, brick_bits=9)
    for j0, j1 in [((0, 0, 0), g.shape), ((3, 5, 7), (39, 30, 28)), ((45, 0, 0), (50, 5, 5)),
                   ((10, 10, 10), (10, 20, 20))]:
        got = tree.read_box(j0, j1)
        assert got.dtype == np.float32
        assert np.array_equal(got, g[tuple(slice(a, b) for a, b in zip(j0, j1))])
    grid = tree.values()
    assert grid.shape == g.shape and grid.dtype == np.float32
    assert np.array_equal(grid[2:10, :, 5:], g[2:10, :, 5:])
    assert np.array_equal(grid[-5:, 3:4, :], g[-5:, 3:4, :])
    with pytest.raises(TypeError):
        grid[::2, :, :]
    assert tree.tolerance == 0.0


# ------------------------------------------------------------------------------ the cache
def test_cache_keeps_bricks_within_its_budget():
    grid = noisy((64, 64, 32), seed=14)
    layout = BrickLayout(grid.shape, 12)
    log = []
    tree = BrickTree.from_bricks(grid.shape, reader(grid, layout, log), brick_bits=12,
                                 fill_cache=False)
    assert len(log) == tree.n_read
    first = tree.sample(10_000, seed=1, return_pdf=True)
    assert tree.stats["bricks_read"] == tree.n_read and tree.stats["cache_hits"] == 0
    again = tree.sample(10_000, seed=1, return_pdf=True)
    assert tree.stats["bricks_read"] == 0 and tree.stats["cache_hits"] == tree.n_read
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    assert tree.cached_bytes == tree.n_read * 4 * layout.brick_voxels
    # pass 1 keeps the voxels it read (while there is room): the first scatter reads nothing
    filled = BrickTree.from_bricks(grid.shape, reader(grid, layout, log), brick_bits=12)
    got = filled.sample(10_000, seed=1, return_pdf=True)
    assert filled.stats["bricks_read"] == 0 and len(log) == 3 * tree.n_read   # 2 + 1 pass 1
    assert all(np.array_equal(a, b) for a, b in zip(first, got))
    # a cache of 3 bricks keeps the first 3 it meets (a scan in the same order every time)
    small = BrickTree.from_bricks(grid.shape, reader(grid, layout), brick_bits=12,
                                  cache_bytes=3 * 4 * layout.brick_voxels, batch_voxels=1)
    for _ in range(2):
        got = small.sample(10_000, seed=1, return_pdf=True)
        assert small.cached_bytes == 3 * 4 * layout.brick_voxels
        assert small.stats["cache_hits"] == 3 and small.stats["bricks_read"] == tree.n_read - 3
        assert all(np.array_equal(a, b) for a, b in zip(first, got))
    none = BrickTree.from_bricks(grid.shape, reader(grid, layout), brick_bits=12, cache_bytes=0)
    none.sample(100, seed=1)
    none.sample(100, seed=1)
    assert none.cached_bytes == 0 and none.stats["cache_hits"] == 0
    tree.clear_cache()
    assert tree.cached_bytes == 0


def test_the_tree_keeps_a_fraction_of_the_occupied_voxels():
    grid = noisy((64, 64, 64), seed=15)
    _, tree = both(grid, None, brick_bits=15, leaf_bits=5, cache_bytes=0)
    # the kept levels: masses of cells of 2^5 voxels and up and the thresholds of those above
    # them, float64: (16 + 8) / 2^5 bytes a voxel
    assert tree.nbytes < 0.8 * grid.size + 3 * 8 * tree.layout.n_positions + 4096


def test_progress_and_cancel():
    grid = noisy((64, 64, 32), seed=24)
    layout = BrickLayout(grid.shape, 12)
    seen = []
    tree = BrickTree.from_bricks(grid.shape, reader(grid, layout), brick_bits=12,
                                 batch_voxels=4 * layout.brick_voxels, progress=seen.append)
    assert seen == sorted(seen) and seen[0] == 0.0 and len(seen) == -(-tree.n_read // 4)
    assert tree.nbytes - tree.cached_bytes <= layout.tree_bytes(tree.n_read)

    class Cancelled(Exception):
        pass

    def cancel(fraction):
        if fraction > 0.5:
            raise Cancelled
    with pytest.raises(Cancelled):
        BrickTree.from_bricks(grid.shape, reader(grid, layout), brick_bits=12,
                              batch_voxels=4 * layout.brick_voxels, progress=cancel)


def test_a_source_that_changes_between_the_passes_is_refused():
    grid = noisy((32, 32, 32), seed=16)
    layout = BrickLayout(grid.shape, 9)
    calls = {"n": 0}

    def read(origin):
        calls["n"] += 1
        b = reader(grid, layout)(origin).copy()
        return b if calls["n"] <= 64 else b * np.float32(1.5)
    tree = BrickTree.from_bricks(grid.shape, read, brick_bits=9, cache_bytes=0)
    with pytest.raises(BrickError, match="read differently"):
        tree.sample(1000, seed=1)


# ------------------------------------------------------------------------------- refusals
def test_bad_input_is_a_brick_error():
    g = noisy((16, 16), seed=17)
    lay = BrickLayout(g.shape, 4)
    ok = reader(g, lay)
    cases = [
        dict(shape=(16, 16), read_brick=None),
        dict(shape=(), read_brick=ok),
        dict(shape=(16, 0), read_brick=ok),
        dict(shape=(16, 16), read_brick=ok, brick_bits=-1),
        dict(shape=(16, 16), read_brick=ok, brick_bits=2.5),
        dict(shape=(16, 16), read_brick=ok, leaf_bits=0),
        dict(shape=(2 ** 20, 2 ** 20), read_brick=ok, brick_bits=4),    # 2^36 bricks
        dict(shape=(16, 16), read_brick=ok, brick_bits=4, occupied=[(1, 0)]),
        dict(shape=(16, 16), read_brick=ok, brick_bits=4, occupied=[(16, 0)]),
        dict(shape=(16, 16), read_brick=ok, brick_bits=4, occupied=[(0, 0), (0, 0)]),
        dict(shape=(16, 16), read_brick=ok, brick_bits=4, occupied=[(0, 0, 0)]),
        dict(shape=(16, 16), read_brick=lambda o: ok(o).astype(np.int32), brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o).tolist(), brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o)[:-1], brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o).astype(
            np.float64 if o[0] else np.float32), brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o) * np.nan, brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o) - 0.5, brick_bits=4),
        dict(shape=(16, 16), read_brick=lambda o: ok(o) * 0, brick_bits=4),
        dict(shape=(16, 16), read_brick=ok, brick_bits=4, occupied=[]),
    ]
    for kw in cases:
        with pytest.raises(BrickError) as e:
            BrickTree.from_bricks(**kw)
        assert isinstance(e.value, PTreeError) and str(e.value)


def test_what_is_not_supported_yet_is_named():
    g = noisy((16, 16, 8), seed=18)
    _, tree = both(g, None, brick_bits=5)
    for call, word in [(lambda: tree.sample(10, seed=1, fixed=[np.nan, np.nan, 0.5],
                                            exact=False), "one-pass"),
                       (lambda: tree.sample(10, seed=1, pattern="curve"), "curve"),
                       (lambda: BrickTree.from_bricks(g.shape, reader(g, tree.layout),
                                                      brick_bits=5, tolerance=0.1),
                        "tolerance")]:
        with pytest.raises(BrickUnsupportedError, match=word):
            call()
    with pytest.raises(PTreeError, match="pattern"):
        tree.sample(10, seed=1, pattern="halton")
    with pytest.raises(PTreeError, match="order"):
        tree.sample(10, seed=1, order=3)
    with pytest.raises(PTreeError, match="shape"):
        tree.generate(np.zeros((4, 2)))
    with pytest.raises(TypeError):
        BrickTree()


def test_float64_bricks_the_dense_build_would_rescale_are_refused():
    g = noisy((8, 8), seed=19, dtype=np.float64) * 1e-160
    lay = BrickLayout(g.shape, 3)
    with pytest.raises(BrickUnsupportedError, match="rescales"):
        BrickTree.from_bricks(g.shape, reader(g, lay), brick_bits=3)
