"""Construction of a probability tree from a regular grid (paper, sections 4 and 5.2).

The tree is a k-D tree over the grid's index space with midpoint splits cycling through the axes.
An axis of n voxels takes m = ceil(log2 n) splits; the cycle skips an axis once its splits are
spent, so no level is wasted on an axis with nothing left to split (a 512x512x2 grid has 19 levels,
a 1x1x1000 grid 10). Cells are aligned to powers of two, as if the grid were zero-padded to the
next power of two per axis: splits fall on voxel boundaries, the grid is represented exactly and
never resampled, and the padded part is zero mass that collapses into a single leaf per level.

Each internal node stores one threshold in the coordinate of the *original* uniform number of its
split axis, ``T = lo + (hi - lo) * p0`` where [lo, hi) is the interval of that uniform that reaches
the node. This folds the paper's renormalisation ``y' = (y - p0) / (1 - p0)`` into the stored
values (its section 6 remarks on this), so a descent compares and never divides: nothing drifts,
however deep the tree. The layout (a compact implicit heap) is ``levels``; the top-down pass that
writes it is ``heap``.

The grid is read in *chunks*: the subtrees of one level (about 2^20 voxels each), gathered into
heap order (a node's voxels contiguous), summed pairwise into their masses and written one after
the other, so the build holds the tree being written plus one chunk, never a per-level copy of the
grid. A first pass gives each chunk's mass; the levels above the chunks come from those. Chunks
without mass are skipped after one read. The masses are the same pairwise sums in the same order
whatever the chunking, so the thresholds are too.

The adaptive criterion (``tolerance`` = eps > 0): a full cell (inside the grid) with mass M and
volume fraction v (its voxels over the grid's) collapses into one leaf when
``B <= eps/2 * (M + v * M_total)``, where B is built bottom-up as ``B = B0 + B1 + |M0 - M1|``
from its children (B = 0 for a voxel). By the triangle inequality the L1 error of the cell's
constant approximation, sum |f - M/V| over its voxels, is at most B (the two halves' means differ
from the cell mean by |M0 - M1| / (2 V_half) each). The leaves partition the grid, so summing over
them, the total L1 error is at most eps/2 * (M_total + M_total) = eps * M_total: the relative error
bound. The first term spends the budget where the mass is, the second where the volume is, so
faint smooth regions (tails, fog) collapse as well as dense flat ones. With eps = 0
only exactly constant cells (B = 0) and zero-mass cells collapse, so the tree is exact.
"""
from __future__ import annotations

import numpy as np

from .errors import PTreeError
from .chunks import Chunks
from .heap import HeapWriter, band_starts, split_thresholds  # noqa: F401 (build.split_thresholds)
from .levels import Levels

CHUNK_BITS = 18       # voxels per chunk: 2^18 (2 MB of float64 masses; the temporaries ~10x)


def split_schedule(shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Axis split at each level, and the (depth + 1, k) table of cell sizes in voxels per level."""
    k = len(shape)
    remaining = [int(n - 1).bit_length() for n in shape]       # ceil(log2 n); 0 for n == 1
    axes = []
    while any(remaining):
        for a in range(k):
            if remaining[a]:
                axes.append(a)
                remaining[a] -= 1
    sizes = np.empty((len(axes) + 1, k), dtype=np.int64)
    size = np.array([1 << int(n - 1).bit_length() for n in shape], dtype=np.int64)
    sizes[0] = size
    for level, a in enumerate(axes):
        size[a] //= 2
        sizes[level + 1] = size
    return np.array(axes, dtype=np.intp), sizes


def build(grid: np.ndarray, voxel_volume: float, tolerance: float,
          shared: bool = False) -> tuple[Levels, float]:
    """Build the tree for a validated, non-negative, finite grid with positive total mass.

    ``voxel_volume`` is the world volume of one voxel, so leaf values are densities that integrate
    to one over the box. The tree keeps ``grid`` as the source of its voxel densities: pass a
    copy it may own, or ``shared=True`` for an array nobody writes (read-only), which is then not
    counted in its bytes. Returns the ``Levels`` and the exact relative L1 error.
    """
    axes, sizes = split_schedule(grid.shape)
    if not grid.flags.c_contiguous:
        grid = np.ascontiguousarray(grid)
        shared = False
    # Exact power-of-two rescale into the middle of the float64 range, so sums neither overflow
    # (1e308 + 1e308) nor lose bits among denormals. Multiplying by 2**e is exact.
    e = -int(np.frexp(float(grid.max()))[1])
    scale = 0
    if e > 500 or e < -500:
        scale = e
    starts = band_starts(len(axes))
    # chunks are subtrees below the dense top (one chunk when the whole tree is dense)
    top = min(max(0, len(axes) - CHUNK_BITS), starts[1]) if len(starts) > 1 else 0
    chunks = Chunks(grid, axes, sizes, scale, top)
    crit = _Criterion(grid, sizes, tolerance, scale)
    counts = None
    if chunks.top == 0:
        v, valid = chunks.voxels(0)
        m_top, coll_top, _ = _pyramid(v, crit, 0, valid, None)
    elif tolerance == 0:
        mass, full, state, counts = _box_roots(chunks, starts[1:])
        m_top, coll_top, _ = _pyramid(mass, crit, 0, full, state)
    else:
        mass, full, state = _chunk_roots(chunks, crit)
        m_top, coll_top, _ = _pyramid(mass, crit, 0, full, state)
    total = float(m_top[0][0])
    if not total > 0:
        raise PTreeError("the grid has no positive mass after scaling (all values underflow)")
    denom = [total * (voxel_volume * float(np.prod(sizes[level])))
             for level in range(len(axes) + 1)]
    writer = HeapWriter(grid.shape, axes, sizes, chunks.strides, denom=denom.__getitem__)
    if counts is not None:
        writer.reserve({b: counts[start] for b, start in enumerate(starts) if b})
    report = [] if tolerance > 0 else None
    error_sum = _write(writer, chunks, crit, m_top, coll_top, report)
    if report:
        error_sum += _top_error(writer, grid, sizes, scale, m_top, report)
    def vox_values(flat):
        return Levels.formula(chunks.flat, scale, denom[-1], flat)
    exact = tolerance == 0 and _grid_exact(writer, vox_values)
    lv = writer.finish(vox=chunks.flat, vox_scale=scale, vox_denom=denom[-1],
                       vox_owned=not shared, grid_exact=exact)
    return lv, error_sum / total


class _Criterion:
    """When a cell with mass becomes a leaf. Its state per node, built bottom-up: with eps = 0
    "all voxels below are equal", else the bound B; cells not wholly inside the grid never
    collapse."""

    def __init__(self, grid, sizes, tolerance: float, scale: int):
        self.tol = tolerance
        self.sizes = sizes
        if tolerance > 0:
            work = np.ldexp(grid.astype(np.float64), scale) if scale else grid
            self.total_mass = float(np.sum(work, dtype=np.float64))
            self.n_voxels = float(grid.size)

    def voxel(self, n: int) -> np.ndarray:
        return np.zeros(n) if self.tol > 0 else np.ones(n, dtype=bool)

    def zero(self, full: bool):
        """The state of a cell of zeros."""
        if self.tol > 0:
            return 0.0 if full else np.inf
        return bool(full)

    def combine(self, m0, m1, s0, s1, full) -> np.ndarray:
        if self.tol > 0:
            s = np.abs(np.subtract(m0, m1, dtype=np.float64))
            s += s0
            s += s1
            if full is not None:
                s[~full] = np.inf
            return s
        s = m0 == m1
        s &= s0
        s &= s1
        if full is not None:
            s &= full
        return s

    def collapse(self, s, m, level: int) -> np.ndarray:
        tolerance = self.tol
        if tolerance > 0:
            share = self.total_mass * (float(np.prod(self.sizes[level])) / self.n_voxels)
            return s <= (0.5 * tolerance) * (m + share)
        return s


def _pyramid(bottom, crit, level0: int, full=None, state=None):
    """Masses m[l] (l = 0 .. H, m[H] = ``bottom``, heap order: pairs sum to their parent) and
    collapse flags coll[l] of a subtree whose level l is global level ``level0 + l``. ``full``:
    bottom nodes wholly inside the grid (None: all); ``state``: the criterion's state at the
    bottom (None: voxels). Returns (m, coll, the root's state); coll[H] is None for voxels."""
    H = int(bottom.size).bit_length() - 1
    m = [None] * (H + 1)
    coll = [None] * (H + 1)
    m[H] = bottom
    s = crit.voxel(bottom.size) if state is None else state
    if state is not None:
        coll[H] = crit.collapse(s, bottom, level0 + H)
    for l in range(H - 1, -1, -1):
        child = m[l + 1]
        m0, m1 = child[0::2], child[1::2]
        m[l] = m0 + m1
        if full is not None:
            full = full[0::2] & full[1::2]
            if full.all():
                full = None
        s = crit.combine(m0, m1, s[0::2], s[1::2], full)
        coll[l] = crit.collapse(s, m[l], level0 + l)
    return m, coll, s[0]


def _chunk_roots(chunks: Chunks, crit):
    """Per chunk (heap order): mass, whether it lies wholly inside the grid, criterion state."""
    n = chunks.count
    mass = np.zeros(n)
    full = np.zeros(n, dtype=bool)
    state = np.zeros(n) if crit.tol > 0 else np.zeros(n, dtype=bool)
    for p in range(n):
        full[p] = chunks.inside(p)
        if not chunks.any_mass(p):
            state[p] = crit.zero(full[p])
            continue
        v, valid = chunks.voxels(p)
        m, _, state[p] = _pyramid(v, crit, chunks.top, valid)
        mass[p] = m[0][0]
    return mass, full, state


def _box_roots(chunks: Chunks, count_at):
    """An exact build's first pass, in the grid's own layout: per chunk its mass, whether it
    lies wholly inside the grid, whether all its voxels are equal; and the internal nodes at
    the levels ``count_at`` over all chunks (so the band arrays can be made at their size)."""
    n = chunks.count
    mass = np.zeros(n)
    full = np.zeros(n, dtype=bool)
    equal = np.zeros(n, dtype=bool)
    counts = {level: 0 for level in count_at}
    for p in range(n):
        full[p] = chunks.inside(p)
        if not chunks.any_mass(p):
            equal[p] = full[p]                 # all zeros
            continue
        mass[p], equal[p], got = chunks.box_pass(p, counts)
        for level, c in got.items():
            counts[level] += c
    return mass, full, equal, counts


def _write(writer, chunks, crit, m_top, coll_top, report) -> float:
    """Write the levels above the chunks, then every chunk with an internal root; returns the
    adaptive leaves' L1 error inside the chunks (scaled units)."""
    k = chunks.grid.ndim
    lo0, hi0 = np.zeros(k), np.ones(k)
    if chunks.top == 0:
        writer.subtree(0, 0, m_top, coll_top, lo0, hi0, report=report)
        return _chunk_error(m_top, report)
    top_report = [] if report is not None else None
    internal, owner, lo, hi = writer.subtree(0, 0, m_top, coll_top, lo0, hi0,
                                             bottom_leaf=False, report=top_report)
    error = 0.0
    for p in range(chunks.count):
        if not internal[p]:
            writer.fill(chunks.top, p, int(owner[p]))
            continue
        v, valid = chunks.voxels(p)
        m, coll, _ = _pyramid(v, crit, chunks.top, valid)
        mine = [] if report is not None else None
        writer.subtree(chunks.top, p, m, coll, lo[:, p], hi[:, p], report=mine)
        error += _chunk_error(m, mine)
    if report is not None:
        report[:] = top_report
    return error


def _chunk_error(m, report) -> float:
    """sum over the reported leaves with mass of sum |f - mean| over their voxels: a leaf's
    voxels are a contiguous run of the chunk's bottom level."""
    if not report:
        return 0.0
    H = len(m) - 1
    total = 0.0
    for l, q in report:
        if l == H or not q.size:
            continue
        rows = m[H].reshape(1 << l, -1)[q]
        mean = m[l][q] / float(rows.shape[1])
        total += float(np.abs(rows - mean[:, None]).sum())
    report.clear()
    return total


def _top_error(writer, grid, sizes, scale: int, m_top, report) -> float:
    """The L1 error of adaptive leaves above the chunks (large cells), read from the grid."""
    total = 0.0
    for l, q in report:
        corners = writer.corners(0, 0, l, q)
        size = sizes[l]
        for i in range(q.size):
            box = tuple(slice(int(c), int(c + s)) for c, s in zip(corners[:, i], size))
            block = grid[box].astype(np.float64)
            if scale:
                block = np.ldexp(block, scale)
            mean = m_top[l][q[i]] / float(np.prod(size))
            total += float(np.abs(block - mean).sum())
    return total


def _grid_exact(writer, vox_values) -> bool:
    """An exact tree's collapsed leaves are constant cells, whose stored density is the voxel
    formula's to the bit unless the sums left the normal range: checked, so that density
    lookups may read the grid directly (``Levels.grid_exact``) only where that holds."""
    if not writer.leaves[2]:
        return True
    value = np.concatenate(writer.leaves[2])
    keep = value > 0
    if not keep.any():
        return True
    flat = writer.strides @ np.concatenate(writer.leaves[1], axis=1)[:, keep]
    return bool(np.array_equal(vox_values(flat), value[keep]))
