"""The colour legend of a glyph output: the colour map glyphs get by value, its value range and
the grid's name.

What the colours mean, read from the scene (never assumed): the output's glyph modifier sets the
"PTree Glyph Value" material (``material.py``), whose Color Ramp takes ``ptree_value_norm`` =
``ptree_value / max(ptree_value)`` (written with the points, ``norms.py``). So the ramp's
position 0 is the value 0 and position 1 the output's largest ``ptree_value``; a negative value
(Negatives: Absolute) clamps to the first colour, and the legend then says "≤ 0".

Two forms, one ``Spec``:
  * in the scene (``add``, the ``ptree.add_legend`` operator): a colour bar made the way the
    glyphs are coloured (a column of points instanced by the same "PTree Glyphs" node group with
    the same material, so ``ptree_value_norm`` runs 0..1 along it), text objects for the top and
    bottom values and the name, on a white card; parented to the scene camera at the right of
    its frame, or standing beside the output when there is no camera. Every object is marked
    ``LEGEND_PROP``: adding it again replaces only these. The bar shows its colours where
    materials are evaluated (Material Preview, Rendered, Cycles, EEVEE); Solid view and Workbench
    show every glyph, and the bar, in the material's one viewport colour.
  * beside a batch picture (``composite``, ``--render --legend``): a column at the right of the
    PNG with the ramp's colours passed through the scene's own view transform (so they match
    the rendered glyphs' colour management), the values and the name drawn with ``blf``.
"""
import json
import math
from dataclasses import dataclass

import bpy
import numpy as np

from ...core.errors import PTreeError
from ...settings import table
from ..draw import glyphs, material, nodes, norms
from . import framing

LEGEND_PROP = "ptree_legend"        # on every object, mesh, curve, material of the legend
COLLECTION = "PTree Legend"
STRIP, CELL, CARD = "PTree Legend", "PTree Legend Cell", "PTree Legend Card"
TEXTS = ("PTree Legend Max", "PTree Legend Min", "PTree Legend Name")
CELLS = 64                          # colour steps along the in-scene bar
WORKBENCH_REFUSAL = ("--legend needs --engine CYCLES: Workbench draws every glyph in the "
                     "material's one viewport colour, so a colour legend would not match the "
                     "picture")


class LegendError(PTreeError):
    """No output to describe, or an output whose colours do not come from a value ramp."""


# ------------------------------------------------------------------------- what it says
@dataclass(frozen=True)
class Spec:
    """What a legend shows: ``name``, the values at the ramp's ends (``low`` at 0, ``high`` at
    1), whether values below ``low`` exist (clamped to the first colour), and the ramp."""
    name: str
    low: float
    high: float
    below: bool
    ramp: object                    # the material's ColorRamp

    @property
    def top(self) -> str:
        return f"{self.high:.3g}"

    @property
    def bottom(self) -> str:
        return f"≤ {self.low:.3g}" if self.below else f"{self.low:.3g}"

    def colours(self, n: int) -> np.ndarray:
        """(n, 4) scene-linear colours of the ramp at n positions from 0 to 1."""
        return np.array([self.ramp.evaluate(t) for t in np.linspace(0.0, 1.0, n)],
                        dtype=np.float32)


def _ramp(mat):
    if mat is None or mat.node_tree is None:
        return None
    return next((nd.color_ramp for nd in mat.node_tree.nodes if nd.type == 'VALTORGB'), None)


def colour_ramp(obj):
    """The Color Ramp the glyphs of ``obj`` are coloured through: its modifier's material's,
    else the "PTree Glyph Value" material's."""
    mod = next((m for m in obj.modifiers if m.type == "NODES" and m.node_group is not None
                and nodes.VERSION_PROP in m.node_group), None)
    mat = None
    if mod is not None:
        try:
            mat = nodes.get_modifier_input(mod, "Material")
        except (KeyError, PTreeError):
            mat = None
    ramp = _ramp(mat)
    if ramp is None:
        if mat is not None:
            raise LegendError(f"the glyph material {mat.name!r} of {obj.name!r} has no Color "
                              "Ramp: its colours do not follow the value, so there is nothing "
                              f"to put in a legend (set {material.MATERIAL_NAME!r} on the "
                              "modifier)")
        ramp = _ramp(material.ensure_material())
    return ramp


def value_range(obj):
    """(low, high, below): the values at the ramp's ends, as the node group normalises them
    (value / max), and whether there are values below ``low``."""
    mesh = obj.data
    a = mesh.attributes.get(nodes.VALUE_ATTR) if mesh is not None else None
    if a is None or len(mesh.vertices) == 0:
        raise LegendError(f"{obj.name!r} has no {nodes.VALUE_ATTR!r} values to show")
    v = np.empty(len(mesh.vertices), np.float32)
    a.data.foreach_get("value", v)
    v = v[np.isfinite(v)]
    if v.size == 0:
        raise LegendError(f"{obj.name!r} has no finite {nodes.VALUE_ATTR!r} values")
    top = float(v.max())
    return 0.0, top, bool(v.min() < 0.0)


def source_name(obj) -> str:
    """The grid's name (a volume), else the source's own (an image, a slice stack)."""
    ident = str(obj.get("ptree_source", ""))
    kind, _, label = ident.partition(":")
    if kind in table.kinds.KINDS and table.BY_NAME["grid"].for_source(kind):
        try:
            grid = json.loads(obj.get("ptree_settings", "{}")).get("grid")
        except (TypeError, ValueError):
            grid = None
        if grid:
            return str(grid)
    return label or obj.name


def spec(obj) -> Spec:
    low, high, below = value_range(obj)
    return Spec(source_name(obj), low, high, below, colour_ramp(obj))


# ------------------------------------------------------------------------- in the scene
_BAR_W, _FONT, _TITLE = 0.08, 0.11, 0.12     # in bar heights
_GAP = 0.04


def _text_width(text: str, size: float) -> float:
    return 0.62 * size * len(text)           # Blender's default font, roughly


def _layout(s: Spec):
    """The card's (x0, x1, y0, y1) in bar heights (the bar is x 0.._BAR_W, y 0..1)."""
    labels = max(_text_width(s.top, _FONT), _text_width(s.bottom, _FONT))
    right = max(_BAR_W + _GAP + labels, _text_width(s.name, _TITLE))
    return (-0.06, right + 0.06, -0.08, 1.0 + 0.06 + _TITLE * 1.3)


def _flat_material(name: str, rgb, strength: float):
    """A material showing ``rgb`` whatever the lights (an Emission shader), and in Solid view."""
    mat = next((m for m in bpy.data.materials if m.get(LEGEND_PROP) == name
                and m.library is None), None)
    if mat is None:
        mat = bpy.data.materials.new(name)
        mat[LEGEND_PROP] = name
        if mat.node_tree is None:
            mat.use_nodes = True            # 4.5: a new material has no tree
        tree = mat.node_tree
        tree.nodes.clear()
        emit = tree.nodes.new("ShaderNodeEmission")
        emit.inputs["Color"].default_value = tuple(rgb) + (1.0,)
        emit.inputs["Strength"].default_value = strength
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        out.location = (250, 0)
        tree.links.new(emit.outputs[0], out.inputs[0])
        mat.diffuse_color = tuple(rgb) + (1.0,)
    return mat


def _quad(name, x0, x1, y0, y1, z=0.0):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([(x0, y0, z), (x1, y0, z), (x1, y1, z), (x0, y1, z)], [], [(0, 1, 2, 3)])
    mesh.update()
    mesh[LEGEND_PROP] = name
    return mesh


def _bar_points(s: Spec):
    """The bar's points: one per cell up the bar, ``ptree_value`` from low to high (so the node
    group's value / max runs 0..1), unit scale, no direction (cells are not turned)."""
    mesh = bpy.data.meshes.new(STRIP)
    n = CELLS
    t = np.linspace(0.0, 1.0, n)
    co = np.zeros((n, 3), np.float32)
    co[:, 0] = _BAR_W / 2
    co[:, 1] = (np.arange(n) + 0.5) / n
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", co.ravel())
    value = t * s.high if s.high > 0 else t
    for name, data in ((nodes.VALUE_ATTR, value), (nodes.SCALE_ATTR, np.ones(n))):
        a = mesh.attributes.new(name, 'FLOAT', 'POINT')
        a.data.foreach_set("value", np.asarray(data, np.float32))
    mesh.attributes.new(nodes.DIRECTION_ATTR, 'FLOAT_VECTOR', 'POINT')   # zeros
    norms.ensure(mesh)
    mesh.update()
    mesh[LEGEND_PROP] = STRIP
    return mesh


def _text(name, body, size, x, y, align_x, align_y, mat):
    curve = bpy.data.curves.new(name, 'FONT')
    curve.body = body
    curve.size = size
    curve.align_x = align_x
    curve.align_y = align_y
    curve.materials.append(mat)
    curve[LEGEND_PROP] = name
    obj = bpy.data.objects.new(name, curve)
    obj.location = (x, y, 0.002)
    return obj


def _collection(scene):
    coll = next((c for c in bpy.data.collections if c.get(LEGEND_PROP) and c.library is None),
                None)
    if coll is None:
        coll = bpy.data.collections.new(COLLECTION)
        coll[LEGEND_PROP] = COLLECTION
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def legend_objects():
    return [o for o in bpy.data.objects if o.get(LEGEND_PROP) and o.library is None]


def remove() -> int:
    """Remove the add-on's legend (its marked objects and their data); returns how many objects.
    Objects of the user's own, whatever their names, are left alone."""
    objs = legend_objects()
    data = [o.data for o in objs if o.data is not None]
    for o in objs:
        bpy.data.objects.remove(o)
    for d in data:
        if d.users == 0:
            (bpy.data.meshes if isinstance(d, bpy.types.Mesh) else bpy.data.curves).remove(d)
    return len(objs)


def add(context, obj):
    """The legend of output ``obj`` in the scene (replacing the add-on's previous one): parented
    to the scene camera at the right of its frame, else beside ``obj``. Returns the bar object
    (the texts and card are its children)."""
    s = spec(obj)
    scene = context.scene
    remove()
    coll = _collection(scene)
    ink = _flat_material("PTree Legend Ink", (0.0, 0.0, 0.0), 1.0)
    paper = _flat_material("PTree Legend Paper", (0.9, 0.9, 0.9), 1.0)
    # the cell every bar point instances: one step of the bar, in the hidden glyph library
    cell = bpy.data.objects.new(CELL, _quad(CELL, -_BAR_W / 2, _BAR_W / 2,
                                            -0.5005 / CELLS, 0.5005 / CELLS))
    cell[LEGEND_PROP] = CELL
    glyphs.ensure_library(scene).objects.link(cell)
    bar = bpy.data.objects.new(STRIP, _bar_points(s))
    bar[LEGEND_PROP] = STRIP
    bar["ptree_legend_of"] = obj.name
    nodes.attach_modifier(bar, glyph=cell, size=1.0, scale_by_value=0.0, align_axis="Z",
                          material=_material_of(obj))
    x0, x1, y0, y1 = _layout(s)
    card = bpy.data.objects.new(CARD, _quad(CARD, x0, x1, y0, y1, z=-0.002))
    card.data.materials.append(paper)
    card[LEGEND_PROP] = CARD
    lx = _BAR_W + _GAP
    parts = [card,
             _text(TEXTS[0], s.top, _FONT, lx, 1.0, 'LEFT', 'CENTER', ink),
             _text(TEXTS[1], s.bottom, _FONT, lx, 0.0, 'LEFT', 'CENTER', ink),
             _text(TEXTS[2], s.name, _TITLE, 0.0, 1.06, 'LEFT', 'BOTTOM', ink)]
    coll.objects.link(bar)
    for p in parts:
        p[LEGEND_PROP] = p.get(LEGEND_PROP) or p.name
        p.parent = bar
        coll.objects.link(p)
    _place(context, bar, obj, (x0, x1, y0, y1))
    return bar


def _material_of(obj):
    mod = next((m for m in obj.modifiers if m.type == "NODES" and m.node_group is not None
                and nodes.VERSION_PROP in m.node_group), None)
    if mod is not None:
        try:
            mat = nodes.get_modifier_input(mod, "Material")
        except (KeyError, PTreeError):
            mat = None
        if mat is not None:
            return mat
    return material.ensure_material()


def _place(context, bar, obj, card):
    x0, x1, y0, y1 = card
    scene = context.scene
    points, _ = framing.framing(obj)
    cam = scene.camera
    if cam is not None and cam.type == 'CAMERA':
        # at the right of the camera's frame, in front of the output
        inv = np.array(cam.matrix_world.inverted())
        depth = -(points @ inv[:3, :3].T + inv[:3, 3])[:, 2]
        c = cam.data
        lo, hi = c.clip_start * 1.5, c.clip_end * 0.9
        d = 0.9 * float(depth.min()) if depth.min() > 0 else c.clip_start * 10.0
        d = min(max(d, lo), hi) if hi > lo else lo
        tx, ty = framing.frame_tangents(cam, scene)
        size = 0.45 * 2 * ty * d / (y1 - y0)
        bar.parent = cam
        bar.matrix_parent_inverse.identity()
        bar.location = (tx * d * (1 - 2 * framing.MARGIN) - x1 * size,
                        -(y0 + y1) / 2 * size, -d)
        bar.rotation_euler = (0.0, 0.0, 0.0)
    else:
        # standing beside the output (right of its box, facing -Y, up +Z)
        lo, hi = points.min(axis=0), points.max(axis=0)
        ext = hi - lo
        height = 0.8 * (ext[2] if ext[2] > 1e-6 * ext.max() else ext.max())
        size = max(height, 1e-6) / (y1 - y0)
        bar.location = (hi[0] + 0.1 * height - x0 * size, lo[1],
                        (lo[2] + hi[2]) / 2 - (y0 + y1) / 2 * size)
        bar.rotation_euler = (math.pi / 2, 0.0, 0.0)
    bar.scale = (size, size, size)
