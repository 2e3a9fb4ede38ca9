"""The grid -> tree -> world points pipeline, without Blender: placement, pdfs, slices, slabs,
directions, settings errors and the tree cache.

Histogram tests use the 'random' pattern (independent draws, so Pearson's statistic has its
chi-square law) and the bound of tests/core/stats.py at significance 1e-6.
"""
import numpy as np
import pytest

from ptree_addon.sampling import pipeline
from ptree_addon.core import PTreeError
from ptree_addon.io.grid import Grid
from tests.core.stats import assert_chi_square, histogram


def _affine(scale=(0.5, 0.25, 2.0), angle=0.6, offset=(1.0, -2.0, 3.0)):
    c, s = np.cos(angle), np.sin(angle)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    M = np.eye(4)
    M[:3, :3] = R @ np.diag(scale)
    M[:3, 3] = offset
    return M


def _blob(shape=(8, 6, 5), seed=3):
    rng = np.random.default_rng(seed)
    v = rng.random(shape).astype(np.float32)
    v[v < 0.3] = 0.0            # empty voxels the sampler must avoid
    return v


def _grid(values, M=None):
    return Grid(values=values, index_to_world=np.eye(4) if M is None else M, source="test",
                name="density")


def _index_points(grid, positions):
    inv = np.linalg.inv(grid.index_to_world)
    p = np.c_[positions.astype(np.float64), np.ones(len(positions))]
    return (p @ inv.T)[:, :3]


def test_scatter_world_placement_and_pdf():
    v = _blob()
    M = _affine()
    g = _grid(v, M)
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=20000, seed=1, pattern="random"))
    assert sc.positions.shape == (20000, 3) and sc.positions.dtype == np.float32
    x = _index_points(g, sc.positions)
    assert np.all(x >= -1e-4) and np.all(x <= np.array(v.shape) + 1e-4)
    j = np.minimum(np.floor(x).astype(int), np.array(v.shape) - 1)
    assert np.all(v[j[:, 0], j[:, 1], j[:, 2]] > 0), "a glyph in an empty voxel"
    # pdf per unit world volume: value / (total mass * world volume of a voxel)
    voxel_volume = abs(np.linalg.det(M[:3, :3]))
    want = v[j[:, 0], j[:, 1], j[:, 2]] / (v.sum(dtype=np.float64) * voxel_volume)
    np.testing.assert_allclose(sc.pdf, want, rtol=1e-5)
    np.testing.assert_array_equal(sc.value, v[j[:, 0], j[:, 1], j[:, 2]])
    counts = histogram(x, np.array([[0, n] for n in v.shape], float), v.shape)
    assert_chi_square(counts, v / v.sum(dtype=np.float64), "world scatter")


@pytest.mark.parametrize("axis", ["X", "Y", "Z"])
def test_slice_is_on_the_plane_and_follows_the_layer(axis):
    v = _blob()
    g = _grid(v, _affine())
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    a = "XYZ".index(axis)
    pos = 0.55
    sc = pipeline.scatter(built, pipeline.SampleSettings(
        count=20000, seed=2, pattern="random", slice_axis=axis, slice_position=pos))
    x = _index_points(g, sc.positions)
    plane = pos * v.shape[a]
    assert np.max(np.abs(x[:, a] - plane)) < 1e-4
    layer = np.take(v, int(np.floor(plane)), axis=a)
    free = [b for b in range(3) if b != a]
    counts = histogram(x[:, free], np.array([[0, v.shape[b]] for b in free], float),
                       layer.shape)
    assert_chi_square(counts, layer / layer.sum(dtype=np.float64), f"slice {axis}")
    # the conditional pdf on the plane integrates to 1 over the plane's world area
    A = g.index_to_world[:3, free]
    cell_area = np.linalg.norm(np.cross(A[:, 0], A[:, 1]))
    jj = np.minimum(np.floor(x[:, free]).astype(int), np.array(layer.shape) - 1)
    want = layer[jj[:, 0], jj[:, 1]] / (layer.sum(dtype=np.float64) * cell_area)
    np.testing.assert_allclose(sc.pdf, want, rtol=1e-5)


def test_slab_samples_the_density_restricted_to_the_slab():
    v = _blob((6, 5, 10))
    g = _grid(v)
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    pos, slab = 0.43, 0.35          # plane at 4.3, slab [2.55, 6.05]: partial end layers
    sc = pipeline.scatter(built, pipeline.SampleSettings(
        count=40000, seed=5, pattern="random", slice_axis="Z", slice_position=pos, slab=slab))
    x = sc.positions.astype(np.float64)
    lo, hi = 4.3 - 1.75, 4.3 + 1.75
    assert x[:, 2].min() >= lo - 1e-5 and x[:, 2].max() <= hi + 1e-5
    # target: voxel mass times its overlap with the slab along z; cells of 0.25 in z resolve
    # the partial layers
    sub = 4
    fine = np.repeat(v, sub, axis=2).astype(np.float64)
    zc = (np.arange(fine.shape[2]) + 0.5) / sub
    inside = ((zc >= lo) & (zc <= hi)).astype(float)
    edge = np.clip(np.minimum(zc + 0.5 / sub, hi) - np.maximum(zc - 0.5 / sub, lo), 0, None) \
        * sub
    target = fine * (inside * 0 + edge)[None, None, :]
    counts = histogram(x, np.array([[0, 6], [0, 5], [0, 10]], float), fine.shape)
    assert_chi_square(counts, target / target.sum(), "slab")
    # pdf: the restricted density, normalised over the slab
    j = np.minimum(np.floor(x).astype(int), np.array(v.shape) - 1)
    mass = (fine * edge[None, None, :]).sum() / sub
    np.testing.assert_allclose(sc.pdf, v[j[:, 0], j[:, 1], j[:, 2]] / mass, rtol=1e-5)


def test_gradient_directions_in_world_space():
    # f = 2i + j - k in index space; under a rotated, anisotropic placement the world gradient
    # is A^-T (2, 1, -1)
    i, j, k = np.meshgrid(np.arange(8), np.arange(8), np.arange(8), indexing="ij")
    v = (2.0 * i + j - k + 40).astype(np.float32)
    M = _affine()
    built = pipeline.build(_grid(v, M), pipeline.BuildSettings(orient="GRADIENT"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=500, seed=0))
    x = sc.meta["index_points"]
    interior = np.all((x >= 1) & (x < 7), axis=1)
    want = np.linalg.inv(M[:3, :3]).T @ np.array([2.0, 1.0, -1.0])
    want /= np.linalg.norm(want)
    assert interior.sum() > 100
    err = np.abs(sc.direction[interior] @ want - 1.0)
    assert err.max() < 1e-5
    np.testing.assert_allclose(np.linalg.norm(sc.direction, axis=1), 1.0, atol=1e-5)


def test_no_orientation_gives_zero_directions():
    built = pipeline.build(_grid(_blob()), pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=100))
    assert not sc.direction.any()


def test_vector_orientation_needs_a_vector_grid():
    built = pipeline.build(_grid(_blob()), pipeline.BuildSettings(orient="VECTOR"))
    with pytest.raises(pipeline.SettingsError, match="vec3 grid"):
        pipeline.scatter(built, pipeline.SampleSettings(count=10))


def test_vector_orientation_follows_the_vectors():
    v = _blob()
    vec = np.zeros(v.shape + (3,), np.float32)
    vec[..., 1] = 3.0
    g = _grid(v)
    g.vectors = vec
    built = pipeline.build(g, pipeline.BuildSettings(orient="VECTOR"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=100, scale_by="MAGNITUDE"))
    np.testing.assert_allclose(sc.direction, np.tile([0, 1, 0], (100, 1)), atol=1e-6)
    np.testing.assert_allclose(sc.scale, 3.0, rtol=1e-6)


def test_image_grid_on_a_plane():
    img = np.zeros((16, 8), np.float32)
    img[12:, 6:] = 1.0                      # a bright top-right corner
    M = np.eye(4)
    M[:3, :3] = np.diag([0.25, 0.25, 1.0])
    built = pipeline.build(_grid(img, M), pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=1000))
    assert np.all(sc.positions[:, 0] >= 3.0 - 1e-6) and np.all(sc.positions[:, 1] >= 1.5 - 1e-6)
    assert np.all(sc.positions[:, 2] == 0)
    np.testing.assert_allclose(sc.pdf, 1.0 / (8 * 0.0625), rtol=1e-6)   # uniform on 8 pixels


@pytest.mark.parametrize("bad, match", [
    (dict(importance="FOO"), "importance"), (dict(iso_width=0.0), "iso_width"),
    (dict(gamma=-1.0), "gamma"), (dict(tolerance=float("nan")), "tolerance"),
    (dict(use_clamp=True, clamp_low=1.0, clamp_high=0.0), "clamp"), (dict(orient="UP"), "orient"),
    (dict(negatives="keep"), "negatives"),
])
def test_bad_build_settings(bad, match):
    with pytest.raises(pipeline.SettingsError, match=match):
        pipeline.build(_grid(_blob()), pipeline.BuildSettings(**bad))


@pytest.mark.parametrize("bad, match", [
    (dict(count=0), "count"), (dict(count=2.5), "count"), (dict(seed=-1), "seed"),
    (dict(pattern="halton"), "pattern"), (dict(slice_axis="W"), "slice axis"),
    (dict(slice_axis="Z", slice_position=1.5), "fraction"),
    (dict(slice_axis="Z", slab=-0.1), "slab"), (dict(scale_by="SIZE"), "scale_by"),
])
def test_bad_sample_settings(bad, match):
    built = pipeline.build(_grid(_blob()), pipeline.BuildSettings(orient="NONE"))
    with pytest.raises(pipeline.SettingsError, match=match):
        pipeline.scatter(built, pipeline.SampleSettings(**bad))


def test_empty_importance_says_why():
    v = np.full((4, 4, 4), 0.2, np.float32)
    with pytest.raises(PTreeError, match="isosurface band 5 "):
        pipeline.build(_grid(v), pipeline.BuildSettings(importance="ISOSURFACE", iso_value=5.0,
                                                        iso_width=0.01))


def test_slice_through_empty_layer_is_an_error():
    v = _blob()
    v[:, :, 2] = 0.0
    built = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE"))
    with pytest.raises(PTreeError, match="zero mass"):
        pipeline.scatter(built, pipeline.SampleSettings(count=10, slice_axis="Z",
                                                        slice_position=2.5 / 5))


def test_cache_reuses_the_tree_for_sampling_changes():
    cache = pipeline.TreeCache(capacity=2)
    reads = []

    def read():
        reads.append(1)
        return _grid(_blob())
    s = pipeline.BuildSettings(orient="NONE")
    key = cache.key(("test", 1), s)
    b1 = pipeline.cached_build(cache, key, read, s)
    for seed in range(3):
        pipeline.scatter(pipeline.cached_build(cache, key, read, s),
                         pipeline.SampleSettings(count=10, seed=seed))
    assert len(reads) == 1 and pipeline.cached_build(cache, key, read, s) is b1
    s2 = pipeline.BuildSettings(orient="NONE", tolerance=0.1)
    pipeline.cached_build(cache, cache.key(("test", 1), s2), read, s2)
    assert len(reads) == 2 and len(cache) == 2
    for t in (0.2, 0.3):
        s3 = pipeline.BuildSettings(orient="NONE", tolerance=t)
        pipeline.cached_build(cache, cache.key(("test", 1), s3), read, s3)
    assert len(cache) == 2      # capacity holds


@pytest.mark.parametrize("order", [1, 2])
def test_smoothed_scatter_pdf_is_the_smoothed_density(order):
    v = _blob((6, 5, 4))
    M = _affine()
    g = _grid(v, M)
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=3000, seed=4, order=order))
    x = _index_points(g, sc.positions)
    assert np.all(x >= -1e-4) and np.all(x <= np.array(v.shape) + 1e-4)
    want = built.tree.density(sc.meta["index_points"], order=order) / abs(
        np.linalg.det(M[:3, :3]))
    np.testing.assert_allclose(sc.pdf, want, rtol=1e-5)


def test_smoothed_slice_stays_on_the_plane_with_the_conditional_pdf():
    v = _blob((6, 5, 8))
    built = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(
        count=2000, seed=1, slice_axis="Z", slice_position=0.4, order=1))
    np.testing.assert_allclose(sc.positions[:, 2], 0.4 * 8, atol=1e-5)
    fixed = [np.nan, np.nan, 0.4 * 8]
    joint = built.tree.density(sc.meta["index_points"], order=1)
    np.testing.assert_allclose(sc.pdf, joint / built.tree.marginal(fixed, order=1), rtol=1e-5)


def _collisions(positions, pdf, n, k=3):
    from scipy.spatial import cKDTree
    d = cKDTree(positions).query(positions, k=2)[0][:, 1]
    return float(np.mean(d < 0.5 * (n * pdf.astype(np.float64)) ** (-1.0 / k)))


def test_relax_keeps_count_glyphs_without_clumps_and_says_its_pdf_is_the_target():
    """The relax (sample elimination of 3 x count candidates) in world space: exactly count
    glyphs, none in an empty voxel, ptree_pdf the density they targeted (the tree's, at their
    points), far fewer glyphs closer than half their local spacing than the plain Sobol' ones
    (which have 10-20%), judged in world units on a sheared, anisotropic grid."""
    v = _blob((16, 12, 10))
    M = _affine()
    g = _grid(v, M)
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    n = 3000
    plain = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=4))
    relaxed = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=4, relax=True))
    assert relaxed.positions.shape == (n, 3)
    assert relaxed.meta["relaxed"] and relaxed.meta["candidates"] == 3 * n
    x = _index_points(g, relaxed.positions)
    j = np.minimum(np.floor(x).astype(int), np.array(v.shape) - 1)
    assert np.all(v[j[:, 0], j[:, 1], j[:, 2]] > 0), "a glyph in an empty voxel"
    voxel_volume = abs(np.linalg.det(M[:3, :3]))
    want = v[j[:, 0], j[:, 1], j[:, 2]] / (v.sum(dtype=np.float64) * voxel_volume)
    np.testing.assert_allclose(relaxed.pdf, want, rtol=1e-5)
    assert _collisions(plain.positions, plain.pdf, n) > 0.05
    assert _collisions(relaxed.positions, relaxed.pdf, n) < 0.01


def test_relax_on_a_slice_spaces_glyphs_by_area():
    v = _blob((16, 12, 10))
    built = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE"))
    n = 1500
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=2, slice_axis="Z",
                                                         slice_position=0.5, relax=True))
    assert sc.positions.shape == (n, 3) and np.all(sc.positions[:, 2] == sc.positions[0, 2])
    assert _collisions(sc.positions[:, :2], sc.pdf, n, k=2) < 0.03


@pytest.mark.parametrize("where, dim", [({}, 3), ({"slice_axis": "Z"}, 2),
                                        ({"slice_axis": "Z", "slab": 0.4}, 3)])
def test_relax_judges_spacing_in_the_dimension_of_its_pdf(monkeypatch, where, dim):
    """The elimination's radii are (N pdf)^(-1/dim): a plane's pdf is per unit area (dim 2), an
    axis slab's per unit volume like the whole volume's (dim 3; it was once taken as 2, which
    moves the radii by the wrong power). Relaxed slab glyphs are then rarely closer than half
    their local spacing, where plain Sobol' points often are."""
    v = _blob((16, 12, 10))
    built = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE"))
    seen = []
    inner = pipeline.eliminate

    def eliminate(p, pdf, n, k):
        seen.append(k)
        return inner(p, pdf, n, k=k)
    monkeypatch.setattr(pipeline, "eliminate", eliminate)
    n = 1500
    kw = dict(count=n, seed=2, slice_position=0.5, **where)
    sc = pipeline.scatter(built, pipeline.SampleSettings(relax=True, **kw))
    assert seen == [dim] and sc.positions.shape == (n, 3)
    if where.get("slab"):
        plain = pipeline.scatter(built, pipeline.SampleSettings(**kw))
        assert np.ptp(sc.positions[:, 2]) > 0
        assert _collisions(plain.positions, plain.pdf, n) > 0.05
        assert _collisions(sc.positions, sc.pdf, n) < 0.01


@pytest.mark.parametrize("other", [{"animate": True}, {"frames": "1-4"}])
def test_relax_is_refused_for_animations(other):
    from ptree_addon.settings import table as settings
    with pytest.raises(pipeline.SettingsError, match="flicker"):
        settings.check({"relax": True, **other})


class _Built:
    def __init__(self, nbytes):
        self.nbytes = nbytes


def test_cache_bounds_animated_frames_by_their_memory_budget():
    """Animated frames' trees (keys with ("animate", True)) are kept by bytes under the frame's
    memory budget, not four at a time; other trees keep the count bound; the newest stays."""
    from ptree_addon.sampling.cache import CacheError
    cache = pipeline.TreeCache(capacity=4, max_bytes=1 << 40, frame_capacity=64)
    frame = lambda f: ("VOLUME", "Smoke", f, ("animate", True))   # noqa: E731
    for f in range(10):                      # 10 frames of 100 bytes under a 1000-byte budget
        cache.put(frame(f), _Built(100), budget=1000)
    assert len(cache) == 10 and cache.nbytes == 1000
    cache.put(frame(10), _Built(100), budget=1000)
    assert cache.nbytes <= 1000 and cache.get(frame(0)) is None and cache.get(frame(10))
    cache.put(frame(11), _Built(100), budget=350)        # the budget lowered: 3 fit
    assert cache.nbytes <= 350 and len(cache) == 3
    assert [cache.get(frame(f)) is not None for f in (9, 10, 11)] == [True] * 3
    cache.put(frame(12), _Built(5000), budget=350)       # over the budget alone: kept, alone
    assert len(cache) == 1 and cache.get(frame(12))
    for i in range(6):                                   # scatter trees: four at most
        cache.put(("IMAGE", i), _Built(1))
    assert sum(not cache.is_frame(k) for k in cache._items) == 4
    small = pipeline.TreeCache(frame_capacity=2)
    for f in range(5):
        small.put(frame(f), _Built(1), budget=1 << 30)
    assert len(small) == 2
    for bad in (0, -1, 2.5, True):
        with pytest.raises(CacheError):
            pipeline.TreeCache(capacity=bad)
    with pytest.raises(CacheError):
        cache.put(frame(1), _Built(1), budget=-5)
