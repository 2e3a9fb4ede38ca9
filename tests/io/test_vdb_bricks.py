"""OpenVDB grids read brick by brick (``ptree_addon.io.vdb_bricks``) into ``core.bricks.BrickTree``.

The pin: the brick tree over a VDB file samples exactly (bit for bit, positions and pdfs) what
the dense tree over ``read_vdb``'s copy of the same file samples; the occupancy probes find
every brick the dense copy has a non-zero value in (leaves, active and inactive values, tiles
of every level, at negative coordinates too) and skip the empty ones. Needs Blender's bundled
openvdb (the bpy wheel); skips without it.
"""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree
from ptree_addon.core.bricks import BrickLayout, BrickTree
from ptree_addon.io import vdb
from ptree_addon.io.errors import ReadError
from ptree_addon.io.vdb_bricks import brick_reader, occupied_bricks, open_sparse, values_at


def cloud(shape, seed=0):
    """Blobs with per-voxel variation and empty space around them (float32)."""
    rng = np.random.default_rng(seed)
    c = [(np.arange(n) + 0.5) / n for n in shape]
    x, y, z = np.meshgrid(*c, indexing="ij")
    d = np.zeros(shape)
    for cx, cy, cz, r in [(0.3, 0.35, 0.4, 0.15), (0.65, 0.6, 0.55, 0.2), (0.5, 0.8, 0.2, 0.08)]:
        d = np.maximum(d, 1.0 - ((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2) / r ** 2)
    d *= 0.6 + 0.4 * rng.random(shape)
    d[d < 0.02] = 0.0
    return d.astype(np.float32)


def dense_and_bricks(path, brick_bits, grid="density"):
    g = vdb.read_vdb(path, grid)
    bounds = np.array([[0.0, float(n)] for n in g.shape])
    dense = ProbabilityTree.from_grid(g.values, bounds=bounds)
    sparse = open_sparse(path, grid)
    layout = BrickLayout(sparse.shape, brick_bits)
    occ = occupied_bricks(sparse.grid, sparse.lo, sparse.shape, layout.extent)
    read = brick_reader(sparse.grid, sparse.lo, sparse.shape, layout.extent)
    tree = BrickTree.from_bricks(sparse.shape, read, occupied=occ.origins, bounds=bounds,
                                 brick_bits=brick_bits)
    return g, dense, sparse, occ, tree


def nonzero_bricks(values, extent):
    """Origins of the bricks where the dense copy has a non-zero value."""
    out = set()
    for o in np.ndindex(*(-(-np.array(values.shape) // extent))):
        box = tuple(slice(int(i) * e, (int(i) + 1) * e) for i, e in zip(o, extent))
        if values[box].any():
            out.add(tuple(int(i) * e for i, e in zip(o, extent)))
    return out


def assert_same_samples(dense, tree, n=50_000, seed=3, order=0):
    x0, p0 = dense.sample(n, seed=seed, return_pdf=True, order=order)
    x1, p1 = tree.sample(n, seed=seed, return_pdf=True, order=order)
    assert np.array_equal(x0, x1) and np.array_equal(p0, p1)


def test_values_at_glyph_voxels(openvdb, tmp_path):
    a = np.zeros((40, 30, 20), np.float32)
    a[5:35, 3:30, 2:18] = cloud((30, 27, 16), seed=3)
    p = tmp_path / "values.vdb"
    vdb.write_vdb(p, {"density": a})
    g, dense, sparse, occ, tree = dense_and_bricks(p, 9)
    x = tree.sample(2000, seed=5)
    ijk = tree.voxel_index(x)
    got = values_at(sparse.grid, sparse.lo, ijk)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, g.values[tuple(ijk.T)])


@pytest.mark.parametrize("brick_bits", [9, 12, 15])
def test_a_cloud_file_samples_as_its_dense_copy(openvdb, tmp_path, brick_bits):
    a = np.zeros((150, 120, 100), np.float32)
    a[10:140, 7:119, 20:100] = cloud((130, 112, 80))
    p = tmp_path / "cloud.vdb"
    vdb.write_vdb(p, {"density": a}, voxel_size=0.1)
    g, dense, sparse, occ, tree = dense_and_bricks(p, brick_bits)
    assert sparse.shape == g.shape and tuple(sparse.lo) == g.meta["bbox_min"]
    np.testing.assert_array_equal(sparse.index_to_world, g.index_to_world)
    want = nonzero_bricks(g.values, tree.layout.extent)
    got = {tuple(int(v) for v in o) for o in occ.origins}
    assert want <= got                                  # every brick with a value is read
    assert len(got) < 0.9 * np.prod(tree.layout.count)  # the empty corners are not
    assert not occ.all_occupied and occ.probes > 0
    assert_same_samples(dense, tree)
    if brick_bits == 12:
        for order in (1, 2):                        # the smoothed pdfs read a halo of bricks
            assert_same_samples(dense, tree, n=20_000, order=order)
        for order in (0, 1):                        # a slice: the plane tree from the bricks
            fixed = [np.nan, 61.3, np.nan]
            a = dense.sample(5000, seed=2, fixed=fixed, return_pdf=True, order=order)
            b = tree.sample(5000, seed=2, fixed=fixed, return_pdf=True, order=order)
            assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def _write_grid(path, grid):
    grid.name = "density"
    vdb.import_openvdb().write(str(path), [grid])


def test_inactive_values_tiles_and_negative_coordinates(openvdb, tmp_path):
    g = openvdb.FloatGrid()
    acc = g.getAccessor()
    rng = np.random.default_rng(1)
    for ijk in rng.integers(-300, -150, size=(400, 3)):
        acc.setValueOn(tuple(int(v) for v in ijk), float(rng.uniform(0.5, 2.0)))
    for ijk in rng.integers(-300, -150, size=(100, 3)):         # inactive, non-zero: copied
        acc.setValueOff(tuple(int(v) for v in ijk), float(rng.uniform(0.5, 2.0)))
    g.fill((-256, -256, -384), (-129, -129, -257), 3.0, True)    # a 128^3 tile (depth 1)
    g.fill((-200, -160, -176), (-193, -153, -169), 0.75, False)  # an inactive 8^3 tile
    g.fill((-260, -250, -240), (-245, -236, -230), 1.5, True)    # leaves, not a tile
    p = tmp_path / "tiles.vdb"
    _write_grid(p, g)
    gd, dense, sparse, occ, tree = dense_and_bricks(p, 12)
    want = nonzero_bricks(gd.values, tree.layout.extent)
    assert want <= {tuple(int(v) for v in o) for o in occ.origins}
    assert tuple(sparse.lo) == gd.meta["bbox_min"] and min(sparse.lo) < -300 + 1
    assert_same_samples(dense, tree)


def test_a_non_zero_background_reads_every_brick(openvdb, tmp_path):
    g = openvdb.FloatGrid(0.25)
    acc = g.getAccessor()
    for ijk in [(0, 0, 0), (40, 3, 70), (90, 60, 10)]:
        acc.setValueOn(ijk, 4.0)
    p = tmp_path / "background.vdb"
    _write_grid(p, g)
    gd, dense, sparse, occ, tree = dense_and_bricks(p, 12)
    assert occ.all_occupied and len(occ.origins) == np.prod(tree.layout.count)
    assert sparse.background == 0.25
    assert_same_samples(dense, tree)


def test_copy_to_array_writes_every_voxel_of_a_fresh_buffer(openvdb):
    # the premise of reading into np.empty: no voxel is left as it was, inside nodes or not
    g = openvdb.FloatGrid()
    g.getAccessor().setValueOn((5, 5, 5), 1.0)
    out = np.full((40, 30, 300), np.nan, np.float32)        # mostly outside every node
    g.copyToArray(out, (-10, -10, -100))
    assert not np.isnan(out).any() and out[15, 15, 105] == 1.0 and out.sum() == 1.0


def test_the_reader_copies_fresh_clipped_bricks(openvdb, tmp_path):
    a = np.zeros((20, 12, 9), np.float32)
    a[2:19, 1:12, 0:9] = cloud((17, 11, 9), seed=2) + 0.1
    p = tmp_path / "small.vdb"
    vdb.write_vdb(p, {"density": a})
    sparse = open_sparse(p)
    read = brick_reader(sparse.grid, sparse.lo, sparse.shape, (8, 8, 8))
    dense = vdb.read_vdb(p).values
    b = read((16, 8, 0))
    assert b.shape == (1, 3, 8) and b.dtype == np.float32 and b.flags.c_contiguous
    np.testing.assert_array_equal(b, dense[16:17, 8:11, 0:8])
    assert read((0, 0, 0)) is not read((0, 0, 0))
    with pytest.raises(ReadError, match="outside"):
        read((24, 0, 0))


def test_open_sparse_refusals(openvdb, tmp_path):
    a = cloud((16, 16, 16))
    p = tmp_path / "two.vdb"
    vdb.write_vdb(p, {"density": a, "velocity": np.zeros((16, 16, 16, 3), np.float32) + 1})
    with pytest.raises(ReadError, match="no grid named 'smoke'"):
        open_sparse(p, "smoke")
    with pytest.raises(ReadError, match="not a float grid"):
        open_sparse(p, "velocity")
    with pytest.raises(ReadError, match="memory budget"):
        open_sparse(p, "density", budget=1000)
    with pytest.raises(ReadError, match="no such file"):
        open_sparse(tmp_path / "missing.vdb")
    e = tmp_path / "empty.vdb"
    _write_grid(e, openvdb.FloatGrid())
    with pytest.raises(ReadError, match="empty"):
        open_sparse(e)
    s = open_sparse(p, "density", budget=1 << 30)
    assert s.mem_bytes > 0 and s.active_voxels == int(np.count_nonzero(a))


def test_tiles_only(openvdb, tmp_path):
    # a grid of nothing but 128^3 tiles (and one leaf): bricks inside a tile are constant, so the
    # tree makes them leaves above the voxels, as the dense tree does
    g = openvdb.FloatGrid()
    g.fill((0, 0, 0), (255, 127, 127), 2.0, True)
    g.fill((128, 128, 0), (255, 255, 127), 0.5, True)
    g.getAccessor().setValueOn((3, 200, 5), 7.0)
    p = tmp_path / "tiles_only.vdb"
    _write_grid(p, g)
    gd, dense, sparse, occ, tree = dense_and_bricks(p, 15)
    assert_same_samples(dense, tree)
    assert tree.stats["top_leaves"] + tree.stats["kept_leaves"] > 0


def test_a_box_of_too_many_bricks_is_refused_before_probing(openvdb):
    g = openvdb.FloatGrid()
    with pytest.raises(ReadError, match="bricks"):
        occupied_bricks(g, (0, 0, 0), (1 << 20, 1 << 20, 1 << 20), (8, 8, 8))
