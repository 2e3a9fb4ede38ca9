"""The add-on's own costs in Blender (bpy wheel), printed as numbers, side by side with Blender's
Distribute Points in Volume node on the same volume object.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_addon.py [--n 128]

Per step, medians of 5 runs: read + build (cold), a scatter of 10^4 and 10^5 glyphs with the tree
cached (sampling + writing the mesh), a live slice update of 10^4 glyphs (the panel's slider),
and the native node evaluating 10^4 / 10^5 points through the depsgraph.
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from ptree_addon import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.benchmarks.native import native_group  # noqa: E402
from tests.benchmarks.volumes import blobs  # noqa: E402


def median_time(fn, runs=5):
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def native_points(obj, count):
    """Blender's Distribute Points in Volume (Random) on ``obj``, density set for ``count``
    expected points; returns the evaluated point count."""
    group = bpy.data.node_groups.get("bench native")
    if group is None:
        group, _ = native_group("bench native")
    dist = [n for n in group.nodes if n.bl_idname == "GeometryNodeDistributePointsInVolume"][0]
    mod = obj.modifiers.get("bench") or obj.modifiers.new("bench", 'NODES')
    mod.node_group = group
    return group, dist, mod


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=128)
    args = ap.parse_args()
    import ptree_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    n = args.n
    values = blobs(n)
    tmp = tempfile.mkdtemp()
    path = os.path.join(tmp, "blobs.vdb")
    vdb.write_vdb(path, {"density": values}, voxel_size=1.0 / n)
    vol = bpy.data.volumes.new("blobs")
    vol.filepath = path
    obj = bpy.data.objects.new("blobs", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    p = bpy.context.scene.ptree
    p.orient = "GRADIENT"

    def cold():
        pipeline.CACHE.clear()
        bpy.ops.ptree.scatter_glyphs(count=1000)
    t_cold = median_time(cold, 3)
    rows = [("read + build + 10^3 glyphs (cold)", t_cold)]
    for count in (10_000, 100_000):
        rows.append((f"scatter {count} (tree cached)",
                     median_time(lambda: bpy.ops.ptree.scatter_glyphs(count=count))))
    bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.5, count=10_000)
    positions = iter(np.linspace(0.3, 0.7, 50))
    p.count = 10_000

    def slide():
        p.slice_position = float(next(positions))    # the live update, as the slider does it
    rows.append(("slice slider update, 10^4 glyphs", median_time(slide, 9)))
    # the native node, same volume object (our output objects hidden from the depsgraph cost)
    for o in bpy.data.objects:
        if o.get("ptree_output"):
            o.hide_viewport = True
    # Random mode draws Poisson(Density * value * voxel volume) points per voxel, so this
    # Density gives `count` expected points in all
    mass = float(values.sum(dtype=np.float64)) / n ** 3
    group, dist, mod = native_points(obj, 1)
    for count in (10_000, 100_000):
        dist.inputs["Density"].default_value = count / mass
        dg = bpy.context.evaluated_depsgraph_get()

        def evaluate():
            obj.update_tag()
            dg.update()
            ev = obj.evaluated_get(dg)
            geometry = ev.evaluated_geometry()     # keep it alive while its cloud is read
            cloud = geometry.pointcloud
            return len(cloud.points) if cloud is not None else 0
        got = evaluate()
        rows.append((f"native Distribute Points in Volume ~{count} (got {got})",
                     median_time(evaluate)))
    obj.modifiers.remove(mod)
    print(f"Blender {bpy.app.version_string}, {n}^3 two-blob volume, medians")
    for name, t in rows:
        print(f"  {name:<58} {1000 * t:9.1f} ms")
    ours = dict(rows)
    for count in (10_000, 100_000):
        nat = [t for k, t in rows if k.startswith(f"native Distribute Points in Volume ~{count}")]
        if nat:
            print(f"  ratio scatter {count} / native: {ours[f'scatter {count} (tree cached)'] / nat[0]:.2f}")
    os._exit(0)


if __name__ == "__main__":
    main()
