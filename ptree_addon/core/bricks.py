"""``BrickTree``: the probability tree of a grid too large to hold, built from its bricks.

A sparse volume (a cloud, an explosion) is mostly empty; its dense copy is what does not fit.
The brick tree is the dense ``ProbabilityTree`` cut at one level of its own schedule
(``brick_layout``): the top levels over the bricks' masses, then each occupied brick's subtree,
read through a callback (from openvdb, say: ``io.vdb_bricks``).

    tree = BrickTree.from_bricks(shape, read_brick, occupied=origins, bounds=bounds)
    x, pdf = tree.generate(u)          # bit for bit ProbabilityTree.from_grid(grid).generate(u)
    x = tree.sample(n, seed=1, pattern="sobol")

``read_brick(origin)``: ``origin`` is a brick's first voxel (a tuple of k ints in the grid's
index space, a multiple of ``tree.layout.extent``); it returns the brick's values inside the
grid, shape ``layout.brick_shape(origin)``, float32 or float64 (one dtype for all bricks),
finite and >= 0. ``occupied``: the origins of the bricks that may hold a non-zero value (None:
every brick); the others are zero and never read.

Pass 1 (``from_bricks``, ``brick_build``) reads each occupied brick once: its masses in the
dense build's summation order, so every kept mass (hence the thresholds and the total) is the
dense tree's, bit for bit; it keeps the levels down to cells of 2^leaf_bits voxels, and their
thresholds, computed once from the masses as the dense build does (24 / 2^leaf_bits bytes a
voxel of the occupied bricks; the voxels are not kept). Pass 2 (each ``generate``) walks every
sample through the kept levels (``brick_walk.walk``), groups the samples by brick, reads the
bricks a batch at a time (or takes them from a cache of at most ``cache_bytes``), rebuilds each
sample's last cell from its voxels (its thresholds from the sample's interval and the two
masses, as the dense build computed them) and walks it; the leaf arithmetic is the dense
descent's. So order-0 positions and pdfs are those of
``ProbabilityTree.from_grid(grid, bounds).generate(u)`` to the bit (tests/core/test_bricks.py).

Orders 1 and 2 (the B-spline reconstructions): the order-0 sample spread by ``smooth.spread``
(which reads the box only), the pdf ``smooth.density`` over the bricks around the points
(``brick_density``); slices (``fixed``, ``unify``, ``marginal``) and slabs (``slab``) of every
order: the dense tree's plane trees rebuilt from the bricks the plane cuts (``brick_slice``).
All the dense tree's bits. Not supported yet, refused with ``BrickUnsupportedError`` naming
it: the one-pass unify (``exact=False``), the "curve" pattern, tolerance > 0, float64 bricks
beyond 2^+-500 (the dense build rescales those).
"""
from __future__ import annotations

import time
import numpy as np

import functools

from . import brick_density
from . import brick_slice
from . import checks
from . import patterns as _patterns
from . import smooth as _smooth
from .brick_build import BrickCache, first_pass, load
from .brick_layout import (DEFAULT_BRICK_BITS, DEFAULT_LEAF_BITS, BrickError, BrickLayout,
                           BrickUnsupportedError)
from .brick_walk import (equal_pyramid, heap_pyramid, path_intervals, place_leaves,
                         place_voxels, thresholds, walk)
from .errors import PTreeError
from .restrict import PlaneCache
from .voxel_box import VoxelBox

__all__ = ["BrickTree", "BrickError", "BrickUnsupportedError", "BrickLayout"]

DEFAULT_CACHE_BYTES = 256 << 20     # bricks' voxels kept between scatters
DEFAULT_BATCH_VOXELS = 1 << 22      # voxels read at a time (16 MiB of float32)
_SAMPLES = 1 << 16                  # samples rebuilding their cells at a time (~40 MiB)


class BrickTree:
    """A probability tree over a grid read brick by brick (see the module's docstring).

    Attributes: ``k``, ``shape``, ``bounds``, ``box``, ``layout``, ``total`` (the mass: the sum
    of the grid), ``n_read`` (bricks read in pass 1), ``n_massive`` (those with mass),
    ``pass1_seconds``, ``stats`` (of the last ``generate``: seconds of the walk through the kept
    levels and of the bricks, bricks read, cache hits, samples that stopped at leaves above the
    voxels: above the bricks, in their kept levels, in the rebuilt cells), ``nbytes``.
    """

    def __init__(self, *args, **kwargs):
        raise TypeError("build a BrickTree with BrickTree.from_bricks(shape, read_brick, ...)")

    @classmethod
    def from_bricks(cls, shape, read_brick, occupied=None, bounds=None,
                    brick_bits: int = DEFAULT_BRICK_BITS, leaf_bits: int = DEFAULT_LEAF_BITS,
                    cache_bytes: int = DEFAULT_CACHE_BYTES,
                    batch_voxels: int = DEFAULT_BATCH_VOXELS, tolerance: float = 0.0,
                    fill_cache: bool = True, progress=None):
        """Pass 1: read the occupied bricks, keep their levels, build the top over them.

        ``shape``: the grid's (k,) voxels; ``read_brick``, ``occupied``: see the module's
        docstring; ``bounds``: (k, 2) world box (None: the unit box), as ``ProbabilityTree``;
        ``brick_bits``: log2 of a brick's voxels (its extent follows the dense schedule:
        ``layout.extent``); ``leaf_bits``: log2 of the voxels of the cells rebuilt per sample;
        ``cache_bytes``: bricks' voxels kept (float32 or float64 as read) so that a scatter need
        not read them again; ``fill_cache``: pass 1 already keeps them (while there is room);
        ``batch_voxels``: voxels read and reduced at a time; ``progress(fraction)``: called
        between batches (raise in it to cancel: nothing is kept). ``BrickError`` for bad input,
        naming it. Memory: ``layout.tree_bytes(len(occupied))`` plus ``cache_bytes``."""
        t0 = time.perf_counter()
        if not callable(read_brick):
            raise BrickError(f"read_brick must be callable (origin -> array), got {read_brick!r}")
        if checks.tolerance(tolerance) != 0.0:
            raise BrickUnsupportedError("a brick tree is exact: tolerance > 0 (an adaptive "
                                        "tree) is not supported yet; use tolerance=0")
        layout = BrickLayout(shape, brick_bits, leaf_bits)
        self = object.__new__(cls)
        self.layout = layout
        self.box = VoxelBox.from_bounds(bounds, layout.shape)
        self.k, self.shape, self.bounds = layout.k, layout.shape, self.box.bounds
        self.tolerance = 0.0
        self._read = read_brick
        self._batch = max(1, int(batch_voxels) // layout.brick_voxels)
        self._cache = BrickCache(cache_bytes)
        self._planes = PlaneCache(functools.partial(brick_slice.plane_tree, self))
        pos = np.sort(layout.grid_positions() if occupied is None else
                      layout.positions(occupied))
        if pos.size > 1 and np.any(pos[1:] == pos[:-1]):
            dup = layout.origins(pos[1:][pos[1:] == pos[:-1]][:1])[0]
            raise BrickError(f"brick origin {tuple(int(v) for v in dup)} is listed twice")
        kept = first_pass(layout, read_brick, pos, self._batch,
                          self._cache if fill_cache and self._cache.limit else None, progress)
        if kept.dtype == np.float64 and kept.peak > 0 and abs(int(np.frexp(kept.peak)[1])) > 500:
            raise BrickUnsupportedError(f"float64 bricks reaching {kept.peak!r}: the dense "
                                        "build rescales such grids, the brick tree does not yet")
        self._top_levels(kept)
        self.n_read = int(pos.size)
        self.n_massive = int(np.count_nonzero(kept.m[0]))
        self.pass1_seconds = time.perf_counter() - t0
        self.stats = {}
        return self

    def _top_levels(self, kept) -> None:
        """The levels above the bricks (dense over every brick position), the total, every
        threshold above the rebuilt cells (once: the dense build's, node by node) and the
        normalisers per level."""
        lay, pos = self.layout, kept.positions
        masses = np.zeros(lay.n_positions)
        flags = np.zeros(lay.n_positions, dtype=bool)
        masses[pos] = kept.m[0][:, 0]
        if kept.eq[0] is not None:
            flags[pos] = kept.eq[0][:, 0]
        self._top = heap_pyramid(masses[None, :])
        self._top_eq = equal_pyramid(self._top, flags[None, :])
        self._kept = kept
        self.total = float(self._top[0][0, 0])
        if not self.total > 0:
            raise BrickError(f"the {pos.size} occupied bricks of the grid {lay.shape} hold "
                             "no mass: nothing to sample")
        self._top_thr = thresholds(self._top, lay.axes[:lay.level], np.zeros((self.k, 1)),
                                   np.ones((self.k, 1)))
        kept.set_thresholds(lay, *path_intervals(self._top_thr, lay.axes, self.k, lay.level,
                                                 pos))
        volume = self.box.voxel_volume
        self._denom = [self.total * (volume * float(np.prod(lay.sizes[L])))
                       for L in range(lay.depth + 1)]

    # ---------------------------------------------------------------------------- sampling
    def generate(self, u, order: int = 0):
        """Warp uniforms ``u`` (N, k) in [0, 1] onto the density: ``x`` (N, k) and ``pdf`` (N,),
        bit for bit ``ProbabilityTree.generate`` on the whole grid, for every ``order`` (1, 2:
        the B-spline reconstructions, ``smooth``; their pdfs read the bricks around the points:
        ``brick_density``)."""
        order = _smooth.check_order(order)
        return self._generate(checks.uniforms(u, self.k), True, order)

    def density(self, x, order: int = 0) -> np.ndarray:
        """(N,) the density at world points ``x`` (N, k), as ``ProbabilityTree.density``."""
        order = _smooth.check_order(order)
        return brick_density.density(self, checks.points(x, self.k), order)

    def sample(self, n: int, seed=None, pattern: str = "sobol", fixed=None,
               return_pdf: bool = False, exact: bool = True, order: int = 0):
        """``ProbabilityTree.sample`` for ``fixed=None`` and the patterns "random", "jitter" and
        "sobol", every ``order``: the same points (and pdfs) for the same seed."""
        order = _smooth.check_order(order)
        if pattern == "curve":
            raise BrickUnsupportedError('the "curve" pattern is not supported by a brick tree '
                                        'yet: use "sobol", "jitter" or "random"')
        if pattern not in _patterns.PATTERNS:
            raise PTreeError(f"unknown pattern {pattern!r}: it must be one of "
                             f"{_patterns.PATTERNS}")
        seed = _patterns.resolve_seed(seed)
        if fixed is None:
            u = _patterns.rows(pattern, n, self.k, seed).T
            x, pdf = self._generate(u, return_pdf, order)
        else:
            d = self.k - len(checks.fixed(fixed, self.box)[0])
            x, pdf = self.unify(_patterns.rows(pattern, n, max(d, 1), seed)[:d].T, fixed,
                                exact, order)
        return (x, pdf) if return_pdf else x

    def unify(self, u, fixed, exact: bool = True, order: int = 0):
        """``ProbabilityTree.unify``: the free axes sampled from the conditional density on the
        plane ``fixed`` (NaN for a free axis); ``(x, joint pdf)``, the dense tree's bits
        (``exact=False``, the paper's one-pass unify, is not supported yet)."""
        return brick_slice.unify(self, u, fixed, exact, _smooth.check_order(order))

    def slab(self, u, axis: int, lo: float, hi: float, order: int = 0):
        """``ProbabilityTree.slab``: ``(x, joint, total)`` in the slab lo <= x[axis] <= hi."""
        return brick_slice.slab(self, u, checks.slab_axis(axis, self.k), lo, hi,
                                _smooth.check_order(order))

    def marginal(self, fixed, order: int = 0) -> float:
        """``ProbabilityTree.marginal``: the density of the fixed coordinates."""
        return brick_slice.marginal(self, fixed, _smooth.check_order(order))

    def plane(self, fixed_idx: dict):
        """The plane tree {axis: voxel index} and its marginal (the last planes cached)."""
        return self._planes.get(fixed_idx)

    def _generate(self, u: np.ndarray, with_pdf: bool, order: int = 0):
        x, pdf = self._descend(u, with_pdf and not order)
        if order:
            _smooth.spread(self, x, range(self.k), order)
            pdf = brick_density.density(self, x, order) if with_pdf else None
        return x, pdf

    def _descend(self, u: np.ndarray, with_pdf: bool):
        t0 = time.perf_counter()
        self.stats = {"bricks_read": 0, "cache_hits": 0, "top_leaves": 0, "kept_leaves": 0,
                      "cell_leaves": 0}
        lay = self.layout
        n = u.shape[0]
        out = (np.empty((n, self.k)), np.empty(n) if with_pdf else None)
        rows = np.ascontiguousarray(u.T, dtype=np.float64)
        lo, hi = np.zeros((self.k, n)), np.ones((self.k, n))
        j, level = walk(self._top, self._top_eq, lay.axes[:lay.level], rows, lo, hi,
                        np.zeros(n, dtype=np.int64), check_bottom=lay.level < lay.depth,
                        thr=self._top_thr)
        at = np.flatnonzero(level >= 0)                      # leaves above the bricks
        self.stats["top_leaves"] = int(at.size)
        if at.size:
            self._leaves(at, level[at], j[at], self._top, 0, rows, lo, hi, out,
                         lay.corners(lay.level, j[at] << (lay.level - level[at])))
        sel = np.flatnonzero(level < 0)
        every = sel.size == n                       # the usual case: no copies then
        rank = np.searchsorted(self._kept.positions, j if every else j[sel])
        lo_s, hi_s = (lo, hi) if every else (_cols(lo, sel), _cols(hi, sel))
        j, level = walk(self._kept.m, self._kept.eq, lay.axes[lay.level:lay.stored],
                        rows if every else _cols(rows, sel), lo_s, hi_s, rank, first_check=1,
                        check_bottom=lay.stored < lay.depth, thr=self._kept.thr)
        if not every:
            lo[:, sel], hi[:, sel] = lo_s, hi_s
        at = np.flatnonzero(level >= 0)                      # leaves in the kept brick levels
        self.stats["kept_leaves"] = int(at.size)
        if at.size:
            lv, jl = level[at], j[at]
            bits = lay.stored - lay.level
            q = (jl & ((np.int64(1) << lv) - 1)) << (bits - lv)    # its first cell's, below
            corner = _cols(self._kept.origins, jl >> lv) + lay.cell_corners(q)
            self._leaves(sel[at], lv, jl, self._kept.m, lay.level, rows, lo, hi, out, corner)
        t1 = time.perf_counter()
        deep = np.flatnonzero(level < 0)
        self._cells(sel[deep], j[deep], rows, lo, hi, out)
        self.stats.update(kept_seconds=t1 - t0, brick_seconds=time.perf_counter() - t1)
        return out

    def _leaves(self, idx, lv, j, m, level0, rows, lo, hi, out, corner) -> None:
        """Samples ``idx`` stopped at leaves above the voxels (levels ``level0 + lv``, indices
        ``j`` into the pyramid ``m``, first voxels ``corner`` (k, n)): placed, and their pdfs."""
        x, pdf = out
        size = self.layout.sizes[level0 + lv].T
        x[idx] = place_leaves(self.box, _cols(rows, idx), _cols(lo, idx), _cols(hi, idx),
                              corner, size)
        if pdf is None:
            return
        for L in np.unique(lv):
            sub = np.flatnonzero(lv == L)
            pdf[idx[sub]] = m[int(L)].reshape(-1).take(j[sub]) / self._denom[level0 + int(L)]

    def _cells(self, idx, j, rows, lo, hi, out) -> None:
        """Samples ``idx`` at cells ``j`` of the kept bottom level (brick rank << bits | q):
        grouped by brick, the bricks read a batch at a time, each sample's cell rebuilt from
        its voxels and walked to its leaf."""
        lay = self.layout
        bits = lay.stored - lay.level
        order = np.argsort(j >> bits, kind="stable")
        idx, j = idx[order], j[order]
        rank = j >> bits
        ranks, starts = np.unique(rank, return_index=True)
        ends = np.append(starts[1:], rank.size)
        for s in range(0, ranks.size, self._batch):
            e = min(s + self._batch, ranks.size)
            part = slice(int(starts[s]), int(ends[e - 1]))
            stack = self._voxels(self._kept.positions[ranks[s:e]])
            for c in range(part.start, part.stop, _SAMPLES):       # bounded temporaries
                sub = slice(c, min(c + _SAMPLES, part.stop))
                slot = np.searchsorted(ranks[s:e], rank[sub])
                self._walk_cells(stack, slot, idx[sub], j[sub], rows, lo, hi, out)

    def _voxels(self, positions: np.ndarray) -> np.ndarray:
        """(n, brick voxels) of the bricks at ``positions``: cached, or read (and cached)."""
        return load(self.layout, self._read, self._cache, positions, self._kept.dtype,
                    self.stats)

    # long: the last levels of every sample of a batch, index arithmetic and placing in one place
    def _walk_cells(self, stack, slot, idx, j, rows, lo, hi, out) -> None:
        lay = self.layout
        x, pdf = out
        bits = lay.stored - lay.level
        below = lay.depth - lay.stored
        q = j & ((1 << bits) - 1)
        cell = lay.cell_corners(q)                                 # (k, n) in the brick
        flat = slot * stack.shape[1] + lay.strides @ cell
        v = stack.reshape(-1).take(flat[:, None] + lay.node_offsets[None, :])
        m = heap_pyramid(v)                                        # each sample's own cell
        if not np.array_equal(m[0].reshape(-1).astype(np.float64),
                              self._kept.m[bits].reshape(-1).take(j)):
            raise BrickError("a brick read differently in pass 2 than in pass 1 (did the "
                             "source change?): rebuild the tree")
        u_s, lo_s, hi_s = _cols(rows, idx), _cols(lo, idx), _cols(hi, idx)
        n = idx.size
        jj, level = walk(m, equal_pyramid(m), lay.axes[lay.stored:], u_s, lo_s, hi_s,
                         np.arange(n, dtype=np.int64), first_check=1)
        origin = _cols(self._kept.origins, j >> bits) + cell
        at = np.flatnonzero(level >= 0)
        vox = slice(None) if not at.size else np.flatnonzero(level < 0)   # no copies then
        jv = jj[vox]
        if jv.size:
            corner = origin[:, vox] + _cols(lay.small_corner, jv & ((1 << below) - 1))
            x[idx[vox]] = place_voxels(self.box, u_s[:, vox], lo_s[:, vox], hi_s[:, vox],
                                       corner)
            if pdf is not None:
                pdf[idx[vox]] = np.divide(m[below].reshape(-1).take(jv),
                                          self._denom[lay.depth], dtype=np.float64)
        self.stats["cell_leaves"] += int(at.size)
        if at.size:
            lv, jl = level[at], jj[at]
            q = (jl & ((np.int64(1) << lv) - 1)) << (below - lv)
            corner = _cols(origin, at) + _cols(lay.small_corner, q)
            lo_s, hi_s = lo_s[:, at], hi_s[:, at]
            sub_rows = u_s[:, at]
            x[idx[at]] = place_leaves(self.box, sub_rows, lo_s, hi_s, corner,
                                      lay.sizes[lay.stored + lv].T)
            if pdf is not None:
                for L in np.unique(lv):
                    s = np.flatnonzero(lv == L)
                    pdf[idx[at[s]]] = (m[int(L)].reshape(-1).take(jl[s])
                                       / self._denom[lay.stored + int(L)])

    # ------------------------------------------------ what brick_density, brick_slice read
    def top_levels(self):
        """The levels above the bricks: masses and "equal, with mass" flags (heap order)."""
        return self._top, self._top_eq

    def kept_levels(self):
        """The bricks' kept levels: masses and flags, (occupied bricks, 2^l) each."""
        return self._kept.m, self._kept.eq

    def brick_ranks(self, idx: np.ndarray) -> np.ndarray:
        """(n,) the rank (in ``occupied`` order) of the brick holding each voxel ``idx`` (k, n),
        -1 where that brick was not listed as occupied (all zero)."""
        lay = self.layout
        e = np.array(lay.extent, dtype=np.int64)[:, None]
        origin = idx // e * e
        p = np.zeros(idx.shape[1], dtype=np.int64)
        for i in range(lay.level):
            p = (p << 1) | ((origin[int(lay.axes[i])] // int(lay.half[i])) & 1)
        pos = self._kept.positions
        r = np.minimum(np.searchsorted(pos, p), max(pos.size - 1, 0))
        return np.where(pos.take(r) == p, r, -1) if pos.size else np.full(p.size, -1)

    def brick_voxels(self, ranks: np.ndarray) -> np.ndarray:
        """(n, brick voxels) the voxels of the occupied bricks ``ranks`` (cached or read)."""
        return self._voxels(self._kept.positions[ranks])

    def normaliser(self, level: int) -> float:
        """What a leaf's mass at ``level`` is divided by for its density (the dense build's)."""
        return self._denom[level]

    @property
    def batch_bricks(self) -> int:
        return self._batch

    @property
    def dtype(self):
        """The bricks' dtype (float32 or float64)."""
        return self._kept.dtype if self._kept.dtype is not None else np.dtype(np.float32)

    # --------------------------------------------------------------------------- the rest
    def read_box(self, j0, j1) -> np.ndarray:
        """The grid's values (as ``read_brick`` gives them) on the voxel box [j0, j1), from
        the bricks it meets (cached or read); zero in bricks not occupied."""
        return brick_density.read_box(self, j0, j1)

    def values(self):
        """The grid as an array-like read lazily: ``values()[slices]`` is ``read_box`` (what
        a caller that crops the importance, e.g. ``sampling.regions.crop_tree``, indexes)."""
        return brick_density.LazyGrid(self)

    def voxel_index(self, x) -> np.ndarray:
        """(N, k) integer voxel indices of world points ``x`` (N, k), clipped to the grid."""
        return self.box.voxel_index(checks.points(x, self.k))

    @property
    def nbytes(self) -> int:
        """Bytes held: the top levels, the bricks' kept levels, the cached voxels and planes."""
        top = sum(a.nbytes for a in self._top) + sum(a.nbytes for a in self._top_eq
                                                     if a is not None)
        return int(top + self._kept.nbytes + self._cache.nbytes + self._planes.nbytes)

    @property
    def cached_bytes(self) -> int:
        return self._cache.nbytes

    def clear_cache(self) -> None:
        self._cache.clear()

    def __repr__(self) -> str:
        return (f"BrickTree(shape={self.shape}, bricks of {self.layout.extent}: "
                f"{self.n_massive} with mass of {self.n_read} read, nbytes={self.nbytes})")


def _cols(a: np.ndarray, idx) -> np.ndarray:
    """Columns ``idx`` of a (k, n) array: ``np.take`` (fancy indexing is several times slower)."""
    return np.take(a, idx, axis=1)
