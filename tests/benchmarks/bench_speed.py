"""The core's speed against Blender's Distribute Points in Volume, side by side in one process.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_speed.py            # all of it
    .venv-test-bpy50/bin/python tests/benchmarks/bench_speed.py --large    # + the 512^3 build
    .venv-test-np1/bin/python tests/benchmarks/bench_speed.py --no-native  # without bpy

Sampling (issue 11): ``tree.sample`` on the 256^3 two-blob volume (``volumes.blobs``), order 0 at
10^6 and 10^5 points, orders 1 and 2 at 10^6, a slice (``unify`` on a cached plane) at 10^5, each
against the native node at the same expected count on the same volume (a VDB written from the
same array), and against the descent as it was before the compact heap (``old_descent.py``, a
copy of the old code, timed on the same uniforms). ``sample 1e6`` returns points only (the
descent then reads no densities); ``sample 1e6 +pdf`` is what the add-on asks for. Medians of ``--runs`` runs, the variants interleaved within each run so that a busy
machine slows them alike: compare the ratios; the load average is printed with them.

Build: a dense volume (every voxel non-zero, CT-like: smooth structure plus noise) at 256^3 (and
512^3 with ``--large``): seconds, the peak memory the build allocates (tracemalloc) as a multiple
of the float32 grid's bytes, and the tree's bytes per voxel; the grid read-only (shared with the
tree, as the pipeline holds it) and writeable (the tree keeps its own copy).

Tolerance: leaves of the 64^3 Gaussian blob of ``tests/core/test_adaptive.py`` at tolerance
0.01 / 0.05 / 0.2, the old criterion against the new, and each tree's measured error.
"""
import argparse
import gc
import os
import statistics
import sys
import tempfile
import time
import tracemalloc

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, ROOT)
sys.path.insert(0, HERE)

import numpy as np  # noqa: E402

from old_descent import OldTree  # noqa: E402
from tests.volumes import blobs, centres, gaussians  # noqa: E402

from ptree_addon.core import ProbabilityTree, patterns  # noqa: E402

GOALS = {"sample 1e6": 0.15, "order 1 1e6": 0.30, "order 2 1e6": 0.45, "slice 1e5": 0.015}


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _load(avg) -> str:
    return "/".join(f"{a:.2f}" for a in avg)


def interleaved(cases: dict, runs: int) -> dict:
    """Median seconds per case; every run times each case once, in turn."""
    times = {name: [] for name in cases}
    for _ in range(runs):
        for name, fn in cases.items():
            times[name].append(timed(fn))
    return {name: statistics.median(t) for name, t in times.items()}


# -------------------------------------------------------------------------------- native
class Native:
    """Blender's Distribute Points in Volume on a VDB of ``values`` (voxel size 1/n)."""

    def __init__(self, values: np.ndarray):
        import bpy
        from ptree_addon.io import vdb
        from native import native_group
        self.bpy = bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        n = values.shape[0]
        path = os.path.join(tempfile.mkdtemp(), "blobs.vdb")
        vdb.write_vdb(path, {"density": np.array(values)}, voxel_size=1.0 / n)  # writeable
        vol = bpy.data.volumes.new("blobs")
        vol.filepath = path
        self.obj = bpy.data.objects.new("blobs", vol)
        bpy.context.scene.collection.objects.link(self.obj)
        group, self.dist = native_group("bench native")
        self.obj.modifiers.new("bench", "NODES").node_group = group
        # Random mode draws Poisson(Density * value * voxel volume) points per voxel
        self.mass = float(values.sum(dtype=np.float64)) / values.size

    def runner(self, count: int):
        bpy = self.bpy

        def evaluate():
            self.dist.inputs["Density"].default_value = count / self.mass
            self.obj.update_tag()
            dg = bpy.context.evaluated_depsgraph_get()
            dg.update()
            geometry = self.obj.evaluated_get(dg).evaluated_geometry()
            cloud = geometry.pointcloud
            return len(cloud.points) if cloud is not None else 0
        return evaluate


# ------------------------------------------------------------------------------ sampling
def sampling(runs: int, native: bool) -> None:
    values = blobs(256)
    values.setflags(write=False)
    tree = ProbabilityTree.from_grid(values)
    old = OldTree.from_grid(values)
    fixed = [np.nan, np.nan, 0.45]
    tree.sample(10, seed=1, fixed=fixed)                       # the plane, built once
    u6 = patterns.sobol_points(10**6, 3, seed=1)
    u5 = u6[:10**5].copy()
    cases = {
        "sample 1e6": lambda: tree.sample(10**6, seed=1),
        "sample 1e6 +pdf": lambda: tree.sample(10**6, seed=1, return_pdf=True),
        "sample 1e5": lambda: tree.sample(10**5, seed=1),
        "order 1 1e6": lambda: tree.sample(10**6, seed=1, order=1),
        "order 2 1e6": lambda: tree.sample(10**6, seed=1, order=2),
        "order 1 1e6 +pdf": lambda: tree.sample(10**6, seed=1, order=1, return_pdf=True),
        "order 2 1e6 +pdf": lambda: tree.sample(10**6, seed=1, order=2, return_pdf=True),
        "slice 1e5": lambda: tree.sample(10**5, seed=1, fixed=fixed),
        "descent 1e6 (generate)": lambda: tree.generate(u6),
        "old descent 1e6": lambda: old.generate(u6),
        "descent 1e5 (generate)": lambda: tree.generate(u5),
        "old descent 1e5": lambda: old.generate(u5),
    }
    nat = None
    if native:
        nat = Native(values)
        for count in (10**6, 10**5):
            got = nat.runner(count)()
            print(f"native ~{count}: {got} points")
            cases[f"native 1e{len(str(count)) - 1}"] = nat.runner(count)
    load0 = os.getloadavg()
    t = interleaved(cases, runs)
    load1 = os.getloadavg()
    print(f"\nsampling, 256^3 two blobs, medians of {runs} runs (numpy {np.__version__}); "
          f"load average (1, 5, 15 min) {_load(load0)} before, {_load(load1)} after")
    print(f"  {'step':<24} {'seconds':>9} {'/ native':>9} {'/ old':>7} {'goal':>7}")
    for name, sec in t.items():
        if name.startswith(("native", "old")):
            continue
        n = "1e5" if "1e5" in name else "1e6"
        ratio = f"{sec / t['native ' + n]:9.2f}" if nat else f"{'-':>9}"
        oldkey = "old descent " + n
        vs_old = f"{sec / t[oldkey]:7.2f}" if name.startswith("descent") else f"{'':7}"
        goal = f"{GOALS[name]:7.3f}" if name in GOALS else f"{'':7}"
        print(f"  {name:<24} {sec:9.4f} {ratio} {vs_old} {goal}")
    for name in ("old descent 1e6", "old descent 1e5", "native 1e6", "native 1e5"):
        if name in t:
            print(f"  {name:<24} {t[name]:9.4f}")
    if nat:
        print(f"  sample 1e5 / native 1e5 = {t['sample 1e5'] / t['native 1e5']:.2f} (goal 0.5); "
              f"sample 1e6 / native 1e6 = {t['sample 1e6'] / t['native 1e6']:.2f} (goal 1.2)")
    print(f"  tree: {tree.nbytes / 2**20:.1f} MiB (old {old.nbytes / 2**20:.1f} MiB), "
          f"{tree.n_leaves} leaves, depth {tree.depth}")


# --------------------------------------------------------------------------------- build
def dense(n: int, seed: int = 0) -> np.ndarray:
    """A CT-like volume: every voxel non-zero (smooth structure, a body, noise), float32."""
    rng = np.random.default_rng(seed)
    c = (np.arange(n, dtype=np.float32) + 0.5) / n
    x, y, z = c[:, None, None], c[None, :, None], c[None, None, :]
    body = ((x - 0.5) ** 2 + (y - 0.5) ** 2 + (z - 0.5) ** 2 < 0.16).astype(np.float32)
    v = 0.05 + body * (1.0 + 0.5 * np.sin(12 * x) * np.cos(9 * y) * np.sin(7 * z))
    v = v + rng.random((n, n, n), dtype=np.float32) * np.float32(0.02)
    return v.astype(np.float32)


def build_row(values: np.ndarray, shared: bool, runs: int) -> tuple:
    """(median seconds, tracemalloc peak / grid bytes, tree bytes per voxel, leaves): timed
    without tracemalloc (it slows every allocation), the peak from one more traced build."""
    def one(trace: bool):
        grid = values if shared else values.copy()
        grid.setflags(write=not shared)
        gc.collect()
        if trace:
            tracemalloc.start()
        t0 = time.perf_counter()
        tree = ProbabilityTree.from_grid(grid)
        sec = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] if trace else 0
        if trace:
            tracemalloc.stop()
        return sec, peak, tree.nbytes, tree.n_leaves
    secs = [one(False)[0] for _ in range(runs)]
    _, peak, nbytes, leaves = one(True)
    return statistics.median(secs), peak / values.nbytes, nbytes / values.size, leaves


def building(large: bool) -> None:
    print("\nbuild, dense CT-like volume (every voxel non-zero), float32")
    print(f"  {'grid':<8} {'grid':>8} {'seconds':>8} {'peak/grid':>9} {'tree B/vox':>10} "
          f"{'leaves':>10}")
    for n in ((256, 512) if large else (256,)):
        values = dense(n)
        assert values.min() > 0
        values.setflags(write=False)
        for shared in (True, False):
            sec, peak, per_voxel, leaves = build_row(values, shared, 3 if n <= 256 else 1)
            what = "shared" if shared else "copied"
            print(f"  {n}^3 {what:>8} {sec:8.2f} {peak:9.2f} {per_voxel:10.2f} {leaves:10d}",
                  flush=True)
        del values
        gc.collect()
    print("  goals: 256^3 <= 1.5 s, 512^3 <= 12 s, peak <= 4x grid, tree <= 10 B/voxel")


# ----------------------------------------------------------------------------- tolerance
def gaussian(n: int) -> np.ndarray:
    """The 64^3 blob of tests/core/test_adaptive.py."""
    g = gaussians(centres(n, unit=True), ((0.4, 0.5, 0.55), 0.03))
    g[g < 1e-3] = 0
    return g


def tolerance() -> None:
    g = gaussian(64)
    exact = ProbabilityTree.from_grid(g).n_leaves
    print(f"\ntolerance, 64^3 Gaussian blob ({exact} leaves exact)")
    print(f"  {'tolerance':>9} {'old leaves':>11} {'old error':>10} {'new leaves':>11} "
          f"{'new error':>10} {'saved':>7}")
    for tol in (0.01, 0.05, 0.2):
        old = OldTree.from_grid(g, tolerance=tol)
        new = ProbabilityTree.from_grid(g, tolerance=tol)
        print(f"  {tol:9.2f} {old.n_leaves:11d} {old.error:10.4f} {new.n_leaves:11d} "
              f"{new.error:10.4f} {1 - new.n_leaves / exact:7.1%}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--large", action="store_true", help="also build 512^3")
    ap.add_argument("--no-native", action="store_true", help="without Blender's node")
    ap.add_argument("--only", choices=("sampling", "build", "tolerance"))
    args = ap.parse_args()
    print(f"numpy {np.__version__}, {os.cpu_count()} cores")
    if args.only in (None, "sampling"):
        sampling(args.runs, not args.no_native)
    if args.only in (None, "build"):
        building(args.large)
    if args.only in (None, "tolerance"):
        tolerance()
    sys.stdout.flush()
    os._exit(0)                 # bpy's atexit handlers are slow and noisy


if __name__ == "__main__":
    main()
