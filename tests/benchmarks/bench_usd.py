"""USD export of an animated smoke, and baked frames played without the add-on.

    ../shared/tools/real-blender blender -b -P tests/benchmarks/mantaflow_bake.py -- SMOKE 48 0.5
    .venv-test-bpy50/bin/python tests/benchmarks/bench_usd.py SMOKE [--count 100000]
        [--frames 5-24] [--out DIR] [--picture docs/example_usd_import.png]

The smoke's frames (SMOKE/data/fluid_data_####.vdb, a real Mantaflow bake) are scattered with
Follow the timeline (the density, arrows along the velocity), baked, and exported to .usdc and
.usda; the files are read back with pxr (prims, time samples, instances, bytes per 10^5 glyphs
per frame). Then a frame change of the baked output is timed with the add-on's handler and with
the add-on unregistered (the PTree Baked Frames modifier picking the frame), both including
Blender's evaluation of the glyph instances. ``--picture``: the .usdc imported by Blender's USD
importer into an empty scene (not the add-on's objects) and rendered by Cycles.
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import bpy  # noqa: E402

import ptree_addon  # noqa: E402
from ptree_addon.io import usd  # noqa: E402


def sequence(first, frames):
    vol = bpy.data.volumes.new("Smoke")
    vol.filepath = first
    vol.is_sequence = True
    vol.frame_duration, vol.frame_start, vol.frame_offset = frames, 1, 0
    obj = bpy.data.objects.new("Smoke", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def read_back(path):
    Usd, UsdGeom, *_ = usd.import_pxr()
    t0 = time.perf_counter()
    stage = Usd.Stage.Open(path)
    prims = list(stage.Traverse())
    (pi,) = [UsdGeom.PointInstancer(p) for p in prims if p.IsA(UsdGeom.PointInstancer)]
    times = pi.GetPositionsAttr().GetTimeSamples()
    counts = [len(pi.GetPositionsAttr().Get(t)) for t in times]
    return {"prims": len(prims), "types": [str(p.GetTypeName()) for p in prims],
            "time_samples": len(times), "instances_min": min(counts),
            "instances_max": max(counts), "open_and_read_s": time.perf_counter() - t0,
            "meters_per_unit": UsdGeom.GetStageMetersPerUnit(stage),
            "up_axis": str(UsdGeom.GetStageUpAxis(stage))}


def frame_changes(scene, frames, repeat=3):
    """Median seconds of frame_set + a depsgraph evaluation, over the baked frames."""
    out = []
    for _ in range(repeat):
        for f in frames:
            t0 = time.perf_counter()
            scene.frame_set(f)
            bpy.context.evaluated_depsgraph_get()
            out.append(time.perf_counter() - t0)
    return statistics.median(out)


def picture(usdc, png):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    assert bpy.ops.wm.usd_import(filepath=usdc) == {'FINISHED'}
    sc.frame_set(int(sc.frame_end))
    cam = bpy.data.objects.new("Cam", bpy.data.cameras.new("Cam"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    objs = [o for o in sc.objects if o.type == "POINTCLOUD"]
    bpy.context.view_layer.update()
    lo = np.min([np.array(o.bound_box).min(0) for o in objs], 0)
    hi = np.max([np.array(o.bound_box).max(0) for o in objs], 0)
    mid, size = (lo + hi) / 2, float(np.max(hi - lo))
    cam.location = mid + np.array([0.0, -2.3, 0.4]) * size
    cam.rotation_euler = (np.deg2rad(80), 0, 0)
    mat = bpy.data.materials.new("Glyph")          # the importer keeps no primvars: one colour
    mat.diffuse_color = (0.9, 0.45, 0.1, 1.0)
    mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = \
        (0.9, 0.45, 0.1, 1.0)
    for o in sc.objects:
        if o.type == "MESH":                       # the prototype the instancer points to
            o.data.materials.clear()
            o.data.materials.append(mat)
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.rotation_euler = (np.deg2rad(40), np.deg2rad(20), 0)
    sc.collection.objects.link(sun)
    sc.render.engine = 'CYCLES'
    sc.cycles.samples, sc.cycles.device = 16, 'CPU'
    world = bpy.data.worlds.new("W")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    sc.world = world
    sc.render.resolution_x, sc.render.resolution_y = 640, 480
    sc.render.filepath = png
    bpy.ops.render.render(write_still=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("smoke")
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--frames", default="5-24")
    ap.add_argument("--out", default="")
    ap.add_argument("--picture", default="")
    a = ap.parse_args()
    lo, hi = (int(x) for x in a.frames.split("-"))
    out = a.out or tempfile.mkdtemp(prefix="bench_usd_")
    os.makedirs(out, exist_ok=True)
    ptree_addon.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = lo, hi
    sc.frame_set(lo)
    sequence(os.path.join(a.smoke, "data", "fluid_data_0001.vdb"), 24)
    r = {"count": a.count, "frames": f"{lo}-{hi}"}
    t0 = time.perf_counter()
    assert bpy.ops.ptree.scatter_glyphs(count=a.count, animate=True, orient="VECTOR",
                                        grid="density", vector_grid="velocity") == {'FINISHED'}
    assert bpy.ops.ptree.bake_glyph_animation() == {'FINISHED'}
    r["scatter_and_bake_s"] = time.perf_counter() - t0
    n = hi - lo + 1
    for ext in (".usdc", ".usda"):
        path = os.path.join(out, "smoke" + ext)
        t0 = time.perf_counter()
        assert bpy.ops.ptree.export_usd(filepath=path) == {'FINISHED'}
        size = os.path.getsize(path)
        r[ext] = dict(read_back(path), export_s=time.perf_counter() - t0, bytes=size,
                      bytes_per_1e5_glyphs_per_frame=size / n / (a.count / 1e5))
    frames = list(range(lo, hi + 1))
    r["frame_change_with_addon_s"] = frame_changes(sc, frames)
    from ptree_addon.blender.time import animation
    animation.unregister()
    r["frame_change_without_handler_s"] = frame_changes(sc, frames)
    animation.register()
    print(json.dumps(r, indent=1))
    if a.picture:
        picture(os.path.join(out, "smoke.usdc"), os.path.abspath(a.picture))
        print("picture", a.picture)


if __name__ == "__main__":
    main()
