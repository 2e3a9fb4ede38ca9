"""What a user sees on the first click: glyphs sized for the volume at any scale (Auto size), and
glyph settings that reach the existing output at once, without re-sampling."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from tests.blender.test_addon import outputs, positions, two_blobs, volume_object  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


def _size(obj):
    from ptree_addon.blender.draw import nodes
    return nodes.modifier_inputs(obj.modifiers[nodes.MODIFIER_NAME])["Size"]


@pytest.mark.parametrize("extent", [100.0, 0.1])
def test_first_click_sizes_glyphs_for_the_volume(scene, tmp_path, extent):
    n = 24
    volume_object(tmp_path, two_blobs(n), voxel=extent / n)
    assert bpy.ops.ptree.scatter_glyphs() == {'FINISHED'}        # the panel's defaults
    size = _size(outputs()[0])
    # the volume spans n voxels of extent/n: glyphs between 1/200 and 1/20 of it
    assert extent / 200 <= size <= extent / 20, (size, extent)
    assert bpy.context.scene.ptree.glyph_size == pytest.approx(size)   # the panel shows it


def test_auto_size_follows_the_count(scene, tmp_path):
    volume_object(tmp_path, two_blobs(32), voxel=1.0)
    # counts where neither size meets the 1/200 .. 1/20 guard rails (32 and 0.16 here)
    bpy.ops.ptree.scatter_glyphs(count=4000)
    s1 = _size(outputs()[0])
    bpy.ops.ptree.scatter_glyphs(count=32000)
    s8 = _size(outputs()[0])
    # spacing ~ (volume / N)^(1/3): eight times the glyphs, half the size
    assert s8 == pytest.approx(s1 / 2, rel=1e-6)


def test_panel_size_reaches_the_modifier_without_resampling(scene, tmp_path):
    volume_object(tmp_path, two_blobs(), voxel=0.1)
    bpy.ops.ptree.scatter_glyphs(count=300)
    obj = outputs()[0]
    p0 = positions(obj).copy()
    mesh = obj.data.name
    p = bpy.context.scene.ptree
    p.glyph_size = 0.37                         # as a drag in the panel: an update callback
    assert not p.glyph_size_auto                # an explicit size turns Auto off
    assert _size(obj) == pytest.approx(0.37)
    assert obj.data.name == mesh and np.array_equal(positions(obj), p0)   # not re-sampled
    p.scale_by_value = 0.0
    p.align_axis = "X"
    from ptree_addon.blender.draw import nodes
    inputs = nodes.modifier_inputs(obj.modifiers[nodes.MODIFIER_NAME])
    assert inputs["Scale by Value"] == pytest.approx(0.0)
    assert nodes.get_modifier_input(obj.modifiers[nodes.MODIFIER_NAME], "Align Axis") in ("X", 0)
    p.glyph = "CUBE"
    glyph = nodes.get_modifier_input(obj.modifiers[nodes.MODIFIER_NAME], "Glyph")
    assert glyph is not None and "Cube" in glyph.name
    # and the explicit size holds on the next scatter with another count
    bpy.ops.ptree.scatter_glyphs(count=900)
    assert _size(outputs()[0]) == pytest.approx(0.37)


def _by_role():
    return {o["ptree_output"]: o for o in outputs()}


def test_a_slice_does_not_resize_the_volume_scatter(scene, tmp_path):
    volume_object(tmp_path, two_blobs(), voxel=0.1)
    assert bpy.ops.ptree.scatter_glyphs(count=2000) == {'FINISHED'}
    assert bpy.ops.ptree.glyph_slice(slice_axis="Z", slice_position=0.3) == {'FINISHED'}
    out = _by_role()
    s_scatter, s_slice = _size(out["SCATTER"]), _size(out["SLICE"])
    assert s_scatter != pytest.approx(s_slice, rel=0.05)    # a plane's spacing is not a volume's
    p = bpy.context.scene.ptree
    assert p.glyph_size_auto and p.glyph_size == pytest.approx(s_slice)   # the panel: the slice
    p0 = positions(out["SCATTER"]).copy()
    p.align_axis = "X"                    # a live-look change: each output keeps its own size
    assert _size(out["SCATTER"]) == pytest.approx(s_scatter)
    assert _size(out["SLICE"]) == pytest.approx(s_slice)
    assert np.array_equal(positions(out["SCATTER"]), p0)
    p.glyph = "CONE"
    assert _size(out["SCATTER"]) == pytest.approx(s_scatter)
    # an explicit size is one size for every output ...
    p.glyph_size = 0.123
    assert not p.glyph_size_auto
    assert _size(out["SCATTER"]) == pytest.approx(0.123)
    assert _size(out["SLICE"]) == pytest.approx(0.123)
    # ... and Auto size back on restores each output's own at once, without re-sampling
    p.glyph_size_auto = True
    assert _size(out["SCATTER"]) == pytest.approx(s_scatter)
    assert _size(out["SLICE"]) == pytest.approx(s_slice)
    assert p.glyph_size == pytest.approx(s_scatter)          # the panel shows the scatter's
    assert p.glyph_size_auto                                  # showing it kept Auto on
    assert np.array_equal(positions(out["SCATTER"]), p0)


def test_auto_size_on_restores_an_output_made_with_an_explicit_size(scene, tmp_path):
    volume_object(tmp_path, two_blobs(), voxel=0.1)
    bpy.ops.ptree.scatter_glyphs(count=500, glyph_size=0.4)     # explicit: Auto off
    obj = outputs()[0]
    p = bpy.context.scene.ptree
    assert not p.glyph_size_auto and _size(obj) == pytest.approx(0.4)
    auto = obj["ptree_auto_size"]                  # its auto size was kept all the same
    assert 0 < auto != pytest.approx(0.4)
    p.glyph_size_auto = True
    assert _size(obj) == pytest.approx(auto)


def test_panel_material_recolours_the_output_at_once(scene, tmp_path):
    from ptree_addon.blender.draw import material, nodes
    volume_object(tmp_path, two_blobs(), voxel=0.1)
    bpy.ops.ptree.scatter_glyphs(count=300)
    obj = outputs()[0]
    mod = obj.modifiers[nodes.MODIFIER_NAME]
    assert nodes.get_modifier_input(mod, "Material") == material.ensure_material()  # default
    assert bpy.context.scene.ptree.glyph_material == material.ensure_material()   # shown
    p0, mesh = positions(obj).copy(), obj.data.name
    mine = bpy.data.materials.new("Mine")
    p = bpy.context.scene.ptree
    p.glyph_material = mine
    assert nodes.get_modifier_input(mod, "Material") == mine
    assert obj.data.name == mesh and np.array_equal(positions(obj), p0)    # not re-sampled
    bpy.ops.ptree.scatter_glyphs(count=400)            # kept by the next scatter
    assert nodes.get_modifier_input(mod, "Material") == mine
    p.glyph_material = None                            # empty: the add-on's viridis again
    assert nodes.get_modifier_input(mod, "Material") == material.ensure_material()
    bpy.ops.ptree.scatter_glyphs(count=400)            # and the panel names it again
    assert p.glyph_material == material.ensure_material()
    # and from a script, by name
    bpy.ops.ptree.scatter_glyphs(count=400, glyph_material="Mine")
    assert nodes.get_modifier_input(mod, "Material") == mine
    with pytest.raises(RuntimeError, match="glyph_material: no material named 'Nope'"):
        bpy.ops.ptree.scatter_glyphs(count=400, glyph_material="Nope")


def test_the_grid_list_wraps_instead_of_being_cut():
    """Blender cuts a long label short mid-word ("velocity (vect... (float)"): the panel lists
    the grids over lines of about the sidebar's width, every grid whole, in order."""
    from ptree_addon.blender.ui.source_panels import wrapped
    items = ["density (float)", "velocity (vector)", "heat (float)", "flame (float)",
             "temperature (float)"]
    lines = wrapped(items, "Grids: ")
    assert lines[0].startswith("Grids: density (float)") and len(lines) > 1
    assert all(len(line) <= 42 for line in lines)
    assert ", ".join(items) == " ".join(line.strip() for line in lines)[len("Grids: "):]
    assert wrapped(["density (float)"], "Grids: ") == ["Grids: density (float)"]


def test_file_notes_and_errors_wrap_instead_of_being_cut():
    """The File source's notes and errors (a skewed cell, "images carry no voxel size: ...")
    are labels of the sidebar's width, every word kept, the icon on the first."""
    from ptree_addon.blender.ui.source_panels import lines

    class Col:
        def __init__(self):
            self.labels = []

        def label(self, text, icon):
            self.labels.append((text, icon))
    note = "images carry no voxel size: set it below (x, y, slice spacing)"
    col = Col()
    lines(col, note, 'INFO')
    assert len(col.labels) > 1 and all(len(t) <= 40 for t, _ in col.labels)
    assert " ".join(t for t, _ in col.labels) == note
    assert [i for _, i in col.labels] == ['INFO'] + ['BLANK1'] * (len(col.labels) - 1)


def test_the_label_width_follows_the_sidebar():
    """The note "images carry no voxel size: set it below (x, y, slice spacing)" was cut after
    36 characters in the real 5.2 window's default 270-pixel sidebar at 40 a line: the width
    comes from the region, and a narrower or scaled-up sidebar gets fewer characters."""
    from types import SimpleNamespace as NS
    from ptree_addon.blender.ui.source_panels import label_width
    ctx = lambda w, s=1.0: NS(region=NS(width=w), preferences=NS(view=NS(ui_scale=s)))  # noqa
    assert label_width(ctx(270)) <= 36
    assert label_width(ctx(540)) > label_width(ctx(270)) > label_width(ctx(270, 1.5))
    assert label_width(ctx(60)) == 20 and label_width(NS()) == 40    # no region: the default
