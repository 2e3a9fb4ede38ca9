"""Run inside a real Blender: install the packaged extension, scatter an animated output over a
volume sequence, add a camera, save. The saved file is then rendered by a second Blender with
``-f A -f B`` (tests/blender/test_real_blender.py), which must give two different frames.

    blender -b --factory-startup -P tests/blender/realblender_anim_check.py -- ZIP SEQ_0001 OUT.blend [FRAMES [bake]]

FRAMES (default 6): the sequence's length, and the scene's frame range 1..FRAMES. ``bake``:
Bake glyph animation before saving (the frames then play without the add-on).
"""
import sys

import bpy

ARGS = sys.argv[sys.argv.index("--") + 1:]
ZIP, FIRST, OUT = ARGS[:3]
FRAMES = int(ARGS[3]) if len(ARGS) > 3 else 6
BAKE = len(ARGS) > 4 and ARGS[4] == "bake"
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.extensions.package_install_files(filepath=ZIP, repo="user_default",
                                              enable_on_install=True)
assert r == {'FINISHED'}, r
sc = bpy.context.scene
sc.frame_start, sc.frame_end = 1, FRAMES
sc.frame_set(1)
vol = bpy.data.volumes.new("Seq")
vol.filepath = FIRST
vol.is_sequence = True
vol.frame_duration, vol.frame_start, vol.frame_offset = FRAMES, 1, 0
obj = bpy.data.objects.new("Seq", vol)
sc.collection.objects.link(obj)
bpy.context.view_layer.objects.active = obj
assert bpy.ops.ptree.scatter_glyphs(count=400, animate=True, glyph_size=0.15) == {"FINISHED"}
cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
sc.collection.objects.link(cam)
cam.location = (0.8, -2.6, 0.8) if FRAMES <= 6 else (1.2, -3.6, 1.2)
cam.rotation_euler = (1.57, 0.0, 0.0)
sc.camera = cam
sc.render.engine = 'CYCLES'        # Workbench needs EGL, which -b here has not; Cycles runs on CPU
sc.cycles.samples = 4
sc.cycles.device = 'CPU'
world = bpy.data.worlds.new("W")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Strength"].default_value = 3.0
sc.world = world
sc.render.resolution_x, sc.render.resolution_y = 160, 120
sc.render.image_settings.file_format = 'PNG'
if BAKE:
    assert bpy.ops.ptree.bake_glyph_animation() == {"FINISHED"}
bpy.ops.wm.save_as_mainfile(filepath=OUT)
out = next(o for o in bpy.data.objects if o.get("ptree_output"))
print("NOTE", out.get("ptree_playback"))            # written on the object as it is saved
print("SAVED", OUT)
sys.stdout.flush()
