"""The compact heap (core/levels.py, heap.py, build.py): the layout does not depend on how the
grid is read, bands and leaves at every depth descend like the breadth-first tree they encode,
and the tree reads its voxels from the grid without being changed by later writes to it."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, build, heap

from .stats import assert_chi_square

ONE_BELOW = float(np.nextafter(1.0, 0.0))


def grid_with_everything(shape, seed=0):
    """Zeros, exactly constant blocks, smooth and noisy parts."""
    rng = np.random.default_rng(seed)
    g = rng.random(shape) ** 3
    g[rng.random(shape) < 0.2] = 0.0
    sl = tuple(slice(0, max(1, n // 2)) for n in shape)
    g[sl] = 0.75                                    # a constant block: leaves above voxels
    g[tuple(slice(n // 2, n) for n in shape)] = 0.0  # an empty corner
    return g


def heap_arrays(tree):
    """The thresholds, the blocks of the last band, and the leaf table as a set (leaf ids are
    handed out in the order the chunks are written, so they may be numbered differently)."""
    lv = tree.levels
    out = list(lv.thr) + [lv.blk_corner, lv.blk_flat]
    order = np.lexsort(np.vstack([lv.leaf_corner, lv.leaf_level]))
    out += [lv.leaf_level[order], lv.leaf_corner[:, order], lv.leaf_value[order]]
    return out


@pytest.mark.parametrize("tol", [0.0, 0.1])
@pytest.mark.parametrize("shape", [(37, 29, 41), (300, 7), (70001,)])
def test_chunking_does_not_change_the_tree(monkeypatch, shape, tol):
    g = grid_with_everything(shape)
    one = ProbabilityTree.from_grid(g, tolerance=tol)
    monkeypatch.setattr(build, "CHUNK_BITS", 5)      # hundreds of chunks, most at a face
    many = ProbabilityTree.from_grid(g, tolerance=tol)
    assert one.n_leaves == many.n_leaves and one.error == pytest.approx(many.error, abs=1e-15)
    for a, b in zip(heap_arrays(one), heap_arrays(many), strict=True):
        np.testing.assert_array_equal(a, b)
    u = np.random.default_rng(1).random((20_000, g.ndim))
    for x, y in zip(one.generate(u), many.generate(u)):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("dense,height", [(16, 8), (4, 3), (2, 1), (13, 13)])
def test_band_layouts_give_the_same_samples(monkeypatch, dense, height):
    """However the levels are cut into bands (and so however many remaps a descent crosses,
    with leaves captured above each band start), the same uniforms give the same bits.
    (13, 13) on these 14 levels: band 1 starts at level 1, a dense top of the root alone,
    whose remap the descent once skipped (it crossed band starts only from level 2 on)."""
    g = grid_with_everything((23, 18, 11), seed=2)
    ref = ProbabilityTree.from_grid(g)
    u = np.random.default_rng(3).random((30_000, 3))
    x0, p0 = ref.generate(u)
    monkeypatch.setattr(heap, "BAND0", dense)
    monkeypatch.setattr(heap, "BAND", height)
    for tol in (0.0, 0.05):
        t = ProbabilityTree.from_grid(g, tolerance=tol)
        assert len(t.levels.starts) > 1 or dense >= t.depth
        if dense == 13:
            assert t.levels.starts.tolist() == [0, 1]
        x, p = t.generate(u)
        np.testing.assert_array_equal(t.density(x), p)
        if tol == 0:
            np.testing.assert_array_equal(x, x0)
            np.testing.assert_array_equal(p, p0)
        fixed = [np.nan, 0.4, np.nan]
        xs, ps = t.unify(u[:, :2], fixed)
        np.testing.assert_array_equal(t.density(xs), ps)
        xp, pp = t.unify(u[:, :2], fixed, exact=False)       # forced through the bands
        assert np.all(np.isfinite(xp)) and np.all(xp[:, 1] == 0.4)


def test_breadth_first_view_matches_the_descent():
    """The legacy view (threshold NaN at a leaf, child pointers) walked by the old masked
    descent reaches the same leaf density as the heap's descent."""
    g = grid_with_everything((13, 9, 6), seed=4)
    tree = ProbabilityTree.from_grid(g, tolerance=0.02)
    lv = tree.levels
    thr, child = lv.threshold, lv.child
    assert np.isnan(thr).sum() == tree.n_leaves and thr.size == tree.n_nodes
    u = np.random.default_rng(5).random((5000, 3))
    node = np.zeros(u.shape[0], dtype=np.int64)
    for a in lv.axes:
        t = thr[node]
        up = u[:, a] >= t
        node = np.where(np.isnan(t), node, child[node] + up)
    assert np.isnan(thr[node]).all()
    x, pdf = tree.generate(u)
    # the leaf reached holds x: its density is the sample's
    np.testing.assert_array_equal(pdf, tree.density(x))


def test_a_read_only_grid_is_shared_and_a_writeable_one_copied():
    g = grid_with_everything((20, 20, 20), seed=6).astype(np.float32)
    ro = g.copy()
    ro.setflags(write=False)
    shared = ProbabilityTree.from_grid(ro)
    copied = ProbabilityTree.from_grid(g)
    assert shared.levels.vox.base is ro or shared.levels.vox.base is ro.base or \
        np.shares_memory(shared.levels.vox, ro)
    assert copied.nbytes - shared.nbytes == g.nbytes       # the copy is counted, the share not
    x, pdf = copied.sample(5000, seed=1, return_pdf=True)
    g[:] = 1.0                                              # the caller writes its array
    np.testing.assert_array_equal(copied.density(x), pdf)
    np.testing.assert_array_equal(copied.sample(5000, seed=1), x)


def test_dense_grid_costs_about_one_threshold_per_voxel():
    g = np.random.default_rng(7).random((64, 64, 32)).astype(np.float32) + 0.5
    g.setflags(write=False)
    tree = ProbabilityTree.from_grid(g)
    assert tree.n_leaves == g.size
    assert tree.nbytes / g.size < 10


def test_sparse_grid_costs_little():
    g = np.zeros((128, 128, 128), dtype=np.float32)
    g[100, 3, 77] = 1.0
    g[5, 60, 64] = 2.0
    g.setflags(write=False)
    tree = ProbabilityTree.from_grid(g)
    assert tree.nbytes < 2 << 20
    x, pdf = tree.generate(np.random.default_rng(8).random((30_000, 3)))
    j = tree.voxel_index(x)
    counts = np.array([np.all(j == (100, 3, 77), axis=1).sum(), np.all(j == (5, 60, 64),
                                                                        axis=1).sum()])
    assert counts.sum() == x.shape[0]
    assert_chi_square(counts, np.array([1.0, 2.0]) / 3)


@pytest.mark.parametrize("ulps", [8, 40, 1e6])
def test_the_top_of_a_voxel_stays_in_it(ulps):
    """u one ulp below each stored threshold of a 1-D tree puts the sample at the very top of
    the voxel below it; on a box far from 0 with voxels a few ulps wide the rounding of
    corner + y, times the width, plus the low bound can reach the next voxel's start: the
    sample must still be clipped into the voxel it was drawn in (the descent clips only the
    samples that can round that far). The voxels' values all differ, so pdf == density(x)
    says it is in its own voxel; and u lies in that voxel's CDF interval."""
    n = 16
    low = 1e6
    w = ulps * float(np.spacing(low + 16 * ulps * np.spacing(low)))
    g = np.arange(1.0, n + 1)
    tree = ProbabilityTree.from_grid(g, bounds=[[low, low + n * w]])
    t = tree.levels.threshold
    t = t[~np.isnan(t)]
    u = np.concatenate([np.nextafter(t, 0.0), t, [0.0, ONE_BELOW]])[:, None]
    x, pdf = tree.generate(u)
    assert np.all(x >= low) and np.all(x < low + n * w)
    np.testing.assert_array_equal(pdf, tree.density(x))
    cdf = np.concatenate([[0.0], np.cumsum(g) / g.sum()])
    j = tree.voxel_index(x)[:, 0]
    assert np.all((cdf[j] <= u[:, 0] + 1e-12) & (u[:, 0] <= cdf[j + 1] + 1e-12))


def test_a_tree_pickles_and_copies():
    import copy
    import pickle
    g = grid_with_everything((20, 30, 10), seed=9)
    for tol in (0.0, 0.1):
        tree = ProbabilityTree.from_grid(g, tolerance=tol)
        fixed = [np.nan, 0.4, np.nan]
        want = tree.sample(500, seed=1, return_pdf=True), tree.sample(500, seed=1, fixed=fixed)
        for other in (pickle.loads(pickle.dumps(tree)), copy.deepcopy(tree)):
            got = other.sample(500, seed=1, return_pdf=True), other.sample(500, seed=1,
                                                                            fixed=fixed)
            for a, b in zip((want[0][0], want[0][1], want[1]), (got[0][0], got[0][1], got[1])):
                np.testing.assert_array_equal(a, b)
            assert not other.levels.thr[-1].flags.writeable


@pytest.mark.parametrize("tol", [0.0, 0.1])
def test_descent_passes_and_skipped_pdf_give_the_same_samples(monkeypatch, tol):
    """Walk chunks and placing passes of any size (one sample, an odd count, several passes
    per chunk), and a descent that skips the densities, give the same bits."""
    from ptree_addon.core import descend
    g = grid_with_everything((23, 18, 11), seed=4)
    tree = ProbabilityTree.from_grid(g, tolerance=tol)
    lv, box = tree.levels, tree.box
    u = np.random.default_rng(5).random((3001, 3))
    u[::7, 1] = ONE_BELOW
    x0, p0 = descend.descend(lv, u, box, range(3))
    for chunk, place in ((1, 1), (64, 16), (1000, 999), (2048, 3000)):
        monkeypatch.setattr(descend, "_CHUNK", chunk)
        monkeypatch.setattr(descend, "_PLACE", place)
        x, p = descend.descend(lv, u, box, range(3))
        np.testing.assert_array_equal(x, x0)
        np.testing.assert_array_equal(p, p0)
        x, p = descend.descend(lv, u, box, range(3), with_pdf=False)
        assert p is None
        np.testing.assert_array_equal(x, x0)


def test_a_layout_without_a_dense_top_is_refused(monkeypatch):
    """BAND0 < BAND would start a band at level 0, the top's own level: refused by name rather
    than built into a heap whose first remap is never crossed."""
    monkeypatch.setattr(heap, "BAND0", 2)
    monkeypatch.setattr(heap, "BAND", 3)
    with pytest.raises(ValueError, match="BAND0"):
        heap.band_starts(10)
