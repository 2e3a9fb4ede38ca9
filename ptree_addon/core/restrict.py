"""Plane restriction: the tree of the conditional density on a plane of fixed voxel indices.

``unify`` with ``exact=True`` descends a tree restricted to the fixed plane, whose masses are
recomputed on the plane: it samples the true conditional of the tree's density (the paper's
one-pass Figure 5 uses the whole node's p0 instead, exact only where every node is separable).
Splits of fixed axes become pass-throughs (the child containing the plane); the restricted tree
keeps only the free splits, so it is the tree of the plane's voxels with the free axes' schedule,
and its leaves are the tree's leaves that meet the plane (found by one ``lookup`` per plane
voxel). A leaf's mass on the plane is its joint density times its extent on the free axes;
internal masses are sums, and thresholds are rebuilt from them as in ``build`` (by the same
``HeapWriter``). The descent is then the ordinary one, over free axes only. ``PlaneCache`` keeps
the restricted trees of the planes used last, one per plane (voxel layer).
"""
from __future__ import annotations

from collections import OrderedDict

import numpy as np

from .descend import lookup
from .heap import HeapWriter
from .levels import Levels

PLANES_KEPT = 32      # restricted trees kept per tree (one per plane, i.e. per voxel layer)


def restrict(lv: Levels, fixed_idx: dict, width: np.ndarray):
    """The tree ``lv`` restricted to the plane {axis: voxel index} ``fixed_idx``, and the plane's
    marginal density. ``width``: the (k,) voxel widths (for the free extents of the leaves)."""
    k = lv.k
    free = [a for a in range(k) if a not in fixed_idx]
    levels = [L for L in range(lv.depth) if int(lv.axes[L]) not in fixed_idx]
    r_axes = lv.axes[levels]
    r_sizes = lv.sizes[levels + [lv.depth]]
    R = len(levels)
    strides = np.zeros(k, dtype=np.int64)
    step = 1
    for a in reversed(free):                   # the plane's own C order
        strides[a] = step
        step *= lv.shape[a]
    idx, valid = _plane_voxels(lv, r_axes, r_sizes, fixed_idx)
    value, level = lookup(lv, np.where(valid, idx, 0), levels=True)
    value = np.where(valid, value, 0.0)
    rlevel = np.searchsorted(np.array(levels, dtype=np.int64), level)   # free splits above
    extent = [float(np.prod([r_sizes[r][a] * width[a] for a in free])) for r in range(R + 1)]
    m, coll = _plane_masses(value, rlevel, extent)
    writer = HeapWriter(lv.shape, r_axes, r_sizes, strides)
    writer.subtree(0, 0, m, coll, np.zeros(k), np.ones(k), values=value)
    vox = np.zeros(step)
    flat = strides @ idx
    vox[flat[valid]] = value[valid]
    restricted = writer.finish(vox=vox, vox_scale=0, vox_denom=1.0, vox_owned=True,
                               grid_exact=lv.grid_exact)
    return restricted, float(m[0][0])


def _plane_voxels(lv: Levels, r_axes, r_sizes, fixed_idx: dict):
    """(k, 2^R) voxel indices of the plane's voxels in the restricted tree's heap order (the
    fixed axes at their index), and which lie inside the grid (the rest is padding)."""
    k = lv.k
    idx = np.zeros((k, 1), dtype=np.int64)
    for r, a in enumerate(r_axes.tolist()):
        up = idx.copy()
        up[a] += r_sizes[r + 1][a]
        idx = np.stack([idx, up], 2).reshape(k, -1)
    for a, j in fixed_idx.items():
        idx[a] = j
    valid = np.all(idx < np.array(lv.shape)[:, None], axis=0)
    return idx, valid


def _plane_masses(value, rlevel, extent):
    """Bottom-up masses on the plane per restricted level (heap order) and the nodes that are
    leaves of the tree: a leaf's mass is its density times its free extent, an internal node's
    the sum of its children's (the order of ``build``'s sums)."""
    R = len(extent) - 1
    m = [None] * (R + 1)
    coll = [None] * (R + 1)
    m[R] = value * extent[R]
    for r in range(R - 1, -1, -1):
        mass = m[r + 1][0::2] + m[r + 1][1::2]
        first = value[::1 << (R - r)], rlevel[::1 << (R - r)]    # each node's first voxel
        leaf = first[1] == r
        mass[leaf] = first[0][leaf] * extent[r]
        m[r] = mass
        coll[r] = leaf
    return m, coll


class PlaneCache:
    """Per-plane results ``make({axis: voxel index})`` of one tree, the last ``capacity`` planes
    kept, least recently used out; ``size(result)`` is what one holds in bytes. The tree keeps
    its restricted trees here (``make`` = ``restrict``: (restricted ``Levels``, the plane's
    marginal density)); the curve pattern its per-layer tables."""

    def __init__(self, make, capacity: int = PLANES_KEPT, size=None):
        self._make = make
        self._size = _levels_bytes if size is None else size
        self._capacity = capacity
        self._planes: OrderedDict = OrderedDict()

    def get(self, fixed_idx: dict):
        key = tuple(sorted(fixed_idx.items()))
        hit = self._planes.get(key)
        if hit is not None:
            self._planes.move_to_end(key)
            return hit
        result = self._make(fixed_idx)
        self._planes[key] = result
        if len(self._planes) > self._capacity:
            self._planes.popitem(last=False)
        return result

    def __len__(self) -> int:
        return len(self._planes)

    @property
    def nbytes(self) -> int:
        return sum(self._size(r) for r in self._planes.values())


def _levels_bytes(result) -> int:
    return result[0].nbytes
