"""Slices and slabs of a brick tree (``BrickTree.sample(fixed=...)``, ``unify``, ``marginal``,
``slab``): the dense tree's exact ``unify`` (``restrict``), built from the bricks the plane cuts;
the smoothed ones through ``smooth`` and ``layers`` themselves, which read a tree's ``box``,
``plane`` and ``generate`` (and, for ``smooth.slab``'s density, ``levels``: ``_Proxy``).

``restrict`` makes the tree of a plane from one ``lookup(levels=True)`` per plane voxel (its
leaf's density and level) and ``HeapWriter``. Here the same two arrays come from the brick tree
(``leaf_lookup``: the first leaf on each voxel's path, above the bricks, in their kept levels or
in its cell, rebuilt from the brick's voxels; a leaf without mass reports the voxel level, as
the dense tree's shared zero leaf does), and go through the same steps (``_plane_voxels`` and
``_plane_masses`` are ``restrict``'s, copied: private there), so the plane tree is the dense
one's, bit for bit, and ``descend`` over it samples the same points.
"""
from __future__ import annotations

import numpy as np

from . import checks
from . import smooth as _smooth
from .brick_density import OnDemandVoxels
from .brick_layout import BrickUnsupportedError
from .brick_walk import equal_pyramid, heap_pyramid
from .descend import descend
from .errors import PTreeError
from .heap import HeapWriter
from .layers import constant_slab


def leaf_lookup(tree, idx: np.ndarray):
    """(value, level) of the leaves holding voxels ``idx`` (k, n): ``lookup(levels=True)``'s."""
    lay = tree.layout
    n = idx.shape[1]
    path = np.zeros(n, dtype=np.int64)                 # every level's bit, root first
    for i in range(lay.depth):
        path = (path << 1) | ((idx[int(lay.axes[i])] // int(lay.half[i])) & 1)
    value = np.zeros(n)
    level = np.full(n, lay.depth, dtype=np.int64)
    open_ = np.ones(n, dtype=bool)                     # no leaf found yet
    top_m, top_eq = tree.top_levels()
    for L in range(lay.level + (lay.level < lay.depth)):
        node = path >> (lay.depth - L)
        _settle(open_, node, top_m[L], top_eq[L], L, tree.normaliser(L), value, level)
    rank = tree.brick_ranks(idx)
    open_ &= rank >= 0
    kept_m, kept_eq = tree.kept_levels()
    bits = lay.stored - lay.level
    for lv in range(1, bits + (lay.stored < lay.depth)):
        node = (rank << lv) + ((path >> (lay.depth - lay.level - lv)) & ((1 << lv) - 1))
        _settle(open_, np.maximum(node, 0), kept_m[lv], kept_eq[lv], lay.level + lv,
                tree.normaliser(lay.level + lv), value, level)
    sel = np.flatnonzero(open_)
    if sel.size:
        _cells(tree, sel, rank[sel], path[sel], value, level)
    return value, level


def _settle(open_, node, m, eq, L: int, denom: float, value, level) -> None:
    """The open voxels whose node ``node`` at level ``L`` is a leaf: with mass (``eq``) its
    density, without mass 0 at the voxel level (closed either way)."""
    mass = m.reshape(-1).take(node)
    stop = open_ & ~(mass > 0)
    if eq is not None:
        leaf = open_ & eq.reshape(-1).take(node)
        value[leaf] = mass[leaf] / denom
        level[leaf] = L
        stop |= leaf
    open_ &= ~stop


def _cells(tree, sel, rank, path, value, level) -> None:
    """Voxels ``sel`` below the kept levels: their cells rebuilt from the bricks' voxels (one
    per distinct cell), the first leaf met on the way down, else the voxel itself."""
    lay = tree.layout
    below = lay.depth - lay.stored
    cell = path >> below                              # brick position and path to the cell
    q = cell & ((1 << (lay.stored - lay.level)) - 1)
    key = rank * (1 << (lay.stored - lay.level)) + q
    keys, first, back = np.unique(key, return_index=True, return_inverse=True)
    ranks = np.unique(rank)
    voxels = tree.brick_voxels(ranks)                # (n bricks, brick voxels)
    slot = np.searchsorted(ranks, rank[first])
    flat = slot * lay.brick_voxels + lay.strides @ lay.cell_corners(q[first])
    v = voxels.reshape(-1).take(flat[:, None] + lay.node_offsets[None, :])
    m = heap_pyramid(v)
    eq = equal_pyramid(m)
    local = path & ((1 << below) - 1)                  # the path inside the cell
    found = np.zeros(sel.size, dtype=bool)
    for lv in range(1, below):
        if eq[lv] is None:
            continue
        node = back * (1 << lv) + (local >> (below - lv))
        leaf = ~found & eq[lv].reshape(-1).take(node)
        L = lay.stored + lv
        value[sel[leaf]] = m[lv].reshape(-1).take(node[leaf]) / tree.normaliser(L)
        level[sel[leaf]] = L
        found |= leaf
    vox = np.flatnonzero(~found)
    v = m[below].reshape(-1).take(back[vox] * (1 << below) + local[vox])
    value[sel[vox]] = np.divide(v, tree.normaliser(lay.depth), dtype=np.float64)


def plane_tree(tree, fixed_idx: dict):
    """``restrict``'s (plane ``Levels``, the plane's marginal density) for the brick tree."""
    lay, width = tree.layout, tree.box.width
    k = lay.k
    free = [a for a in range(k) if a not in fixed_idx]
    levels = [L for L in range(lay.depth) if int(lay.axes[L]) not in fixed_idx]
    r_axes = lay.axes[levels]
    r_sizes = lay.sizes[levels + [lay.depth]]
    R = len(levels)
    strides = np.zeros(k, dtype=np.int64)
    step = 1
    for a in reversed(free):
        strides[a] = step
        step *= lay.shape[a]
    idx, valid = _plane_voxels(k, lay.shape, r_axes, r_sizes, fixed_idx)
    value, level = leaf_lookup(tree, np.where(valid, idx, 0))
    value = np.where(valid, value, 0.0)
    rlevel = np.searchsorted(np.array(levels, dtype=np.int64), level)
    extent = [float(np.prod([r_sizes[r][a] * width[a] for a in free])) for r in range(R + 1)]
    m, coll = _plane_masses(value, rlevel, extent)
    writer = HeapWriter(lay.shape, r_axes, r_sizes, strides)
    writer.subtree(0, 0, m, coll, np.zeros(k), np.ones(k), values=value)
    vox = np.zeros(step)
    vox[(strides @ idx)[valid]] = value[valid]
    restricted = writer.finish(vox=vox, vox_scale=0, vox_denom=1.0, vox_owned=True,
                               grid_exact=True)
    return restricted, float(m[0][0])


def _plane_voxels(k: int, shape, r_axes, r_sizes, fixed_idx: dict):
    """``restrict._plane_voxels``: the plane's voxels in the restricted heap order."""
    idx = np.zeros((k, 1), dtype=np.int64)
    for r, a in enumerate(r_axes.tolist()):
        up = idx.copy()
        up[a] += r_sizes[r + 1][a]
        idx = np.stack([idx, up], 2).reshape(k, -1)
    for a, j in fixed_idx.items():
        idx[a] = j
    return idx, np.all(idx < np.array(shape)[:, None], axis=0)


def _plane_masses(value, rlevel, extent):
    """``restrict._plane_masses``: masses on the plane, and which nodes are the tree's leaves."""
    R = len(extent) - 1
    m = [None] * (R + 1)
    coll = [None] * (R + 1)
    m[R] = value * extent[R]
    for r in range(R - 1, -1, -1):
        mass = m[r + 1][0::2] + m[r + 1][1::2]
        first = value[::1 << (R - r)], rlevel[::1 << (R - r)]
        leaf = first[1] == r
        mass[leaf] = first[0][leaf] * extent[r]
        m[r] = mass
        coll[r] = leaf
    return m, coll


def unify(tree, u, fixed, exact: bool, order: int):
    """``ProbabilityTree.unify`` of the brick tree: ``(x, joint pdf)``, the dense tree's bits."""
    if order:                  # smooth reads box, k, plane and generate; the pdf from the bricks
        fixed_idx, f = checks.fixed(fixed, tree.box)
        if len(fixed_idx) == tree.k:
            rows = np.asarray(u, dtype=np.float64)
            x = np.tile(f, (rows.shape[0] if rows.ndim else 0, 1))
            return x, tree.density(x, order)
        x, _ = _smooth.unify(tree, u, fixed, exact, order, with_pdf=False)
        return x, tree.density(x, order)
    if not exact:
        raise BrickUnsupportedError("the one-pass unify (exact=False) of a brick tree is not "
                                    "supported yet: use exact=True (its conditional is exact)")
    return _constant_unify(tree, u, fixed)


def _constant_unify(tree, u, fixed):
    k = tree.k
    fixed_idx, f = checks.fixed(fixed, tree.box)
    free = [a for a in range(k) if a not in fixed_idx]
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"u must be an (N, {k}) or (N, {len(free)}) array of numbers") from None
    if arr.ndim == 2 and arr.shape[1] == k and len(free) != k:
        arr = arr[:, free]
    if not free:
        x = np.tile(f, (arr.shape[0] if arr.ndim else 0, 1))
        return x, tree.density(x)
    uf = checks.uniforms(arr, len(free))
    if not fixed_idx:
        return tree.generate(uf)
    urows = np.full((k, uf.shape[0]), 0.5)
    urows[free] = uf.T
    lv, marg = tree.plane(fixed_idx)
    if not marg > 0:
        raise PTreeError(checks.zero_plane_message(f))
    x, pdf = descend(lv, urows.T, tree.box, free)
    for a in fixed_idx:
        x[:, a] = f[a]
    return x, pdf


def marginal(tree, fixed, order: int) -> float:
    """``ProbabilityTree.marginal`` of the brick tree."""
    fixed_idx, f = checks.fixed(fixed, tree.box)
    if not fixed_idx:
        return 1.0
    if len(fixed_idx) == tree.k:
        return float(tree.density(f[None, :], order)[0])
    if order:
        mixture = _smooth.layer_mixture(tree, {a: f[a] for a in fixed_idx}, order)
        return float(sum(weight * tree.plane(idx)[1] for idx, weight in mixture))
    return float(tree.plane(fixed_idx)[1])


def slab(tree, u, axis, lo: float, hi: float, order: int):
    """``ProbabilityTree.slab`` of the brick tree: ``(x, joint, total)``, the dense bits."""
    if not order:
        return constant_slab(tree, u, axis, lo, hi)
    return _smooth.slab(_Proxy(tree), u, axis, lo, hi, order)


class _Proxy:
    """The brick tree as ``smooth.slab`` reads a tree: ``box``, ``k``, ``plane`` and, for its
    closing density, ``levels`` (voxel densities read from the bricks as they are asked for)."""

    def __init__(self, tree):
        self.box, self.k, self.plane = tree.box, tree.k, tree.plane
        self.levels = OnDemandVoxels(tree)
