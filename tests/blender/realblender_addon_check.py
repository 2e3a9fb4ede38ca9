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


def _size(obj):
    # the installed extension's own nodes module (bl_ext.user_default.ptree_addon...)
    nodes = next(m for n, m in sys.modules.items() if n.endswith("ptree_addon.blender.draw.nodes"))
    mod = next(m for m in obj.modifiers if m.type == 'NODES')
    return nodes.modifier_inputs(mod)["Size"]


def _centre():
    vol = bpy.data.objects["plume"]
    return np.array(vol.matrix_world.translation) + np.mean(
        [list(c) for c in vol.bound_box], axis=0)


def auto_size():
    assert bpy.ops.ptree.scatter_glyphs(count=5000, orient="VECTOR") == {'FINISHED'}
    p, sc, sl = bpy.context.scene.ptree, outputs("SCATTER")[0], outputs("SLICE")[0]
    extent = max(bpy.data.objects["plume"].dimensions)
    assert p.glyph_size_auto and extent / 200 <= _size(sc) <= extent / 20, (_size(sc), extent)
    assert abs(_size(sl) / _size(sc) - 1) > 0.05, (_size(sl), _size(sc))   # two sizes
    assert abs(_size(sc) / sc["ptree_auto_size"] - 1) < 1e-6
    assert abs(_size(sl) / sl["ptree_auto_size"] - 1) < 1e-6
    p.align_axis = "X"      # live look: each output keeps its own size (the panel shows one)
    assert abs(_size(sc) - sc["ptree_auto_size"]) < 1e-7, (_size(sc), _size(sl))
    assert abs(_size(sl) - sl["ptree_auto_size"]) < 1e-7, (_size(sc), _size(sl))
    p.glyph_size = 0.2
    assert not p.glyph_size_auto and abs(_size(sc) - 0.2) < 1e-7
    p.glyph_size_auto = True                # back on: each output's own at once
    assert abs(_size(sc) - sc["ptree_auto_size"]) < 1e-7
    assert abs(_size(sl) - sl["ptree_auto_size"]) < 1e-7
    p.align_axis = 'Z'


def plane_slice():
    c = _centre()
    tilt = bpy.data.objects.new("Tilt", None)
    bpy.context.scene.collection.objects.link(tilt)
    tilt.location, tilt.rotation_euler = c, (np.radians(30), 0.0, 0.0)
    bpy.context.view_layer.update()
    assert bpy.ops.ptree.glyph_slice(plane_object="Tilt", count=300) == {'FINISHED'}
    sl = outputs("SLICE")[0]
    n = np.array(tilt.matrix_world.to_3x3().col[2])
    d = (positions(sl) - np.array(tilt.matrix_world.translation)) @ n
    assert len(d) == 300 and np.abs(d).max() < 1e-4 * max(bpy.data.objects["plume"].dimensions)
    bpy.context.scene.ptree.plane_object = None


def region():
    c = _centre()
    bpy.ops.mesh.primitive_cube_add(size=1.0, location=tuple(c))
    box = bpy.context.active_object
    box.name = "Box"
    bpy.context.view_layer.objects.active = bpy.data.objects["plume"]
    assert bpy.ops.ptree.scatter_glyphs(count=400, region_object="Box") == {'FINISHED'}
    p = positions(outputs("SCATTER")[0])
    assert len(p) == 400 and np.all(np.abs(p - c) <= 0.5 + 1e-5), p.min(0)
    bpy.context.scene.ptree.region = 'VOLUME'


def legend_contour():
    assert bpy.ops.ptree.add_legend() == {'FINISHED'}
    assert any(o.get("ptree_legend") for o in bpy.data.objects)
    assert bpy.ops.ptree.scatter_glyphs(count=300, importance="CONTOUR",
                                        contour_sigma=1.0) == {'FINISHED'}
    assert len(outputs("SCATTER")[0].data.vertices) == 300
    bpy.context.scene.ptree.importance = 'VALUE'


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
                 ("auto_size", auto_size), ("plane_slice", plane_slice), ("region", region),
                 ("legend_contour", legend_contour), ("save_reopen", save_reopen),
                 ("bad_file", bad_file)):
    check(name, fn)
try:
    bpy.ops.extensions.package_uninstall(repo_index=bpy.context.preferences.extensions.repos
                                         .find("user_default"), pkg_id="ptree_addon")
except Exception as e:      # clean-up only
    print("uninstall:", e)
print("REAL BLENDER", bpy.app.version_string, "failures:", failures)
sys.stdout.flush()
os._exit(1 if failures else 0)
