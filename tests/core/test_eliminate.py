"""Sample elimination (core/eliminate.py): the relax of the glyphs. It is approximate by
design, so the tests bound what it promises: exactly n kept, nested in the candidates, no two
kept points closer than a fraction of their local spacing, the distribution error of the kept
points small against the density (bounded from the sample size), and the conflicts found are
every pair within range (checked against brute force)."""
import numpy as np
import pytest

from ptree_addon.core import ProbabilityTree, PTreeError
from ptree_addon.core import eliminate as E
from tests.core.stats import total_variation
from tests.volumes import centres, gaussians


def brute_pairs(x, r):
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
    rr = np.minimum(r[:, None], r[None, :])
    i, j = np.nonzero(np.triu(d < 2 * rr, 1))
    return {(int(a), int(b)) for a, b in zip(i, j)}


@pytest.mark.parametrize("d", [1, 2, 3])
def test_conflicts_are_every_pair_in_range_once(d):
    rng = np.random.default_rng(d)
    x = rng.random((400, d))
    r = 0.02 * np.exp(rng.normal(0.0, 0.8, 400))          # radii over a range of levels
    i, j, w = E._conflicts(x, r)
    got = {(int(min(a, b)), int(max(a, b))) for a, b in zip(i, j)}
    assert len(got) == i.size                                   # each pair once
    assert got == brute_pairs(x, r)
    dist = np.linalg.norm(x[i] - x[j], axis=1)
    np.testing.assert_allclose(w, (1 - dist / (2 * np.minimum(r[i], r[j]))) ** 8, rtol=1e-12)


def nearest(x):
    from scipy.spatial import cKDTree            # a dev-only check, as in the benchmarks
    return cKDTree(x).query(x, k=2)[0][:, 1]


def test_uniform_points_lose_their_clumps():
    # Random points in the unit cube: the third the elimination keeps has no neighbour closer
    # than 0.45 of the spacing n^(-1/3) (measured 0.57), where random points have 41% of theirs
    # closer than 0.5 (1 - exp(-pi / 6)).
    rng = np.random.default_rng(0)
    n = 1500
    x = rng.random((3 * n, 3))
    keep = E.eliminate(x, np.ones(3 * n), n)
    assert keep.size == n and np.all(np.diff(keep) > 0)
    s = n ** (-1 / 3)
    assert np.mean(nearest(x[:n]) < 0.5 * s) > 0.3                # the random baseline
    assert nearest(x[keep]).min() > 0.45 * s


def test_kept_points_follow_the_density():
    """TV at 8^3 bins between the kept points and the exact bin masses of a blob on a floor
    (32^3). Independent points have E[TV] = sum_b sqrt(p_b) / sqrt(2 pi n) = 0.10 here (n = 8000,
    near-uniform bins; s.d. about 0.003). The kept points are spaced evenly, which moves some mass
    down the density's slopes (where the density falls a candidate has fewer conflicts, so it
    survives more often): what is promised is less error than independent points, bound 0.08
    (measured 0.062 here, 0.03-0.035 on the benchmark blobs; the Sobol' points it starts from
    0.008)."""
    g = gaussians(centres(32, unit=True), ((0.4, 0.55, 0.5), 0.03)) + 0.02
    tree = ProbabilityTree.from_grid(g)
    n = 8000
    x, pdf = tree.sample(3 * n, seed=2, return_pdf=True)
    keep = E.eliminate(x, pdf, n)
    counts = np.histogramdd(x[keep], bins=8, range=[(0, 1)] * 3)[0]
    target = g.reshape(8, 4, 8, 4, 8, 4).sum(axis=(1, 3, 5))
    assert total_variation(counts, target / target.sum()) < 0.08
    # and no glyph has a neighbour closer than half its local spacing (Sobol': 10-15% have)
    d = nearest(x[keep])
    assert np.mean(d < 0.5 * (n * pdf[keep]) ** (-1 / 3)) < 0.01


def test_points_on_a_plane_with_a_density_per_area():
    rng = np.random.default_rng(5)
    n = 800
    xy = rng.random((3 * n, 2))
    x = np.c_[xy, np.full(3 * n, 0.3)]                   # on the plane z = 0.3, in 3D
    keep = E.eliminate(x, np.ones(3 * n), n, k=2)
    assert keep.size == n
    # the spacing is per area: random points have 54% collisions (1 - exp(-pi / 4)), the kept
    # ones about 1%
    assert np.mean(nearest(x[keep]) < 0.5 * n ** -0.5) < 0.05
    assert np.mean(nearest(xy[:n]) < 0.5 * n ** -0.5) > 0.4


@pytest.mark.parametrize("args, match", [
    ((np.zeros((5, 4)), np.ones(5), 2), "d = 1, 2 or 3"),
    ((np.zeros((5, 3)), np.ones(4), 2), "one value per point"),
    ((np.zeros((5, 3)), np.zeros(5), 2), "> 0"),
    ((np.full((5, 3), np.nan), np.ones(5), 2), "finite"),
    ((np.zeros((5, 3)), np.ones(5), 6), r"n must be an integer in \[0, 5\]"),
    ((np.zeros((5, 3)), np.ones(5), 2.0), "n must be an integer"),
])
def test_bad_input_is_refused(args, match):
    with pytest.raises(PTreeError, match=match):
        E.eliminate(*args)


def test_edge_counts():
    x = np.random.default_rng(1).random((10, 2))
    assert E.eliminate(x, np.ones(10), 10).tolist() == list(range(10))
    assert E.eliminate(x, np.ones(10), 0).size == 0
    with pytest.raises(PTreeError, match="dimension"):
        E.eliminate(x, np.ones(10), 5, k=3)
