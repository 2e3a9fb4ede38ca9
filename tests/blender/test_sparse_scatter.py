"""The sparse path end to end (issue 22): a Volume source's .vdb scattered through the brick tree
(``--sparse ON`` / the panel's Sparse), order-0 glyphs bit for bit the dense path's; AUTO picks
it when the dense build would not fit the budget; refusals name what to change."""
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.io import vdb  # noqa: E402
from ptree_addon.sampling import pipeline, sparse  # noqa: E402
from tests.blender.test_addon import outputs, point_attr, positions, volume_object  # noqa: E402
from tests.volumes import centres, gaussians  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def cloud(n=40, floor=0.05):
    """Two blobs cut at ``floor`` (so most leaves are inactive), off the box's centre."""
    v = gaussians(centres(n), ((0.35 * n, 0.4 * n, 0.45 * n), 0.01 * n * n),
                  ((0.7 * n, 0.65 * n, 0.6 * n), 0.005 * n * n, 0.6))
    v[v < floor] = 0.0
    return v.astype(np.float32)


def glyphs():
    (out,) = outputs()
    return (positions(out), point_attr(out, "ptree_pdf"), point_attr(out, "ptree_value"))


def scatter(mode, **kw):
    pipeline.CACHE.clear()
    assert bpy.ops.ptree.scatter_glyphs(sparse=mode, orient="NONE", **kw) == {'FINISHED'}
    built = next(iter(pipeline.CACHE._items.values()))
    return glyphs(), built


def test_panel_sparse_on_is_the_dense_scatter_bit_for_bit(scene, tmp_path):
    from mathutils import Matrix
    m = Matrix.Translation((1, -2, 0.5)) @ Matrix.Rotation(0.4, 4, 'Z') @ Matrix.Scale(1.5, 4)
    volume_object(tmp_path, cloud(), voxel=0.05, origin=(0.3, 0.1, -0.2), matrix=m)
    for kw in ({"count": 3000, "seed": 3}, {"count": 1000, "seed": 5, "use_clamp": True,
                                            "clamp_low": 0.1, "clamp_high": 0.8, "gamma": 2.0}):
        (p_on, pdf_on, val_on), built_on = scatter("ON", **kw)
        (p_off, pdf_off, val_off), built_off = scatter("OFF", **kw)
        assert isinstance(built_on, sparse.SparseTree)
        assert isinstance(built_off, pipeline.GridTree)
        assert len(p_on) == kw["count"]
        assert np.array_equal(p_on, p_off) and np.array_equal(pdf_on, pdf_off)
        assert np.array_equal(val_on, val_off)
        assert built_on.support_voxels == built_off.support_voxels
    # the object moved: the sparse tree is reused (the placement is composed per scatter)
    (p1, _, _), b1 = scatter("ON", count=500, seed=1)
    obj = bpy.context.view_layer.objects.active
    obj.matrix_world = Matrix.Translation((0, 0, 3)) @ obj.matrix_world
    assert bpy.ops.ptree.scatter_glyphs(sparse="ON", orient="NONE", count=500,
                                        seed=1) == {'FINISHED'}
    assert np.allclose(glyphs()[0], p1 + np.float32([0, 0, 3]), atol=1e-5)


def test_gradient_orientation_brick_by_brick_is_the_dense_one(scene, tmp_path):
    """Glyph directions and sizes from gradients taken brick by brick with a halo: the dense
    path's bit for bit (a blob cut by the box's faces: its edges are the grid's)."""
    v = cloud(40)
    v[:, :, :3] = 0.5                       # values on the faces: the clipped neighbourhoods
    volume_object(tmp_path, v, voxel=0.05)
    for count in (300, 5000):               # the dense path point by point, then whole field
        got = {}
        for mode in ("ON", "OFF"):
            pipeline.CACHE.clear()
            assert bpy.ops.ptree.scatter_glyphs(sparse=mode, orient="GRADIENT", count=count,
                                                seed=2) == {'FINISHED'}
            (out,) = outputs()
            got[mode] = (positions(out), point_attr(out, "ptree_pdf"),
                         point_attr(out, "ptree_direction", 3))
        for a, b in zip(got["ON"], got["OFF"]):
            assert np.array_equal(a, b)
        assert np.abs(got["ON"][2]).sum() > 0


def test_sparse_orders_1_and_2_match_dense(scene, tmp_path):
    volume_object(tmp_path, cloud(32), voxel=0.1)
    for kw in ({"order": "1"}, {"order": "2"}):
        (p_on, pdf_on, _), _ = scatter("ON", count=600, seed=2, **kw)
        (p_off, pdf_off, _), _ = scatter("OFF", count=600, seed=2, **kw)
        assert np.array_equal(p_on, p_off) and np.array_equal(pdf_on, pdf_off)


def test_auto_is_sparse_where_the_dense_build_does_not_fit(scene, tmp_path):
    """Two small blobs in the corners of a 256^3 box (5 dense float32 copies of their active
    box: over 200 MiB): under 0.12 GiB the dense build is refused, AUTO builds sparse (the
    grid, the tree and a pass's scratch under it)."""
    n = 256
    v = np.zeros((n, n, n), np.float32)
    v[:32, :32, :32] = cloud(32)
    v[-32:, -32:, -32:] = cloud(32)
    volume_object(tmp_path, v, voxel=0.01)
    pipeline.CACHE.clear()
    with pytest.raises(RuntimeError, match="5 dense copies of the"):
        bpy.ops.ptree.scatter_glyphs(sparse="OFF", orient="NONE", count=1000, budget=0.12)
    # the dense refusal says what the sparse path would need changed
    with pytest.raises(RuntimeError, match=r"5 dense copies.*brick by brick \(Sparse\) it "
                                           r"would fit, but .*importance CONTOUR"):
        bpy.ops.ptree.scatter_glyphs(sparse="AUTO", orient="NONE", importance="CONTOUR",
                                     count=1000, budget=0.12)
    (p_auto, pdf_auto, _), built = scatter("AUTO", count=1000, seed=4, budget=0.12)
    assert isinstance(built, sparse.SparseTree) and built.nbytes < 0.12 * 2**30
    (p_on, pdf_on, _), _ = scatter("ON", count=1000, seed=4, budget=0.12)
    assert np.array_equal(p_auto, p_on) and np.array_equal(pdf_auto, pdf_on)
    # a roomy budget: AUTO reads dense, the same glyphs
    (p_dense, pdf_dense, _), built = scatter("AUTO", count=1000, seed=4, budget=4.0)
    assert isinstance(built, pipeline.GridTree)
    assert np.array_equal(p_auto, p_dense) and np.array_equal(pdf_auto, pdf_dense)


def test_the_grid_itself_over_the_budget_is_refused_before_it_is_read(scene, tmp_path):
    """The file's in-memory size (its metadata) beside the budget, before openvdb loads it."""
    volume_object(tmp_path, cloud(48), voxel=0.1)
    pipeline.CACHE.clear()
    with pytest.raises(RuntimeError, match=r"the grid takes [\d.]+ [KM]iB in memory once "
                                           r"loaded \(the file says\).*over the memory budget"):
        bpy.ops.ptree.scatter_glyphs(sparse="ON", orient="NONE", count=100, budget=0.0001)


def test_what_sparse_does_not_do_yet_is_refused_by_name(scene, tmp_path):
    volume_object(tmp_path, cloud(24), voxel=0.1)
    for kw, word in (({"orient": "VECTOR"}, "orientation VECTOR"),
                     ({"orient": "NONE", "importance": "GRADIENT"}, "importance GRADIENT"),
                     ({"orient": "NONE", "importance": "CONTOUR"}, "importance CONTOUR"),
                     ({"orient": "NONE", "gamma": 2.0}, "gamma without a clamp"),
                     ({"orient": "NONE", "pattern": "curve"}, "Hilbert curve"),
                     ({"orient": "NONE", "relax": True}, "relax")):
        with pytest.raises(RuntimeError, match=word):
            bpy.ops.ptree.scatter_glyphs(sparse="ON", count=100, **kw)
    assert not outputs()


def _batch(args):
    return subprocess.run([sys.executable, "-m", "ptree_addon.batch"] + args, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)


def _blend_glyphs(path):
    bpy.ops.wm.open_mainfile(filepath=path)
    return glyphs()


def test_batch_sparse_on_is_the_dense_scatter_bit_for_bit(tmp_path):
    f = str(tmp_path / "cloud.vdb")
    vdb.write_vdb(f, {"density": cloud(40)}, voxel_size=0.05)
    got = {}
    for mode in ("ON", "OFF"):
        out = str(tmp_path / f"{mode}.blend")
        r = _batch(["--volume", f, "--sparse", mode, "--orient", "NONE", "--count", "2000",
                    "--seed", "7", "--out", out])
        assert r.returncode == 0, r.stderr[-800:]
        assert ("sparse: " in r.stdout) == (mode == "ON"), r.stdout
        got[mode] = _blend_glyphs(out)
    for a, b in zip(got["ON"], got["OFF"]):
        assert np.array_equal(a, b)
    r = _batch(["--volume", f, "--sparse", "ON", "--importance", "CONTOUR", "--count", "10",
                "--out", str(tmp_path / "x.blend")])
    assert r.returncode == 2 and "--sparse OFF" in r.stderr, r.stderr[-500:]


def test_a_box_too_large_for_the_brick_tree_is_refused_naming_it(tmp_path):
    """Two voxels 2^20 apart: the dense refusal (AUTO: no brick tree takes the box either), or
    with --sparse ON the box named; no crash, nothing written."""
    f = str(tmp_path / "far.vdb")
    code = ("import bpy; bpy.utils.expose_bundled_modules(); import openvdb as vdb\n"
            "g = vdb.FloatGrid(); g.name = 'density'; a = g.getAccessor()\n"
            "a.setValueOn((0, 0, 0), 1.0); a.setValueOn((1 << 20,) * 3, 1.0)\n"
            f"vdb.write({f!r}, grids=[g])\n")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True)
    out = str(tmp_path / "x.blend")
    r = _batch(["--volume", f, "--sparse", "AUTO", "--orient", "NONE", "--out", out])
    assert r.returncode == 1 and "a dense copy of the 1048577x1048577x1048577" in r.stderr
    r = _batch(["--volume", f, "--sparse", "ON", "--orient", "NONE", "--out", out])
    assert r.returncode == 1 and "is too large for the brick tree" in r.stderr, r.stderr[-500:]
    assert not os.path.exists(out)
