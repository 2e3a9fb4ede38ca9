"""Sparse volumes (issue 22): the brick tree over a cloud-like VDB, against the dense tree and
Blender's own Distribute Points in Volume node on the same file, in the same run.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_sparse.py               # 1/4 scale, ~1 min
    .venv-test-bpy50/bin/python tests/benchmarks/bench_sparse.py --scale 1     # the issue's box
    .venv-test-bpy50/bin/python tests/benchmarks/bench_sparse.py --no-native --dense no

The file (``sparse_cloud.py``): a cumulus-like cluster, the issue's 984 x 672 x 1216 box times
``--scale`` per axis, ~23% of its active box active, per-voxel variation; written once into
``--dir`` and reused. Each path runs in a fresh process (cold, its own peak memory):

* ``sparse``: ``io.vdb_bricks.open_sparse`` (openvdb loads the grid), ``occupied_bricks`` (the
  probes), ``BrickTree.from_bricks`` (pass 1: every occupied brick copied and reduced), then
  ``sample(count)`` with pdfs (pass 2: the walk, the bricks copied again), and a re-scatter with
  the tree built (another seed; the bricks' voxels from the cache where ``--cache-mib`` holds
  them, else copied again).
* ``dense`` (where it fits, or ``--dense yes``): ``read_vdb`` (the dense copy of the active box),
  ``ProbabilityTree.from_grid``, ``sample``; its points and pdfs are compared with the sparse
  path's bit for bit.
* ``batch``: the add-on's own path, ``python -m ptree_addon.batch --volume FILE --sparse ON
  --orient NONE --count N --out x.blend`` in a child process (wall time, the batch's own build
  and sample figures, its peak RSS); ``addon``: the Scatter operator on a volume object of the
  file, twice (cold, then a re-scatter with another seed from the cached tree).
* ``native``: the node on a volume object of the same file (Random mode, Density for ~count
  points): the first evaluation (file load and scatter) and a re-evaluation.

Peak memory: the process's VmHWM (Linux), reset after the imports, printed as the increase
over the imports and the absolute high-water mark. The load average is printed: the machine
may be shared.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

MiB = 1 << 20


def _status(field: str):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _reset_peak() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


class Clock:
    """Seconds per named step, and the memory high-water mark from ``start``."""

    def __init__(self):
        self.base = _status("VmRSS") or 0
        _reset_peak()
        self.seconds = {}

    def step(self, name, fn, *args, **kw):
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        self.seconds[name] = time.perf_counter() - t0
        print(f"    {name:<28} {self.seconds[name]:8.3f} s   RSS {(_status('VmRSS') or 0) / MiB:7.0f}"
              f" MiB", flush=True)
        return out

    def result(self, **extra) -> dict:
        peak = _status("VmHWM") or 0
        return dict(seconds=self.seconds, peak=peak, base=self.base, **extra)


def _openvdb():
    import bpy
    bpy.utils.expose_bundled_modules()


# ------------------------------------------------------------------------------- the phases
def phase_make(a) -> dict:
    _openvdb()
    import sparse_cloud
    shape = sparse_cloud.box(a.scale)
    t0 = time.perf_counter()
    info = sparse_cloud.write(a.file, shape, voxel_size=0.01 / a.scale, scale=a.scale)
    return dict(info, box=shape, seconds=time.perf_counter() - t0)


def phase_sparse(a) -> dict:
    _openvdb()
    import numpy as np
    from ptree_addon.core.bricks import BrickLayout, BrickTree
    from ptree_addon.io.vdb_bricks import brick_reader, occupied_bricks, open_sparse
    c = Clock()
    s = c.step("load (openvdb.read)", open_sparse, a.file, "density", budget=1 << 40)
    layout = BrickLayout(s.shape, a.brick_bits, a.leaf_bits)
    occ = c.step("probes (occupied bricks)", occupied_bricks, s.grid, s.lo, s.shape,
                 layout.extent)
    read = brick_reader(s.grid, s.lo, s.shape, layout.extent)
    bounds = np.array([[0.0, float(n)] for n in s.shape])
    tree = c.step("pass 1 (masses)", BrickTree.from_bricks, s.shape, read,
                  occupied=occ.origins, bounds=bounds, brick_bits=a.brick_bits,
                  leaf_bits=a.leaf_bits, cache_bytes=a.cache_mib * MiB)
    x, pdf = c.step("pass 2 (sample)", tree.sample, a.count, seed=a.seed, return_pdf=True)
    stats2 = dict(tree.stats)
    c.step("re-scatter (tree built)", tree.sample, a.count, seed=a.seed + 1, return_pdf=True)
    stats3 = dict(tree.stats)
    np.savez(a.out, x=x, pdf=pdf)
    return c.result(shape=s.shape, active=s.active_voxels, vdb_mem=s.mem_bytes,
                    extent=layout.extent, bricks=int(np.prod(layout.count)),
                    occupied=len(occ.origins), massive=tree.n_massive, probes=occ.probes,
                    nodes=occ.nodes, tree_bytes=tree.nbytes, cached=tree.cached_bytes,
                    pass2=stats2, rescatter=stats3)


def phase_dense(a) -> dict:
    _openvdb()
    import numpy as np
    from ptree_addon.core import ProbabilityTree
    from ptree_addon.io import vdb
    c = Clock()
    g = c.step("read_vdb (dense copy)", vdb.read_vdb, a.file, "density", budget=1 << 40)
    values = g.values
    values.setflags(write=False)
    bounds = np.array([[0.0, float(n)] for n in values.shape])
    tree = c.step("build", ProbabilityTree.from_grid, values, bounds=bounds)
    x, pdf = c.step("sample", tree.sample, a.count, seed=a.seed, return_pdf=True)
    c.step("re-scatter (tree built)", tree.sample, a.count, seed=a.seed + 1, return_pdf=True)
    np.savez(a.out, x=x, pdf=pdf)
    return c.result(tree_bytes=tree.nbytes)


def phase_native(a) -> dict:
    import bpy
    from native import native_group
    bpy.ops.wm.read_factory_settings(use_empty=True)
    c = Clock()
    vol = bpy.data.volumes.new("cloud")
    vol.filepath = a.file
    obj = bpy.data.objects.new("cloud", vol)
    bpy.context.scene.collection.objects.link(obj)
    group, dist = native_group("bench native")
    obj.modifiers.new("bench", "NODES").node_group = group
    voxel = 0.01 / a.scale
    density = a.count / (a.mass * voxel ** 3)       # Random: Poisson(Density * value * volume)

    def evaluate(d):
        dist.inputs["Density"].default_value = d
        obj.update_tag()
        dg = bpy.context.evaluated_depsgraph_get()
        dg.update()
        geometry = obj.evaluated_get(dg).evaluated_geometry()
        cloud = geometry.pointcloud
        return len(cloud.points) if cloud is not None else 0
    n1 = c.step("first evaluation (cold)", evaluate, density)
    n2 = c.step("re-evaluation", evaluate, density * 1.0001)
    return c.result(points=[n1, n2])


def phase_batch(a) -> dict:
    """The batch CLI, cold, in its own child process: wall time, its figures, its peak RSS."""
    import re
    import resource
    out = os.path.join(os.path.dirname(a.out), "batch_sparse.blend")
    cmd = [sys.executable, "-m", "ptree_addon.batch", "--volume", a.file, "--sparse", "ON",
           "--orient", "NONE", "--count", str(a.count), "--seed", str(a.seed), "--out", out]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode:
        raise RuntimeError(p.stderr[-1500:])
    line = next(ln for ln in p.stdout.splitlines() if " glyphs in " in ln)
    build = re.search(r"built in (\d+) ms", line)
    sample = re.search(r"glyphs in (\d+) ms", line)
    peak = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
    return dict(seconds={"batch (wall)": wall,
                         "build": int(build.group(1)) / 1e3 if build else None,
                         "sample": int(sample.group(1)) / 1e3 if sample else None},
                peak=peak, base=0, line=line.strip())


def phase_addon(a) -> dict:
    """The Scatter operator (the panel's path) on a volume object: cold, then re-scatter."""
    import bpy
    import ptree_addon
    bpy.ops.wm.read_factory_settings(use_empty=True)
    ptree_addon.register()
    c = Clock()
    vol = bpy.data.volumes.new("cloud")
    vol.filepath = a.file
    obj = bpy.data.objects.new("cloud", vol)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj

    def scatter(seed):
        r = bpy.ops.ptree.scatter_glyphs(sparse="ON", orient="NONE", count=a.count, seed=seed)
        assert r == {'FINISHED'}, r
    c.step("scatter (cold)", scatter, a.seed)
    c.step("re-scatter (tree cached)", scatter, a.seed + 1)
    return c.result()


PHASES = {"make": phase_make, "sparse": phase_sparse, "dense": phase_dense,
          "native": phase_native, "batch": phase_batch, "addon": phase_addon}


# ------------------------------------------------------------------------------ the driver
def run(phase: str, a, **extra) -> dict:
    cmd = [sys.executable, os.path.abspath(__file__), "--phase", phase, "--file", a.file,
           "--scale", str(a.scale), "--count", str(a.count), "--seed", str(a.seed),
           "--brick-bits", str(a.brick_bits), "--leaf-bits", str(a.leaf_bits),
           "--cache-mib", str(a.cache_mib)]
    for k, v in extra.items():
        cmd += [f"--{k}", str(v)]
    print(f"\n[{phase}]", flush=True)
    p = subprocess.run(cmd, capture_output=True, text=True)
    for line in p.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
        print(line)
    tail = [ln for ln in p.stderr.splitlines() if "leaked" not in ln and "nanobind" not in ln
            and not ln.startswith(" - ")]
    raise SystemExit(f"phase {phase} failed ({p.returncode}):\n" + "\n".join(tail[-25:]))


def _mib(n) -> str:
    return f"{n / MiB:8.0f} MiB"


def report(a, made, sp, de, na, ba=None, ad=None) -> None:
    import numpy as np
    print(f"\nbox {tuple(sp['shape'])} = {np.prod(sp['shape']) / 1e6:.0f} M voxels, "
          f"{sp['active'] / 1e6:.1f} M active; openvdb holds {_mib(sp['vdb_mem'])}; "
          f"file {made['file_bytes'] / MiB:.0f} MiB; {a.count:,} glyphs")
    print(f"bricks of {tuple(sp['extent'])}: {sp['occupied']:,} occupied of {sp['bricks']:,} "
          f"({sp['massive']:,} with mass), found by {sp['probes']:,} probes in "
          f"{sp['nodes']:,} internal nodes; the tree keeps {_mib(sp['tree_bytes'])} "
          f"(brick cache {_mib(sp['cached'])})")
    print(f"pass 2: {sp['pass2']}\nre-scatter: {sp['rescatter']}")
    s = sp["seconds"]
    cold = sum(s[k] for k in ("load (openvdb.read)", "probes (occupied bricks)",
                              "pass 1 (masses)", "pass 2 (sample)"))
    print(f"\n  {'path':<10} {'cold s':>8} {'re-scatter s':>13} {'peak over imports':>18} "
          f"{'peak RSS':>12}")
    rows = [("sparse", cold, s["re-scatter (tree built)"], sp)]
    if de:
        d = de["seconds"]
        rows.append(("dense", d["read_vdb (dense copy)"] + d["build"] + d["sample"],
                     d["re-scatter (tree built)"], de))
    if ba:
        rows.append(("batch", ba["seconds"]["batch (wall)"], float("nan"), ba))
    if ad:
        d = ad["seconds"]
        rows.append(("add-on", d["scatter (cold)"], d["re-scatter (tree cached)"], ad))
    if na:
        n = na["seconds"]
        rows.append(("native", n["first evaluation (cold)"], n["re-evaluation"], na))
    for name, c, r, res in rows:
        print(f"  {name:<10} {c:8.2f} {r:13.3f} {_mib(res['peak'] - res['base']):>18} "
              f"{_mib(res['peak']):>12}")
    if na:
        nc, nr = na["seconds"]["first evaluation (cold)"], na["seconds"]["re-evaluation"]
        print(f"  sparse / native: cold {cold / nc:.2f} (goal <= 2), re-scatter "
              f"{s['re-scatter (tree built)'] / nr:.2f} (goal <= 1); native points "
              f"{na['points']}")
        print(f"  sparse peak over imports {_mib(sp['peak'] - sp['base'])} vs openvdb's grid "
              f"{_mib(sp['vdb_mem'])} + 2 GiB (goal)")
    if de:
        ours, theirs = np.load(a.out_sparse), np.load(a.out_dense)
        same = all(np.array_equal(ours[k], theirs[k]) for k in ("x", "pdf"))
        print(f"  sparse == dense, points and pdfs bit for bit: {same}")
    if ba:
        print(f"  batch: {ba['line']}")
    print(f"  load average {'/'.join(f'{v:.2f}' for v in os.getloadavg())}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=float, default=0.25, help="box = the issue's times this")
    ap.add_argument("--count", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--brick-bits", type=int, default=15)
    ap.add_argument("--leaf-bits", type=int, default=5)
    ap.add_argument("--cache-mib", type=int, default=1024)
    ap.add_argument("--dense", choices=("auto", "yes", "no"), default="auto")
    ap.add_argument("--no-native", action="store_true")
    ap.add_argument("--no-batch", action="store_true", help="skip the batch and add-on paths")
    ap.add_argument("--dir", default=os.path.join(tempfile.gettempdir(), "ptree_bench_sparse"))
    ap.add_argument("--phase", choices=tuple(PHASES), help=argparse.SUPPRESS)
    ap.add_argument("--file", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--mass", type=float, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.phase:
        print("RESULT " + json.dumps(PHASES[a.phase](a)), flush=True)
        return
    os.makedirs(a.dir, exist_ok=True)
    a.file = os.path.join(a.dir, f"cloud_{a.scale:g}.vdb")
    meta = a.file + ".json"
    if os.path.exists(meta) and os.path.exists(a.file):
        made = json.load(open(meta))
    else:
        made = run("make", a)
        json.dump(made, open(meta, "w"))
    print(f"file {a.file}: box {tuple(made['box'])}, {made['active']:,} active voxels")
    a.out_sparse, a.out_dense = (os.path.join(a.dir, f"{w}_{a.scale:g}.npz")
                                 for w in ("sparse", "dense"))
    sp = run("sparse", a, out=a.out_sparse)
    box = 1
    for n in sp["shape"]:
        box *= n
    avail = (os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))
    dense = a.dense == "yes" or (a.dense == "auto" and 5 * 4 * box < 0.5 * avail)
    de = run("dense", a, out=a.out_dense) if dense else None
    na = None if a.no_native else run("native", a, mass=made["sum"])
    ba = ad = None
    if not a.no_batch:
        ba = run("batch", a, out=a.out_sparse)
        ad = run("addon", a, out=a.out_sparse)
    report(a, made, sp, de, na, ba, ad)


if __name__ == "__main__":
    main()
