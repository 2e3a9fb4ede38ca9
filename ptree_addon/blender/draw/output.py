"""Write a scatter into the scene: one points mesh per source and role, instanced by the shared
glyph node group. Everything is built off-scene first and swapped in at the end, so a failure
leaves the scene as it was; re-running replaces only this source's own output object's mesh and
keeps the modifier (the user's glyph, size and material choices survive a re-scatter)."""
import json
import time
from typing import Optional

import bpy
import numpy as np

from . import baked, nodes, norms

SOURCE_OBJECT_PROP = "ptree_source_object"   # on an output: its source volume object's name
VOLUME_PROP = "ptree_volume_of"     # on a volume object Add volume made: the source it shows

COLLECTION = "PTree Glyphs"
ROLES = ("SCATTER", "SLICE")
ID_ATTR = "ptree_id"
VELOCITY_ATTR = "velocity"


def collection(scene) -> bpy.types.Collection:
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def find_outputs(ident: str, role: str = None):
    """The add-on's output objects for a source identity (and role)."""
    return [o for o in bpy.data.objects
            if o.get("ptree_output") and o.get("ptree_source") == ident
            and (role is None or o.get("ptree_output") == role)]


def _buffer(data, dtype=np.float32) -> np.ndarray:
    """``data`` as one flat C-contiguous buffer of ``dtype`` (the array itself when it is one):
    what ``foreach_set`` copies in a single pass."""
    return np.ascontiguousarray(data, dtype).reshape(-1)


def _set(attribute, key: str, data, dtype=np.float32) -> None:
    attribute.data.foreach_set(key, _buffer(data, dtype))


def build_mesh(name: str, scatter) -> bpy.types.Mesh:
    """A new mesh of loose vertices carrying the scatter's attributes (not yet in the scene).

    One ``foreach_set`` per attribute from a contiguous buffer. Positions go through the
    "position" attribute: ``vertices.foreach_set("co")`` walks the MeshVertex structs one by one
    (12 ms for 10^5 points) where the attribute takes the buffer whole (0.05 ms)."""
    n = scatter.positions.shape[0]
    mesh = bpy.data.meshes.new(name)
    try:
        mesh.vertices.add(n)
        position = mesh.attributes.get("position") if n else None
        if position is not None:
            _set(position, "vector", scatter.positions)
        elif n:
            mesh.vertices.foreach_set("co", _buffer(scatter.positions))
        for attr, data, kind in (("ptree_value", scatter.value, 'FLOAT'),
                                 ("ptree_pdf", scatter.pdf, 'FLOAT'),
                                 ("ptree_scale", scatter.scale, 'FLOAT'),
                                 ("ptree_direction", scatter.direction, 'FLOAT_VECTOR')):
            a = mesh.attributes.new(attr, kind, 'POINT')
            _set(a, "vector" if kind == 'FLOAT_VECTOR' else "value", data)
        norms.write(mesh, norms.VALUE_NORM_ATTR, scatter.value)
        norms.write(mesh, norms.SCALE_NORM_ATTR, scatter.scale)
        # glyph i keeps its uniform point in every frame: its id is stable across an animation
        ids = mesh.attributes.new(ID_ATTR, 'INT', 'POINT')
        _set(ids, "value", np.arange(n, dtype=np.int32), np.int32)
        velocity = scatter.meta.get("velocity")
        if velocity is not None:              # world units per second, as motion blur reads it
            a = mesh.attributes.new(VELOCITY_ATTR, 'FLOAT_VECTOR', 'POINT')
            _set(a, "vector", velocity)
        mesh.update()
    except Exception:
        bpy.data.meshes.remove(mesh)
        raise
    return mesh


def write(context, source, role: str, scatter, configure=None,
          settings: dict = None) -> bpy.types.Object:
    """Put ``scatter`` in the scene as the (source, role) output; returns the object.

    ``configure(obj)`` sets the modifier's glyph inputs; it runs before the object is linked,
    so if it fails the scene is left as it was."""
    assert role in ROLES
    suffix = "Glyphs" if role == "SCATTER" else "Slice"
    name = f"{source.label} {suffix}"
    t0 = time.perf_counter()
    group = nodes.ensure_node_group()
    mesh = build_mesh(name, scatter)
    t1 = time.perf_counter()
    existing = find_outputs(source.ident, role)
    old = existing[0].data if existing else None
    obj = None
    try:
        if existing:
            obj = existing[0]
            obj.data = mesh
        else:
            obj = bpy.data.objects.new(name, mesh)
        mod = nodes.attach_modifier(obj)
        if mod.node_group != group:
            mod.node_group = group
        if configure is not None:
            configure(obj)
        obj["ptree_output"] = role
        obj["ptree_source"] = source.ident
        if source.obj is not None:
            # by name, not an ID pointer: Blender's depsgraph evaluates every ID an object's
            # properties point to, so a pointer made a hidden volume load its grids at every
            # frame change (18 GB on a torn frame in bpy 4.5 and 5.0)
            obj[SOURCE_OBJECT_PROP] = source.obj.name
        if settings is not None:
            obj["ptree_settings"] = json.dumps(settings, sort_keys=True)   # plain data only
        if not existing:
            collection(context.scene).objects.link(obj)
    except Exception:
        # put back what was there: the old mesh on the old object, or no new object at all
        if existing:
            obj.data = old
        elif obj is not None:
            bpy.data.objects.remove(obj)
        if mesh.users == 0:
            bpy.data.meshes.remove(mesh)
        raise
    if old is not None and old.users == 0:
        bpy.data.meshes.remove(old)
    seconds = scatter.meta.get("seconds")
    if seconds is not None:               # the scatter's per-step figures: mesh, then modifier
        seconds["mesh"] = t1 - t0
        seconds["modifier"] = time.perf_counter() - t1
    return obj


def clear(ident: str) -> int:
    """Remove every output object (and its points mesh) of a source; returns how many."""
    objs = find_outputs(ident)
    for obj in objs:
        baked.clear(obj)                  # the frame objects a bake made (draw/baked.py)
        mesh = obj.data
        bpy.data.objects.remove(obj)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    return len(objs)


def source_object(obj) -> Optional["bpy.types.Object"]:
    """The volume object output ``obj`` was scattered from, or None (an ID pointer in files
    written before the name was stored is still read)."""
    src = obj.get(SOURCE_OBJECT_PROP)
    if isinstance(src, str):
        src = bpy.data.objects.get(src)
    return src if isinstance(src, bpy.types.Object) else None
