"""The VDB reader in a real Blender (Debian's 5.2, Python 3.14, numpy 2, openvdb 13).

    real-blender blender -b --factory-startup -P tests/io/realblender_vdb_check.py

Run from the repository root. Exits 0 when every check passes, 1 otherwise (pytest is not
available inside that Blender, hence a plain script).
"""
import base64
import os
import shutil
import sys
import tempfile
import traceback
import zlib

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from ptree_addon.blender.read import volume_read  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from ptree_addon.io.errors import BudgetError, ReadError  # noqa: E402

# A 2x2x2 DoubleGrid "density" of 0.5 written by openvdb 12 (zlib + base64): Debian's openvdb 13
# cannot create one, as it binds no DoubleGrid.
DOUBLE_VDB = (
    "eNrt2s1Og0AQB/Bi/eihaj30zkkPhqQKtPZkQ1tvJiZ+xNtmga3ZBJYGKGkPvoOv46N46yP4CC4FlLYmaowHk/8v"
    "2cwymWEnHDitag3uKtJcrnolo3QH/YsTY9jVrKE+0My+ZWmG2bI0vWOZ7bNW1+yfdhaFcu3I5TIR8Xh2ILc3IWPE"
    "DSa2x4hJDKKndY/5i18OsxgeZXE779+Va8Rlh20HU+LT6ZZMJMzReT0/pVgrlVwsVZY1ikon8MchiyIeiPS8KA65"
    "eGjKne0FkaMeq9SJecLUhHoTFh0UbS7z6Iy5xAuom55KikyaaObjvLvP417R7jOf2LOYRemAXMRtoyY3T8+by8Ml"
    "wZR5csSJiJcKa/n70nJBffYxeel778vtreCjIPSvHeqxSzrOul7P/zbO16Ky8vW/egYAAAAAAAAAAAAAAAAAAIB/"
    "qJHHDUVfXIFQ8hwuBgDgx7D2Y6hWs3wRf+q3/ZWr0mA9GXul3GdXoL4b3wDWS3z6")

CHECKS = []


def check(fn):
    CHECKS.append(fn)
    return fn


def expect_read_error(fn, *words):
    try:
        fn()
    except ReadError as e:
        for w in words:
            assert w in str(e), f"{w!r} not in {str(e)!r}"
        return e
    raise AssertionError("no ReadError")


def boxed(shape, lo, hi, seed=0):
    a = np.zeros(shape, np.float32)
    sl = tuple(slice(l, h) for l, h in zip(lo, hi))
    a[sl] = np.random.default_rng(seed).uniform(0.5, 2.0, a[sl].shape)
    return a, sl


def corners(n):
    return np.array([[x, y, z] for x in (0, n[0]) for y in (0, n[1]) for z in (0, n[2])], float)


@check
def round_trip(tmp):
    a, sl = boxed((10, 9, 8), (2, 3, 1), (7, 5, 8))
    v = np.random.default_rng(1).normal(size=(10, 9, 8, 3)).astype(np.float32)
    p = os.path.join(tmp, "rt.vdb")
    origin, s = np.array([1.0, -2.0, 3.0]), 0.5
    vdb.write_vdb(p, {"density": a, "vel": v}, voxel_size=s, origin=origin)
    assert vdb.list_grids(p) == [("density", "FLOAT"), ("vel", "VECTOR")]
    g = vdb.read_vdb(p, vector_grid="vel")
    assert np.array_equal(g.values, a[sl]) and g.values.dtype == np.float32
    assert np.array_equal(g.vectors, v[sl])
    assert g.meta["bbox_min"] == (2, 3, 1), g.meta["bbox_min"]
    lo = np.array([2, 3, 1])
    w = g.index_to_world_points(np.array([[0, 0, 0], [1, 1, 1]], float))
    assert np.allclose(w, [origin + s * (lo - 0.5), origin + s * (lo + 0.5)]), w
    h = vdb.read_vdb(p, downsample=2)
    assert h.shape == (3, 1, 4)
    assert np.allclose(h.index_to_world_points(np.array([[1.0, 1, 1]])),
                       g.index_to_world_points(np.array([[2.0, 2, 2]])))
    try:
        vdb.read_vdb(p, budget=64)
        raise AssertionError("no BudgetError")
    except BudgetError as e:
        assert e.factor >= 2 and p in str(e)


@check
def bad_files(tmp):
    expect_read_error(lambda: vdb.read_vdb(os.path.join(tmp, "missing.vdb")), "no such file")
    expect_read_error(lambda: vdb.read_vdb(tmp), "directory")
    for name, data, word in [("empty.vdb", b"", "empty"), ("text.vdb", b"hello\n" * 20, "text"),
                             ("png.vdb", b"\x89PNG\r\n\x1a\n" + b"\0" * 40, "PNG")]:
        p = os.path.join(tmp, name)
        with open(p, "wb") as f:
            f.write(data)
        expect_read_error(lambda: vdb.read_vdb(p), word, p)
    good = os.path.join(tmp, "good.vdb")
    a, _ = boxed((24, 20, 16), (2, 2, 2), (22, 18, 14))
    vdb.write_vdb(good, {"density": a, "vel": np.ones((24, 20, 16, 3), np.float32)})
    data = open(good, "rb").read()
    for cut in (10, 100, len(data) // 2, len(data) - 1):
        p = os.path.join(tmp, f"cut{cut}.vdb")
        with open(p, "wb") as f:
            f.write(data[:cut])
        expect_read_error(lambda: vdb.read_vdb(p), "truncated", p)
    # Damage inside compressed data: with delayed loading (this openvdb) it used to segfault.
    at = data.index(b"__delayedload")
    for off in (at + 80, len(data) // 3, len(data) // 2):
        d = bytearray(data)
        d[off:off + 4] = b"\xff\xff\xff\x7f"
        p = os.path.join(tmp, f"corrupt{off}.vdb")
        with open(p, "wb") as f:
            f.write(bytes(d))
        try:
            vdb.read_vdb(p, vector_grid="vel")
        except ReadError as e:
            assert p in str(e)
    expect_read_error(lambda: vdb.read_vdb(good, grid="smoke"), "'density'", "smoke")
    zeros = os.path.join(tmp, "zeros.vdb")
    vdb.write_vdb(zeros, {"density": np.zeros((3, 3, 3))})
    expect_read_error(lambda: vdb.read_vdb(zeros), "no active voxels")


@check
def double_grid(tmp):
    p = os.path.join(tmp, "double.vdb")
    with open(p, "wb") as f:
        f.write(zlib.decompress(base64.b64decode(DOUBLE_VDB)))
    assert vdb.list_grids(p) == [("density", "FLOAT")]
    if hasattr(vdb.import_openvdb(), "DoubleGrid"):
        assert np.allclose(vdb.read_vdb(p).values, 0.5)
    else:
        expect_read_error(lambda: vdb.read_vdb(p), "DoubleGrid", p)


def volume(path, name="Vol"):
    vol = bpy.data.volumes.new(name)
    vol.filepath = path
    obj = bpy.data.objects.new(name, vol)
    bpy.context.scene.collection.objects.link(obj)
    return obj


@check
def volume_object_box(tmp):
    a = np.zeros((24, 16, 16), np.float32)
    a[8:24, 0:16, 8:16] = 1.0                 # whole 8^3 leaves: Blender's bounds = active box
    p = os.path.join(tmp, "aligned.vdb")
    vdb.write_vdb(p, {"density": a}, voxel_size=0.25, origin=(0.3, -1.2, 2.0))
    obj = volume(p)
    obj.location, obj.rotation_euler, obj.scale = (0.4, -1, 2), (0.3, -0.2, 0.9), (1.5, .75, 2)
    bpy.context.view_layer.update()
    g = volume_read.read_volume_object(obj)
    assert volume_read.volume_grid_names(obj) == [("density", "FLOAT")]
    inset = 0.0 if bpy.app.version >= (5, 0, 0) else 0.5
    ours = g.index_to_world_points(inset + corners(np.array(g.shape) - 2 * inset))
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    bb = np.array([tuple(c) for c in ev.bound_box], float)
    theirs = (np.c_[bb, np.ones(8)] @ np.array(obj.matrix_world).T)[:, :3]
    d = np.linalg.norm(ours[:, None] - theirs[None], axis=2)
    assert d.min(1).max() < 1e-4 and d.min(0).max() < 1e-4, d.min(1)


@check
def volume_object_sequence_and_relative(tmp):
    for n in (1, 2, 3):
        vdb.write_vdb(os.path.join(tmp, f"name_{n:04d}.vdb"), {"density": np.full((2, 2, 2), n)})
    bpy.ops.wm.save_as_mainfile(filepath=os.path.join(tmp, "seq.blend"))
    obj = volume("//name_0001.vdb")
    obj.data.is_sequence = True
    obj.data.frame_start, obj.data.frame_duration = 10, 3
    for frame, value in ((10, 1), (11, 2), (12, 3)):
        bpy.context.scene.frame_current = frame
        g = volume_read.read_volume_object(obj)
        assert g.values[0, 0, 0] == value and g.frame == frame, (frame, g.values[0, 0, 0])


def main() -> int:
    ovdb = vdb.import_openvdb()
    print(f"Blender {bpy.app.version_string}, Python {sys.version.split()[0]}, numpy "
          f"{np.__version__}, {vdb.openvdb_version(ovdb)} from {ovdb.__file__}")
    failed = 0
    for fn in CHECKS:
        tmp = tempfile.mkdtemp(prefix="ptree_vdb_check_")
        try:
            fn(tmp)
            print(f"ok    {fn.__name__}")
        except Exception:
            failed += 1
            print(f"FAIL  {fn.__name__}")
            traceback.print_exc(file=sys.stdout)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"realblender_vdb_check: {len(CHECKS) - failed} passed, {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.stdout.flush()
    sys.exit(main())
