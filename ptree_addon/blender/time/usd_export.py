"""The scene's glyph outputs as USD point instancers (``io/usd.py`` writes them).

An output is an object of the scene with the ``PTree Glyphs`` modifier (a scatter, a slice, or
points loaded from the farm). Its instancer reads what the modifier draws: the glyph object
(its evaluated mesh, in its own space, is the prototype), Size, Scale by Value and Align Axis,
and the points mesh (positions, ``ptree_direction``, ``ptree_value``, ``ptree_pdf``,
``ptree_scale_norm``, ``ptree_id``, ``velocity``). A glyph's scale is Size * mix(1,
ptree_scale_norm, Scale by Value), as in the node group. An animated output is written as time
samples: its baked frames where it is baked, else every frame of the scene's range, sampled as
the frame handler would (velocities from the neighbouring frames, as a bake makes them).
"""
from __future__ import annotations

import numpy as np

import bpy

from ...io import usd
from ..draw import baked, material, modifier_inputs, nodes, norms
from ..service import scatter
from . import animation


def glyph_modifier(obj):
    return next((m for m in obj.modifiers if m.type == "NODES" and m.node_group is not None
                 and nodes.VERSION_PROP in m.node_group), None)


def glyph_outputs(scene) -> list:
    """The scene's objects that draw glyphs (the add-on's modifier), by name."""
    return sorted((o for o in scene.objects if o.type == "MESH" and glyph_modifier(o)),
                  key=lambda o: o.name)


def _attr(mesh, name, width, dtype=np.float32, default=0.0):
    n = len(mesh.vertices)
    a = mesh.attributes.get(name)
    if a is None or a.domain != 'POINT':
        return np.full((n, width) if width > 1 else n, default, dtype)
    buf = np.empty(n * width, dtype)
    a.data.foreach_get("vector" if width == 3 else "value", buf)
    return buf.reshape(n, width) if width > 1 else buf


def mesh_arrays(mesh) -> dict:
    """A points mesh's per-glyph arrays."""
    n = len(mesh.vertices)
    pos = np.empty(n * 3, np.float32)
    mesh.vertices.foreach_get("co", pos)
    ids = _attr(mesh, "ptree_id", 1, np.int32, -1)
    if mesh.attributes.get("ptree_id") is None:
        ids = np.arange(n, dtype=np.int32)
    scale = _attr(mesh, norms.SCALE_NORM_ATTR, 1, default=1.0)
    return {"positions": pos.reshape(n, 3), "direction": _attr(mesh, nodes.DIRECTION_ATTR, 3),
            "value": _attr(mesh, nodes.VALUE_ATTR, 1), "pdf": _attr(mesh, nodes.PDF_ATTR, 1),
            "scale_norm": scale, "ids": ids, "velocity": _attr(mesh, nodes.VELOCITY_ATTR, 3),
            "value_norm": _attr(mesh, norms.VALUE_NORM_ATTR, 1)}


def points_arrays(points) -> dict:
    """A ``pipeline.Scatter``'s arrays (a frame sampled for the export)."""
    n = points.positions.shape[0]
    v = points.meta.get("velocity")
    return {"positions": points.positions, "direction": points.direction, "value": points.value,
            "pdf": points.pdf, "scale_norm": norms.normalised(points.scale),
            "ids": np.arange(n, dtype=np.int32), "value_norm": norms.normalised(points.value),
            "velocity": np.zeros((n, 3), np.float32) if v is None else v}


def colours(value_norm) -> np.ndarray:
    """The material's viridis (linear) at each glyph's ``ptree_value_norm``."""
    stops = np.array([p for p, _ in material.VIRIDIS])
    rgb = np.array([[material.srgb_to_linear(c) for c in col] for _, col in material.VIRIDIS])
    t = np.clip(np.asarray(value_norm, np.float64), 0.0, 1.0)
    return np.stack([np.interp(t, stops, rgb[:, k]) for k in range(3)], axis=1)


def look(obj) -> dict:
    """The modifier's glyph inputs: glyph object, size, scale by value, align axis."""
    mod = glyph_modifier(obj)
    get = modifier_inputs.get_modifier_input
    glyph = get(mod, "Glyph")
    if glyph is None:
        raise usd.UsdError(f"{obj.name}: its PTree Glyphs modifier has no glyph object to "
                           "instance; set one (the panel's Glyph, or the modifier's input)")
    return {"glyph": glyph, "size": float(get(mod, "Size")),
            "mix": min(max(float(get(mod, "Scale by Value")), 0.0), 1.0),
            "axis": str(get(mod, "Align Axis"))}


def frame(arrays: dict, lk: dict) -> usd.Frame:
    a = arrays
    scale = lk["size"] * ((1.0 - lk["mix"]) + lk["mix"] * a["scale_norm"].astype(np.float64))
    q = usd.orientations(a["direction"], lk["axis"])
    return usd.Frame(positions=a["positions"], orientations=q,
                     halves=usd.half_orientations(q, a["direction"], lk["axis"]),
                     scales=scale.astype(np.float32), ids=a["ids"].astype(np.int64),
                     value=a["value"], pdf=a["pdf"], velocity=a["velocity"],
                     colors=colours(a["value_norm"]).astype(np.float32))


def prototype(context, glyph) -> usd.Prototype:
    """The glyph's evaluated mesh in its own space (Object Info, original space)."""
    ev = glyph.evaluated_get(context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    try:
        if mesh is None or not len(mesh.polygons):
            raise usd.UsdError(f"glyph {glyph.name!r} has no faces to instance")
        pts = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", pts)
        counts = np.empty(len(mesh.polygons), np.int32)
        mesh.polygons.foreach_get("loop_total", counts)
        idx = np.empty(len(mesh.loops), np.int32)
        mesh.loops.foreach_get("vertex_index", idx)
    finally:
        ev.to_mesh_clear()
    return usd.Prototype(glyph.name, pts.reshape(-1, 3), counts, idx)


def animated_frames(context, obj, lk: dict) -> tuple:
    """(time code -> Frame, failed frame -> reason) of an animated output."""
    out, failed = {}, {}
    stored = baked.baked_frames(obj) if baked.modifiers(obj) else {}
    for f, mesh in stored.items():             # each frame read when it is written
        out[f] = lambda mesh=mesh: frame(mesh_arrays(mesh), lk)
        if not len(mesh.vertices) and mesh.get(animation.BAKED_OF) is None:
            failed[f] = "the frame failed when it was baked: no glyphs"
    if stored:
        return out, failed
    sc = context.scene
    bake = animation.Bake(context, obj, range(sc.frame_start, sc.frame_end + 1))

    def sampled(f):                            # written in frame order: the bake's window
        points = bake.points_at(f)
        if points is None:
            failed[f] = bake.failed.get(f, "no glyphs")
        return frame(_empty() if points is None else points_arrays(points), lk)
    for f in bake.frames:
        out[f] = lambda f=f: sampled(f)
    return out, failed


def _empty() -> dict:
    z = np.zeros(0, np.float32)
    z3 = np.zeros((0, 3), np.float32)
    return {"positions": z3, "direction": z3, "value": z, "pdf": z, "scale_norm": z,
            "ids": np.zeros(0, np.int32), "velocity": z3, "value_norm": z}


def instancers(context) -> tuple:
    """The scene's instancers and the frames that failed ({output: {frame: reason}})."""
    out, failed = [], {}
    for obj in glyph_outputs(context.scene):
        lk = look(obj)
        proto = prototype(context, lk["glyph"])
        if obj.get(scatter.ANIMATE_PROP):
            frames, failed[obj.name] = animated_frames(context, obj, lk)   # filled as written
        else:
            frames = {None: frame(mesh_arrays(obj.data), lk)}
        out.append(usd.Instancer(obj.name, proto, frames,
                                 np.array(obj.matrix_world, np.float64), len(obj.data.vertices)))
    return out, failed


def check(context, path: str) -> None:
    """Everything that refuses an export before any work: the path, pxr, a glyph output."""
    why = usd.refusal(bpy.path.abspath(path), "filepath")
    if why:
        raise usd.UsdError(why)
    usd.import_pxr()
    if not glyph_outputs(context.scene):
        raise usd.UsdError(f"scene {context.scene.name!r} has no glyph output to export: "
                           "scatter glyphs first")


def export(context, path: str) -> dict:
    """Write the scene's glyph outputs to ``path``; figures as ``usd.write`` gives them, with
    ``failed``: the frames of animated outputs that have no glyphs, and why."""
    check(context, path)
    insts, failed = instancers(context)
    sc = context.scene
    fps = sc.render.fps / sc.render.fps_base
    figures = usd.write(bpy.path.abspath(path), insts, sc.unit_settings.scale_length, fps)
    figures["failed"] = {name: bad for name, bad in failed.items() if bad}
    return figures
