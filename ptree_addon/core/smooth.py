"""Smoothed sampling: B-spline reconstructions of a probability tree (paper, section 8).

The urn interpretation. A tree's density f is constant per voxel (per leaf). Warp a sample onto
f, then add ``order`` independent offsets per axis, each uniform in [-w/2, w/2) with w the finest
voxel width on that axis. The sum of o such offsets has the density of o boxes convolved, so the
result is distributed as f convolved with o boxes of width w. Writing f = sum_j c_j box_j, with
c_j the density of voxel j and box_j its indicator, and box * box * ... the centred cardinal
B-spline, the sampled density is

    g(x) = sum_j c_j prod_a R_o((x_a - x_{j,a}) / w_a),                                    (1)

x_j the voxel centres and R_o the unit-integral centred B-spline of degree o: the box (o = 0,
the tree itself), the tent on [-1, 1] (o = 1: multilinear interpolation of the voxel densities
between the voxel centres) and the quadratic B-spline on [-3/2, 3/2] (o = 2: a C1 approximation,
which does not interpolate). Evaluating (1) at a point takes (o + 1)^k voxel densities, from the
tree (``lookup``) or a per-voxel table of it (``voxel_densities``): the density is a sum of basis
functions, as the paper says.

Boundary: reflection. An offset sample that leaves ``bounds`` is mirrored back at the face it
crossed (per axis; offsets never exceed one voxel, so one mirror suffices even for a one-voxel
axis). Mirroring keeps all the mass inside the box, so g stays normalised, and the folded density
is (1) for the grid extended by mirroring at every face (voxel -1 is voxel 0, voxel n is voxel
n - 1, ...), folded back: the kernel is symmetric, so the image of a sample mirrored at a face is
the sample of the mirrored grid. Hence ``density`` folds the tap indices (``fold``) and the
reflected contributions simply add. Near a face the reconstruction therefore has zero slope
across the face (Neumann). The alternatives are worse: clamping piles mass onto the face,
dropping what leaves loses mass (renormalising then depends on the whole grid), and re-drawing
the offset gives a density with a per-voxel acceptance factor and no simple sum like (1).
Mirroring costs two comparisons per axis. A mirrored coordinate that rounds onto ``high``
is put one ulp below it, so every coordinate keeps the voxel convention of ``tree`` (x < high).

Stratification. The offsets are further dimensions of the same uniform point: ``generate`` takes
u (N, k * (1 + order)), the first k columns for the warp and then one block of k per offset, so a
Sobol' point of k + order * k dimensions drives the whole sample. The sum of offsets is not a
monotone function of one uniform, so the smoothed pattern is stratified less well than the
piecewise-constant one (the paper's warning); tests/core/test_smooth.py measures by how much.

Adaptive trees (``tolerance > 0``): the offsets are scaled to the finest voxel, not to the leaf,
everywhere: (1) then holds with c_j the leaf's density at voxel j, one kernel everywhere, and the
smoothing blurs leaf edges by at most one voxel (half a voxel for order 1), not by a leaf's
width: the reconstruction of the same approximation the tree samples at order 0.
"""
from __future__ import annotations

import itertools

import numpy as np

from .descend import Levels, descend
from .errors import PTreeError
from .patterns import ONE_MINUS_EPSILON

ORDERS = (0, 1, 2)
DENSE_MAX_BYTES = 256 << 20      # the largest per-voxel table ``voxel_densities`` builds
_CHUNK = 1 << 16


def check_order(order) -> int:
    """``order`` as an int 0, 1 or 2; anything else (a bool, a float, 3) is a PTreeError."""
    if isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer)) \
            or int(order) not in ORDERS:
        raise PTreeError(f"order must be the integer 0, 1 or 2 (piecewise constant, linear or "
                         f"quadratic B-spline), got {order!r}")
    return int(order)


# --------------------------------------------------------------------------- the 1D kernel
def kernel(t, order: int) -> np.ndarray:
    """R_o(t): the unit-integral centred B-spline of degree ``order`` (box, tent, quadratic)."""
    t = np.abs(np.asarray(t, dtype=np.float64))
    if order == 0:
        return np.where(t < 0.5, 1.0, 0.0)
    if order == 1:
        return np.maximum(1.0 - t, 0.0)
    return np.where(t <= 0.5, 0.75 - t * t, np.where(t < 1.5, 0.5 * (1.5 - t) ** 2, 0.0))


def kernel_cdf(t, order: int) -> np.ndarray:
    """The integral of R_o from -inf to t."""
    t = np.asarray(t, dtype=np.float64)
    if order == 0:
        return np.clip(t + 0.5, 0.0, 1.0)
    a = np.abs(t)
    if order == 1:
        tail = 0.5 * np.maximum(1.0 - a, 0.0) ** 2                 # mass beyond |t|
    else:
        tail = np.where(a <= 0.5, 0.5 - 0.75 * a + a ** 3 / 3.0,
                        np.maximum(1.5 - a, 0.0) ** 3 / 6.0)
    return np.where(t < 0, tail, 1.0 - tail)


def kernel_inverse_cdf(c, order: int) -> np.ndarray:
    """t with kernel_cdf(t) = c, for c in [0, 1]: monotone, so it keeps stratification."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    if order == 0:
        return c - 0.5
    low = c < 0.5
    m = np.where(low, c, 1.0 - c)                 # the tail mass, in [0, 1/2]
    if order == 1:
        a = 1.0 - np.sqrt(2.0 * m)
    else:
        outer = 1.5 - np.cbrt(6.0 * m)            # tail (1.5 - a)^3 / 6 for |t| >= 1/2
        # inner: 0.5 - 0.75 a + a^3 / 3 = m, the root in [0, 1/2] of a^3 - 9a/4 + 3(1/2 - m) = 0
        # (trigonometric form), polished by one Newton step
        q = 3.0 * (0.5 - m)
        theta = np.arccos(np.clip(-4.0 * q / (3.0 * np.sqrt(3.0)), -1.0, 1.0))
        inner = np.sqrt(3.0) * np.cos((theta - 2.0 * np.pi) / 3.0)
        f = 0.5 - 0.75 * inner + inner ** 3 / 3.0 - m
        slope = inner * inner - 0.75
        with np.errstate(invalid="ignore", divide="ignore"):
            inner = np.where(slope < 0, inner - f / slope, inner)
        a = np.where(m >= 1.0 / 6.0, np.clip(inner, 0.0, 0.5), np.maximum(outer, 0.5))
    return np.where(low, -a, a)


def fold(j, n: int) -> np.ndarray:
    """Voxel index j of the grid mirrored at both faces (period 2n) back to 0 .. n-1."""
    m = np.mod(j, 2 * n)
    return np.where(m < n, m, 2 * n - 1 - m)


def taps(s, n: int, order: int):
    """The voxels (folded) and weights of (1) on one axis, at voxel-centre coordinates ``s``
    (s = j at the centre of voxel j): ``order + 1`` pairs (index array, weight array)."""
    s = np.asarray(s, dtype=np.float64)
    if order == 1:
        j0 = np.floor(s)
        t = s - j0
        j0 = j0.astype(np.int64)
        return [(fold(j0, n), 1.0 - t), (fold(j0 + 1, n), t)]
    jc = np.floor(s + 0.5)
    d = s - jc
    jc = jc.astype(np.int64)
    return [(fold(jc - 1, n), 0.5 * (0.5 - d) ** 2), (fold(jc, n), 0.75 - d * d),
            (fold(jc + 1, n), 0.5 * (0.5 + d) ** 2)]


def _centre_coordinate(tree, a: int, xa):
    return (np.asarray(xa, dtype=np.float64) - tree.bounds[a, 0]) / tree._width[a] - 0.5


# ------------------------------------------------------------------------------- densities
def _inner(tree) -> np.ndarray:
    """Per node: is it internal (cached on the tree, built on first use)."""
    inner = tree._smooth_cache.get("inner")
    if inner is None:
        inner = ~np.isnan(tree._levels.threshold)
        tree._smooth_cache["inner"] = inner
    return inner


def lookup(lv: Levels, inner: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Leaf densities at voxel indices ``idx`` (k, N), all inside the grid.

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


def voxel_densities(tree):
    """The tree's density per voxel as a flat array, or None where that would cost too much.

    ``density`` needs (order + 1)^k voxel densities per point. A descent costs one random gather
    per level (21 levels for 128^3: ~0.18 s per million lookups here), a flat table one gather.
    An exact tree holds about 40 bytes per voxel (two nodes of threshold, child and value), so an
    8-byte table adds ~20%; it is built (once, by ``lookup``) only while it is at most half the
    tree's own bytes and under DENSE_MAX_BYTES, so a compressed adaptive tree or a huge grid keeps
    the descent. Same leaf values either way: the result does not depend on the choice.
    """
    if "dense" in tree._smooth_cache:
        return tree._smooth_cache["dense"]
    size = int(np.prod(tree._n))
    dense = None
    if 8 * size <= min(tree._levels.nbytes // 2, DENSE_MAX_BYTES):
        inner = _inner(tree)
        dense = np.empty(size)
        step = 1 << 20
        for s in range(0, size, step):
            flat = np.arange(s, min(size, s + step), dtype=np.int64)
            idx = np.array(np.unravel_index(flat, tree.shape), dtype=np.int64)
            dense[s:s + flat.size] = lookup(tree._levels, inner, idx)
        tree._smooth_cache.pop("inner")            # only the descent needs it
    tree._smooth_cache["dense"] = dense
    return dense


def density(tree, x: np.ndarray, order: int) -> np.ndarray:
    """(1) with reflection at the faces, at checked points ``x`` (N, k); 0 outside the box.

    In chunks of points, so the (order + 1) * k tap arrays stay in cache and memory stays flat.
    """
    out = np.empty(x.shape[0])
    for s in range(0, x.shape[0], _CHUNK):
        out[s:s + _CHUNK] = _density_chunk(tree, x[s:s + _CHUNK], order)
    return out


def _density_chunk(tree, x: np.ndarray, order: int) -> np.ndarray:
    k = tree.k
    n_pts = x.shape[0]
    inside = np.all((x >= tree.bounds[:, 0]) & (x <= tree.bounds[:, 1]), axis=1)
    xin = np.where(inside[:, None], x, tree.bounds[:, 0])        # any point: masked below
    per_axis = [taps(_centre_coordinate(tree, a, xin[:, a]), int(tree._n[a]), order)
                for a in range(k)]
    dense = voxel_densities(tree)
    total = np.zeros(n_pts)
    if dense is not None:
        strides = np.cumprod((list(tree.shape[1:]) + [1])[::-1])[::-1]
        per_axis = [[(j * int(strides[a]), wgt) for j, wgt in taps_a]
                    for a, taps_a in enumerate(per_axis)]
        for combo in itertools.product(range(order + 1), repeat=k):
            flat, weight = per_axis[0][combo[0]]
            weight = weight.copy()
            for a in range(1, k):
                j, wgt = per_axis[a][combo[a]]
                flat = flat + j
                weight *= wgt
            total += weight * dense[flat]
        return np.where(inside, total, 0.0)
    idx = np.empty((k, n_pts), dtype=np.int64)
    for combo in itertools.product(range(order + 1), repeat=k):
        weight = np.ones(n_pts)
        for a, c in enumerate(combo):
            idx[a] = per_axis[a][c][0]
            weight *= per_axis[a][c][1]
        total += weight * lookup(tree._levels, _inner(tree), idx)
    return np.where(inside, total, 0.0)


def layer_mixture(tree, coords: dict, order: int):
    """Fixed axes {axis: world coordinate} -> [(fixed voxel indices, kernel weight)] of (1).

    The plane x_F = coords lies between voxel-centre layers; the smoothed density on it is the
    weighted sum over the neighbouring layers (folded at the faces, duplicates merged) of each
    layer's free-axis density. Only positive weights are kept, in a fixed (sorted) order.
    """
    per_axis = []
    for a, c in sorted(coords.items()):
        merged: dict = {}
        for j, wgt in taps(_centre_coordinate(tree, a, c), int(tree._n[a]), order):
            if wgt > 0:
                merged[int(j)] = merged.get(int(j), 0.0) + float(wgt)
        per_axis.append([(a, j, wgt) for j, wgt in sorted(merged.items())])
    out = []
    for combo in itertools.product(*per_axis):
        out.append(({a: j for a, j, _ in combo}, float(np.prod([wgt for _, _, wgt in combo]))))
    return out


# -------------------------------------------------------------------------------- sampling
def offset(tree, x: np.ndarray, u: np.ndarray, axes, order: int) -> None:
    """Add ``order`` uniform offsets of one voxel width to ``x`` on ``axes``, in place, and
    mirror what leaves the box at the face it crossed.

    ``u`` holds ``order`` blocks of len(axes) columns: offset i of axes[m] is
    (u[:, i * len(axes) + m] - 1/2) * w.
    """
    axes = list(axes)
    d = len(axes)
    for m, a in enumerate(axes):
        s = np.zeros(x.shape[0])
        for i in range(order):
            s += u[:, i * d + m] - 0.5
        low, high = (float(b) for b in tree.bounds[a])
        xa = x[:, a] + s * tree._width[a]
        xa = np.where(xa < low, low + (low - xa), xa)
        xa = np.where(xa > high, high - (xa - high), xa)
        x[:, a] = np.clip(xa, low, np.nextafter(high, -np.inf))


def split_uniform(u0: np.ndarray, probs: np.ndarray):
    """Pick a component per sample from one uniform and rescale that uniform within it.

    Inverse CDF over ``probs``: the uniform's strata map to the components in order and what is
    left of it is again uniform in [0, 1) within its component, so one dimension does both jobs.
    """
    cdf = np.cumsum(probs)
    cdf /= cdf[-1]
    cdf[-1] = 1.0
    pick = np.minimum(np.searchsorted(cdf, u0, side="right"), probs.size - 1)
    start = np.where(pick > 0, cdf[pick - 1], 0.0)
    width = np.maximum(cdf[pick] - start, np.finfo(np.float64).tiny)
    rest = np.clip((u0 - start) / width, 0.0, ONE_MINUS_EPSILON)
    return pick, rest


def slab(tree, u, axis: int, lo: float, hi: float, order: int):
    """Sample the smoothed density (1) restricted to the slab lo <= x[axis] <= hi, exactly.

    By (1) the restricted density is a mixture over the (extended, folded) voxel layers L of the
    axis: the layer's plane mass m_L times R_o((x_axis - x_L) / w) on the slab, times the layer's
    own smoothed free-axis density. So: pick L by its mass inside the slab and x_axis within it
    by the kernel's inverse CDF (both from ``u[:, 0]``, see ``split_uniform``), draw the free axes
    from L's plane tree (``u[:, 1:1 + d]``) and add their offsets (the remaining d * order
    columns). Returns x, the joint density (1) at x and the slab's mass (divide the first by the
    second for the density of the restricted distribution).
    """
    order = check_order(order)
    k = tree.k
    free = [b for b in range(k) if b != axis]
    if not free:
        raise PTreeError("a slab needs a grid of 2 or more dimensions")
    d = len(free)
    u = tree._check_u(u, 1 + d * (1 + order))
    low, high = (float(b) for b in tree.bounds[axis])
    lo, hi = max(float(lo), low), min(float(hi), high)
    if not lo < hi:
        raise PTreeError(f"the slab [{lo!r}, {hi!r}] on axis {axis} is empty")
    w = float(tree._width[axis])
    n = int(tree._n[axis])
    s_lo = (lo - low) / w - 0.5
    s_hi = (hi - low) / w - 0.5
    reach = 0.5 * (order + 1)
    layers = np.arange(int(np.floor(s_lo - reach)), int(np.ceil(s_hi + reach)) + 1)
    c_lo = kernel_cdf(s_lo - layers, order)
    c_hi = kernel_cdf(s_hi - layers, order)
    marg = np.array([tree._plane({axis: int(j)})[1] for j in fold(layers, n)])
    mass = marg * w * (c_hi - c_lo)
    keep = mass > 0
    layers, c_lo, c_hi, mass = layers[keep], c_lo[keep], c_hi[keep], mass[keep]
    total = float(mass.sum())
    if not total > 0:
        raise PTreeError(f"the slab [{lo!r}, {hi!r}] on axis {axis} holds no mass: move or "
                         "widen it to where the importance is positive")
    pick, rest = split_uniform(u[:, 0], mass)
    t = kernel_inverse_cdf(c_lo[pick] + rest * (c_hi[pick] - c_lo[pick]), order)
    x = np.empty((u.shape[0], k))
    x[:, axis] = np.clip(low + (layers[pick] + 0.5 + t) * w, lo,
                         min(hi, float(np.nextafter(high, -np.inf))))
    for i in np.unique(pick):
        rows = np.flatnonzero(pick == i)
        lv, _ = tree._plane({axis: int(fold(layers[i], n))})
        urows = np.full((k, rows.size), 0.5)
        urows[free] = u[rows, 1:1 + d].T
        node, corner, y = descend(lv, urows)
        x[rows[:, None], free] = tree._positions(lv, node, corner, y, free)[:, free]
    offset(tree, x, u[:, 1 + d:], free, order)
    return x, density(tree, x, order), total
