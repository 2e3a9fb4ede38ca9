"""The adaptive criterion (``tolerance`` = eps > 0): which cells with mass become leaves.

A full cell n (inside the grid) with mass M_n, volume fraction v_n (its voxels over the grid's)
and exact L1 error E_n = sum |f - M_n / V_n| over its voxels (the cost of one constant in its
place) has the *price* lambda_n = E_n / (M_n + v_n * M_total), its error per unit of "weight":
the weight spends the budget where the mass is and where the volume is, so faint smooth regions
(tails, fog) collapse as well as dense flat ones. A tree is chosen by one number lambda: a cell
collapses into a leaf when lambda_n <= lambda, and the highest such cell on each path is the leaf.
With lambda = eps / 2 the leaves' errors sum to at most eps * M_total whatever the grid (each
leaf's E_n is at most eps/2 of its weight, and the weights sum to 2 M_total), which is the bound
the criterion used to promise; but that bound is loose (most leaves use a fraction of their
share), so instead lambda is the largest value whose tree's *exact* error, sum of E over its
leaves, is at most eps * M_total. The error as a function of lambda is a step function of the
cells' prices: cell n is a leaf for lambda in [lambda_n, c_n), c_n the lowest price of its
ancestors, so one pass over the cells gives it on a fine grid of lambdas (``EDGES``, 1% apart)
as a histogram of those intervals, and the largest lambda of the grid under the budget is taken.
``tree.error`` is then that exact error, at most eps by construction; a tolerance of a few
percent buys close to what it says (a 64^3 Gaussian blob: half its leaves at 0.01).

Cells are priced per chunk in a first pass (their errors need their voxels); the levels above
the chunks get their errors summed over the chunks they cover.
"""
from __future__ import annotations

import numpy as np

NBINS = 4096
#: the lambdas the error is known at: 0 (only constant cells), then 2^-50 .. 4 (a price is at
#: most 2: E_n <= 2 M_n) in steps of 2^(52 / 4096), under 1%
EDGES = np.concatenate([[0.0], np.exp2(np.linspace(-50.0, 2.0, NBINS))])
SAFETY = 1.0 - 1e-9      # the budget, less what summing the errors in another order may move


def masses(v: np.ndarray, valid):
    """Per level of a subtree (heap order): masses (pairwise sums) and "wholly inside the grid"
    (None: every node)."""
    H = int(v.size).bit_length() - 1
    m = [None] * (H + 1)
    full = [None] * (H + 1)
    m[H], full[H] = v, valid
    for l in range(H - 1, -1, -1):
        m[l] = m[l + 1][0::2] + m[l + 1][1::2]
        if full[l + 1] is not None:
            f = full[l + 1][0::2] & full[l + 1][1::2]
            full[l] = None if f.all() else f
    return m, full


def errors(v: np.ndarray, m) -> list:
    """E per node of every level above the bottom (see ``node_errors``)."""
    H = len(m) - 1
    return [node_errors(v, m[l], 1 << (H - l)) for l in range(H)]


def node_errors(v: np.ndarray, m_level: np.ndarray, run: int, idx=None) -> np.ndarray:
    """The exact L1 error of each node's mean over its voxels (a contiguous ``run`` of ``v``),
    for the nodes ``idx`` of the level (None: all). The same bits for a node whichever others
    are asked with it: short runs are summed column by column, long ones row by row."""
    rows = v.reshape(-1, run)
    mean = m_level / float(run)
    if idx is not None:
        rows, mean = rows[idx], mean[idx]
    if run <= 32:
        e = np.abs(rows[:, 0] - mean)
        for j in range(1, run):
            e += np.abs(rows[:, j] - mean)
        return e
    d = rows - mean[:, None]
    np.abs(d, out=d)
    return d.sum(axis=1)


class Prices:
    """lambda_n per node: E / (M + v M_total) for full cells with mass, inf for the others."""

    def __init__(self, sizes, total_mass: float, n_voxels: int):
        self.sizes = sizes
        self.total_mass = total_mass
        self.n_voxels = float(n_voxels)

    def of(self, level: int, e, m, full) -> np.ndarray:
        share = self.total_mass * (float(np.prod(self.sizes[level])) / self.n_voxels)
        with np.errstate(invalid="ignore", divide="ignore"):
            price = e / (m + share)
        bad = ~(m > 0) if full is None else ~((m > 0) & full)
        price[bad] = np.inf
        return price


def events(prices, e) -> np.ndarray:
    """The error histogram of one subtree: differences over ``EDGES`` (length NBINS + 2) of
    sum E_n [lambda_n <= lambda < c_n], c_n the lowest price above n in the subtree. On bins:
    ``bins`` is monotone, so the bin of c_n is the lowest bin above n, and an interval inside
    one bin holds no edge (its two events cancel)."""
    hist = np.zeros(NBINS + 2)
    c = np.full(1, NBINS + 1, dtype=np.int64)
    for l, (price, err) in enumerate(zip(prices, e)):
        b = bins(price)
        if l:
            c = np.repeat(low, 2)
        leaf = b < c
        if leaf.any():
            hist += np.bincount(b[leaf], weights=err[leaf], minlength=NBINS + 2)
            hist -= np.bincount(c[leaf], weights=err[leaf], minlength=NBINS + 2)
        low = np.minimum(c, b)
    return hist


_EDGES_INF = np.concatenate([EDGES, [np.inf]])
_STEP = 52.0 / (NBINS - 1)


def bins(x: np.ndarray) -> np.ndarray:
    """``np.searchsorted(EDGES, x)`` (the first edge >= x; NBINS + 1 past the last) from the
    logarithm, which the edges are even in, corrected by one where it rounds across one."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.ceil((np.log2(x) + 50.0) / _STEP) + 1.0
    b = np.clip(np.nan_to_num(t, nan=0.0, posinf=NBINS + 1, neginf=0.0), 0, NBINS + 1)
    b = b.astype(np.int64)
    b += _EDGES_INF.take(b) < x
    b -= (b > 0) & (_EDGES_INF.take(np.maximum(b - 1, 0)) >= x)
    return b


def choose(error_at: np.ndarray, budget: float) -> float:
    """The largest lambda of ``EDGES`` whose tree's error is within ``budget``."""
    ok = np.flatnonzero(error_at[:EDGES.size] <= budget * SAFETY)
    return float(EDGES[ok[-1]]) if ok.size else 0.0
