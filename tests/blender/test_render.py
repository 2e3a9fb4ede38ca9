"""Pictures: the render camera frames the whole output in both directions, slices render
readably by default, and the colour legend (in the scene, and beside a batch picture)."""
import json

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Vector  # noqa: E402

from ptree_addon.blender.service import framing, legend, render
from ptree_addon.blender.draw import material, nodes  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402

from .pictures import glyph_mask, png_rgb  # noqa: E402
from .test_batch import batch, plume  # noqa: E402,F401  (the plume fixture)

SLACK = 1e-4          # float32 points, the projection's own rounding


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


def fake_output(dims, n=60, seed=0, size=None, glyph="ARROW", scale_by_value=0.0, box=None,
                center=(0.0, 0.0, 0.0)):
    """An output-like points object (the add-on's glyph modifier and attributes) filling a box
    of ``dims``; ``box``: a source box (world lo, hi) recorded as the scatter does."""
    rng = np.random.default_rng(seed)
    co = (rng.random((n, 3)) - 0.5) * np.array(dims, float) + np.array(center)
    co[:8] = (np.array([[x, y, z] for x in (-.5, .5) for y in (-.5, .5) for z in (-.5, .5)])
              * np.array(dims, float) + np.array(center))       # the box's own corners
    mesh = bpy.data.meshes.new("pts")
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", co.astype(np.float32).ravel())
    for name in (nodes.VALUE_ATTR, nodes.SCALE_ATTR):
        a = mesh.attributes.new(name, 'FLOAT', 'POINT')
        a.data.foreach_set("value", rng.random(n).astype(np.float32))
    d = mesh.attributes.new(nodes.DIRECTION_ATTR, 'FLOAT_VECTOR', 'POINT')
    d.data.foreach_set("vector", rng.normal(size=3 * n).astype(np.float32))
    obj = bpy.data.objects.new("Out", mesh)
    bpy.context.scene.collection.objects.link(obj)
    nodes.attach_modifier(obj, glyph=glyph, size=size if size else 0.05 * max(dims),
                          scale_by_value=scale_by_value, material=material.ensure_material())
    obj["ptree_output"] = "SCATTER"
    obj["ptree_source"] = "VOLUME:Smoke"
    obj["ptree_settings"] = json.dumps({"grid": "density"})
    if box is not None:
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        obj[framing.BOX_PROP] = [float(c) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                                for z in (lo[2], hi[2]) for c in (x, y, z)]
    bpy.context.view_layer.update()
    return obj


def projected(scene, cam, points):
    return np.array([tuple(world_to_camera_view(scene, cam, Vector(p)))[:2] for p in points])


def instance_points(obj):
    """World positions of every vertex of every glyph instance of ``obj`` (the real geometry)."""
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    out = []
    for inst in dg.object_instances:
        if inst.is_instance and inst.parent and inst.parent.original == obj:
            me = inst.object.data
            co = np.empty(3 * len(me.vertices), np.float32)
            me.vertices.foreach_get("co", co)
            m = np.array(inst.matrix_world)
            out.append(co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3])
    return np.concatenate(out)


def assert_inside(uv, margin=framing.MARGIN, right=1.0):
    assert uv[:, 0].min() >= margin - SLACK and uv[:, 0].max() <= right - margin + SLACK, uv
    assert uv[:, 1].min() >= margin - SLACK and uv[:, 1].max() <= 1 - margin + SLACK, uv


# ------------------------------------------------------------------------------- framing
BOXES = {"tall": (1.0, 1.0, 100.0), "wide": (100.0, 1.0, 1.0), "deep": (1.0, 100.0, 1.0),
         "flat-ish": (3.0, 2.0, 0.5)}


@pytest.mark.parametrize("resolution", [(160, 120), (120, 160), (200, 50)])
@pytest.mark.parametrize("shape", sorted(BOXES))
def test_camera_frames_the_box_in_both_directions(scene, shape, resolution):
    """Every view, landscape / portrait / panorama: the box of the glyphs grown by the glyph
    size projects inside the frame with the margin on all four sides, and it is a tight fit
    (it touches the margin in one direction)."""
    obj = fake_output(BOXES[shape])
    scene.render.resolution_x, scene.render.resolution_y = resolution
    for view in framing.VIEWS:
        cam = framing.frame(bpy.context, obj, view)
        points, normal = framing.framing(obj)
        assert normal is None
        uv = projected(scene, cam, points)
        assert_inside(uv)
        span = max(np.ptp(uv[:, 0]), np.ptp(uv[:, 1]))
        assert span > 1 - 2 * framing.MARGIN - 1e-3, (view, span)
        # the real glyph geometry: inside too (the box is a bound of it)
        assert_inside(projected(scene, cam, instance_points(obj)))


def test_the_tall_smoke_is_no_longer_cropped(scene):
    """The issue's case: a smoke 100 units tall in a landscape frame spanned -0.12..1.10 of
    the frame height; now its glyphs and its volume's box lie in [margin, 1 - margin]."""
    obj = fake_output((30.0, 30.0, 100.0), center=(0, 0, 50), size=1.5,
                      box=((-20, -20, 0), (20, 20, 104)))
    scene.render.resolution_x, scene.render.resolution_y = 160, 120
    for view in ("ISO", "FRONT", "SIDE"):
        cam = framing.frame(bpy.context, obj, view)
        points, _ = framing.framing(obj)
        assert_inside(projected(scene, cam, points))
        box = np.array(list(obj[framing.BOX_PROP])).reshape(-1, 3)
        uv = projected(scene, cam, box)
        assert_inside(uv)
        assert np.ptp(uv[:, 1]) > 0.85     # fitted by the height, as it must be


def test_glyph_reach_follows_size_glyph_and_scale_by_value(scene):
    obj = fake_output((2.0, 2.0, 2.0), size=0.5, glyph="CUBE", scale_by_value=0.0)
    cube = nodes.get_modifier_input(obj.modifiers[0], "Glyph")
    radius = max(Vector(v.co).length for v in cube.data.vertices)
    assert framing.glyph_reach(obj) == pytest.approx(0.5 * radius, rel=1e-6)
    nodes.set_modifier_input(obj.modifiers[0], "Scale by Value", 1.0)
    assert framing.glyph_reach(obj) == pytest.approx(0.5 * radius, rel=1e-6)   # scale/max <= 1
    nodes.set_modifier_input(obj.modifiers[0], "Size", 2.0)
    assert framing.glyph_reach(obj) == pytest.approx(2.0 * radius, rel=1e-6)


def test_a_flat_output_is_seen_head_on_from_the_views_side(scene):
    scene.render.resolution_x, scene.render.resolution_y = 160, 120
    obj = fake_output((4.0, 1e-7, 2.0), size=0.05, box=((-3, -5, -2), (3, 5, 2)))
    points, normal = framing.framing(obj)
    assert normal is not None and abs(abs(normal[1]) - 1) < 1e-6
    cam = framing.frame(bpy.context, obj, "ISO")
    forward = -Vector(np.array(cam.matrix_world)[:3, 2])
    assert forward.dot(Vector((0, 1, 0))) > 0.9999        # ISO is from -Y: the front
    cam = framing.frame(bpy.context, obj, "BACK")
    assert (-Vector(np.array(cam.matrix_world)[:3, 2])).dot(Vector((0, -1, 0))) > 0.9999
    # the volume's box enters as its shadow on the plane, so the slice is not shrunk by depth
    uv = projected(scene, cam, points)
    assert_inside(uv)
    # an oblique plane: looked at along its normal
    obj2 = fake_output((4.0, 1e-7, 2.0), seed=1)
    obj2.rotation_euler = (0.0, 0.0, 0.5236)
    bpy.context.view_layer.update()
    _, n2 = framing.framing(obj2)
    cam = framing.frame(bpy.context, obj2, "ISO")
    assert abs((-Vector(np.array(cam.matrix_world)[:3, 2])).dot(Vector(n2))) > 0.9999


def test_the_scatter_records_its_volumes_box(scene, tmp_path):
    v = np.full((8, 8, 40), 1e-3, np.float32)     # active everywhere: the box is the grid's
    v[3:5, 3:5, 10:30] = 1.0
    path = str(tmp_path / "tall.vdb")
    vdb.write_vdb(path, {"density": v}, voxel_size=2.5)
    vol = bpy.data.volumes.new("Tall")
    vol.filepath = path
    obj = bpy.data.objects.new("Tall", vol)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    assert bpy.ops.ptree.scatter_glyphs(count=300) == {'FINISHED'}
    out = next(o for o in bpy.data.objects if o.get("ptree_output"))
    box = np.array(list(out[framing.BOX_PROP])).reshape(-1, 3)
    assert np.allclose(box.max(axis=0) - box.min(axis=0), (20.0, 20.0, 100.0), atol=1e-6)
    scene.render.resolution_x, scene.render.resolution_y = 160, 120
    cam = framing.frame(bpy.context, out, "FRONT")
    assert_inside(projected(scene, cam, box))


# -------------------------------------------------------------------------- the batch picture
def glyph_fraction(png):
    rgb = png_rgb(png)
    return glyph_mask(rgb), rgb


def test_batch_tall_plume_front_is_not_cropped(tmp_path, plume):  # noqa: F811
    png = tmp_path / "front.png"
    r = batch(["--volume", plume, "--count", "3000", "--view", "FRONT", "--render", str(png),
               "--resolution", "160", "120"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    glyph, _ = glyph_fraction(png)
    assert glyph.mean() > 0.01
    assert not glyph[:3].any() and not glyph[-3:].any(), "glyphs touch the top or bottom"
    assert not glyph[:, :3].any() and not glyph[:, -3:].any()


def test_batch_slice_render_is_readable_by_default(tmp_path, plume):  # noqa: F811
    """--slice renders: scale-by-value is 0 unless given, so the glyphs on the plane are not
    specks (they were faint dots at the old default of 1)."""
    fractions = {}
    for name, extra in (("default", []), ("specks", ["--scale-by-value", "1"])):
        png = tmp_path / f"slice_{name}.png"
        r = batch(["--volume", plume, "--count", "2000", "--slice", "Y=0.45", "--render",
                   str(png), "--resolution", "160", "120"] + extra, tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
        fractions[name] = glyph_fraction(png)[0].mean()
    assert fractions["default"] > 0.01, fractions
    assert fractions["default"] > 2 * fractions["specks"], fractions


def test_batch_legend_beside_the_picture(tmp_path, plume):  # noqa: F811
    png = tmp_path / "legend.png"
    r = batch(["--volume", plume, "--count", "1500", "--engine", "CYCLES", "--legend",
               "--render", str(png), "--resolution", "200", "150"], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    glyph, rgb = glyph_fraction(png)
    h, w = glyph.shape
    # the colour bar: a column whose colours run from viridis purple (bottom) to yellow (top)
    sat = rgb.max(axis=-1) - rgb.min(axis=-1)
    cols = np.where((sat > 0.15).sum(axis=0) > 0.4 * h)[0]
    assert len(cols) and cols.min() > 0.6 * w, cols
    c = int(np.median(cols))
    rows = np.where(sat[:, c] > 0.15)[0]
    top, bottom = rgb[rows.max() - 2, c], rgb[rows.min() + 2, c]    # pixels: row 0 at the bottom
    assert top[0] > top[2] and top[1] > top[2], top                   # yellow
    assert bottom[2] > bottom[1], bottom                              # purple / blue
    # the glyphs are in the picture left of the legend column
    assert glyph[:, :cols.min() - 2].mean() > 0.005


@pytest.mark.parametrize("args, message", [
    (["--legend"], "--render"),
    (["--legend", "--render", "x.png"], "--engine CYCLES"),
])
def test_batch_legend_refusals(tmp_path, args, message):
    r = batch(["--volume", "x.vdb"] + args, tmp_path)
    assert r.returncode == 2 and message in r.stderr, r.stderr[-2000:]


# ------------------------------------------------------------------------- in the scene
def marked():
    return sorted(o.name for o in bpy.data.objects if o.get(legend.LEGEND_PROP))


def state():
    return sorted((o.name, o.parent.name if o.parent else None,
                   tuple(round(x, 5) for x in np.array(o.matrix_world).ravel()),
                   getattr(o.data, "body", None)) for o in bpy.data.objects
                  if o.get(legend.LEGEND_PROP))


def test_add_legend_in_the_scene_replaces_only_its_own_and_saves(scene, tmp_path):
    out = fake_output((2.0, 2.0, 4.0))
    bpy.context.view_layer.objects.active = out
    values = np.empty(len(out.data.vertices), np.float32)
    out.data.attributes[nodes.VALUE_ATTR].data.foreach_get("value", values)
    user = bpy.data.objects.new("PTree Legend Card", None)      # the user's, same name
    scene.collection.objects.link(user)

    assert bpy.ops.ptree.add_legend() == {'FINISHED'}            # no camera: beside
    bar = next(o for o in bpy.data.objects if o.get(legend.LEGEND_PROP) == legend.STRIP)
    assert bar.parent is None
    assert bar.matrix_world.translation.x > max(v.co.x for v in out.data.vertices)
    texts = {o.get(legend.LEGEND_PROP): o.data.body for o in bpy.data.objects
             if o.type == 'FONT' and o.get(legend.LEGEND_PROP)}
    assert texts == {legend.TEXTS[0]: f"{values.max():.3g}", legend.TEXTS[1]: "0",
                     legend.TEXTS[2]: "density"}
    # the bar: the same group and material as the glyphs, its value / max running 0..1
    mod = bar.modifiers[0]
    assert mod.node_group == out.modifiers[0].node_group
    assert nodes.get_modifier_input(mod, "Material") == material.ensure_material()
    v = np.empty(legend.CELLS, np.float32)
    bar.data.attributes[nodes.VALUE_ATTR].data.foreach_get("value", v)
    assert np.allclose(v / v.max(), np.linspace(0, 1, legend.CELLS), atol=1e-6)
    first = marked()

    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y = 96, 72
    framing.ensure_camera(scene, framing.framing(out)[0], "ISO")   # the add-on's camera
    assert bpy.ops.ptree.add_legend() == {'FINISHED'}
    assert bpy.ops.ptree.add_legend() == {'FINISHED'}            # again: still one legend
    assert marked() == first
    assert "PTree Legend Card" in bpy.data.objects and not user.get(legend.LEGEND_PROP)
    bar = next(o for o in bpy.data.objects if o.get(legend.LEGEND_PROP) == legend.STRIP)
    assert bar.parent == scene.camera
    card = next(o for o in bpy.data.objects if o.get(legend.LEGEND_PROP) == legend.CARD)
    bpy.context.view_layer.update()
    corners = [card.matrix_world @ Vector(c) for c in card.bound_box]
    uv = projected(scene, scene.camera, corners)
    assert uv.min() >= 0 and uv.max() <= 1 and uv[:, 0].min() > 0.5     # at the right

    before = state()
    path = str(tmp_path / "legend.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert state() == before
    bar = next(o for o in bpy.data.objects if o.get(legend.LEGEND_PROP) == legend.STRIP)
    assert nodes.get_modifier_input(bar.modifiers[0], "Material").name == \
        material.MATERIAL_NAME


def test_in_scene_legend_renders_the_colour_map(scene, tmp_path):
    """Cycles shows the bar in the ramp's colours: the same material, driven through the same
    node group's value / max."""
    out = fake_output((2.0, 2.0, 4.0))
    scene.render.resolution_x, scene.render.resolution_y = 120, 90
    framing.ensure_camera(scene, framing.framing(out)[0], "FRONT", reserve_right=0.3)
    bpy.context.view_layer.objects.active = out
    assert bpy.ops.ptree.add_legend() == {'FINISHED'}
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 4
    scene.cycles.device = 'CPU'
    scene.render.filepath = str(tmp_path / "scene_legend.png")
    bpy.ops.render.render(write_still=True)
    _, rgb = glyph_fraction(tmp_path / "scene_legend.png")
    bar = next(o for o in bpy.data.objects if o.get(legend.LEGEND_PROP) == legend.STRIP)
    w, h = scene.render.resolution_x, scene.render.resolution_y
    ends = [bar.matrix_world @ Vector((legend._BAR_W / 2, y, 0)) for y in (0.08, 0.92)]
    (ub, vb), (ut, vt) = projected(scene, scene.camera, ends)
    bottom = rgb[int(vb * h), int(ub * w)]
    top = rgb[int(vt * h), int(ut * w)]
    assert top[0] > top[2] and top[1] > top[2], top          # yellow end
    assert bottom[2] > bottom[1], bottom                      # purple end


def test_legend_of_nothing_is_refused(scene):
    assert bpy.ops.ptree.add_legend.poll()
    with pytest.raises(RuntimeError, match="scatter glyphs first"):
        bpy.ops.ptree.add_legend()
    assert marked() == []


def test_legend_spec_says_below_zero(scene):
    out = fake_output((1.0, 1.0, 1.0))
    a = out.data.attributes[nodes.VALUE_ATTR]
    v = np.linspace(-1, 2, len(out.data.vertices)).astype(np.float32)
    a.data.foreach_set("value", v)
    s = legend.spec(out)
    assert (s.low, s.high, s.below) == (0.0, 2.0, True)
    assert s.bottom == "≤ 0" and s.top == "2" and s.name == "density"
