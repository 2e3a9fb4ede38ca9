"""The add-on's own costs in Blender (bpy wheel), printed as numbers, side by side with Blender's
Distribute Points in Volume node on the same volume file, in the same process.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_addon.py [--n 128] [--runs 9]

Rows (medians of ``--runs``, ours and the native node interleaved run by run, so a busy machine
slows both alike):

* read + build + 10^3 glyphs (cold), and read + build + 10^5 glyphs on a 256^3 two-blob VDB
  (``--cold-n``; the issue's cold goal: 1.5 s), beside the native node's first evaluation of
  the same file (which loads it);
* re-scatter of 10^4 and 10^5 glyphs, tree cached, orientation GRADIENT, written to the scene:
  the Scatter operator as a script calls it, which includes Blender's view-layer update after it
  (the glyph group instancing the new points);
* a live slice update of 10^4 glyphs (the panel's slider, no operator), and the view-layer update
  that follows it;
* the native node for the same expected counts (a second volume object on the same file:
  Random mode, Density set for the count, evaluated through the depsgraph).

Then the ratio ours / native per row, the same without the tree's own sampling (measured apart:
``tree.sample`` is the core's), and the per-step breakdown from the scatter's own figures
(``Scatter.meta["seconds"]``): sample (the tree), values, directions, world positions, mesh write,
modifier, glyph instancing (the depsgraph evaluating our group) and the rest (settings, cache,
panel figures).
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

from ptree_addon.sampling import pipeline  # noqa: E402
from ptree_addon.blender.service import scatter as service  # noqa: E402
from ptree_addon.io import vdb  # noqa: E402
from tests.benchmarks.native import native_group  # noqa: E402
from tests.volumes import blobs  # noqa: E402

STEPS = ("sample", "values", "directions", "world", "mesh", "modifier")


def median_time(fn, runs=5):
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def native_points(obj, count):
    """Blender's Distribute Points in Volume (Random) on ``obj``, density set for ``count``
    expected points; returns the group, its distribute node and the modifier."""
    group = bpy.data.node_groups.get("bench native")
    if group is None:
        group, _ = native_group("bench native")
    dist = [n for n in group.nodes if n.bl_idname == "GeometryNodeDistributePointsInVolume"][0]
    mod = obj.modifiers.get("bench") or obj.modifiers.new("bench", 'NODES')
    mod.node_group = group
    return group, dist, mod


class Native:
    """The native node on its own volume object (so our scatters never evaluate it and its
    evaluations never re-instance our glyphs)."""

    def __init__(self, path, mass):
        vol = bpy.data.volumes.new("native blobs")
        vol.filepath = path
        self.obj = bpy.data.objects.new("native blobs", vol)
        bpy.context.scene.collection.objects.link(self.obj)
        self.mass = mass
        _, self.dist, _ = native_points(self.obj, 1)
        self.got = {}

    def evaluate(self, count):
        # Random mode draws Poisson(Density * value * voxel volume) points per voxel, so this
        # Density gives `count` expected points in all
        self.dist.inputs["Density"].default_value = count / self.mass
        dg = bpy.context.evaluated_depsgraph_get()
        t0 = time.perf_counter()
        self.obj.update_tag()
        dg.update()
        geometry = self.obj.evaluated_get(dg).evaluated_geometry()   # alive while it is read
        cloud = geometry.pointcloud
        got = len(cloud.points) if cloud is not None else 0
        t = time.perf_counter() - t0
        self.got[count] = got
        return t


class Idle:
    """The live slice's idle-time timer steps (``scatter.neighbour_layers``), kept instead of
    left to ``bpy.app.timers`` (which the bpy module never runs), to be run by hand where
    Blender would run them: between two slider events."""

    def __init__(self):
        self.steps = []
        inner = service.neighbour_layers

        def keep(s):
            step = inner(s)
            if step is not None:
                self.steps.append(step)
            return None                   # nothing for bpy.app.timers
        service.neighbour_layers = keep

    def run(self):
        for step in self.steps:
            while step() is not None:
                pass
        self.steps = []


class Steps:
    """The per-step figures of every pipeline scatter the service runs (pipeline.scatter wrapped,
    the Scatter it returns kept: output.write adds its mesh and modifier times to it)."""

    def __init__(self):
        self.last = None
        inner = pipeline.scatter

        def scatter(*args, **kwargs):
            self.last = inner(*args, **kwargs)
            return self.last
        pipeline.scatter = scatter

    def take(self):
        sc, self.last = self.last, None
        return dict(sc.meta["seconds"]) if sc is not None else {}


def cold_large(n, tmp, runs=3):
    """Medians of: a fresh volume object on an n^3 blobs VDB, the cache cleared, the Scatter
    operator for 10^5 glyphs (read + build + sample + directions + scene); and the native node's
    first evaluation of its own fresh object on the same file (it loads the grid then)."""
    values = blobs(n)
    path = os.path.join(tmp, f"blobs{n}.vdb")
    vdb.write_vdb(path, {"density": values}, voxel_size=1.0 / n)
    mass = float(values.sum(dtype=np.float64)) / n ** 3
    del values
    ours, theirs = [], []
    for r in range(runs):
        vol = bpy.data.volumes.new(f"cold {r}")
        vol.filepath = path
        obj = bpy.data.objects.new(f"cold {r}", vol)
        bpy.context.scene.collection.objects.link(obj)
        bpy.context.view_layer.objects.active = obj
        pipeline.CACHE.clear()
        ours.append(timed(lambda: bpy.ops.ptree.scatter_glyphs(count=100_000)))
        nat = Native(path, mass)
        theirs.append(nat.evaluate(100_000))
        for o in (obj, nat.obj):
            bpy.data.objects.remove(o)
    return statistics.median(ours), statistics.median(theirs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--cold-n", type=int, default=256, help="grid of the cold 10^5 row (0: skip)")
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
    steps = Steps()
    view_layer = bpy.context.view_layer

    def cold():
        pipeline.CACHE.clear()
        bpy.ops.ptree.scatter_glyphs(count=1000)
    t_cold = median_time(cold, 3)
    big = cold_large(args.cold_n, tmp) if args.cold_n else None
    bpy.context.view_layer.objects.active = obj
    native = Native(path, float(values.sum(dtype=np.float64)) / n ** 3)
    view_layer.update()

    # warm every path once (the memoised gradient field, the slice output, the native grids)
    for count in (10_000, 100_000):
        bpy.ops.ptree.scatter_glyphs(count=count)
        native.evaluate(count)
    bpy.ops.ptree.glyph_slice(slice_axis='Z', slice_position=0.5, count=10_000)
    p.count = 10_000
    positions = iter(np.linspace(0.3, 0.7, args.runs + 1))
    output = [o for o in bpy.data.objects if o.get("ptree_output") == "SCATTER"][0]
    steps.take()

    idle = Idle()
    n_layers = int(service.sample(bpy.context, service.scene_values(bpy.context.scene),
                                  "SLICE").built.tree.shape[2])
    t = {}            # row -> list of seconds
    per_step = {}     # row -> {step -> list of seconds}

    def add(row, seconds, figures=None):
        t.setdefault(row, []).append(seconds)
        for k, v in (figures or {}).items():
            per_step.setdefault(row, {}).setdefault(k, []).append(v)

    for _ in range(args.runs):
        for count in (10_000, 100_000):
            row = f"re-scatter {count}"
            add(row, timed(lambda: bpy.ops.ptree.scatter_glyphs(count=count)), steps.take())
            # the glyph instancing the operator's view-layer update paid, once more on its own
            per_step[row].setdefault("instancing", []).append(
                timed(lambda: (output.update_tag(), view_layer.update())))
            add(f"native {count}", native.evaluate(count))
        # the live update, as the slider does it (its own cost; the redraw that follows
        # evaluates the glyph group)
        row = "live slice 10000"
        p.count = 10_000                 # (the operators store their count in the panel)
        view_layer.update()
        steps.take()
        dt = timed(lambda: setattr(p, "slice_position", float(next(positions))))
        add(row, dt, steps.take())
        per_step[row].setdefault("instancing", []).append(timed(view_layer.update))
        # a drag by one layer: the neighbouring layers' plane trees were prepared in the idle
        # time before it (Blender runs the live slice's timer between events; here by hand)
        idle.run()
        row = "live slice 10000 drag"
        layer = (int(p.slice_position * n_layers) + 1) % n_layers
        dt = timed(lambda: setattr(p, "slice_position", (layer + 0.5) / n_layers))
        add(row, dt, steps.take())
        per_step[row].setdefault("instancing", []).append(timed(view_layer.update))
        idle.run()

    med = {row: statistics.median(v) for row, v in t.items()}
    steps_med = {row: {k: statistics.median(v) for k, v in d.items()}
                 for row, d in per_step.items()}
    ms = 1000.0
    print(f"Blender {bpy.app.version_string}, numpy {np.__version__}, {n}^3 two-blob volume, "
          f"medians of {args.runs} interleaved runs")
    print(f"  read + build + 10^3 glyphs (cold){'':<26} {ms * t_cold:9.1f} ms")
    if big is not None:
        ours, theirs = big
        print(f"  read + build + 10^5 glyphs (cold), {args.cold_n}^3, GRADIENT  "
              f"{ms * ours:9.1f} ms   (native node's first evaluation, 10^5: "
              f"{ms * theirs:.1f} ms)")
    print()
    print(f"  {'':<44} {'ours':>8} {'native':>8} {'ratio':>6} {'w/o tree.sample':>16}")
    for row, nat in (("re-scatter 10000", 10_000), ("re-scatter 100000", 100_000),
                     ("live slice 10000", 10_000), ("live slice 10000 drag", 10_000)):
        ours, theirs = med[row], med[f"native {nat}"]
        rest = ours - steps_med[row].get("sample", 0.0)
        extra = ""
        if row.startswith("live"):
            inst = steps_med[row]["instancing"]
            extra = f"   (+ {ms * inst:.1f} ms glyph instancing at the redraw)"
        label = {"re-scatter 10000": "re-scatter 10^4, in the scene (operator)",
                 "re-scatter 100000": "re-scatter 10^5, in the scene (operator)",
                 "live slice 10000": "live slice update 10^4 (slider)",
                 "live slice 10000 drag": "  the same, dragged by one layer"}[row]
        print(f"  {label:<44} {ms * ours:8.1f} {ms * theirs:8.1f} {ours / theirs:6.2f} "
              f"{rest / theirs:16.2f}{extra}")
    print(f"  (native got {native.got.get(10_000)} and {native.got.get(100_000)} points)")
    print()
    cols = STEPS + ("instancing", "other")
    print("  per step, ms (medians): " + " ".join(f"{c:>10}" for c in cols))
    for row in ("re-scatter 10000", "re-scatter 100000", "live slice 10000",
                "live slice 10000 drag"):
        d = steps_med[row]
        known = sum(d.get(c, 0.0) for c in STEPS)
        if row.startswith("re-scatter"):    # the operator's time holds the instancing
            known += d.get("instancing", 0.0)
        d = dict(d, other=max(med[row] - known, 0.0))
        print(f"  {row:<23} " + " ".join(f"{ms * d.get(c, float('nan')):10.2f}" for c in cols))
    print("  (sample = the tree's own sampling, the core's; instancing = the depsgraph evaluating "
          "the glyph group: in the operator's time, after the slider's)")
    os._exit(0)


if __name__ == "__main__":
    main()
