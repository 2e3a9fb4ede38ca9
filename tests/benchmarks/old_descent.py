"""The descent and build as they were before the compact heap (commit 7d23012, core/levels.py,
build.py, descend.py and VoxelBox.positions, unchanged but for imports), kept here only so that
``bench_speed.py`` can time the old and the new side by side in one process. Not product code.

    tree = OldTree.from_grid(values)          # tolerance 0 and > 0 as before
    x, pdf = tree.generate(u)                 # order 0 only
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptree_addon.core.errors import PTreeError
from ptree_addon.core.patterns import ONE_MINUS_EPSILON
from ptree_addon.core.voxel_box import VoxelBox


# ----------------------------------------------------------------- levels.py
@dataclass(frozen=True, slots=True, eq=False)
class Levels:
    """Flat node arrays and the per-level schedule of a tree.

    ``axes[L]`` and ``half[L]`` are the axis split at level L and half the cell size there
    (voxels); ``sizes[L]`` the (k,) cell size at level L; ``offsets[L]`` the first node of level L
    (``offsets[-1]`` the node count). ``half`` defaults to what ``axes`` and ``sizes`` imply.
    """

    threshold: np.ndarray
    child: np.ndarray
    value: np.ndarray
    offsets: np.ndarray
    axes: np.ndarray
    sizes: np.ndarray
    half: np.ndarray | None = None

    def __post_init__(self):
        axes = np.asarray(self.axes, dtype=np.intp)
        half = self.half
        if half is None:
            half = self.sizes[np.arange(len(axes)) + 1, axes] if len(axes) else np.zeros(0)
        object.__setattr__(self, "axes", axes)
        object.__setattr__(self, "half", np.asarray(half, dtype=np.int64))
        for name in self.__dataclass_fields__:
            getattr(self, name).setflags(write=False)

    @property
    def depth(self) -> int:
        """Levels of splits (the root alone is depth 0)."""
        return int(len(self.axes))

    @property
    def nbytes(self) -> int:
        return int(self.threshold.nbytes + self.child.nbytes + self.value.nbytes
                   + self.offsets.nbytes + self.sizes.nbytes)

    def level_of(self, node) -> np.ndarray:
        """The level of each node index in ``node``."""
        return np.searchsorted(self.offsets, node, side="right") - 1


# ------------------------------------------------------------------ build.py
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


def _pair_sum(m: np.ndarray, axis: int) -> np.ndarray:
    """Sum neighbouring pairs (2j, 2j+1) along ``axis``; an odd last cell pairs with padding."""
    n = m.shape[axis]
    lo = [slice(None)] * m.ndim
    hi = [slice(None)] * m.ndim
    lo[axis] = slice(0, n, 2)
    hi[axis] = slice(1, n, 2)
    out = np.array(m[tuple(lo)], dtype=np.float64)        # copy, ceil(n/2) cells
    dst = [slice(None)] * m.ndim
    dst[axis] = slice(0, n // 2)
    out[tuple(dst)] += m[tuple(hi)]
    return out


def _pair_views(m: np.ndarray, axis: int):
    """The even and odd cells along ``axis`` (the odd view is one shorter when n is odd)."""
    n = m.shape[axis]
    lo = [slice(None)] * m.ndim
    hi = [slice(None)] * m.ndim
    lo[axis] = slice(0, n - (n % 2), 2)
    hi[axis] = slice(1, n, 2)
    return m[tuple(lo)], m[tuple(hi)]


def split_thresholds(lo, hi, m0, m1) -> np.ndarray:
    """Thresholds T = lo + (hi - lo) * m0 / (m0 + m1) in the uniform's own coordinate.

    Exact endpoints where a half is empty, so a zero-mass half is never reached; a node with no
    mass at all (possible on a slice plane) gets T = lo and is never reached either.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        t = lo + (hi - lo) * (m0 / (m0 + m1))
    t = np.where(m1 == 0, hi, np.where(m0 == 0, lo, np.clip(t, lo, hi)))
    return np.where((m0 + m1) > 0, t, lo)


def _full_mask(res: tuple[int, ...], size: np.ndarray, shape: tuple[int, ...]) -> np.ndarray | None:
    """Boolean grid at resolution ``res``: True where the cell lies wholly inside the grid."""
    partial = [(int(r) * int(s)) > int(n) for r, s, n in zip(res, size, shape)]
    if not any(partial):
        return None
    mask = np.ones(res, dtype=bool)
    for a, p in enumerate(partial):
        if p:
            idx = [slice(None)] * len(res)
            idx[a] = slice(res[a] - 1, res[a])
            mask[tuple(idx)] = False
    return mask


def build(grid: np.ndarray, voxel_volume: float, tolerance: float) -> tuple[Levels, float]:
    """Build the tree for a validated, non-negative, finite grid with positive total mass.

    ``voxel_volume`` is the world volume of one voxel, so leaf values are densities that integrate
    to one over the box. Returns the tree's ``Levels`` and its exact relative L1 error.
    """
    axes, sizes = split_schedule(grid.shape)
    # Exact power-of-two rescale into the middle of the float64 range, so sums neither overflow
    # (1e308 + 1e308) nor lose bits among denormals. Multiplying by 2**e is exact.
    peak = float(grid.max())
    e = -int(np.frexp(peak)[1])
    work = grid
    if e > 500 or e < -500:
        work = np.ldexp(grid.astype(np.float64), e)      # exact, no overflowing 2**e
    levels, collapse = _bottom_up(work, axes, sizes, tolerance)
    total = float(levels[0].reshape(-1)[0])
    if not total > 0:
        raise PTreeError("the grid has no positive mass after scaling (all values underflow)")
    del work
    arrays, offsets, error_sum = _top_down(levels, collapse, axes, sizes, voxel_volume, total,
                                           tolerance)
    threshold, child, value = arrays
    return Levels(threshold=threshold, child=child, value=value,
                  offsets=np.array(offsets, dtype=np.int64), axes=axes, sizes=sizes), \
        error_sum / total


def _bottom_up(work: np.ndarray, axes, sizes, tolerance: float):
    """Masses per level (levels[L] at resolution ceil(n / sizes[L]); levels[depth] is the grid)
    and the "collapsible" flags per level: only the boolean is kept, the float bound B (or, with
    eps = 0, "all voxels below are equal") lives for one level."""
    shape = work.shape
    depth = len(axes)
    total_mass = float(np.sum(work, dtype=np.float64))
    n_voxels = float(work.size)
    levels: list[np.ndarray] = [None] * (depth + 1)
    levels[depth] = work
    collapse: list[np.ndarray | None] = [None] * (depth + 1)
    below = None                           # at level L + 1 (None: the voxel level)
    for level in range(depth - 1, -1, -1):
        a = int(axes[level])
        child_level = levels[level + 1]
        levels[level] = _pair_sum(child_level, a)
        res = levels[level].shape
        full = _full_mask(res, sizes[level], shape)
        m0, m1 = _pair_views(child_level, a)
        # Even and odd views hold n // 2 pairs; a last cell whose odd child is padding is never
        # full, so only the first n // 2 cells of the level get a bound.
        sl = [slice(None)] * work.ndim
        sl[a] = slice(0, m1.shape[a])
        sl = tuple(sl)
        if tolerance > 0:
            below = _error_bound(m0, m1, below, a, res, sl, full)
            share = total_mass * (float(np.prod(sizes[level])) / n_voxels)
            collapse[level] = below <= (0.5 * tolerance) * (levels[level] + share)
        else:
            below = _all_equal(m0, m1, below, a, res, sl, full)
            collapse[level] = below
    return levels, collapse


def _error_bound(m0, m1, bound_next, a: int, res, sl, full) -> np.ndarray:
    """B = B0 + B1 + |M0 - M1| per cell of the level (inf where the cell is not full)."""
    bound = np.full(res, np.inf)
    diff = np.abs(np.subtract(m0, m1, dtype=np.float64))
    if bound_next is not None:
        b0, b1 = _pair_views(bound_next, a)
        diff += b0
        diff += b1
    bound[sl] = diff
    if full is not None:
        bound[~full] = np.inf
    return bound


def _all_equal(m0, m1, exact_next, a: int, res, sl, full) -> np.ndarray:
    """Per full cell of the level: are all the voxels below it equal."""
    exact = np.zeros(res, dtype=bool)
    same = m0 == m1
    if exact_next is not None:
        e0, e1 = _pair_views(exact_next, a)
        same &= e0
        same &= e1
    exact[sl] = same
    if full is not None:
        exact &= full
    return exact


# ~60 lines: one loop whose state (cells, uniform intervals) passes from level to level
def _top_down(levels, collapse, axes, sizes, voxel_volume: float, total: float,
              tolerance: float):
    """Emit the nodes of each level breadth first; returns the (threshold, child, value) arrays,
    the level offsets and the adaptive leaves' L1 error (scaled units). ``cells`` are flat indices
    into the level's grid; ``lo_u``/``hi_u`` the interval of each axis's original uniform reaching
    them, for the internal nodes of the level only, in order. Frees ``levels`` as it goes."""
    depth = len(axes)
    grid = levels[depth]
    k = grid.ndim
    thresholds, childs, values = [], [], []
    offsets = [0]
    cells = np.zeros(1, dtype=np.int64)
    valid = np.ones(1, dtype=bool)          # False for cells that lie wholly in the padding
    # Every internal node has positive mass, so there are at most 2 * (2 n_voxels) + 1 nodes.
    index_dtype = np.int32 if 4 * grid.size + 1 < 2**31 else np.int64
    lo_u = np.zeros((k, 1))
    hi_u = np.ones((k, 1))
    n_before = 0
    error_sum = 0.0
    for level in range(depth + 1):
        res = levels[level].shape
        flat_mass = levels[level].reshape(-1)
        safe = np.where(valid, cells, 0)
        mass = np.where(valid, flat_mass[safe], 0.0).astype(np.float64)
        cell_volume = voxel_volume * float(np.prod(sizes[level]))
        if level == depth:
            internal = np.zeros(cells.size, dtype=bool)
        else:
            coll = collapse[level].reshape(-1)[safe]
            internal = valid & (mass > 0) & ~coll
        n = cells.size
        thr = np.full(n, np.nan)
        chi = np.arange(n_before, n_before + n, dtype=index_dtype)
        if level < depth and internal.any():
            t, first_child, below = _split_level(levels, collapse, level, int(axes[level]),
                                                 cells[internal], lo_u, hi_u, n_before + n)
            thr[internal] = t
            chi[internal] = first_child
        else:
            below = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), np.zeros((k, 0)),
                     np.zeros((k, 0)))
        if tolerance > 0 and level < depth:
            # Exact L1 error of the adaptive leaves (collapsed cells with mass).
            adaptive = valid & (mass > 0) & ~internal
            if adaptive.any():
                error_sum += _leaf_l1_error(grid, cells[adaptive], res, sizes[level],
                                            mass[adaptive])
        thresholds.append(thr)
        childs.append(chi)
        values.append(mass / (total * cell_volume))
        n_before += n
        offsets.append(n_before)
        levels[level] = None                 # no longer needed: free it as we go
        cells, valid, lo_u, hi_u = below
    del grid
    # One array at a time, dropping its per-level pieces, so the copy never doubles the tree.
    arrays = []
    for pieces in (thresholds, childs, values):
        arrays.append(np.concatenate(pieces))
        pieces.clear()
    return arrays, offsets, error_sum


def _split_level(levels, collapse, level: int, a: int, icells, lo_u, hi_u, first: int):
    """The internal cells ``icells`` of a level, split on axis a: their thresholds, their first
    children's node indices (from ``first``) and the next level's (cells, valid, lo_u, hi_u)."""
    depth = len(levels) - 1
    k = lo_u.shape[0]
    res = levels[level].shape
    child_res = levels[level + 1].shape
    n_internal = icells.size
    multi = np.array(np.unravel_index(icells, res))
    multi[a] *= 2
    c0 = np.ravel_multi_index(tuple(multi), child_res)
    has_c1 = multi[a] + 1 < child_res[a]
    stride = int(np.prod(child_res[a + 1:], dtype=np.int64))
    c1 = np.where(has_c1, c0 + stride, 0)
    child_flat = levels[level + 1].reshape(-1)
    mm0 = child_flat[c0].astype(np.float64)
    mm1 = np.where(has_c1, child_flat[c1], 0.0).astype(np.float64)
    t = split_thresholds(lo_u[a], hi_u[a], mm0, mm1)
    first_child = first + 2 * np.arange(n_internal, dtype=np.int64)
    # Children, interleaved (lower, upper) per parent.
    new_cells = np.empty(2 * n_internal, dtype=np.int64)
    new_cells[0::2] = c0
    new_cells[1::2] = c1
    new_valid = np.ones(2 * n_internal, dtype=bool)
    new_valid[1::2] = has_c1
    # Uniform intervals only for children that will be internal themselves: the deepest
    # (and largest) levels are mostly leaves, which need none.
    if level + 1 < depth:
        coll1 = collapse[level + 1].reshape(-1)
        child_mass = np.empty(2 * n_internal)
        child_mass[0::2] = mm0
        child_mass[1::2] = mm1
        grows = new_valid & (child_mass > 0)
        grows[grows] = ~coll1[new_cells[grows]]
        pick = np.flatnonzero(grows)
        parent = pick >> 1
        upper = (pick & 1).astype(bool)
        new_lo = lo_u[:, parent]
        new_hi = hi_u[:, parent]
        new_hi[a, ~upper] = t[parent[~upper]]
        new_lo[a, upper] = t[parent[upper]]
    else:
        new_lo = np.zeros((k, 0))
        new_hi = np.zeros((k, 0))
    return t, first_child, (new_cells, new_valid, new_lo, new_hi)


def _leaf_l1_error(grid, cells, res, size, masses, chunk_voxels=1 << 22) -> float:
    """sum over the given full cells of sum |f - mean| over their voxels (in scaled units)."""
    k = grid.ndim
    size = [int(s) for s in size]
    multi = np.array(np.unravel_index(cells, res))
    mean = masses / float(np.prod(size))
    per_cell = int(np.prod(size))
    step = max(1, chunk_voxels // per_cell)
    offs = np.stack(np.meshgrid(*[np.arange(s) for s in size], indexing="ij"), 0).reshape(k, -1)
    total = 0.0
    for start in range(0, cells.size, step):
        sub = multi[:, start:start + step]
        idx = tuple(sub[a][:, None] * size[a] + offs[a][None, :] for a in range(k))
        block = grid[idx].astype(np.float64)
        total += float(np.abs(block - mean[start:start + step, None]).sum())
    return total


# ---------------------------------------------------------------- descend.py
_CHUNK = 1 << 16          # samples per pass: keeps the per-sample arrays in cache


def descend(lv: Levels, u: np.ndarray, forced: dict | None = None):
    """Descend with uniforms ``u`` (k, N) in [0, 1). ``forced[a]``: voxel index per sample (or a
    scalar) deciding axis ``a`` by position. Returns (leaf node, cell corner (k, N) in voxels,
    in-leaf position y (k, N) in [0, 1))."""
    k, n = u.shape
    node = np.empty(n, dtype=np.int64)
    corner = np.empty((k, n), dtype=np.int64)
    y = np.empty((k, n))
    for s in range(0, n, _CHUNK):
        e = min(n, s + _CHUNK)
        sub_forced = None
        if forced:
            sub_forced = {a: (j if np.ndim(j) == 0 else j[s:e]) for a, j in forced.items()}
        node[s:e], corner[:, s:e], y[:, s:e] = _descend_chunk(lv, u[:, s:e], sub_forced)
    return node, corner, y


def _descend_chunk(lv: Levels, u: np.ndarray, forced):
    k, n = u.shape
    threshold, child = lv.threshold, lv.child
    node = np.zeros(n, dtype=np.intp)
    lo_u = np.zeros((k, n))
    hi_u = np.ones((k, n))
    corner = np.zeros((k, n), dtype=np.int64)
    up = np.empty(n, dtype=bool)
    lower = np.empty(n, dtype=bool)
    for level in range(len(lv.axes)):
        a = int(lv.axes[level])
        h = int(lv.half[level])
        t = threshold[node]
        if forced is not None and a in forced:
            j = forced[a]
            ua = np.where((j & h) != 0, np.inf, -np.inf) if np.ndim(j) else \
                (np.inf if int(j) & h else -np.inf)
        else:
            ua = u[a]
        np.greater_equal(ua, t, out=up)
        np.less(ua, t, out=lower)
        np.copyto(lo_u[a], t, where=up)
        np.copyto(hi_u[a], t, where=lower)
        np.add(corner[a], h, out=corner[a], where=up)
        node = child[node]
        node += up
    width = hi_u - lo_u
    with np.errstate(invalid="ignore", divide="ignore"):
        y = (u - lo_u) / width
    # Guards: y in [0, 1) even where rounding says 1.0 (pbrt's OneMinusEpsilon clamp).
    np.clip(y, 0.0, ONE_MINUS_EPSILON, out=y)
    y[~np.isfinite(y)] = 0.5            # forced axes (and unused rows): overwritten by callers
    return node, corner, y



# ------------------------------------------------------ VoxelBox.positions
def positions(self, lv, node, corner, y, axes) -> np.ndarray:
    """(N, k) world positions, on ``axes`` only, of a descent's result: leaf ``node``, cell
    ``corner`` (k, N) in voxels and in-leaf coordinates ``y`` (k, N) in [0, 1). Each lands in
    the leaf's voxel to the bit (clipped to its boundaries); the other columns are unset."""
    level = lv.level_of(node)
    x = np.empty((node.size, self.k))
    for a in axes:
        size = lv.sizes[level, a]
        xi = corner[a] + y[a] * size
        target = np.clip(np.floor(xi).astype(np.int64), corner[a], corner[a] + size - 1)
        target = np.minimum(target, self.n[a] - 1)
        xa = self.bounds[a, 0] + xi * self.width[a]
        lo = self.boundary(a, target)
        hi = np.nextafter(self.boundary(a, target + 1), -np.inf)
        x[:, a] = np.clip(xa, lo, hi)
    return x


class OldTree:
    """The old tree: breadth-first node arrays with child pointers, the masked descent."""

    @classmethod
    def from_grid(cls, values, bounds=None, tolerance: float = 0.0) -> "OldTree":
        grid = np.asarray(values)
        self = cls()
        self.box = VoxelBox.from_bounds(bounds, grid.shape)
        self.levels, self.error = build(grid, self.box.voxel_volume, tolerance)
        self.k = grid.ndim
        return self

    @property
    def n_leaves(self) -> int:
        return int(np.isnan(self.levels.threshold).sum())

    @property
    def nbytes(self) -> int:
        return self.levels.nbytes

    def generate(self, u):
        u = np.minimum(np.asarray(u, dtype=np.float64), ONE_MINUS_EPSILON)
        node, corner, y = descend(self.levels, np.ascontiguousarray(u[:, :self.k].T))
        x = positions(self.box, self.levels, node, corner, y, range(self.k))
        return x, self.levels.value[node].copy()
