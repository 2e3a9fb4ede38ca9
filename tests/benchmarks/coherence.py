"""Temporal coherence of animated glyphs on a real simulation, measured through the product:
the fraction of glyphs that move less than half their local glyph spacing (N * pdf)^(-1/3)
between consecutive frames, and the jump rate (moving more than ``animation.JUMP`` = 2 local
spacings: crossed a split the density moved over).

    .venv-test-bpy50/bin/python tests/benchmarks/coherence.py CACHE/data [--n 4000] [--skip 4]

CACHE/data holds a Mantaflow bake (fluid_data_####.vdb, e.g. from tests/benchmarks/
mantaflow_bake.py run in a real Blender). The frames are one volume object reading the sequence
(Blender's own sequence settings), and every way but the native one is the add-on's operator
``bpy.ops.ptree.scatter_glyphs`` with the panel's defaults, the glyphs read back from the
output's mesh after ``scene.frame_set(f)`` (``ptree_id`` order, ``ptree_pdf``), so the
benchmark measures what the product does:
  product, animate        scatter_glyphs(animate=True) once; the frame handler gives each frame
                          (one lattice, glyph i keeps its uniform point)
  fixed u, active box     scatter_glyphs(animate=False, seed=0) per frame (the add-on re-run on
                          each frame: same uniform points, each frame's box as read)
  independent re-scatter  scatter_glyphs(animate=False, seed=frame) per frame
  native                  Blender's Distribute Points in Volume per frame (point i matched to
                          point i)
The goal (issue 13) is >= 0.8 on every pair of frames.
"""
import argparse
import glob
import os
import re
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import bpy  # noqa: E402

import ptree_addon  # noqa: E402
from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.benchmarks.native import native_group  # noqa: E402

JUMP = 2.0       # animation.JUMP (kept here so the module imports before the add-on registers)


def moved_in_spacings(p0, p1, pdf0, n):
    """Per glyph (matched by index), the distance moved in local spacings (N pdf)^(-1/3)."""
    m = min(len(p0), len(p1))
    spacing = (n * pdf0[:m].astype(np.float64)) ** (-1.0 / 3.0)
    return np.linalg.norm(p1[:m].astype(np.float64) - p0[:m], axis=1) / spacing


def fresh_scene(first_path, frames):
    """An empty scene with the add-on and one volume object reading the sequence of
    ``first_path`` (frame f reads the file numbered f, as Mantaflow numbers them)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    if not hasattr(bpy.types.Scene, "ptree"):
        ptree_addon.register()
    pipeline.CACHE.clear()
    sc = bpy.context.scene
    sc.frame_start, sc.frame_end = frames[0], frames[-1]
    number = int(re.search(r"(\d+)\.vdb$", first_path).group(1))
    vol = bpy.data.volumes.new("fluid")
    vol.filepath = first_path
    vol.is_sequence = True
    vol.frame_start = 1
    vol.frame_offset = number - 1
    vol.frame_duration = 10000
    obj = bpy.data.objects.new("fluid", vol)
    sc.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return sc, obj


def _output():
    outs = [o for o in bpy.data.objects if o.get("ptree_output") == "SCATTER"]
    assert len(outs) == 1, outs
    return outs[0]


def _read(out):
    a = out.data.attributes
    n = len(out.data.vertices)
    co = np.empty(3 * n, np.float32)
    out.data.vertices.foreach_get("co", co)
    pdf = np.empty(n, np.float32)
    a["ptree_pdf"].data.foreach_get("value", pdf)
    ids = np.empty(n, np.int32)
    a["ptree_id"].data.foreach_get("value", ids)
    order = np.argsort(ids, kind="stable")
    return co.reshape(-1, 3)[order], pdf[order]


def product_frames(first, frames, n, mode):
    """Each frame's glyphs as the add-on gives them (see the module docstring)."""
    sc, obj = fresh_scene(first, frames)
    out = []
    if mode == "animate":
        sc.frame_set(frames[0])
        assert bpy.ops.ptree.scatter_glyphs(count=n, seed=0, animate=True) == {'FINISHED'}
        o = _output()
        for f in frames:
            sc.frame_set(f)
            if o.get("ptree_frame_error"):
                raise SystemExit(o["ptree_frame_error"])
            out.append(_read(o))
        return out
    for f in frames:
        sc.frame_set(f)
        bpy.context.view_layer.objects.active = obj
        seed = 0 if mode == "fixed" else f
        assert bpy.ops.ptree.scatter_glyphs(count=n, seed=seed, animate=False) == {'FINISHED'}
        out.append(_read(_output()))
    return out


def native_frames(paths, n):
    bpy.ops.wm.read_factory_settings(use_empty=True)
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
    paths = sorted(glob.glob(os.path.join(args.folder, "fluid_data_*.vdb")))
    frames = [int(re.search(r"(\d+)\.vdb$", p).group(1)) for p in paths][args.skip:]
    paths = paths[args.skip:]
    n = args.n
    first = sorted(glob.glob(os.path.join(args.folder, "fluid_data_*.vdb")))[0]
    ways = {
        "product, animate": product_frames(first, frames, n, "animate"),
        "fixed u, active box": product_frames(first, frames, n, "fixed"),
        "independent re-scatter": product_frames(first, frames, n, "reseed"),
        "native": native_frames(paths, n),
    }
    print(f"{len(paths)} frames ({frames[0]}-{frames[-1]}) of {args.folder}, N = {n}, per pair "
          f"of consecutive frames: still = moving < 0.5 local spacing, jump = moving > {JUMP:g}")
    for name, got in ways.items():
        d = [moved_in_spacings(got[i][0], got[i + 1][0], got[i][1], n)
             for i in range(len(got) - 1)]
        still = [float(np.mean(x < 0.5)) for x in d]
        jump = [float(np.mean(x > JUMP)) for x in d]
        print(f"  {name:24s} still min {min(still):.2f} median {np.median(still):.2f} "
              f"max {max(still):.2f} pairs >= 0.8: {sum(s >= 0.8 for s in still)}/{len(still)}"
              f" | jump median {np.median(jump):.3f} max {max(jump):.3f}")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
