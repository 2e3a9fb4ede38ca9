"""Run inside a real Blender: install the packaged extension, scatter, slice, save, reopen,
and fail cleanly on a bad file. Exit 0 when every check holds, 1 otherwise (messages on stdout).

    blender -b --factory-startup -P tests/blender/realblender_addon_check.py -- ZIP VDB OUTDIR
"""
import os
import sys
import traceback

import bpy
import numpy as np

ZIP, VDB, OUT = sys.argv[sys.argv.index("--") + 1:][:3]
failures = []


def check(name, fn):
    try:
        fn()
        print(f"PASS {name}")
    except Exception:
        failures.append(name)
        print(f"FAIL {name}\n{traceback.format_exc()}")


def volume():
    vol = bpy.data.volumes.new("plume")
    vol.filepath = VDB
    obj = bpy.data.objects.new("plume", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def outputs(role=None):
    return [o for o in bpy.data.objects if o.get("ptree_output")
            and (role is None or o["ptree_output"] == role)]


def instance_count(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    return sum(1 for i in dg.object_instances
               if i.is_instance and i.parent and i.parent.original == obj)


def positions(obj):
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def install():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    r = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default",
                                                  enable_on_install=True)
    assert r == {'FINISHED'}, r
    assert hasattr(bpy.types.Scene, "ptree")


def scatter():
    obj = volume()
    assert bpy.ops.ptree.scatter_glyphs(count=500, orient="VECTOR") == {'FINISHED'}
    out = outputs()
    assert len(out) == 1 and instance_count(out[0]) == 500
    bb = np.array([list(c) for c in obj.bound_box])
    p = positions(out[0])
    assert np.all(p >= bb.min(0) - 1e-5) and np.all(p <= bb.max(0) + 1e-5)


def slice_():
    assert bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.3, count=200) \
        == {'FINISHED'}
    sl = outputs("SLICE")[0]
    assert len(sl.data.vertices) == 200 and np.ptp(positions(sl)[:, 2]) == 0.0


def save_reopen():
    p = {o.name: positions(o).copy() for o in outputs()}
    path = os.path.join(OUT, "real.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    for o in outputs():
        np.testing.assert_array_equal(positions(o), p[o.name])
        assert instance_count(o) == len(p[o.name])


def bad_file():
    # A copy cut short (an interrupted transfer). Not garbage after the magic number: Blender
    # 5.2's own reader, which runs at the depsgraph update after the operator whatever the
    # add-on does, allocates 20 GB for a version field of 0xffffffff and 9 GB for a few
    # scrambled header bytes (measured); the CI machine was out of memory with that.
    bad = os.path.join(OUT, "bad.vdb")
    with open(VDB, "rb") as f:
        whole = f.read()
    with open(bad, "wb") as f:
        f.write(whole[:len(whole) // 2])
    obj = volume()
    obj.data.filepath = bad
    n = len(bpy.data.objects), len(bpy.data.meshes)
    try:
        bpy.ops.ptree.scatter_glyphs(count=10)
    except RuntimeError as e:
        assert "bad.vdb" in str(e), str(e)
    else:
        raise AssertionError("no error for a corrupt file")
    assert (len(bpy.data.objects), len(bpy.data.meshes)) == n


for name, fn in (("install", install), ("scatter", scatter), ("slice", slice_),
                 ("save_reopen", save_reopen), ("bad_file", bad_file)):
    check(name, fn)
try:
    bpy.ops.extensions.package_uninstall(repo_index=bpy.context.preferences.extensions.repos
                                         .find("user_default"), pkg_id="ptree_addon")
except Exception as e:      # clean-up only
    print("uninstall:", e)
print("REAL BLENDER", bpy.app.version_string, "failures:", failures)
sys.stdout.flush()
os._exit(1 if failures else 0)
