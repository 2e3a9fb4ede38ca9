"""Run in a real Blender *window* (undo needs one): scatter, undo, redo-less check, then a
failing scatter; writes a JSON verdict to the path after "--" and quits.

    blender --factory-startup -P tests/blender/realblender_undo_check.py -- VDB OUT.json
"""
import json
import os
import sys
import traceback

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
VDB, OUT = sys.argv[sys.argv.index("--") + 1:][:2]


def names():
    return sorted(o.name for o in bpy.data.objects)


STATE = {}


def _ctx():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
    return bpy.context.temp_override(window=win, area=area)


def _finish(error=None):
    if error:
        STATE["error"] = error
    with open(OUT, "w") as f:
        json.dump(STATE, f)
    bpy.ops.wm.quit_blender()


def step(fn):
    """Each step in its own event-loop turn, as separate user actions would be."""
    def wrapped():
        try:
            nxt = fn()
        except Exception:
            _finish(traceback.format_exc())
            return None
        if nxt is None:
            _finish()
        else:
            bpy.app.timers.register(step(nxt), first_interval=0.5)
        return None
    return wrapped


def setup():
    import ptree_addon
    ptree_addon.register()
    with _ctx():
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o)
        vol = bpy.data.volumes.new("plume")
        vol.filepath = VDB
        obj = bpy.data.objects.new("plume", vol)
        bpy.context.scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
        bpy.ops.ed.undo_push(message="volume added")
    STATE["before"] = names()
    return scatter


def scatter():
    with _ctx():
        # undo=True: what a click does; plain script calls push no undo step
        STATE["scatter"] = list(bpy.ops.ptree.scatter_glyphs('EXEC_DEFAULT', True, count=300))
    STATE["after"] = names()
    return undo


def undo():
    with _ctx():
        bpy.ops.ed.undo()
    STATE["undone"] = names()
    return redo


def redo():
    with _ctx():
        bpy.ops.ed.redo()
    STATE["redone"] = names()
    return None


bpy.app.timers.register(step(setup), first_interval=3.0)
