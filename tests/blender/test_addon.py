"""The add-on end to end in the bpy wheel: operators, output, cache, save/reopen, errors.

Glyph counts are taken from the evaluated depsgraph (instances of our output object), so they
test what Blender draws, not only what we wrote.
"""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.core.stats import binomial_expected_tv  # noqa: E402
from tests.volumes import centres, gaussians  # noqa: E402


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


def two_blobs(n=24):
    c1, c2 = 0.3 * n, 0.7 * n
    v = gaussians(centres(n), ((c1, c1, c1), 0.02 * n * n), ((c2, c2, c2), 0.01 * n * n, 0.6))
    v[v < 0.05] = 0.0
    return v.astype(np.float32)


def volume_object(tmp_path, values, name="Blobs", voxel=0.1, origin=(0.0, 0.0, 0.0),
                  matrix=None):
    path = str(tmp_path / f"{name}.vdb")
    vdb.write_vdb(path, {"density": values}, voxel_size=voxel, origin=origin)
    vol = bpy.data.volumes.new(name)
    vol.filepath = path
    obj = bpy.data.objects.new(name, vol)
    bpy.context.scene.collection.objects.link(obj)
    if matrix is not None:
        obj.matrix_world = matrix
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    bpy.context.view_layer.update()
    return obj


def instances_of(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    dg.update()
    mats = [np.array(inst.matrix_world) for inst in dg.object_instances
            if inst.is_instance and inst.parent and inst.parent.original == obj]
    return np.array(mats).reshape(-1, 4, 4)


def outputs():
    return [o for o in bpy.data.objects if o.get("ptree_output")]


def point_attr(obj, name, width=1):
    a = obj.data.attributes[name]
    out = np.empty(len(a.data) * width, np.float32)
    a.data.foreach_get("vector" if width == 3 else "value", out)
    return out.reshape(-1, width) if width > 1 else out


def positions(obj):
    co = np.empty(3 * len(obj.data.vertices), np.float32)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def index_of_world(obj_matrix, voxel, origin, p):
    """World points to our corner-based index space of a write_vdb grid (box starting at 0)."""
    inv = np.linalg.inv(np.array(obj_matrix))
    local = (np.c_[p, np.ones(len(p))] @ inv.T)[:, :3]
    return (local - np.asarray(origin)) / voxel + 0.5


def test_scatter_exact_count_inside_bbox_none_in_empty(scene, tmp_path):
    from mathutils import Matrix
    v = two_blobs()
    m = Matrix.Translation((1, 2, 3)) @ Matrix.Rotation(0.5, 4, 'Z') @ Matrix.Scale(2.0, 4)
    obj = volume_object(tmp_path, v, matrix=m)
    assert bpy.ops.ptree.scatter_glyphs(count=777, seed=3, orient="GRADIENT") == {'FINISHED'}
    out = outputs()
    assert len(out) == 1 and out[0].name == "Blobs Glyphs"
    inst = instances_of(out[0])
    assert inst.shape[0] == 777
    # inside the volume's bounding box, in the volume object's own axes
    bb = np.array([list(c) for c in obj.bound_box])
    local = (np.c_[inst[:, :3, 3], np.ones(777)] @ np.linalg.inv(np.array(obj.matrix_world)).T)
    assert np.all(local[:, :3] >= bb.min(0) - 1e-5) and np.all(local[:, :3] <= bb.max(0) + 1e-5)
    # none where the density is zero: the active box starts at the first non-zero voxel
    nz = np.argwhere(v > 0)
    lo = nz.min(0)
    x = index_of_world(obj.matrix_world, 0.1, lo * 0.1, inst[:, :3, 3])
    j = np.clip(np.floor(x).astype(int), 0, None) + lo
    j = np.minimum(j, np.array(v.shape) - 1)
    assert np.all(v[j[:, 0], j[:, 1], j[:, 2]] > 0)
    # attributes
    attrs = out[0].data.attributes
    for name, kind in (("ptree_value", 'FLOAT'), ("ptree_pdf", 'FLOAT'),
                       ("ptree_direction", 'FLOAT_VECTOR')):
        assert attrs[name].data_type == kind and attrs[name].domain == 'POINT'
    d = point_attr(out[0], "ptree_direction", 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-4)
    assert np.all(point_attr(out[0], "ptree_pdf") > 0)
    assert np.all(point_attr(out[0], "ptree_value") > 0)
    assert scene.ptree.stat_count == 777 and scene.ptree.stat_leaves > 0


def test_rerun_replaces_only_its_own_output_and_reuses_the_tree(scene, tmp_path):
    obj = volume_object(tmp_path, two_blobs())
    bystander = bpy.data.objects.new("Blobs Glyphs", bpy.data.meshes.new("user mesh"))
    scene.collection.objects.link(bystander)
    bpy.ops.ptree.scatter_glyphs(count=100)
    assert not scene.ptree.stat_cached
    first = outputs()
    assert len(first) == 1 and first[0] != bystander
    bpy.ops.ptree.scatter_glyphs(count=250, seed=9)
    assert scene.ptree.stat_cached, "a change of count and seed must not rebuild the tree"
    out = outputs()
    assert len(out) == 1 and out[0] == first[0]
    assert len(out[0].data.vertices) == 250
    assert bystander.name in bpy.data.objects and len(bystander.data.vertices) == 0
    assert len([m for m in bpy.data.meshes if m.name.startswith("Blobs Glyphs")]) == 1
    # a second volume gets its own output; clearing one leaves the other
    obj2 = volume_object(tmp_path, two_blobs(16), name="Other")
    bpy.ops.ptree.scatter_glyphs(count=50)
    assert len(outputs()) == 2
    bpy.ops.ptree.clear_glyphs()
    assert [o.get("ptree_source") for o in outputs()] == ["VOLUME:Blobs"]
    assert obj.name in bpy.data.objects and obj2.name in bpy.data.objects


def test_modifier_tweaks_survive_a_rescatter(scene, tmp_path):
    from ptree_addon.blender.draw import nodes
    volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.scatter_glyphs(count=100, glyph_size=0.2)
    obj = outputs()[0]
    mod = obj.modifiers[nodes.MODIFIER_NAME]
    nodes.set_modifier_input(mod, "Size", 0.7)
    bpy.ops.ptree.scatter_glyphs(count=120)          # panel size unchanged: keep the tweak
    assert nodes.modifier_inputs(obj.modifiers[nodes.MODIFIER_NAME])["Size"] == \
        pytest.approx(0.7)
    bpy.ops.ptree.scatter_glyphs(count=120, glyph_size=0.3)   # an explicit change applies
    assert nodes.modifier_inputs(obj.modifiers[nodes.MODIFIER_NAME])["Size"] == \
        pytest.approx(0.3)


def test_moved_volume_moves_its_glyphs_without_rebuilding(scene, tmp_path):
    from mathutils import Matrix
    obj = volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.scatter_glyphs(count=200, seed=1)
    p0 = positions(outputs()[0]).copy()
    obj.matrix_world = Matrix.Translation((5, 0, 0))
    bpy.context.view_layer.update()
    bpy.ops.ptree.scatter_glyphs(count=200, seed=1)
    assert scene.ptree.stat_cached
    np.testing.assert_allclose(positions(outputs()[0]) - p0, np.tile([5, 0, 0], (200, 1)),
                               atol=1e-5)


def test_slice_puts_every_glyph_on_the_plane(scene, tmp_path):
    v = two_blobs()
    obj = volume_object(tmp_path, v, voxel=0.1)
    bpy.ops.ptree.scatter_glyphs(count=100)
    assert bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.4, count=300) \
        == {'FINISHED'}
    sl = [o for o in outputs() if o["ptree_output"] == "SLICE"]
    assert len(sl) == 1 and len(sl[0].data.vertices) == 300
    assert instances_of(sl[0]).shape[0] == 300
    # the position is a fraction of the grid's active box (voxel corners), inside Blender's
    # own bounds (which round out to OpenVDB's leaf nodes)
    nz = np.argwhere(v > 0)[:, 2]
    zlo, zhi = (nz.min() - 0.5) * 0.1, (nz.max() + 0.5) * 0.1
    bb = np.array([list(c) for c in obj.bound_box])
    assert bb[:, 2].min() <= zlo + 1e-6 and bb[:, 2].max() >= zhi - 1e-6
    z = zlo + 0.4 * (zhi - zlo)
    np.testing.assert_allclose(positions(sl[0])[:, 2], z, atol=1e-5)
    # the scatter output is still there, and moving the slider redraws the slice live
    assert len(outputs()) == 2
    scene.ptree.slice_position = 0.6
    z6 = zlo + 0.6 * (zhi - zlo)
    np.testing.assert_allclose(positions(sl[0])[:, 2], z6, atol=1e-5)


def test_save_and_reopen_keeps_every_point_and_attribute(scene, tmp_path):
    volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.scatter_glyphs(count=400, seed=4)
    obj = outputs()[0]
    before = {n: point_attr(obj, n, 3 if n == "ptree_direction" else 1).copy()
              for n in ("ptree_value", "ptree_pdf", "ptree_direction")}
    p = positions(obj).copy()
    path = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = outputs()[0]
    np.testing.assert_array_equal(positions(obj), p)
    for n, a in before.items():
        np.testing.assert_array_equal(point_attr(obj, n, 3 if n == "ptree_direction" else 1), a)
    assert instances_of(obj).shape[0] == 400


def test_image_scatter_follows_the_image(scene):
    img = bpy.data.images.new("half", 32, 16, alpha=True)
    px = np.zeros((16, 32, 4), np.float32)
    px[..., 3] = 1.0
    px[:, 24:, :3] = 1.0            # only the right quarter is bright
    img.pixels.foreach_set(px.ravel())
    scene.ptree.source = "IMAGE"
    scene.ptree.image = img
    assert bpy.ops.ptree.scatter_glyphs(count=500, orient="NONE") == {'FINISHED'}
    p = positions(outputs()[0])
    # image plane: x in [-2, 2] (aspect 2), the bright quarter is x >= 1
    assert np.all(p[:, 0] >= 1.0 - 1e-5) and np.all(p[:, 0] <= 2.0 + 1e-5)
    assert np.all(np.abs(p[:, 1]) <= 1.0 + 1e-5) and np.all(p[:, 2] == 0)


BAD_FILES = {
    "missing": None,
    "empty": b"",
    "text": b"this is not a volume\n",
    "png": b"\x89PNG\r\n\x1a\n" + b"\0" * 64,
    "truncated": "truncate",
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_give_a_clear_error_and_leave_the_scene(scene, tmp_path, case):
    good = tmp_path / "good.vdb"
    vdb.write_vdb(str(good), {"density": two_blobs(16)})
    path = tmp_path / f"{case}.vdb"
    data = BAD_FILES[case]
    if data == "truncate":
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    elif data is not None:
        path.write_bytes(data)
    vol = bpy.data.volumes.new(case)
    vol.filepath = str(path)
    obj = bpy.data.objects.new(case, vol)
    scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    counts = (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups),
              len(bpy.data.collections))
    with pytest.raises(RuntimeError) as e:
        bpy.ops.ptree.scatter_glyphs(count=10)
    assert case in str(e.value) or str(path) in str(e.value), str(e.value)
    assert (len(bpy.data.objects), len(bpy.data.meshes), len(bpy.data.node_groups),
            len(bpy.data.collections)) == counts


def test_wrong_grid_name_lists_the_grids(scene, tmp_path):
    volume_object(tmp_path, two_blobs(16))
    with pytest.raises(RuntimeError, match="density"):
        bpy.ops.ptree.scatter_glyphs(count=10, grid="temperature")
    assert not outputs()


def test_failure_while_writing_leaves_the_scene_as_it_was(scene, tmp_path, monkeypatch):
    from ptree_addon.blender.service import scatter
    volume_object(tmp_path, two_blobs(16))
    bpy.ops.ptree.scatter_glyphs(count=50)
    obj = outputs()[0]
    p = positions(obj).copy()
    counts = (len(bpy.data.objects), len(bpy.data.meshes))

    def boom(*a, **k):
        raise scatter.PTreeError("injected failure between steps")
    monkeypatch.setattr(scatter, "_apply_glyph_inputs", boom)
    with pytest.raises(RuntimeError, match="injected"):
        bpy.ops.ptree.scatter_glyphs(count=80, glyph_size=0.5)
    assert (len(bpy.data.objects), len(bpy.data.meshes)) == counts
    np.testing.assert_array_equal(positions(outputs()[0]), p)


def test_poll_needs_a_source(scene):
    assert not bpy.ops.ptree.scatter_glyphs.poll()
    scene.ptree.source = "IMAGE"
    assert not bpy.ops.ptree.scatter_glyphs.poll()


def test_operator_properties_fill_the_redo_panel_from_the_scene(scene, tmp_path):
    volume_object(tmp_path, two_blobs(16))
    scene.ptree.count = 321
    scene.ptree.pattern = "jitter"
    bpy.ops.ptree.scatter_glyphs()
    assert len(outputs()[0].data.vertices) == 321
    bpy.ops.ptree.scatter_glyphs(count=123)
    assert scene.ptree.count == 123          # what was done shows in the panel


def test_smoothing_order_from_the_operator(scene, tmp_path):
    volume_object(tmp_path, two_blobs(16))
    assert bpy.ops.ptree.scatter_glyphs(count=400, order="1") == {'FINISHED'}
    obj = outputs()[0]
    assert instances_of(obj).shape[0] == 400
    settings = __import__("json").loads(obj["ptree_settings"])
    assert settings["sample"]["order"] == 1
    assert scene.ptree.order == "1"


def active_box_bin_masses(values, bins=8):
    """Mass of ``values`` on bins^3 equal bins of its non-zero voxels' bounding box (the VDB's
    active box, which is what the add-on reads), computed here apart from the add-on: every
    voxel split into ``bins``^3 equal parts, so each bin is a whole number of parts."""
    nz = np.nonzero(values)
    box = values[tuple(slice(int(i.min()), int(i.max()) + 1) for i in nz)].astype(np.float64)
    fine = box
    for a in range(3):
        fine = np.repeat(fine, bins, axis=a)
    s = box.shape
    p = fine.reshape(bins, s[0], bins, s[1], bins, s[2]).sum(axis=(1, 3, 5))
    return p / p.sum()



def test_figures_include_the_expected_distribution_error(scene, tmp_path):
    from ptree_addon.sampling import convergence
    values = two_blobs(16)
    p = active_box_bin_masses(values, 8)
    volume_object(tmp_path, values)
    bpy.ops.ptree.scatter_glyphs(count=2000, pattern="random")
    random_tv = scene.ptree.stat_est_tv
    expected = binomial_expected_tv(2000, p)
    # The panel's figure is the binomial law with the volume's own bin masses at 8^3 bins.
    # Against the exact expectation of 2000 independent points on these masses (0.0897): the
    # law puts the normal approximation sqrt(2 n p (1 - p) / pi) for each bin's mean absolute
    # deviation, here 0.3% off, so 1% leaves room for that approximation only; the wrong count,
    # bins, masses (even mass: 0.20) or pattern (sobol's law: 0.044) are far outside it.
    assert random_tv == pytest.approx(expected, rel=0.01)
    # The float property holds float32 (rel 6e-8): the same law on the masses computed here.
    assert random_tv == pytest.approx(
        convergence.estimated_tv(2000, "random", 3, 8, masses=p), rel=1e-6)
    # And the glyphs drawn are that far from the masses. Their TV is a function of 2000
    # independent points which one point changes by at most 1/n, so by McDiarmid's inequality
    # P(|TV - E TV| >= t) <= 2 exp(-2 n t^2): t = sqrt(ln(2 / 1e-6) / (2 n)) = 0.060 at 1e-6.
    x = index_of_world(np.eye(4), 0.1, (0.0, 0.0, 0.0), instances_of(outputs()[0])[:, :3, 3])
    lo = np.array([int(i.min()) for i in np.nonzero(values)])          # the active box, voxels
    size = np.array([int(i.max()) + 1 for i in np.nonzero(values)]) - lo
    b = np.clip(np.floor((x - lo) / size * 8).astype(int), 0, 7)
    counts = np.bincount(np.ravel_multi_index(tuple(b.T), (8, 8, 8)), minlength=512)
    measured = 0.5 * np.abs(counts / counts.sum() - p.ravel()).sum()
    t = np.sqrt(np.log(2 / 1e-6) / (2 * 2000))
    assert abs(measured - expected) < t, (measured, expected, t)
    bpy.ops.ptree.scatter_glyphs(count=2000, pattern="sobol")
    assert scene.ptree.stat_est_tv == pytest.approx(
        convergence.estimated_tv(2000, "sobol", 3, 8, masses=p), rel=1e-6)
    bpy.ops.ptree.glyph_slice(count=100)
    assert scene.ptree.stat_est_tv == -1.0               # no fit for slices


def test_relax_from_the_operator_says_the_density_is_approximate(scene, tmp_path):
    values = two_blobs(16)
    volume_object(tmp_path, values)
    bpy.ops.ptree.scatter_glyphs(count=600, relax=True)
    p = scene.ptree
    assert p.relax and p.stat_relaxed and p.stat_count == 600
    assert p.stat_est_tv == -1.0                 # the convergence fit is for exact sampling
    assert len(instances_of(outputs()[0])) == 600
    from ptree_addon.blender.service import scatter as service
    line = service.summary({"count": 600, "sample_ms": 1.0, "cached": True, "leaves": 1,
                            "bytes": 0, "error": 0.0, "relaxed": True})
    assert "relaxed" in line and "approximately" in line
    bpy.ops.ptree.scatter_glyphs(count=600, relax=False)
    assert not scene.ptree.stat_relaxed


@pytest.mark.parametrize("order, reach", [(0, 1), (1, 2)])
def test_a_live_slice_prepares_its_neighbouring_layers(scene, tmp_path, order, reach):
    """After a live update the next layers' plane trees are made in idle time (a timer, one
    layer a call), so a slider dragged by a layer finds them: the step restricts exactly the
    layers within reach (two for smoothing, which mixes neighbouring layers), nearest first,
    and a slice drawn there afterwards is the same as one drawn without the prefetch."""
    from ptree_addon.blender.service import scatter as service
    volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.scatter_glyphs(count=100)
    bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.4, count=200, order=str(order))
    s = service.sample(bpy.context, service.scene_values(scene), "SLICE")
    tree = s.built.tree
    na = tree.shape[2]
    j = min(int(0.4 * na), na - 1)
    before = set(tree._planes._planes)
    step = service.neighbour_layers(s)
    made = []
    for _ in range(2 * reach + 1):                       # one layer a call, then done
        keys = set(tree._planes._planes)
        again = step()
        made += sorted(set(tree._planes._planes) - keys)
        if again is None:
            break
    else:
        raise AssertionError("the idle-time step did not finish")
    want = [((2, j + d),) for d in sorted(range(-reach, reach + 1), key=abs) if d]
    assert made == [w for w in want if w not in before]       # nearest first, each once
    scene.ptree.slice_position = (j + 1.5) / na          # the next layer: its tree is there
    sl = [o for o in outputs() if o["ptree_output"] == "SLICE"][0]
    got = positions(sl).copy()
    pipeline.CACHE.clear()                               # and the same glyphs without it
    scene.ptree.slice_position = (j + 1.5) / na + 1e-9
    np.testing.assert_allclose(positions(sl), got, atol=1e-6)


def test_no_prefetch_for_slabs(scene, tmp_path):
    from ptree_addon.blender.service import scatter as service
    volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.4, count=100, slab=0.1)
    s = service.sample(bpy.context, service.scene_values(scene), "SLICE")
    assert service.neighbour_layers(s) is None


def test_the_output_names_its_volume_without_pointing_at_it(scene, tmp_path):
    """The output keeps its source volume by name: an ID pointer among an object's properties
    puts that ID in Blender's depsgraph, so a volume the user hid was still loaded at every
    frame change (a torn frame then took 18 GB in Blender's own reader). Selecting the output
    still scatters from its volume."""
    obj = volume_object(tmp_path, two_blobs())
    bpy.ops.ptree.scatter_glyphs(count=100)
    (out,) = outputs()
    assert out not in bpy.data.user_map(subset=[obj])[obj]
    from ptree_addon.blender.draw import output
    from ptree_addon.blender.read import sources
    assert output.source_object(out) == obj
    bpy.context.view_layer.objects.active = out          # the glyphs selected, not the volume
    assert sources.source_object(bpy.context) == obj
    assert bpy.ops.ptree.scatter_glyphs(count=150) == {'FINISHED'}
    assert outputs() == [out] and len(out.data.vertices) == 150
