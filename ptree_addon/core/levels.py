"""``Levels``: the one record of a built tree, made by ``heap.HeapWriter`` (build, restrict).

The tree is stored as an implicit heap: node j of a level has children 2j and 2j + 1 on the next
level, so a descent needs no child pointers, only one threshold per node and level. Storing every
node of a deep tree that way would cost 2^depth thresholds, so the heap is *compact*: it is cut
into bands of levels. Band 0 (the top ``starts[1]`` levels) is dense: level L holds 2^(L+1)
entries, node j at index j (the root is 1). Each later band b begins at level ``starts[b]`` with
the band's *blocks*: the nodes of that level that are internal get ids 1..n_b (in heap order), and
level ``starts[b] + i`` holds (n_b + 1) * 2^i entries, the descendants of block c at
c * 2^i .. (c + 1) * 2^i - 1 (block 0 is never used; its first entry is the +inf sentinel).
Crossing into band b, ``remap[b]`` maps the index reached at the band's first level to its block
id; a node that is not internal there maps to -L, L the leaf it belongs to, and a negative index
then stays negative (it reads the sentinel, which sends it low, and ``remap`` passes it through).

A threshold of +inf marks a leaf and every node below it: u < inf, so a descent always goes low
under a leaf and ends, at the last level, on the leaf's first voxel. That end point tells which
leaf it was: a *voxel leaf* (a leaf at the last level: most leaves of an exact tree) is the voxel
itself, its density read from ``vox`` (the grid, not a copy: ``vox[flat] / vox_denom``, scaled by
2^``vox_scale``); any other leaf with mass has an entry in the leaf table (``leaf_level``,
``leaf_corner``, ``leaf_value``), reached through a negative index or through the last band's
final table (``fin_off``, ``fin_code``: only blocks holding such a leaf have one). Leaves without
mass share entry 1: uniforms never reach them, and a lookup needs only their 0 (a voxel of one
reads its 0 from the grid like any voxel). The end point in a block of the last band is decoded by
``blk_corner`` / ``blk_flat`` (the block's first voxel) plus ``low_corner`` / ``low_flat`` (the
offset of the path's last bits).

Thresholds are stored in the coordinate of the original uniform (see ``build``), so the interval
[lo, hi) of each axis at the leaf is two of the thresholds met on the way: the deepest one passed
upwards and the deepest one passed downwards on that axis. A descent keeps the thresholds it met
(its history) and reads them back from the rows ``history_rows`` gives per axis, leaf level and
the corner's index on that axis (``vox_rows``: tabulated for voxel leaves). The record is
immutable: arrays read-only.
"""
from __future__ import annotations

import numpy as np

INF = np.inf
_TABLE_MAX = 1 << 16      # longest axis whose voxel-level history rows are kept as a table


class Levels:
    """The heap of one tree and its schedule (``axes[L]``, ``half[L]``: axis split at level L and
    half the cell size there; ``sizes[L]``: the (k,) cell size in voxels at level L)."""

    __slots__ = ("axes", "half", "sizes", "thr", "starts", "remap", "blk_corner", "blk_flat",
                 "low_corner", "low_flat", "fin_off", "fin_code", "leaf_level", "leaf_corner",
                 "leaf_value", "vox", "vox_scale", "vox_denom", "vox_owned", "vox_strides",
                 "n_internal", "grid_exact", "shape", "split_levels", "split_levels_hi",
                 "splits_above", "vox_rows", "path_tables", "_legacy")
    _DERIVED = ("split_levels", "split_levels_hi", "splits_above", "vox_rows", "path_tables",
                "_legacy")

    def __init__(self, **fields):
        for name in self.__slots__:
            if name not in self._DERIVED:
                object.__setattr__(self, name, fields.pop(name))
        if fields:
            raise TypeError(f"unknown Levels fields {sorted(fields)}")
        object.__setattr__(self, "_legacy", None)
        depth = len(self.axes)
        lo, hi, above = [], [], []
        for a in range(len(self.shape)):
            levels = np.flatnonzero(self.axes == a).astype(np.int64)
            lo.append(np.concatenate([[depth], levels]).astype(np.int64))
            hi.append(np.concatenate([[depth + 1], levels]).astype(np.int64))
            above.append(np.searchsorted(levels, np.arange(depth + 1)).astype(np.int64))
        object.__setattr__(self, "split_levels", lo)
        object.__setattr__(self, "split_levels_hi", hi)
        object.__setattr__(self, "splits_above", above)
        # the voxel level's rows as tables, where an axis is short enough (one gather each)
        object.__setattr__(self, "vox_rows", [
            self.history_rows(a, np.arange(min(n, 1 << (lo[a].size - 1)), dtype=np.int64))
            if n <= _TABLE_MAX else None for a, n in enumerate(self.shape)])
        object.__setattr__(self, "path_tables", _path_tables(self))
        for name in self.__slots__:
            _freeze(getattr(self, name))

    def __setattr__(self, name, value):
        raise AttributeError("Levels is immutable")

    def __reduce__(self):                      # pickle and copy: rebuilt from its fields
        return _rebuild, ({name: getattr(self, name) for name in self.__slots__
                           if name not in self._DERIVED},)

    # ------------------------------------------------------------------------------ sizes
    @property
    def depth(self) -> int:
        """Levels of splits (the root alone is depth 0)."""
        return int(len(self.axes))

    @property
    def k(self) -> int:
        return int(self.sizes.shape[1])

    @property
    def last_height(self) -> int:
        """Levels of the last band (its blocks' end points carry that many path bits)."""
        return self.depth - int(self.starts[-1])

    @property
    def n_leaves(self) -> int:
        return self.n_internal + 1

    @property
    def n_nodes(self) -> int:
        return 2 * self.n_internal + 1

    @property
    def nbytes(self) -> int:
        """Bytes of the heap's own arrays (the grid counts only when the tree owns a copy)."""
        arrays = list(self.thr) + [r for r in self.remap if r is not None] + [
            self.blk_corner, self.blk_flat, self.low_corner, self.low_flat, self.fin_off,
            self.fin_code, self.leaf_level, self.leaf_corner, self.leaf_value]
        arrays += [t for pair in self.vox_rows if pair is not None for t in pair]
        total = sum(a.nbytes for a in arrays if a is not None)
        return int(total + (self.vox.nbytes if self.vox_owned else 0))

    def voxel_values(self, flat: np.ndarray, out=None) -> np.ndarray:
        """Densities of voxel leaves at flat voxel indices: the build's mass / (total * volume),
        computed from the grid the same way, so the same bits as a stored value."""
        return self.formula(self.vox, self.vox_scale, self.vox_denom, flat, out)

    @staticmethod
    def formula(vox, scale: int, denom: float, flat, out=None) -> np.ndarray:
        v = vox.take(flat, mode="wrap")       # flat indices are in the grid: no bounds check
        if scale:
            v = np.ldexp(v.astype(np.float64), scale)
        # in float64 whatever the grid's type, as the build divided its float64 masses
        return np.divide(v, denom, out=out, dtype=np.float64)

    # ------------------------------------------------------------ the breadth-first view
    def legacy(self):
        """The tree as breadth-first node arrays (threshold NaN at a leaf, child pointers to the
        lower child, a leaf to itself), made on first use: for tests that walk the nodes."""
        if self._legacy is None:
            object.__setattr__(self, "_legacy", _breadth_first(self))
        return self._legacy

    @property
    def threshold(self) -> np.ndarray:
        return self.legacy()[0]

    @property
    def child(self) -> np.ndarray:
        return self.legacy()[1]

    def level_index(self, level: int, j: np.ndarray) -> np.ndarray:
        """Heap indices at ``level`` of the children ``j`` (2 * parent + bit) of nodes one level
        up: ``j`` itself, except at a band start, where the band's remap applies."""
        b = int(np.searchsorted(self.starts, level, side="right")) - 1
        if b == 0 or level != self.starts[b]:
            return j
        height = int(self.starts[b]) - int(self.starts[b - 1])
        return self.remap[b].take(j, mode="clip") + np.minimum(j >> height, 0)

    def path_code(self, b: int, idx: np.ndarray) -> np.ndarray:
        """The path bits of band b for voxel indices ``idx`` (k, N): each level's bit is a bit of
        the index on its axis, and a band's bits of one axis are consecutive, so one table
        lookup per axis spreads them into place."""
        code = np.zeros(idx.shape[1], dtype=np.int64)
        for a, shift, mask, table in self.path_tables[b]:
            code += table.take((idx[a] >> shift) & mask)
        return code

    # ---------------------------------------------------------------- the history's rows
    def history_rows(self, a: int, v: np.ndarray, level=None):
        """The history rows (lo, hi) of axis ``a`` for leaves at ``level`` (None: the voxel
        level; else an array) whose corner's index on the axis is ``v``: the deepest level
        above the leaf splitting ``a`` where ``v`` went up (lo) and down (hi), or ``depth`` /
        ``depth + 1`` (the rows holding 0.0 and 1.0) when there is none.

        The i-th split of an axis with m splits tests bit m - 1 - i of the index, so among the
        d splits above the leaf, the deepest one passed upwards is the lowest set bit of the
        d-bit prefix t = v >> (m - d), and the deepest passed downwards the lowest zero bit."""
        split = self.split_levels[a]
        m = split.size - 1
        if level is None:
            d = np.int64(m)
        else:
            d = self.splits_above[a].take(level)
        t = v >> (m - d)
        lo = split.take(d - _ctz(t | (np.int64(1) << d)))
        hi = self.split_levels_hi[a].take(d - _ctz(t + 1))
        return lo, hi


def _rebuild(fields: dict) -> Levels:
    return Levels(**fields)


def _path_tables(lv: Levels) -> list:
    """Per band: (axis, shift, mask, table) with table[v] the band's path bits of an index whose
    bits shift .. shift + log2(mask + 1) - 1 on that axis are v."""
    out = []
    ends = list(lv.starts[1:]) + [lv.depth]
    for start, end in zip(lv.starts, ends):
        per_axis = []
        for a in range(lv.k):
            levels = [L for L in range(int(start), int(end)) if lv.axes[L] == a]
            if not levels:
                continue
            bits = [int(lv.half[L]).bit_length() - 1 for L in levels]   # descending
            shift, count = bits[-1], len(bits)
            v = np.arange(1 << count, dtype=np.int64)
            table = np.zeros(v.size, dtype=np.int64)
            for L, bit in zip(levels, bits):
                table |= ((v >> (bit - shift)) & 1) << (int(end) - 1 - L)
            per_axis.append((a, shift, (1 << count) - 1, table))
        out.append(per_axis)
    return out


def _ctz(x: np.ndarray) -> np.ndarray:
    """Count of trailing zero bits of positive int64 ``x`` (< 2^53): the exponent of its lowest
    set bit, read from that bit's float64 representation."""
    low = (x & -x).astype(np.float64)
    return (low.view(np.int64) >> 52) - 1023


def _freeze(a):
    if isinstance(a, np.ndarray):
        a.setflags(write=False)
    elif isinstance(a, (list, tuple)):
        for x in a:
            _freeze(x)


def _breadth_first(lv: Levels):
    """(threshold, child) of the breadth-first node layout, from the heap."""
    thresholds, children = [], []
    j = np.ones(1, dtype=np.int64)                      # heap indices of the current level
    first = 0
    for level in range(lv.depth + 1):
        n = j.size
        if level < lv.depth:
            t = lv.thr[level].take(j, mode="clip") if n else np.zeros(0)
            t = np.where(j >= 0, t, INF)
        else:
            t = np.full(n, INF)
        inner = np.isfinite(t)
        thr = np.where(inner, t, np.nan)
        child = np.arange(first, first + n, dtype=np.int64)
        child[inner] = first + n + 2 * np.arange(int(inner.sum()))
        thresholds.append(thr)
        children.append(child)
        first += n
        if level < lv.depth:
            ji = j[inner]
            nxt = np.stack([2 * ji, 2 * ji + 1], 1).ravel()
            j = lv.level_index(level + 1, nxt)
    return np.concatenate(thresholds), np.concatenate(children)
