"""Property-based checks over arbitrary small grids (hypothesis): the invariants always hold."""
import numpy as np
import pytest

hyp = pytest.importorskip("hypothesis")
from hypothesis import given, settings, strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from ptree_addon.core import ProbabilityTree, PTreeError  # noqa: E402

values = st.one_of(st.just(0.0), st.floats(1e-30, 1e30), st.floats(0.0, 1.0))
grids = st.integers(1, 3).flatmap(
    lambda k: hnp.arrays(np.float64, hnp.array_shapes(min_dims=k, max_dims=k, max_side=6),
                         elements=values))


@settings(max_examples=150, deadline=None)
@given(grid=grids, tol=st.sampled_from([0.0, 0.01, 0.3]), seed=st.integers(0, 2**32),
       pattern=st.sampled_from(["random", "jitter", "sobol"]), data=st.data())
def test_invariants(grid, tol, seed, pattern, data):
    if not grid.any():
        with pytest.raises(PTreeError, match="all zero"):
            ProbabilityTree.from_grid(grid)
        return
    k = grid.ndim
    tree = ProbabilityTree.from_grid(grid, tolerance=tol)
    assert tree.error <= tol + 1e-12
    x, pdf = tree.sample(64, seed=seed, pattern=pattern, return_pdf=True)
    assert np.all(x >= 0) and np.all(x < 1)
    assert np.all(pdf > 0)
    np.testing.assert_array_equal(pdf, tree.density(x))
    if tol == 0:
        assert np.all(grid[tuple(tree.voxel_index(x).T)] > 0)
    if k >= 2:
        axis = data.draw(st.integers(0, k - 1))
        c = data.draw(st.floats(0.0, 1.0))
        fixed = np.full(k, np.nan)
        fixed[axis] = c
        if tree.marginal(fixed) == 0:
            with pytest.raises(PTreeError, match="zero mass"):
                tree.unify(np.full((4, k), 0.5), fixed)
            return
        xs, ps = tree.unify(np.random.default_rng(seed % 1000).random((64, k)), fixed)
        assert np.all(xs[:, axis] == c)
        assert np.all(ps > 0)
        np.testing.assert_array_equal(ps, tree.density(xs))
