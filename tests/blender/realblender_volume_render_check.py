"""Run in a real Blender window (Xvfb: Workbench and EEVEE need its GL context): the add-on from
this checkout scatters an MRC map with Add volume on, then the scene is rendered with each
engine with and without the add-on's volume object; the mean absolute pixel difference says
whether the engine draws the data. Writes JSON to OUT and quits.

    real-blender gui-start -P tests/blender/realblender_volume_render_check.py -- MAP OUT.json
"""
import json
import os
import sys
import tempfile
import traceback

import bpy
import numpy as np

MAP, OUT = sys.argv[sys.argv.index("--") + 1:][:2]
# Add volume writes an unsaved scene's .vdb under the temp folder: the test's own, beside OUT
tempfile.tempdir = os.path.dirname(os.path.abspath(OUT))
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def run():
    sys.path.insert(0, ROOT)
    import glob
    # the bundled pure-Python wheels, imported from the .whl files themselves (zipimport)
    sys.path[:0] = sorted(glob.glob(os.path.join(ROOT, "ptree_addon", "wheels", "*.whl")))
    import ptree_addon
    from ptree_addon.blender.service import render
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    p = bpy.context.scene.ptree
    p.source, p.file_path, p.add_volume, p.unit_scale = "FILE", MAP, True, 0.1
    assert bpy.ops.ptree.scatter_glyphs(count=300, glyph_size=0.005) == {'FINISHED'}
    vol = next(o for o in bpy.data.objects if o.get("ptree_volume_of"))
    glyphs = next(o for o in bpy.data.objects if o.get("ptree_output"))
    sc = bpy.context.scene
    res = {"blender": bpy.app.version_string, "diff": {}}
    folder = os.path.dirname(os.path.abspath(OUT))
    for engine in ("WORKBENCH", "EEVEE", "CYCLES"):
        pix = []
        for hide in (False, True):
            vol.hide_render = hide
            path = os.path.join(folder, f"volume_{engine.lower()}_{int(hide)}.png")
            render.workbench(bpy.context, glyphs, path, resolution=(96, 72),
                             engine="CYCLES" if engine == "CYCLES" else "WORKBENCH",
                             samples=4)
            if engine == "EEVEE":      # framed and lit as above, then EEVEE renders it
                try:
                    sc.render.engine = 'BLENDER_EEVEE'
                except TypeError:      # 4.2-4.5 named it EEVEE Next
                    sc.render.engine = 'BLENDER_EEVEE_NEXT'
                sc.render.filepath = path
                bpy.ops.render.render(write_still=True)
            img = bpy.data.images.load(path)
            pix.append(np.array(img.pixels[:]).reshape(72, 96, 4)[..., :3])
        res["diff"][engine] = float(np.abs(pix[0] - pix[1]).mean())
    vol.hide_render = False
    return res


try:
    result = run()
except Exception:
    result = {"error": traceback.format_exc()}
with open(OUT, "w") as f:
    json.dump(result, f)
sys.stdout.flush()
os._exit(0)
