"""Make docs/example_quick_smoke.png in a real Blender (Cycles; the chroot's Blender has no GL in
-b, so no Workbench): Object > Quick Effects > Quick Smoke on the default cube, baked 30 frames
at resolution 48 (OpenVDB cache), saved beside CACHE, then, at frame 24, the domain selected as the Volume source
and 8000 arrows along its velocity, as `--object "Smoke Domain"` does in the batch:

    ../shared/tools/real-blender blender -b --factory-startup -P tests/benchmarks/quick_smoke_picture.py -- OUT.png CACHE_DIR
"""
import os
import sys

import bpy

OUT, CACHE = sys.argv[sys.argv.index("--") + 1:][:2]
sys.path.insert(0, os.getcwd())
bpy.ops.wm.read_homefile(use_empty=False)
cube = bpy.data.objects["Cube"]
bpy.context.view_layer.objects.active = cube
cube.select_set(True)
bpy.ops.object.quick_smoke()
dom = bpy.context.active_object
d = next(m for m in dom.modifiers if m.type == 'FLUID').domain_settings
d.cache_type = 'ALL'
d.cache_directory = CACHE
d.cache_frame_start, d.cache_frame_end = 1, 30
d.resolution_max = 48
bpy.context.scene.frame_end = 30
with bpy.context.temp_override(object=dom, active_object=dom):
    assert bpy.ops.fluid.bake_data() == {'FINISHED'}
bpy.context.scene.frame_set(24)
# the batch scatters in the opened scene (without one it starts an empty scene)
blend = os.path.join(os.path.dirname(os.path.abspath(CACHE)), "quick_smoke.blend")
name = dom.name
bpy.ops.wm.save_as_mainfile(filepath=blend)
bpy.ops.wm.open_mainfile(filepath=blend)

from ptree_addon.app import batch  # noqa: E402
code = batch.main(["--object", name, "--count", "8000", "--orient", "VECTOR", "--engine",
                   "CYCLES", "--render", os.path.abspath(OUT)])
sys.stdout.flush()
os._exit(code)
