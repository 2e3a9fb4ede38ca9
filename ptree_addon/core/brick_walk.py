"""The arithmetic of the brick tree (``bricks``): mass pyramids in heap order, the walk of samples
through them, and the placing at the leaves, each step the dense tree's own to the bit.

The dense build (``build``, ``heap``) stores, per internal node, ``T = split_thresholds(lo, hi,
m0, m1)`` with [lo, hi) the interval of the split axis's uniform that reaches the node and m0,
m1 the masses of its two children (pairwise sums of float64 voxels: ``adaptive.masses``). A node
is a leaf when it has no mass or when all its voxels are equal (and it lies wholly inside the
grid). The descent (``descend``) compares u >= T level by level and at the leaf reads back, per
axis, the deepest threshold passed upwards (lo, else 0.0) and downwards (hi, else 1.0).

Here nothing is stored per node but the masses: a sample's [lo, hi) is exactly the interval of
the node it is at (``_interval`` in ``heap`` hands the same values down), so each threshold on
a sample's path is recomputed from its own interval and the two children's masses, by the same
``split_thresholds``: the same float64 operations on the same operands, so the same bits, and
a subtree costs only its masses (a whole-array pass) plus the samples' paths.

"All voxels equal, with mass" is a pyramid of flags (``equal_pyramid``): a node is one when its
two children are and their masses are equal (a voxel pair: equal and positive). Positive values
lie inside the grid (the padding is zero), so "wholly inside" needs no flag of its own.
"""
from __future__ import annotations

import numpy as np

from .heap import split_thresholds
from .patterns import ONE_MINUS_EPSILON


def heap_pyramid(v: np.ndarray) -> list:
    """Masses per level of a forest of complete binary trees: ``v`` (nb, 2^H) is the bottom level
    of nb trees in heap order (node i's children at 2i, 2i + 1); level l is (nb, 2^l) float64,
    the pairwise sums of level l + 1 (the bottom is kept as given)."""
    H = int(v.shape[1]).bit_length() - 1
    m = [None] * (H + 1)
    m[H] = v
    for level in range(H - 1, -1, -1):
        below = m[level + 1]
        m[level] = np.add(below[:, 0::2], below[:, 1::2], dtype=np.float64)
    return m


def equal_pyramid(m: list, bottom=None) -> list:
    """Per level: which nodes have mass and all voxels equal (None: none of that level, nor of
    any level above). ``bottom``: the flags of the bottom level (None: the bottom are voxels,
    which are leaves anyway; their pairs are equal when equal and positive)."""
    H = len(m) - 1
    eq = [None] * (H + 1)
    eq[H] = bottom
    cur = (m[H] > 0) if bottom is None else bottom
    for level in range(H - 1, -1, -1):
        below = m[level + 1]
        same = below[:, 0::2] == below[:, 1::2]
        same &= cur[:, 0::2]
        same &= cur[:, 1::2]
        if not same.any():
            break
        eq[level] = cur = same
    return eq


def thresholds(m: list, axes, lo: np.ndarray, hi: np.ndarray) -> list:
    """The thresholds of every internal node of the forest ``m`` (as ``heap_pyramid`` makes
    it): level l (nb, 2^l) for l < H. ``lo``, ``hi``: (k, nb) the interval of each axis's
    uniform at the trees' roots. The intervals are handed down as ``heap`` does (a node's lower
    and upper halves get [lo, T) and [T, hi) on its split axis, a run of descendants each)."""
    H = len(m) - 1
    nb = m[0].shape[0]
    state = {}                               # axis -> (level, lo, hi, T) of its last split
    out = []
    for level in range(H):
        a = int(axes[level])
        if a in state:
            l0, lo0, hi0, t0 = state[a]
            run = 1 << (level - l0 - 1)
            lo_a = np.repeat(np.stack([lo0, t0], 2).reshape(nb, -1), run, axis=1)
            hi_a = np.repeat(np.stack([t0, hi0], 2).reshape(nb, -1), run, axis=1)
        else:
            lo_a = np.broadcast_to(lo[a][:, None], (nb, 1 << level))
            hi_a = np.broadcast_to(hi[a][:, None], (nb, 1 << level))
        below = m[level + 1]
        with np.errstate(invalid="ignore"):
            t = split_thresholds(lo_a, hi_a, below[:, 0::2], below[:, 1::2])
        state[a] = (level, lo_a, hi_a, t)
        out.append(t)
    return out


def path_intervals(thr: list, axes, k: int, level: int, p: np.ndarray):
    """(lo, hi), each (k, n): the intervals of the axes' uniforms at the nodes ``p`` of
    ``level``, from the thresholds ``thr`` of the levels above (one tree, heap order)."""
    lo, hi = np.zeros((k, p.size)), np.ones((k, p.size))
    for L in range(level):
        a = int(axes[L])
        t = thr[L].reshape(-1).take(p >> (level - L))
        up = ((p >> (level - 1 - L)) & 1).astype(bool)
        np.copyto(lo[a], t, where=up)
        np.copyto(hi[a], t, where=~up)
    return lo, hi


_CHUNK = 1 << 15          # samples walked at a time: their rows stay in cache (as descend's)


def walk(m: list, eq: list, axes, u: np.ndarray, lo: np.ndarray, hi: np.ndarray,
         j: np.ndarray, first_check: int = 0, check_bottom: bool = False, thr=None):
    """Descend samples through the pyramid ``m`` (levels 0..H, as ``heap_pyramid`` makes them,
    each flattened: a node's children are at 2i, 2i + 1 of the next level).

    ``axes[l]``: the axis split at level l; ``u``: (k, S) uniforms; ``lo``, ``hi``: (k, S) the
    interval of each axis's uniform at the samples' nodes, moved down in place; ``j``: (S,) the
    node index at level 0; ``thr``: the nodes' thresholds (``thresholds``), or None to compute
    each on the path from the sample's interval and the two children's masses (the same bits).
    A node is tested for "a leaf with mass" (``eq``) at levels ``first_check`` .. H - 1, and at
    H when ``check_bottom``. Returns ``(j, level)``: each sample's node index at its leaf's
    level and that level, or at the bottom and -1 for a sample that met no leaf above it.
    """
    S = j.size
    level = np.full(S, -1, dtype=np.int64)
    out = np.empty(S, dtype=np.int64)
    for s in range(0, S, _CHUNK):
        e = min(S, s + _CHUNK)
        _walk_chunk(m, eq, axes, u[:, s:e], lo[:, s:e], hi[:, s:e], j[s:e], first_check,
                    check_bottom, thr, out[s:e], level[s:e])
    return out, level


# long: one loop over the levels with its in-place masked updates; split, it would pass them all
def _walk_chunk(m, eq, axes, u, lo, hi, j, first_check, check_bottom, thr, out, level):
    H = len(m) - 1
    n = j.size
    ja = np.array(j, dtype=np.int64)
    t = np.empty(n)
    up = np.empty(n, dtype=bool)
    down = np.empty(n, dtype=bool)
    done = None                                   # samples stopped at a leaf (None: none yet)
    for lv in range(H + 1):
        if eq[lv] is not None and (first_check <= lv < H or (lv == H and check_bottom)):
            hit = eq[lv].reshape(-1).take(ja)
            if done is not None:
                hit &= ~done
            if hit.any():
                level[hit] = lv
                out[hit] = ja[hit]
                done = hit if done is None else done | hit
        if lv == H:
            break
        a = axes[lv]
        if thr is not None:
            thr[lv].reshape(-1).take(ja, out=t)
        else:
            below = m[lv + 1].reshape(-1)
            c = ja + ja
            t = split_thresholds(lo[a], hi[a], below.take(c).astype(np.float64, copy=False),
                                 below.take(c + 1).astype(np.float64, copy=False))
        np.greater_equal(u[a], t, out=up)
        np.invert(up, out=down)
        if done is not None:
            up &= ~done
            down &= ~done
        np.copyto(lo[a], t, where=up)
        np.copyto(hi[a], t, where=down)
        ja += ja
        ja += up
    rest = level < 0
    out[rest] = ja[rest]


def place_voxels(box, u, lo, hi, corner) -> np.ndarray:
    """(S, k) positions of samples in voxel leaves (``corner`` (k, S) their voxels): ``descend``'s
    ``_place``, operation for operation (y = (u - lo) / (hi - lo); (corner + y) * width + low;
    near the voxel's end y <= 1 - eps and x clipped below the next voxel)."""
    k, S = u.shape
    x = np.empty((S, k))
    for a in range(k):
        d = hi[a] - lo[a]
        y = u[a] - lo[a]
        y /= d
        near = y > box.near_end(a)
        xa = corner[a] + y
        xa *= box.width[a]
        xa += box.bounds[a, 0]
        x[:, a] = xa
        if near.any():
            rows = np.flatnonzero(near)
            yr = np.minimum(y[rows], ONE_MINUS_EPSILON)
            xr = (corner[a, rows] + yr) * box.width[a] + box.bounds[a, 0]
            x[rows, a] = np.minimum(xr, box.voxel_below_end(a, corner[a, rows]))
    return x


def place_leaves(box, u, lo, hi, corner, size) -> np.ndarray:
    """(S, k) positions of samples in leaves above the voxels (``corner``, ``size``: (k, S) their
    first voxel and width in voxels): ``descend``'s ``_large_leaves`` (``_inside`` then
    ``box.place``)."""
    k, S = u.shape
    x = np.empty((S, k))
    for a in range(k):
        width = hi[a] - lo[a]
        y = u[a] - lo[a]
        y /= width
        np.minimum(y, ONE_MINUS_EPSILON, out=y)
        x[:, a] = box.place(a, corner[a], y, size[a])
    return x


def node_corners(axes, half, k: int, level: int, j: np.ndarray) -> np.ndarray:
    """(k, n) first voxels of the nodes ``j`` of ``level`` (positions in heap order from the
    root): bit i of the path moves the corner on ``axes[i]`` by ``half[i]``."""
    out = np.zeros((k, j.size), dtype=np.int64)
    for i in range(level):
        bit = (j >> (level - 1 - i)) & 1
        out[int(axes[i])] += bit * int(half[i])
    return out
