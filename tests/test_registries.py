"""The registries (issue 21): a new importance mode, source kind or sampling domain is one
registration, and the settings table, its checks, the cache key and the pipeline take it with no
other file changed. Each test registers a kind that exists only here, and removes it after."""
import numpy as np
import pytest

from ptree_addon import fields
from ptree_addon.fields import modes
from ptree_addon.io.grid import Grid
from ptree_addon.sampling import domains, pipeline
from ptree_addon.settings import kinds, table
from ptree_addon.settings.row import SettingsError


def _square(grid, h, p):
    """The test-only mode's raw importance: the value squared, slab by slab."""
    for s, e in fields.checks.slab_rows(grid.shape[0], int(np.prod(grid.shape[1:]))):
        yield s, e, np.square(grid[s:e].astype(np.float64))


@pytest.fixture
def square_mode():
    modes.register(modes.ImportanceMode(
        "SQUARE", "Square", "The value squared (a test-only mode)", _square,
        zero_hint=lambda values, p: "the test mode's hint"))
    yield "SQUARE"
    modes.unregister("SQUARE")


@pytest.fixture
def test_kind():
    kinds.register(kinds.SourceKind("TESTKIND", "Test", "A test-only source kind", dims=3))
    yield "TESTKIND"
    kinds.unregister("TESTKIND")


def _grid(values):
    return Grid(values=np.asarray(values, np.float32), index_to_world=np.diag([0.5, 1, 2, 1.0]))


def test_a_registered_importance_mode_reaches_the_table_and_the_pipeline(square_mode):
    assert square_mode in table.BY_NAME["importance"].identifiers
    assert table.check({"importance": square_mode}) == {"importance": square_mode}
    rng = np.random.default_rng(3)
    values = rng.uniform(-1, 1, size=(6, 5, 4)).astype(np.float32)
    built = pipeline.build(_grid(values), pipeline.BuildSettings(importance=square_mode))
    # the mode's raw importance, no remap (gamma 1, no clamp): exactly the float64 square,
    # rounded to float32 once
    np.testing.assert_array_equal(built.importance,
                                  np.square(values.astype(np.float64)).astype(np.float32))
    # its zero-importance hint is the mode's own
    with pytest.raises(ValueError, match="the test mode's hint"):
        pipeline.build(_grid(np.zeros((4, 4, 4))), pipeline.BuildSettings(importance=square_mode))
    # and unregistered, it is refused again with the modes there are
    modes.unregister(square_mode)
    with pytest.raises(SettingsError, match="must be one of"):
        table.check({"importance": square_mode})
    with pytest.raises(fields.FieldError, match="unknown importance mode 'SQUARE'"):
        fields.importance(values, square_mode)


def test_a_mode_parameter_row_applies_only_to_the_modes_that_read_it():
    v = table.defaults()
    assert not table.applies(table.BY_NAME["iso_value"], dict(v, importance="VALUE"))
    assert table.applies(table.BY_NAME["iso_value"], dict(v, importance="ISOSURFACE"))
    assert table.applies(table.BY_NAME["contour_sigma"], dict(v, importance="CONTOUR"))
    # the redo panel follows: the iso rows only under an isosurface importance
    assert "iso_width" in table.redo_rows("SCATTER", dict(v, importance="ISOSURFACE"))
    assert "iso_width" not in table.redo_rows("SCATTER", dict(v, importance="GRADIENT"))


def test_a_registered_source_kind_reaches_the_table_and_the_cache_key(test_kind):
    assert test_kind in table.BY_NAME["source"].identifiers
    v = dict(table.defaults(), source=test_kind)
    assert table.check({"source": test_kind}) == {"source": test_kind}
    key = table.cache_key(test_kind, v)
    names = {n for n, _ in key[1:]}
    # every build row for all kinds is in its key, none that names other kinds only
    assert {"importance", "tolerance", "downsample"} <= names
    assert not names & {"grid", "image", "stack_folder", "file_path"}
    # an animated kind's rows follow its registration, not a list of names
    assert not table.BY_NAME["animate"].for_source(test_kind)
    kinds.register(kinds.SourceKind(test_kind, "Test", "", animated=True))
    assert table.BY_NAME["animate"].for_source(test_kind)
    kinds.unregister(test_kind)
    with pytest.raises(SettingsError, match="source must be one of"):
        table.cache_key(test_kind, v)


def _corner(built, s, n, w):
    """A test-only domain: the glyphs in the tree's lowest octant, uniformly (pdf per world
    volume of that octant)."""
    half = np.array(built.tree.shape, float) / 2
    x = domains.uniforms(s, n, built.tree.k) * half
    vol = float(np.prod(half)) * abs(np.linalg.det(w.index_to_world[:3, :3]))
    return domains.Drawn(x, np.full(n, 1.0 / vol), built.tree.k, {"corner": True})


def test_a_registered_sampling_domain_is_what_the_pipeline_samples():
    values = np.ones((8, 8, 8), np.float32)
    built = pipeline.build(_grid(values), pipeline.BuildSettings(orient="NONE"))
    s = pipeline.SampleSettings(count=500, seed=1)
    whole = pipeline.scatter(built, s)
    assert not whole.meta.get("corner")
    domains.register(domains.Domain("corner", lambda s, w: s.count == 500, _corner,
                                    lambda built, s, w: (1.0, 3)), before="region")
    try:
        assert list(domains.DOMAINS)[0] == "corner"
        sc = pipeline.scatter(built, s)
    finally:
        domains.unregister("corner")
    assert sc.meta["corner"] and len(sc.positions) == 500
    M = built.grid.index_to_world
    # every glyph in the lowest octant's world box, with the domain's own pdf
    top = (M[:3, :3] @ (np.array(values.shape) / 2) + M[:3, 3]).astype(np.float32)
    assert (sc.positions >= 0).all() and (sc.positions <= top + 1e-6).all()
    np.testing.assert_allclose(sc.pdf, 1.0 / (4 * 4 * 4 * 0.5 * 1 * 2), rtol=1e-6)
    assert "corner" not in domains.DOMAINS


def test_the_built_in_domains_take_the_scatters_they_did():
    M = np.eye(4)
    s = pipeline.SampleSettings(count=10)
    assert domains.choose(s, domains.Where(M)).name == "volume"
    assert domains.choose(pipeline.SampleSettings(count=10, slice_axis="Z"),
                          domains.Where(M)).name == "slice"
    assert domains.choose(pipeline.SampleSettings(count=10, slice_axis="Z", slab=0.1),
                          domains.Where(M)).name == "slab"
    assert domains.choose(s, domains.Where(M, plane=np.eye(4))).name == "plane"
    assert domains.choose(s, domains.Where(M, region=object())).name == "region"
    with pytest.raises(ValueError, match="no sampling domain 'nope'"):
        domains.register(domains.Domain("x", lambda s, w: True, _corner, _corner), before="nope")
