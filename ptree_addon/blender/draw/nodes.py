"""The shared geometry-nodes group that turns a scatter's points into oriented glyph instances.

The scatter object is a mesh of bare vertices (world-space glyph positions) carrying the point
attributes ``ptree_value``, ``ptree_pdf``, ``ptree_direction`` and the two normalisations the
add-on writes with them (``norms.py``: ``ptree_value_norm``, ``ptree_scale_norm``). The group
instances the glyph on every vertex, never realising the instances (10^5..10^6 glyphs stay cheap):

    Object Info(Glyph, original space) -> Set Material -> Instance on Points <- points
    points between frames (motion blur's sub-frames) = Set Position(velocity * time since frame)
    rotation = Align Rotation to Vector(ptree_direction) along X / Y / Z (Menu Switch)
    scale    = Size * mix(1, ptree_scale_norm, Scale by Value)   (1 where a mesh has no norm)

Point attributes reach the instances, where the material's Attribute node reads
``ptree_value_norm``. Per-point work left to Blender is only what a live input changes (the
axis, the size, the mix): reading the norms instead of computing them (Attribute Statistic,
Store Named Attribute) took the group from 14-22 ms to 6 ms per 10^5 glyphs.

Version notes, probed on 4.5.15, 5.0.1 and 5.2.2 (node idnames and the socket identifiers used
here are the same in all three):
  * Modifier inputs: up to 5.0 they are ID properties, ``mod[identifier]``, and a Menu input is
    an int (the Menu Switch item id). 5.2 dropped ID properties on the modifier (``mod.keys()``
    raises); inputs are ``mod.properties.inputs.<identifier>.value`` and a Menu is the item name.
  * 5.0 added a Boolean output per Menu Switch item (same ``Item_<n>`` identifiers as the
    inputs); 5.2 gives dynamic nodes (Compare) only their available sockets and changed Mix's
    default factor to 1 and the Switch node's default type to Float. Sockets are therefore
    looked up by identifier and every default that matters is set explicitly.
"""
import bpy

from ...core.errors import PTreeError
from . import glyphs as _glyphs
from . import norms
from .modifier_inputs import (get_modifier_input, interface_sockets, modifier_inputs,
                              set_modifier_input)  # noqa: F401

GROUP_NAME = "PTree Glyphs"
MODIFIER_NAME = "PTree Glyphs"
VERSION_PROP = "ptree_glyphs_version"
NODES_VERSION = 4                      # bump whenever the graph _build_nodes makes changes
AXES = ("X", "Y", "Z")
DEFAULT_AXIS = "Z"

VALUE_ATTR = norms.VALUE_ATTR
PDF_ATTR = "ptree_pdf"
DIRECTION_ATTR = "ptree_direction"
VALUE_NORM_ATTR = norms.VALUE_NORM_ATTR
SCALE_ATTR = norms.SCALE_ATTR
SCALE_NORM_ATTR = norms.SCALE_NORM_ATTR
VELOCITY_ATTR = "velocity"            # output.VELOCITY_ATTR: world units per second

# (in_out, name, socket_type, interface settings), in interface order.
_INTERFACE = (
    ("OUTPUT", "Geometry", "NodeSocketGeometry", {}),
    ("INPUT", "Geometry", "NodeSocketGeometry", {}),
    ("INPUT", "Glyph", "NodeSocketObject", {}),
    ("INPUT", "Size", "NodeSocketFloat",
     {"subtype": "DISTANCE", "default_value": 0.05, "min_value": 0.0}),
    ("INPUT", "Scale by Value", "NodeSocketFloat",
     {"subtype": "FACTOR", "default_value": 1.0, "min_value": 0.0, "max_value": 1.0}),
    ("INPUT", "Align Axis", "NodeSocketMenu", {}),   # default set once the Menu Switch is linked
    ("INPUT", "Material", "NodeSocketMaterial", {}),
)
_DESCRIPTIONS = {
    "Glyph": "Object whose geometry is instanced on every point (its own transform is ignored)",
    "Size": "Glyph scale for the largest value",
    "Scale by Value": "0: every glyph has Size; 1: scale proportional to ptree_value / max",
    "Align Axis": "Glyph axis turned along ptree_direction (zero direction: no rotation)",
    "Material": "Material set on the glyph geometry (replaces the glyph's own materials)",
}


# -- small helpers -------------------------------------------------------------------------------

def _socket(sockets, identifier):
    """A node socket by identifier; names repeat (Math has three 'Value' inputs)."""
    for sock in sockets:
        if sock.identifier == identifier:
            return sock
    raise KeyError(f"no socket {identifier!r} among {[s.identifier for s in sockets]}")


def _interface_matches(tree):
    have = [(s.in_out, s.name, s.socket_type) for s in interface_sockets(tree)]
    want = [(io, name, st) for io, name, st, _ in _INTERFACE]
    return sorted(have) == sorted(want)


def _find_group():
    tree = bpy.data.node_groups.get(GROUP_NAME)
    if tree is not None and tree.bl_idname == "GeometryNodeTree" and VERSION_PROP in tree \
            and tree.library is None:
        return tree
    # Renamed by the user, or the name was taken by someone else's group: find ours by marker.
    return next((t for t in bpy.data.node_groups if t.bl_idname == "GeometryNodeTree"
                 and VERSION_PROP in t and t.library is None), None)


# -- building ------------------------------------------------------------------------------------

def _build_interface(tree):
    tree.interface.clear()
    for in_out, name, socket_type, settings in _INTERFACE:
        sock = tree.interface.new_socket(name, in_out=in_out, socket_type=socket_type)
        sock.description = _DESCRIPTIONS.get(name, "")
        for key, value in settings.items():
            setattr(sock, key, value)


def _set_menu_items(switch, names):
    items = switch.enum_items
    # Rename the node's default items rather than replacing them, so item ids stay 0, 1, 2.
    for item, name in zip(items, names):
        item.name = name
    for name in names[len(items):]:
        items.new(name)
    while len(items) > len(names):
        items.remove(items[len(items) - 1])


class _Graph:
    """The nodes and links of a group being built, and its interface socket identifiers."""
    def __init__(self, tree):
        self.nodes, self.links = tree.nodes, tree.links
        self.ids = {s.name: s.identifier for s in interface_sockets(tree, "INPUT")}
        self.out_id = interface_sockets(tree, "OUTPUT")[0].identifier

    def add(self, idname, x, y, label="", **props):
        node = self.nodes.new(idname)
        node.location = (x, y)
        node.label = label
        for key, value in props.items():
            setattr(node, key, value)
        return node

    def link(self, from_node, from_id, to_node, to_id):
        self.links.new(_socket(from_node.outputs, from_id), _socket(to_node.inputs, to_id))

    def named_attribute(self, name, x, y, data_type):
        node = self.add("GeometryNodeInputNamedAttribute", x, y, label=name, data_type=data_type)
        _socket(node.inputs, "Name").default_value = name
        return node


def _build_nodes(tree):
    """The whole graph: the node clusters below, in this order (it fixes the node names)."""
    tree.nodes.clear()
    g = _Graph(tree)
    group_in = g.add("NodeGroupInput", -1100, 0)
    group_out = g.add("NodeGroupOutput", 800, 0)
    glyph = _glyph_geometry(g, group_in)
    scale = _glyph_scale(g, group_in)
    rotation = _glyph_rotation(g, group_in)
    moved = _motion(g, group_in)
    instance = g.add("GeometryNodeInstanceOnPoints", 450, 0)
    g.link(moved, "Output", instance, "Points")
    g.link(glyph, "Geometry", instance, "Instance")
    g.link(rotation, "Output", instance, "Rotation")
    g.link(scale, "Value", instance, "Scale")
    g.link(instance, "Instances", group_out, g.out_id)


def _motion(g, group_in):
    """-> the points, moved along their ``velocity`` (world units per second) by the time since
    the frame they are of, for motion blur. Cycles evaluates the scene at the shutter's
    sub-frames (the frame handler then holds frame ``floor(t)``'s points, probed in 5.2:
    frame_change_post runs at (4, 0.5) and (5, 0.5) for frame 5 with shutter 1): at time t the
    points are ``p(floor t) + velocity * fract(t) / fps``, so every motion step sees the glyph
    where it is at t and Cycles blurs each instance (matched by index: the same glyph is the same
    instance in every frame). At a whole frame fract(t) = 0 and a Switch passes the points
    through untouched (no per-point work); a mesh without ``velocity`` reads zeros."""
    velocity = g.named_attribute(VELOCITY_ATTR, -1100, 700, "FLOAT_VECTOR")
    time = g.add("GeometryNodeInputSceneTime", -1100, 900)
    frac = g.add("ShaderNodeMath", -850, 950, label="fract(frame)", operation="FRACT")
    g.link(time, "Frame", frac, "Value")
    per_frame = g.add("ShaderNodeMath", -850, 800, label="seconds / frame",
                      operation="DIVIDE")         # 1 / fps (Blender's divide by 0 gives 0)
    g.link(time, "Seconds", per_frame, "Value")
    g.link(time, "Frame", per_frame, "Value_001")
    dt = g.add("ShaderNodeMath", -600, 900, label="seconds since the frame",
               operation="MULTIPLY")
    g.link(frac, "Value", dt, "Value")
    g.link(per_frame, "Value", dt, "Value_001")
    offset = g.add("ShaderNodeVectorMath", -350, 750, label="velocity * dt", operation="SCALE")
    g.link(velocity, "Attribute", offset, "Vector")
    g.link(dt, "Value", offset, "Scale")
    setpos = g.add("GeometryNodeSetPosition", -100, 650)
    g.link(group_in, g.ids["Geometry"], setpos, "Geometry")
    g.link(offset, "Vector", setpos, "Offset")
    between = g.add("FunctionNodeCompare", -350, 950, label="between frames",
                    data_type="FLOAT", operation="NOT_EQUAL")
    _socket(between.inputs, "B").default_value = 0.0
    _socket(between.inputs, "Epsilon").default_value = 0.0
    g.link(frac, "Value", between, "A")
    switch = g.add("GeometryNodeSwitch", 150, 500, label="Motion", input_type="GEOMETRY")
    g.link(between, "Result", switch, "Switch")
    g.link(group_in, g.ids["Geometry"], switch, "False")
    g.link(setpos, "Geometry", switch, "True")
    return switch


def _glyph_geometry(g, group_in):
    """-> Set Material. Glyph geometry: real geometry (As Instance off) in the glyph's own space,
    so Set Material applies (it does nothing to instances) and the object's transform is ignored."""
    info = g.add("GeometryNodeObjectInfo", -750, 380, transform_space="ORIGINAL")
    _socket(info.inputs, "As Instance").default_value = False
    set_material = g.add("GeometryNodeSetMaterial", -450, 380)
    g.link(group_in, g.ids["Glyph"], info, "Object")
    g.link(info, "Geometry", set_material, "Geometry")
    g.link(group_in, g.ids["Material"], set_material, "Material")
    return set_material


def _glyph_scale(g, group_in):
    """-> scale = Size * mix(1, ptree_scale_norm, Scale by Value); ptree_scale is what the
    scatter chose to size glyphs by (value, importance or magnitude), colour stays the value.
    A mesh without the norm (points a script made) gets the plain Size, not zero-sized glyphs."""
    scale_attr = g.named_attribute(SCALE_NORM_ATTR, -1100, -420, "FLOAT")
    present = g.add("GeometryNodeSwitch", -500, -420, label="Norm or 1", input_type="FLOAT")
    _socket(present.inputs, "False").default_value = 1.0
    g.link(scale_attr, "Exists", present, "Switch")
    g.link(scale_attr, "Attribute", present, "True")
    mix = g.add("ShaderNodeMix", -250, -300, label="Scale by Value", data_type="FLOAT",
                clamp_factor=True)
    _socket(mix.inputs, "A_Float").default_value = 1.0
    size = g.add("ShaderNodeMath", 0, -300, label="* Size", operation="MULTIPLY")
    g.link(group_in, g.ids["Scale by Value"], mix, "Factor_Float")
    g.link(present, "Output", mix, "B_Float")
    g.link(mix, "Result_Float", size, "Value")
    g.link(group_in, g.ids["Size"], size, "Value_001")
    return size


def _glyph_rotation(g, group_in):
    """-> the rotation: one Align node per axis (its axis is a node property, not a socket) picked
    by a Menu Switch. A zero vector leaves the identity rotation, so undirected glyphs stay put."""
    direction = g.named_attribute(DIRECTION_ATTR, -1100, -650, "FLOAT_VECTOR")
    switch = g.add("GeometryNodeMenuSwitch", 0, -620, label="Align Axis", data_type="ROTATION")
    _set_menu_items(switch, AXES)
    item_inputs = [s for s in switch.inputs if s.identifier.startswith("Item_")]
    for i, (axis, item_input) in enumerate(zip(AXES, item_inputs)):
        align = g.add("FunctionNodeAlignRotationToVector", -500, -520 - 150 * i,
                      label=f"Align {axis}", axis=axis, pivot_axis="AUTO")
        g.link(direction, "Attribute", align, "Vector")
        g.links.new(_socket(align.outputs, "Rotation"), item_input)
    g.link(group_in, g.ids["Align Axis"], switch, "Menu")
    return switch


def _set_menu_default(tree):
    # Only valid once the menu socket is linked to the Menu Switch that defines its items.
    for sock in interface_sockets(tree, "INPUT"):
        if sock.socket_type == "NodeSocketMenu":
            sock.default_value = DEFAULT_AXIS


def ensure_node_group():
    """The shared "PTree Glyphs" group: reused as is when current, else (re)built in place.

    In place means the same datablock, so existing modifiers keep pointing at it. A version
    bump alone rebuilds only the nodes, which keeps every modifier's settings. The interface is
    rebuilt only when it no longer matches; that gives the sockets new identifiers, so each
    modifier's values are carried over by socket name (defaults for inputs that are new).
    """
    tree = _find_group()
    if tree is None:
        tree = bpy.data.node_groups.new(GROUP_NAME, "GeometryNodeTree")
    saved = None
    if not _interface_matches(tree):
        saved = [(mod, _snapshot(mod)) for mod in _users(tree)]
        _build_interface(tree)
    if saved is not None or tree.get(VERSION_PROP) != NODES_VERSION:
        _build_nodes(tree)
        _set_menu_default(tree)
        tree[VERSION_PROP] = NODES_VERSION
        for mod in _users(tree):       # points from before version 3 carry no norms yet
            norms.ensure(mod.id_data.data)
    if saved:
        for mod, values in saved:
            _restore(mod, values)
    if hasattr(tree, "is_modifier"):
        tree.is_modifier = True        # offered in the modifier's group selector
    return tree


def _users(tree):
    return [mod for obj in bpy.data.objects if obj.library is None
            for mod in obj.modifiers if mod.type == "NODES" and mod.node_group == tree]


def _snapshot(mod):
    """{name: (socket_type, value)} of a modifier's inputs, as far as they can be read."""
    values = {}
    for sock in interface_sockets(mod.node_group, "INPUT"):
        if sock.socket_type == "NodeSocketGeometry":
            continue
        try:
            values[sock.name] = (sock.socket_type, get_modifier_input(mod, sock.name))
        except Exception:              # a stale or foreign input: it gets the default instead
            pass
    return values


def _restore(mod, values):
    # The modifier's properties for new sockets start at 0 / None rather than the interface
    # defaults (they are created before the defaults are set), so every input is written.
    for sock in interface_sockets(mod.node_group, "INPUT"):
        if sock.socket_type == "NodeSocketGeometry":
            continue
        socket_type, value = values.get(sock.name, (None, None))
        if socket_type != sock.socket_type or (sock.socket_type == "NodeSocketMenu"
                                               and value not in AXES):
            value = getattr(sock, "default_value", None)
        if value is not None:
            set_modifier_input(mod, sock.name, value)


def _axis_name(align_axis):
    if isinstance(align_axis, str) and align_axis.upper() in AXES:
        return align_axis.upper()
    if isinstance(align_axis, int) and not isinstance(align_axis, bool) and 0 <= align_axis < 3:
        return AXES[align_axis]
    raise PTreeError(f"align_axis must be one of {AXES} or 0..2, not {align_axis!r}")


def attach_modifier(obj, *, glyph=None, size=None, scale_by_value=None, align_axis=None,
                    material=None):
    """Add (or reuse) the "PTree Glyphs" modifier on ``obj`` and set the given inputs.

    ``glyph`` is a kind from glyphs.GLYPHS or an object; None leaves an input as it is (a new
    modifier starts from the group defaults: no glyph, Size 0.05, Scale by Value 1, axis Z).
    """
    if not isinstance(obj, bpy.types.Object) or obj.type not in ("MESH", "POINTCLOUD"):
        raise PTreeError(f"glyphs are scattered from a mesh or point cloud object, not {obj!r}")
    # Validate everything before touching the object.
    glyph_obj = None
    if glyph is not None:
        glyph_obj = _glyphs.glyph_object(glyph)
        if glyph_obj == obj:
            raise _glyphs.GlyphError(f"object {obj.name!r} cannot be its own glyph")
    if size is not None and not float(size) >= 0.0:
        raise PTreeError(f"size must be >= 0, not {size!r}")
    if scale_by_value is not None and not 0.0 <= float(scale_by_value) <= 1.0:
        raise PTreeError(f"scale_by_value must be in [0, 1], not {scale_by_value!r}")
    axis = _axis_name(align_axis) if align_axis is not None else None
    if material is not None and not isinstance(material, bpy.types.Material):
        raise PTreeError(f"material must be a bpy.types.Material, not {material!r}")

    group = ensure_node_group()
    norms.ensure(obj.data)
    mod = next((m for m in obj.modifiers if m.type == "NODES" and m.node_group == group), None)
    if mod is None:
        mod = obj.modifiers.get(MODIFIER_NAME)
        if mod is None or mod.type != "NODES":
            mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
        mod.node_group = group
    for name, value in (("Glyph", glyph_obj), ("Size", size), ("Scale by Value", scale_by_value),
                        ("Align Axis", axis), ("Material", material)):
        if value is not None:
            set_modifier_input(mod, name, value)
    return mod
