"""The mesh write of the re-scatter path (issue 11): positions through the "position" attribute
in one pass, one contiguous buffer per attribute, and the write's own step times."""
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy", reason="needs the bpy wheel")

from ptree_addon.blender.draw import output  # noqa: E402


def _scatter(n, seed=0, meta=None):
    rng = np.random.default_rng(seed)
    # non-contiguous and float64 inputs too: the write makes the one buffer it needs
    positions = (rng.random((n, 6)) * 5 - 1)[:, ::2]
    direction = rng.standard_normal((n, 3)).astype(np.float32)
    return SimpleNamespace(positions=positions, value=rng.random(n), pdf=rng.random(n),
                           scale=rng.random(n).astype(np.float32), direction=direction,
                           meta={} if meta is None else meta)


def _read(mesh, name, width, dtype=np.float32):
    a = mesh.attributes[name]
    out = np.empty(len(mesh.vertices) * width, dtype)
    a.data.foreach_get("vector" if width == 3 else "value", out)
    return out.reshape(-1, width) if width > 1 else out


@pytest.mark.parametrize("n", [0, 1, 1000])
def test_build_mesh_writes_every_attribute_as_given(clean_scene, n):
    sc = _scatter(n)
    mesh = output.build_mesh("t", sc)
    assert len(mesh.vertices) == n
    co = np.empty(n * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    np.testing.assert_array_equal(co.reshape(-1, 3), sc.positions.astype(np.float32))
    for name, data in (("ptree_value", sc.value), ("ptree_pdf", sc.pdf),
                       ("ptree_scale", sc.scale)):
        np.testing.assert_array_equal(_read(mesh, name, 1), np.asarray(data, np.float32))
    np.testing.assert_array_equal(_read(mesh, "ptree_direction", 3), sc.direction)
    np.testing.assert_array_equal(_read(mesh, output.ID_ATTR, 1, np.int32), np.arange(n))


def test_evaluated_points_and_bounds_follow_the_written_positions(clean_scene):
    sc = _scatter(500, seed=1)
    obj = bpy.data.objects.new("t", output.build_mesh("t", sc))
    clean_scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    want = sc.positions.astype(np.float32)
    bb = np.array([tuple(v) for v in obj.bound_box])
    np.testing.assert_allclose(bb.min(0), want.min(0), rtol=1e-6)
    np.testing.assert_allclose(bb.max(0), want.max(0), rtol=1e-6)
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
    co = np.empty(len(ev.vertices) * 3, np.float32)
    ev.vertices.foreach_get("co", co)
    np.testing.assert_array_equal(co.reshape(-1, 3), want)


def test_write_adds_its_mesh_and_modifier_times(clean_scene):
    seconds = {"sample": 0.0}
    source = SimpleNamespace(label="src", ident="test:src", obj=None)
    obj = output.write(bpy.context, source, "SCATTER", _scatter(200, meta={"seconds": seconds}))
    assert obj.name in clean_scene.objects
    assert set(seconds) == {"sample", "mesh", "modifier"}
    assert seconds["mesh"] >= 0 and seconds["modifier"] >= 0
    output.write(bpy.context, source, "SCATTER", _scatter(10))          # no figures: fine
    assert len(output.find_outputs("test:src")[0].data.vertices) == 10
