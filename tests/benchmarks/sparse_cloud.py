"""A cloud-like sparse VDB for ``bench_sparse.py``, written slab by slab (no box-sized array).

A cumulus-like cluster of ellipsoids, their surface displaced by smooth noise (a coarse random
lattice, smoothed, interpolated per axis), the density rising from the surface inwards and
multiplied by a per-voxel variation (so leaves are not constant tiles). Box and active fraction
default to the issue's cloud (984 x 672 x 1216 voxels, ~23% active) times ``scale`` per axis.
"""
import numpy as np

ISSUE_BOX = (984, 672, 1216)
# (centre, radii) of the blobs, in units of the box
BLOBS = [((0.50, 0.45, 0.50), (0.26, 0.22, 0.30)), ((0.22, 0.36, 0.30), (0.17, 0.18, 0.18)),
         ((0.78, 0.40, 0.66), (0.18, 0.20, 0.22)), ((0.46, 0.74, 0.56), (0.18, 0.20, 0.22)),
         ((0.64, 0.22, 0.22), (0.15, 0.16, 0.16)), ((0.30, 0.56, 0.80), (0.16, 0.18, 0.17)),
         ((0.84, 0.70, 0.28), (0.12, 0.14, 0.14)), ((0.16, 0.72, 0.56), (0.12, 0.14, 0.15))]
NOISE_CELL = 24           # voxels per coarse noise cell at scale 1


def box(scale: float) -> tuple:
    return tuple(max(8, int(round(n * scale))) for n in ISSUE_BOX)


def _weights(n: int, cells: int) -> np.ndarray:
    """(n, cells + 1) linear interpolation weights from a coarse lattice onto n voxels."""
    t = (np.arange(n) + 0.5) / n * cells
    i = np.minimum(t.astype(int), cells - 1)
    f = (t - i).astype(np.float32)
    w = np.zeros((n, cells + 1), np.float32)
    w[np.arange(n), i] = 1 - f
    w[np.arange(n), i + 1] = f
    return w


class Cloud:
    """The field, evaluated a slab of x planes at a time."""

    def __init__(self, shape, seed: int = 1, scale: float = 1.0):
        self.shape = tuple(shape)
        rng = np.random.default_rng(seed)
        cells = [max(2, int(n / (NOISE_CELL * scale))) for n in shape]
        lattice = rng.standard_normal([c + 1 for c in cells]).astype(np.float32)
        for a in range(3):                         # a little smoothing of the lattice
            lattice = (lattice + np.roll(lattice, 1, a) + np.roll(lattice, -1, a)) / 3
        self.lattice = lattice / lattice.std()
        self.w = [_weights(n, c) for n, c in zip(shape, cells)]
        self.rng_seed = seed

    def slab(self, x0: int, x1: int) -> np.ndarray:
        nx, ny, nz = self.shape
        n = np.einsum("ia,abc->ibc", self.w[0][x0:x1], self.lattice)
        n = np.einsum("ibc,jb->ijc", n, self.w[1])
        n = np.einsum("ijc,kc->ijk", n, self.w[2])             # (x1 - x0, ny, nz) noise
        cx = ((np.arange(x0, x1) + 0.5) / nx).astype(np.float32)[:, None, None]
        cy = ((np.arange(ny) + 0.5) / ny).astype(np.float32)[None, :, None]
        cz = ((np.arange(nz) + 0.5) / nz).astype(np.float32)[None, None, :]
        inside = np.full((x1 - x0, ny, nz), -np.inf, np.float32)
        for (bx, by, bz), (rx, ry, rz) in BLOBS:
            q = ((cx - bx) / rx) ** 2 + ((cy - by) / ry) ** 2 + ((cz - bz) / rz) ** 2
            np.maximum(inside, 1.0 - q, out=inside)
        inside += np.float32(0.22) * n - np.float32(0.02)
        d = np.clip(inside * np.float32(3.0), 0.0, 1.0)
        rng = np.random.default_rng((self.rng_seed, x0))
        d *= np.float32(0.75) + np.float32(0.25) * rng.random(d.shape, dtype=np.float32)
        d[d < np.float32(0.01)] = 0.0
        return d


def write(path, shape, voxel_size: float, seed: int = 1, slab: int = 32,
          scale: float = 1.0) -> dict:
    """Write the cloud to ``path`` (grid "density"); returns its figures (active voxels, the sum
    of its values, the file's size)."""
    import os
    from ptree_addon.io import vdb_native
    vdb = vdb_native.import_openvdb()
    cloud = Cloud(shape, seed, scale)
    g = vdb.FloatGrid()
    total, active = 0.0, 0
    for x0 in range(0, shape[0], slab):
        d = cloud.slab(x0, min(shape[0], x0 + slab))
        total += float(d.sum(dtype=np.float64))
        active += int(np.count_nonzero(d))
        g.copyFromArray(np.ascontiguousarray(d), (x0, 0, 0), 0.0)
    g.name = "density"
    g.transform = vdb.createLinearTransform(voxelSize=voxel_size)
    vdb.write(str(path), [g])
    return {"active": active, "sum": total, "file_bytes": os.path.getsize(path),
            "mem_bytes": int(g.memUsage()), "leaves": int(g.leafCount())}
