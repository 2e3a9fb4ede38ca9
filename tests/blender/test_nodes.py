"""The glyph look: the "PTree Glyphs" node group, the glyph library and the value material.

Everything is checked on the evaluated depsgraph (what Blender draws and renders), never by
realising the instances.
"""
import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy wheel")

from ptree_addon.blender.draw import glyphs, material, nodes  # noqa: E402
from ptree_addon.blender.draw.glyphs import GlyphError  # noqa: E402
from ptree_addon.core.errors import PTreeError  # noqa: E402

AXIS_INDEX = {"X": 0, "Y": 1, "Z": 2}


# -- helpers -------------------------------------------------------------------------------------

def make_points(positions, values, directions, name="Scatter", scale=None):
    """A mesh object of bare vertices carrying the three point attributes the add-on writes."""
    positions = np.asarray(positions, np.float32).reshape(-1, 3)
    n = len(positions)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", positions.ravel())
    for attr, kind, data in (("ptree_value", "FLOAT", values),
                             ("ptree_pdf", "FLOAT", np.asarray(values) * 0.5),
                             ("ptree_scale", "FLOAT", values if scale is None else scale),
                             ("ptree_direction", "FLOAT_VECTOR", directions)):
        a = mesh.attributes.new(attr, kind, "POINT")
        key = "vector" if kind == "FLOAT_VECTOR" else "value"
        a.data.foreach_set(key, np.ascontiguousarray(data, np.float32).ravel())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def instances(obj):
    """[(4x4 world matrix, instanced object's original, material names)] of obj's glyphs."""
    dg = bpy.context.evaluated_depsgraph_get()
    out = []
    for inst in dg.object_instances:     # entries are only valid while iterating: copy now
        if inst.is_instance and inst.parent is not None and inst.parent.original == obj:
            data = inst.object.data
            mats = [m.original.name if m else None for m in getattr(data, "materials", [])]
            out.append((np.array(inst.matrix_world.copy()), inst.object.original, mats))
    return out


def visible_objects():
    dg = bpy.context.evaluated_depsgraph_get()
    return {inst.object.original.name for inst in dg.object_instances if not inst.is_instance}


def angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return math.atan2(np.linalg.norm(np.cross(a, b)), float(np.dot(a, b)))


@pytest.fixture
def points(clean_scene):
    """8 points: axis-aligned, antiparallel, oblique and zero directions; values 0.5..4."""
    rng = np.random.default_rng(7)
    pos = rng.uniform(-2.0, 2.0, (8, 3))
    val = np.array([1.0, 2.0, 3.0, 4.0, 0.5, 2.5, 1.5, 3.5])
    dirs = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1],
                     [0, 0, 0], [1, 1, 1], [-0.3, 0.2, -2.0], [0, 0, 0]], float)
    obj = make_points(pos, val, dirs)
    return obj, pos, val, dirs


def check_glyphs(found, pos, val, dirs, *, axis="Z", size=0.05, scale_by_value=1.0):
    assert len(found) == len(pos)
    mats = np.array([m for m, _, _ in found])
    assert np.isfinite(mats).all()
    # Instances come out in point order; match by position anyway so the test doesn't rely on it.
    order = [int(np.argmin(np.linalg.norm(pos - m[:3, 3], axis=1))) for m in mats]
    assert sorted(order) == list(range(len(pos)))
    expected = size * ((1 - scale_by_value) + scale_by_value * val / val.max())
    for m, i in zip(mats, order):
        np.testing.assert_allclose(m[:3, 3], pos[i], atol=1e-5)
        lin = m[:3, :3]
        scales = np.linalg.norm(lin, axis=0)
        np.testing.assert_allclose(scales, expected[i], rtol=1e-5)
        rot = lin / scales
        if np.linalg.norm(dirs[i]) == 0:
            np.testing.assert_allclose(rot, np.eye(3), atol=1e-6)   # no orientation: identity
        else:
            assert angle(rot[:, AXIS_INDEX[axis]], dirs[i]) < 1e-4
            np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-5)
            assert np.linalg.det(rot) > 0


# -- the node group ------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", glyphs.GLYPHS)
def test_each_glyph_kind_is_instanced_placed_aligned_and_scaled(points, kind):
    obj, pos, val, dirs = points
    mat = material.ensure_material()
    mod = nodes.attach_modifier(obj, glyph=kind, material=mat)
    found = instances(obj)
    check_glyphs(found, pos, val, dirs)
    glyph = glyphs.ensure_glyph(kind)
    assert all(orig == obj for _, orig, _ in found)       # instances belong to the scatter
    assert all(names == [material.MATERIAL_NAME] for _, _, names in found)
    assert nodes.modifier_inputs(mod) == {"Glyph": glyph, "Size": pytest.approx(0.05),
                                          "Scale by Value": 1.0, "Align Axis": "Z",
                                          "Material": mat}


@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_align_axis(points, axis):
    obj, pos, val, dirs = points
    mod = nodes.attach_modifier(obj, glyph="CONE", align_axis=axis, size=0.2)
    assert nodes.modifier_inputs(mod)["Align Axis"] == axis
    check_glyphs(instances(obj), pos, val, dirs, axis=axis, size=0.2)


def test_align_axis_by_index_and_invalid(points):
    obj = points[0]
    mod = nodes.attach_modifier(obj, glyph="ARROW", align_axis=0)
    assert nodes.get_modifier_input(mod, "Align Axis") == "X"
    with pytest.raises(PTreeError):
        nodes.attach_modifier(obj, align_axis="W")
    with pytest.raises(PTreeError):
        nodes.set_modifier_input(mod, "Align Axis", "W")
    assert nodes.get_modifier_input(mod, "Align Axis") == "X"


@pytest.mark.parametrize("scale_by_value", [0.0, 0.25, 1.0])
def test_scale_by_value(points, scale_by_value):
    obj, pos, val, dirs = points
    nodes.attach_modifier(obj, glyph="CUBE", size=0.3, scale_by_value=scale_by_value)
    check_glyphs(instances(obj), pos, val, dirs, size=0.3, scale_by_value=scale_by_value)


def test_value_norm_and_attributes_reach_the_instances(points):
    obj, pos, val, dirs = points
    nodes.attach_modifier(obj, glyph="ARROW")
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    geometry = ev.evaluated_geometry()       # keep it alive: the point cloud is owned by it
    cloud = geometry.instances_pointcloud()
    got = {name: np.array([d.value for d in cloud.attributes[name].data])
           for name in ("ptree_value_norm", "ptree_value", "ptree_pdf")}
    np.testing.assert_allclose(got["ptree_value_norm"], val / val.max(), rtol=1e-6)
    np.testing.assert_allclose(got["ptree_value"], val, rtol=1e-6)
    np.testing.assert_allclose(got["ptree_pdf"], val * 0.5, rtol=1e-6)
    assert cloud.attributes["ptree_value_norm"].domain == "POINT"   # instance domain, here


def test_points_without_norms_get_them_when_the_modifier_is_attached(points):
    obj, pos, val, dirs = points
    assert obj.data.attributes.get("ptree_value_norm") is None    # a script's points
    nodes.attach_modifier(obj, glyph="ARROW")
    for name, want in (("ptree_value_norm", val / val.max()), ("ptree_scale_norm", val / val.max())):
        a = obj.data.attributes[name]
        got = np.array([d.value for d in a.data])
        np.testing.assert_allclose(got, want, rtol=1e-6)


def test_a_mesh_without_norms_under_a_hand_assigned_modifier_gets_plain_size(clean_scene):
    # a user adds the group to a mesh of their own in the modifier stack (no add-on call): the
    # glyphs must show at Size, not vanish at scale 0 for want of ptree_scale_norm
    mesh = bpy.data.meshes.new("mine")
    mesh.vertices.add(3)
    mesh.vertices.foreach_set("co", np.array([0, 0, 0, 1, 0, 0, 0, 1, 0], np.float32))
    obj = bpy.data.objects.new("mine", mesh)
    bpy.context.scene.collection.objects.link(obj)
    group = nodes.ensure_node_group()
    mod = obj.modifiers.new("by hand", "NODES")
    mod.node_group = group
    nodes.set_modifier_input(mod, "Glyph", glyphs.ensure_glyph("CUBE"))
    nodes.set_modifier_input(mod, "Size", 0.3)
    nodes.set_modifier_input(mod, "Scale by Value", 1.0)
    found = instances(obj)
    assert len(found) == 3
    for m, _, _ in found:
        np.testing.assert_allclose(np.linalg.norm(m[:3, :3], axis=0), 0.3, rtol=1e-5)


def test_norms_are_written_with_zero_max_as_zero():
    from ptree_addon.blender.draw import norms
    np.testing.assert_array_equal(norms.normalised([0.0, 0.0]), [0.0, 0.0])
    np.testing.assert_allclose(norms.normalised([1.0, 4.0, 2.0]), [0.25, 1.0, 0.5])
    assert norms.normalised([]).shape == (0,)


def test_material_input_is_applied(points):
    obj = points[0]
    mine = bpy.data.materials.new("Mine")
    mod = nodes.attach_modifier(obj, glyph="ELLIPSOID", material=mine)
    assert {tuple(n) for _, _, n in instances(obj)} == {("Mine",)}
    nodes.attach_modifier(obj, material=material.ensure_material())
    assert {tuple(n) for _, _, n in instances(obj)} == {(material.MATERIAL_NAME,)}
    assert nodes.modifier_inputs(mod)["Glyph"] == glyphs.ensure_glyph("ELLIPSOID")   # kept


def test_partial_update_keeps_other_inputs(points):
    obj = points[0]
    mod = nodes.attach_modifier(obj, glyph="CONE", size=0.4, scale_by_value=0.0, align_axis="Y")
    again = nodes.attach_modifier(obj, size=0.1)
    assert again == mod and len(obj.modifiers) == 1
    got = nodes.modifier_inputs(mod)
    assert got["Size"] == pytest.approx(0.1)
    assert (got["Scale by Value"], got["Align Axis"]) == (0.0, "Y")
    assert got["Glyph"] == glyphs.ensure_glyph("CONE")


def test_zero_values_give_no_nan_and_directions_follow_the_gradient(clean_scene):
    """Points as the add-on writes them (``output.build_mesh``, not this file's helper), all
    values 0, directions the unit ``fields.gradient_at`` of a blob: every glyph is finite, of
    the plain size (no value to scale by), at its point, and its Z axis along the gradient
    recomputed at the glyph's own position. A direction attribute the writer names differently
    from what the node group reads leaves the glyphs unrotated and fails here."""
    from ptree_addon import fields
    from ptree_addon.blender.draw import output
    from ptree_addon.sampling.pipeline import Scatter
    from tests.volumes import centres, gaussians
    n = 12
    values = gaussians(centres(n), ((4.0, 6.5, 5.0), 12.0))
    rng = np.random.default_rng(11)
    pos = rng.uniform(1.0, n - 1.0, (40, 3))
    pos = pos[np.linalg.norm(pos - [4.0, 6.5, 5.0], axis=1) > 2.0][:12]   # clear of the top
    g = fields.gradient_at(values, pos).astype(np.float64)   # index = world here (unit voxels)
    zero = np.zeros(len(pos))
    scatter = Scatter(positions=pos, value=zero, pdf=zero, scale=zero,
                      direction=g / np.linalg.norm(g, axis=1, keepdims=True))
    obj = bpy.data.objects.new("Scatter", output.build_mesh("Scatter", scatter))
    bpy.context.scene.collection.objects.link(obj)
    nodes.attach_modifier(obj, glyph="ARROW", scale_by_value=0.0, size=0.2)
    found = instances(obj)
    assert len(found) == len(pos)
    mats = np.array([m for m, _, _ in found])
    assert np.isfinite(mats).all()
    at = mats[:, :3, 3]
    order = [int(np.argmin(np.linalg.norm(pos - p, axis=1))) for p in at]
    assert sorted(order) == list(range(len(pos)))
    np.testing.assert_allclose(at, pos[order], atol=1e-5)
    lin = mats[:, :3, :3]
    np.testing.assert_allclose(np.linalg.norm(lin, axis=1), 0.2, rtol=1e-5)
    want = fields.gradient_at(values, at.astype(np.float64))
    for m, w in zip(lin, want):
        assert angle(m[:, 2], w) < 1e-3, (m[:, 2], w)


def test_group_interface_and_defaults(clean_scene):
    tree = nodes.ensure_node_group()
    assert tree.name == nodes.GROUP_NAME and tree.bl_idname == "GeometryNodeTree"
    ins = {s.name: s for s in nodes.interface_sockets(tree, "INPUT")}
    assert list(ins) == ["Geometry", "Glyph", "Size", "Scale by Value", "Align Axis", "Material"]
    assert ins["Size"].default_value == pytest.approx(0.05) and ins["Size"].min_value == 0.0
    sbv = ins["Scale by Value"]
    assert (sbv.default_value, sbv.min_value, sbv.max_value, sbv.subtype) == (1, 0, 1, "FACTOR")
    assert ins["Align Axis"].socket_type == "NodeSocketMenu"
    assert ins["Align Axis"].default_value == "Z"
    idnames = {n.bl_idname for n in tree.nodes}
    assert "GeometryNodeRealizeInstances" not in idnames
    assert {"GeometryNodeInstanceOnPoints", "GeometryNodeSetMaterial",
            "GeometryNodeMenuSwitch"} <= idnames
    # the norms come with the points (norms.py): no per-evaluation statistics or stores
    assert not {"GeometryNodeAttributeStatistic", "GeometryNodeStoreNamedAttribute"} & idnames
    info = next(n for n in tree.nodes if n.bl_idname == "GeometryNodeObjectInfo")
    assert info.transform_space == "ORIGINAL"


def test_outdated_group_is_rebuilt_in_place_keeping_modifier_values(points):
    obj = points[0]
    mod = nodes.attach_modifier(obj, glyph="CUBE", size=0.2, align_axis="X")
    tree = mod.node_group
    before = nodes.modifier_inputs(mod)
    tree[nodes.VERSION_PROP] = 0
    tree.nodes.new("GeometryNodeRealizeInstances")
    for name in ("ptree_value_norm", "ptree_scale_norm"):      # as a version-2 scene's points
        obj.data.attributes.remove(obj.data.attributes[name])
    again = nodes.ensure_node_group()
    assert again == tree and len(bpy.data.node_groups) == 1
    assert tree[nodes.VERSION_PROP] == nodes.NODES_VERSION
    assert "GeometryNodeRealizeInstances" not in {n.bl_idname for n in tree.nodes}
    assert nodes.modifier_inputs(mod) == before
    assert obj.data.attributes.get("ptree_scale_norm") is not None    # the old points migrated
    check_glyphs(instances(obj), *points[1:], axis="X", size=0.2)


def test_wrong_interface_is_rebuilt(points):
    obj, pos, val, dirs = points
    mod = nodes.attach_modifier(obj, glyph="ARROW", size=0.2, scale_by_value=0.5,
                                align_axis="Y", material=material.ensure_material())
    before = nodes.modifier_inputs(mod)
    tree = mod.node_group
    tree.interface.new_socket("Extra", in_out="INPUT", socket_type="NodeSocketInt")
    assert nodes.ensure_node_group() == tree
    assert "Extra" not in {s.name for s in nodes.interface_sockets(tree)}
    # New socket identifiers, values carried over by name, and the modifier still evaluates.
    assert nodes.modifier_inputs(mod) == before
    check_glyphs(instances(obj), pos, val, dirs, axis="Y", size=0.2, scale_by_value=0.5)
    nodes.attach_modifier(obj, glyph="CONE", align_axis="X")
    check_glyphs(instances(obj), pos, val, dirs, axis="X", size=0.2, scale_by_value=0.5)


def test_name_clash_with_a_users_group(clean_scene):
    theirs = bpy.data.node_groups.new(nodes.GROUP_NAME, "GeometryNodeTree")
    ours = nodes.ensure_node_group()
    assert ours != theirs and len(theirs.nodes) == 0
    assert nodes.ensure_node_group() == ours


def test_ensure_twice_creates_nothing(points):
    obj = points[0]
    first = (nodes.ensure_node_group(), material.ensure_material(),
             [glyphs.ensure_glyph(k) for k in glyphs.GLYPHS])
    nodes.attach_modifier(obj, glyph="ARROW", material=first[1])

    def counts():
        return (len(bpy.data.node_groups), len(bpy.data.objects), len(bpy.data.meshes),
                len(bpy.data.materials), len(bpy.data.collections), len(obj.modifiers))

    before = counts()
    second = (nodes.ensure_node_group(), material.ensure_material(),
              [glyphs.ensure_glyph(k) for k in glyphs.GLYPHS])
    nodes.attach_modifier(obj, glyph="ARROW", material=second[1])
    assert counts() == before and second == first


def test_set_input_by_unknown_name(points):
    mod = nodes.attach_modifier(points[0], glyph="ARROW")
    with pytest.raises(KeyError):
        nodes.set_modifier_input(mod, "Colour", 1.0)


# -- glyphs --------------------------------------------------------------------------------------

def test_glyph_shapes(clean_scene):
    want_bounds = {"ARROW": ((-0.1, -0.1, 0.0), (0.1, 0.1, 1.0)),
                   "CONE": ((-0.25, -0.25, 0.0), (0.25, 0.25, 1.0)),
                   "ELLIPSOID": ((-0.25, -0.25, -0.5), (0.25, 0.25, 0.5)),
                   "CUBE": ((-0.25, -0.25, -0.25), (0.25, 0.25, 0.25))}
    for kind in glyphs.GLYPHS:
        obj = glyphs.ensure_glyph(kind)
        mesh = obj.data
        assert obj.name == "PTree " + kind.title() and obj[glyphs.GLYPH_PROP] == kind
        tris = sum(len(p.vertices) - 2 for p in mesh.polygons)
        assert 0 < tris <= 200
        co = np.empty(3 * len(mesh.vertices))
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        lo, hi = want_bounds[kind]
        np.testing.assert_allclose(co.min(axis=0), lo, atol=1e-6)
        np.testing.assert_allclose(co.max(axis=0), hi, atol=1e-6)
        # closed and outward: the divergence theorem gives a positive volume
        vol = 0.0
        for poly in mesh.polygons:
            v = [co[i] for i in poly.vertices]
            for a, b in zip(v[1:-1], v[2:]):
                vol += np.dot(v[0], np.cross(a, b)) / 6
        assert vol > 0
        assert any(p.use_smooth for p in mesh.polygons) == (kind != "CUBE")


def test_library_is_linked_but_never_shown(points):
    obj = points[0]
    nodes.attach_modifier(obj, glyph="ARROW")
    glyph = glyphs.ensure_glyph("ARROW")
    lib = bpy.data.collections[glyphs.LIBRARY_NAME]
    scene = bpy.context.scene
    assert lib.name in scene.collection.children and glyph.name in lib.objects
    assert not glyph.visible_get()
    assert glyph.name not in visible_objects() and obj.name in visible_objects()
    assert glyph not in {orig for _, orig, _ in instances(obj)}
    assert lib.hide_render and lib.hide_viewport
    # A view layer added later has the collection included, but it is still hidden there.
    scene.view_layers.new("Other")
    glyphs.ensure_glyph("CONE")
    for layer in scene.view_layers:
        assert not glyph.visible_get(view_layer=layer)


def test_glyph_recreated_after_user_deletes_it(clean_scene):
    def cones():
        return [o for o in bpy.data.objects if o.get(glyphs.GLYPH_PROP) == "CONE"]

    glyph = glyphs.ensure_glyph("CONE")
    glyph.data.clear_geometry()                      # emptied: its mesh is rebuilt in place
    again = glyphs.ensure_glyph("CONE")
    assert again == glyph and len(again.data.polygons) > 0 and cones() == [glyph]
    bpy.data.meshes.remove(glyph.data)               # Blender removes the object with its mesh
    third = glyphs.ensure_glyph("CONE")
    assert third.name == "PTree Cone" and len(third.data.polygons) > 0
    assert third.name in bpy.data.collections[glyphs.LIBRARY_NAME].objects
    bpy.data.objects.remove(third)
    assert cones() == [] and glyphs.ensure_glyph("CONE").data.polygons
    assert len(cones()) == 1
    renamed = glyphs.ensure_glyph("CUBE")
    renamed.name = "My cube"
    assert glyphs.ensure_glyph("cube") == renamed       # found by its marker; kinds any case


def test_user_mesh_as_glyph_ignores_its_transform(points):
    obj, pos, val, dirs = points
    mesh = bpy.data.meshes.new("Tetra")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [],
                     [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)])
    user = bpy.data.objects.new("Tetra", mesh)
    bpy.context.scene.collection.objects.link(user)
    user.location = (5, 5, 5)
    user.scale = (3, 3, 3)
    user.rotation_euler = (0.3, 0.2, 0.1)
    assert glyphs.glyph_object(user) == user
    mod = nodes.attach_modifier(obj, glyph=user)
    check_glyphs(instances(obj), pos, val, dirs)
    assert nodes.modifier_inputs(mod)["Glyph"] == user


def test_invalid_glyphs(points):
    obj = points[0]
    empty = bpy.data.objects.new("Empty", None)
    camera = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    hollow = bpy.data.objects.new("Hollow", bpy.data.meshes.new("Hollow"))
    for bad in ("SPHERE", "", empty, camera, hollow, 3, None, bpy.data.meshes.new("m")):
        with pytest.raises(GlyphError):
            glyphs.glyph_object(bad)
    with pytest.raises(GlyphError):
        nodes.attach_modifier(obj, glyph="TEAPOT")
    with pytest.raises(GlyphError):
        nodes.attach_modifier(obj, glyph=obj)             # its own glyph: a dependency cycle
    assert issubclass(GlyphError, PTreeError)
    assert len(obj.modifiers) == 0                        # validated before touching anything


def test_curve_object_as_glyph(points):
    obj = points[0]
    curve = bpy.data.curves.new("Ring", "CURVE")
    spline = curve.splines.new("POLY")
    spline.points.add(3)
    for p, co in zip(spline.points, [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]):
        p.co = (*co, 1.0)
    curve.bevel_depth = 0.05
    user = bpy.data.objects.new("Ring", curve)
    nodes.attach_modifier(obj, glyph=user)
    assert len(instances(obj)) == len(points[1])


# -- the material --------------------------------------------------------------------------------

def test_material_reads_the_instancer_attribute(clean_scene):
    mat = material.ensure_material()
    tree = mat.node_tree
    attr = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeAttribute")
    assert (attr.attribute_type, attr.attribute_name) == ("INSTANCER", "ptree_value_norm")
    ramp = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeValToRGB")
    assert len(ramp.color_ramp.elements) >= 5
    assert ramp.inputs[0].is_linked and ramp.outputs[0].links[0].to_socket.name == "Base Color"
    out = next(n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    assert out.inputs["Surface"].is_linked
    lum = [0.2126 * e.color[0] + 0.7152 * e.color[1] + 0.0722 * e.color[2]
           for e in ramp.color_ramp.elements]
    assert lum == sorted(lum)                            # perceptual ramp: rising lightness
    assert tuple(mat.diffuse_color)[:3] != (0.8, 0.8, 0.8)
    assert material.ensure_material() == mat and len(bpy.data.materials) == 1


# -- persistence ---------------------------------------------------------------------------------

def test_save_and_reopen(points, tmp_path):
    obj, pos, val, dirs = points
    mine = bpy.data.materials.new("Mine")
    mod = nodes.attach_modifier(obj, glyph="ELLIPSOID", size=0.3, scale_by_value=0.5,
                                align_axis="Y", material=mine)
    before = {k: (v.name if hasattr(v, "name") else v) for k, v in
              nodes.modifier_inputs(mod).items()}
    count = len(instances(obj))
    name = obj.name
    path = str(tmp_path / "glyphs.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects[name]          # the old Python objects died with the file
    mod = obj.modifiers[nodes.MODIFIER_NAME]
    after = {k: (v.name if hasattr(v, "name") else v) for k, v in
             nodes.modifier_inputs(mod).items()}
    assert after == before
    assert len(instances(obj)) == count
    check_glyphs(instances(obj), pos, val, dirs, axis="Y", size=0.3, scale_by_value=0.5)
    groups = len(bpy.data.node_groups)
    assert nodes.ensure_node_group() == mod.node_group and len(bpy.data.node_groups) == groups
    assert not glyphs.ensure_glyph("ELLIPSOID").visible_get()


# -- a picture -----------------------------------------------------------------------------------

def _render(scene, path):
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], np.float32).reshape(img.size[1], img.size[0], -1)[..., :3]
    bpy.data.images.remove(img)
    return px


def test_workbench_render_shows_glyphs(clean_scene, tmp_path):
    scene = clean_scene
    g = np.linspace(-0.9, 0.9, 10)
    pos = np.array([(x, y, 0.0) for x in g for y in g])
    obj = make_points(pos, np.linspace(1, 2, 100), np.zeros((100, 3)))
    mod = nodes.attach_modifier(obj, glyph="CUBE", size=0.3, scale_by_value=0.0,
                                material=material.ensure_material())
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location = (0, 0, 4)                 # rest pose looks down -Z at the plane
    scene.camera = cam
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.display.shading.color_type = "MATERIAL"
    scene.render.resolution_x = scene.render.resolution_y = 64
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.dither_intensity = 0.0      # else the flat background gets 1/255 noise
    with_glyphs = _render(scene, str(tmp_path / "glyphs.png"))
    mod.show_render = False
    background = _render(scene, str(tmp_path / "empty.png"))
    assert background.std(axis=(0, 1)).max() < 1e-3         # the world background alone
    differ = np.abs(with_glyphs - background).max(axis=2) > 0.02
    assert 0.05 < differ.mean() < 0.95


def test_cycles_colours_glyphs_by_value(clean_scene, tmp_path):
    """The material really reads the per-instance ptree_value_norm (Cycles, 4 samples)."""
    scene = clean_scene
    obj = make_points([(-0.5, 0, 0), (0.5, 0, 0)], [0.0, 1.0], np.zeros((2, 3)))
    nodes.attach_modifier(obj, glyph="CUBE", size=1.2, scale_by_value=0.0,
                          material=material.ensure_material())
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    scene.collection.objects.link(cam)
    cam.location = (0, 0, 4)
    scene.camera = cam
    world = bpy.data.worlds.new("White")
    scene.world = world
    world.color = (1, 1, 1)
    if world.node_tree is not None:                     # 5.0+: worlds always have nodes
        for node in world.node_tree.nodes:
            if node.bl_idname == "ShaderNodeBackground":
                node.inputs["Color"].default_value = (1, 1, 1, 1)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 4
    scene.render.resolution_x, scene.render.resolution_y = 32, 16
    scene.render.image_settings.file_format = "PNG"
    px = _render(scene, str(tmp_path / "cycles.png"))
    low, high = px[8, 9], px[8, 22]                     # centres of the value 0 and 1 cubes
    assert low[2] > low[1]                              # viridis 0: purple (blue over green)
    assert high[0] > high[2] and high[1] > high[2]      # viridis 1: yellow


def test_scale_follows_ptree_scale_and_colour_follows_the_value(clean_scene):
    # the scatter may size glyphs by something other than the value (importance, magnitude)
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], float)
    val = np.array([1.0, 2.0, 4.0])
    scale = np.array([3.0, 1.5, 0.75])
    dirs = np.zeros((3, 3))
    obj = make_points(pos, val, dirs, scale=scale)
    nodes.attach_modifier(obj, glyph="CUBE", size=0.2, scale_by_value=1.0)
    check_glyphs(instances(obj), pos, scale, dirs, size=0.2, scale_by_value=1.0)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    geometry = ev.evaluated_geometry()
    cloud = geometry.instances_pointcloud()
    norm = np.array([d.value for d in cloud.attributes["ptree_value_norm"].data])
    np.testing.assert_allclose(norm, val / val.max(), rtol=1e-6)
