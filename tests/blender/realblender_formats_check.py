"""Run inside a real Blender: install the packaged extension (its bundled wheels with it), then
read a volume of every scientific format through the installed add-on and scatter the MRC map
with the File source. Exit 0 when every check holds, 1 otherwise (messages on stdout).

    blender -b --factory-startup -P tests/blender/realblender_formats_check.py -- ZIP MAP FILE...
"""
import importlib
import os
import sys
import traceback

import bpy
import numpy as np

ZIP, MAP, *OTHERS = sys.argv[sys.argv.index("--") + 1:]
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
check("the format libraries are the bundled wheels", bundled)
check("read every format through the installed add-on", every_format)
print("FAILURES", failures)
sys.stdout.flush()
os._exit(1 if failures else 0)
