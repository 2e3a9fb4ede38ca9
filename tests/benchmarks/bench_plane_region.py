"""Slices on any plane and regions: cost, acceptance, and the distance a resampled plane would
have had from the exact restriction (the figures of docs/DESIGN.md, "Planes and regions").

    PYTHONPATH=. python tests/benchmarks/bench_plane_region.py [--quick]
"""
import sys
import time

import numpy as np

from ptree_addon.sampling import plane_slice, regions
from ptree_addon.core import ProbabilityTree
from tests.volumes import blobs


def _tree(v):
    return ProbabilityTree.from_grid(v, bounds=np.array([[0, n] for n in v.shape], float))


def _plane(n, degrees=30.0):
    """World = index (unit voxels); a plane through the first blob, tilted about X."""
    a = np.radians(degrees)
    P = np.eye(4)
    P[:3, :3] = [[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]]
    P[:3, 3] = np.array([0.35, 0.4, 0.5]) * n
    return P


def _best(f, repeat=3):
    t = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        t.append(time.perf_counter() - t0)
    return min(t), out


def plane_costs(sizes):
    print("| volume | order | cells cut | triangles | acceptance | slice of 5000 (ms) |")
    print("|---|---|---|---|---|---|")
    for n in sizes:
        tree = _tree(blobs(n))
        for order in (0, 1, 2):
            sec, (x, pdf, meta) = _best(lambda: plane_slice.sample(tree, _plane(n), np.eye(4),
                                                                   5000, "sobol", 0, order))
            print(f"| {n}^3 | {order} | {meta['plane_cells']} | {meta['plane_triangles']} | "
                  f"{meta['acceptance']:.3f} | {1000 * sec:.0f} |")


def axis_exactness(n=48):
    """The plane's exact masses against the core's marginal on axis-aligned planes."""
    tree = _tree(blobs(n))
    worst = 0.0
    for order in (0, 1, 2):
        for z in (14.3, 17.5, 24.0, 31.9):
            P = np.eye(4)
            P[:3, 3] = [0, 0, z]
            pl = plane_slice.Plane(tree, P, np.eye(4), order)
            marg = tree.marginal(np.array([np.nan, np.nan, z]), order=order)
            worst = max(worst, abs(pl.total / marg - 1))
    print(f"\naxis planes, orders 0-2: max |plane mass / tree.marginal - 1| = {worst:.1e}")


def resampling_distance(n=64, fine=3000, holes=0.0):
    """TV between the density of a 2D grid resampled on the plane (r x r cells over the plane's
    rectangle in the volume, point values at cell centres, piecewise constant: what a 2D tree
    over it samples) and the exact restriction, on a fine x fine grid; and the share of the
    resampled mass where the exact density is 0 (glyphs in empty voxels)."""
    v = blobs(n)
    if holes:                 # empty voxels among full ones (a segmented scan, sparse smoke)
        v[np.random.default_rng(1).random(v.shape) < holes] = 0.0
    tree = _tree(v)
    P = _plane(n)
    print(f"\nresampled plane vs exact restriction, {n}^3 blobs"
          + (f" with {holes:.0%} of the voxels empty" if holes else "")
          + f", 30 degree plane (TV on a {fine}^2 grid)")
    print("| order | r = 16 | 32 | 64 | 128 | 256 | exact (ours) |")
    print("|---|---|---|---|---|---|---|")
    for order in (0, 1):
        pl = plane_slice.Plane(tree, P, np.eye(4), order)
        ab = np.concatenate([(pl.tri[:, i] - P[:3, 3]) @ P[:3, :2] for i in range(3)])
        lo, hi = ab.min(0), ab.max(0)

        def density(a, b):
            w = P[:3, 3] + a[..., None] * P[:3, 0] + b[..., None] * P[:3, 1]
            x = w.reshape(-1, 3)
            ok = np.all((x >= 0) & (x < n), axis=1)
            g = np.zeros(len(x))
            g[ok] = tree.density(x[ok], order=order)
            return g.reshape(a.shape)
        fa = lo[0] + (np.arange(fine) + 0.5) * (hi[0] - lo[0]) / fine
        fb = lo[1] + (np.arange(fine) + 0.5) * (hi[1] - lo[1]) / fine
        cell = (hi[0] - lo[0]) * (hi[1] - lo[1]) / fine ** 2
        exact = np.concatenate([density(*np.meshgrid(fa[i:i + 250], fb, indexing="ij"))
                                for i in range(0, fine, 250)]) / pl.total
        row = []
        for r in (16, 32, 64, 128, 256):
            ca = lo[0] + (np.arange(r) + 0.5) * (hi[0] - lo[0]) / r
            cb = lo[1] + (np.arange(r) + 0.5) * (hi[1] - lo[1]) / r
            coarse = density(*np.meshgrid(ca, cb, indexing="ij"))
            coarse /= coarse.sum() * (hi[0] - lo[0]) * (hi[1] - lo[1]) / r ** 2
            ia = np.minimum((np.arange(fine) * r) // fine, r - 1)
            up = coarse[np.ix_(ia, ia)]
            tv = 0.5 * np.abs(up - exact).sum() * cell
            empty = up[exact == 0].sum() * cell
            row.append(f"{tv:.3f}" + (f" ({100 * empty:.1f}% empty)" if order == 0 else ""))
        z_fine = exact.sum() * cell
        print(f"| {order} | " + " | ".join(row) + f" | 0 (fine-grid mass {z_fine:.5f}) |")


def region_costs(n=128, count=20000):
    v = blobs(n)
    tree = _tree(v)
    c = np.array([0.4, 0.42, 0.48]) * n
    half = np.array([0.13, 0.11, 0.17]) * n + 0.37          # faces inside voxels
    rot = np.eye(4)
    a = np.radians(30)
    rot[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    B = np.eye(4)
    B[:3, 3] = c
    R = B.copy()
    R[:3, :3] = rot[:3, :3] @ np.diag(half)
    eye = c + np.array([0, -1.2 * n, 0])
    t = np.tan(np.radians(12))
    rect = lambda d: np.array([[eye[0] + sx * d * t, eye[1] + d, eye[2] + sy * d * t]  # noqa
                               for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1))])
    cases = [("box along the axes", regions.box(B, -half, half)),
             ("box turned 30 degrees", regions.box(R, (-1, -1, -1), (1, 1, 1))),
             ("camera view, near/far 0.25 n apart", regions.frustum(rect(1.05 * n),
                                                                    rect(1.3 * n)))]
    whole, _ = _best(lambda: tree.sample(count, seed=0, return_pdf=True))
    print(f"\nregions on {n}^3 blobs, {count} glyphs (whole volume: {1000 * whole:.0f} ms)")
    print("| region | order | crop voxels (of volume) | acceptance | normaliser | "
          "first / cached (ms) |")
    print("|---|---|---|---|---|---|")
    for name, region in cases:
        for order in (0, 1):
            regions._SUBTREES.clear()
            t0 = time.perf_counter()
            regions.sample(tree, v, region, np.eye(4), count, "sobol", 0, order)
            first = time.perf_counter() - t0
            sec, (_, _, meta) = _best(lambda: regions.sample(tree, v, region, np.eye(4), count,
                                                             "sobol", 0, order))
            norm = (f"estimated, rel. s.e. {meta['mass_rel_stderr']:.1e}"
                    if meta["mass_estimated"] else "exact")
            print(f"| {name} | {order} | {meta['crop_voxels']} "
                  f"({meta['crop_voxels'] / v.size:.1%}) | {meta['acceptance']:.3f} | {norm} | "
                  f"{1000 * first:.0f} / {1000 * sec:.0f} |")


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    plane_costs((32, 64) if quick else (64, 128, 256))
    axis_exactness()
    for holes in (0.0, 0.2):
        resampling_distance(32 if quick else 64, 1000 if quick else 3000, holes)
    region_costs(48 if quick else 128)
