"""Smoothed sampling (order 1 and 2): histograms against the grid convolved with one and two
boxes and folded at the faces, pdf == density, samples in bounds, the smoothed conditional on a
plane and in a slab, nesting, order 0 untouched, bad orders.

The targets are computed here independently of ``ptree_addon.core.smooth``: a sample drawn in
voxel j (voxel units) sits at j - order/2 + (sum of order + 1 uniforms), an Irwin-Hall variable,
whose CDF and density are exact polynomials; reflection is applied by folding the *bins* (the
mass that lands at p < 0 is counted at -p, at p > n at 2n - p), not the voxel indices as the
implementation does. Histograms use the 'random' pattern and the chi-square bound of stats.py.
"""
import hashlib
import math

import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError, smooth
from ptree_addon.core.patterns import sobol_points

from .stats import assert_chi_square, total_variation


# ----------------------------------------------------------------------- the reference model
def irwin_hall_cdf(x, m):
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, m)
    out = np.zeros_like(x)
    for i in range(m + 1):
        out += (-1) ** i * math.comb(m, i) * np.where(x > i, (x - i) ** m, 0.0)
    return np.clip(out / math.factorial(m), 0.0, 1.0)


def irwin_hall_pdf(x, m):
    x = np.asarray(x, dtype=np.float64)
    out = np.zeros_like(x)
    for i in range(m + 1):
        out += (-1) ** i * math.comb(m, i) * np.where(x > i, (x - i) ** (m - 1), 0.0)
    return np.where((x >= 0) & (x <= m), out / math.factorial(m - 1), 0.0)


def transfer(edges, n, order):
    """(bins, n): mass of voxel j's smoothed, reflected sample in each bin (voxel units)."""
    m = order + 1
    j = np.arange(n)[None, :]
    lo, hi = np.asarray(edges[:-1])[:, None], np.asarray(edges[1:])[:, None]

    def mass(a, b):
        return irwin_hall_cdf(b - j + order / 2, m) - irwin_hall_cdf(a - j + order / 2, m)
    return mass(lo, hi) + mass(-hi, -lo) + mass(2 * n - hi, 2 * n - lo)


def kernel_reflected(q, n, order):
    """(N, n): density at q (voxel units) of voxel j's smoothed, reflected sample."""
    q = np.asarray(q, dtype=np.float64)[:, None]
    j = np.arange(n)[None, :]
    m = order + 1
    return sum(irwin_hall_pdf(img - j + order / 2, m) for img in (q, -q, 2 * n - q))


def contract(p, mats):
    """sum_j p_j prod_a mats[a][b_a, j_a]: apply one matrix per axis."""
    out = p
    for a, mat in enumerate(mats):
        out = np.moveaxis(np.tensordot(mat, out, axes=([1], [a])), 0, a)
    return out


def sub_edges(n, sub):
    return np.arange(n * sub + 1) / sub


def reference_density(p, bounds, x, order):
    """The smoothed, reflected density at world points x, for voxel probabilities p."""
    shape = p.shape
    w = (bounds[:, 1] - bounds[:, 0]) / np.array(shape)
    q = (x - bounds[:, 0]) / w
    # contract one axis at a time, keeping the point axis first after the first contraction
    mats = [kernel_reflected(q[:, a], shape[a], order) for a in range(len(shape))]
    out = np.tensordot(mats[0], p, axes=([1], [0]))                  # (N, n1, ..., )
    for a in range(1, len(shape)):
        out = np.einsum("ij,ij...->i...", mats[a], out)
    return out / np.prod(w)


def sub_bin_counts(x, bounds, shape, sub):
    w = (bounds[:, 1] - bounds[:, 0]) / np.array(shape)
    idx = np.floor((x - bounds[:, 0]) / w * sub).astype(np.int64)
    idx = np.clip(idx, 0, np.array(shape) * sub - 1)
    fine = tuple(int(n) * sub for n in shape)
    return np.bincount(np.ravel_multi_index(tuple(idx.T), fine), minlength=int(np.prod(fine)))


def random_grid(shape, seed, zero_fraction=0.25):
    rng = np.random.default_rng(seed)
    g = rng.random(shape) ** 2
    g[rng.random(shape) < zero_fraction] = 0.0
    g.reshape(-1)[0] = 1.0
    return g


def box(k):
    return np.array([[-1.0 - 0.5 * a, 2.0 + a] for a in range(k)])


# ------------------------------------------------------------------------------ histograms
@pytest.mark.parametrize("shape", [(9,), (6, 5), (1, 7), (5, 4, 3)])
@pytest.mark.parametrize("order", [1, 2])
def test_histogram_matches_grid_convolved_with_boxes(shape, order):
    """4 sub-bins per voxel against the exact mass of the grid convolved with ``order`` boxes
    and folded at the faces; also pdf == density(x, order) == the reference density."""
    k = len(shape)
    g = random_grid(shape, seed=10 * k + order + sum(shape))
    bounds = box(k)
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    x, pdf = tree.sample(200_000, seed=order, pattern="random", order=order, return_pdf=True)
    assert np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    p = g / g.sum()
    sub = 4
    target = contract(p, [transfer(sub_edges(n, sub), n, order) for n in shape])
    assert abs(target.sum() - 1.0) < 1e-12
    assert_chi_square(sub_bin_counts(x, bounds, shape, sub), target / target.sum(),
                      f"shape {shape} order {order}")
    np.testing.assert_array_equal(pdf, tree.density(x, order=order))
    ref = reference_density(p, bounds, x[:2000], order)
    np.testing.assert_allclose(pdf[:2000], ref, rtol=1e-9, atol=1e-12 * ref.max())


@pytest.mark.parametrize("order", [1, 2])
def test_density_integrates_to_one_and_tent_interpolates(order):
    """Gauss-Legendre on half-voxel cells, where (1) is a polynomial: exact to rounding."""
    g = random_grid((5, 3), seed=2)
    bounds = np.array([[0.0, 2.5], [-1.0, 0.5]])
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    gl, gw = np.polynomial.legendre.leggauss(3)
    axes, weights = [], []
    for a, n in enumerate(g.shape):
        cells = np.arange(2 * n + 1) / 2 * (bounds[a, 1] - bounds[a, 0]) / n + bounds[a, 0]
        lo, hi = cells[:-1, None], cells[1:, None]
        axes.append(((lo + hi) / 2 + (hi - lo) / 2 * gl).ravel())
        weights.append(((hi - lo) / 2 * gw).ravel())
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 2)
    wts = np.outer(*weights).ravel()
    assert abs(float(tree.density(pts, order=order) @ wts) - 1.0) < 1e-12
    centres = np.stack(np.meshgrid(*[(np.arange(n) + 0.5) / n * (b[1] - b[0]) + b[0]
                                     for n, b in zip(g.shape, bounds)], indexing="ij"),
                       -1).reshape(-1, 2)
    if order == 1:     # the tent reconstruction passes through the voxel densities
        np.testing.assert_allclose(tree.density(centres, order=1), tree.density(centres),
                                   rtol=1e-12)
    assert tree.density([[2.6, 0.0], [1.0, -1.01]], order=order).tolist() == [0.0, 0.0]


@pytest.mark.parametrize("order", [1, 2])
def test_a_one_voxel_axis_is_constant_along_it(order):
    """Mirrored at both faces, a one-voxel axis repeats its voxel forever, so (1) is constant
    along it: the 3D density with a middle axis of one voxel is the 2D density of the other two
    over that axis's extent, at any coordinate on it (an independent check of the folding there,
    which the taps of a one-voxel axis reach by the general branch of ``fold``)."""
    g2 = random_grid((4, 3), seed=5)
    flat = ProbabilityTree.from_grid(g2, bounds=[[0.0, 2.0], [-1.0, 0.5]])
    thin = ProbabilityTree.from_grid(g2[:, None, :], bounds=[[0.0, 2.0], [3.0, 3.25], [-1.0, 0.5]])
    pts = np.random.default_rng(4).random((200, 2)) * [2.0, 1.5] + [0.0, -1.0]
    want = flat.density(pts, order=order) / 0.25
    for y in (3.0, 3.01, 3.125, 3.24):
        got = thin.density(np.c_[pts[:, 0], np.full(200, y), pts[:, 1]], order=order)
        np.testing.assert_allclose(got, want, rtol=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_adaptive_leaves_smooth_with_the_finest_voxel(order):
    """tolerance > 0: the samples follow the *tree's* density convolved at voxel width."""
    g = np.random.default_rng(3).random((16, 12)) + 1.0
    g[:4, :4] = 6.0
    tree = ProbabilityTree.from_grid(g, tolerance=0.1)
    assert tree.n_leaves < g.size
    centres = np.stack(np.meshgrid(*[(np.arange(n) + 0.5) / n for n in g.shape],
                                   indexing="ij"), -1).reshape(-1, 2)
    p = (tree.density(centres) / g.size).reshape(g.shape)
    x, pdf = tree.sample(150_000, seed=4, pattern="random", order=order, return_pdf=True)
    target = contract(p, [transfer(sub_edges(n, 4), n, order) for n in g.shape])
    assert_chi_square(sub_bin_counts(x, tree.bounds, g.shape, 4), target / target.sum(),
                      "adaptive")
    np.testing.assert_allclose(pdf, reference_density(p, tree.bounds, x, order), rtol=1e-9)


# ---------------------------------------------------------------------------------- bounds
FACE_GRIDS = {
    "corners": lambda: _corners(),
    "faces": lambda: _faces(),
    "one-voxel axes": lambda: np.arange(1.0, 8.0).reshape(1, 7, 1),
    "single voxel": lambda: np.ones((1, 1, 1)),
}


def _corners():
    g = np.zeros((6, 5, 4))
    g[0, 0, 0], g[-1, -1, -1], g[0, -1, 0] = 1.0, 2.0, 0.5
    return g


def _faces():
    g = np.zeros((4, 8, 3))
    g[0], g[:, -1] = 1.0, 3.0
    return g


@pytest.mark.parametrize("name", list(FACE_GRIDS))
@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("pattern", ["random", "jitter", "sobol"])
def test_samples_stay_in_bounds_where_the_mass_is_at_the_faces(name, order, pattern):
    g = FACE_GRIDS[name]()
    bounds = np.array([[-3.0, -2.0], [10.0, 10.5], [0.0, 1e-3]])
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    x, pdf = tree.sample(20_000, seed=7, pattern=pattern, order=order, return_pdf=True)
    assert not np.isnan(x).any()
    assert np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    assert np.all(pdf > 0)
    np.testing.assert_array_equal(pdf, tree.density(x, order=order))
    # u at the very ends: at the ends of the kernel's support, mirrored at the faces
    for v in (0.0, float(np.nextafter(1.0, 0.0)), 1.0):
        xe, pe = tree.generate(np.full((3, 3), v), order=order)
        assert np.all(xe >= bounds[:, 0]) and np.all(xe < bounds[:, 1]) and np.all(pe > 0)


def test_reflection_keeps_mass_at_a_face():
    """1D, all mass in the first voxel [0, 1) (voxel units): with order 1 the unreflected
    sample is a tent on [-1/2, 3/2]; the 1/8 below 0 is mirrored into [0, 1/2], so the three
    half-voxels hold 1/2, 3/8 and 1/8, nothing is lost and nothing piles up on the face."""
    g = np.zeros(8)
    g[0] = 1.0
    tree = ProbabilityTree.from_grid(g)
    x = tree.sample(100_000, seed=1, pattern="random", order=1)[:, 0] * 8     # voxel units
    assert np.all(x >= 0) and np.all(x < 1.5)
    ref = transfer(np.array([0.0, 0.5, 1.0, 1.5]), 8, 1)[:, 0]
    np.testing.assert_allclose(ref, [0.5, 0.375, 0.125], rtol=1e-12)
    assert_chi_square(np.histogram(x, bins=[0, 0.5, 1.0, 1.5])[0], ref)


# ------------------------------------------------------------------------------------ unify
def conditional_target(p, fixed_axis, q_fixed, order, sub):
    """Sub-bin probabilities of the smoothed conditional on the plane (fixed at q_fixed voxel
    units), and the plane's weight per voxel layer."""
    n = p.shape[fixed_axis]
    layer_w = kernel_reflected(np.array([q_fixed]), n, order)[0]           # (n,)
    plane = np.tensordot(layer_w, p, axes=([0], [fixed_axis]))
    free_shape = plane.shape
    t = contract(plane, [transfer(sub_edges(m, sub), m, order) for m in free_shape])
    return t, float(np.sum(layer_w * np.sum(p, axis=tuple(b for b in range(p.ndim)
                                                              if b != fixed_axis))))


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("axis, q", [(0, 2.8), (1, 0.15), (2, 3.9), (2, 2.5)])
def test_unify_matches_the_smoothed_conditional(order, axis, q):
    """q in voxel units: between centres, within half a voxel of a face (reflection on the
    fixed axis), on a voxel boundary."""
    shape = (6, 5, 4)
    g = random_grid(shape, seed=20 + axis)
    bounds = box(3)
    tree = ProbabilityTree.from_grid(g, bounds=bounds)
    w = (bounds[:, 1] - bounds[:, 0]) / np.array(shape)
    fixed = np.full(3, np.nan)
    fixed[axis] = bounds[axis, 0] + q * w[axis]
    free = [a for a in range(3) if a != axis]
    u = np.random.default_rng(11).random((100_000, 2))
    x, pdf = tree.unify(u, fixed, order=order)
    assert np.all(x[:, axis] == fixed[axis])
    assert np.all(x >= bounds[:, 0]) and np.all(x < bounds[:, 1])
    p = g / g.sum()
    target, marg_units = conditional_target(p, axis, q, order, 4)
    counts = sub_bin_counts(x[:, free], bounds[free], [shape[a] for a in free], 4)
    assert_chi_square(counts, target / target.sum(), f"unify axis {axis} q {q} order {order}")
    np.testing.assert_array_equal(pdf, tree.density(x, order=order))
    # marginal: the smoothed joint integrated over the free axes, so joint / marginal is the
    # conditional; in world units the plane weight is per unit length of the fixed axis
    assert tree.marginal(fixed, order=order) == pytest.approx(marg_units / w[axis], rel=1e-12)
    # and the full-width u (fixed axes' columns ignored) gives the same points
    full = np.zeros((1000, 3))
    full[:, free] = u[:1000]
    np.testing.assert_array_equal(tree.unify(full, fixed, order=order)[0], x[:1000])


def test_unify_two_fixed_axes_in_4d():
    g = random_grid((3, 4, 5, 3), seed=8, zero_fraction=0.1)
    tree = ProbabilityTree.from_grid(g)
    fixed = [np.nan, 0.4, np.nan, 0.05]            # axis 3 within half a voxel of the face
    x, pdf = tree.unify(np.random.default_rng(9).random((80_000, 4)), fixed, order=1)
    assert np.all(x[:, 1] == 0.4) and np.all(x[:, 3] == 0.05)
    p = g / g.sum()
    w1 = kernel_reflected(np.array([0.4 * 4]), 4, 1)[0]
    w3 = kernel_reflected(np.array([0.05 * 3]), 3, 1)[0]
    plane = np.einsum("b,d,abcd->ac", w1, w3, p)
    target = contract(plane, [transfer(sub_edges(n, 4), n, 1) for n in (3, 5)])
    assert_chi_square(sub_bin_counts(x[:, [0, 2]], tree.bounds[[0, 2]], (3, 5), 4),
                      target / target.sum(), "4D")
    np.testing.assert_array_equal(pdf, tree.density(x, order=1))
    assert tree.marginal(fixed, order=1) == pytest.approx(plane.sum() * 4 * 3, rel=1e-12)


def test_smoothed_plane_through_an_empty_layer_is_not_empty():
    g = np.ones((4, 4, 4))
    g[:, :, 1] = 0
    tree = ProbabilityTree.from_grid(g)
    with pytest.raises(PTreeError, match="zero mass"):
        tree.unify(np.full((10, 2), 0.5), [np.nan, np.nan, 0.375])
    x, pdf = tree.unify(np.full((10, 2), 0.5), [np.nan, np.nan, 0.3], order=1)   # tent: layer 0
    assert np.all(pdf > 0) and tree.marginal([np.nan, np.nan, 0.3], order=1) > 0
    # on layer 1's centre the tent sees only layer 1: still empty
    with pytest.raises(PTreeError, match="zero mass"):
        tree.unify(np.full((10, 2), 0.5), [np.nan, np.nan, 0.375], order=1)
    assert tree.marginal([np.nan, np.nan, 0.375], order=1) == 0.0


def test_all_axes_fixed_and_none_fixed():
    tree = ProbabilityTree.from_grid(random_grid((4, 5), seed=1))
    x, pdf = tree.unify(np.zeros((3, 0)), [0.3, 0.9], order=2)
    assert x.tolist() == [[0.3, 0.9]] * 3
    assert pdf[0] == tree.density([[0.3, 0.9]], order=2)[0] == tree.marginal([0.3, 0.9], order=2)
    u = np.random.default_rng(0).random((50, 2))
    np.testing.assert_array_equal(tree.unify(u, [np.nan, np.nan], order=1)[0],
                                  tree.generate(u, order=1)[0])


# ------------------------------------------------------------------------------------- slab
@pytest.mark.parametrize("order", [1, 2])
def test_slab_samples_the_smoothed_density_restricted(order):
    shape = (5, 6, 4)
    g = random_grid(shape, seed=31)
    tree = ProbabilityTree.from_grid(g)                  # unit box: voxel units = x * n
    lo, hi = 0.23, 0.71                                   # axis 1: 1.38 .. 4.26 voxels
    u = np.random.default_rng(5).random((120_000, 3))
    x, joint, total = smooth.slab(tree, u, 1, lo, hi, order)
    assert np.all((x[:, 1] >= lo) & (x[:, 1] <= hi))
    assert np.all(x >= 0) and np.all(x < 1)
    np.testing.assert_array_equal(joint, tree.density(x, order=order))
    p = g / g.sum()
    e1 = np.linspace(lo * 6, hi * 6, 13)
    mats = [transfer(sub_edges(5, 4), 5, order), transfer(e1, 6, order),
            transfer(sub_edges(4, 4), 4, order)]
    target = contract(p, mats)
    assert total == pytest.approx(target.sum(), rel=1e-12)
    xv = x * np.array(shape)
    idx = np.stack([np.floor(xv[:, 0] * 4), np.clip(np.searchsorted(e1, xv[:, 1]) - 1, 0, 11),
                    np.floor(xv[:, 2] * 4)], -1).astype(np.int64)
    counts = np.bincount(np.ravel_multi_index(tuple(idx.T), target.shape),
                         minlength=target.size)
    assert_chi_square(counts, target / target.sum(), f"slab order {order}")


def test_kernel_inverse_cdf_inverts():
    c = np.linspace(0, 1, 1001)
    for order in (0, 1, 2):
        t = smooth.kernel_inverse_cdf(c, order)
        assert np.all(np.diff(t) > 0)
        np.testing.assert_allclose(smooth.kernel_cdf(t, order), c, atol=1e-14)
        # R_o is the Irwin-Hall density of order + 1 uniforms, centred
        np.testing.assert_allclose(smooth.kernel(t, order)[1:-1],
                                   irwin_hall_pdf(t + (order + 1) / 2, order + 1)[1:-1],
                                   atol=1e-12)


# ------------------------------------------------------------------- stratification, nesting
def test_stratification_of_the_smoothed_pattern():
    """Histogram TV at 8^3 bins (the tree's voxels), mean over 8 seeds, each order against its
    own exact target (as test_patterns does for order 0). Measured (+- standard error 0.0006 to
    0.002 at n = 4096, under 0.0007 at 32768), with the smoothing by the kernel's inverse CDF of
    the in-voxel position (``smooth.spread``), and in brackets the independent offsets it
    replaced (u of k * (1 + order) dimensions, a sum of uniforms per axis):

        n       order   random   jitter   sobol            sobol / random
        4096      0     0.137    0.083    0.055            0.40
        4096      1     0.140    0.102    0.084 (0.114)    0.60 (0.80)
        4096      2     0.141    0.111    0.089 (0.116)    0.63 (0.82)
        32768     0     0.048    0.022    0.0098           0.21
        32768     1     0.049    0.033    0.020 (0.026)    0.41 (0.52)
        32768     2     0.049    0.035    0.022 (0.035)    0.45 (0.70)

    Smoothing still costs part of Sobol's advantage (the smoothed sample's bin depends on its
    in-voxel position through a steep map near the kernel's ends, and neighbouring voxels'
    kernels overlap), but no longer through extra dimensions. Required, with margins of several
    standard errors: order 0 keeps its 0.5 x random of test_patterns; smoothed sobol below 0.75 x
    random at 4096 and 0.55 x at 32768 (the offsets gave 0.80-0.82 and 0.52-0.70: they fail
    this), and above 1.4 x the order-0 sobol error (smoothing is not free: 1.5-2.2 x measured).
    """
    g = np.random.default_rng(1).random((8, 8, 8)) + 0.2
    tree = ProbabilityTree.from_grid(g)
    p = g / g.sum()
    tv = {}
    for n in (4096, 32768):
        for order in (0, 1, 2):
            target = p if order == 0 else contract(p, [transfer(sub_edges(8, 1), 8, order)] * 3)
            for pattern in ("random", "sobol"):
                errs = []
                for seed in range(8):
                    x = tree.sample(n, seed=seed, pattern=pattern, order=order)
                    counts = sub_bin_counts(x, tree.bounds, g.shape, 1)
                    errs.append(total_variation(counts, target))
                tv[n, order, pattern] = float(np.mean(errs))
    for n in (4096, 32768):
        assert tv[n, 0, "sobol"] < 0.5 * tv[n, 0, "random"], tv
        for order in (1, 2):
            assert tv[n, order, "sobol"] > 1.4 * tv[n, 0, "sobol"], tv
    for n, ratio in ((4096, 0.75), (32768, 0.55)):
        for order in (1, 2):
            assert tv[n, order, "sobol"] < ratio * tv[n, order, "random"], tv


@pytest.mark.parametrize("order", [1, 2])
def test_sobol_stays_nested(order):
    tree = ProbabilityTree.from_grid(random_grid((9, 4, 6), seed=0))
    big = tree.sample(3000, seed=3, order=order)
    for n in (1, 17, 2999):
        np.testing.assert_array_equal(tree.sample(n, seed=3, order=order), big[:n])
    fixed = [np.nan, 0.41, np.nan]
    big = tree.sample(3000, seed=3, order=order, fixed=fixed)
    np.testing.assert_array_equal(tree.sample(100, seed=3, order=order, fixed=fixed),
                                  big[:100])
    # the pattern is asked for k dimensions for every order: the same point drives it all
    u = sobol_points(3000, 3, seed=3)
    np.testing.assert_array_equal(tree.generate(u, order=order)[0],
                                  tree.sample(3000, seed=3, order=order))


# ------------------------------------------------------------------------ order 0, errors
def _digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()[:16]


# sha256 prefixes of (x, pdf) recorded before smoothing existed (numpy 1.26 and 2.x agree), kept
# through the compact heap; "adaptive" re-recorded when the tolerance became an exact error
# budget (issue 11: the tolerance-0.1 tree now has 213 leaves at error 0.0997, a different tree)
PINNED = {"sample_random": "3050d3c50d48447a", "slice_random": "b087e77933e7a770",
          "sample_jitter": "066c7c66cfdd6240", "slice_jitter": "7a714df388edc78c",
          "sample_sobol": "847d13daf53f5205", "slice_sobol": "96d8582fcc7f419d",
          "adaptive": "e1785ff0b4505157", "generate": "1875826c713d1e7f"}


@pytest.mark.parametrize("explicit", [False, True])
def test_order_0_is_unchanged_bit_for_bit(explicit):
    kw = {"order": 0} if explicit else {}
    g = np.random.default_rng(0).random((9, 4, 6)) ** 2
    t = ProbabilityTree.from_grid(g, bounds=[[-1, 2], [0, 1], [3, 7]])
    got = {}
    for pat in ("random", "jitter", "sobol"):
        got[f"sample_{pat}"] = _digest(*t.sample(1000, seed=5, pattern=pat, return_pdf=True, **kw))
        got[f"slice_{pat}"] = _digest(*t.sample(1000, seed=5, pattern=pat, return_pdf=True,
                                                fixed=[np.nan, 0.3, np.nan], **kw))
    ta = ProbabilityTree.from_grid(g, tolerance=0.1)
    got["adaptive"] = _digest(*ta.sample(1000, seed=6, return_pdf=True, **kw))
    got["generate"] = _digest(*t.generate(np.random.default_rng(1).random((500, 3)), **kw))
    assert got == PINNED


BAD_ORDERS = [True, False, 3, -1, 1.0, "1", None, np.int64(5), np.bool_(True)]


@pytest.mark.parametrize("order", BAD_ORDERS, ids=repr)
def test_bad_orders_raise(order):
    tree = ProbabilityTree.from_grid(np.ones((2, 3)))
    calls = [lambda: tree.generate(np.zeros((1, 2)), order=order),
             lambda: tree.unify(np.zeros((1, 1)), [0.5, np.nan], order=order),
             lambda: tree.sample(4, seed=1, order=order),
             lambda: tree.density([[0.5, 0.5]], order=order),
             lambda: tree.marginal([0.5, np.nan], order=order)]
    for call in calls:
        with pytest.raises(PTreeError, match=r"order must be the integer 0, 1 or 2"):
            call()


def test_good_orders_accept_numpy_integers():
    tree = ProbabilityTree.from_grid(np.ones((2, 3)))
    a = tree.sample(5, seed=1, order=np.int64(1))
    np.testing.assert_array_equal(a, tree.sample(5, seed=1, order=1))


def test_u_width_messages_say_how_many_columns():
    tree = ProbabilityTree.from_grid(np.ones((2, 3, 4)))
    # one uniform per axis for every order (the old offset columns are refused, not ignored)
    for order in (1, 2):
        with pytest.raises(PTreeError, match=r"shape \(N, 3\)"):
            tree.generate(np.zeros((5, 3 * (1 + order))), order=order)
    with pytest.raises(PTreeError, match=r"\(N, 2\) for 2 free axes.*\(N, 3\)"):
        tree.unify(np.zeros((5, 4)), [np.nan, 0.5, np.nan], order=1)
    with pytest.raises(PTreeError, match="exact=True"):
        tree.unify(np.zeros((5, 2)), [np.nan, 0.5, np.nan], order=1, exact=False)
    with pytest.raises(PTreeError, match=r"\[0, 1\]"):
        tree.generate(np.full((2, 3), 1.5), order=1)


def test_lookup_and_table_agree(monkeypatch):
    """density reads an exact tree's voxel densities from the grid and walks the tree otherwise:
    the same leaf values either way, so the same bits."""
    g = random_grid((7, 6, 5), seed=12)
    g[2:4, 2:4, 0:2] = 0.5                               # a constant cell: a leaf above voxels
    a = ProbabilityTree.from_grid(g)
    x = a.sample(3000, seed=2, pattern="random", order=2)
    assert smooth.voxel_densities(a) is not None
    from ptree_addon.core.descend import lookup
    j = np.ascontiguousarray(a.voxel_index(x).T)
    value, level = lookup(a.levels, j, levels=True)      # levels=True always walks the tree
    np.testing.assert_array_equal(value, a.density(x))
    assert (level < a.depth).any()                       # the constant cell's leaf was met
    # the smoothed density from walked voxel densities: the same bits
    direct = a.density(x, order=2), a.density(x, order=1)
    monkeypatch.setattr(smooth, "voxel_densities", lambda tree: None)
    monkeypatch.setattr(smooth, "lookup", lambda lv, idx: lookup(lv, idx, levels=True)[0])
    for order, d in zip((2, 1), direct):
        np.testing.assert_array_equal(d, a.density(x, order=order))
    adaptive = ProbabilityTree.from_grid(g, tolerance=0.3)
    assert smooth.voxel_densities(adaptive) is None      # its leaves are not the voxels


def test_empty_requests():
    tree = ProbabilityTree.from_grid(random_grid((3, 4), seed=1))
    x, pdf = tree.sample(0, seed=1, order=2, return_pdf=True)
    assert x.shape == (0, 2) and pdf.shape == (0,)
    x, pdf = tree.unify(np.zeros((0, 2)), [np.nan, 0.5], order=1)
    assert x.shape == (0, 2) and pdf.shape == (0,)
    assert tree.density(np.zeros((0, 2)), order=1).shape == (0,)


def test_invariants_on_arbitrary_grids():
    """hypothesis: any small grid (zeros, 1e-30 .. 1e30), any order, any pattern: in bounds,
    pdf > 0, pdf == density; a slice either raises 'zero mass' exactly where the smoothed
    marginal is 0, or samples on the plane with pdf == density."""
    pytest.importorskip("hypothesis")
    from hypothesis import given, settings, strategies as st
    from hypothesis.extra import numpy as hnp

    values = st.one_of(st.just(0.0), st.floats(1e-30, 1e30), st.floats(0.0, 1.0))
    grids = st.integers(1, 3).flatmap(
        lambda k: hnp.arrays(np.float64, hnp.array_shapes(min_dims=k, max_dims=k, max_side=5),
                             elements=values).filter(lambda g: g.any()))

    @settings(max_examples=80, deadline=None)
    @given(grid=grids, tol=st.sampled_from([0.0, 0.3]), order=st.sampled_from([1, 2]),
           seed=st.integers(0, 2**32), pattern=st.sampled_from(["random", "jitter", "sobol"]),
           data=st.data())
    def check(grid, tol, order, seed, pattern, data):
        k = grid.ndim
        tree = ProbabilityTree.from_grid(grid, tolerance=tol)
        x, pdf = tree.sample(64, seed=seed, pattern=pattern, order=order, return_pdf=True)
        assert np.all(x >= 0) and np.all(x < 1)
        assert np.all(pdf > 0)
        np.testing.assert_array_equal(pdf, tree.density(x, order=order))
        if k >= 2:
            axis = data.draw(st.integers(0, k - 1))
            fixed = np.full(k, np.nan)
            fixed[axis] = data.draw(st.floats(0.0, 1.0))
            u = np.random.default_rng(seed % 1000).random((64, k - 1))
            if tree.marginal(fixed, order=order) == 0:
                with pytest.raises(PTreeError, match="zero mass"):
                    tree.unify(u, fixed, order=order)
                return
            xs, ps = tree.unify(u, fixed, order=order)
            assert np.all(xs[:, axis] == fixed[axis])
            assert np.all(xs >= 0) and np.all(xs <= 1)
            np.testing.assert_array_equal(ps, tree.density(xs, order=order))

    check()
