"""ptree_addon.fields: importance modes, the Zucker-Hummel gradient, orientation and look-ups."""
import itertools
import math

import numpy as np
import pytest

from ptree_addon import fields
from ptree_addon.core.errors import PTreeError
from ptree_addon.fields import (FieldError, importance, orientation, sample_at, trilinear_at,
                                zucker_hummel_gradient)


# ----------------------------------------------------------------------------- references
def zh_reference(f, spacing=None):
    """The ZH operator straight from its definition: each neighbour r weighted by r_a / |r|,
    normalised so sum(w * r_a) = 1, applied to an edge-replicated copy (27 shifted sums)."""
    f = np.asarray(f, dtype=np.float64)
    nd = f.ndim
    h = np.ones(nd) if spacing is None else np.broadcast_to(np.asarray(spacing, float), (nd,))
    fp = np.pad(f, 1, mode="edge")
    out = np.zeros(f.shape + (nd,))
    for a in range(nd):
        terms = []
        for off in itertools.product((-1, 0, 1), repeat=nd):
            if off[a] == 0:
                continue
            w = off[a] / math.sqrt(sum(o * o for o in off))
            terms.append((off, w))
        norm = sum(w * off[a] for off, w in terms)
        for off, w in terms:
            sl = tuple(slice(1 + o, 1 + o + n) for o, n in zip(off, f.shape))
            out[..., a] += (w / norm) * fp[sl]
        out[..., a] /= h[a]
    return out


def faces_doubled(ref):
    """Replication halves the derivative normal to each face; the module takes it one-sided."""
    ref = ref.copy()
    nd = ref.ndim - 1
    for a in range(nd):
        if ref.shape[a] >= 2:
            for i in (0, -1):
                idx = [slice(None)] * nd
                idx[a] = i
                ref[tuple(idx) + (a,)] *= 2
    return ref


def index_coords(shape):
    """Voxel-centre coordinates (i + 0.5, ...) per axis, as an (..., ndim) array."""
    return np.stack(np.meshgrid(*[np.arange(n) + 0.5 for n in shape], indexing="ij"), -1)


# -------------------------------------------------------------------------------- gradient
@pytest.mark.parametrize("shape, coef, spacing", [
    ((9, 7, 6), (0.5, -2.0, 3.0), None),
    ((9, 7, 6), (0.5, -2.0, 3.0), (0.5, 2.0, 0.25)),
    ((11, 8), (1.5, -0.75), None),
    ((11, 8), (1.5, -0.75), 0.2),
    ((13,), (-4.0,), 0.5),
])
def test_linear_ramp_gives_exact_gradient(shape, coef, spacing):
    h = np.ones(len(shape)) if spacing is None else np.broadcast_to(spacing, (len(shape),))
    world = index_coords(shape) * h                  # world coordinates of voxel centres
    f = (world @ np.asarray(coef)).astype(np.float32)
    g = zucker_hummel_gradient(f, spacing)
    assert g.shape == shape + (len(shape),) and g.dtype == np.float32
    interior = tuple(slice(1, -1) for _ in shape)
    np.testing.assert_allclose(g[interior], np.broadcast_to(coef, g[interior].shape),
                               rtol=1e-4, atol=1e-4)
    # the one-sided faces keep ramps exact up to the boundary too
    np.testing.assert_allclose(g, np.broadcast_to(coef, g.shape), rtol=1e-4, atol=1e-4)


def test_rotated_ramps_point_along_their_direction():
    rng = np.random.default_rng(7)
    shape, h = (10, 12, 9), np.array([1.0, 0.5, 2.0])
    world = index_coords(shape) * h
    for _ in range(6):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        g = zucker_hummel_gradient((world @ d).astype(np.float32), spacing=h)
        unit = g / np.linalg.norm(g, axis=-1, keepdims=True)
        assert np.abs(unit - d).max() < 1e-4
        assert np.abs(np.linalg.norm(g, axis=-1) - 1).max() < 1e-4
    for angle in np.linspace(0, 2 * np.pi, 7):
        d2 = np.array([np.cos(angle), np.sin(angle)])
        g2 = zucker_hummel_gradient((index_coords((15, 15)) @ d2).astype(np.float32))
        np.testing.assert_allclose(g2, np.broadcast_to(d2, g2.shape), atol=1e-4)


def test_sphere_distance_gradient_is_radial():
    n = 33
    c = index_coords((n, n, n)) - n / 2.0
    r = np.linalg.norm(c, axis=-1)
    g = zucker_hummel_gradient(r.astype(np.float32))
    away = (r > 4) & (r < n / 2 - 2)                 # off the centre's kink, off the faces
    cosang = (g[away] * c[away]).sum(-1) / (np.linalg.norm(g[away], axis=-1) * r[away])
    angle = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
    assert away.sum() > 5000
    assert angle.max() < 1.0 and angle.mean() < 0.2      # measured: 0.29 and 0.04 degrees
    # |grad r| = 1; the operator smooths across a curved level set, so slightly less
    assert np.abs(np.linalg.norm(g[away], axis=-1) - 1).max() < 0.05


@pytest.mark.parametrize("shape, spacing", [((6, 5, 4), None), ((6, 5, 4), (2.0, 0.5, 1.0)),
                                            ((7, 9), 3.0), ((8,), None), ((1, 5, 3), None),
                                            ((2, 1, 4), None), ((1,), None)])
def test_matches_the_definition_on_random_data(shape, spacing):
    f = np.random.default_rng(3).random(shape).astype(np.float32)
    ref = faces_doubled(zh_reference(f, spacing))
    np.testing.assert_allclose(zucker_hummel_gradient(f, spacing), ref, rtol=1e-5, atol=1e-6)


def test_kernel_weights_are_zucker_hummel():
    # a unit impulse reproduces the (mirrored) kernel: 1, 1/sqrt2, 1/sqrt3 over sum
    f = np.zeros((5, 5, 5), np.float32)
    f[2, 2, 2] = 1
    gx = zucker_hummel_gradient(f)[..., 0]
    s = 1 + 4 / math.sqrt(2) + 4 / math.sqrt(3)
    plane = np.array([[1 / math.sqrt(3), 1 / math.sqrt(2), 1 / math.sqrt(3)],
                      [1 / math.sqrt(2), 1, 1 / math.sqrt(2)],
                      [1 / math.sqrt(3), 1 / math.sqrt(2), 1 / math.sqrt(3)]]) / (2 * s)
    np.testing.assert_allclose(gx[1, 1:4, 1:4], plane, rtol=1e-6)    # f(x+1) term at x = 1
    np.testing.assert_allclose(gx[3, 1:4, 1:4], -plane, rtol=1e-6)
    assert np.all(gx[2] == 0) and np.all(gx[0] == 0) and np.all(gx[4] == 0)
    f2 = np.zeros((3, 3), np.float32)
    f2[1, 1] = 1
    s2 = 1 + 2 / math.sqrt(2)
    np.testing.assert_allclose(zucker_hummel_gradient(f2)[0, :, 0],
                               np.array([1 / math.sqrt(2), 1, 1 / math.sqrt(2)]) / (2 * s2) * 2,
                               rtol=1e-6)    # row 0 is a face: one-sided, hence the doubling


def test_matches_scipy_correlate_in_the_interior():
    ndimage = pytest.importorskip("scipy.ndimage")
    f = np.random.default_rng(5).random((12, 10, 8)).astype(np.float64)
    g = zucker_hummel_gradient(f)
    for a in range(3):
        kern = np.zeros((3, 3, 3))
        for off in itertools.product((-1, 0, 1), repeat=3):
            if off[a]:
                kern[tuple(o + 1 for o in off)] = off[a] / math.sqrt(sum(o * o for o in off))
        kern /= np.abs(kern).sum()                  # = sum(w * r_a): a unit ramp gives 1
        ref = ndimage.correlate(f, kern, mode="nearest")
        np.testing.assert_allclose(g[1:-1, 1:-1, 1:-1, a], ref[1:-1, 1:-1, 1:-1], rtol=1e-5,
                                   atol=1e-6)


def test_slabs_do_not_change_the_result(monkeypatch):
    f = np.random.default_rng(11).random((9, 6, 5)).astype(np.float32)
    whole = zucker_hummel_gradient(f)
    imp = importance(f, "GRADIENT")
    monkeypatch.setattr(fields.checks, "SLAB", 1)          # one row per slab: every halo case
    np.testing.assert_array_equal(zucker_hummel_gradient(f), whole)
    np.testing.assert_array_equal(importance(f, "GRADIENT"), imp)
    monkeypatch.setattr(fields.checks, "SLAB", 2 * 8 * 7)  # two rows per slab, a short last slab
    np.testing.assert_array_equal(zucker_hummel_gradient(f), whole)


def test_non_contiguous_and_integer_input():
    f = np.random.default_rng(2).random((5, 6, 7)).astype(np.float32)
    t = f.transpose(2, 0, 1)
    np.testing.assert_allclose(zucker_hummel_gradient(t),
                               zucker_hummel_gradient(np.ascontiguousarray(t)), rtol=0, atol=0)
    ramp = np.add.outer(np.arange(6) * 3, np.arange(4) * 2).astype(np.int16)
    g = zucker_hummel_gradient(ramp)
    assert g.dtype == np.float32
    np.testing.assert_allclose(g, np.broadcast_to([3.0, 2.0], g.shape), rtol=1e-6)


def test_float64_data_keep_their_precision():
    # 1e6 + 1e-3 x: float32 cannot see the slope (its step at 1e6 is 0.0625); float64 work can
    x = np.arange(20, dtype=np.float64)
    f = 1e6 + 1e-3 * np.add.outer(x, np.zeros(5))
    g = zucker_hummel_gradient(f)
    np.testing.assert_allclose(g[..., 0], 1e-3, rtol=1e-6)
    np.testing.assert_allclose(g[..., 1], 0, atol=1e-9)


def test_huge_values_do_not_overflow():
    f = np.zeros((6, 6, 6), np.float32)
    f[::2] = 3e38                # float32 intermediates (sums of differences) would overflow
    g = zucker_hummel_gradient(f)
    assert np.isfinite(g).all()
    np.testing.assert_allclose(g, faces_doubled(zh_reference(f)), rtol=1e-5, atol=1e-6 * 3e38)
    assert g[0, 0, 0, 0] == pytest.approx(-3e38, rel=1e-6)
    with pytest.raises(FieldError, match="overflows.*spacing"):
        zucker_hummel_gradient(np.arange(8, dtype=np.float32) * 1e30, spacing=1e-30)


def test_gradient_of_128_cubed_runs():
    n = 128
    i = np.arange(n, dtype=np.float32)
    f = (0.25 * i[:, None, None] - 0.5 * i[None, :, None] + 2.0 * i[None, None, :])
    f = f + np.random.default_rng(0).random((n, n, n), dtype=np.float32) * 1e-3
    g = zucker_hummel_gradient(f)
    assert g.shape == (n, n, n, 3) and g.dtype == np.float32 and g.flags.c_contiguous
    np.testing.assert_allclose(g[1:-1, 1:-1, 1:-1].mean(axis=(0, 1, 2)), [0.25, -0.5, 2.0],
                               atol=1e-3)
    m = importance(f, "GRADIENT")
    assert m.shape == (n, n, n) and m.dtype == np.float32
    np.testing.assert_allclose(m, np.linalg.norm(g, axis=-1), rtol=1e-5)


# ------------------------------------------------------------------------------ importance
def test_value_mode_and_negatives():
    v = np.array([[-2.0, 0.5], [1.5, -0.25]], np.float32)
    np.testing.assert_array_equal(importance(v, negatives="ABS"), [[2.0, 0.5], [1.5, 0.25]])
    np.testing.assert_array_equal(importance(v), [[0.0, 0.5], [1.5, 0.0]])      # CLIP default
    with pytest.raises(FieldError, match=r"2 negative entries; the first is at index \(0, 0\), "
                                         r"the most negative is -2.0 at \(0, 0\)"):
        importance(v, negatives="ERROR")
    v2 = np.array([1.0, 3.0, -0.5, -4.0, 2.0], np.float32)
    with pytest.raises(FieldError, match=r"first is at index \(2,\).*-4.0 at \(3,\).*'ABS'"):
        importance(v2, "VALUE", negatives="ERROR")
    pos = np.array([0.0, 1.0, 2.5], np.float32)
    np.testing.assert_array_equal(importance(pos, negatives="ERROR"), pos)


def test_negatives_policy_does_not_apply_to_derived_modes():
    v = np.linspace(-1, 1, 11, dtype=np.float32)
    iso = importance(v, "ISOSURFACE", iso_value=-0.2, iso_width=0.3, negatives="ERROR")
    np.testing.assert_allclose(iso, np.exp(-0.5 * ((v - -0.2) / 0.3) ** 2), rtol=1e-6)
    grad = importance(-np.outer(v, np.ones(4)), "GRADIENT", negatives="ERROR")
    np.testing.assert_allclose(grad, 0.2, rtol=1e-5)
    for neg in fields.NEGATIVES:
        np.testing.assert_array_equal(importance(v, "ISOSURFACE", negatives=neg),
                                      importance(v, "ISOSURFACE"))


def test_isosurface_band_peak_and_width():
    iso, width = 0.3, 0.05
    v = np.linspace(0, 0.6, 601).astype(np.float32)      # step 0.001
    b = importance(v, "ISOSURFACE", iso_value=iso, iso_width=width)
    assert b.dtype == np.float32
    assert v[np.argmax(b)] == pytest.approx(iso, abs=1e-6)
    assert b.max() == pytest.approx(1.0, abs=1e-6)
    half = width * math.sqrt(2 * math.log(2))
    at = importance(np.array([iso - half, iso + half, iso + 2 * half], np.float32), "ISOSURFACE",
                    iso_value=iso, iso_width=width)
    np.testing.assert_allclose(at[:2], 0.5, rtol=1e-5)
    assert at[2] == pytest.approx(1 / 16, rel=1e-4)        # exp(-4 ln 2)
    above = v[b >= 0.5]
    assert above.min() == pytest.approx(iso - half, abs=1.5e-3)
    assert above.max() == pytest.approx(iso + half, abs=1.5e-3)
    far = importance(np.array([1e30, -1e30], np.float32), "ISOSURFACE", iso_value=0.0,
                     iso_width=1e-30)
    np.testing.assert_array_equal(far, [0.0, 0.0])          # underflows to 0, never NaN


def test_clamp_and_gamma():
    v = np.array([0.0, 1.0, 2.0, 3.0, 4.0], np.float32)
    np.testing.assert_allclose(importance(v, clamp=(1.0, 3.0)), [0, 0, 0.5, 1, 1])
    np.testing.assert_allclose(importance(v, clamp=(1.0, 3.0), gamma=2.0), [0, 0, 0.25, 1, 1])
    np.testing.assert_allclose(importance(v, gamma=0.5), np.sqrt(v / 4), rtol=1e-6)
    np.testing.assert_allclose(importance(v, gamma=3.0), (v / 4) ** 3, rtol=1e-6)
    np.testing.assert_array_equal(importance(v), v)          # gamma 1, no clamp: the value itself
    big = importance(v * 1e6, gamma=2.0)
    np.testing.assert_allclose(big, importance(v, gamma=2.0), rtol=1e-6)   # scale-free
    iso = importance(v, "ISOSURFACE", iso_value=2.0, iso_width=1.0, clamp=(0.5, 1.0))
    e = np.exp(-0.5 * (v - 2.0) ** 2)
    np.testing.assert_allclose(iso, np.clip((e - 0.5) / 0.5, 0, 1), rtol=1e-5, atol=1e-7)


def test_all_zero_result_is_returned_as_float32_zeros():
    for out in (importance(np.zeros((3, 4)), gamma=2.0),
                importance(-np.ones((3, 4), np.float32)),
                importance(np.full((4, 4, 4), 7.0, np.float32), "GRADIENT", gamma=0.5),
                importance(np.ones(5), clamp=(2.0, 3.0))):
        assert out.dtype == np.float32 and not out.any() and np.isfinite(out).all()


def test_outputs_are_float32_finite_and_shaped():
    rng = np.random.default_rng(4)
    for v in (rng.normal(size=(5, 6, 7)), rng.normal(size=(8, 3)).astype(np.float32),
              rng.integers(-5, 5, size=(4, 4)).astype(np.int32), rng.random(9) > 0.5):
        for mode in fields.modes.names():
            out = importance(v, mode, negatives="ABS")
            assert out.dtype == np.float32 and out.shape == v.shape
            assert np.isfinite(out).all() and (out >= 0).all()
        assert zucker_hummel_gradient(v).dtype == np.float32


def test_float64_values_beyond_float32_are_reported():
    with pytest.raises(FieldError, match="float32 range.*clamp"):
        importance(np.array([1.0, 1e300]))
    np.testing.assert_allclose(importance(np.array([0.0, 1e300]), clamp=(0.0, 1e300)), [0, 1])


@pytest.mark.parametrize("bad, counts", [(np.nan, "2 NaN and 0"), (np.inf, "1 NaN and 1"),
                                         (-np.inf, "1 NaN and 1")])
@pytest.mark.parametrize("mode", fields.modes.names())
def test_non_finite_input_raises(bad, counts, mode):
    v = np.ones((3, 4, 2), np.float32)
    v[1, 2, 1] = bad
    v[2, 0, 0] = np.nan
    with pytest.raises(FieldError, match=counts + r" infinite entries; the first is at index "
                                                  r"\(1, 2, 1\)"):
        importance(v, mode)
    with pytest.raises(FieldError, match=r"\(1, 2, 1\)"):
        zucker_hummel_gradient(v)


@pytest.mark.parametrize("kwargs, match", [
    (dict(mode="value"), "unknown importance mode 'value'.*VALUE, ISOSURFACE, GRADIENT"),
    (dict(mode="DENSITY"), "unknown importance mode"),
    (dict(mode=None), "unknown importance mode"),
    (dict(negatives="NEG"), "unknown negatives policy 'NEG'.*ABS, CLIP, ERROR"),
    (dict(iso_width=0.0), "iso_width must be > 0"),
    (dict(iso_width=-1.0), "iso_width must be > 0"),
    (dict(iso_width=np.nan), "iso_width must be finite"),
    (dict(iso_width="0.1"), "iso_width must be a real number"),
    (dict(iso_value=np.inf), "iso_value must be finite"),
    (dict(iso_value=None), "iso_value must be a real number"),
    (dict(gamma=0.0), "gamma must be > 0"),
    (dict(gamma=-2.0), "gamma must be > 0"),
    (dict(gamma=True), "gamma must be a real number"),
    (dict(clamp=(1.0, 1.0)), "lo < hi"),
    (dict(clamp=(2.0, 1.0)), "lo < hi"),
    (dict(clamp=(0.0, np.inf)), "clamp hi must be finite"),
    (dict(clamp=(0.0,)), "pair"),
    (dict(clamp=3.0), "pair"),
    (dict(spacing=0.0), "spacing must be > 0"),
    (dict(spacing=(1.0, -1.0)), r"spacing\[1\] must be > 0"),
    (dict(spacing=(1.0, 2.0, 3.0)), "2 entries for a 2-D grid"),
    (dict(spacing="1"), "spacing"),
])
def test_bad_options_raise(kwargs, match):
    with pytest.raises(FieldError, match=match):
        importance(np.ones((3, 3), np.float32), **kwargs)


@pytest.mark.parametrize("values, match", [
    (np.ones((2, 2, 2, 2)), r"1-, 2- or 3-D grid.*\(2, 2, 2, 2\)"),
    (np.float32(1.0), "1-, 2- or 3-D"),
    (np.zeros((0, 3)), "empty"),
    (np.array(["a"]), "real numbers"),
    (np.ones(3, complex), "real numbers"),
    ([[1, 2], [3]], "cannot be read|real numbers"),
])
def test_bad_grids_raise(values, match):
    with pytest.raises(FieldError, match=match):
        importance(values)
    with pytest.raises(FieldError, match=match):
        zucker_hummel_gradient(values)


def test_field_error_family():
    assert issubclass(FieldError, PTreeError) and issubclass(FieldError, ValueError)


# ----------------------------------------------------------------------------- orientation
def test_orientation_modes():
    f = np.random.default_rng(8).random((4, 5, 6)).astype(np.float32)
    np.testing.assert_array_equal(orientation(f), zucker_hummel_gradient(f))
    np.testing.assert_array_equal(orientation(f, "GRADIENT", spacing=2.0),
                                  zucker_hummel_gradient(f) / 2)
    vec = np.random.default_rng(9).normal(size=(4, 5, 6, 3))
    out = orientation(f, "VECTOR", vectors=vec)
    assert out.dtype == np.float32 and out.shape == (4, 5, 6, 3)
    np.testing.assert_allclose(out, vec, rtol=1e-6)
    v32 = vec.astype(np.float32)
    assert orientation(f, "VECTOR", vectors=v32) is v32
    assert orientation(None, "VECTOR", vectors=v32) is v32
    assert orientation(f, "NONE") is None and orientation(mode="NONE") is None


@pytest.mark.parametrize("args, kwargs, match", [
    ((None,), {}, "needs values"),
    ((np.ones((2, 2, 2)), "VECTOR"), {}, "needs vectors"),
    ((np.ones((2, 2, 2)), "VECTOR"), dict(vectors=np.ones((2, 2, 3, 3))), r"shape \(2, 2, 2, 3\)"),
    ((np.ones((2, 2, 2)), "VECTOR"), dict(vectors=np.ones((2, 2, 2, 2))),
     r"\(nx\[, ny\[, nz\]\], 3\)"),
    ((None, "VECTOR"), dict(vectors=np.ones(3)), r"got \(3,\)"),
    ((None, "VECTOR"), dict(vectors=np.array([[0, 0, np.nan]])), r"NaN.*\(0, 2\)"),
    ((None, "VECTOR"), dict(vectors=np.array([[0, 0, 1e300]])), "infinite"),
    ((np.ones((2, 2)), "vector"), dict(vectors=np.ones((2, 2, 3))), "unknown orientation mode"),
])
def test_bad_orientation_raises(args, kwargs, match):
    with pytest.raises(FieldError, match=match):
        orientation(*args, **kwargs)


# -------------------------------------------------------------------------------- look-ups
def test_sample_at_nearest_voxel():
    f = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    x = np.array([[1.7, 0.2, 3.99],        # voxel (1, 0, 3) = 12 + 3
                  [0.0, 1.0, 2.0],          # on boundaries: the upper voxel (0, 1, 2) = 6
                  [-0.5, 5.0, 4.0],         # clipped to (0, 2, 3) = 11
                  [2.0, 3.0, 4.0]])         # the far faces: the last voxel = 23
    out = sample_at(f, x)
    np.testing.assert_array_equal(out, [15, 6, 11, 23])
    assert out.dtype == np.float32
    vec = np.stack([f, -f], -1)
    np.testing.assert_array_equal(sample_at(vec, x), np.stack([[15, 6, 11, 23],
                                                               [-15, -6, -11, -23]], 1))
    np.testing.assert_array_equal(sample_at(np.array([5.0, 6.0, 7.0]), [[0.5], [2.9], [-1]]),
                                  [5, 7, 5])
    assert sample_at(f, np.zeros((0, 3))).shape == (0,)


def test_trilinear_at_hand_values():
    f = np.array([[0.0, 1.0], [2.0, 3.0]], np.float32)       # f[i, j] = 2i + j at the centres
    x = np.array([[1.0, 1.0], [0.5, 0.5], [0.75, 1.25], [-3.0, 10.0], [1.5, 0.5]])
    out = trilinear_at(f, x)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, [1.5, 0.0, 1.25, 1.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(trilinear_at(np.array([1.0, 3.0, 7.0]),
                                            [[1.0], [2.0], [2.25], [9.0], [0.1]]),
                               [2.0, 5.0, 6.0, 7.0, 1.0])
    np.testing.assert_allclose(trilinear_at(np.array([4.0]), [[0.2], [0.9]]), [4.0, 4.0])


def test_trilinear_reproduces_linear_fields_and_vectors():
    shape = (5, 4, 6)
    c = index_coords(shape)
    f = (c @ [1.0, 10.0, 100.0]).astype(np.float32)
    rng = np.random.default_rng(6)
    x = rng.uniform(0.5, 1, size=(50, 3)) * (np.array(shape) - 1)     # between centres
    np.testing.assert_allclose(trilinear_at(f, x), x @ [1.0, 10.0, 100.0], rtol=1e-5)
    vec = np.stack([f, 2 * f, np.ones(shape, np.float32)], -1)
    out = trilinear_at(vec, x)
    assert out.shape == (50, 3) and out.dtype == np.float32
    np.testing.assert_allclose(out[:, 1], 2 * (x @ [1.0, 10.0, 100.0]), rtol=1e-5)
    np.testing.assert_allclose(out[:, 2], 1.0)
    # at a voxel centre it is the voxel's value, as sample_at
    centres = np.array([[0.5, 0.5, 0.5], [4.5, 3.5, 5.5], [2.5, 1.5, 3.5]])
    np.testing.assert_allclose(trilinear_at(f, centres), sample_at(f, centres), rtol=1e-6)


@pytest.mark.parametrize("fn", [sample_at, trilinear_at])
@pytest.mark.parametrize("field, x, match", [
    (np.ones((3, 3)), np.ones(2), r"\(N, k\)"),
    (np.ones((3, 3)), np.ones((4, 4)), r"k in 1..3"),
    (np.ones((3, 3, 3)), np.ones((4, 1)), "1 axes"),
    (np.ones((3, 3, 3, 3, 3)), np.ones((4, 3)), "3 axes"),
    (np.ones((3, 3)), [[0.5, np.nan]], r"x_index has 1 NaN.*\(0, 1\)"),
    (np.ones((3, 3)), [[0.5, np.inf]], "infinite"),
    (np.ones((3, 0)), [[0.5, 0.5]], "empty"),
    (np.array([[1.0, 2.0, np.nan]]), [[0.5, 0.5], [0.5, 2.5]], "point 1"),
    (np.array([["a"]]), [[0.5, 0.5]], "real numbers"),
])
def test_bad_look_ups_raise(fn, field, x, match):
    with pytest.raises(FieldError, match=match):
        fn(field, x)


# ------------------------------------------------------------------ gradient at points only
@pytest.mark.parametrize("shape", [(9,), (7, 5), (6, 5, 4), (1, 5, 4)])
def test_gradient_at_equals_interpolated_field(shape):
    rng = np.random.default_rng(11)
    v = rng.random(shape).astype(np.float32)
    k = len(shape)
    x = rng.random((50, k)) * np.array(shape)
    x[:5] = 0.0                                  # faces and corners too
    x[5:10] = np.array(shape) * 1.0
    spacing = (0.5, 2.0, 1.5)[:k]
    want = fields.trilinear_at(fields.zucker_hummel_gradient(v, spacing), x)
    got = fields.gradient_at(v, x, spacing)      # few points: the point-wise path
    assert got.shape == (50, k) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_gradient_at_many_points_uses_the_field_and_agrees():
    rng = np.random.default_rng(12)
    v = rng.random((6, 6, 6)).astype(np.float32)
    x = rng.random((2000, 3)) * 6
    np.testing.assert_allclose(fields.gradient_at(v, x),
                               fields.trilinear_at(fields.zucker_hummel_gradient(v), x),
                               rtol=1e-5, atol=1e-5)


def test_gradient_at_bad_points():
    with pytest.raises(fields.FieldError, match="x_index"):
        fields.gradient_at(np.ones((4, 4, 4), np.float32), np.zeros((3, 2)))


def test_gradient_at_point_wise_path_on_a_large_grid():
    # 30 points on 40^3 voxels stay under the 1/200 threshold, so only touched voxels are
    # differentiated; the answer must equal the interpolated whole field
    rng = np.random.default_rng(13)
    v = rng.random((40, 40, 40)).astype(np.float32)
    x = rng.random((30, 3)) * 40
    x[0] = 0.0
    x[1] = 40.0
    assert x.shape[0] * 8 * 200 < v.size
    np.testing.assert_allclose(fields.gradient_at(v, x, (1.0, 2.0, 0.5)),
                               fields.trilinear_at(fields.zucker_hummel_gradient(
                                   v, (1.0, 2.0, 0.5)), x), rtol=1e-5, atol=1e-5)
