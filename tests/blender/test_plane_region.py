"""Slices on any plane object and scatters restricted to a region, end to end in the bpy wheel.

Distribution tests use the 'random' pattern and Pearson's chi-square at significance 1e-6
(``tests/core/stats.py``): N = 20000 glyphs in cells of expected count >= 5 (pooled below), so
a density wrong by 10% in a cell holding 3% of the glyphs adds ~6 to a statistic whose limit
sits ~40 above its mean; expected cell masses come from the grid itself (a fine midpoint grid
over the plane, exact voxel overlaps for the box), not from the add-on.
"""
import time

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from mathutils import Matrix  # noqa: E402

from tests.blender.test_addon import (instances_of, outputs, positions,  # noqa: E402
                                      two_blobs, volume_object)
from tests.core.stats import assert_chi_square  # noqa: E402

VOXEL = 0.1


pytestmark = pytest.mark.usefixtures("addon")      # registered for the module (conftest.py)


def _index(obj, p):
    """World points -> the full grid's corner-based index (write_vdb puts voxel i's centre at
    i * VOXEL in the object's space)."""
    inv = np.linalg.inv(np.array(obj.matrix_world))
    local = (np.c_[p, np.ones(len(p))] @ inv.T)[:, :3]
    return local / VOXEL + 0.5


def _lookup(v, x):
    inside = np.all((x >= 0) & (x < np.array(v.shape)), axis=1)
    j = np.clip(np.floor(x).astype(int), 0, np.array(v.shape) - 1)
    return np.where(inside, v[j[:, 0], j[:, 1], j[:, 2]], 0.0)


def _empty(name, matrix, size=1.0):
    obj = bpy.data.objects.new(name, None)
    obj.empty_display_size = size
    bpy.context.scene.collection.objects.link(obj)
    obj.matrix_world = matrix
    bpy.context.view_layer.update()
    return obj


def _slice_points(vol):
    out = [o for o in outputs() if o["ptree_output"] == "SLICE"]
    assert len(out) == 1
    return out[0], positions(out[0]).astype(np.float64)


def _plane_frame(plane):
    P = np.array(plane.matrix_world)
    return P[:3, 3], P[:3, 0], P[:3, 1], P[:3, 2] / np.linalg.norm(P[:3, 2])


def test_slice_axis_menu_names_the_volumes_own_axes(scene):
    rna = scene.ptree.bl_rna.properties
    assert [i.name for i in rna["slice_axis"].enum_items] == ["Volume's X", "Volume's Y",
                                                              "Volume's Z"]
    assert rna["plane_object"].fixed_type.identifier == "Object"


def test_oblique_plane_at_30_degrees(scene, tmp_path):
    v = two_blobs()
    vol = volume_object(tmp_path, v, matrix=Matrix.Rotation(0.4, 4, 'Z'))
    centre = np.array(vol.matrix_world) @ np.r_[np.array(v.shape) * VOXEL / 2 - 0.05, 1]
    plane = _empty("Plane", Matrix.Translation(centre[:3]) @ Matrix.Rotation(0.4, 4, 'Z')
                   @ Matrix.Rotation(np.radians(30), 4, 'X'))
    bpy.context.view_layer.objects.active = vol
    n = 20000
    assert bpy.ops.ptree.glyph_slice(plane_object="Plane", count=n, seed=2,
                                     pattern="random") == {'FINISHED'}
    out, p = _slice_points(vol)
    assert instances_of(out).shape[0] == n
    O, e1, e2, normal = _plane_frame(plane)
    extent = VOXEL * max(v.shape)
    assert np.abs((p - O) @ normal).max() < 1e-5 * extent          # on the plane
    x = _index(vol, p)
    assert np.all(_lookup(v, x) > 0), "a glyph in an empty voxel"
    # distribution on the plane: 8 x 8 cells of plane coordinates, expected masses from a
    # 1200^2 midpoint grid of the grid values on the plane
    ab = np.c_[(p - O) @ e1, (p - O) @ e2]
    lo, hi = ab.min(0) - 1e-6, ab.max(0) + 1e-6
    fine, bins = 1200, 8
    da, db = (hi - lo) / fine
    mass = np.zeros((bins, bins))
    b = lo[1] + (np.arange(fine) + 0.5) * db
    for r in range(fine):
        w = O + (lo[0] + (r + 0.5) * da) * e1 + b[:, None] * e2
        mass[r * bins // fine] += _lookup(v, _index(vol, w)).reshape(bins, -1).sum(1)
    counts, _, _ = np.histogram2d(ab[:, 0], ab[:, 1], bins=bins, range=list(zip(lo, hi)))
    keep = mass > 1e-3 * mass.sum()
    assert_chi_square(counts[keep], mass[keep] / mass[keep].sum(), "plane object")
    assert bpy.context.scene.ptree.plane_object == plane       # the panel shows what was done


def test_slice_follows_its_plane_live_throttled_and_never_raises(scene, tmp_path):
    from ptree_addon.blender.time import follow
    assert follow.on_depsgraph_update in bpy.app.handlers.depsgraph_update_post
    v = two_blobs()
    vol = volume_object(tmp_path, v)
    c = 0.3 * np.array(v.shape) * VOXEL             # through the first blob
    plane = _empty("Plane", Matrix.Translation(c) @ Matrix.Rotation(0.5, 4, 'Y'))
    bpy.context.view_layer.objects.active = vol
    assert bpy.ops.ptree.glyph_slice(plane_object="Plane", count=500) == {'FINISHED'}

    def off_plane():
        O, _, _, normal = _plane_frame(plane)
        return np.abs((_slice_points(vol)[1] - O) @ normal).max()
    assert off_plane() < 1e-5
    time.sleep(follow.THROTTLE + 0.02)
    plane.location.z += 0.05                       # moved: redrawn by the handler at once
    bpy.context.view_layer.update()
    assert off_plane() < 1e-5
    plane.location.x += 0.05                       # again within the throttle: a timer does it
    bpy.context.view_layer.update()
    assert off_plane() > 1e-3 and bpy.app.timers.is_registered(follow._deferred)
    follow._deferred()                             # what the timer runs (no event loop here)
    assert off_plane() < 1e-5 and len(_slice_points(vol)[1]) == 500
    before = _slice_points(vol)[1].copy()
    time.sleep(follow.THROTTLE + 0.02)
    plane.location.z += 100.0                      # out of the volume: no exception, told why
    bpy.context.view_layer.update()
    out, after = _slice_points(vol)
    assert "does not cut the volume" in out["ptree_plane_error"]
    np.testing.assert_array_equal(after, before)


def test_handler_goes_with_the_addon():
    import ptree_addon
    from ptree_addon.blender.time import follow
    ptree_addon.unregister()
    try:
        assert follow.on_depsgraph_update not in bpy.app.handlers.depsgraph_update_post
    finally:
        ptree_addon.register()
    assert follow.on_depsgraph_update in bpy.app.handlers.depsgraph_update_post


def test_box_region_exact_count_inside_and_conditional(scene, tmp_path):
    v = two_blobs()
    vol = volume_object(tmp_path, v)
    # a box in the volume's axes cutting voxels at its faces: centre, half sizes (world)
    centre, half = np.array([0.93, 1.07, 0.88]), np.array([0.52, 0.41, 0.63])
    box = _empty("Box", Matrix.Translation(centre) @ Matrix.Diagonal((*half, 1.0)))
    bpy.context.view_layer.objects.active = vol
    n = 20000
    assert bpy.ops.ptree.scatter_glyphs(region_object="Box", count=n, seed=3,
                                        pattern="random") == {'FINISHED'}
    assert bpy.context.scene.ptree.region == "OBJECT"
    out = [o for o in outputs() if o["ptree_output"] == "SCATTER"][0]
    assert instances_of(out).shape[0] == n
    p = positions(out).astype(np.float64)
    assert np.all(np.abs(p - centre) <= half + 1e-5), "a glyph outside the box"
    x = _index(vol, p)
    lo, hi = (centre - half) / VOXEL + 0.5, (centre + half) / VOXEL + 0.5
    overlap = 1.0
    for a, m in enumerate(v.shape):
        e = np.arange(m + 1, dtype=float)
        o = np.clip(np.minimum(e[1:], hi[a]) - np.maximum(e[:-1], lo[a]), 0, None)
        overlap = overlap * o.reshape([-1 if b == a else 1 for b in range(3)])
    w = v.astype(np.float64) * overlap
    counts, _ = np.histogramdd(x, bins=v.shape, range=[(0, m) for m in v.shape])
    assert_chi_square(counts, w / w.sum(), "box region")


def test_camera_region_keeps_the_view_between_near_and_far(scene, tmp_path):
    v = two_blobs()
    vol = volume_object(tmp_path, v)
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    scene.collection.objects.link(cam)
    cam.matrix_world = Matrix.Translation((1.2, -2.0, 1.2)) @ Matrix.Rotation(np.pi / 2, 4, 'X')
    cam.data.lens = 70.0
    scene.camera = cam
    bpy.context.view_layer.update()
    bpy.context.view_layer.objects.active = vol
    n = 3000
    assert bpy.ops.ptree.scatter_glyphs(region='CAMERA', region_near=2.6, region_far=3.2,
                                        count=n) == {'FINISHED'}
    out = [o for o in outputs() if o["ptree_output"] == "SCATTER"][0]
    assert instances_of(out).shape[0] == n
    p = positions(out).astype(np.float64)
    local = (np.c_[p, np.ones(n)] @ np.linalg.inv(np.array(cam.matrix_world)).T)[:, :3]
    depth = -local[:, 2]
    assert depth.min() >= 2.6 - 1e-4 and depth.max() <= 3.2 + 1e-4
    frame = np.array([list(c) for c in cam.data.view_frame(scene=scene)])
    sx, sy = np.abs(frame[:, 0]).max() / -frame[0, 2], np.abs(frame[:, 1]).max() / -frame[0, 2]
    assert np.all(np.abs(local[:, 0]) <= sx * depth + 1e-4)
    assert np.all(np.abs(local[:, 1]) <= sy * depth + 1e-4)


@pytest.mark.parametrize("kwargs, match", [
    ({"region": "OBJECT"}, "needs a region object"),
    ({"region": "CAMERA"}, "needs an active camera"),
    ({"region_object": "Flat"}, "flat bounding box"),
])
def test_region_refusals_say_why(scene, tmp_path, kwargs, match):
    vol = volume_object(tmp_path, two_blobs())
    bpy.ops.mesh.primitive_plane_add(size=1.0)
    bpy.context.active_object.name = "Flat"
    bpy.context.view_layer.objects.active = vol
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.ptree.scatter_glyphs(count=100, **kwargs)
    assert not outputs()


def test_batch_plane_object_and_region_object(scene, tmp_path):
    import os
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    v = two_blobs()
    volume_object(tmp_path, v)
    c = 0.3 * np.array(v.shape) * VOXEL
    _empty("Plane", Matrix.Translation(c) @ Matrix.Rotation(np.radians(30), 4, 'X'))
    _empty("Box", Matrix.Translation(c), size=0.3)
    blend = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    code = f"""
import bpy, numpy as np, os, sys
bpy.ops.wm.open_mainfile(filepath={blend!r})
from ptree_addon.app import batch
args = sys.argv[1:]
code = batch.main(["--object", "Blobs", "--count", "300"] + args)
out = [o for o in bpy.data.objects if o.get("ptree_output")][0]
co = np.empty(3 * len(out.data.vertices), np.float32)
out.data.vertices.foreach_get("co", co)
p = co.reshape(-1, 3).astype(float)
if "--plane-object" in args:
    P = np.array(bpy.data.objects["Plane"].matrix_world)
    far = np.abs((p - P[:3, 3]) @ P[:3, 2]).max()
else:
    far = np.abs(p - np.array(bpy.data.objects["Box"].location)).max() - 0.3
print("RESULT", code, out["ptree_output"], len(p), far < 1e-5)
os._exit(0)
"""
    env = dict(os.environ, PYTHONPATH=root, BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    for args, role in ((["--plane-object", "Plane"], "SLICE"), (["--region-object", "Box"],
                                                                  "SCATTER")):
        r = subprocess.run([sys.executable, "-c", code] + args, cwd=root, env=env,
                           capture_output=True, text=True, timeout=300)
        assert f"RESULT 0 {role} 300 True" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
