"""Sample elimination (Yuksel, "Sample Elimination for Generating Poisson Disk Sample Sets",
Eurographics 2015), for a density that varies: ``n`` points kept out of M candidates, so that
no two kept points sit much closer than their local spacing.

This is the optional *relax* of the glyphs: the candidates are exact samples of the density,
but which of them survive depends on their neighbours, so the kept points follow the density
only approximately (their ``pdf`` is the density they targeted, not theirs). Pure numpy.

Each candidate i gets the radius r_i = R_k * s_i, s_i = (n p_i)^(-1/k) its expected spacing
among n points of density p and R_k the largest radius of n equal disks (balls) packed in unit
measure (hexagonal: 0.537 in 2D, face-centred cubic: 0.561 in 3D; Yuksel's r_max). Two
candidates closer than 2 r_ij, r_ij = min(r_i, r_j), conflict with the weight
(1 - d / (2 r_ij))^8; a candidate's weight is the sum over its conflicts. (The smaller radius:
with the larger, a candidate in a sparse voxel beside a dense one conflicts with all of the
dense one's and is eliminated, which moved twice the mass on a measured blob: TV at 8^3 bins
0.064 against 0.035.) Yuksel removes the
heaviest candidate one at a time (a heap); here a round removes every candidate heavier than all
its remaining neighbours (ties by index: the later one goes), at most as many as are still to go
(the heaviest first), and updates the weights of their neighbours. Removing only local maxima
keeps two neighbours from going in the same round, so a round does what the sequential order
would do there. Candidates with no conflict left go last, latest first (the tail of a nested
pattern).

Neighbours are found on grids of power-of-two cells, one level per range of radii: a candidate
asks the 3^d cells around it at the level whose cell is at least 2 r_i wide, for candidates of
radius at most its own; every conflict is found once.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import PTreeError

ALPHA = 8.0
PACKING_RADIUS = {1: 0.5, 2: math.sqrt(1.0 / (2.0 * math.sqrt(3.0))),
                  3: (1.0 / (4.0 * math.sqrt(2.0))) ** (1.0 / 3.0)}
_PAIRS_CHUNK = 1 << 22          # candidate pairs looked at per pass: ~100 MB of scratch


def radii(pdf: np.ndarray, n: int, k: int) -> np.ndarray:
    """The conflict radius R_k (n pdf)^(-1/k) of each candidate (pdf per unit measure)."""
    with np.errstate(divide="ignore"):
        s = (float(n) * np.asarray(pdf, dtype=np.float64)) ** (-1.0 / k)
    return PACKING_RADIUS[k] * s


def eliminate(points, pdf, n: int, k: int = None) -> np.ndarray:
    """Indices (ascending) of the ``n`` candidates kept out of ``points`` (M, d), d = 1..3, whose
    density at each candidate is ``pdf`` (M,), per unit of k-dimensional measure (default k = d;
    k = 2 for points on a plane in 3D with a density per area)."""
    x = np.asarray(points, dtype=np.float64)
    p = np.asarray(pdf, dtype=np.float64)
    if x.ndim != 2 or not 1 <= x.shape[1] <= 3:
        raise PTreeError(f"points must be (M, d) with d = 1, 2 or 3, got shape {x.shape}")
    m = x.shape[0]
    k = x.shape[1] if k is None else k
    if k not in PACKING_RADIUS or k > x.shape[1]:
        raise PTreeError(f"the density's dimension k must be 1..{x.shape[1]}, got {k!r}")
    if p.shape != (m,):
        raise PTreeError(f"pdf must have one value per point ({m}), got shape {p.shape}")
    if not (np.isfinite(x).all() and np.isfinite(p).all() and (p > 0).all()):
        raise PTreeError("points must be finite and pdf finite and > 0 at every point")
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or not 0 <= n <= m:
        raise PTreeError(f"n must be an integer in [0, {m}], got {n!r}")
    if n == m:
        return np.arange(m)
    if n == 0:
        return np.arange(0)
    r = radii(p, n, k)
    # the candidates in a spatial order (cells of the median conflict diameter), so that the
    # rounds' gathers over neighbours read nearby memory; ties and the last removals still go
    # by the candidates' own order
    cell = np.floor((x - x.min(axis=0)) / (2.0 * float(np.median(r)))).astype(np.int64)
    perm = np.lexsort(cell.T[::-1])
    i, j, w = _conflicts(x[perm], r[perm])
    kept = _rounds(m, n, i, j, w, perm)
    return np.sort(perm[kept])


def _conflicts(x: np.ndarray, r: np.ndarray):
    """(i, j, weight) of every conflicting pair, once (i the one of larger radius). Pairs are
    looked for within 2 max(r_i, r_j) and kept within 2 min(r_i, r_j)."""
    m, d = x.shape
    lo = x.min(axis=0)
    h0 = float(2.0 * r.min())
    level = np.ceil(np.log2(np.maximum(2.0 * r / h0, 1.0))).astype(np.int64)
    level = np.maximum(level, 0)
    # cell size h0 2^L >= 2 r for every candidate of level L (rounding guarded in the loop)
    order_key = np.lexsort((np.arange(m), r))          # rank by radius, ties by index
    rank = np.empty(m, dtype=np.int64)
    rank[order_key] = np.arange(m)
    out_i, out_j, out_w = [], [], []
    for L in np.unique(level).tolist():
        h = h0 * 2.0 ** L
        mine = level == L
        while h < 2.0 * r[mine].max():                  # float rounding of the log
            h *= 2.0
        cell = np.floor((x - lo) / h).astype(np.int64)
        dims = cell.max(axis=0) + 3
        strides = np.cumprod(np.r_[1, dims[:-1]])
        key = (cell + 1) @ strides
        # everything in cell order: the owners' queries come sorted (a sorted searchsorted is
        # several times faster) and a pair's two points sit close in memory
        sort = np.argsort(key, kind="stable")
        skey, xs, rs, ranks = key[sort], x[sort], r[sort], rank[sort]
        owners = np.flatnonzero(mine[sort])
        offsets = np.array(np.meshgrid(*[[-1, 0, 1]] * d, indexing="ij")).reshape(d, -1).T
        for off in offsets:
            want = skey[owners] + off @ strides
            start = np.searchsorted(skey, want, side="left")
            stop = np.searchsorted(skey, want, side="right")
            counts = stop - start
            for ii, jj in _pair_chunks(owners, start, counts):
                keep = ranks[jj] < ranks[ii]                # each conflict once: the smaller
                ii, jj = ii[keep], jj[keep]
                diff = xs[ii] - xs[jj]
                d2 = np.einsum("ij,ij->i", diff, diff)
                rr = np.minimum(rs[ii], rs[jj])
                near = d2 < (2.0 * rr) ** 2
                ii, jj, rr = ii[near], jj[near], rr[near]
                dist = np.sqrt(d2[near])
                out_i.append(sort[ii])
                out_j.append(sort[jj])
                out_w.append((1.0 - dist / (2.0 * rr)) ** ALPHA)
    if not out_i:
        return (np.zeros(0, np.int64),) * 2 + (np.zeros(0),)
    return np.concatenate(out_i), np.concatenate(out_j), np.concatenate(out_w)


def _pair_chunks(owners, start, counts):
    """(i, j) positions over the (owner, candidate in its cell range) pairs, in chunks."""
    total = np.cumsum(counts)
    a = 0
    while a < owners.size:
        base = total[a - 1] if a else 0
        b = max(int(np.searchsorted(total, base + _PAIRS_CHUNK, side="right")), a + 1)
        c = counts[a:b]
        n = int(c.sum())
        if n:
            ii = np.repeat(owners[a:b], c)
            first = np.repeat(start[a:b] - (np.cumsum(c) - c), c)
            yield ii, first + np.arange(n)
        a = b


def _rounds(m: int, n: int, i, j, w, order) -> np.ndarray:
    """Remove m - n candidates by rounds of local maxima of the weight; returns the kept mask.
    ``order``: each candidate's own index, for ties (the later goes) and the last removals."""
    alive = np.ones(m, dtype=bool)
    src = np.concatenate([i, j])                       # both directions of every conflict
    dst = np.concatenate([j, i])
    wt = np.concatenate([w, w])
    weight = np.bincount(src, wt, minlength=m)
    need = m - n
    while need and src.size:
        # local maxima: heavier than every live neighbour (ties: the later index goes first)
        w_src, w_dst = weight[src], weight[dst]
        beaten = (w_dst > w_src) | ((w_dst == w_src) & (order[dst] > order[src]))
        top = np.ones(m, dtype=bool)
        top[src[beaten]] = False
        cand = np.flatnonzero(alive & top & (weight > 0))
        if cand.size == 0:
            break
        if cand.size > need:
            cand = cand[np.argsort(-weight[cand], kind="stable")[:need]]
        alive[cand] = False
        need -= cand.size
        gone = ~alive[src] | ~alive[dst]
        # the neighbours of the removed lose those conflicts' weights
        hit = gone & alive[dst]
        weight -= np.bincount(dst[hit], wt[hit], minlength=m)
        weight[~alive] = 0.0
        src, dst, wt = src[~gone], dst[~gone], wt[~gone]
    if need:                                           # no conflicts left: the latest go
        left = np.flatnonzero(alive)
        alive[left[np.argsort(order[left])[-need:]]] = False
    return alive
