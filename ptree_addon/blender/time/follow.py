"""A slice on a plane object follows it: when the plane object (or the volume) moves, its slice
is redrawn, at most every ``THROTTLE`` seconds, like the live slider.

A slice made on a plane object keeps the object and the placement it was drawn at
(``remember``). A ``depsgraph_update_post`` handler compares that placement with the current
one; a changed one is redrawn by the scatter service at once, or by a one-shot timer when the
last redraw was less than ``THROTTLE`` ago (so the final position is always drawn). The
handler never raises: an error goes to the console and onto the output
(``ptree_plane_error``), and the slice stays where it was until the plane moves again.
"""
import time
from types import SimpleNamespace

import bpy
from bpy.app.handlers import persistent

from ...core.errors import PTreeError
from ..draw import output
from ..service.plane_stamp import (ERROR_PROP, PLANE_PROP, STAMP_PROP, due, following,
                                   placement_stamp)

THROTTLE = 0.1                      # seconds between redraws while a plane moves
_state = {"last": 0.0, "pending": False, "busy": False}


def redraw(obj, scene) -> bool:
    """Redraw one following slice from the panel's settings on its own plane and volume;
    False (and the reason on the output) when it cannot be drawn there."""
    from ..service import scatter
    from ..read import sources
    plane, volume = obj[PLANE_PROP], output.source_object(obj)
    context = SimpleNamespace(scene=scene, active_object=volume, window_manager=None,
                              view_layer=getattr(bpy.context, "view_layer", None))
    try:
        v = scatter.scene_values(scene)
        v["plane_object"] = plane
        if sources.resolve(context, scatter.checked(v)).ident != obj.get("ptree_source"):
            return False                   # the panel now shows another source: leave it
        scatter.scatter(context, v, "SLICE", store=False)
        return True
    except PTreeError as e:
        obj[ERROR_PROP] = str(e)
        obj[STAMP_PROP] = placement_stamp(plane, volume)       # retried when the plane moves again
        print(f"ptree: slice on {plane.name!r} not updated: {e}")
        return False


def update(scene=None) -> int:
    """Redraw every following slice whose plane moved; how many were redrawn."""
    scene = scene if scene is not None else bpy.context.scene
    done = 0
    _state["busy"] = True
    try:
        for obj in following(scene):
            if due(obj) and redraw(obj, scene):
                done += 1
    finally:
        _state["busy"] = False
        _state["last"] = time.monotonic()
    return done


def _deferred():
    """The throttle's timer: the wait is over, redraw what moved meanwhile."""
    _state["pending"] = False
    try:
        update(bpy.context.scene)
    except Exception as e:       # noqa: BLE001  (a timer that raises is dropped noisily)
        print(f"ptree: following plane objects failed: {type(e).__name__}: {e}")
    return None


@persistent
def on_depsgraph_update(scene, depsgraph=None):
    """The handler: redraw moved planes' slices now, or after the throttle. Never raises."""
    try:
        if _state["busy"] or scene is None:
            return
        if not any(due(o) for o in following(scene)):
            return
        wait = THROTTLE - (time.monotonic() - _state["last"])
        if wait > 0:
            if not _state["pending"]:
                _state["pending"] = True
                bpy.app.timers.register(_deferred, first_interval=wait)
            return
        update(scene)
    except Exception as e:       # noqa: BLE001  (a handler that raises breaks Blender's loop)
        print(f"ptree: following plane objects failed: {type(e).__name__}: {e}")


def register():
    handlers = bpy.app.handlers.depsgraph_update_post
    if on_depsgraph_update not in handlers:
        handlers.append(on_depsgraph_update)


def unregister():
    handlers = bpy.app.handlers.depsgraph_update_post
    while on_depsgraph_update in handlers:
        handlers.remove(on_depsgraph_update)
    if bpy.app.timers.is_registered(_deferred):
        bpy.app.timers.unregister(_deferred)
    _state.update(pending=False, busy=False)
