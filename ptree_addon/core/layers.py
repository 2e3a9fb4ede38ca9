"""Sampling through voxel layers: pick a layer per sample, then descend that layer's plane tree.

A slab lo <= x[axis] <= hi is a mixture of the voxel layers of ``axis`` it meets, and the smoothed
conditional on a plane a mixture of the voxel-centre layers around it (``smooth``). Either way the
first uniform picks the layer (inverse CDF over the layers' masses, so its strata map to the
layers in order) and ``draw`` descends the picked layer's restricted tree (``restrict``) with the
free axes' uniforms, the paper's ``unify`` once per layer.

``constant_slab`` is the order-0 slab: the tree's density is constant along the axis within a
voxel layer, so a layer's mass inside the slab is its plane marginal times its overlap with the
slab; the coordinate on the axis is uniform within that overlap.
"""
from __future__ import annotations

import numpy as np

from . import checks
from .descend import descend
from .errors import EmptySlabError, PTreeError


def draw(box, plane, pick: np.ndarray, u: np.ndarray, free, x: np.ndarray, joint=None) -> None:
    """Fill the ``free`` axes of ``x`` (N, k) in place: the rows with ``pick == i`` descend the
    restricted ``Levels`` ``plane(i)`` with their uniforms ``u`` (N, len(free)) on the free axes
    and land in the leaf's voxel of ``box``. ``joint`` (N,), when given, gets the leaf densities."""
    for i in np.unique(pick):
        rows = np.flatnonzero(pick == i)
        urows = np.full((box.k, rows.size), 0.5)
        urows[free] = u[rows].T
        xs, pdf = descend(plane(int(i)), urows.T, box, free)
        x[rows[:, None], free] = xs[:, free]
        if joint is not None:
            joint[rows] = pdf


def slab_arguments(box, u, axis, lo, hi, order: int):
    """Checked (axis, free axes, u (N, k), lo, hi) of a slab request (one uniform per axis for
    every ``order``); lo and hi clipped to the box."""
    axis = checks.slab_axis(axis, box.k)
    free = [b for b in range(box.k) if b != axis]
    u = checks.uniforms(u, 1 + len(free))
    low, high = (float(b) for b in box.bounds[axis])
    lo, hi = max(float(lo), low), min(float(hi), high)
    if not lo < hi:
        raise PTreeError(f"the slab [{lo!r}, {hi!r}] on axis {axis} is empty")
    return axis, free, u, lo, hi


def layers_between(box, axis: int, lo: float, hi: float) -> np.ndarray:
    """The voxel layers of ``axis`` that meet [lo, hi] with positive length, in order."""
    j_lo = int(box.axis_index(axis, np.float64(lo)))
    j_hi = int(box.axis_index(axis, np.float64(hi)))
    if j_hi > j_lo and hi <= box.boundary(axis, j_hi):    # hi on a boundary: not the layer above
        j_hi -= 1
    return np.arange(j_lo, j_hi + 1)


def constant_slab(tree, u, axis, lo: float, hi: float):
    """The order-0 slab (see ``ProbabilityTree.slab``): x (N, k), the joint density at x and the
    slab's mass. ``u[:, 0]`` picks the layer and the coordinate within it, ``u[:, 1:]`` the free
    axes."""
    box = tree.box
    axis, free, u, lo, hi = slab_arguments(box, u, axis, lo, hi, 0)
    layers = layers_between(box, axis, lo, hi)
    overlap = (np.minimum(box.boundary(axis, layers + 1), hi)
               - np.maximum(box.boundary(axis, layers), lo))
    marg = np.array([tree.plane({axis: int(j)})[1] for j in layers])
    mass = marg * overlap
    total = mass.sum()
    if not total > 0:
        raise EmptySlabError(axis, lo, hi)
    pick, frac = _pick_layer(u[:, 0], mass, total)
    coord = np.maximum(box.boundary(axis, layers[pick]), lo) + frac * overlap[pick]
    x = np.empty((u.shape[0], box.k))
    joint = np.empty(u.shape[0])
    draw(box, lambda i: tree.plane({axis: int(layers[i])})[0], pick, u[:, 1:], free, x, joint)
    # in the picked layer to the bit: coord rounds onto the next layer's lower boundary where
    # frac is within an ulp of 1 (and is 1 when u0 is at or above the last rounded CDF value),
    # which would put the sample in the layer above with this layer's density
    x[:, axis] = np.minimum(coord, box.voxel_below_end(axis, layers[pick]))
    return x, joint, float(total)


def _pick_layer(u0: np.ndarray, mass: np.ndarray, total):
    """Layer per sample by the inverse CDF of ``mass``, and the fraction of ``u0`` left within it.

    Not ``smooth.split_uniform``: this is the order-0 slab's own arithmetic, kept bit for bit (the
    pipeline's pinned slab output). Never a zero-mass layer, even when ``u0`` is at or above the
    last rounded CDF value (the last layer with mass then takes it).
    """
    cdf = np.cumsum(mass) / total
    last = int(np.flatnonzero(mass > 0)[-1])
    pick = np.minimum(np.searchsorted(cdf, u0, side="right"), last)
    start = np.where(pick > 0, cdf[pick - 1], 0.0)
    frac = np.clip((u0 - start) / np.maximum(cdf[pick] - start, 1e-300), 0.0, 1.0)
    return pick, frac
