"""Large volumes: what reading, building and sampling cost, in time and memory. Prints numbers.

    .venv-test-bpy50/bin/python tests/benchmarks/bench_large.py            # everything (~4 GB peak, 30 s)
    .venv-test-bpy50/bin/python tests/benchmarks/bench_large.py --n 256    # a smaller dense volume
    .venv-test-bpy50/bin/python tests/benchmarks/bench_large.py --skip-dense   # the sparse part only

1. Dense: an n^3 (default 512^3) float grid of two smooth blobs with empty space
   (tests/volumes.py) written with ``write_vdb``, then ``read_vdb``, ``pipeline.build``
   and ``pipeline.scatter`` of 10^5 glyphs, each step timed, with its peak resident memory
   (VmHWM, reset before each step through /proc/self/clear_refs; the process's high-water mark
   ru_maxrss where that is not available) and the peak of numpy's allocations (tracemalloc).
2. Sparse: a 1024^3 index space whose only active voxels are a 64^3 blob far from the origin:
   the reader copies the active bounding box only, so time and memory follow the active
   voxels, not the index space. Then the same blob plus one voxel at the origin (the box is now
   most of the index space: the cost follows the box, so the budget refuses it and offers the
   factor), read downsampled by that factor.
3. The budget refusal message for the dense grid over a small budget (64 MiB).

Needs a bpy wheel (openvdb comes with it). Uses a temporary folder for the .vdb files.
"""
import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
import tracemalloc

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np  # noqa: E402

from tests.volumes import blobs, centres, gaussians  # noqa: E402

MiB = 2 ** 20


def _rss_kib(field="VmRSS"):
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _reset_peak() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


class Step:
    """Time, peak RSS and peak traced (numpy) allocation of the block inside."""
    rows = []

    def __init__(self, name, **extra):
        self.name, self.extra = name, extra

    def __enter__(self):
        self.exact = _reset_peak()
        self.rss0 = _rss_kib() or 0
        tracemalloc.start()
        tracemalloc.reset_peak()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.seconds = time.perf_counter() - self.t0
        self.traced = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        hwm = _rss_kib("VmHWM") if self.exact else None
        if hwm is None:
            hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        self.peak_rss = hwm * 1024
        self.rss_before = self.rss0 * 1024
        self.rss_after = (_rss_kib() or 0) * 1024
        Step.rows.append(self)
        print(f"  {self.name:<48} {self.seconds:8.3f} s   peak RSS {self.peak_rss / MiB:8.0f} MiB"
              f" (+{(self.peak_rss - self.rss_before) / MiB:6.0f} over the step's start)   "
              f"numpy peak {self.traced / MiB:7.0f} MiB"
              + "".join(f"   {k} {v}" for k, v in self.extra.items()), flush=True)
        return False


def dense(n, tmp, count):
    from ptree_addon.sampling import pipeline
    from ptree_addon.io import vdb
    print(f"\n1. dense {n}^3 float grid, two blobs with empty space")
    with Step(f"make the {n}^3 array (numpy)"):
        a = blobs(n)
    active = int(np.count_nonzero(a))
    print(f"     {active:,} non-zero voxels ({100 * active / a.size:.1f}%), array "
          f"{a.nbytes / MiB:.0f} MiB")
    p = os.path.join(tmp, f"blobs{n}.vdb")
    with Step("write_vdb (copyFromArray + write)"):
        vdb.write_vdb(p, {"density": a}, voxel_size=1.0 / n)
    print(f"     file {os.path.getsize(p) / MiB:.1f} MiB")
    del a
    with Step("read_vdb (active box to a dense array)") as s:
        g = vdb.read_vdb(p)
    print(f"     grid {g.shape}, {g.values.nbytes / MiB:.0f} MiB dense")
    s.extra["dense MiB"] = f"{g.values.nbytes / MiB:.0f}"
    with Step("pipeline.build (importance + tree)"):
        built = pipeline.build(g, pipeline.BuildSettings())
    st = built.stats()
    print(f"     tree: {st['leaves']:,} leaves, {st['bytes'] / MiB:.0f} MiB, depth {st['depth']}")
    with Step(f"pipeline.scatter ({count:,} glyphs)"):
        sc = pipeline.scatter(built, pipeline.SampleSettings(count=count))
    assert sc.positions.shape == (count, 3) and np.isfinite(sc.positions).all()
    with Step(f"pipeline.scatter ({count:,} glyphs, slice z = 0.5)"):
        pipeline.scatter(built, pipeline.SampleSettings(count=count, slice_axis="Z"))
    del built, g, sc
    return p


def sparse(tmp, size=1024, blob=64):
    from ptree_addon.io import vdb
    from ptree_addon.io.errors import BudgetError
    ov = vdb.import_openvdb()
    print(f"\n2. sparse: a {size}^3 index space, active voxels a {blob}^3 blob far from the origin")
    b = gaussians(centres(blob, unit=True, dtype=np.float32), ((0.5, 0.5, 0.5), 0.05))
    b = b.astype(np.float32)
    at = size - blob - 40                          # e.g. voxels 920 .. 983 on every axis
    g = ov.FloatGrid()
    g.name = "density"
    g.copyFromArray(b, (at, at, at), 0.0)
    p = os.path.join(tmp, "sparse.vdb")
    ov.write(p, [g])
    print(f"     blob at voxels {at}..{at + blob - 1} on each axis; file "
          f"{os.path.getsize(p) / 1024:.0f} KiB; the whole index space densely would be "
          f"{size ** 3 * 4 / MiB:,.0f} MiB")
    with Step("read_vdb (sparse, far blob)") as s:
        r = vdb.read_vdb(p)
    s.extra["dense"] = f"{r.shape} = {r.values.nbytes / MiB:.1f} MiB"
    assert r.shape == (blob,) * 3
    # One more voxel at the origin: the active box is now 0 .. at+blob-1 on each axis.
    g.copyFromArray(np.ones((1, 1, 1), np.float32), (0, 0, 0), 0.0)
    p2 = os.path.join(tmp, "sparse_corner.vdb")
    ov.write(p2, [g])
    span = at + blob
    print(f"     + one voxel at the origin: active box {span}^3 = "
          f"{span ** 3 * 4 / MiB:,.0f} MiB densely, still {blob ** 3 + 1:,} active voxels")
    budget = 1024 * MiB
    try:
        vdb.read_vdb(p2, budget=budget)
        raise AssertionError("the budget should refuse this")
    except BudgetError as e:
        print(f"     budget {budget / MiB:.0f} MiB: BudgetError (factor {e.factor}): {e}")
        factor = e.factor
    with Step(f"read_vdb (sparse + corner voxel, downsample {factor})") as s:
        r = vdb.read_vdb(p2, budget=budget, downsample=factor)
    s.extra["dense"] = f"{r.shape} = {r.values.nbytes / MiB:.0f} MiB"


def budget_message(p):
    from ptree_addon.io import vdb
    from ptree_addon.io.errors import BudgetError
    print("\n3. the budget refusal for the dense grid")
    try:
        vdb.read_vdb(p, budget=64 * MiB)
    except BudgetError as e:
        print(f"     read_vdb(..., budget=64 MiB) -> BudgetError(factor={e.factor}):\n     {e}")
        with Step(f"read_vdb (downsample {e.factor}, fits 64 MiB)") as s:
            g = vdb.read_vdb(p, budget=64 * MiB, downsample=e.factor)
        s.extra["dense"] = f"{g.shape} = {g.values.nbytes / MiB:.0f} MiB"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=512, help="dense grid size (default 512)")
    ap.add_argument("--count", type=int, default=100_000, help="glyphs to scatter")
    ap.add_argument("--skip-dense", action="store_true")
    ap.add_argument("--keep", help="keep the .vdb files in this folder")
    a = ap.parse_args()
    import bpy
    from ptree_addon.io import vdb
    from ptree_addon.io.memory import default_budget
    ov = vdb.import_openvdb()
    print(f"bpy {bpy.app.version_string}, {vdb.openvdb_version(ov)}, numpy {np.__version__}, "
          f"Python {sys.version.split()[0]}, {os.cpu_count()} cores, default budget "
          f"{default_budget() / MiB:,.0f} MiB, peak RSS per step "
          f"{'exact (VmHWM reset)' if _reset_peak() else 'as the process high-water mark'}")
    tmp = a.keep or tempfile.mkdtemp(prefix="ptree_bench_large_")
    os.makedirs(tmp, exist_ok=True)
    try:
        p = None if a.skip_dense else dense(a.n, tmp, a.count)
        sparse(tmp)
        if p:
            budget_message(p)
    finally:
        if not a.keep:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
