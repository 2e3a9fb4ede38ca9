"""Slices on any plane (``plane_slice``) and scatters restricted to a region (``regions``),
through ``pipeline.scatter``, without Blender.

Distribution tests use the 'random' pattern (independent draws: Pearson's statistic has its
chi-square law) and ``tests/core/stats.py``'s bound at significance 1e-6: with B cells of
expected count >= 5, a correct sampler stays under chi2_{B-1}(1 - 1e-6) but for one seed in a
million, and a wrong density by a relative d in a cell holding a share p of N glyphs adds about
N p d^2 to the statistic (d = 5% in a 2% cell of N = 40000: +2, so the tests also compare the
pdf with an independent normaliser to 0.2%). Expected cell probabilities are computed
independently of the module: a fine midpoint grid over the plane (or the region), the grid
values looked up by index.
"""
import numpy as np
import pytest

from ptree_addon.sampling import pipeline, plane_slice, regions
from ptree_addon.core import PTreeError
from ptree_addon.io.grid import Grid
from tests.core.stats import assert_chi_square
from tests.volumes import centres, gaussians


def _placement(scale=(0.5, 0.25, 2.0), angle=0.6, offset=(1.0, -2.0, 3.0)):
    c, s = np.cos(angle), np.sin(angle)
    M = np.eye(4)
    M[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag(scale)
    M[:3, 3] = offset
    return M


def _blob(shape=(14, 12, 10), seed=3):
    rng = np.random.default_rng(seed)
    v = gaussians(centres(shape), ((7, 6, 5), (30, 20, 15)))
    v = (v * (0.5 + rng.random(shape))).astype(np.float32)
    v[rng.random(shape) < 0.2] = 0.0            # empty voxels the sampler must avoid
    return v


def _built(v, M):
    g = Grid(values=v, index_to_world=M, source="test", name="density")
    return pipeline.build(g, pipeline.BuildSettings(orient="NONE"))


def _rotation(axis, angle):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def _oblique_plane(M, shape, degrees=30.0):
    """A plane object through the volume's centre, tilted ``degrees`` from the volume's own XY
    plane about its X axis (world matrix, unit scale)."""
    A = M[:3, :3]
    ex, ez = A[:, 0] / np.linalg.norm(A[:, 0]), np.cross(A[:, 0], A[:, 1])
    ez /= np.linalg.norm(ez)
    ey = np.cross(ez, ex)
    R = _rotation(ex, np.radians(degrees)) @ np.stack([ex, ey, ez], axis=1)
    P = np.eye(4)
    P[:3, :3] = R
    P[:3, 3] = A @ (np.array(shape) / 2.0) + M[:3, 3] + 0.1 * ey
    return P


def _to_index(M, w):
    return (np.asarray(w, np.float64) - M[:3, 3]) @ np.linalg.inv(M[:3, :3]).T


def _lookup(v, x):
    j = np.minimum(np.floor(x).astype(int), np.array(v.shape) - 1)
    inside = np.all((x >= 0) & (x <= np.array(v.shape)), axis=1)
    j = np.maximum(j, 0)
    return np.where(inside, v[j[:, 0], j[:, 1], j[:, 2]], 0.0)


def _plane_cells(v, M, P, ab, density, bins=8, fine=1200):
    """Expected probabilities of ``bins`` x ``bins`` cells of plane coordinates (a, b) over the
    glyphs' range, by a ``fine`` midpoint grid of ``density(index points)``; and the
    normaliser (the restricted density's integral over the plane, per world area)."""
    lo, hi = ab.min(0) - 1e-9, ab.max(0) + 1e-9
    da, db = (hi - lo) / fine
    total = np.zeros((bins, bins))
    per = fine // bins
    for r in range(fine):
        a = lo[0] + (r + 0.5) * da
        b = lo[1] + (np.arange(fine) + 0.5) * db
        w = P[:3, 3] + a * P[:3, 0] + b[:, None] * P[:3, 1]
        g = density(_to_index(M, w))
        total[r // per] += g.reshape(bins, per).sum(1) * da * db
    return total / total.sum(), total.sum(), (lo, hi)


# ------------------------------------------------------------------------------- the plane
@pytest.mark.parametrize("order", [0, 2])
def test_oblique_plane_at_30_degrees(order):
    v = _blob()
    M = _placement()
    built = _built(v, M)
    P = _oblique_plane(M, v.shape, 30.0)
    n = 40000
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=5, pattern="random",
                                                         slice_axis="Z", order=order), plane=P)
    assert sc.positions.shape == (n, 3)
    w = sc.positions.astype(np.float64)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * v.shape
    extent = np.ptp(corners @ M[:3, :3].T, axis=0).max()
    # on the plane: within 1e-5 of the extent (float32 positions: ~1e-7 relative)
    assert np.abs((w - P[:3, 3]) @ P[:3, 2]).max() < 1e-5 * extent
    x = _to_index(M, w)
    assert np.all(x >= -1e-4) and np.all(x <= np.array(v.shape) + 1e-4)
    if order == 0:
        assert np.all(_lookup(v, x) > 0), "a glyph in an empty voxel"
    # distributed as the restricted reconstruction: chi-square on 8 x 8 cells of the plane
    ab = np.c_[(w - P[:3, 3]) @ P[:3, 0], (w - P[:3, 3]) @ P[:3, 1]]
    tree = built.tree
    density = (lambda xi: _lookup(v, xi)) if order == 0 else \
        (lambda xi: np.where(np.all((xi >= 0) & (xi <= v.shape), 1),
                             tree.density(np.clip(xi, 0, np.array(v.shape) - 1e-9), order), 0))
    probs, Z, (lo, hi) = _plane_cells(v, M, P, ab, density)
    counts, _, _ = np.histogram2d(ab[:, 0], ab[:, 1], bins=8, range=list(zip(lo, hi)))
    keep = probs > 1e-3        # slivers at the polygon's corners the fine grid resolves badly
    assert_chi_square(counts[keep], probs[keep] / probs[keep].sum(), f"plane order {order}")
    # the pdf is the restricted density per world area (normaliser from the fine grid)
    g = density(x) if order else _lookup(v, x)
    np.testing.assert_allclose(np.median(g / sc.pdf.astype(np.float64)), Z, rtol=2e-3)
    assert 0 < sc.meta["acceptance"] <= 1


@pytest.mark.parametrize("order", [0, 1, 2])
def test_plane_along_an_axis_has_the_axis_slice_density(order):
    # a plane object lying in the volume's own z = 3.3 plane: its density must be unify's
    v = _blob()
    M = _placement()
    built = _built(v, M)
    P = np.eye(4)
    P[:3, 0] = M[:3, 0] / np.linalg.norm(M[:3, 0])
    P[:3, 2] = np.cross(M[:3, 0], M[:3, 1]) / np.linalg.norm(np.cross(M[:3, 0], M[:3, 1]))
    P[:3, 1] = np.cross(P[:3, 2], P[:3, 0])
    P[:3, 3] = M[:3, :3] @ [2.0, 2.0, 3.3] + M[:3, 3]
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=3000, seed=1, order=order),
                          plane=P)
    x = sc.meta["index_points"]
    np.testing.assert_allclose(x[:, 2], 3.3, atol=1e-9)
    tree = built.tree
    marg = tree.marginal(np.array([np.nan, np.nan, 3.3]), order=order)
    area = np.linalg.norm(np.cross(M[:3, 0], M[:3, 1]))
    np.testing.assert_allclose(sc.pdf, tree.density(x, order=order) / marg / area, rtol=1e-6)


def test_plane_slab_keeps_glyphs_within_it():
    v = _blob()
    M = _placement()
    built = _built(v, M)
    P = _oblique_plane(M, v.shape, 30.0)
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=5000, seed=2, slab=0.2),
                          plane=P)
    w = sc.positions.astype(np.float64)
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * v.shape
    depth = np.ptp((corners @ M[:3, :3].T + M[:3, 3]) @ P[:3, 2])
    assert sc.positions.shape == (5000, 3)
    assert np.abs((w - P[:3, 3]) @ P[:3, 2]).max() <= 0.1 * depth * (1 + 1e-6)
    assert np.all(_lookup(v, _to_index(M, w)) > 0)


@pytest.mark.parametrize("where, match", [
    ("outside", "does not cut the volume"), ("flat", "degenerate"), ("empty", "density is 0")])
def test_plane_refusals_say_why(where, match):
    v = _blob()
    M = _placement()
    if where == "empty":
        v[:, :, 4:7] = 0.0
    built = _built(v, M)
    P = np.eye(4)
    P[:3, :3] = np.linalg.qr(M[:3, :3])[0]
    P[:3, 3] = M[:3, :3] @ [5.0, 5.0, 5.5] + M[:3, 3]
    if where == "outside":
        P[:3, 3] = M[:3, :3] @ [5.0, 5.0, 50.0] + M[:3, 3]
    if where == "flat":
        P[:3, 1] = P[:3, 0]
    with pytest.raises(PTreeError, match=match):
        pipeline.scatter(built, pipeline.SampleSettings(count=10), plane=P)


# ------------------------------------------------------------------------------ the regions
def _voxel_overlap(shape, lo, hi):
    ov = []
    for a, n in enumerate(shape):
        e = np.arange(n + 1, dtype=float)
        ov.append(np.clip(np.minimum(e[1:], hi[a]) - np.maximum(e[:-1], lo[a]), 0, None))
    return ov[0][:, None, None] * ov[1][None, :, None] * ov[2][None, None, :]


@pytest.mark.parametrize("order", [0, 1])
def test_aligned_box_exact_count_inside_and_conditional(order):
    v = _blob()
    M = _placement()
    built = _built(v, M)
    ilo, ihi = np.array([3.3, 2.5, 1.6]), np.array([10.7, 9.2, 7.9])
    region = regions.box(M, ilo, ihi, "Box")          # the box in the volume's own axes
    n = 30000
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=4, pattern="random",
                                                         order=order), region=region)
    x = sc.meta["index_points"]
    assert x.shape == (n, 3)
    assert np.all(x >= ilo - 1e-9) and np.all(x <= ihi + 1e-9)
    assert not sc.meta["mass_estimated"] and 0 < sc.meta["acceptance"] <= 1
    det = abs(np.linalg.det(M[:3, :3]))
    if order == 0:
        # per voxel: the grid value times the voxel's share of the box, renormalised (exact)
        w = v.astype(np.float64) * _voxel_overlap(v.shape, ilo, ihi)
        counts, _ = np.histogramdd(x, bins=v.shape, range=[(0, s) for s in v.shape])
        assert_chi_square(counts, w / w.sum(), "aligned box")
        np.testing.assert_allclose(sc.pdf, _lookup(v, x) / w.sum() / det, rtol=1e-6)
    else:
        # the smoothed density on a fine grid of the box, in 6^3 cells
        f, b = 60, 6
        mids = [ilo[a] + (np.arange(f) + 0.5) * (ihi[a] - ilo[a]) / f for a in range(3)]
        g = built.tree.density(np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(-1, 3),
                               order=order).reshape(f, f, f)
        cell = np.prod((ihi - ilo) / f)
        probs = g.reshape(b, f // b, b, f // b, b, f // b).sum((1, 3, 5))
        counts, _ = np.histogramdd(x, bins=b, range=list(zip(ilo, ihi)))
        assert_chi_square(counts, probs / probs.sum(), "aligned box, smoothed")
        mass = g.sum() * cell
        np.testing.assert_allclose(sc.pdf * det * mass,
                                   built.tree.density(x, order=order), rtol=2e-3)


def test_rotated_box_exact_count_inside_and_conditional():
    v = _blob()
    M = _placement()
    built = _built(v, M)
    B = np.eye(4)
    B[:3, :3] = _rotation((1, 1, 0), np.radians(35)) @ np.diag([1.5, 1.0, 4.0])
    B[:3, 3] = M[:3, :3] @ np.array([7.0, 6.0, 5.0]) + M[:3, 3]
    region = regions.box(B, (-1, -1, -1), (1, 1, 1), "Rotated")
    n = 20000
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=6, pattern="random"),
                          region=region)
    w = sc.positions.astype(np.float64)
    local = (w - B[:3, 3]) @ np.linalg.inv(B[:3, :3]).T
    assert sc.positions.shape == (n, 3) and np.abs(local).max() <= 1 + 1e-5
    x = _to_index(M, w)
    assert np.all(_lookup(v, x) > 0)
    assert sc.meta["mass_estimated"]
    # expected: the grid value over a 10^3 midpoint lattice per voxel, kept inside the box
    R = region.mapped(M)
    f = 10
    sub = (np.arange(f) + 0.5) / f
    off = np.stack(np.meshgrid(sub, sub, sub, indexing="ij"), -1).reshape(-1, 3)
    mass = np.zeros(v.shape)
    for idx in np.argwhere(v > 0):
        mass[tuple(idx)] = v[tuple(idx)] * R.contains(idx + off).mean()
    bins = (7, 6, 5)
    counts, _ = np.histogramdd(x, bins=bins, range=[(0, s) for s in v.shape])
    probs = mass.reshape(7, 2, 6, 2, 5, 2).sum((1, 3, 5))
    assert_chi_square(counts, probs / probs.sum(), "rotated box")
    # the estimated normaliser, within a few of its standard errors and 2% of the lattice's
    det = abs(np.linalg.det(M[:3, :3]))
    est = np.median(_lookup(v, x) / sc.pdf.astype(np.float64)) / det
    np.testing.assert_allclose(est, mass.sum(), rtol=max(0.02, 4 * sc.meta["mass_rel_stderr"]))


def test_frustum_keeps_the_count_inside_the_view():
    v = _blob()
    M = _placement()
    built = _built(v, M)
    centre = M[:3, :3] @ (np.array(v.shape) / 2) + M[:3, 3]
    eye = centre + np.array([0.0, -12.0, 0.0])
    # looking along +y: near and far rectangles at 9 and 14 units, 40 degrees wide
    t = np.tan(np.radians(20))
    rect = lambda d: np.array([[eye[0] + sx * d * t, eye[1] + d, eye[2] + sy * d * t]  # noqa
                               for sx, sy in ((-1, -1), (-1, 1), (1, -1), (1, 1))])
    region = regions.frustum(rect(9.0), rect(14.0), "Camera")
    n = 4000
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=1), region=region)
    w = sc.positions.astype(np.float64)
    d = w[:, 1] - eye[1]
    assert sc.positions.shape == (n, 3)
    assert d.min() >= 9.0 - 1e-4 and d.max() <= 14.0 + 1e-4
    assert np.all(np.abs(w[:, [0, 2]] - eye[[0, 2]]) <= d[:, None] * t + 1e-4)
    assert 0 < sc.meta["acceptance"] < 1


def test_region_cost_follows_the_box():
    v = _blob((40, 40, 40))
    M = np.eye(4)
    built = _built(v, M)
    region = regions.box(M, (10.5, 11.0, 12.2), (14.5, 15.0, 15.9), "Small")
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=1000), region=region)
    assert sc.meta["crop_voxels"] == 5 * 4 * 4              # only the enclosing voxels
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=1000, order=2), region=region)
    assert sc.meta["crop_voxels"] == 7 * 6 * 6              # and one voxel around (smoothing)


@pytest.mark.parametrize("where, match", [("outside", "does not meet the volume"),
                                          ("empty", "no glyph density")])
def test_region_refusals_say_why(where, match):
    v = _blob()
    v[:4] = 0.0
    built = _built(v, np.eye(4))
    lo, hi = ((30, 30, 30), (32, 32, 32)) if where == "outside" else ((0.5, 1, 1), (3, 4, 4))
    with pytest.raises(PTreeError, match=match):
        pipeline.scatter(built, pipeline.SampleSettings(count=10),
                         region=regions.box(np.eye(4), lo, hi, "Box"))


def test_kernel_cdfs_are_the_b_spline_integrals():
    t = np.linspace(-2, 2, 4001)
    for order in (0, 1, 2):
        # the CDF's derivative is the B-spline: the box convolved with itself order times
        k = np.ones(1000) / 1000
        spline = k.copy()
        for _ in range(order):
            spline = np.convolve(spline, k) / 1.0
        cdf = regions.kernel_cdf(t, order)
        assert cdf[0] == 0 and cdf[-1] == 1 and np.all(np.diff(cdf) >= 0)
        half = (order + 1) / 2
        want = np.interp(t, np.linspace(-half, half, spline.size), np.cumsum(spline))
        np.testing.assert_allclose(cdf, want, atol=2e-3)
    assert plane_slice.breaks(3, 1).tolist() == [0.0, 0.5, 1.5, 2.5, 3.0]
