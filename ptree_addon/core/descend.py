"""The vectorised descents: by uniforms (``generate``, ``unify``, ``density``) and by position.

A descent walks all N samples down one level at a time. At a level splitting axis ``a`` with
half-size ``h`` voxels, each sample compares its original uniform ``u[a]`` with the node's stored
threshold (renormalisation is folded into the thresholds, see ``build``), narrows its interval
[lo_u, hi_u) of that uniform, and moves its cell corner by ``h`` if it went up. A leaf's threshold
is NaN, so both comparisons are false there and a finished sample stays put: no compaction and
no branch per sample. Forced axes (fixed coordinates, or a lookup by position) compare +-inf
instead of a uniform, which picks a child by position. ``lookup`` is the position-only walk of
the smoothed density's taps: it follows the voxel index's bits and needs no uniforms at all.
Both take a ``Levels`` record, the whole tree's or a plane's.
"""
from __future__ import annotations

import numpy as np

from .levels import Levels
from .patterns import ONE_MINUS_EPSILON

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


def lookup(lv: Levels, inner: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Leaf densities at voxel indices ``idx`` (k, N), all inside the grid; ``inner`` per node:
    is it internal.

    A descent by position only: no uniforms, no intervals, just the index's bit at each level.
    """
    n = idx.shape[1]
    out = np.empty(n)
    child, value = lv.child, lv.value
    schedule = list(zip(lv.axes.tolist(), lv.half.tolist()))
    for s in range(0, n, _CHUNK):
        e = min(n, s + _CHUNK)
        sub = idx[:, s:e]
        node = np.zeros(e - s, dtype=np.intp)
        for a, h in schedule:
            up = (sub[a] & h) != 0
            up &= inner[node]                     # a leaf points to itself and stays put
            node = child[node] + up
        out[s:e] = value[node]
    return out
