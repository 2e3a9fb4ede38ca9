"""Run inside a real Blender: install the packaged extension, bake a Mantaflow smoke in a turned,
non-uniformly scaled domain whose mesh is off its origin, select the domain and scatter from its
cache (frame 1, then following the timeline to frame 3), and write where the glyphs are, in the
domain's cell coordinates, beside the emitter's, as JSON (tests/blender/test_real_blender.py).

    blender -b --factory-startup -P tests/blender/realblender_domain_check.py -- ZIP CACHE OUT.json
"""
import json
import sys

import bpy
import mathutils
import numpy as np

ZIP, CACHE, OUT = sys.argv[sys.argv.index("--") + 1:][:3]
RES, N = 32, 20000
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default",
                                              enable_on_install=True)
assert r == {'FINISHED'}, r
sc = bpy.context.scene
sc.frame_start, sc.frame_end = 1, 3
bpy.ops.mesh.primitive_cube_add(size=2, location=(3, -1, 1))
dom = bpy.context.active_object
for v in dom.data.vertices:
    v.co.x += 0.5                       # the mesh off the object's origin
dom.scale = (1.2, 2.0, 1.5)
dom.rotation_euler = (0.2, 0.1, 0.7)
m = dom.modifiers.new("Fluid", "FLUID")
m.fluid_type = 'DOMAIN'
d = m.domain_settings
d.domain_type = 'GAS'
d.resolution_max = RES
d.cache_type = 'ALL'
d.cache_data_format = 'OPENVDB'
d.cache_directory = CACHE
d.cache_frame_start, d.cache_frame_end = 1, 3
bpy.context.view_layer.update()
local_emitter = mathutils.Vector((0.9, -0.3, -0.5))
bpy.ops.mesh.primitive_uv_sphere_add(radius=0.15, location=dom.matrix_world @ local_emitter)
flow = bpy.context.active_object
f = flow.modifiers.new("Fluid", "FLUID")
f.fluid_type = 'FLOW'
f.flow_settings.flow_type = 'SMOKE'
f.flow_settings.flow_behavior = 'INFLOW'
bpy.context.view_layer.objects.active = dom
with bpy.context.temp_override(object=dom, active_object=dom):
    assert bpy.ops.fluid.bake_data() == {'FINISHED'}
for o in sc.objects:
    o.select_set(o == dom)
bpy.context.view_layer.objects.active = dom
sc.frame_set(1)

co = np.array([v.co for v in dom.data.vertices])
lo, size = co.min(axis=0), co.max(axis=0) - co.min(axis=0)


def cells_of(out):
    """The glyphs as (res-scaled) cell coordinates of the domain: its mesh box in [0, 1]^3."""
    p = np.empty(3 * len(out.data.vertices), np.float32)
    out.data.vertices.foreach_get("co", p)
    p = p.reshape(-1, 3).astype(np.float64)
    mw = np.array(out.matrix_world) @ np.c_[p, np.ones(len(p))].T
    local = (np.linalg.inv(np.array(dom.matrix_world)) @ mw)[:3].T
    return (local - lo) / size


res = {"emitter": ((np.array(local_emitter) - lo) / size).tolist()}
assert bpy.ops.ptree.scatter_glyphs(count=N, orient="NONE", animate=True) == {'FINISHED'}
out = [o for o in bpy.data.objects if o.get("ptree_output") == "SCATTER"][0]
c = cells_of(out)
res["frame1"] = {"count": len(c), "mean": c.mean(axis=0).tolist(), "std": c.std(axis=0).tolist(),
                 "min": c.min(axis=0).tolist(),
                 "max": c.max(axis=0).tolist()}
sc.frame_set(3)
out = [o for o in bpy.data.objects if o.get("ptree_output") == "SCATTER"][0]
c = cells_of(out)
res["frame3"] = {"count": len(c), "mean": c.mean(axis=0).tolist(), "std": c.std(axis=0).tolist(),
                 "min": c.min(axis=0).tolist(),
                 "max": c.max(axis=0).tolist()}
# the base resolution Blender gave the domain, to turn [0, 1] into cells (the installed add-on's)
from bl_ext.user_default.ptree_addon.blender.read import fluid_domain  # noqa: E402
res["base"] = [int(x) for x in fluid_domain.base_resolution(size * np.abs(np.array(dom.scale)),
                                                             RES)]
json.dump(res, open(OUT, "w"))
print("DOMAIN CHECK WRITTEN")
