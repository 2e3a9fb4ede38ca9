"""Owen scrambling (Burley, "Practical hash-based Owen scrambling", JCGT 2020) against the
Sobol' pattern's Matousek linear scramble + digital shift: distribution error (TV at 8^3 bins) and
glyph collisions (nearest neighbour closer than half the local spacing (N pdf)^(-1/3)) of the
warped points on the 64^3 blobs, 8 seeds each, for issue 16.

    .venv-test-np1/bin/python tests/benchmarks/scramble_compare.py     (needs scipy)

Measured here (2026-12-15), mean of 8 seeds, TV / collision fraction:
    N = 10^3: linear+shift 0.0379 / 0.142, Owen 0.0371 / 0.142, random 0.0879 / 0.412
    N = 10^4: linear+shift 0.0073 / 0.172, Owen 0.0070 / 0.156, random 0.0304 / 0.412
    N = 10^5: linear+shift 0.0011 / 0.166, Owen 0.0012 / 0.160, random 0.0091 / 0.408
Owen's nested scramble is no better in TV and 3-9% better in collisions: not enough to change
the product's pattern (and its pinned outputs). The collisions come from the warp across cell
faces, not from the scramble.
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))
sys.path.insert(0, os.path.dirname(__file__))

from ptree_addon.sampling import convergence  # noqa: E402
from ptree_addon.core import ProbabilityTree, patterns  # noqa: E402
from ptree_addon.core.patterns import resolve_seed, sobol_direction_numbers  # noqa: E402
from ptree_addon.core.patterns import _stream_key  # noqa: E402  (the pattern's own seed streams)
from tests.volumes import blobs  # noqa: E402

U32 = np.uint32
def rev32(x):
    x = x.astype(np.uint32)
    x = ((x >> U32(1)) & U32(0x55555555)) | ((x & U32(0x55555555)) << U32(1))
    x = ((x >> U32(2)) & U32(0x33333333)) | ((x & U32(0x33333333)) << U32(2))
    x = ((x >> U32(4)) & U32(0x0F0F0F0F)) | ((x & U32(0x0F0F0F0F)) << U32(4))
    x = ((x >> U32(8)) & U32(0x00FF00FF)) | ((x & U32(0x00FF00FF)) << U32(8))
    return (x >> U32(16)) | (x << U32(16))

def lk(x, seed):
    seed = U32(seed)
    with np.errstate(over="ignore"):
        x = x ^ (x * U32(0x3d20adea))
        x = x + seed
        x = x * (U32(seed >> U32(16)) | U32(1))
        x = x ^ (x * U32(0x05526c56))
        x = x ^ (x * U32(0x53a22864))
    return x

def owen_sobol(n, d, seed):
    seed = resolve_seed(seed)
    cols, shifts = sobol_direction_numbers(d, 0, scramble=False)
    idx = np.arange(n, dtype=np.uint64)
    gray = idx ^ (idx >> np.uint64(1))
    out = np.empty((n, d))
    for j in range(d):
        v = np.zeros(n, dtype=np.uint64)
        for b in range(32):
            bit = (gray >> np.uint64(b)) & np.uint64(1)
            v ^= bit * cols[j, b]
        x32 = (v >> np.uint64(20)).astype(np.uint32)
        key = _stream_key(seed, 7000 + j) & 0xFFFFFFFF
        y = rev32(lk(rev32(x32), key))
        low = (np.arange(n, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15) ^ np.uint64(key)) >> np.uint64(44)
        out[:, j] = (y.astype(np.float64) + low.astype(np.float64) / 2**20) / 2**32
    return out


def metrics(tree, masses, u):
    from scipy.spatial import cKDTree
    x, pdf = tree.generate(u)
    tv = convergence.measured_tv(tree, x, 8, masses=masses)
    spacing = (len(x) * pdf) ** (-1.0 / 3.0)
    d, _ = cKDTree(x).query(x, k=2)
    return tv, float(np.mean(d[:, 1] < 0.5 * spacing))


def main():
    v = blobs(64)
    tree = ProbabilityTree.from_grid(v, bounds=np.array([[0, 64.0]] * 3))
    masses = convergence.tree_bin_masses(tree, 8)
    for n in (1000, 10000, 100000):
        rows = {"linear+shift": [], "owen": [], "random": []}
        for seed in range(8):
            rows["linear+shift"].append(metrics(tree, masses, patterns.sobol_points(n, 3, seed)))
            rows["owen"].append(metrics(tree, masses, owen_sobol(n, 3, seed)))
            rows["random"].append(metrics(tree, masses, patterns.random_points(n, 3, seed)))
        print(f"N = {n}: " + ", ".join(f"{k} {np.mean(r, axis=0)[0]:.4f} / "
                                       f"{np.mean(r, axis=0)[1]:.3f}" for k, r in rows.items()))


if __name__ == "__main__":
    main()
