"""What a slice on a plane object remembers of it: the plane, and the plane's and the volume's
placement it was drawn at (``remember``, called by the scatter when it writes a slice), so
``time.follow`` can tell when to redraw it (``due``)."""
import bpy

from ..draw import output

PLANE_PROP = "ptree_plane_object"   # on a slice output: the plane object it follows
STAMP_PROP = "ptree_plane_stamp"    # the plane's and the volume's matrices it was drawn at
ERROR_PROP = "ptree_plane_error"    # why the last redraw failed


def placement_stamp(plane, volume) -> list:
    """The plane's and the volume's world matrices, flat: what a redraw compares."""
    out = [float(x) for row in plane.matrix_world for x in row]
    if volume is not None:
        out += [float(x) for row in volume.matrix_world for x in row]
    return out


def remember(obj, pl) -> None:
    """Called when a scatter is written: a slice on a plane object follows it from now on."""
    plane = pl.values.get("plane_object") if pl.role == "SLICE" else None
    if plane is not None:
        obj[PLANE_PROP] = plane
        obj[STAMP_PROP] = placement_stamp(plane, pl.source.obj)
        if ERROR_PROP in obj:
            del obj[ERROR_PROP]
    elif pl.role == "SLICE":
        for key in (PLANE_PROP, STAMP_PROP, ERROR_PROP):
            if key in obj:
                del obj[key]


def following(scene=None) -> list:
    """The slice outputs that follow a plane object (in ``scene``, when given)."""
    out = []
    for o in bpy.data.objects:
        if o.get("ptree_output") != "SLICE" or not isinstance(o.get(PLANE_PROP),
                                                                bpy.types.Object):
            continue
        if scene is None or scene in o.users_scene:
            out.append(o)
    return out


def due(obj) -> bool:
    """Has the plane (or the volume) moved since this slice was drawn?"""
    stamp = obj.get(STAMP_PROP)
    now = placement_stamp(obj[PLANE_PROP], output.source_object(obj))
    return stamp is None or list(stamp) != now
