"""The packaged extension and the headless batch CLI, each in a fresh process of this bpy.

Subprocesses keep a fresh Blender per case (as a user's `blender -b` would be) and keep this
test process's registered add-on out of the way.
"""
import os
import subprocess
import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender.pictures import glyph_mask, png_rgb  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run_py(code_or_args, tmp_path, timeout=300):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender-user"),
               PYTHONPATH=ROOT)
    return subprocess.run([sys.executable] + code_or_args, cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def batch(args, tmp_path):
    return run_py(["-m", "ptree_addon.batch"] + args, tmp_path)


@pytest.fixture(scope="module")
def plume(tmp_path_factory):
    from ptree_addon.io import vdb
    sys.path.insert(0, ROOT)
    from blend_examples.make_examples import plume_fields
    d, v, h, o = plume_fields((24, 24, 40))
    path = tmp_path_factory.mktemp("vol") / "plume.vdb"
    vdb.write_vdb(str(path), {"density": d, "velocity": v}, voxel_size=h, origin=o)
    return str(path)


def test_extension_zip_installs_and_scatters(tmp_path, plume):
    sys.path.insert(0, os.path.join(ROOT, ".ci"))
    import build_extension
    zip_path = build_extension.build(str(tmp_path / "dist"))
    code = f"""
import bpy, sys
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.extensions.package_install_files(filepath={zip_path!r}, repo="user_default",
                                              enable_on_install=True)
assert r == {{'FINISHED'}}, r
assert "bl_ext.user_default.ptree_addon" in bpy.context.preferences.addons.keys()
vol = bpy.data.volumes.new("plume"); vol.filepath = {plume!r}
obj = bpy.data.objects.new("plume", vol); bpy.context.scene.collection.objects.link(obj)
bpy.context.view_layer.objects.active = obj
assert bpy.ops.ptree.scatter_glyphs(count=321, orient="VECTOR") == {{'FINISHED'}}
dg = bpy.context.evaluated_depsgraph_get()
n = sum(1 for i in dg.object_instances if i.is_instance and i.parent
        and i.parent.original.get("ptree_output"))
print("INSTANCES", n)
import sys; sys.stdout.flush()
import os; os._exit(0 if n == 321 else 3)
"""
    r = run_py(["-c", code], tmp_path)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "INSTANCES 321" in r.stdout
    # the add-on's code came from the installed zip, not this checkout
    assert (tmp_path / "blender-user").exists()


def test_batch_scatter_save_and_render(tmp_path, plume):
    out, png = tmp_path / "out.blend", tmp_path / "out.png"
    r = batch(["--volume", plume, "--count", "2000", "--orient", "VECTOR", "--out", str(out),
               "--render", str(png), "--resolution", "160", "120"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "2000 glyphs" in r.stdout and out.exists() and png.exists()
    # the picture shows glyphs: many pixels differ from the flat background (the corner)
    differs = glyph_mask(png_rgb(png))
    assert differs.mean() > 0.01, f"only {differs.mean():.4f} of the pixels show glyphs"
    # and they sit where the volume is: the middle third of the frame holds most of them
    w = differs.shape[1]
    mid = differs[:, w // 3: 2 * w // 3].sum()
    assert mid > 0.5 * differs.sum()


def test_batch_slice_and_reopen(tmp_path, plume):
    out = tmp_path / "slice.blend"
    r = batch(["--volume", plume, "--count", "500", "--slice", "Z=0.3", "--out", str(out)],
              tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    code = f"""
import bpy, numpy as np, os
bpy.ops.wm.open_mainfile(filepath={str(out)!r})
objs = [o for o in bpy.data.objects if o.get("ptree_output") == "SLICE"]
co = np.empty(3 * len(objs[0].data.vertices), np.float32)
objs[0].data.vertices.foreach_get("co", co)
z = co.reshape(-1, 3)[:, 2]
print("SLICE", len(objs), len(z), float(np.ptp(z)))
os._exit(0)
"""
    r = run_py(["-c", code], tmp_path)
    assert "SLICE 1 500 0.0" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]


def test_batch_image_stipple(tmp_path):
    img = bpy.data.images.new("stip", 40, 20, alpha=False)
    px = np.ones((20, 40, 4), np.float32)
    px[:, :10, :3] = 0.0          # dark left quarter: with --invert, every dot goes there
    img.pixels.foreach_set(px.ravel())
    path = str(tmp_path / "stip.png")
    img.filepath_raw = path
    img.file_format = 'PNG'
    img.save()
    bpy.data.images.remove(img)
    out = tmp_path / "stip.blend"
    r = batch(["--image", path, "--invert", "--count", "300", "--orient", "NONE",
               "--out", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "300 glyphs" in r.stdout


@pytest.mark.parametrize("args, code, message", [
    ([], 2, "one of the arguments"),
    (["--volume", "x.vdb", "--count", "0"], 2, "--count"),
    (["--volume", "x.vdb", "--slice", "Q=0.5"], 2, "AXIS=POSITION"),
    (["--volume", "x.vdb", "--pattern", "halton"], 2, "pattern"),
    (["--volume", "/nonexistent/x.vdb"], 1, "does not exist"),
    (["--object", "Nope"], 1, "no volume object or smoke domain 'Nope'"),
])
def test_batch_exit_codes(tmp_path, args, code, message):
    r = batch(args, tmp_path)
    assert r.returncode == code, (r.returncode, r.stderr[-2000:])
    assert message in r.stderr


def test_batch_data_errors_exit_1(tmp_path, plume):
    bad = tmp_path / "bad.vdb"
    bad.write_bytes(b"not a vdb at all")
    r = batch(["--volume", str(bad)], tmp_path)
    assert r.returncode == 1 and "bad.vdb" in r.stderr, r.stderr[-2000:]
    r = batch(["--volume", plume, "--grid", "temperature"], tmp_path)
    assert r.returncode == 1 and "temperature" in r.stderr, r.stderr[-2000:]
    r = batch(["--volume", plume, "--importance", "ISOSURFACE", "--iso-value", "50"], tmp_path)
    assert r.returncode == 1 and "iso" in r.stderr, r.stderr[-2000:]
