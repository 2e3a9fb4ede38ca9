"""Make docs/panel.png in a real Blender 5.2 window (Xvfb): the plume, a scatter and a slice with
the panel's defaults (5000 glyphs each, Auto size), the sidebar on the Glyphs tab; the ready
file gives each output's auto size. Run by hand:

    REAL_BLENDER_DISPLAY=57 ../shared/tools/real-blender gui-start -P tests/blender/realblender_panel_shot.py
    (then dismiss the splash and click the Glyphs tab with `real-blender xdo`, and `real-blender shot`)
"""
import bpy, sys, os
sys.path.insert(0, os.getcwd())
import ptree_addon
ptree_addon.register()
VDB = os.path.join(os.getcwd(), "blend_examples", "plume.vdb")

def setup():
    for o in list(bpy.data.objects):
        bpy.data.objects.remove(o)
    vol = bpy.data.volumes.new("plume"); vol.filepath = VDB
    obj = bpy.data.objects.new("plume", vol); bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj; obj.select_set(True)
    bpy.app.timers.register(act, first_interval=1.5)
    return None

def act():
    win = bpy.context.window_manager.windows[0]
    for area in win.screen.areas:
        if area.type == 'VIEW_3D':
            sp = area.spaces[0]
            sp.show_region_ui = True
            for r in area.regions:
                if r.type == 'UI':
                    try:
                        r.active_panel_category = "Glyphs"
                    except Exception as e:
                        print("category", e)
            with bpy.context.temp_override(window=win, area=area):
                obj = bpy.data.objects["plume"]
                bpy.context.view_layer.objects.active = obj
                for o in bpy.data.objects:
                    o.select_set(o == obj)
                print(bpy.ops.ptree.scatter_glyphs())           # the defaults: 5000 glyphs
                print(bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.4))
                main = [r for r in area.regions if r.type == 'WINDOW'][0]
                with bpy.context.temp_override(window=win, area=area, region=main):
                    bpy.ops.view3d.view_selected()
    sizes = {o.name: round(o["ptree_auto_size"], 4) for o in bpy.data.objects
             if o.get("ptree_output")}
    open("/tmp/ptree_panel_shot_ready", "w").write(f"ok {sizes} "
                                                   f"{max(bpy.data.objects['plume'].dimensions)}")
    return None

bpy.app.timers.register(setup, first_interval=0.5)
