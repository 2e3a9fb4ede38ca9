"""Frame changes of an animated scatter: baked, unbaked (build + sample per frame), and a bake.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_animation.py [--n 128] [--count 100000]

A synthetic sequence (two blobs drifting one voxel per frame, float32 VDB frames). Medians.
Goals (issue 13): baked frame change with 10^5 glyphs <= 5 ms; unbaked 128^3 frame, build +
10^5 glyphs <= 0.5 s; a 48-frame bake of a 64^3 sequence at 10^5 glyphs: time and .blend size.
"""
import argparse
import os
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

import bpy  # noqa: E402

from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402


def drifting(n, f):
    c = (np.arange(n, dtype=np.float32) + 0.5) / n
    x, y, z = c[:, None, None], c[None, :, None], c[None, None, :]
    dx = f / n
    v = (np.exp(-((x - 0.3 - dx) ** 2 + (y - 0.4) ** 2 + (z - 0.5) ** 2) / (2 * 0.08 ** 2))
         + 0.6 * np.exp(-((x - 0.6 - dx) ** 2 + (y - 0.6) ** 2 + (z - 0.45) ** 2)
                        / (2 * 0.06 ** 2))).astype(np.float32)
    v[v < 1e-3] = 0
    return v


def sequence(folder, n, frames):
    for f in range(1, frames + 1):
        vdb.write_vdb(os.path.join(folder, f"seq_{f:04d}.vdb"), {"density": drifting(n, f)},
                      voxel_size=1.0 / n)
    vol = bpy.data.volumes.new("Seq")
    vol.filepath = os.path.join(folder, "seq_0001.vdb")
    vol.is_sequence = True
    vol.frame_duration, vol.frame_start, vol.frame_offset = frames, 1, 0
    obj = bpy.data.objects.new("Seq", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    return obj


def timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--bake-n", type=int, default=64)
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--frames", type=int, default=48)
    args = ap.parse_args()
    import ptree_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    sc = bpy.context.scene
    tmp = tempfile.mkdtemp()

    # unbaked: every frame change reads, builds and samples that frame
    sequence(tmp, args.n, 8)
    sc.frame_start, sc.frame_end = 1, 8
    sc.frame_set(1)
    bpy.ops.ptree.scatter_glyphs(count=args.count, animate=True)
    unbaked = []
    for f in range(2, 9):
        pipeline.CACHE.clear()
        unbaked.append(timed(lambda: sc.frame_set(f)))
    print(f"unbaked frame change, {args.n}^3, {args.count} glyphs (read + build + sample + write):"
          f" median {1000 * statistics.median(unbaked):.0f} ms (goal <= 500 ms)")

    # bake of a longer, smaller sequence; then baked frame changes touch no disk
    bpy.ops.wm.read_factory_settings(use_empty=True)
    pipeline.CACHE.clear()
    sc = bpy.context.scene
    tmp2 = tempfile.mkdtemp()
    sequence(tmp2, args.bake_n, args.frames)
    sc.frame_start, sc.frame_end = 1, args.frames
    sc.frame_set(1)
    bpy.ops.ptree.scatter_glyphs(count=args.count, animate=True)
    t_bake = timed(lambda: bpy.ops.ptree.bake_glyph_animation())
    path = os.path.join(tmp2, "anim.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    size = os.path.getsize(path)
    baked = [timed(lambda: sc.frame_set(f)) for f in list(range(2, args.frames + 1)) * 2]
    print(f"bake: {args.frames} frames of {args.bake_n}^3 at {args.count} glyphs in {t_bake:.1f} s"
          f" ({1000 * t_bake / args.frames:.0f} ms per frame); .blend {size / 2**20:.0f} MiB "
          f"({size / args.frames / args.count:.1f} bytes per glyph per frame)")
    from ptree_addon.blender.time import animation
    obj = animation.animated_outputs(sc)[0]
    ctx = bpy.context
    swap = [timed(lambda: animation.update_frame(ctx, obj, f, False))
            for f in list(range(2, args.frames + 1)) * 2]
    print(f"baked frame change, {args.count} glyphs: the add-on's handler (mesh swap) median "
          f"{1000 * statistics.median(swap):.2f} ms (goal <= 5 ms); the whole frame_set with "
          f"Blender's evaluation of the glyph instances {1000 * statistics.median(baked):.1f} ms")


if __name__ == "__main__":
    main()
    sys.stdout.flush()
    os._exit(0)
