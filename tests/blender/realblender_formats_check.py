"""Run inside a real Blender: install the packaged extension (its bundled wheels with it), then
read a volume of every scientific format through the installed add-on and scatter the MRC map
with the File source. Exit 0 when every check holds, 1 otherwise (messages on stdout).

    blender -b --factory-startup -P tests/blender/realblender_formats_check.py -- ZIP MAP FILE...
"""
import importlib
import os
import sys
import tempfile
import traceback

import bpy
import numpy as np


ZIP, MAP, *OTHERS = sys.argv[sys.argv.index("--") + 1:]
# Add volume writes an unsaved scene's .vdb under the temp folder: the test's own, beside the zip
tempfile.tempdir = os.path.dirname(os.path.abspath(ZIP))
LIBS = ("mrcfile", "nibabel", "tifffile", "pydicom")
failures = []


def check(name, fn):
    try:
        fn()
        print(f"PASS {name}")
    except Exception:
        failures.append(name)
        print(f"FAIL {name}\n{traceback.format_exc()}")


def install():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    r = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default",
                                                  enable_on_install=True)
    assert r == {'FINISHED'}, r
    assert hasattr(bpy.types.Scene, "ptree")
    print(f"INFO python {sys.version.split()[0]} numpy {np.__version__} blender "
          f"{bpy.app.version_string}")


def addon():
    name = next(m for m in bpy.context.preferences.addons.keys() if m.endswith("ptree_addon"))
    return importlib.import_module(name)


def part(module: str):
    """A module of the installed add-on (imported if the add-on's register did not)."""
    return importlib.import_module(addon().__name__ + "." + module)


def scatter_map():
    p = bpy.context.scene.ptree
    p.source = "FILE"
    p.file_path = MAP
    assert bpy.ops.ptree.scatter_glyphs(count=500, orient="GRADIENT") == {'FINISHED'}
    out = [o for o in bpy.data.objects if o.get("ptree_output")]
    assert len(out) == 1 and len(out[0].data.vertices) == 500, out
    g = addon().io.formats.read(MAP)
    co = np.empty(3 * 500, np.float32)
    out[0].data.vertices.foreach_get("co", co)
    x = np.c_[co.reshape(-1, 3), np.ones(500)] @ np.linalg.inv(g.index_to_world).T
    j = np.clip(np.floor(x[:, :3]).astype(int), 0, np.array(g.shape) - 1)
    assert np.all(g.values[j[:, 0], j[:, 1], j[:, 2]] > 0), "glyphs in empty voxels"


def add_volume():
    """Add volume: the map (and a sheared NIfTI, if given) as Blender volume objects whose grids
    Blender 5.2 loads on the file's lattice; one object however often it is scattered."""
    import tempfile
    mod = addon()
    p = bpy.context.scene.ptree
    p.source, p.file_path, p.add_volume, p.unit_scale = "FILE", MAP, True, 0.1
    assert bpy.ops.ptree.scatter_glyphs(count=300) == {'FINISHED'}
    assert bpy.ops.ptree.scatter_glyphs(count=300) == {'FINISHED'}          # replaces, no twin
    vols = [o for o in bpy.data.objects if o.get("ptree_volume_of")]
    assert len(vols) == 1 and len(bpy.data.volumes) == 1, vols
    vol = vols[0]
    grid = vol.data.grids["density"]
    assert vol.data.grids.is_loaded and grid.data_type == 'FLOAT', grid.data_type
    g = mod.io.formats.read(MAP)
    want = np.diag([0.1, 0.1, 0.1, 1]) @ mod.io.vdb_write.vdb_affine(g.index_to_world)
    got = np.array(vol.matrix_world) @ np.array(grid.matrix_object)
    assert np.allclose(got, want, atol=1e-5), (got, want)
    print(f"INFO volume {vol.name}: {bpy.path.abspath(vol.data.filepath)}")
    sheared = [f for f in OTHERS if f.endswith((".nii", ".nii.gz"))]
    for path in sheared:
        p.file_path = path
        assert bpy.ops.ptree.scatter_glyphs(count=300) == {'FINISHED'}
        o = next(o for o in bpy.data.objects if o.get("ptree_volume_of") ==
                 "FILE:" + part("blender.read.sources").file_label(path))
        gn = mod.io.formats.read(path)
        got = np.array(o.matrix_world) @ np.array(o.data.grids["density"].matrix_object)
        want = np.diag([0.1, 0.1, 0.1, 1]) @ mod.io.vdb_write.vdb_affine(gn.index_to_world)
        assert np.allclose(got, want, atol=1e-5), (got, want)
        bpy.data.objects.remove(o)
    # Cycles, with and without the volume object: measured, not asserted here. Debian's 5.2
    # Cycles draws no volume at all (a plain .vdb neither: its build has no NanoVDB), and
    # Workbench and EEVEE need a window (EGL): realblender_volume_render_check.py renders them
    glyphs = next(o for o in bpy.data.objects if o.get("ptree_source") == "FILE:" +
                  part("blender.read.sources").file_label(MAP) and o.get("ptree_output"))
    out = tempfile.mkdtemp(prefix="ptree_vol_")
    pix = []
    for hide in (False, True):
        vol.hide_render = hide
        path = part("blender.service.render").workbench(bpy.context, glyphs, os.path.join(
            out, f"hide{int(hide)}.png"), resolution=(64, 48), engine="CYCLES", samples=4)
        img = bpy.data.images.load(path)
        pix.append(np.array(img.pixels[:]).reshape(48, 64, 4)[..., :3])
    vol.hide_render = False
    diff = float(np.abs(pix[0] - pix[1]).mean())
    print(f"INFO Cycles render with/without the volume object: mean |difference| {diff:.4f}")


def bundled():
    """The libraries came from the wheels the extension installed."""
    site = bpy.utils.user_resource('EXTENSIONS', path=".local")
    for name in LIBS:
        m = importlib.import_module(name)
        print(f"INFO {name} {getattr(m, '__version__', '?')} {m.__file__}")
        assert os.path.realpath(m.__file__).startswith(os.path.realpath(site)), \
            (name, m.__file__, site)


def every_format():
    formats = addon().io.formats
    for path in [MAP] + OTHERS:
        g = formats.read(path)
        assert g.values.dtype == np.float32 and g.values.size and np.isfinite(g.values).all()
        print(f"INFO read {os.path.basename(path)}: {formats.describe_grid(g)}")


check("install the extension zip (wheels included)", install)
check("scatter an MRC map with the File source", scatter_map)
check("add the map as a volume object (loads, placed, one)", add_volume)
check("the format libraries are the bundled wheels", bundled)
check("read every format through the installed add-on", every_format)
print("FAILURES", failures)
sys.stdout.flush()
os._exit(1 if failures else 0)
