"""The re-scatter path made fast (issue 11): chunked look-ups, the point-wise gradient on 4^k
blocks, directions and world positions in float32 from float64 arithmetic. Each is held to the
float64 formulas it replaced, within float32 rounding, and the point-wise gradient to the
interpolated whole field bit for bit."""
import numpy as np
import pytest

from ptree_addon.io import placement
from ptree_addon import fields
from ptree_addon.sampling import pipeline
from ptree_addon.fields import gradient, lookup
from ptree_addon.io.grid import Grid
from tests.volumes import centres, gaussians

ULP = np.finfo(np.float32).eps


def _affine(scale=(0.5, 0.25, 2.0), angle=0.6, offset=(1.0, -2.0, 3.0), shear=0.3):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    S = np.eye(3)
    S[0, 2] = shear
    M = np.eye(4)
    M[:3, :3] = R @ S @ np.diag(scale)
    M[:3, 3] = offset
    return M


def _weighted_sum(field, x):
    """The float64 corner-weight sum trilinear_at used to be."""
    f = np.asarray(field)
    k = x.shape[1]
    tail = f.shape[k:]
    acc = np.zeros((x.shape[0],) + tail)
    for idx, w in lookup.corners(f.shape, x):
        acc += f[tuple(idx.T)].astype(np.float64) * w.reshape((-1,) + (1,) * len(tail))
    return acc


def _points(shape, n, rng):
    x = rng.uniform(-0.5, np.array(shape) + 0.5, size=(n, len(shape)))
    x[:4] = 0.0
    x[4:8] = np.array(shape, dtype=np.float64)          # faces, corners, beyond them
    return x


@pytest.mark.parametrize("shape", [(9,), (1,), (7, 5), (1, 6), (6, 5, 4), (1, 5, 1),
                                   (33, 20, 17)])
@pytest.mark.parametrize("comps", [None, 3])
def test_trilinear_within_float32_rounding_of_the_float64_sum(shape, comps, monkeypatch):
    monkeypatch.setattr(lookup, "CHUNK", 1000)            # several chunks, a ragged last one
    rng = np.random.default_rng(1)
    f = rng.standard_normal(shape + ((comps,) if comps else ())).astype(np.float32)
    x = _points(shape, 2500, rng)
    got = lookup.trilinear_at(f, x)
    want = _weighted_sum(f, x)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_array_less(np.abs(got - want), 8 * ULP * np.abs(f).max())
    # float64 fields are interpolated in float64: the old result exactly
    np.testing.assert_array_equal(lookup.trilinear_at(f.astype(np.float64), x),
                                  want.astype(np.float32))


def test_trilinear_keeps_constants_exact_and_huge_values_finite():
    x = np.random.default_rng(2).uniform(0, 6, size=(500, 3))
    c = np.full((6, 6, 6), 0.1, np.float32)
    assert np.all(lookup.trilinear_at(c, x) == np.float32(0.1))
    huge = np.full((6, 6, 6), 3e38, np.float32)
    huge[::2] = -3e38            # b - a overflows float32: the float64 retry answers
    out = lookup.trilinear_at(huge, x)
    assert np.isfinite(out).all() and np.abs(out).max() <= np.float32(3e38)


def test_sample_at_equals_the_index_tuple_look_up():
    rng = np.random.default_rng(3)
    f = rng.random((7, 5, 4)).astype(np.float32)
    x = _points(f.shape, 3000, rng)
    idx = tuple(np.clip(np.floor(x[:, a]), 0, f.shape[a] - 1).astype(np.intp) for a in range(3))
    np.testing.assert_array_equal(fields.sample_at(f, x), f[idx])
    v = np.stack([f, -f], -1)
    np.testing.assert_array_equal(fields.sample_at(v, x), v[idx])


@pytest.mark.parametrize("shape", [(9,), (1,), (2,), (7, 5), (1, 6), (2, 2), (6, 5, 4),
                                   (1, 5, 4), (1, 1, 3), (2, 3, 2), (30, 31, 29)])
def test_point_wise_gradient_is_the_interpolated_field_bit_for_bit(shape, monkeypatch):
    monkeypatch.setattr(gradient, "_BLOCK_CHUNK", 7)      # many chunks
    rng = np.random.default_rng(4)
    v = rng.standard_normal(shape).astype(np.float32)
    k = len(shape)
    x = _points(shape, 12, rng)
    spacing = (0.5, 2.0, 1.5)[:k]
    assert not fields.whole_gradient_pays(x.shape[0], shape) or np.prod(shape) < 200
    flat = v.reshape(-1)
    w = [tuple(np.float32(a) for a in ws) for ws in gradient._zh_weights(k, spacing)]
    got = gradient._gradient_chunk(flat, shape, x, w, np.float32).T
    want = fields.trilinear_at(fields.zucker_hummel_gradient(v, spacing), x)
    np.testing.assert_array_equal(got, want)


def test_point_wise_gradient_reads_only_its_blocks():
    # a NaN far from the points is never read (the grid is not scanned whole on every call);
    # one in a point's block is reported
    v = np.random.default_rng(5).random((40, 40, 40)).astype(np.float32)
    v[39, 39, 39] = np.nan
    x = np.array([[5.2, 6.1, 7.3], [10.0, 10.0, 10.0]])
    ref = v.copy()
    ref[39, 39, 39] = 0.0
    np.testing.assert_array_equal(fields.gradient_at(v, x),
                                  fields.trilinear_at(fields.zucker_hummel_gradient(ref), x))
    v[6, 6, 8] = np.nan
    with pytest.raises(fields.FieldError, match="NaN or infinite"):
        fields.gradient_at(v, x)


def _built(values, M, orient="GRADIENT", vectors=None):
    grid = Grid(values=values, index_to_world=M, source="test", name="density",
                vectors=vectors)
    return pipeline.build(grid, pipeline.BuildSettings(orient=orient))


def _reference_directions(g_index, M, k):
    """The float64 formulas directions_at used to be."""
    A = np.asarray(M, dtype=np.float64)[:3, :k]
    v = g_index.astype(np.float64) @ np.linalg.pinv(A)
    mag = np.linalg.norm(v, axis=1)
    d = v / np.where(mag > 0, mag, 1.0)[:, None]
    d[mag == 0] = 0.0
    return d, mag


@pytest.mark.parametrize("shape", [(10, 9, 8), (12, 7)])
def test_directions_within_float32_rounding_of_the_float64_formula(shape):
    rng = np.random.default_rng(6)
    values = gaussians(centres(shape), (np.array(shape) / 2, 8)).astype(np.float32)
    M = _affine() if len(shape) == 3 else np.array([[0.5, 0.1, 0, 1], [0, 0.25, 0, 2],
                                                    [0.2, 0, 0, 3], [0, 0, 0, 1.0]])
    built = _built(values, M)
    x = _points(shape, 3000, rng)
    d, mag = pipeline.directions_at(built, x, M)
    g = fields.trilinear_at(built.gradient_field, x)
    want_d, want_mag = _reference_directions(g, M, len(shape))
    assert d.dtype == np.float32 and mag.dtype == np.float32
    np.testing.assert_allclose(mag, want_mag, rtol=8 * ULP, atol=0)
    # unit vectors: absolute error a few float32 ulps, scaled by how much the map shears
    cond = np.linalg.cond(np.asarray(M)[:3, :len(shape)])
    np.testing.assert_array_less(np.abs(d - want_d), 16 * ULP * cond)
    zero = want_mag == 0
    assert np.all(d[zero] == 0)


def test_directions_use_the_memoised_field_once_it_is_made(monkeypatch):
    values = np.random.default_rng(7).random((40, 40, 40)).astype(np.float32)
    built = _built(values, np.eye(4))
    x = np.random.default_rng(8).uniform(0, 40, size=(20, 3))
    assert not fields.whole_gradient_pays(20, values.shape)
    point_wise, _ = pipeline.directions_at(built, x, np.eye(4))     # few points: point-wise
    assert "gradient_field" not in built.__dict__
    built.gradient_field                                            # made by a big scatter
    monkeypatch.setattr(fields, "gradient_at", lambda *a: pytest.fail("differentiated again"))
    from_field, _ = pipeline.directions_at(built, x, np.eye(4))
    np.testing.assert_array_equal(point_wise, from_field)           # the same, bit for bit


def test_vector_directions_and_a_zero_gradient():
    values = np.ones((6, 6, 6), np.float32)                         # gradient zero everywhere
    vectors = np.random.default_rng(9).standard_normal((6, 6, 6, 3)).astype(np.float32)
    x = np.random.default_rng(10).uniform(0, 6, size=(300, 3))
    d, mag = pipeline.directions_at(_built(values, np.eye(4)), x, np.eye(4))
    assert np.all(d == 0) and np.all(mag == 0)
    d, mag = pipeline.directions_at(_built(values, np.eye(4), "VECTOR", vectors), x, np.eye(4))
    want_d, want_mag = _reference_directions(fields.trilinear_at(vectors, x), np.eye(4), 3)
    np.testing.assert_allclose(mag, want_mag, rtol=8 * ULP)
    np.testing.assert_array_less(np.abs(d - want_d), 16 * ULP)


def test_world_positions_are_the_float64_map_rounded_once():
    rng = np.random.default_rng(11)
    M = _affine()
    x = rng.uniform(0, 50, size=(5000, 3))
    p = np.c_[x, np.ones(len(x))] @ M.T
    got = placement.to_world(M, x)
    assert got.dtype == np.float32
    # float64 sums in another order: at most one float32 step from the rounded reference
    np.testing.assert_array_less(np.abs(got - p[:, :3].astype(np.float32)),
                                 np.spacing(np.abs(p[:, :3]).astype(np.float32)) * 1.01)
    np.testing.assert_allclose(placement.to_world64(M, x), p[:, :3], rtol=1e-14, atol=1e-12)
    x2 = rng.uniform(0, 9, size=(100, 2))
    M2 = np.array([[0.5, 0.1, 0, 1], [0, 0.25, 0, 2], [0.2, 0, 0, 3], [0, 0, 0, 1.0]])
    want2 = np.c_[x2, np.zeros(len(x2)), np.ones(len(x2))] @ M2.T
    np.testing.assert_allclose(placement.to_world(M2, x2), want2[:, :3], rtol=1e-6)


def test_scatter_reports_its_steps():
    values = np.random.default_rng(12).random((12, 10, 8)).astype(np.float32)
    built = _built(values, _affine())
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=500, seed=1))
    steps = sc.meta["seconds"]
    assert set(steps) == {"sample", "values", "directions", "world"}
    assert all(t >= 0 for t in steps.values())
    assert sc.sample_seconds >= sum(steps.values()) * 0.999
    for a in (sc.positions, sc.value, sc.pdf, sc.direction, sc.scale):
        assert a.dtype == np.float32 and a.flags.c_contiguous
