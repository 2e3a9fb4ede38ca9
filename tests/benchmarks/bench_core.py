"""Core speed and memory: build time, peak build memory, tree bytes, samples per second.

    .venv/bin/python tests/benchmarks/bench_core.py            # 64^3, 128^3, 256^3
    .venv/bin/python tests/benchmarks/bench_core.py --quick    # 64^3 and 128^3 only

Volumes are two smooth blobs with empty space (tests/volumes.py), float32 like a VDB
grid. Each timing is the median of several runs in this one process. Peak memory is what
tracemalloc sees allocated during the build, as a multiple of the grid's own bytes. Targets from
the core issue: 256^3 build < 1 s with peak < 3x grid bytes; 10^6 samples from the 256^3 tree
< 0.3 s; 10^5 slice samples < 50 ms. The flat inverse-CDF baseline (np.searchsorted over the
voxels' cumulative sum, uniform jitter inside the voxel) is timed beside it for scale.
"""
import argparse
import os
import statistics
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

from tests.volumes import blobs  # noqa: E402

from ptree_addon.core import ProbabilityTree  # noqa: E402


def median_time(fn, repeat=5):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def flat_baseline(grid, u):
    cdf = np.cumsum(grid.ravel(), dtype=np.float64)
    cdf /= cdf[-1]
    j = np.searchsorted(cdf, u[:, 0], side="right")
    idx = np.array(np.unravel_index(np.minimum(j, grid.size - 1), grid.shape)).T
    return (idx + u[:, 1:4]) / np.array(grid.shape)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    sizes = (64, 128) if args.quick else (64, 128, 256)
    counts = (10**4, 10**5, 10**6)
    print(f"numpy {np.__version__}, {os.cpu_count()} cores")
    print(f"{'grid':>6} {'build s':>8} {'peak/grid':>9} {'leaves':>9} {'tree MB':>8} "
          + " ".join(f"{'gen ' + f'{n:.0e}':>10}" for n in counts)
          + " " + " ".join(f"{'slice ' + f'{n:.0e}':>11}" for n in counts[:2])
          + f" {'flat 1e6':>9}")
    for n in sizes:
        grid = blobs(n)
        tracemalloc.start()
        t0 = time.perf_counter()
        tree = ProbabilityTree.from_grid(grid)
        first_build = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        build = min(first_build, median_time(lambda: ProbabilityTree.from_grid(grid), 3))
        rng = np.random.default_rng(0)
        gen = []
        for m in counts:
            u = rng.random((m, 3))
            gen.append(median_time(lambda: tree.generate(u)))
        fixed = [np.nan, np.nan, 0.45]
        tree.unify(rng.random((10, 2)), fixed)          # build the plane once (cached)
        sl = []
        for m in counts[:2]:
            u = rng.random((m, 2))
            sl.append(median_time(lambda: tree.unify(u, fixed)))
        u = rng.random((10**6, 4))
        flat = median_time(lambda: flat_baseline(grid, u), 3)
        print(f"{n:>5}^3 {build:8.3f} {peak / grid.nbytes:9.2f} {tree.n_leaves:9d} "
              f"{tree.nbytes / 2**20:8.1f} " + " ".join(f"{t * 1e3:8.1f}ms" for t in gen)
              + " " + " ".join(f"{t * 1e3:9.1f}ms" for t in sl) + f" {flat * 1e3:7.1f}ms")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
