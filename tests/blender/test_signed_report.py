"""Signed data through Blender: a scatter whose negatives policy CLIP dropped voxels says how
many and how much mass, in the operator's INFO report, the panel's figures and the batch's
output line; the contour-level importance works from the operator and the CLI."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon import fields
from ptree_addon.sampling import pipeline  # noqa: E402
from tests.blender.test_batch import batch, run_py  # noqa: E402


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


@pytest.fixture(scope="module")
def em_map(tmp_path_factory):
    """A cryo-EM-like map: a blob on zero-mean noise, so about half the voxels are negative."""
    from ptree_addon.io import vdb
    from tests.volumes import em_map
    d = em_map((20, 18, 16), seed=5)
    path = str(tmp_path_factory.mktemp("em") / "em.vdb")
    vdb.write_vdb(path, {"density": d}, voxel_size=0.1)
    read = vdb.read_vdb(path).values            # what the readers see
    return path, fields.clipped_negatives(read)


def _expected_text(c):
    assert c["fraction"] >= 0.01 and c["mass"] >= 0.01     # whole percents (else percent())
    return (f"negatives clipped: {c['voxels']:,} voxels ({c['fraction']:.0%}), "
            f"{c['mass']:.0%} of the |value| mass")


def test_a_small_share_is_not_rounded_to_nothing():
    """26 clipped voxels of 33,825 (a NIfTI's rim) read 0.077%, not 0%; 0 stays 0%."""
    from ptree_addon.blender.service.figures import percent
    assert percent(26 / 33825) == "0.077%"
    assert percent(0.0) == "0%" and percent(0.56) == "56%" and percent(0.01) == "1%"
    assert percent(3e-9) == "3e-07%"


def test_batch_line_reports_what_clip_dropped(tmp_path, em_map):
    path, c = em_map
    assert 0.3 < c["fraction"] < 0.9
    r = batch(["--volume", path, "--count", "500", "--orient", "NONE"], tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    line = next(x for x in r.stdout.splitlines() if x.startswith("ptree batch: em Glyphs:"))
    assert _expected_text(c) in line
    assert "Negatives: Absolute or Importance: Contour level keeps them" in line
    r = batch(["--volume", path, "--count", "500", "--orient", "NONE", "--negatives", "ABS"],
              tmp_path)
    assert r.returncode == 0 and "clipped" not in r.stdout, r.stdout + r.stderr[-2000:]
    r = batch(["--volume", path, "--count", "500", "--orient", "NONE", "--importance",
               "CONTOUR", "--contour-sigma", "1.5"], tmp_path)
    assert r.returncode == 0 and "500 glyphs" in r.stdout and "clipped" not in r.stdout, \
        r.stderr[-2000:]


def test_batch_negatives_error_names_the_cli_flag(tmp_path, em_map):
    path, _ = em_map
    r = batch(["--volume", path, "--count", "50", "--orient", "NONE", "--negatives", "ERROR"],
              tmp_path)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    err = r.stderr.strip().splitlines()[-1]
    assert err.startswith("ptree batch: error: ") and "negative entries" in err, err
    assert "use --negatives ABS or CLIP" in err and "negatives='ABS'" not in err, err


def _volume(path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    vol = bpy.data.volumes.new("em")
    vol.filepath = path
    obj = bpy.data.objects.new("em", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def test_panel_figures_show_what_clip_dropped(em_map):
    path, c = em_map
    _volume(path)
    p = bpy.context.scene.ptree
    assert bpy.ops.ptree.scatter_glyphs(count=400, orient="NONE") == {'FINISHED'}
    assert p.stat_clipped_voxels == c["voxels"]
    assert p.stat_clipped_fraction == pytest.approx(c["fraction"])
    assert p.stat_clipped_mass == pytest.approx(c["mass"])
    # the cached tree reports it again; ABS and the contour level drop nothing: figures clear
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE") == {'FINISHED'}
    assert p.stat_clipped_voxels == c["voxels"] and p.stat_cached
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE", negatives="ABS") == {'FINISHED'}
    assert p.stat_clipped_voxels == 0 and p.stat_clipped_mass == 0.0
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="NONE", importance="CONTOUR",
                                        contour_sigma=1.0) == {'FINISHED'}
    assert p.stat_clipped_voxels == 0
    assert (p.importance, p.contour_sigma) == ("CONTOUR", 1.0)      # written back


def test_operator_info_report_says_what_clip_dropped(tmp_path, em_map):
    path, c = em_map
    code = f"""
import bpy, os, sys
import ptree_addon
bpy.ops.wm.read_factory_settings(use_empty=True)
ptree_addon.register()
vol = bpy.data.volumes.new("em"); vol.filepath = {path!r}
obj = bpy.data.objects.new("em", vol); bpy.context.scene.collection.objects.link(obj)
bpy.context.view_layer.objects.active = obj
print("RESULT", bpy.ops.ptree.scatter_glyphs(count=200, orient="NONE"))
sys.stdout.flush(); os._exit(0)
"""
    r = run_py(["-c", code], tmp_path)
    assert "RESULT {'FINISHED'}" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    info = [x for x in (r.stdout + r.stderr).splitlines() if "200 glyphs" in x]
    assert info and _expected_text(c) in info[0], r.stdout[-2000:]
