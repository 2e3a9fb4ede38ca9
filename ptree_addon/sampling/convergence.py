"""How far a scatter of n glyphs is from its target distribution: estimated and measured.

The distribution error is the total-variation distance (TV) between the histogram of the glyphs
and the exact target mass, on ``bins`` equal bins per axis of the grid's box (bins^k in all):

    TV = 1/2 * sum_i | c_i / n - p_i |,     c_i glyphs and p_i target mass in bin i.

``estimated_tv(n, pattern, k, bins)`` is a formula, cheap enough for a panel; ``measured_tv(tree,
x, bins)`` computes the TV of actual points against the tree's own density (one density lookup
per voxel, so it costs about a microsecond per voxel: cheap for grids up to ~10^6 voxels, and
reusable through ``masses=tree_bin_masses(tree, bins)``).

The model. For independent uniforms (``random``) the expected TV is, for n >> bins^k,

    E TV = sum_i sqrt(p_i (1 - p_i)) / sqrt(2 pi n)           (binomial mean absolute deviation)

which is sqrt(bins^k / (2 pi n)) when the mass is spread evenly over the bins. Stratified
patterns (``jitter``, scrambled ``sobol``) only miscount the strata that straddle a bin's
boundary, so a bin's count error grows more slowly than sqrt(n p_i); both follow the same form
with their own exponent:

    E TV ~= C * n^-alpha * sum_i (p_i (1 - p_i))^(1 - alpha)

(alpha = 1/2, C = 1/sqrt(2 pi) for random; the boundary argument gives alpha = (k+1)/(2k) for
jitter). Without ``masses`` the sum is taken for mass spread evenly over the bins, the largest
value it can have (a volume that fills only part of its box scores lower).

Where the constants come from: ``FITTED`` was fitted to the measured TV (mean over 8-16 seeds)
of the bench study ``tests/benchmarks/error_vs_time.py`` (full run, recorded in
``docs/error_vs_time.md``): blobs 128^3, stiff 64^3, the bundled plume (k = 3), a CT slice (k = 2)
and a 1-D profile, at 8 and 32 bins per axis, N = 10^3 .. 10^6, points with n >= 4 x the occupied
bins (26 points for k = 3, 12 for k = 2, 14 for k = 1). The law fits each pattern to within an
RMS factor of 1.04 - 1.16. ``random`` uses the binomial law above: the free fit gave C = 0.399,
alpha = 0.500 in 2-D and 3-D (0.389 in 1-D). The measured exponents sit near the stratification
argument for jitter (0.64, 0.76, 1.02 against 2/3, 3/4, 1) and above it for sobol (0.78, 0.88,
0.95); ``curve`` (an inverse CDF along the Hilbert curve of the box, on which every bin is one
interval of a van der Corput-type coordinate) has the steepest (0.915 in 3-D, 0.93 in 2-D; in 1-D
it is the same warp as sobol's). Refit by rerunning the study; its report prints the fitted
values beside these.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.errors import PTreeError
from ..core.patterns import PATTERNS

#: (pattern, k) -> (C, alpha) of E TV ~= C n^-alpha sum_i (p_i (1 - p_i))^(1 - alpha).
#: random: the binomial law. jitter, sobol: fitted (see the module docstring; the fit's spread
#: about the law, as a factor, is in docs/error_vs_time.md).
FITTED = {
    ("random", 1): (1.0 / math.sqrt(2.0 * math.pi), 0.5),     # fit: 0.389, 0.500
    ("random", 2): (1.0 / math.sqrt(2.0 * math.pi), 0.5),     # fit: 0.399, 0.500
    ("random", 3): (1.0 / math.sqrt(2.0 * math.pi), 0.5),     # fit: 0.399, 0.500
    ("jitter", 1): (0.235, 1.015),                            # spread x1.05 (14 points)
    ("jitter", 2): (0.352, 0.755),                            # spread x1.04 (12 points)
    ("jitter", 3): (0.363, 0.635),                            # spread x1.09 (26 points)
    ("sobol", 1): (0.267, 0.945),                             # spread x1.10 (14 points)
    ("sobol", 2): (0.346, 0.880),                             # spread x1.07 (12 points)
    ("sobol", 3): (0.359, 0.780),                             # spread x1.16 (26 points)
    ("curve", 1): (0.267, 0.945),                             # = sobol's in 1-D (same warp)
    ("curve", 2): (0.270, 0.930),                             # spread x1.08 (12 points)
    ("curve", 3): (0.248, 0.915),                             # spread x1.07 (26 points)
}

_MAX_CELLS = 1 << 24          # bins^k above this is refused (a histogram that large is a mistake)
_CHUNK = 1 << 20              # voxels per density lookup in tree_bin_masses


# ------------------------------------------------------------------------------------ checks
def _int(value, name: str, low: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise PTreeError(f"{name} must be an integer, got {value!r}")
    if value < low:
        raise PTreeError(f"{name} must be >= {low}, got {value}")
    return int(value)


def _bins(bins, k: int) -> int:
    b = _int(bins, "bins", 1)
    if b ** k > _MAX_CELLS:
        raise PTreeError(f"bins^k = {b}^{k} = {b ** k} cells is over the limit of {_MAX_CELLS}; "
                         "use fewer bins per axis")
    return b


def _k(k) -> int:
    k = _int(k, "k", 1)
    if k > 3:
        raise PTreeError(f"k must be 1, 2 or 3 (the grid's dimension), got {k}")
    return k


def _pattern(pattern) -> str:
    if pattern not in PATTERNS:
        raise PTreeError(f"unknown pattern {pattern!r}: it must be one of {PATTERNS}")
    return pattern


def _masses(masses, k: int, bins: int) -> np.ndarray:
    try:
        p = np.asarray(masses, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError("masses must be an array of numbers") from None
    if p.shape != (bins,) * k:
        raise PTreeError(f"masses must have shape {(bins,) * k} (bins per axis, k axes), "
                         f"got {p.shape}")
    if not np.isfinite(p).all() or (p < 0).any():
        raise PTreeError("masses must be finite and >= 0")
    total = p.sum()
    if not total > 0:
        raise PTreeError("masses are all zero: there is no target distribution")
    return p / total


# ----------------------------------------------------------------------------------- the law
def mass_factor(masses, alpha: float) -> float:
    """sum_i (p_i (1 - p_i))^(1 - alpha) of the normalised bin masses (the law's shape term)."""
    p = np.asarray(masses, dtype=np.float64).ravel()
    p = p[p > 0] / p.sum()
    return float(np.sum((p * (1.0 - p)) ** (1.0 - alpha)))


def _even_factor(m: int, alpha: float) -> float:
    """mass_factor of m bins of equal mass, without building them."""
    return m * (1.0 / m * (1.0 - 1.0 / m)) ** (1.0 - alpha) if m > 1 else 0.0


def estimated_tv(n, pattern: str, k: int = 3, bins: int = 8, masses=None) -> float:
    """Estimated TV distance at bins^k between ``n`` glyphs drawn with ``pattern`` and the target.

    ``masses`` (optional, shape (bins,)*k): the target's bin masses (e.g. ``tree_bin_masses``);
    without it the mass is taken as spread evenly over the bins, the worst case. The law holds
    for n well above the number of occupied bins; below, a stratified pattern's estimate is capped
    by random's and every estimate at 1 (it is then only a bound: the TV of n points over
    m >> n equal bins is about 1 - n/m). For a panel, ``masses=bin_masses(importance, bins)``
    costs one pass over the grid (tens of ms at 256^3) and is reusable for every n.
    """
    n = _int(n, "n", 1)
    pattern = _pattern(pattern)
    k = _k(k)
    bins = _bins(bins, k)
    p = None if masses is None else _masses(masses, k, bins)

    def law(name):
        c, alpha = FITTED[(name, k)]
        s = _even_factor(bins ** k, alpha) if p is None else mass_factor(p, alpha)
        return c * n ** -alpha * s
    # a stratified pattern is no worse than independent points: where its steeper law would
    # cross above random's (n well below the bins, outside either law's range), take random's
    return float(min(1.0, law(pattern), law("random")))


# ----------------------------------------------------------------------------- measurements
def _overlap(n: int, bins: int):
    """Sparse (bin, voxel, fraction of the voxel) of voxels [i, i+1) on bins of width n / bins.

    Integer arithmetic: in units of 1/bins of a voxel, voxel i is [i*bins, (i+1)*bins) and bin b
    is [b*n, (b+1)*n), so every overlap is an exact integer."""
    i = np.arange(n, dtype=np.int64)
    first = (i * bins) // n
    span = bins // n + 2                          # bins a voxel can touch
    b = first[:, None] + np.arange(span)[None, :]
    lo = np.maximum(i[:, None] * bins, b * n)
    hi = np.minimum((i[:, None] + 1) * bins, (b + 1) * n)
    w = (hi - lo).astype(np.float64) / bins
    keep = (w > 0) & (b < bins)
    return b[keep], np.broadcast_to(i[:, None], b.shape)[keep], w[keep]


def _reduce_axis(v: np.ndarray, axis: int, bins: int) -> np.ndarray:
    n = v.shape[axis]
    b, i, w = _overlap(n, bins)
    if bins * n <= _CHUNK * 16:
        W = np.zeros((bins, n))
        W[b, i] = w
        out = np.tensordot(W, v, axes=([1], [axis]))
        return np.moveaxis(out, 0, axis)
    moved = np.moveaxis(v, axis, 0)
    out = np.zeros((bins,) + moved.shape[1:])
    np.add.at(out, b, w.reshape((-1,) + (1,) * (moved.ndim - 1)) * moved[i])
    return np.moveaxis(out, 0, axis)


def bin_masses(values, bins: int = 8) -> np.ndarray:
    """Normalised mass of a non-negative voxel grid on bins^k equal bins of its box.

    The grid's density is taken constant inside each voxel (as the tree's is), so a voxel
    straddling a bin edge gives each bin its exact share. Returns shape (bins,)*k, summing to 1.
    """
    try:
        v = np.asarray(values)
        if v.dtype.kind not in "biuf":
            v = v.astype(np.float64)
    except (TypeError, ValueError):
        raise PTreeError("values must be an array of numbers") from None
    if v.ndim < 1 or v.ndim > 3 or v.size == 0:
        raise PTreeError(f"values must be a non-empty 1-D to 3-D grid, got shape {v.shape}")
    bins = _bins(bins, v.ndim)
    # slab by slab along axis 0, each slab in float64 and reduced over the other axes (longest
    # first), so no float64 copy of the whole grid is made (8 bytes a voxel: issue 26)
    rows = max(1, (_CHUNK >> 2) // max(1, int(np.prod(v.shape[1:]))))     # 2 MiB slabs
    parts = []
    for s in range(0, v.shape[0], rows):
        slab = np.asarray(v[s:s + rows], dtype=np.float64)
        if not np.isfinite(slab).all() or (slab < 0).any():
            raise PTreeError("values must be finite and >= 0")
        for axis in sorted(range(1, v.ndim), key=lambda a: -v.shape[a]):
            slab = _reduce_axis(slab, axis, bins)
        parts.append(slab)
    m = _reduce_axis(np.concatenate(parts, axis=0), 0, bins)
    total = m.sum()
    if not total > 0:
        raise PTreeError("values are all zero: there is no target distribution")
    return m / total


def tree_bin_masses(tree, bins: int = 8) -> np.ndarray:
    """Bin masses of a tree's own density (its approximation, tolerance included).

    The tree's density is constant on each voxel (its leaves are unions of voxels), so one
    lookup at each voxel centre gives it exactly. Cost: ``tree.density`` over every voxel."""
    shape = tuple(int(s) for s in tree.shape)
    bins = _bins(bins, len(shape))
    low = tree.bounds[:, 0]
    width = (tree.bounds[:, 1] - low) / np.array(shape)
    total = int(np.prod(shape))
    dens = np.empty(total)
    for s in range(0, total, _CHUNK):
        idx = np.arange(s, min(total, s + _CHUNK))
        j = np.stack(np.unravel_index(idx, shape), axis=1)
        dens[s:s + idx.size] = tree.density(low + (j + 0.5) * width)
    return bin_masses(dens.reshape(shape), bins)


def histogram(x, bounds, bins: int = 8) -> np.ndarray:
    """Counts of points ``x`` (N, k) on bins^k equal bins of the box ``bounds`` (k, 2)."""
    b = np.asarray(bounds, dtype=np.float64)
    if b.ndim != 2 or b.shape[1] != 2 or not 1 <= b.shape[0] <= 3:
        raise PTreeError(f"bounds must have shape (k, 2) with k in 1..3, got {b.shape}")
    k = b.shape[0]
    bins = _bins(bins, k)
    try:
        pts = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"x must be an (N, {k}) array of numbers") from None
    if pts.ndim != 2 or pts.shape[1] != k:
        raise PTreeError(f"x must have shape (N, {k}), got {pts.shape}")
    if pts.shape[0] == 0:
        raise PTreeError("x holds no points: a histogram needs at least one")
    if not np.isfinite(pts).all():
        raise PTreeError("x has NaN or infinite coordinates")
    if (pts < b[:, 0]).any() or (pts > b[:, 1]).any():
        bad = int(np.sum(np.any((pts < b[:, 0]) | (pts > b[:, 1]), axis=1)))
        raise PTreeError(f"{bad} of the {pts.shape[0]} points lie outside the box "
                         f"{b.tolist()}: they were not drawn from it")
    flat = np.zeros(pts.shape[0], dtype=np.int64)
    for a in range(k):
        j = np.floor((pts[:, a] - b[a, 0]) / (b[a, 1] - b[a, 0]) * bins).astype(np.int64)
        flat = flat * bins + np.clip(j, 0, bins - 1)
    return np.bincount(flat, minlength=bins ** k).reshape((bins,) * k)


def total_variation(counts, masses) -> float:
    """1/2 sum |counts / sum(counts) - masses / sum(masses)|."""
    c = np.asarray(counts, dtype=np.float64).ravel()
    p = np.asarray(masses, dtype=np.float64).ravel()
    if c.shape != p.shape:
        raise PTreeError(f"counts ({c.size} bins) and masses ({p.size} bins) differ in size")
    if not c.sum() > 0 or not p.sum() > 0:
        raise PTreeError("counts and masses must each have a positive total")
    return 0.5 * float(np.abs(c / c.sum() - p / p.sum()).sum())


def measured_tv(tree, x, bins: int = 8, masses=None) -> float:
    """TV at bins^k between points ``x`` (N, k) in the tree's box and the tree's own density.

    ``masses``: the tree's bin masses if already known (``tree_bin_masses(tree, bins)``), which
    saves the one density lookup per voxel; otherwise they are computed here."""
    k = len(tree.shape)
    bins = _bins(bins, k)
    counts = histogram(x, tree.bounds, bins)
    p = tree_bin_masses(tree, bins) if masses is None else _masses(masses, k, bins)
    return total_variation(counts, p)
