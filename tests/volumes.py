"""Test volumes, one generator for the tests and the benchmarks: Gaussian blobs on a grid of voxel
centres (``centres`` and ``gaussians``), the benchmarks' two blobs with empty space (``blobs``), a
cryo-EM-like blob on zero-mean noise (``em_map``) and a stiff grid (``stiff``).

Each caller keeps its own shapes, centres, spreads and dtype, and gets bit for bit the data its own
formula made before (pinned numbers and digests depend on it): ``gaussians`` keeps the arithmetic
of those formulas, in their order: per blob r2 = (x - cx)^2 + (y - cy)^2 + ..., exp(-r2 / spread),
times its weight, the blobs summed in order; cutting to empty space and the final dtype are the
caller's.
"""
import numpy as np


def centres(shape, unit=False, dtype=np.float64):
    """The voxel centres of a grid of ``shape`` (an int: a cube), one open (broadcasting) array
    per axis: i + 0.5 in voxels, or (i + 0.5) / n in the unit box with ``unit``; computed in
    ``dtype``."""
    shape = (shape,) * 3 if isinstance(shape, (int, np.integer)) else tuple(shape)
    out = []
    for a, n in enumerate(shape):
        c = np.arange(n, dtype=dtype) + 0.5
        if unit:
            c = c / n
        out.append(c.reshape([n if b == a else 1 for b in range(len(shape))]))
    return out


def gaussians(coords, *blobs):
    """The sum over ``blobs`` of weight * exp(-r2 / spread) at the points ``coords`` (one array
    per axis, broadcasting, e.g. ``centres(...)``), where r2 = sum over the axes of
    (x - centre)^2. A blob is (centre, spread) or (centre, spread, weight); a spread given per
    axis divides each axis' square instead: exp(-sum (x - centre)^2 / spread_axis)."""
    v = None
    for blob in blobs:
        centre, spread = blob[0], blob[1]
        weight = blob[2] if len(blob) > 2 else 1.0
        per_axis = np.ndim(spread) > 0
        r2 = None
        for a, (x, c) in enumerate(zip(coords, centre, strict=True)):
            d = (x - c) ** 2
            if per_axis:
                d = d / spread[a]
            r2 = d if r2 is None else r2 + d
        term = np.exp(-r2) if per_axis else np.exp(-r2 / spread)
        if weight != 1.0:
            term = weight * term
        v = term if v is None else v + term
    return v


def blobs(n: int, dtype=np.float32) -> np.ndarray:
    """Two Gaussian blobs in an n^3 box, cut to exactly zero below 1e-3 of the peak (empty space)."""
    v = gaussians(centres(n, unit=True, dtype=np.float32),
                  ((0.35, 0.4, 0.5), 2 * 0.08 ** 2),
                  ((0.68, 0.62, 0.45), 2 * 0.06 ** 2, 0.6)).astype(dtype)
    v[v < 1e-3] = 0
    return v


def em_map(shape=(20, 18, 16), seed=7) -> np.ndarray:
    """A cryo-EM-like map: 3 exp(-r^2 / 16) about the grid's middle (r in voxels from the corner
    indices) on zero-mean noise of sigma 0.4, so most voxels off the blob are negative; float32."""
    rng = np.random.default_rng(seed)
    idx = np.indices(shape).astype(np.float64)
    blob = gaussians(idx, (np.array(shape, float) / 2, 16.0))
    return (3.0 * blob + rng.normal(0.0, 0.4, shape)).astype(np.float32)


def stiff(n: int, seed: int = 0) -> np.ndarray:
    """A few hot voxels over a faint fog spanning 1e-6 .. 1 of the peak."""
    rng = np.random.default_rng(seed)
    v = (10.0 ** rng.uniform(-6, -3, size=(n, n, n))).astype(np.float32)
    hot = rng.integers(0, n, size=(8, 3))
    v[tuple(hot.T)] = 1.0
    return v
