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

Stratification: one uniform per axis does both jobs. The warp puts a sample uniformly inside
its voxel j (chosen with probability c_j times the voxel's volume); its position y in [0, 1) inside
the voxel is uniform and independent of j, so x_j + w K_o^{-1}(y), with K_o the CDF of R_o, is
distributed as c_j R_o about voxel j, i.e. as (1) (``spread``). K_o^{-1} is monotone, so a
stratified u stays stratified through the smoothing: no extra dimensions, unlike adding ``order``
independent uniform offsets (a sum of uniforms is not a monotone map of one stratified
coordinate, the paper's warning, which cost most of Sobol's advantage: tests/core/test_smooth.py
measures both).

Adaptive trees (``tolerance > 0``): the kernel is scaled to the finest voxel, not to the leaf,
everywhere: (1) then holds with c_j the leaf's density at voxel j, one kernel everywhere, and the
smoothing blurs leaf edges by at most one voxel (half a voxel for order 1), not by a leaf's
width: the reconstruction of the same approximation the tree samples at order 0.
"""
from __future__ import annotations

import itertools

import numpy as np

from . import checks
from .bspline import kernel, kernel_cdf, kernel_inverse_cdf, taps  # noqa: F401 (smooth.kernel*)
from .descend import lookup
from .errors import EmptySlabError, PTreeError
from .layers import draw, slab_arguments
from .patterns import ONE_MINUS_EPSILON
from .voxel_box import fold  # noqa: F401 (smooth.fold)

ORDERS = (0, 1, 2)
_CHUNK = 1 << 16


def check_order(order) -> int:
    """``order`` as an int 0, 1 or 2; anything else (a bool, a float, 3) is a PTreeError."""
    if isinstance(order, (bool, np.bool_)) or not isinstance(order, (int, np.integer)) \
            or int(order) not in ORDERS:
        raise PTreeError(f"order must be the integer 0, 1 or 2 (piecewise constant, linear or "
                         f"quadratic B-spline), got {order!r}")
    return int(order)


# ------------------------------------------------------------------------------- densities
def voxel_densities(tree):
    """The tree's density at flat voxel indices, as a function, or None where that needs the
    tree's descent.

    ``density`` needs (order + 1)^k voxel densities per point. An exact tree's density at a
    voxel is the grid's value over the build's normaliser (``Levels.grid_exact``), one gather;
    an adaptive tree's comes from its leaves (``lookup``, a walk through the bands). Same leaf
    values either way: the result does not depend on the choice.
    """
    lv = tree.levels
    return lv.voxel_values if lv.grid_exact else None


def density(tree, x: np.ndarray, order: int) -> np.ndarray:
    """(1) with reflection at the faces, at checked points ``x`` (N, k); 0 outside the box.

    In chunks of points, so the (order + 1) * k tap arrays stay in cache and memory stays flat.
    """
    out = np.empty(x.shape[0])
    for s in range(0, x.shape[0], _CHUNK):
        out[s:s + _CHUNK] = _density_chunk(tree, x[s:s + _CHUNK], order)
    return out


def _density_chunk(tree, x: np.ndarray, order: int) -> np.ndarray:
    box = tree.box
    k = box.k
    n_pts = x.shape[0]
    inside = box.inside(x)
    xin = np.where(inside[:, None], x, box.bounds[:, 0])        # any point: masked below
    per_axis = [taps(box.centre_coordinate(a, xin[:, a]), int(box.n[a]), order)
                for a in range(k)]
    dense = voxel_densities(tree)
    total = np.zeros(n_pts)
    if dense is not None:
        strides = np.cumprod((list(box.shape[1:]) + [1])[::-1])[::-1]
        per_axis = [[(j * int(strides[a]), wgt) for j, wgt in taps_a]
                    for a, taps_a in enumerate(per_axis)]
        value = np.empty(n_pts)
        # the weight of a tap is ((w_0 * w_1) * ...) * w_{k-1}, its voxel the sum of the axes'
        # offsets: the products and sums over the first k - 1 axes are shared by the last
        # axis's taps
        for flat0, weight0 in _prefixes(per_axis[:-1], n_pts):
            for j, wgt in per_axis[-1]:
                if weight0 is None:
                    flat, weight = j, wgt.copy()
                else:
                    flat = flat0 + j
                    weight = np.multiply(weight0, wgt)
                dense(flat, out=value)
                weight *= value
                total += weight
        return np.where(inside, total, 0.0)
    idx = np.empty((k, n_pts), dtype=np.int64)
    for combo in itertools.product(range(order + 1), repeat=k):
        weight = np.ones(n_pts)
        for a, c in enumerate(combo):
            idx[a] = per_axis[a][c][0]
            weight *= per_axis[a][c][1]
        total += weight * lookup(tree.levels, idx)
    return np.where(inside, total, 0.0)


def _prefixes(per_axis, n_pts):
    """(flat offset, weight) over the combinations of the given axes' taps, in
    ``itertools.product`` order; the weight a product in axis order (None for no axis)."""
    if not per_axis:
        yield 0, None
        return
    for combo in itertools.product(*per_axis):
        flat, weight = combo[0][0], combo[0][1].copy()
        for j, wgt in combo[1:]:
            flat = flat + j
            weight *= wgt
        yield flat, weight


def layer_mixture(tree, coords: dict, order: int):
    """Fixed axes {axis: world coordinate} -> [(fixed voxel indices, kernel weight)] of (1).

    The plane x_F = coords lies between voxel-centre layers; the smoothed density on it is the
    weighted sum over the neighbouring layers (folded at the faces, duplicates merged) of each
    layer's free-axis density. Only positive weights are kept, in a fixed (sorted) order.
    """
    box = tree.box
    per_axis = []
    for a, c in sorted(coords.items()):
        merged: dict = {}
        for j, wgt in taps(box.centre_coordinate(a, c), int(box.n[a]), order):
            if wgt > 0:
                merged[int(j)] = merged.get(int(j), 0.0) + float(wgt)
        per_axis.append([(a, j, wgt) for j, wgt in sorted(merged.items())])
    out = []
    for combo in itertools.product(*per_axis):
        out.append(({a: j for a, j, _ in combo}, float(np.prod([wgt for _, _, wgt in combo]))))
    return out


# -------------------------------------------------------------------------------- sampling
_EDGE = 2.0 ** -40      # in voxel widths: far below any visible distance, far above rounding


def spread(tree, x: np.ndarray, axes, order: int) -> None:
    """Turn order-0 samples ``x`` into samples of (1), in place, on ``axes``: per axis the
    sample's position y inside its (finest) voxel goes through the kernel's inverse CDF about
    the voxel's centre, and what leaves the box is mirrored back at the face it crossed.

    Exact whatever the leaf sizes: inside a leaf the order-0 density is constant, so given its
    voxel the sample's y is uniform in [0, 1). The result stays strictly inside the kernel's
    support: at its very edge the sample's own voxel has weight 0, and next to an empty voxel the
    sample would get pdf 0; what moves is a set of measure zero (y exactly 0). In chunks, with
    the buffers reused: a pass over a fresh 8 MB array costs more than the arithmetic."""
    box = tree.box
    edge = 0.5 * (order + 1) - _EDGE
    n_pts = x.shape[0]
    if n_pts == 0:
        return
    m = min(n_pts, _SPREAD_CHUNK)
    col, j, t, tmp = (np.empty(m) for _ in range(4))
    for a in axes:
        low, w, n = float(box.bounds[a, 0]), float(box.width[a]), int(box.n[a])
        high = float(box.bounds[a, 1])
        top = float(np.nextafter(high, -np.inf))
        for s0 in range(0, n_pts, m):
            e = min(s0 + m, n_pts)
            c, jj, tt, tm = col[:e - s0], j[:e - s0], t[:e - s0], tmp[:e - s0]
            np.subtract(x[s0:e, a], low, out=c)
            c /= w                                     # voxel coordinate: voxel j is [j, j + 1)
            np.floor(c, out=jj)
            np.clip(jj, 0.0, float(n - 1), out=jj)
            c -= jj                                    # y, uniform in [0, 1) given j
            np.clip(c, 0.0, ONE_MINUS_EPSILON, out=c)
            tt[:] = kernel_inverse_cdf(c, order)        # monotone: keeps the strata
            np.clip(tt, -edge, edge, out=tt)
            jj += 0.5
            jj += tt
            jj *= w
            jj += low
            # mirror at the face crossed (never more than one voxel out), then below high
            np.subtract(low, jj, out=tm)              # mirrored: low + (low - x)
            tm += low
            np.copyto(jj, tm, where=jj < low)
            np.subtract(jj, high, out=tm)
            np.subtract(high, tm, out=tm)              # high - (x - high)
            np.copyto(jj, tm, where=jj > high)
            np.clip(jj, low, top, out=jj)
            x[s0:e, a] = jj


_SPREAD_CHUNK = 1 << 14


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


def unify(tree, u, fixed, exact: bool, order: int, with_pdf: bool = True):
    """``ProbabilityTree.unify`` for ``order`` 1 or 2 (the contract is documented there)."""
    fixed_idx, f = checks.fixed(fixed, tree.box)
    k = tree.k
    free = [a for a in range(k) if a not in fixed_idx]
    d = len(free)
    if not exact:
        raise PTreeError(f"order={order} needs exact=True: the smoothed conditional mixes "
                         "the neighbouring layers by their plane masses, which only the "
                         "restricted (exact) trees provide")
    try:
        arr = np.asarray(u, dtype=np.float64)
    except (TypeError, ValueError):
        raise PTreeError(f"u must be an (N, {d}) or (N, {k}) array of numbers") from None
    if arr.ndim == 2 and d < k and arr.shape[1] == k:
        arr = arr[:, free]
    if not free:                       # nothing to draw: N copies of the point
        x = np.tile(f, (arr.shape[0] if arr.ndim else 0, 1))
        return x, density(tree, x, order)
    if arr.ndim == 2 and arr.shape[1] != d:
        also = f", or (N, {k}) with the fixed axes' columns ignored" if d < k else ""
        raise PTreeError(f"u must have shape (N, {d}) for {d} free axes (one uniform per free "
                         f"axis, for every order){also}; got {arr.shape}")
    uf = checks.uniforms(arr, d)
    if not fixed_idx:
        return tree.generate(uf, order=order)
    layers = []
    for idx, weight in layer_mixture(tree, {a: f[a] for a in fixed_idx}, order):
        lv, marg = tree.plane(idx)
        if weight * marg > 0:
            layers.append((lv, weight * marg))
    if not layers:
        raise PTreeError(checks.zero_plane_message(f))
    pick, rest = split_uniform(uf[:, 0], np.array([m for _, m in layers]))
    x = np.empty((uf.shape[0], k))
    warp = uf.copy()
    warp[:, 0] = rest                  # the first free uniform, rescaled within its layer
    draw(tree.box, lambda i: layers[i][0], pick, warp, free, x)
    for a in fixed_idx:
        x[:, a] = f[a]
    spread(tree, x, free, order)
    return x, density(tree, x, order) if with_pdf else None


def slab(tree, u, axis: int, lo: float, hi: float, order: int):
    """Sample the smoothed density (1) restricted to the slab lo <= x[axis] <= hi, exactly.

    By (1) the restricted density is a mixture over the (extended, folded) voxel layers L of the
    axis: the layer's plane mass m_L times R_o((x_axis - x_L) / w) on the slab, times the layer's
    own smoothed free-axis density. So: pick L by its mass inside the slab and x_axis within it
    by the kernel's inverse CDF (both from ``u[:, 0]``, see ``split_uniform``), draw the free axes
    from L's plane tree (``u[:, 1:]``) and ``spread`` them. Returns x, the joint density (1) at
    x and the slab's mass (divide the first by the second for the density of the restricted
    distribution). ``ProbabilityTree.slab`` is the
    entry point for every order.
    """
    order = check_order(order)
    box = tree.box
    axis, free, u, lo, hi = slab_arguments(box, u, axis, lo, hi, order)
    low, high = (float(b) for b in box.bounds[axis])
    w = float(box.width[axis])
    n = int(box.n[axis])
    s_lo = (lo - low) / w - 0.5
    s_hi = (hi - low) / w - 0.5
    reach = 0.5 * (order + 1)
    layers = np.arange(int(np.floor(s_lo - reach)), int(np.ceil(s_hi + reach)) + 1)
    c_lo = kernel_cdf(s_lo - layers, order)
    c_hi = kernel_cdf(s_hi - layers, order)
    marg = np.array([tree.plane({axis: int(j)})[1] for j in fold(layers, n)])
    mass = marg * w * (c_hi - c_lo)
    keep = mass > 0
    layers, c_lo, c_hi, mass = layers[keep], c_lo[keep], c_hi[keep], mass[keep]
    total = float(mass.sum())
    if not total > 0:
        raise EmptySlabError(axis, lo, hi)
    pick, rest = split_uniform(u[:, 0], mass)
    t = kernel_inverse_cdf(c_lo[pick] + rest * (c_hi[pick] - c_lo[pick]), order)
    x = np.empty((u.shape[0], box.k))
    x[:, axis] = np.clip(low + (layers[pick] + 0.5 + t) * w, lo, min(hi, box.below_high(axis)))
    draw(box, lambda i: tree.plane({axis: int(fold(layers[i], n))})[0], pick, u[:, 1:],
         free, x)
    spread(tree, x, free, order)
    return x, density(tree, x, order), total
