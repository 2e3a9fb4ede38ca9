"""Run in a real Blender window started with --enable-event-simulate: a panel click on Scatter
glyphs (INVOKE) builds in a worker thread; Esc during the build cancels and leaves the scene
unchanged; a second click runs to the end. Writes a JSON verdict to the path after "--".

    blender --factory-startup --enable-event-simulate -P realblender_cancel_check.py -- VDB OUT
"""
import json
import os
import sys
import traceback

import bpy

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
VDB, OUT = sys.argv[sys.argv.index("--") + 1:][:2]
STATE = {}


def names():
    return sorted(o.name for o in bpy.data.objects)


def ctx():
    win = bpy.context.window_manager.windows[0]
    area = next(a for a in win.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    return win, bpy.context.temp_override(window=win, area=area, region=region)


def finish(error=None):
    if error:
        STATE["error"] = error
    with open(OUT, "w") as f:
        json.dump(STATE, f)
    bpy.ops.wm.quit_blender()


def guarded(fn):
    def wrapped():
        try:
            return fn()
        except Exception:
            finish(traceback.format_exc())
            return None
    return wrapped


@guarded
def start():
    import ptree_addon
    ptree_addon.register()
    win, c = ctx()
    with c:
        for o in list(bpy.data.objects):
            bpy.data.objects.remove(o)
        vol = bpy.data.volumes.new("big")
        vol.filepath = VDB
        obj = bpy.data.objects.new("big", vol)
        bpy.context.scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
        STATE["before"] = names()
        STATE["invoke"] = list(bpy.ops.ptree.scatter_glyphs('INVOKE_DEFAULT', True, count=500))
    win.event_simulate(type='ESC', value='PRESS')
    bpy.app.timers.register(after_cancel, first_interval=3.0)
    return None


@guarded
def after_cancel():
    STATE["after_cancel"] = names()
    win, c = ctx()
    with c:
        STATE["invoke2"] = list(bpy.ops.ptree.scatter_glyphs('INVOKE_DEFAULT', True, count=500))
    bpy.app.timers.register(after_finish, first_interval=1.0)
    return None


@guarded
def after_finish():
    # the cancelled build's thread may still be finishing beside this one: wait for the glyphs
    STATE["waits"] = STATE.get("waits", 0) + 1
    if "big Glyphs" not in names() and STATE["waits"] < 120:
        return 0.5
    STATE["after_finish"] = names()
    from ptree_addon.sampling import pipeline
    import threading
    STATE["cache"] = len(pipeline.CACHE)
    STATE["threads"] = [t.name for t in threading.enumerate()]
    p = bpy.context.scene.ptree
    STATE["figures"] = {"count": p.stat_count, "cached": p.stat_cached,
                        "build_ms": p.stat_build_ms}
    finish()
    return None


bpy.app.timers.register(start, first_interval=3.0)
