"""USD export: one UsdGeom.PointInstancer per glyph output, read back with pxr and with
Blender's own USD importer (the bpy wheels bundle pxr; where it is missing the export is
refused with that reason), an animation as time samples, and bad targets refused before any
work with nothing written."""
import os

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from ptree_addon.io import usd  # noqa: E402
from tests.blender.test_addon import outputs, point_attr, positions  # noqa: E402
from tests.blender.test_animation import FRAMES, sequence_object, write_sequence  # noqa: E402
from tests.blender.test_batch import batch  # noqa: E402

pytestmark = pytest.mark.usefixtures("addon")

try:
    Usd, UsdGeom, Sdf, Vt, Gf = usd.import_pxr()
    NO_PXR = ""
except usd.UsdError as e:
    NO_PXR = str(e)
needs_pxr = pytest.mark.skipif(bool(NO_PXR), reason=NO_PXR or "pxr")


@pytest.fixture
def scene(scene):
    """The shared empty scene (conftest.py) with the test sequence's frame range."""
    scene.frame_start, scene.frame_end = 1, FRAMES
    scene.frame_set(1)
    yield scene


def _glyphs():
    return [o for o in outputs() if o.get("ptree_output") == "SCATTER"][0]


def _instancer(path):
    stage = Usd.Stage.Open(str(path))
    pis = [UsdGeom.PointInstancer(p) for p in stage.Traverse() if p.IsA(UsdGeom.PointInstancer)]
    return stage, pis


def _angles(q_xyzw, direction, axis):
    """Angle between ``axis`` turned by the quaternions and each glyph's direction."""
    p, _ = usd.turned(np.asarray(q_xyzw, np.float64), np.array(usd.AXES[axis]))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    d = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    return np.arccos(np.clip((p * d).sum(1), -1.0, 1.0))


def _glyph_mesh(obj):
    m = obj.data
    pts = np.empty(3 * len(m.vertices), np.float32)
    m.vertices.foreach_get("co", pts)
    return pts.reshape(-1, 3), len(m.polygons)


@needs_pxr
def test_a_scatter_is_one_point_instancer_read_back_by_pxr(scene, tmp_path):
    """A static scatter along the gradient, axis X, Scale by Value 0.5, in centimetres: the
    file holds one PointInstancer whose prototype is the glyph mesh; positions are the
    points' own floats; each orientation turns X onto the glyph's direction; scales are
    Size * mix(1, ptree_scale_norm, 0.5); the primvars are the point attributes."""
    sequence_object(write_sequence(tmp_path))
    scene.unit_settings.scale_length = 0.01
    assert bpy.ops.ptree.scatter_glyphs(count=2000, seed=2, orient="GRADIENT", align_axis="X",
                                        scale_by_value=0.5, glyph="CONE") == {'FINISHED'}
    out = _glyphs()
    path = tmp_path / "scatter.usda"
    assert bpy.ops.ptree.export_usd(filepath=str(path)) == {'FINISHED'}
    stage, pis = _instancer(path)
    assert len(pis) == 1 and UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert [str(p.GetTypeName()) for p in stage.Traverse()] == \
        ["Xform", "PointInstancer", "Scope", "Mesh"]
    pi = pis[0]
    proto = UsdGeom.Mesh(stage.GetPrimAtPath(pi.GetPrototypesRel().GetTargets()[0]))
    glyph_pts, faces = _glyph_mesh(bpy.data.objects["PTree Cone"])
    np.testing.assert_array_equal(np.array(proto.GetPointsAttr().Get(), np.float32), glyph_pts)
    assert len(proto.GetFaceVertexCountsAttr().Get()) == faces
    assert not pi.GetPositionsAttr().GetTimeSamples()                # static: default values
    p = np.array(pi.GetPositionsAttr().Get(), np.float32)
    assert np.array_equal(p, positions(out)) and pi.GetInstanceCount() == 2000
    d = point_attr(out, "ptree_direction", 3).astype(np.float64)
    moving = np.linalg.norm(d, axis=1) > 0
    assert moving.mean() > 0.99
    for attr, bound in ((pi.GetOrientationsfAttr(), 1e-6), (pi.GetOrientationsAttr(), 7e-4)):
        q = np.array(attr.Get(), np.float64)
        assert _angles(q[moving], d[moving], "X").max() < bound
    from ptree_addon.blender.draw.modifier_inputs import get_modifier_input
    size = get_modifier_input(out.modifiers["PTree Glyphs"], "Size")
    assert size == pytest.approx(out["ptree_auto_size"])
    s = np.array(pi.GetScalesAttr().Get())
    assert np.array_equal(s[:, 0], s[:, 2]) and np.array_equal(s[:, 1], s[:, 2])
    norm = point_attr(out, "ptree_scale_norm").astype(np.float64)
    assert 0 < norm.min() < norm.max() == 1.0
    np.testing.assert_allclose(s[:, 0], size * (0.5 + 0.5 * norm), rtol=1e-6)
    pv = UsdGeom.PrimvarsAPI(pi)
    for name, attr in (("value", "ptree_value"), ("pdf", "ptree_pdf")):
        assert pv.GetPrimvar(name).GetInterpolation() == UsdGeom.Tokens.vertex
        np.testing.assert_array_equal(np.array(pv.GetPrimvar(name).Get(), np.float32),
                                      point_attr(out, attr))
    np.testing.assert_array_equal(np.array(pv.GetPrimvar("ptree_id").Get()), np.arange(2000))
    np.testing.assert_array_equal(np.array(pi.GetIdsAttr().Get()), np.arange(2000))
    assert np.array(pv.GetPrimvar("velocity").Get()).shape == (2000, 3)


@needs_pxr
@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_the_instancer_is_what_the_glyph_modifier_draws(scene, tmp_path, axis):
    """Each instance's whole transform (position, rotation about its own axis too, scale) from
    the file equals the one Blender's evaluation of the glyph modifier gives (a cube glyph,
    so a twist would show): the quaternions are Align Rotation to Vector's shortest arcs."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=300, orient="GRADIENT", glyph="CUBE",
                                        align_axis=axis, scale_by_value=0.7) == {'FINISHED'}
    out = _glyphs()
    dg = bpy.context.evaluated_depsgraph_get()
    m = np.array([np.array(i.matrix_world) for i in dg.object_instances
                  if i.is_instance and i.parent and i.parent.original == out])
    path = tmp_path / f"cube_{axis}.usda"
    assert bpy.ops.ptree.export_usd(filepath=str(path)) == {'FINISHED'}
    _, (pi,) = _instancer(path)
    p = np.array(pi.GetPositionsAttr().Get(), np.float64)
    x, y, z, w = np.array(pi.GetOrientationsfAttr().Get(), np.float64).T
    s = np.array(pi.GetScalesAttr().Get(), np.float64)[:, 0]
    r = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], 1),
                  np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], 1),
                  np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], 1)],
                 1) * s[:, None, None]
    a, b = np.lexsort(m[:, :3, 3].T), np.lexsort(p.T)
    assert len(m) == len(p) == 300
    assert np.array_equal(m[a, :3, 3].astype(np.float32), p[b].astype(np.float32))
    assert np.abs(m[a, :3, :3] - r[b]).max() < 1e-5 * s.max()      # measured 5e-7 of the size


def _baked_points(out, f):
    from ptree_addon.blender.time import animation
    m = animation.baked_mesh(out, f)
    co = np.empty(3 * len(m.vertices), np.float32)
    m.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


@needs_pxr
def test_an_animation_is_time_samples_baked_or_not(scene, tmp_path):
    """An animated output unbaked (each frame sampled for the export) and baked (its baked
    meshes): both files hold frames 1..6 as time samples, with ids = ptree_id, positions and
    velocities those of the bake, the stage's range and fps those of the scene."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=400, seed=5, animate=True) == {'FINISHED'}
    out = _glyphs()
    live, done = tmp_path / "live.usdc", tmp_path / "baked.usd"
    assert bpy.ops.ptree.export_usd(filepath=str(live)) == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    assert bpy.ops.ptree.export_usd(filepath=str(done)) == {'FINISHED'}
    fps = scene.render.fps / scene.render.fps_base
    arrays = {}
    for path in (live, done):
        stage, (pi,) = _instancer(path)
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1, FRAMES)
        assert stage.GetTimeCodesPerSecond() == fps
        for attr in (pi.GetPositionsAttr(), pi.GetOrientationsfAttr(), pi.GetScalesAttr(),
                     pi.GetIdsAttr(), pi.GetVelocitiesAttr()):
            assert attr.GetTimeSamples() == [float(f) for f in range(1, FRAMES + 1)]
        arrays[path] = {f: (np.array(pi.GetPositionsAttr().Get(f), np.float32),
                            np.array(pi.GetIdsAttr().Get(f)),
                            np.array(pi.GetVelocitiesAttr().Get(f))) for f in range(1, FRAMES + 1)}
    for f in range(1, FRAMES + 1):
        p, ids, v = arrays[done][f]
        assert np.array_equal(p, _baked_points(out, f)) and np.array_equal(ids, np.arange(400))
        for a, b in zip(arrays[live][f], arrays[done][f]):       # sampled = baked, bit for bit
            np.testing.assert_array_equal(a, b)
    assert np.abs(arrays[done][3][2]).max() > 0                  # the blob drifts along x


def _imported_instances(frame):
    bpy.context.scene.frame_set(frame)
    dg = bpy.context.evaluated_depsgraph_get()
    return np.array([np.array(i.matrix_world) for i in dg.object_instances if i.is_instance])


@needs_pxr
def test_blenders_own_importer_reads_the_instancer(scene, tmp_path):
    """The baked animation exported, then imported by Blender's USD importer into an empty
    scene: at frames 2 and 5 as many instances as glyphs, at the same float32 positions, each
    turning the align axis (Y) onto the glyph's direction within 1e-3 rad. The importer reads
    the half-float orientations into the matrix written for unit quaternions, which their
    rounding shears: nearest rounding missed by 1.2e-3 here, the writer's refined rounding
    keeps every glyph within 6.9e-4 (tests/io/test_usd_math.py)."""
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=600, seed=3, animate=True, orient="GRADIENT",
                                        align_axis="Y") == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    out = _glyphs()
    want = {}
    for f in (2, 5):
        scene.frame_set(f)
        want[f] = (positions(out).copy(), point_attr(out, "ptree_direction", 3).astype(float))
    path = tmp_path / "anim.usdc"
    assert bpy.ops.ptree.export_usd(filepath=str(path)) == {'FINISHED'}
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert bpy.ops.wm.usd_import(filepath=str(path)) == {'FINISHED'}
    for f, (p, d) in want.items():
        m = _imported_instances(f)
        assert len(m) == 600, f
        got = m[:, :3, 3].astype(np.float32)
        order = np.lexsort(got.T), np.lexsort(p.T)                # the importer's order
        assert np.array_equal(got[order[0]], p[order[1]]), f
        axis = m[order[0], :3, 1]                                 # the turned Y axis
        dd = d[order[1]]
        ok = np.linalg.norm(dd, axis=1) > 0
        cos = (axis[ok] * dd[ok]).sum(1) / np.linalg.norm(axis[ok], axis=1) / \
            np.linalg.norm(dd[ok], axis=1)
        assert np.arccos(np.clip(cos, -1, 1)).max() < 1e-3, f


def _state():
    return (sorted(o.name for o in bpy.data.objects), sorted(m.name for m in bpy.data.meshes),
            sorted(c.name for c in bpy.data.collections))


@needs_pxr
def test_bad_targets_are_refused_in_the_status_bar_with_nothing_written(scene, tmp_path):
    with pytest.raises(RuntimeError, match="has no glyph output to export: scatter glyphs"):
        bpy.ops.ptree.export_usd(filepath=str(tmp_path / "empty.usda"))
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=100) == {'FINISHED'}
    (tmp_path / "dir.usd").mkdir()
    os.mkfifo(tmp_path / "pipe.usdc")
    before, files = _state(), sorted(p.name for p in tmp_path.iterdir())
    for name, match in (("x.abc", "a USD file ends in .usd, .usda, .usdc"),
                        ("dir.usd", "is a folder; give a file name"),
                        ("pipe.usdc", "exists and is not a regular file"),
                        ("no/x.usd", "the folder .* does not exist")):
        with pytest.raises(RuntimeError, match=match):
            bpy.ops.ptree.export_usd(filepath=str(tmp_path / name))
    assert _state() == before and sorted(p.name for p in tmp_path.iterdir()) == files


def test_without_pxr_the_export_is_refused_with_the_reason(scene, tmp_path, monkeypatch):
    """As in Debian's Blender 5.2, built without USD (checked there too, test_real_blender):
    the export says why, before any work, and writes nothing."""
    import sys
    for name in [n for n in sys.modules if n == "pxr" or n.startswith("pxr.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "pxr", None)          # import pxr: ImportError
    sequence_object(write_sequence(tmp_path))
    assert bpy.ops.ptree.scatter_glyphs(count=100) == {'FINISHED'}
    with pytest.raises(RuntimeError, match="USD export needs pxr, OpenUSD's Python module"):
        bpy.ops.ptree.export_usd(filepath=str(tmp_path / "x.usd"))
    assert not list(tmp_path.glob("*.usd*"))


def test_the_export_is_in_the_file_menu():
    from ptree_addon.blender.ui import usd_operator
    assert usd_operator._menu in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    op = bpy.types.PTREE_OT_export_usd
    assert op.bl_options == {'REGISTER'} and op.filename_ext == ".usdc"


@needs_pxr
def test_batch_writes_usd_and_refuses_bad_targets_with_exit_2(tmp_path):
    first = write_sequence(tmp_path)
    out = tmp_path / "frames.usda"
    r = batch(["--volume", first, "--sequence", "--frames", "2-5", "--count", "300",
               "--usd", str(out)], tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "4 time samples, 4 prims" in r.stdout
    _, (pi,) = _instancer(out)
    assert pi.GetPositionsAttr().GetTimeSamples() == [2.0, 3.0, 4.0, 5.0]
    r = batch(["--volume", first, "--count", "300", "--usd", str(tmp_path / "one.usdc")],
              tmp_path)
    assert r.returncode == 0 and (tmp_path / "one.usdc").exists(), r.stderr[-3000:]
    (tmp_path / "d.usd").mkdir()
    for target, match in ((tmp_path / "x.obj", "--usd writes a USD file: give a name ending"),
                          (tmp_path / "d.usd", "is a folder"),
                          (tmp_path / "none" / "x.usd", "does not exist")):
        r = batch(["--volume", first, "--count", "300", "--usd", str(target)], tmp_path)
        assert r.returncode == 2 and match in r.stderr, r.stderr[-2000:]
    r = batch(["--volume", first, "--sequence", "--frames", "1-3", "--points",
               str(tmp_path / "p_#.npz"), "--usd", str(tmp_path / "y.usd")], tmp_path)
    assert r.returncode == 2 and "--usd writes every frame into one USD file" in r.stderr
    assert not list(tmp_path.glob("y.usd*")) and not list(tmp_path.glob("p_*.npz"))
