"""Bad input raises PTreeError (a ValueError) naming the problem."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError


def test_ptree_error_is_a_value_error():
    assert issubclass(PTreeError, ValueError)


@pytest.mark.parametrize("values, match", [
    (np.zeros((3, 3)), "all zero"),
    (np.array([1.0, -2.0, 3.0, -0.5]), r"2 negative entries \(minimum -2.0, first at \(1,\)\)"),
    (np.array([[1.0, np.nan], [np.inf, np.nan]]), r"2 NaN and 1 infinite entries; the first is at index \(0, 1\)"),
    (np.zeros((0, 3)), "empty"),
    (np.float64(3.0), "0-d"),
    (np.array(["a", "b"]), "real numbers"),
    ([[1, 2], [3]], "cannot be read"),
])
def test_bad_grids(values, match):
    with pytest.raises(PTreeError, match=match):
        ProbabilityTree.from_grid(values)


@pytest.mark.parametrize("bounds, match", [
    ([[0, 1]], r"shape \(2, 2\)"),
    ([[0, 1], [2, 2]], "axis 1 have high <= low"),
    ([[0, 1], [3, 2]], "axis 1 have high <= low"),
    ([[0, np.inf], [0, 1]], "finite"),
    ([[1e16, 1e16 + 4], [0, 1]], "too narrow"),
])
def test_bad_bounds(bounds, match):
    with pytest.raises(PTreeError, match=match):
        ProbabilityTree.from_grid(np.ones((4, 4)), bounds=bounds)


@pytest.mark.parametrize("tol", [-0.1, np.nan, np.inf, "x"])
def test_bad_tolerance(tol):
    with pytest.raises(PTreeError, match="tolerance"):
        ProbabilityTree.from_grid(np.ones(4), tolerance=tol)


def test_bad_u_and_fixed():
    tree = ProbabilityTree.from_grid(np.ones((2, 3)))
    with pytest.raises(PTreeError, match=r"shape \(N, 2\), got \(5, 3\)"):
        tree.generate(np.zeros((5, 3)))
    with pytest.raises(PTreeError, match=r"\[0, 1\]; 1 entries do not, the first is 1.5 at row 1"):
        tree.generate([[0, 0], [0, 1.5]])
    with pytest.raises(PTreeError, match=r"\[0, 1\]"):
        tree.generate([[np.nan, 0.5]])
    with pytest.raises(PTreeError, match="length 2"):
        tree.unify([[0.5]], [0.5, np.nan, np.nan])
    with pytest.raises(PTreeError, match=r"shape \(N, 1\)"):
        tree.unify(np.zeros((4, 3)), [0.5, np.nan])
    with pytest.raises(PTreeError, match="NaN"):
        tree.density([[np.nan, 0.2]])
    with pytest.raises(TypeError):
        ProbabilityTree()
