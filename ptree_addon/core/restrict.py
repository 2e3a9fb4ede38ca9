"""Plane restriction: the tree of the conditional density on a plane of fixed voxel indices.

``unify`` with ``exact=True`` descends a tree restricted to the fixed plane, whose masses are
recomputed on the plane: it samples the true conditional of the tree's density (the paper's
one-pass Figure 5 uses the whole node's p0 instead, exact only where every node is separable).
Splits of fixed axes become pass-throughs (the child containing the plane); the restricted tree
keeps only the free splits. A leaf's mass on the plane is its joint density times its extent on
the free axes; internal masses are sums, and thresholds are rebuilt from them as in ``build``.
The descent is then the ordinary one, over free axes only. ``PlaneCache`` keeps the restricted
trees of the planes used last, one per plane (voxel layer).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .build import split_thresholds
from .levels import Levels

PLANES_KEPT = 32      # restricted trees kept per tree (one per plane, i.e. per voxel layer)


def restrict(lv: Levels, fixed_idx: dict, width: np.ndarray):
    """The tree ``lv`` restricted to the plane {axis: voxel index} ``fixed_idx``, and the plane's
    marginal density. ``width``: the (k,) voxel widths (for the free extents of the leaves)."""
    k = lv.sizes.shape[1]
    free = [a for a in range(k) if a not in fixed_idx]
    r_nodes, r_axes, r_half, r_sizes = _plane_nodes(lv, fixed_idx)
    R = len(r_axes)
    inner = [~np.isnan(lv.threshold[m]) for m in r_nodes]
    inner[R] = np.zeros(r_nodes[R].size, dtype=bool)
    masses = _plane_masses(lv.value, r_nodes, r_sizes, inner, free, width)
    threshold, child, offsets = _plane_thresholds(r_nodes, r_axes, inner, masses, k)
    restricted = Levels(
        threshold=threshold,
        child=child,
        value=lv.value[np.concatenate(r_nodes)],
        offsets=offsets,
        axes=np.array(r_axes, dtype=np.intp),
        sizes=np.array(r_sizes, dtype=np.int64).reshape(R + 1, k),
        half=np.array(r_half, dtype=np.int64),
    )
    return restricted, float(masses[0][0])


def _plane_nodes(lv: Levels, fixed_idx: dict):
    """Per free level: the nodes meeting the plane (breadth first), its axis, half and sizes; the
    last entry of the nodes and sizes is the level below the last free split."""
    T, child = lv.threshold, lv.child
    cur = np.zeros(1, dtype=np.int64)
    r_nodes, r_axes, r_half, r_sizes = [], [], [], []
    for level in range(lv.depth):
        a = int(lv.axes[level])
        h = int(lv.half[level])
        inner = ~np.isnan(T[cur])
        if a in fixed_idx:
            bit = 1 if fixed_idx[a] & h else 0
            cur = cur.copy()
            cur[inner] = child[cur[inner]] + bit
            continue
        r_nodes.append(cur)
        r_axes.append(a)
        r_half.append(h)
        r_sizes.append(lv.sizes[level])
        ci = child[cur[inner]].astype(np.int64)
        nxt = np.empty(2 * ci.size, dtype=np.int64)
        nxt[0::2] = ci
        nxt[1::2] = ci + 1
        cur = nxt
    r_nodes.append(cur)
    r_sizes.append(lv.sizes[lv.depth])
    return r_nodes, r_axes, r_half, r_sizes


def _plane_masses(value, r_nodes, r_sizes, inner, free, width):
    """Bottom-up masses on the plane, per restricted level."""
    R = len(r_nodes) - 1
    masses = [None] * (R + 1)
    for r in range(R, -1, -1):
        m = r_nodes[r]
        extent = float(np.prod([r_sizes[r][a] * width[a] for a in free]))
        mass = value[m] * extent
        if r < R and inner[r].any():
            below = masses[r + 1]
            mass[inner[r]] = below[0::2] + below[1::2]
        masses[r] = mass
    return masses


def _plane_thresholds(r_nodes, r_axes, inner, masses, k: int):
    """Top-down thresholds and child pointers of the restricted tree, and its level offsets."""
    R = len(r_axes)
    thr_levels, child_levels = [], []
    offsets = [0]
    lo_u = np.zeros((k, 1))
    hi_u = np.ones((k, 1))
    start = 0
    for r in range(R + 1):
        n = r_nodes[r].size
        thr = np.full(n, np.nan)
        chi = start + np.arange(n, dtype=np.int64)
        if r < R and inner[r].any():
            a = r_axes[r]
            idx = np.flatnonzero(inner[r])
            m0 = masses[r + 1][0::2]
            m1 = masses[r + 1][1::2]
            lo, hi = lo_u[a, idx], hi_u[a, idx]
            t = split_thresholds(lo, hi, m0, m1)
            thr[idx] = t
            chi[idx] = start + n + 2 * np.arange(idx.size)
            new_lo = np.repeat(lo_u[:, idx], 2, axis=1)
            new_hi = np.repeat(hi_u[:, idx], 2, axis=1)
            new_hi[a, 0::2] = t
            new_lo[a, 1::2] = t
            lo_u, hi_u = new_lo, new_hi
        thr_levels.append(thr)
        child_levels.append(chi)
        start += n
        offsets.append(start)
    return (np.concatenate(thr_levels), np.concatenate(child_levels),
            np.array(offsets, dtype=np.int64))


class PlaneCache:
    """The restricted trees of the last ``capacity`` planes of one tree, least recently used out.

    ``get({axis: voxel index})`` gives (restricted ``Levels``, the plane's marginal density).
    """

    def __init__(self, lv: Levels, width: np.ndarray, capacity: int = PLANES_KEPT):
        self._levels = lv
        self._width = width
        self._capacity = capacity
        self._planes: OrderedDict = OrderedDict()

    def get(self, fixed_idx: dict):
        key = tuple(sorted(fixed_idx.items()))
        hit = self._planes.get(key)
        if hit is not None:
            self._planes.move_to_end(key)
            return hit
        result = restrict(self._levels, fixed_idx, self._width)
        self._planes[key] = result
        if len(self._planes) > self._capacity:
            self._planes.popitem(last=False)
        return result

    def __len__(self) -> int:
        return len(self._planes)

    @property
    def nbytes(self) -> int:
        return sum(lv.nbytes for lv, _ in self._planes.values())
