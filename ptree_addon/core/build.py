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

The grid is read in *chunks* (``chunks``: the subtrees of one level, 2^18 voxels each), so the
build holds the tree being written plus one chunk, never a per-level copy of the grid. A first
pass gives each chunk's mass (and, for an exact tree, the size of every band array); the levels
above the chunks come from those; a second pass writes the chunks one after the other. The masses
are the same pairwise sums in the same order whatever the chunking, so the thresholds are too.

Leaves: a cell without mass, and (``tolerance`` = 0) a cell whose voxels are all equal, so the
tree is exact; with ``tolerance`` = eps > 0 the cells whose constant costs least error per weight,
as many as an exact total error of at most eps allows (``adaptive``).
"""
from __future__ import annotations

import numpy as np

from . import adaptive
from .chunks import Chunks
from .errors import PTreeError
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
    first = _first_pass(chunks, starts[1:])
    total = float(first.m[0][0])
    if not total > 0:
        raise PTreeError("the grid has no positive mass after scaling (all values underflow)")
    denom = [total * (voxel_volume * float(np.prod(sizes[level])))
             for level in range(len(axes) + 1)]
    writer = HeapWriter(grid.shape, axes, sizes, chunks.strides, denom=denom.__getitem__)
    if tolerance > 0:
        error_sum = _write_adaptive(writer, chunks, first, tolerance, total)
    else:
        if first.counts is not None:
            writer.reserve({b: first.counts[start] for b, start in enumerate(starts) if b})
        _write_exact(writer, chunks, first)
        error_sum = 0.0

    def vox_values(flat):
        return Levels.formula(chunks.flat, scale, denom[-1], flat)
    exact = tolerance == 0 and _grid_exact(writer, vox_values)
    lv = writer.finish(vox=chunks.flat, vox_scale=scale, vox_denom=denom[-1],
                       vox_owned=not shared, grid_exact=exact)
    return lv, error_sum / total


class _First:
    """What the first pass gives: the masses (m), "wholly inside" (full) and "all voxels equal"
    (equal) flags of the levels above the chunks (heap order, the chunks' roots last), and the
    number of internal nodes at each band start of an exact tree (None: one chunk)."""

    def __init__(self, bottom, full, equal, counts):
        self.m, self.full = adaptive.masses(bottom, full)
        self.equal = _equal_pyramid(self.m, self.full, equal)
        self.counts = counts


def _first_pass(chunks: Chunks, count_at) -> _First:
    if chunks.top == 0:                  # one chunk: its own voxels are the bottom level
        v, valid = chunks.voxels(0)
        return _First(v, valid, None, None)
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
    return _First(mass, full, equal, counts)


def _equal_pyramid(m, full, bottom):
    """Per level: the nodes whose voxels are all equal (and which lie wholly in the grid); the
    bottom's flags given (None: voxels, each equal to itself)."""
    H = len(m) - 1
    eq = [None] * (H + 1)
    eq[H] = bottom
    for l in range(H - 1, -1, -1):
        same = m[l + 1][0::2] == m[l + 1][1::2]
        if eq[l + 1] is not None:
            same &= eq[l + 1][0::2]
            same &= eq[l + 1][1::2]
        if full[l] is not None:
            same &= full[l]
        eq[l] = same
    return eq


def _write_exact(writer, chunks: Chunks, first: _First) -> None:
    """An exact tree: a cell with mass is a leaf when its voxels are all equal."""
    k = chunks.grid.ndim
    lo0, hi0 = np.zeros(k), np.ones(k)
    if chunks.top == 0:
        writer.subtree(0, 0, first.m, first.equal, lo0, hi0)
        return
    internal, owner, lo, hi = writer.subtree(0, 0, first.m, first.equal, lo0, hi0,
                                             bottom_leaf=False)
    for p in range(chunks.count):
        if not internal[p]:
            writer.fill(chunks.top, p, int(owner[p]))
            continue
        v, valid = chunks.voxels(p)
        m, full = adaptive.masses(v, valid)
        writer.subtree(chunks.top, p, m, _equal_pyramid(m, full, None), lo[:, p], hi[:, p])


def _write_adaptive(writer, chunks: Chunks, first: _First, tolerance: float,
                    total: float) -> float:
    """An adaptive tree (see ``adaptive``): price every cell, choose lambda from the error
    histogram, then write with "price <= lambda" as the collapse flags. Returns the exact L1
    error of the tree's leaves (scaled units)."""
    grid, top = chunks.grid, chunks.top
    work = np.ldexp(grid.astype(np.float64), chunks.scale) if chunks.scale else grid
    prices = adaptive.Prices(chunks.sizes, float(np.sum(work, dtype=np.float64)), grid.size)
    del work
    priced = _price_chunks(chunks, first, prices)
    lam = adaptive.choose(np.cumsum(priced.histogram), tolerance * total)
    k = grid.ndim
    lo0, hi0 = np.zeros(k), np.ones(k)
    if top == 0:
        return _write_priced(writer, 0, 0, first.m, first.full, prices, lam, lo0, hi0)
    coll = [price <= lam for price in priced.top_prices]
    report = []
    internal, owner, lo, hi = writer.subtree(0, 0, first.m, coll, lo0, hi0, bottom_leaf=False,
                                             report=report)
    error = sum(float(priced.top_errors[l][q].sum()) for l, q in report)
    for p in range(chunks.count):
        if not internal[p]:
            writer.fill(top, p, int(owner[p]))
            continue
        v, valid = chunks.voxels(p)
        m, full = adaptive.masses(v, valid)
        error += _write_priced(writer, top, p, m, full, prices, lam, lo[:, p], hi[:, p])
    return error


def _write_priced(writer, level0, p, m, full, prices, lam, lo, hi) -> float:
    """One subtree of an adaptive tree, written; the L1 error of its leaves with mass. A node's
    error is computed only when it is live (its ancestors internal) and may be a leaf: the same
    bits as in the first pass, which priced every node."""
    H = len(m) - 1
    v = m[H]
    found = {}

    def collapse(l):
        def at(candidates):
            if full[l] is not None:
                candidates = candidates & full[l]
            idx = np.flatnonzero(candidates)
            e = adaptive.node_errors(v, m[l], 1 << (H - l), idx)
            price = prices.of(level0 + l, e, m[l][idx], None)
            found[l] = (idx, e)
            out = np.zeros(candidates.size, dtype=bool)
            out[idx] = price <= lam
            return out
        return at

    report = []
    writer.subtree(level0, p, m, [collapse(l) for l in range(H)] + [None], lo, hi,
                   report=report)
    error = 0.0
    for l, q in report:
        idx, e = found[l]
        error += float(e[np.searchsorted(idx, q)].sum())
    return error


class _Priced:
    """The first adaptive pass: the error histogram over ``adaptive.EDGES``, and the levels
    above the chunks' errors and prices (the chunks' roots last)."""

    def __init__(self, histogram, top_errors, top_prices):
        self.histogram = histogram
        self.top_errors = top_errors
        self.top_prices = top_prices


def _price_chunks(chunks: Chunks, first: _First, prices) -> _Priced:
    """Every cell's price, chunk by chunk; a cell above the chunks gets its error summed over
    the chunks it covers. A chunk's histogram counts only while no cell above it has
    collapsed (lambda below the lowest price above it)."""
    top = chunks.top
    if top == 0:
        m, full = first.m, first.full
        e = adaptive.errors(m[-1], m)
        pr = [prices.of(l, e[l], m[l], full[l]) for l in range(len(e))]
        return _Priced(adaptive.events(pr, e), None, None)
    top_errors = [np.zeros(first.m[l].size) for l in range(top + 1)]
    chunk_hist = {}
    for p in range(chunks.count):
        v = chunks.voxels(p)[0] if chunks.any_mass(p) else None
        if v is not None:
            m, full = adaptive.masses(v, chunks.voxels(p)[1])
            e = adaptive.errors(v, m)
            pr = [prices.of(top + l, e[l], m[l], full[l]) for l in range(len(e))]
            chunk_hist[p] = adaptive.events(pr, e)
            top_errors[top][p] = e[0][0] if e else 0.0
        _add_top_errors(chunks, first, top_errors, p, v)
    top_prices = [prices.of(l, top_errors[l], first.m[l], first.full[l])
                  for l in range(top + 1)]
    hist = adaptive.events(top_prices[:top], top_errors[:top])
    above = _lowest_above(top_prices)
    edges = adaptive.EDGES
    for p, h in chunk_hist.items():
        h = np.cumsum(h)
        h[np.searchsorted(edges, above[p]):] = 0.0      # a cell above has collapsed
        hist += np.diff(h, prepend=0.0)
    return _Priced(hist, top_errors, top_prices)


def _add_top_errors(chunks, first, top_errors, p, v) -> None:
    """Chunk p's share of the errors of the full cells with mass above it (v None: zeros)."""
    top = chunks.top
    voxels = float(np.prod(chunks.extent))
    for l in range(top):
        anc = p >> (top - l)
        if not first.m[l][anc] > 0 or (first.full[l] is not None and not first.full[l][anc]):
            continue
        mean = first.m[l][anc] / float(np.prod(chunks.sizes[l]))
        top_errors[l][anc] += mean * voxels if v is None else float(np.abs(v - mean).sum())


def _lowest_above(prices) -> np.ndarray:
    """For the bottom nodes of the levels ``prices``: the lowest price of their ancestors."""
    c = np.full(1, np.inf)
    for price in prices[:-1]:
        c = np.repeat(np.minimum(c, price), 2)
    return c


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
