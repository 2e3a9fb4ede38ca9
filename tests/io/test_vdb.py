"""VDB reader/writer (``ptree_addon.io.vdb``) and Blender volume objects
(``ptree_addon.blender.read.volume_read``).

The bad-file tests that the pure-Python file check must catch run anywhere (openvdb is stubbed
out to prove native code never sees those files); the rest need Blender's bundled openvdb and
skip without a bpy wheel.
"""
import importlib.util
import os
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ptree_addon.io import vdb, vdb_native
from ptree_addon.io.errors import BudgetError, ReadError
from ptree_addon.io.grid import downsample as block_average

if importlib.util.find_spec("bpy") is not None:   # the volume-object tests skip without it
    from ptree_addon.blender.read import volume_read

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def no_native(monkeypatch):
    """Fail the test if the reader gets as far as importing openvdb."""
    def refuse():
        pytest.fail("openvdb was reached with a file the Python check should have refused")
    monkeypatch.setattr(vdb_native, "import_openvdb", refuse)


def boxed(shape, lo, hi, seed=0):
    """A zero array of ``shape`` with positive random values on [lo, hi) (the active box)."""
    a = np.zeros(shape, np.float32)
    sl = tuple(slice(l, h) for l, h in zip(lo, hi))
    a[sl] = np.random.default_rng(seed).uniform(0.5, 2.0, a[sl].shape)
    return a, sl


def corners(n):
    """The 8 corners of the index box [0, n]."""
    return np.array([[x, y, z] for x in (0, n[0]) for y in (0, n[1]) for z in (0, n[2])], float)


# ---------------------------------------------------------------------------------------------
# import hygiene

def test_module_import_does_not_import_openvdb_or_bpy():
    code = ("import sys, ptree_addon.io.vdb; "
            "assert 'openvdb' not in sys.modules and 'bpy' not in sys.modules")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_import_openvdb_returns_the_module(openvdb):
    assert vdb.import_openvdb() is openvdb


# ---------------------------------------------------------------------------------------------
# write / read round trips

def test_round_trip_values_and_active_box(openvdb, tmp_path):
    a, sl = boxed((10, 9, 8), (2, 3, 1), (7, 5, 8))
    p = tmp_path / "box.vdb"
    vdb.write_vdb(p, {"density": a})
    g = vdb.read_vdb(p)
    assert g.values.dtype == np.float32 and g.values.flags.c_contiguous
    assert g.shape == (5, 2, 7)
    np.testing.assert_array_equal(g.values, a[sl])
    assert g.meta["bbox_min"] == (2, 3, 1) and g.meta["bbox_max"] == (6, 4, 7)
    assert g.source == str(p) and g.name == "density" and g.frame is None and g.vectors is None


def test_write_vdb_centres_voxels_and_leaves_zeros_inactive(openvdb, tmp_path):
    a, _ = boxed((6, 5, 4), (1, 1, 1), (4, 3, 3))
    a[2, 2, 2] = 0.0                       # a hole inside the box stays inactive
    p = tmp_path / "w.vdb"
    vdb.write_vdb(p, {"density": a}, voxel_size=0.5, origin=(1.0, -2.0, 3.0))
    g = openvdb.read(str(p), "density")
    assert g.activeVoxelCount() == np.count_nonzero(a)
    np.testing.assert_allclose(g.transform.indexToWorld((2.0, 3.0, 4.0)),
                               np.array([1, -2, 3]) + 0.5 * np.array([2, 3, 4]))


def test_negative_index_box(openvdb, tmp_path):
    # A box at negative VDB coordinates (not something write_vdb makes) reads the same way.
    a, sl = boxed((5, 4, 3), (0, 0, 0), (5, 4, 3))
    grid = openvdb.FloatGrid()
    grid.name = "density"
    grid.copyFromArray(a, (-5, -3, -20), 0.0)
    p = tmp_path / "neg.vdb"
    openvdb.write(str(p), [grid])
    g = vdb.read_vdb(p)
    np.testing.assert_array_equal(g.values, a)
    assert g.meta["bbox_min"] == (-5, -3, -20)
    np.testing.assert_allclose(g.index_to_world_points(np.array([[0.0, 0, 0]])),
                               [[-5.5, -3.5, -20.5]])


def test_index_to_world_maps_voxel_corners(openvdb, tmp_path):
    a, sl = boxed((10, 9, 8), (2, 3, 1), (7, 5, 8))
    p = tmp_path / "t.vdb"
    origin, s = np.array([1.0, -2.0, 3.0]), 0.5
    vdb.write_vdb(p, {"density": a}, voxel_size=s, origin=origin)
    g = vdb.read_vdb(p)
    assert g.index_to_world.shape == (4, 4) and g.index_to_world.dtype == np.float64
    lo = np.array([2, 3, 1])
    # Our voxel (i, j, k) is VDB voxel lo + ijk, centred at origin + s*(lo + ijk), so its
    # corners are half a voxel either side.
    for ijk in ([0, 0, 0], [4, 1, 6], [2, 0, 3]):
        ijk = np.array(ijk)
        centre = origin + s * (lo + ijk)
        pts = g.index_to_world_points(np.array([ijk, ijk + 1, ijk + 0.5], float))
        np.testing.assert_allclose(pts, [centre - s / 2, centre + s / 2, centre], atol=1e-12)
    # The whole box: world corners of [0, n] are the outer faces of the active voxels.
    n = np.array(g.shape)
    w = g.index_to_world_points(corners(n))
    np.testing.assert_allclose(w.min(0), origin + s * (lo - 0.5))
    np.testing.assert_allclose(w.max(0), origin + s * (lo + n - 0.5))


def test_write_vdb_full_affine_keeps_a_sheared_lattice(openvdb, tmp_path):
    # a rotated, sheared, skewed index-to-world (a NIfTI sform, a DICOM gantry tilt, an MRC
    # cell) goes into the VDB transform whole: read back, the same Grid
    from ptree_addon.io.grid import Grid
    v = np.random.default_rng(3).random((5, 6, 7)).astype(np.float32) + 0.1   # all active
    m = np.array([[0.9, 0.3, 0.1, 2.0], [-0.2, 1.1, 0.2, -3.0], [0.05, 0.0, 1.3, 4.0],
                  [0, 0, 0, 1]])
    vdb.write_grid(tmp_path / "s.vdb", Grid(v, m))
    g = vdb.read_vdb(tmp_path / "s.vdb")
    np.testing.assert_array_equal(g.values, v)
    np.testing.assert_allclose(g.index_to_world, m, atol=1e-12)
    # the affine overrides voxel_size/origin and is the voxel centres' map
    vdb.write_vdb(tmp_path / "a.vdb", {"density": v}, voxel_size=9.0, affine=m)
    np.testing.assert_allclose(vdb.read_vdb(tmp_path / "a.vdb").index_to_world[:3, 3],
                               m[:3, 3] - 0.5 * m[:3, :3].sum(axis=1), atol=1e-12)


@pytest.mark.parametrize("affine, why", [
    (np.eye(3), "4x4"), (np.diag([1.0, 0.0, 1.0, 1.0]), "singular"),
    (np.diag([1.0, np.nan, 1.0, 1.0]), "not finite"),
    (np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "last row")])
def test_write_vdb_refuses_a_bad_affine_naming_the_file(openvdb, tmp_path, affine, why):
    from ptree_addon.core.errors import PTreeError
    with pytest.raises(PTreeError, match=why) as e:
        vdb.write_vdb(tmp_path / "bad.vdb", {"density": np.ones((2, 2, 2))}, affine=affine)
    assert "bad.vdb" in str(e.value) and isinstance(e.value, ValueError)
    assert not (tmp_path / "bad.vdb").exists()


def test_list_grids_kinds(openvdb, tmp_path, no_native):
    a, _ = boxed((4, 4, 4), (0, 0, 0), (4, 4, 4))
    p = tmp_path / "many.vdb"
    grids = []
    for cls, name, arr in [("FloatGrid", "density", a), ("Vec3SGrid", "vel", np.ones((2, 2, 2, 3))),
                           ("DoubleGrid", "temp64", a.astype(np.float64)),
                           ("Int32Grid", "ids", np.ones((2, 2, 2), np.int32)),
                           ("BoolGrid", "mask", np.ones((2, 2, 2), bool))]:
        if not hasattr(openvdb, cls):
            continue
        g = getattr(openvdb, cls)()
        g.name = name
        try:
            g.copyFromArray(arr)
        except TypeError:
            pytest.skip(f"this openvdb cannot fill a {cls} from numpy")
        grids.append((name, {"FloatGrid": "FLOAT", "DoubleGrid": "FLOAT",
                             "Vec3SGrid": "VECTOR"}.get(cls, "OTHER"), g))
    openvdb.write(str(p), [g for *_, g in grids])
    # no_native: listing reads only the file's descriptors, in Python.
    assert vdb.list_grids(p) == [(n, k) for n, k, _ in grids]


def test_double_grid_is_read_as_float(openvdb, tmp_path):
    if not hasattr(openvdb, "DoubleGrid"):
        pytest.skip("this openvdb binds no DoubleGrid")
    a, sl = boxed((6, 6, 6), (1, 2, 3), (5, 6, 6))
    g = openvdb.DoubleGrid()
    g.name = "density"
    g.copyFromArray(a.astype(np.float64), (0, 0, 0), 0.0)
    p = tmp_path / "d.vdb"
    openvdb.write(str(p), [g])
    out = vdb.read_vdb(p)
    assert out.values.dtype == np.float32
    np.testing.assert_array_equal(out.values, a[sl])


def test_vector_grid_read_on_the_float_box(openvdb, tmp_path):
    a, sl = boxed((8, 7, 6), (1, 2, 1), (6, 5, 4))
    v = np.random.default_rng(3).normal(size=(8, 7, 6, 3)).astype(np.float32)
    p = tmp_path / "v.vdb"
    vdb.write_vdb(p, {"density": a, "vel": v}, voxel_size=0.25)
    g = vdb.read_vdb(p, vector_grid="vel")
    assert g.vectors.shape == g.shape + (3,) and g.vectors.dtype == np.float32
    np.testing.assert_array_equal(g.vectors, v[sl])   # world-space grid: values as stored
    assert g.meta["vector_name"] == "vel" and g.meta["vector_local_space"] is False


@pytest.mark.parametrize("vtype, scale", [("CONTRAVARIANT_RELATIVE", 0.5), ("COVARIANT", 2.0),
                                          ("INVARIANT", 1.0)])
def test_local_space_vectors_follow_the_vector_type(openvdb, tmp_path, vtype, scale):
    a, _ = boxed((3, 3, 3), (0, 0, 0), (3, 3, 3))
    tr = [[0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 1]]
    f = openvdb.FloatGrid()
    f.name = "density"
    f.copyFromArray(a)
    f.transform = openvdb.createLinearTransform(tr)
    v = openvdb.Vec3SGrid()
    v.name = "vel"
    v.copyFromArray(np.tile(np.float32([1, 2, 3]), (3, 3, 3, 1)), (0, 0, 0), (0.0, 0.0, 0.0))
    v.transform = openvdb.createLinearTransform(tr)
    v.vectorType = getattr(openvdb.VectorType, vtype)
    v["is_local_space"] = True
    p = tmp_path / "local.vdb"
    openvdb.write(str(p), [f, v])
    g = vdb.read_vdb(p, vector_grid="vel")
    np.testing.assert_allclose(g.vectors[1, 1, 1], np.array([1, 2, 3]) * scale, rtol=1e-6)
    assert g.meta["vector_local_space"] is True


def test_vector_grid_with_another_transform_is_refused(openvdb, tmp_path):
    a, _ = boxed((3, 3, 3), (0, 0, 0), (3, 3, 3))
    f = openvdb.FloatGrid()
    f.name = "density"
    f.copyFromArray(a)
    v = openvdb.Vec3SGrid()
    v.name = "vel"
    v.copyFromArray(np.ones((3, 3, 3, 3), np.float32), (0, 0, 0), (0.0, 0.0, 0.0))
    v.transform = openvdb.createLinearTransform(0.5)
    p = tmp_path / "mismatch.vdb"
    openvdb.write(str(p), [f, v])
    with pytest.raises(ReadError, match="transform differs") as e:
        vdb.read_vdb(p, vector_grid="vel")
    assert str(p) in str(e.value) and "vel" in str(e.value)


def test_downsample_block_averages_and_scales_the_transform(openvdb, tmp_path):
    a, sl = boxed((9, 7, 6), (0, 1, 0), (9, 6, 5))     # odd sizes: partial trailing blocks
    v = np.random.default_rng(5).normal(size=(9, 7, 6, 3)).astype(np.float32)
    p = tmp_path / "ds.vdb"
    vdb.write_vdb(p, {"density": a, "vel": v}, voxel_size=0.5, origin=(1, 2, 3))
    full = vdb.read_vdb(p, vector_grid="vel")
    half = vdb.read_vdb(p, vector_grid="vel", downsample=2)
    assert half.shape == (5, 3, 3) and half.meta["downsample"] == 2
    np.testing.assert_allclose(half.values, block_average(full.values, 2), rtol=1e-6)
    for c in range(3):
        np.testing.assert_allclose(half.vectors[..., c], block_average(full.vectors[..., c], 2),
                                   rtol=1e-5, atol=1e-6)
    # New voxel q spans old voxels [2q, 2q + 2).
    q = np.array([[0, 0, 0], [1, 2, 3], [2.5, 0.5, 1]], float)
    np.testing.assert_allclose(half.index_to_world_points(q), full.index_to_world_points(2 * q))


def test_downsample_must_be_a_positive_integer(openvdb, tmp_path):
    p = tmp_path / "x.vdb"
    vdb.write_vdb(p, {"density": np.ones((2, 2, 2))})
    for bad in (0, -1, 1.5):
        with pytest.raises(ReadError, match="downsample"):
            vdb.read_vdb(p, downsample=bad)


def test_budget_refusal_offers_a_factor_that_fits(openvdb, tmp_path):
    a, _ = boxed((20, 20, 20), (0, 0, 0), (20, 20, 20))
    p = tmp_path / "big.vdb"
    vdb.write_vdb(p, {"density": a})
    budget = 20 ** 3 * 4 // 10
    with pytest.raises(BudgetError) as e:
        vdb.read_vdb(p, budget=budget)
    f = e.value.factor
    assert f >= 2 and str(p) in str(e.value) and "density" in str(e.value)
    g = vdb.read_vdb(p, budget=budget, downsample=f)
    assert g.values.nbytes <= budget
    # A factor that is still too small is refused with the factor for the full grid.
    if f > 2:
        with pytest.raises(BudgetError) as e2:
            vdb.read_vdb(p, budget=budget, downsample=f - 1)
        assert e2.value.factor == f


def test_budget_counts_the_vectors(openvdb, tmp_path):
    p = tmp_path / "bv.vdb"
    vdb.write_vdb(p, {"density": np.ones((10, 10, 10)), "vel": np.ones((10, 10, 10, 3))})
    vdb.read_vdb(p, budget=4000)                      # the float grid alone fits
    with pytest.raises(BudgetError):
        vdb.read_vdb(p, vector_grid="vel", budget=4000)


# ---------------------------------------------------------------------------------------------
# bad files: each a ReadError naming the file (and grid)

def _assert_names_file(err, path, grid="density"):
    assert isinstance(err, ReadError)
    assert str(path) in str(err) and err.path == str(path)
    assert grid in str(err) and err.grid == grid


def test_missing_file(tmp_path, no_native):
    p = tmp_path / "nope.vdb"
    with pytest.raises(ReadError, match="no such file") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


def test_directory(tmp_path, no_native):
    with pytest.raises(ReadError, match="directory") as e:
        vdb.read_vdb(tmp_path)
    _assert_names_file(e.value, tmp_path)


def test_empty_file(tmp_path, no_native):
    p = tmp_path / "empty.vdb"
    p.write_bytes(b"")
    with pytest.raises(ReadError, match="empty") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


@pytest.mark.parametrize("content, what", [
    (b"density 1.0\nvelocity 0 0 0\n", "text"),
    (b"\x89PNG\r\n\x1a\n" + b"\0" * 64, "PNG"),
    (struct.pack("<q", 20140634) + b"\0" * 64, "magic"),     # a wrong magic number
    (bytes(range(256)) * 4, "magic"),
])
def test_not_a_vdb(tmp_path, no_native, content, what):
    p = tmp_path / "fake.vdb"
    p.write_bytes(content)
    with pytest.raises(ReadError, match=what) as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)
    with pytest.raises(ReadError):
        vdb.list_grids(p)


def test_not_a_regular_file(tmp_path, no_native):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    p = tmp_path / "fifo.vdb"
    os.mkfifo(p)
    with pytest.raises(ReadError, match="regular file") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


@pytest.fixture
def good_vdb(openvdb, tmp_path):
    a, _ = boxed((24, 20, 16), (2, 2, 2), (22, 18, 14))
    v = np.random.default_rng(1).normal(size=(24, 20, 16, 3)).astype(np.float32)
    p = tmp_path / "good.vdb"
    vdb.write_vdb(p, {"density": a, "vel": v})
    return p, p.read_bytes()


def test_truncated_files(good_vdb, tmp_path, monkeypatch):
    p, data = good_vdb
    monkeypatch.setattr(vdb_native, "import_openvdb", lambda: pytest.fail("openvdb was reached"))
    for cut in (3, 8, 30, 60, 100, 200, 400, len(data) // 3, len(data) // 2, len(data) - 1):
        q = tmp_path / f"cut{cut}.vdb"
        q.write_bytes(data[:cut])
        with pytest.raises(ReadError, match="truncated") as e:
            vdb.read_vdb(q)
        _assert_names_file(e.value, q)


def test_corrupt_headers_never_reach_openvdb(good_vdb, tmp_path, monkeypatch):
    p, data = good_vdb
    monkeypatch.setattr(vdb_native, "import_openvdb", lambda: pytest.fail("openvdb was reached"))
    cases = {
        "version": (8, b"\xff\xff\xff\x7f"),
        "uuid": (30, b"\x00\x01\x02\x03"),
        "file metadata count": (57, b"\xff\xff\xff\x7f"),
        "grid count": (61, b"\xff\xff\xff\x7f"),
        "grid name length": (65, b"\xff\xff\xff\x7f"),
    }
    # A metadata text that is not UTF-8: openvdb 12's bindings abort the process on it.
    at = data.index(b"blosc + active values")
    cases["metadata text"] = (at, b"\xff\xfe\xfd\xfc")
    for what, (off, patch) in cases.items():
        d = bytearray(data)
        d[off:off + len(patch)] = patch
        q = tmp_path / f"corrupt_{off}.vdb"
        q.write_bytes(bytes(d))
        with pytest.raises(ReadError) as e:
            vdb.read_vdb(q)
        _assert_names_file(e.value, q)


def test_corrupt_compressed_data_is_a_read_error(good_vdb, tmp_path):
    # Past the structure the Python check can verify: openvdb finds the damage and raises.
    p, data = good_vdb
    at = data.index(b"__delayedload")
    d = bytearray(data)
    d[at + 80:at + 84] = b"\xff\xff\xff\x7f"
    q = tmp_path / "corrupt_data.vdb"
    q.write_bytes(bytes(d))
    with pytest.raises(ReadError, match="corrupt") as e:
        vdb.read_vdb(q)
    _assert_names_file(e.value, q)


def test_wrong_grid_name_lists_the_float_grids(good_vdb):
    p, _ = good_vdb
    with pytest.raises(ReadError, match="no grid named 'smoke'") as e:
        vdb.read_vdb(p, grid="smoke")
    assert "'density'" in str(e.value) and str(p) in str(e.value) and e.value.grid == "smoke"
    with pytest.raises(ReadError, match="not a float grid") as e:
        vdb.read_vdb(p, grid="vel")
    with pytest.raises(ReadError, match="no grid named 'velocity'"):
        vdb.read_vdb(p, vector_grid="velocity")
    with pytest.raises(ReadError, match="not a vector grid"):
        vdb.read_vdb(p, vector_grid="density")


def test_no_float_grid(openvdb, tmp_path):
    p = tmp_path / "vonly.vdb"
    vdb.write_vdb(p, {"vel": np.ones((3, 3, 3, 3))})
    with pytest.raises(ReadError, match="no float grid") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


def test_empty_grid(openvdb, tmp_path):
    p = tmp_path / "zeros.vdb"
    vdb.write_vdb(p, {"density": np.zeros((4, 4, 4))})
    with pytest.raises(ReadError, match="no active voxels") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


def test_frustum_transform_is_refused(openvdb, tmp_path):
    g = openvdb.FloatGrid()
    g.name = "density"
    g.copyFromArray(np.ones((2, 2, 2), np.float32))
    g.transform = openvdb.createFrustumTransform((0, 0, 0), (10, 10, 10), 0.5, 2.0, 1.0)
    p = tmp_path / "frustum.vdb"
    openvdb.write(str(p), [g])
    with pytest.raises(ReadError, match="frustum") as e:
        vdb.read_vdb(p)
    _assert_names_file(e.value, p)


# ---------------------------------------------------------------------------------------------
# Blender volume objects

def _volume(bpy, path, name="Vol"):
    vol = bpy.data.volumes.new(name)
    vol.filepath = str(path)
    obj = bpy.data.objects.new(name, vol)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _placed(bpy, obj):
    """Move, turn and stretch the object so matrix_world is not the identity."""
    obj.location = (0.4, -1.0, 2.0)
    obj.rotation_euler = (0.3, -0.2, 0.9)
    obj.scale = (1.5, 0.75, 2.0)
    bpy.context.view_layer.update()


def test_volume_object_absolute_path(openvdb, clean_scene, tmp_path):
    import bpy
    a, sl = boxed((10, 9, 8), (2, 3, 1), (7, 5, 8))
    p = tmp_path / "abs.vdb"
    vdb.write_vdb(p, {"density": a}, voxel_size=0.5, origin=(1, 2, 3))
    obj = _volume(bpy, p)
    _placed(bpy, obj)
    g = volume_read.read_volume_object(obj)
    np.testing.assert_array_equal(g.values, a[sl])
    mw = np.array(obj.matrix_world)
    np.testing.assert_allclose(g.index_to_world, mw @ vdb.read_vdb(p).index_to_world)
    assert g.source == str(p) and g.meta["object"] == obj.name


def test_volume_object_relative_path(openvdb, clean_scene, tmp_path):
    import bpy
    a, sl = boxed((6, 6, 6), (1, 1, 1), (5, 5, 5))
    vdb.write_vdb(tmp_path / "rel.vdb", {"density": a})
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    obj = _volume(bpy, "//rel.vdb")
    assert obj.data.filepath == "//rel.vdb"
    g = volume_read.read_volume_object(obj)
    np.testing.assert_array_equal(g.values, a[sl])
    assert Path(g.source) == tmp_path / "rel.vdb"


def test_relative_path_in_an_unsaved_blend(clean_scene):
    import bpy
    obj = _volume(bpy, "//rel.vdb")
    with pytest.raises(ReadError, match="not saved"):
        volume_read.read_volume_object(obj)


def test_volume_object_packed(openvdb, clean_scene, tmp_path):
    import bpy
    a, sl = boxed((6, 6, 6), (1, 2, 1), (5, 5, 4))
    p = tmp_path / "packme.vdb"
    vdb.write_vdb(p, {"density": a})
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "packed.blend"))
    obj = _volume(bpy, p)
    bpy.ops.file.pack_all()
    assert obj.data.packed_file is not None
    p.unlink()                        # only the packed copy is left
    before = set(os.listdir(tempfile.gettempdir()))
    g = volume_read.read_volume_object(obj)
    np.testing.assert_array_equal(g.values, a[sl])
    assert "packed" in g.source
    leftovers = {f for f in set(os.listdir(tempfile.gettempdir())) - before
                 if f.startswith("ptree_packed_")}
    assert not leftovers
    # A failure names the datablock, not the temporary file, and still cleans up.
    with pytest.raises(ReadError, match="packed") as e:
        volume_read.read_volume_object(obj, grid="nope")
    assert "ptree_packed_" not in str(e.value)
    assert not {f for f in os.listdir(tempfile.gettempdir()) if f.startswith("ptree_packed_")}


@pytest.fixture
def sequence(openvdb, clean_scene, tmp_path):
    """A 3-frame sequence name_0001..0003.vdb whose frame n holds the value n."""
    import bpy
    for n in (1, 2, 3):
        vdb.write_vdb(tmp_path / f"name_{n:04d}.vdb", {"density": np.full((2, 2, 2), float(n))})
    obj = _volume(bpy, tmp_path / "name_0001.vdb")
    vol = obj.data
    vol.is_sequence = True
    vol.frame_start = 10
    vol.frame_duration = 3
    vol.frame_offset = 0
    return bpy, obj


def test_volume_sequence_reads_the_scene_frame(sequence):
    bpy, obj = sequence
    scene = bpy.context.scene
    for frame, value in ((10, 1), (11, 2), (12, 3)):
        scene.frame_current = frame
        g = volume_read.read_volume_object(obj)
        assert g.frame == frame and g.meta["file_frame"] == value
        assert Path(g.source).name == f"name_{value:04d}.vdb"
        np.testing.assert_array_equal(g.values, np.full((2, 2, 2), float(value)))
    assert volume_read.read_volume_object(obj, frame=11).values[0, 0, 0] == 2.0
    with pytest.raises(ReadError, match="outside the volume sequence"):
        volume_read.read_volume_object(obj, frame=13)   # Clip: no volume after the last frame


@pytest.mark.parametrize("offset", [0, 1])
@pytest.mark.parametrize("mode", ["CLIP", "EXTEND", "REPEAT", "PING_PONG"])
def test_volume_sequence_files_match_blender(sequence, mode, offset):
    # Blender's own choice is the reference: grids.frame_filepath, which follows the frame only
    # once the frame is evaluated and the grids (re)loaded, and is empty where there is no volume
    # (Clip outside the range) or no file (offset 1 reaches the missing name_0004).
    bpy, obj = sequence
    obj.data.sequence_mode = mode
    obj.data.frame_offset = offset
    scene = bpy.context.scene
    for frame in range(5, 20):
        scene.frame_set(frame)
        obj.data.grids.load()
        want = os.path.basename(obj.data.grids.frame_filepath)
        try:
            path = volume_read.volume_file(obj, frame)[0]
            got = os.path.basename(path) if os.path.exists(path) else ""
        except ReadError:
            got = ""
        assert got == want, (mode, offset, frame, got, want)


def _bound_box_world(obj):
    import bpy
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    bb = np.array([tuple(v) for v in ev.bound_box], float)
    mw = np.array(obj.matrix_world)
    return bb, (np.c_[bb, np.ones(8)] @ mw.T)[:, :3]


def test_world_box_matches_blender_bound_box(openvdb, clean_scene, tmp_path):
    """Blender's bounds for a volume are the box of its leaf nodes (8^3 voxel blocks), so with an
    active box on leaf boundaries they are the active box. Blender 5 draws them at the voxels'
    outer faces, like our transform; Blender 4.5 at the outermost voxel centres."""
    import bpy
    a = np.zeros((24, 16, 16), np.float32)
    a[8:24, 0:16, 8:16] = 1.0                  # VDB voxels 8..23 x 0..15 x 8..15: whole leaves
    p = tmp_path / "aligned.vdb"
    vdb.write_vdb(p, {"density": a}, voxel_size=0.25, origin=(0.3, -1.2, 2.0))
    obj = _volume(bpy, p)
    _placed(bpy, obj)
    g = volume_read.read_volume_object(obj)
    n = np.array(g.shape)
    inset = 0.0 if bpy.app.version >= (5, 0, 0) else 0.5
    ours = g.index_to_world_points(inset + corners(n - 2 * inset))
    _, theirs = _bound_box_world(obj)
    d = np.linalg.norm(ours[:, None, :] - theirs[None, :, :], axis=2)
    assert d.min(axis=1).max() < 1e-4 and d.min(axis=0).max() < 1e-4


def test_world_box_lies_inside_blender_bound_box(openvdb, clean_scene, tmp_path):
    import bpy
    a, _ = boxed((30, 20, 12), (3, 5, 1), (27, 19, 11))   # not on leaf boundaries
    p = tmp_path / "unaligned.vdb"
    vdb.write_vdb(p, {"density": a}, voxel_size=0.5, origin=(-1, 0, 1))
    obj = _volume(bpy, p)
    g = volume_read.read_volume_object(obj)      # identity matrix_world: object space
    ours = g.index_to_world_points(corners(np.array(g.shape)))
    bb, _ = _bound_box_world(obj)
    # Blender 4.5 draws its box through voxel centres: allow that half voxel.
    slack = 0.25 + 1e-6
    assert np.all(ours.min(0) >= bb.min(0) - slack) and np.all(ours.max(0) <= bb.max(0) + slack)


def test_volume_object_vectors_turn_with_the_object(openvdb, clean_scene, tmp_path):
    import bpy
    p = tmp_path / "vec.vdb"
    vdb.write_vdb(p, {"density": np.ones((2, 2, 2)),
                      "vel": np.tile(np.float32([1, 0, 0]), (2, 2, 2, 1))})
    obj = _volume(bpy, p)
    obj.rotation_euler = (0.0, 0.0, np.pi / 2)
    obj.scale = (2.0, 2.0, 2.0)
    bpy.context.view_layer.update()
    g = volume_read.read_volume_object(obj, vector_grid="vel")
    np.testing.assert_allclose(g.vectors[0, 0, 0], [0, 2, 0], atol=1e-6)


def test_volume_grid_names(openvdb, clean_scene, tmp_path):
    import bpy
    p = tmp_path / "names.vdb"
    vdb.write_vdb(p, {"density": np.ones((2, 2, 2)), "vel": np.ones((2, 2, 2, 3))})
    obj = _volume(bpy, p)
    assert volume_read.volume_grid_names(obj) == [("density", "FLOAT"), ("vel", "VECTOR")]


def test_volume_grid_names_refuses_a_bad_file_before_blender_reads_it(clean_scene, tmp_path):
    import bpy
    p = tmp_path / "bad.vdb"
    p.write_text("not a volume")
    obj = _volume(bpy, p)
    with pytest.raises(ReadError, match="not a readable VDB"):
        volume_read.volume_grid_names(obj)


def test_not_a_volume_object(clean_scene):
    import bpy
    obj = bpy.data.objects.new("Empty", None)
    with pytest.raises(ReadError, match="neither a volume object nor a fluid domain"):
        volume_read.read_volume_object(obj)
    assert volume_read.volume_grid_names(obj) == []


def test_volume_without_file(clean_scene):
    import bpy
    vol = bpy.data.volumes.new("NoFile")
    obj = bpy.data.objects.new("NoFile", vol)
    with pytest.raises(ReadError, match="no file path"):
        volume_read.read_volume_object(obj)


def test_valid_files_pass_the_delayed_load_check(openvdb, tmp_path):
    # a guard against corrupt delayed-load metadata once refused this valid file: openvdb
    # stored its per-leaf mask at 2 bytes per leaf (the stiff fog of the benchmarks)
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.volumes import stiff
    v = stiff(32)
    path = tmp_path / "stiff32.vdb"
    vdb.write_vdb(str(path), {"density": v})
    g = vdb.read_vdb(str(path))
    # every voxel of the fog is non-zero (1e-6 .. 1), so the active box is the whole array and
    # the read-back must be the written float32 array itself, voxel for voxel, to the bit
    assert v.dtype == np.float32 and (v > 0).all()
    assert g.meta["bbox_min"] == (0, 0, 0) and g.meta["bbox_max"] == (31, 31, 31)
    assert g.values.shape == v.shape
    np.testing.assert_array_equal(g.values, v)


def test_a_volume_made_by_modifiers_says_why_it_cannot_be_read(clean_scene):
    """Add > Volume > Empty with a Mesh to Volume modifier: no file; the refusal says that the
    voxels come from modifiers and what the add-on reads instead."""
    import bpy
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.active_object
    vol = bpy.data.volumes.new("Made")
    obj = bpy.data.objects.new("Made", vol)
    bpy.context.scene.collection.objects.link(obj)
    m = obj.modifiers.new("M2V", 'MESH_TO_VOLUME')
    m.object = cube
    with pytest.raises(ReadError, match="made by its modifiers.*reads .vdb files"):
        volume_read.read_volume_object(obj)
    obj.modifiers.remove(m)
    with pytest.raises(ReadError, match="has no file path") as e:
        volume_read.read_volume_object(obj)
    assert "modifiers" not in str(e.value)
