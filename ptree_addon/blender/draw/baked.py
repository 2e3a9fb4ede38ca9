"""Baked glyph frames that play in any Blender, with or without the add-on.

A bake stores one points mesh per frame (``blender/time/animation.py``). The add-on's frame
handler swaps them in, but a Blender without the add-on (a farm node, ``--factory-startup``, a
colleague's machine) runs no handler. So each baked frame is also an object of its own, in a
collection ``<output> frames <first>`` inside the hidden ``PTree Baked Frames`` collection, and
the output gets a geometry-nodes modifier before its glyph modifier, the group ``PTree Baked
Frames`` (Blender's own nodes only), one per evenly spaced run of frames (one for 1-48 or
1-48:2; two for 1-4,9):

    k = floor(Scene Time frame) - First Frame;  i = k / Frame Step
    Collection Info(Frames, separate children, reset children) -> the frames as instances,
    sorted by name (the objects are named ``<output> <i, six digits>``)
    baked = i whole and 0 <= i < instance count
    baked ? Realize(Delete Geometry(instances whose index != i)) : the object's own mesh

So at a baked frame the points are that frame's mesh whoever renders; elsewhere (frames the bake
did not cover) the object's own mesh, which the add-on's handler fills by sampling. With the
add-on both give the same points at baked frames (the handler swaps in the same mesh), so
renders match glyph for glyph. At a motion-blur sub-frame ``floor`` holds the frame's points, as
the handler does, and the glyph group moves them along ``velocity``. A frame that failed in the
bake is an empty mesh there: no glyphs, as with the add-on.
"""
import bpy

from .modifier_inputs import interface_sockets, set_modifier_input

GROUP_NAME = "PTree Baked Frames"
MODIFIER_NAME = "PTree Baked Frames"
LIBRARY_NAME = "PTree Baked Frames"
VERSION_PROP = "ptree_baked_frames_version"
NODES_VERSION = 1
LIBRARY_PROP = "ptree_baked_library"   # on the hidden parent collection
FRAMES_OF = "ptree_frames_of"          # on a frames collection and its objects: the output
FRAME_PROP = "ptree_frame"             # on a frame object: its frame
NOTE_PROP = "ptree_playback"           # on an animated output: how it plays without the add-on

UNBAKED_NOTE = ("Not baked: without the PTree Glyphs add-on this object shows the glyphs of "
                "the frame it was saved at on every frame. With the add-on: Glyphs tab > Bake "
                "glyph animation (or the batch's --frames A-B --out), then save: the baked "
                "frames play in any Blender.")

_INTERFACE = (
    ("OUTPUT", "Geometry", "NodeSocketGeometry", {}),
    ("INPUT", "Geometry", "NodeSocketGeometry", {}),
    ("INPUT", "Frames", "NodeSocketCollection", {}),
    ("INPUT", "First Frame", "NodeSocketInt", {"default_value": 1}),
    ("INPUT", "Frame Step", "NodeSocketInt", {"default_value": 1, "min_value": 1}),
)


def _socket(sockets, identifier):
    for sock in sockets:
        if sock.identifier == identifier:
            return sock
    raise KeyError(f"no socket {identifier!r} among {[s.identifier for s in sockets]}")


class _Graph:
    def __init__(self, tree):
        self.nodes, self.links = tree.nodes, tree.links
        self.ids = {s.name: s.identifier for s in interface_sockets(tree, "INPUT")}
        self.out_id = interface_sockets(tree, "OUTPUT")[0].identifier

    def add(self, idname, x, y, label="", **props):
        node = self.nodes.new(idname)
        node.location, node.label = (x, y), label
        for key, value in props.items():
            setattr(node, key, value)
        return node

    def link(self, a, a_id, b, b_id):
        self.links.new(_socket(a.outputs, a_id), _socket(b.inputs, b_id))

    def math(self, op, x, y, a, a_id, b=None, b_id=None, label=""):
        node = self.add("ShaderNodeMath", x, y, label=label, operation=op)
        self.link(a, a_id, node, "Value")
        if b is not None:
            self.link(b, b_id, node, "Value_001")
        return node

    def compare(self, op, x, y, a, a_id, b=None, b_id=None, value=0.0, label=""):
        node = self.add("FunctionNodeCompare", x, y, label=label, data_type="FLOAT",
                        operation=op)
        if op in ("EQUAL", "NOT_EQUAL"):            # 5.2 shows Epsilon only for those
            _socket(node.inputs, "Epsilon").default_value = 0.0
        self.link(a, a_id, node, "A")
        if b is None:
            _socket(node.inputs, "B").default_value = value
        else:
            self.link(b, b_id, node, "B")
        return node

    def both(self, x, y, a, b, label=""):
        node = self.add("FunctionNodeBooleanMath", x, y, label=label, operation="AND")
        for src, dst in ((a, "Boolean"), (b, "Boolean_001")):
            self.link(src, "Result" if src.bl_idname == "FunctionNodeCompare" else "Boolean",
                      node, dst)
        return node


def _build_nodes(tree):
    tree.nodes.clear()
    g = _Graph(tree)
    gin = g.add("NodeGroupInput", -1200, 0)
    gout = g.add("NodeGroupOutput", 900, 0)
    time = g.add("GeometryNodeInputSceneTime", -1200, 400)
    whole = g.math("FLOOR", -1000, 400, time, "Frame", label="whole frame")
    k = g.math("SUBTRACT", -800, 400, whole, "Value", gin, g.ids["First Frame"],
               label="frames since the first")
    i = g.math("DIVIDE", -600, 400, k, "Value", gin, g.ids["Frame Step"], label="frame index")
    frac = g.math("FRACT", -400, 500, i, "Value", label="between baked frames")
    info = g.add("GeometryNodeCollectionInfo", -800, -200, transform_space="ORIGINAL")
    g.link(gin, g.ids["Frames"], info, "Collection")
    _socket(info.inputs, "Separate Children").default_value = True
    _socket(info.inputs, "Reset Children").default_value = True
    size = g.add("GeometryNodeAttributeDomainSize", -500, -50, component="INSTANCES")
    g.link(info, "Instances", size, "Geometry")
    on_step = g.compare("EQUAL", -200, 500, frac, "Value", label="on a baked frame")
    after = g.compare("GREATER_EQUAL", -200, 350, i, "Value", label="from the first")
    before = g.compare("LESS_THAN", -200, 200, i, "Value", size, "Instance Count",
                       label="to the last")
    baked = g.both(100, 300, g.both(0, 420, on_step, after), before, label="baked frame")
    index = g.add("GeometryNodeInputIndex", -500, -350)
    other = g.compare("NOT_EQUAL", -200, -300, index, "Index", i, "Value",
                      label="another frame")
    delete = g.add("GeometryNodeDeleteGeometry", 100, -150, domain="INSTANCE")
    g.link(info, "Instances", delete, "Geometry")
    g.link(other, "Result", delete, "Selection")
    realize = g.add("GeometryNodeRealizeInstances", 350, -150)
    g.link(delete, "Geometry", realize, "Geometry")
    switch = g.add("GeometryNodeSwitch", 650, 0, label="Baked", input_type="GEOMETRY")
    g.link(baked, "Boolean", switch, "Switch")
    g.link(gin, g.ids["Geometry"], switch, "False")
    g.link(realize, "Geometry", switch, "True")
    g.link(switch, "Output", gout, g.out_id)


def ensure_group():
    """The shared picker group, built once (rebuilt in place on a version change)."""
    tree = next((t for t in bpy.data.node_groups if t.bl_idname == "GeometryNodeTree"
                 and VERSION_PROP in t and t.library is None), None)
    if tree is not None and tree[VERSION_PROP] == NODES_VERSION:
        return tree
    if tree is None:
        tree = bpy.data.node_groups.new(GROUP_NAME, "GeometryNodeTree")
    tree.interface.clear()
    for in_out, name, socket_type, settings in _INTERFACE:
        sock = tree.interface.new_socket(name, in_out=in_out, socket_type=socket_type)
        for key, value in settings.items():
            setattr(sock, key, value)
    _build_nodes(tree)
    tree[VERSION_PROP] = NODES_VERSION
    return tree


def _layer(layer, coll):
    if layer.collection == coll:
        return layer
    for child in layer.children:
        found = _layer(child, coll)
        if found is not None:
            return found
    return None


def library(scene):
    """The hidden parent of every output's frames collection, linked to ``scene`` and excluded
    from its view layers (so the frame objects never draw themselves; Collection Info still
    reads them)."""
    coll = next((c for c in bpy.data.collections if c.get(LIBRARY_PROP)), None)
    if coll is None:
        coll = bpy.data.collections.new(LIBRARY_NAME)
        coll[LIBRARY_PROP] = True
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    for view_layer in scene.view_layers:
        layer = _layer(view_layer.layer_collection, coll)
        if layer is not None and not layer.exclude:
            layer.exclude = True
    return coll


def frames_collections(obj) -> list:
    """The output's frames collections (one per evenly spaced run of baked frames)."""
    return sorted((c for c in bpy.data.collections if c.get(FRAMES_OF) == obj.name),
                  key=lambda c: min((int(o.get(FRAME_PROP, 0)) for o in c.objects), default=0))


def modifiers(obj) -> list:
    return [m for m in obj.modifiers if m.type == "NODES" and m.node_group is not None
            and VERSION_PROP in m.node_group]


def runs(frames) -> list:
    """Sorted whole ``frames`` as evenly spaced runs [(first, step, count)], longest first
    from the left: 1-48 is one run, 1-48:2 one of step 2, 1-4,9 two (1-4 and 9)."""
    fs = sorted({int(f) for f in frames})
    out, i = [], 0
    while i < len(fs):
        step = fs[i + 1] - fs[i] if i + 1 < len(fs) else 1
        j = i + 1
        while j < len(fs) and fs[j] - fs[j - 1] == step:
            j += 1
        out.append((fs[i], step if j - i > 1 else 1, j - i))
        i = j
    return out


def _run(scene, obj, group, meshes: dict, run, index: int):
    """One run's frame objects, collection and picker modifier (at ``index``)."""
    first, step, count = run
    coll = bpy.data.collections.new(f"{obj.name} frames {first}")
    coll[FRAMES_OF] = obj.name
    library(scene).children.link(coll)
    base = obj.name[:40]
    for i in range(count):
        f = first + i * step
        mesh = meshes.get(f)
        if mesh is None:                       # a frame that failed: no glyphs there
            mesh = bpy.data.meshes.new(f"{base} f{f:05d} (no glyphs)")
        fo = bpy.data.objects.new(f"{base} {i:06d}", mesh)
        fo[FRAMES_OF], fo[FRAME_PROP] = obj.name, int(f)
        coll.objects.link(fo)
    mod = obj.modifiers.new(MODIFIER_NAME, "NODES")
    mod.node_group = group
    set_modifier_input(mod, "Frames", coll)
    set_modifier_input(mod, "First Frame", int(first))
    set_modifier_input(mod, "Frame Step", int(step))
    if obj.modifiers[index] != mod:
        # no ObjectModifiers.move in 4.5 or 5.0: Blender's operator, on this object
        with bpy.context.temp_override(object=obj, active_object=obj):
            bpy.ops.object.modifier_move_to_index(modifier=mod.name, index=index)
    return coll


def store(scene, obj, meshes: dict, frames) -> None:
    """Make ``frames`` (each with its mesh in ``meshes``; a frame without one gets an empty
    mesh: no glyphs) play on ``obj`` with no add-on: per evenly spaced run of them, the frame
    objects, their collection and a picker modifier, before the glyph modifier (each passes
    the points on outside its run). Replaces an earlier store."""
    group = ensure_group()
    clear(obj)
    rs = runs(frames)
    if not rs:
        return
    try:
        for k, run in enumerate(rs):
            _run(scene, obj, group, meshes, run, k)
    except RuntimeError as e:            # the move refused (a linked object...): the add-on
        clear(obj)                       # still plays the bake; say that nothing else does
        obj[NOTE_PROP] = (f"Baked, but the frames play only with the PTree Glyphs add-on: "
                          f"the baked-frames modifier could not be put first ({e})")
        print(f"ptree: {obj.name}: {obj[NOTE_PROP]}")
        return
    text = ", ".join(f"{a}-{a + s * (n - 1)}" + (f" every {s}" if s > 1 else "")
                     if n > 1 else f"{a}" for a, s, n in rs)
    obj[NOTE_PROP] = (f"Baked frames {text}: they play in any Blender, with or without the "
                      f"PTree Glyphs add-on (the modifier '{MODIFIER_NAME}' picks each frame's "
                      f"points from the collection '{obj.name} frames ...'); other frames need "
                      "the add-on.")


def baked_frames(obj) -> dict:
    """frame -> mesh of what ``store`` made for ``obj`` (failed frames: empty meshes)."""
    return {int(fo[FRAME_PROP]): fo.data for c in frames_collections(obj) for fo in c.objects}


def clear(obj) -> None:
    """Remove what ``store`` made for ``obj`` (not the baked meshes themselves)."""
    for mod in modifiers(obj):
        obj.modifiers.remove(mod)
    for coll in frames_collections(obj):
        for fo in list(coll.objects):
            mesh = fo.data
            bpy.data.objects.remove(fo)
            if mesh is not None and mesh.users == 0 and not mesh.use_fake_user:
                bpy.data.meshes.remove(mesh)
        bpy.data.collections.remove(coll)
    if NOTE_PROP in obj:
        obj[NOTE_PROP] = UNBAKED_NOTE


def describe(obj, animated: bool) -> None:
    """The playback note on an output: how it plays without the add-on (none when static)."""
    if not animated:
        if NOTE_PROP in obj:
            del obj[NOTE_PROP]
    elif not modifiers(obj) and not str(obj.get(NOTE_PROP, "")).startswith("Baked, but"):
        obj[NOTE_PROP] = UNBAKED_NOTE
