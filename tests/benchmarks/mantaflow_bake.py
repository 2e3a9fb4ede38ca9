"""Bake a small Mantaflow smoke to OpenVDB frames in a real Blender (the bpy wheel's Mantaflow fails):

    ../shared/tools/real-blender blender -b -P tests/benchmarks/mantaflow_bake.py -- OUT_DIR [RES [TIME_SCALE]]

TIME_SCALE < 1 slows the simulation per frame (Mantaflow's domain time scale), as a render at a
higher frame rate would: at 1.0 the smoke's centroid moves about half a glyph spacing (N = 4000)
per frame, at 0.25 about an eighth.

The frames land in OUT_DIR/data/fluid_data_####.vdb (24 frames, two inflows).
"""
# Bake a small Mantaflow smoke (gas) domain to OpenVDB frames: two inflows, so the density
# moves and merges (a stiffer case for coherence than one plume).
import bpy, sys, os
out = sys.argv[sys.argv.index("--") + 1]
rest = sys.argv[sys.argv.index("--") + 2:]
res = int(rest[0]) if rest else 32
time_scale = float(rest[1]) if len(rest) > 1 else 1.0
frames = 24
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
sc.frame_start, sc.frame_end = 1, frames
bpy.ops.mesh.primitive_cube_add(size=2, location=(0, 0, 1))
dom = bpy.context.active_object
m = dom.modifiers.new("Fluid", "FLUID"); m.fluid_type = 'DOMAIN'
d = m.domain_settings
d.domain_type = 'GAS'; d.resolution_max = res; d.time_scale = time_scale
d.cache_type = 'ALL'; d.cache_data_format = 'OPENVDB'
d.cache_directory = out
d.cache_frame_start, d.cache_frame_end = 1, frames
for x in (-0.45, 0.45):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.18, location=(x, 0.0, 0.35))
    flow = bpy.context.active_object
    f = flow.modifiers.new("Fluid", "FLUID"); f.fluid_type = 'FLOW'
    f.flow_settings.flow_type = 'SMOKE'; f.flow_settings.flow_behavior = 'INFLOW'
bpy.context.view_layer.objects.active = dom
with bpy.context.temp_override(object=dom, active_object=dom):
    bpy.ops.fluid.bake_data()
print("BAKED", sorted(os.listdir(os.path.join(out, "data")))[:3])
