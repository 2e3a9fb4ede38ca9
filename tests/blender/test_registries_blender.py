"""A source kind that exists only in this test, registered as a new kind would be (its
description in ``settings.kinds``, its reader in ``blender.read.sources``): the panel's Source
list, its rows, the operators' poll, the scatter service and the output take it with no other
file changed (issue 21's trace of what one new kind touches)."""
import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import ptree_addon  # noqa: E402
from ptree_addon.blender.read import sources  # noqa: E402
from ptree_addon.blender.ui import source_panels  # noqa: E402
from ptree_addon.io.grid import Grid  # noqa: E402
from ptree_addon.settings import kinds, table  # noqa: E402

KIND = "TESTKIND"


def _resolve(context, v, settings_key, obj=None, frame=None):
    """A 12^3 ramp, 0.25 m voxels, read on demand (its key: the kind and the settings)."""
    def read():
        x = np.arange(12, dtype=np.float32)
        ramp = np.broadcast_to(x[:, None, None] + 1, (12, 12, 12)).copy()
        return Grid(values=ramp, index_to_world=np.diag([0.25, 0.25, 0.25, 1.0]),
                    source="test", name="ramp")
    return sources.Source(KIND, "Ramp", f"{KIND}:Ramp", (KIND,) + settings_key, read)


@pytest.fixture
def test_kind(scene):
    kinds.register(kinds.SourceKind(KIND, "Test ramp", "A source kind of this test only"))
    sources.register_reader(KIND, sources.Reader(
        _resolve, lambda context, p: None if p.count != 7 else "the test kind's poll message"))
    was = hasattr(bpy.types.Scene, "ptree")
    if was:                    # the enum of kinds is made when the add-on registers
        ptree_addon.unregister()
    ptree_addon.register()
    yield KIND
    ptree_addon.unregister()
    sources.unregister_reader(KIND)
    kinds.unregister(KIND)
    if was:
        ptree_addon.register()


def test_a_registered_source_kind_scatters_through_the_panel_and_the_operators(test_kind):
    p = bpy.context.scene.ptree
    p.source = test_kind                                   # offered by the panel's list
    assert p.source == test_kind
    assert source_panels.DRAWERS.get(test_kind, source_panels.draw_rows) is \
        source_panels.draw_rows                            # drawn from the table's rows

    class Column:                                          # records what a drawer draws
        def __init__(self):
            self.drawn = []

        def prop(self, data, name, **kw):
            self.drawn.append(name)
    col = Column()
    source_panels.draw_source(col, p, bpy.context)
    assert col.drawn == []                # every source row of the table names other kinds
    p.source, col.drawn = "STACK", []
    source_panels.draw_rows(col, p, bpy.context)       # the generic drawer, on a known kind
    assert sorted(col.drawn) == ["channel", "stack_folder", "top_down", "voxel_size"]
    p.source = test_kind
    assert bpy.ops.ptree.scatter_glyphs(count=300, seed=2, orient="NONE") == {'FINISHED'}
    out = bpy.data.objects["Ramp Glyphs"]
    assert out["ptree_source"] == f"{test_kind}:Ramp" and len(out.data.vertices) == 300
    x = np.array([v.co.x for v in out.data.vertices])
    assert x.min() >= 0.0 and x.max() <= 3.0           # inside the 12 x 0.25 m box
    # the ramp's density rises along x, (i + 1) in voxel i: the exact mean and standard
    # deviation of x, and a bound of 3 standard errors of 300 independent points (Sobol'
    # points, stratified, do better)
    i = np.arange(12)
    w = (i + 1) / (i + 1).sum()
    mean = 0.25 * (w * (i + 0.5)).sum()
    sd = 0.25 * np.sqrt((w * ((i + 0.5) ** 2 + 1 / 12)).sum() - (mean / 0.25) ** 2)
    assert abs(x.mean() - mean) < 3 * sd / np.sqrt(300), (x.mean(), mean)
    # the kind's own poll message reaches the operators
    p.count = 7
    with pytest.raises(RuntimeError, match="the test kind's poll message"):
        bpy.ops.ptree.scatter_glyphs()
    p.count = 300
    # a slice works on a 3D kind, by its registration (dims), not its name
    assert table.kinds.get(test_kind).dims == 3
    assert bpy.ops.ptree.glyph_slice(slice_axis="Z", slice_position=0.5, count=100) == \
        {'FINISHED'}
    assert len(bpy.data.objects["Ramp Slice"].data.vertices) == 100
