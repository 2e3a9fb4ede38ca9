"""Signed data: the importance "contour level in standard deviations" (cryo-EM maps) and what
the negatives policy CLIP drops, in the fields, the pipeline and the settings table.

The contour importance is exactly max(v - (mean + k sigma), 0) with the map's own mean and
population standard deviation: checked against numpy, for its invariance under v -> a v + b
(a level in units of sigma is), on Gaussian noise against the normal law, and through the tree:
glyphs only where the map is above the level, distributed as v - level (chi-square).
"""
import math

import numpy as np
import pytest

from ptree_addon import fields
from ptree_addon.sampling import pipeline
from ptree_addon.settings import table
from ptree_addon.core import PTreeError
from ptree_addon.io.grid import Grid
from tests.core.stats import ALPHA_Z, assert_chi_square, histogram
from tests.volumes import em_map as _em_map


def _reference(v, k):
    v64 = v.astype(np.float64)
    return np.maximum(v64 - (v64.mean() + k * v64.std()), 0.0)


@pytest.mark.parametrize("k", [-1.0, 0.0, 1.0, 2.5])
def test_contour_importance_is_the_density_above_mean_plus_k_sigma(k, monkeypatch):
    v = _em_map()
    want = _reference(v, k)
    got = fields.importance(v, "CONTOUR", contour_sigma=k)
    assert got.dtype == np.float32 and got.shape == v.shape
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # the mean and sigma are the whole map's even when it is read in many slabs
    monkeypatch.setattr(fields.checks, "SLAB", 37)
    np.testing.assert_allclose(fields.importance(v, "CONTOUR", contour_sigma=k), want,
                               rtol=1e-6, atol=1e-6)
    level, mean, sigma = fields.contour_level(v, k)
    assert mean == pytest.approx(float(v.astype(np.float64).mean()), rel=1e-12, abs=1e-12)
    assert sigma == pytest.approx(float(v.astype(np.float64).std()), rel=1e-12)
    assert level == pytest.approx(mean + k * sigma, rel=1e-12, abs=1e-12)


def test_a_level_in_sigma_units_does_not_depend_on_the_map_scale_or_offset():
    v = _em_map()
    a, b = 7.5, -3.25
    base = fields.importance(v, "CONTOUR", contour_sigma=1.5).astype(np.float64)
    moved = fields.importance(a * v.astype(np.float64) + b, "CONTOUR", contour_sigma=1.5)
    np.testing.assert_allclose(moved, a * base, rtol=1e-5, atol=1e-5 * a)


def test_on_gaussian_noise_the_level_cuts_the_normal_tail():
    n, k = 400_000, 1.0
    v = np.random.default_rng(11).normal(2.0, 0.5, (n,)).astype(np.float32)
    imp = fields.importance(v, "CONTOUR", contour_sigma=k).astype(np.float64)
    tail = 0.5 * math.erfc(k / math.sqrt(2))                   # P(Z > k)
    phi = math.exp(-k * k / 2) / math.sqrt(2 * math.pi)
    # sd of the fraction above: the binomial's, plus the level's own (mean and sigma are the
    # sample's: sd sigma/sqrt(n) and sigma/sqrt(2n), moving the fraction by phi(k) per sigma)
    sd = math.sqrt(tail * (1 - tail) + phi ** 2 * (1 + k * k / 2)) / math.sqrt(n)
    above = np.count_nonzero(imp) / n
    assert abs(above - tail) < ALPHA_Z * sd
    # E[max(v - level, 0)] = sigma (phi(k) - k P(Z > k)); each term's sd is below sigma/sqrt(n)
    assert abs(imp.mean() - 0.5 * (phi - k * tail)) < ALPHA_Z * 0.5 * math.sqrt(2.5 / n)


def test_clipped_negatives_counts_voxels_and_mass_exactly():
    v = np.array([[-1.0, 2.0, 0.0], [-3.0, 4.0, 0.5]], np.float32)
    c = fields.clipped_negatives(v)
    assert c == {"voxels": 2, "fraction": 2 / 6, "mass": 4.0 / 10.5}
    assert fields.clipped_negatives(np.abs(v))["voxels"] == 0


# ------------------------------------------------------------------------------ the pipeline
def _grid(v):
    return Grid(values=v, index_to_world=np.eye(4), source="em.map", name="density")


def test_glyphs_fill_what_lies_above_the_contour_level_distributed_as_the_excess():
    v = _em_map()
    k = 1.0
    built = pipeline.build(_grid(v), pipeline.BuildSettings(importance="CONTOUR",
                                                            contour_sigma=k, orient="NONE"))
    level = fields.contour_level(v, k)[0]
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=30000, seed=3, pattern="random"))
    assert (sc.value > level).all()                 # the voxel's own value, above the level
    target = _reference(v, k)
    counts = histogram(sc.positions.astype(np.float64),
                       np.array([[0, n] for n in v.shape], float), v.shape)
    assert_chi_square(counts, target / target.sum(), "contour")
    assert built.clipped is None                    # nothing "clipped": the level is the point


def test_clip_reports_what_it_dropped_and_abs_drops_nothing():
    v = _em_map()
    want = fields.clipped_negatives(v)
    assert 0.3 < want["fraction"] < 0.9             # a signed map: many negative voxels
    built = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE"))
    assert built.clipped == want and built.stats()["clipped"] == want
    assert want["voxels"] == int((v < 0).sum())
    absolute = pipeline.build(_grid(v), pipeline.BuildSettings(orient="NONE", negatives="ABS"))
    assert absolute.clipped is None and absolute.stats()["clipped"] is None
    positive = pipeline.build(_grid(np.abs(v)), pipeline.BuildSettings(orient="NONE"))
    assert positive.clipped is None


def test_a_level_above_the_map_is_refused_naming_the_level():
    v = _em_map()
    with pytest.raises(PTreeError, match=r"contour level mean \+ 50 sigma = .* leaves no value "
                                         r"above it; lower the level"):
        pipeline.build(_grid(v), pipeline.BuildSettings(importance="CONTOUR", contour_sigma=50.0))


def test_the_table_offers_the_contour_importance():
    assert table.BY_NAME["importance"].choices == fields.modes.names()
    s = table.BY_NAME["contour_sigma"]
    assert s.build and s.default == 1.0 and s.options == ("--contour-sigma",)
    assert "max(value - level, 0)" in dict((i[0], i[2]) for i in table.BY_NAME["importance"]
                                           .enum_items)["CONTOUR"]
    base = dict(table.defaults(), importance="CONTOUR")
    assert table.cache_key("VOLUME", base) != table.cache_key("VOLUME",
                                                              dict(base, contour_sigma=2.0))
    with pytest.raises(table.SettingsError, match="contour_sigma must be a finite number"):
        s.check(float("nan"))


def test_cli_contour_sigma(tmp_path, capsys):
    from ptree_addon.app import batch
    args = batch.parser().parse_args(["--volume", "x.vdb", "--importance", "CONTOUR",
                                      "--contour-sigma", "2.5"])
    v = batch.cli_values(args)
    assert (v["importance"], v["contour_sigma"]) == ("CONTOUR", 2.5)
    with pytest.raises(SystemExit) as e:
        batch.main(["--volume", "x.vdb", "--contour-sigma", "inf"])
    assert e.value.code == batch.EXIT_ARGS
    assert "contour_sigma must be a finite number, got inf" in capsys.readouterr().err
