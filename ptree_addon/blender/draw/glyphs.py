"""The built-in glyph meshes and the validation of a user's own glyph object.

Glyphs are built with bmesh, never bpy.ops, so this works headless and from any context (a
timer, a handler, ``blender -b``). They are instanced up to 10^6 times, so each stays low poly.
They live in the collection "PTree Glyph Library": linked to the scene so the .blend keeps them
with an obvious home, but excluded from the view layer and hidden, so only their instances show.
"""
import math

import bmesh
import bpy

from ...core.errors import PTreeError

GLYPHS = ("ARROW", "CONE", "ELLIPSOID", "CUBE")
LIBRARY_NAME = "PTree Glyph Library"
GLYPH_PROP = "ptree_glyph"          # on the object and its mesh: which built-in glyph it is
LIBRARY_PROP = "ptree_glyph_library"

# Object types whose evaluated geometry Object Info (As Instance off) hands to Instance on
# Points as real geometry.
INSTANCEABLE_TYPES = frozenset({"MESH", "CURVE", "FONT", "CURVES", "POINTCLOUD"})


class GlyphError(PTreeError):
    """A glyph that is not one of GLYPHS nor an object geometry nodes can instance."""


def _object_name(kind):
    return "PTree " + kind.title()


# -- mesh builders -------------------------------------------------------------------------------

def _ring(bm, z, radius, segments):
    return [bm.verts.new((radius * math.cos(2 * math.pi * i / segments),
                          radius * math.sin(2 * math.pi * i / segments), z))
            for i in range(segments)]


def _band(bm, lower, upper):
    """Smooth quads between two rings of equal size (counter-clockwise seen from +Z)."""
    n = len(lower)
    for i in range(n):
        j = (i + 1) % n
        bm.faces.new((lower[i], lower[j], upper[j], upper[i])).smooth = True


def _cone_to(bm, ring, apex):
    n = len(ring)
    for i in range(n):
        bm.faces.new((ring[i], ring[(i + 1) % n], apex)).smooth = True


def _cap(bm, ring, facing_down):
    """A flat n-gon cap; its rim edges are marked sharp so smooth sides don't shade across it."""
    face = bm.faces.new(list(reversed(ring)) if facing_down else ring)
    face.smooth = False
    for edge in face.edges:
        edge.smooth = False


def _build_arrow(bm, segments=12):
    # Shaft 0..0.7 (radius 0.035), head 0.7..1 (radius 0.1): tail at the origin, tip at +Z 1.
    bottom = _ring(bm, 0.0, 0.035, segments)
    neck = _ring(bm, 0.7, 0.035, segments)
    _cap(bm, bottom, facing_down=True)
    _band(bm, bottom, neck)
    head = _ring(bm, 0.7, 0.1, segments)
    _band(bm, neck, head)            # the flat annulus under the head
    for face in {f for v in head for f in v.link_faces}:
        face.smooth = False
    for edge in {e for v in head + neck for e in v.link_edges
                 if all(w in head or w in neck for w in e.verts)}:
        edge.smooth = False
    _cone_to(bm, head, bm.verts.new((0.0, 0.0, 1.0)))


def _build_cone(bm, segments=16):
    base = _ring(bm, 0.0, 0.25, segments)
    _cap(bm, base, facing_down=True)
    _cone_to(bm, base, bm.verts.new((0.0, 0.0, 1.0)))


def _build_ellipsoid(bm):
    # 12 x 8 UV sphere = 168 triangles, scaled to radii (0.25, 0.25, 0.5), centred.
    bmesh.ops.create_uvsphere(bm, u_segments=12, v_segments=8, radius=1.0)
    bmesh.ops.scale(bm, vec=(0.25, 0.25, 0.5), verts=bm.verts)
    for face in bm.faces:
        face.smooth = True


def _build_cube(bm):
    bmesh.ops.create_cube(bm, size=0.5)
    for face in bm.faces:
        face.smooth = False


_BUILDERS = {"ARROW": _build_arrow, "CONE": _build_cone,
             "ELLIPSOID": _build_ellipsoid, "CUBE": _build_cube}


def build_glyph_mesh(kind, name=None):
    """A new mesh datablock for one of GLYPHS."""
    kind = _check_kind(kind)
    bm = bmesh.new()
    try:
        _BUILDERS[kind](bm)
        bmesh.ops.recalc_face_normals(bm, faces=bm.faces)
        mesh = bpy.data.meshes.new(name or _object_name(kind))
        bm.to_mesh(mesh)
    finally:
        bm.free()
    mesh[GLYPH_PROP] = kind
    return mesh


# -- the library collection ----------------------------------------------------------------------

def _find_layer_collection(layer_collection, collection):
    if layer_collection.collection == collection:
        return layer_collection
    for child in layer_collection.children:
        found = _find_layer_collection(child, collection)
        if found is not None:
            return found
    return None


def ensure_library(scene=None):
    """The hidden collection holding the built-in glyphs, linked to ``scene``."""
    scene = scene or bpy.context.scene
    coll = next((c for c in bpy.data.collections if c.get(LIBRARY_PROP)), None)
    if coll is None:
        coll = bpy.data.collections.new(LIBRARY_NAME)
        coll[LIBRARY_PROP] = True
    # Hidden on the collection itself too, so a view layer added later doesn't show the glyphs.
    coll.hide_render = True
    coll.hide_viewport = True
    coll.hide_select = True
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    for view_layer in scene.view_layers:
        layer = _find_layer_collection(view_layer.layer_collection, coll)
        if layer is not None and not layer.exclude:
            layer.exclude = True
    return coll


def _check_kind(kind):
    if not isinstance(kind, str) or kind.upper() not in GLYPHS:
        raise GlyphError(f"unknown glyph kind {kind!r}; use one of {', '.join(GLYPHS)} "
                         "or a mesh or curve object")
    return kind.upper()


def _is_usable_mesh(mesh):
    return mesh is not None and mesh.get(GLYPH_PROP) is not None and len(mesh.polygons) > 0


def ensure_glyph(kind, scene=None):
    """The library object for ``kind`` ("ARROW", "CONE", "ELLIPSOID" or "CUBE").

    Reused when present (found by its marker, so a renamed one is still found); its mesh is
    rebuilt if the user deleted or emptied it, and the object is recreated if it was deleted.
    """
    kind = _check_kind(kind)
    library = ensure_library(scene)
    obj = bpy.data.objects.get(_object_name(kind))
    if obj is None or obj.get(GLYPH_PROP) != kind:
        obj = next((o for o in bpy.data.objects if o.get(GLYPH_PROP) == kind
                    and o.library is None), None)
    if obj is not None and obj.type != "MESH":
        obj = None                   # the marker was copied onto something else: not ours
    if obj is None:
        obj = bpy.data.objects.new(_object_name(kind), build_glyph_mesh(kind))
        obj[GLYPH_PROP] = kind
    elif not _is_usable_mesh(obj.data):
        old = obj.data
        obj.data = build_glyph_mesh(kind)
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
    if obj.name not in library.objects:
        library.objects.link(obj)
    return obj


def glyph_object(kind_or_object, scene=None):
    """Resolve a glyph kind name or a user's object to the object Object Info will read."""
    if isinstance(kind_or_object, str):
        return ensure_glyph(kind_or_object, scene)
    if not isinstance(kind_or_object, bpy.types.Object):
        raise GlyphError(f"a glyph must be one of {', '.join(GLYPHS)} or an object, "
                         f"not {type(kind_or_object).__name__}")
    obj = kind_or_object
    if obj.type not in INSTANCEABLE_TYPES:
        raise GlyphError(f"object {obj.name!r} is a {obj.type.lower()}; a glyph must be a mesh "
                         "or curve object (geometry nodes instances its geometry)")
    if obj.data is None:
        raise GlyphError(f"object {obj.name!r} has no data to instance")
    if obj.type == "MESH" and len(obj.data.vertices) == 0:
        raise GlyphError(f"mesh object {obj.name!r} is empty; its glyphs would be invisible")
    return obj
