"""Temporal coherence of animated glyphs on a real simulation: the fraction of glyphs that move
less than half their local glyph spacing (N * pdf)^(-1/3) between consecutive frames.

    .venv-test-bpy50/bin/python tests/benchmarks/coherence.py CACHE/data [--n 4000]

CACHE/data holds a Mantaflow bake (fluid_data_####.vdb, e.g. from tests/benchmarks/
mantaflow_bake.py run in a real Blender). Three ways, same frames, same N, one process:
  ptree fixed u   the add-on's animation: glyph i keeps its uniform point in every frame
  ptree reseeded  an independent re-scatter per frame (seed = frame)
  native          Blender's Distribute Points in Volume per frame (point i matched to point i)
For each pair of frames it prints the fraction; the goal (issue 13) is >= 0.8 on every pair.
"""
import argparse
import glob
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import bpy  # noqa: E402

from ptree_addon import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.benchmarks.native import native_group  # noqa: E402


def still_fraction(p0, p1, pdf0, n):
    """Glyphs (matched by index) that moved less than half their local spacing."""
    m = min(len(p0), len(p1))
    if m == 0:
        return float("nan")
    spacing = (n * pdf0[:m].astype(np.float64)) ** (-1.0 / 3.0)
    moved = np.linalg.norm(p1[:m].astype(np.float64) - p0[:m], axis=1)
    return float(np.mean(moved < 0.5 * spacing))


def ptree_frames(paths, n, seeds, order=0, anchor=True):
    from ptree_addon.frames import anchored
    out = []
    for path, seed in zip(paths, seeds):
        g = vdb.read_vdb(path, "density")
        g = anchored(g) if anchor else g
        built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
        sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=seed, order=order))
        out.append((sc.positions, sc.pdf))
    return out


def native_frames(paths, n):
    group, dist = native_group("coherence native")
    out = []
    for path in paths:
        g = vdb.read_vdb(path, "density")
        vol = bpy.data.volumes.new("frame")
        vol.filepath = path
        obj = bpy.data.objects.new("frame", vol)
        bpy.context.scene.collection.objects.link(obj)
        mod = obj.modifiers.new("n", 'NODES')
        mod.node_group = group
        det = abs(np.linalg.det(g.index_to_world[:3, :3]))
        dist.inputs["Density"].default_value = n / float(g.values.sum() * det)
        dg = bpy.context.evaluated_depsgraph_get()
        dg.update()
        ev = obj.evaluated_get(dg)
        geometry = ev.evaluated_geometry()          # keep it alive while its cloud is read
        pc = geometry.pointcloud
        if pc is None:
            raise SystemExit("no point cloud from the native node")
        co = np.empty(3 * len(pc.points), np.float32)
        pc.points.foreach_get("co", co)
        p = co.reshape(-1, 3)
        # pdf for the spacing: the normalised density at the point (nearest voxel)
        ijk = np.floor((np.c_[p, np.ones(len(p))] @ np.linalg.inv(g.index_to_world).T)[:, :3])
        ijk = np.clip(ijk.astype(int), 0, np.array(g.values.shape) - 1)
        pdf = g.values[tuple(ijk.T)] / (g.values.sum() * det)
        out.append((p, pdf))
        bpy.data.objects.remove(obj)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("folder")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--skip", type=int, default=4, help="leading frames with almost no smoke")
    args = ap.parse_args()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    paths = sorted(glob.glob(os.path.join(args.folder, "fluid_data_*.vdb")))[args.skip:]
    n = args.n
    ways = {
        "ptree fixed u, active box": ptree_frames(paths, n, [0] * len(paths), anchor=False),
        "ptree fixed u": ptree_frames(paths, n, [0] * len(paths)),
        "ptree fixed u, order 1": ptree_frames(paths, n, [0] * len(paths), order=1),
        "ptree reseeded": ptree_frames(paths, n, list(range(len(paths)))),
        "native": native_frames(paths, n),
    }
    print(f"{len(paths)} frames of {args.folder}, N = {n}: fraction of glyphs moving less "
          "than half the local spacing, per pair of frames")
    for name, frames in ways.items():
        fr = [still_fraction(frames[i][0], frames[i + 1][0], frames[i][1], n)
              for i in range(len(frames) - 1)]
        print(f"  {name:24s} min {min(fr):.2f}  median {np.median(fr):.2f}  max {max(fr):.2f}"
              f"  pairs >= 0.8: {sum(f >= 0.8 for f in fr)}/{len(fr)}")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
