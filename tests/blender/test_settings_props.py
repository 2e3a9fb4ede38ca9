"""The settings table reaches Blender: every panel row is a property of the scene's group,
every operator row an argument of Scatter glyphs (and Glyph slice), and a script can pass source
settings such as ``channel`` that used to be panel-only."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.sampling import pipeline
from ptree_addon.settings import table  # noqa: E402


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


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


def test_panel_settings_missing_from_the_operators_are_only_the_ui_only_ones():
    # generated properties, not rows: a panel setting a script cannot pass fails here
    group = _rna_names(bpy.types.Scene.bl_rna.properties["ptree"].fixed_type)
    ops = _rna_names(bpy.ops.ptree.scatter_glyphs.get_rna_type()) \
        | _rna_names(bpy.ops.ptree.glyph_slice.get_rna_type())
    panel_rows = {s.name for s in table.SETTINGS} & group
    assert panel_rows - ops == {"slice_live"}


class _Recording(dict):
    """Settings that note every name read from them."""
    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.read = set()

    def __getitem__(self, name):
        self.read.add(name)
        return super().__getitem__(name)

    def get(self, name, default=None):
        self.read.add(name)
        return super().get(name, default)


def _sources(tmp_path):
    """A scene with one source of each kind: kind -> how to point the panel at it."""
    from tests.blender.test_addon import two_blobs, volume_object
    from tests.io.test_image import write_png
    obj = volume_object(tmp_path, two_blobs(12), name="Rec")
    img = bpy.data.images.new("rec", 8, 6)
    stack = tmp_path / "stack"
    stack.mkdir()
    for z in range(3):
        write_png(stack / f"s{z:02d}.png", np.full((8, 6, 4), 0.25 * (z + 1)))
    return obj, {"VOLUME": {}, "IMAGE": {"image": img}, "STACK": {"stack_folder": str(stack)},
                 "FILE": {"file_path": obj.data.filepath}}


@pytest.mark.parametrize("kind", table.kinds.names())
def test_a_source_reads_only_build_settings(kind, tmp_path):
    # what a source's reader is given must be in the tree-cache key, or a change to it would
    # silently reuse a stale tree; the memory budget only refuses (it never changes the grid)
    from ptree_addon.blender.service import scatter
    from ptree_addon.blender.read import sources
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    obj, given = _sources(tmp_path)
    bpy.context.view_layer.objects.active = obj
    v = _Recording(scatter.scene_values(bpy.context.scene), source=kind, **given[kind])
    src = sources.resolve(bpy.context, v)
    v.read.clear()
    grid = src.read()
    assert grid.values.size > 0
    key_names = {name for name, _ in table.cache_key(kind, v)[1:]}
    assert key_names == {s.name for s in table.build_rows(kind)}
    assert "downsample" in v.read, "the recording saw nothing: read() no longer reads v"
    outside = v.read - key_names - {"budget"}
    assert not outside, f"{kind} read() uses settings outside the cache key: {sorted(outside)}"


def test_glyph_slice_axis_and_position_are_aliases(tmp_path):
    # the names the slice operator was first specified with (README scripts may use them)
    from tests.blender.test_addon import outputs, positions, two_blobs, volume_object
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    volume_object(tmp_path, two_blobs(16), name="Alias")
    p = bpy.context.scene.ptree

    def slice_glyphs(**kw):
        p.slice_axis, p.slice_position = "Z", 0.5        # the panel's own slice, not asked for
        assert bpy.ops.ptree.glyph_slice(count=300, **kw) == {'FINISHED'}
        (obj,) = outputs()
        assert (p.slice_axis, round(p.slice_position, 6)) == ("X", 0.3)   # what was done
        return positions(obj)

    named = slice_glyphs(slice_axis="X", slice_position=0.3)
    alias = slice_glyphs(axis="X", position=0.3)
    assert len(named) == 300
    np.testing.assert_array_equal(alias, named)
