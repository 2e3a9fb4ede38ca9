"""No silent change of a value, through Blender: operator arguments beyond their limits are
refused with the limit (operator properties have soft limits only), the memory budget reaches
the readers and the build, and the batch CLI ends expected failures in one line, exit 1."""
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.io import memory
from ptree_addon.sampling import pipeline  # noqa: E402
from tests.blender.test_batch import ROOT, batch, plume, run_py  # noqa: E402,F401


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


@pytest.fixture
def volume(plume):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    vol = bpy.data.volumes.new("plume")
    vol.filepath = plume
    obj = bpy.data.objects.new("plume", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def _objects():
    return sorted(o.name for o in bpy.data.objects)


@pytest.mark.parametrize("kw, match", [
    (dict(iso_width=-1.0, importance="ISOSURFACE"), "iso_width must be > 0, got -1.0"),
    (dict(gamma=0.0), "gamma must be > 0"),
    (dict(budget=-1.0), "budget must be >= 0, got -1.0"),
    # the bpy wheel has no window: the glyphs are not drawn (200 bytes each, io/memory.py)
    (dict(count=20000, budget=0.001), r"20,000 glyphs need about 3.81 MiB \(200 bytes each:"),
    (dict(downsample=65), "downsample must be >= 1 and <= 64, got 65"),
    (dict(glyph_size=0.0), "glyph_size must be > 0, got 0.0"),
])
def test_operator_refuses_out_of_range_arguments(volume, kw, match):
    before = _objects()
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.ptree.scatter_glyphs(**kw)
    assert _objects() == before                     # nothing written
    assert bpy.context.scene.ptree.stat_count == 0


def test_operator_refuses_a_zero_voxel_size(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    p = bpy.context.scene.ptree
    p.source = "STACK"
    p.stack_folder = str(tmp_path)
    with pytest.raises(RuntimeError, match=r"voxel_size must be > 0, got 0\.0"):
        bpy.ops.ptree.scatter_glyphs(voxel_size=(0.0, 1.0, 1.0))


def test_a_tiny_budget_refuses_the_grid_naming_the_setting(volume):
    # 24x24x40 float32 = 90 KiB: the reader refuses below that, the build below BUILD_COPIES
    with pytest.raises(RuntimeError) as e:
        bpy.ops.ptree.scatter_glyphs(count=10, budget=50e3 / memory.GIB)
    msg = str(e.value)
    assert "a dense copy of the 24x24x40 grid needs 90 KiB" in msg
    assert "Downsample 2 in the panel" in msg and "raise --budget / Budget in the panel" in msg
    from ptree_addon.sampling import pipeline
    with pytest.raises(RuntimeError, match=f"{pipeline.BUILD_COPIES} dense copies of the "
                       "24x24x40 grid need"):
        bpy.ops.ptree.scatter_glyphs(count=10, budget=3e5 / memory.GIB)
    assert bpy.ops.ptree.scatter_glyphs(count=10, budget=2e6 / memory.GIB) == {'FINISHED'}
    assert bpy.context.scene.ptree.budget == pytest.approx(2e6 / memory.GIB)   # written back


def test_batch_tiny_budget_refuses_the_grid_exit_1(tmp_path, plume):
    r = batch(["--volume", plume, "--count", "10", "--budget", "0.00005"], tmp_path)
    assert r.returncode == 1, r.stderr[-2000:]
    err = r.stderr.strip()
    assert err.startswith("ptree batch: error: a dense copy of the 24x24x40 grid needs 90 KiB, "
                          "over the memory budget of 52.4 KiB; downsample by 2 per axis")
    assert "raise --budget / Budget in the panel" in err and "Traceback" not in r.stderr
    r = batch(["--volume", plume, "--count", "2k", "--budget", "0.05", "--downsample", "2"],
              tmp_path)
    assert r.returncode == 0 and "2000 glyphs" in r.stdout, r.stderr[-2000:]


_PATCHED = """
import os, sys
from ptree_addon.app import batch
from ptree_addon.io import failures
from ptree_addon.sampling import pipeline
{patch}
code = batch.main({argv!r})
sys.stdout.flush(); sys.stderr.flush()
os._exit(code)
"""


def _patched_batch(tmp_path, patch, argv):
    return run_py(["-c", _PATCHED.format(patch=patch, argv=argv)], tmp_path)


def test_batch_blender_refusing_to_save_is_one_line(tmp_path, plume):
    # past the writability check (patched away), Blender's own RuntimeError when saving
    r = _patched_batch(tmp_path, "failures.unwritable = lambda *a, **k: ''",
                       ["--volume", plume, "--count", "50", "--out", "/proc/out.blend"])
    assert r.returncode == 1, (r.stdout[-1000:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    line = [x for x in r.stderr.splitlines() if x.startswith("ptree batch: error:")]
    assert len(line) == 1 and "/proc/out.blend" in line[0] and "writ" in line[0], r.stderr


def test_batch_out_of_memory_is_one_line(tmp_path, plume):
    patch = ("def boom(*a, **k):\n"
             "    raise MemoryError('Unable to allocate 7.45 GiB for an array with shape "
             "(1000000000,)')\n"
             "pipeline.scatter = boom")
    r = _patched_batch(tmp_path, patch, ["--volume", plume, "--count", "50"])
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == (
        "ptree batch: error: out of memory (Unable to allocate 7.45 GiB for an array with shape "
        "(1000000000,)): lower the count or set Downsample; a smaller memory budget "
        "(--budget / Budget in the panel) refuses such requests before the work")


def test_operator_reports_out_of_memory_in_the_status_bar(volume, monkeypatch):
    def boom(*a, **k):
        raise MemoryError("Unable to allocate 3 GiB")
    monkeypatch.setattr(pipeline, "scatter", boom)
    before = _objects()
    with pytest.raises(RuntimeError, match=r"out of memory \(Unable to allocate 3 GiB\)"):
        bpy.ops.ptree.scatter_glyphs(count=100)
    assert _objects() == before


@pytest.mark.parametrize("kw", [dict(region="CAMERA"), dict(region_object="plume")])
def test_a_slice_refuses_a_region_it_would_ignore(volume, kw):
    before = _objects()
    with pytest.raises(RuntimeError, match="region(_object)? restricts the volume scatter, not a slice"):
        bpy.ops.ptree.glyph_slice(slice_axis="Z", slice_position=0.5, **kw)
    assert _objects() == before
    assert bpy.ops.ptree.glyph_slice(slice_axis="Z", slice_position=0.5,
                                     region="VOLUME") == {'FINISHED'}
