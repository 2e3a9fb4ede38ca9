"""Test volumes shared by the benchmarks: smooth blobs with empty space, a stiff grid."""
import numpy as np


def blobs(n: int, dtype=np.float32) -> np.ndarray:
    """Two Gaussian blobs in an n^3 box, cut to exactly zero below 1e-3 of the peak (empty space)."""
    c = (np.arange(n, dtype=np.float32) + 0.5) / n
    x, y, z = c[:, None, None], c[None, :, None], c[None, None, :]
    a = np.exp(-((x - 0.35) ** 2 + (y - 0.4) ** 2 + (z - 0.5) ** 2) / (2 * 0.08 ** 2))
    b = 0.6 * np.exp(-((x - 0.68) ** 2 + (y - 0.62) ** 2 + (z - 0.45) ** 2) / (2 * 0.06 ** 2))
    v = (a + b).astype(dtype)
    v[v < 1e-3] = 0
    return v


def stiff(n: int, seed: int = 0) -> np.ndarray:
    """A few hot voxels over a faint fog spanning 1e-6 .. 1 of the peak."""
    rng = np.random.default_rng(seed)
    v = (10.0 ** rng.uniform(-6, -3, size=(n, n, n))).astype(np.float32)
    hot = rng.integers(0, n, size=(8, 3))
    v[tuple(hot.T)] = 1.0
    return v
