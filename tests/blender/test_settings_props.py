"""The settings table reaches Blender: every panel row is a property of the scene's group,
every operator row an argument of Scatter glyphs (and Glyph slice), and a script can pass source
settings such as ``channel`` that used to be panel-only."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon import pipeline, settings as table  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def addon():
    import ptree_addon
    if not hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.register()
    yield
    if hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.unregister()


def _rna_names(struct) -> set:
    return {p.identifier for p in struct.bl_rna.properties}


def test_every_panel_row_is_a_scene_property():
    names = _rna_names(bpy.types.Scene.bl_rna.properties["ptree"].fixed_type)
    for s in table.SETTINGS:
        if s.panel:
            assert s.name in names, f"table row {s.name} is missing from the panel's settings"


def test_every_operator_row_is_an_operator_argument():
    scatter = _rna_names(bpy.ops.ptree.scatter_glyphs.get_rna_type())
    slice_ = _rna_names(bpy.ops.ptree.glyph_slice.get_rna_type())
    for s in table.SETTINGS:
        if not s.operator:
            continue
        assert s.name in slice_, f"table row {s.name} is not an argument of glyph_slice"
        if s.group != "slice":
            assert s.name in scatter, f"table row {s.name} is not an argument of scatter_glyphs"
    assert {"axis", "position"} <= slice_          # the first names, kept as aliases


def test_enum_items_and_defaults_come_from_the_table():
    group = bpy.types.Scene.bl_rna.properties["ptree"].fixed_type
    for s in table.SETTINGS:
        if s.panel and s.kind == "enum":
            prop = group.bl_rna.properties[s.name]
            assert [i.identifier for i in prop.enum_items] == list(s.identifiers), s.name
            assert prop.default == s.to_stored(s.default), s.name


def test_a_script_passes_an_image_channel(tmp_path):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    img = bpy.data.images.new("rg", 16, 8, alpha=True)
    px = np.zeros((8, 16, 4), np.float32)
    px[:, :8, 0] = 1.0          # red only on the left half
    px[:, 8:, 1] = 1.0          # green only on the right half
    px[..., 3] = 1.0
    img.pixels.foreach_set(px.ravel())
    scene = bpy.context.scene
    scene.ptree.source = "IMAGE"
    scene.ptree.image = img
    assert bpy.ops.ptree.scatter_glyphs(count=400, channel="R", orient="NONE") == {'FINISHED'}
    obj = next(o for o in bpy.data.objects if o.get("ptree_output"))
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    x = co.reshape(-1, 3)[:, 0]
    # the image plane is centred on the origin: red (the left half) is x < 0, and nothing else
    assert (x < 0).all() and len(x) == 400
    assert scene.ptree.channel == "R"              # written back: the panel shows what was done
    assert bpy.ops.ptree.scatter_glyphs(count=400, channel="G", orient="NONE") == {'FINISHED'}
    obj.data.vertices.foreach_get("co", co)
    assert (co.reshape(-1, 3)[:, 0] > 0).all()     # a new tree: channel is in the cache key


def test_out_of_range_operator_argument_is_refused_not_clamped():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    img = bpy.data.images.new("w", 4, 4)
    bpy.context.scene.ptree.source = "IMAGE"
    bpy.context.scene.ptree.image = img
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="count must be >= 1"):
        bpy.ops.ptree.scatter_glyphs(count=0)
    assert len(bpy.data.objects) == n
