"""No silent change of a value, and the memory budget as a setting: every refusal's message and
exit code, before any work. Pure Python parts (the batch CLI refuses these before it imports
bpy, so ``batch.main`` runs here without Blender)."""
import errno

import numpy as np
import pytest

from ptree_addon.app import batch
from ptree_addon.io import failures, memory
from ptree_addon.sampling import pipeline
from ptree_addon.settings import table
from ptree_addon.io.errors import BudgetError
from ptree_addon.io.grid import Grid, check_budget
from ptree_addon.io.memory import default_budget

GIB = 1 << 30


@pytest.fixture
def vdb_file(tmp_path):
    p = tmp_path / "any.vdb"           # only its existence is checked before these refusals
    p.write_bytes(b"x")
    return str(p)


def _refused(argv, capsys):
    """(exit code, stderr) of the batch CLI for ``argv``."""
    try:
        code = batch.main(argv)
    except SystemExit as e:              # argparse's exit 2
        code = e.code
    return code, capsys.readouterr().err


# ----------------------------------------------------------------------------- the budget row
def test_budget_row_is_a_setting_everywhere_but_the_cache_key():
    s = table.BY_NAME["budget"]
    assert (s.kind, s.default, s.min, s.options) == ("float", 0.0, 0.0, ("--budget",))
    assert s.panel and s.operator and not s.build
    assert "budget" in pipeline.SampleSettings.__dataclass_fields__
    base = table.defaults()
    for kind in table.kinds.names():                     # a new budget never rebuilds a tree
        assert table.cache_key(kind, base) == table.cache_key(kind, dict(base, budget=2.0))


def test_budget_zero_is_automatic_and_gib_otherwise():
    assert memory.budget_bytes(0) == memory.budget_bytes(0.0) == default_budget()
    assert memory.budget_bytes(0.5) == GIB // 2
    assert "automatic" in memory.describe(0) and memory.describe(2) == "2 GiB"
    with pytest.raises(table.SettingsError, match="budget must be >= 0"):
        table.BY_NAME["budget"].check(-1.0)


# --------------------------------------------------------------------- counts against memory
def test_a_count_over_the_budget_is_refused_with_the_figure_and_what_fits():
    fits = (2 * GIB) // memory.BYTES_PER_GLYPH
    table.check({"count": fits, "budget": 2.0})                 # exactly what fits passes
    with pytest.raises(table.SettingsError) as e:
        table.check({"count": fits + 1, "budget": 2.0})
    msg = str(e.value)
    assert f"{fits + 1:,} glyphs need about 2 GiB" in msg
    assert f"{memory.BYTES_PER_GLYPH} bytes each" in msg and "points mesh" in msg
    assert f"over the memory budget of 2 GiB; {fits:,} fit" in msg
    assert "raise --budget / Budget in the panel" in msg


def test_drawn_glyphs_cost_what_was_measured_for_a_render():
    # io/memory.py: 159 bytes a glyph measured for the batch with --out, 994 for --render (10^6)
    assert 159 * 1.2 <= memory.BYTES_PER_GLYPH <= 159 * 1.5
    assert 994 * 1.2 <= memory.DRAWN_BYTES_PER_GLYPH <= 994 * 1.5
    fits = (2 * GIB) // memory.DRAWN_BYTES_PER_GLYPH
    table.check({"count": fits, "budget": 2.0, "render": "x.png"})
    table.check({"count": fits + 1, "budget": 2.0})                  # not drawn: fits
    for v, kw in (({"render": "x.png"}, {}), ({}, {"drawn": True})):
        with pytest.raises(table.SettingsError) as e:
            table.check(dict(v, count=fits + 1, budget=2.0), **kw)
        assert "drawn in a viewport or a render" in str(e.value)
        assert f"; {fits:,} fit" in str(e.value) and "evaluated instances 270" in str(e.value)


def test_the_relax_counts_its_three_candidates_a_glyph():
    fits = (2 * GIB) // memory.BYTES_PER_GLYPH // 3
    table.check({"count": fits, "budget": 2.0, "relax": True})
    with pytest.raises(table.SettingsError, match=rf"relax draws 3 a glyph.*; {fits:,} fit"):
        table.check({"count": fits + 1, "budget": 2.0, "relax": True})
    table.check({"count": fits + 1, "budget": 2.0})              # without it, that fits


def test_the_pipeline_refuses_the_count_before_sampling():
    s = pipeline.SampleSettings(count=10**9, budget=1.0)
    with pytest.raises(table.SettingsError, match="glyphs need about"):
        s.validate()


def test_cli_count_over_the_budget_exits_2_before_any_work(vdb_file, capsys):
    code, err = _refused(["--volume", vdb_file, "--count", "100000000"], capsys)
    assert code == batch.EXIT_ARGS
    assert "ptree batch: error: 100,000,000 glyphs need about" in err
    assert "fit: lower the count, or raise --budget" in err


@pytest.mark.parametrize("argv, match", [
    (["--iso-width", "-1"], "iso_width must be > 0, got -1.0"),
    (["--budget", "-0.5"], "budget must be >= 0, got -0.5"),
    (["--count", "100", "--budget", "0.00001"], "100 glyphs need about 19.5 KiB"),
    (["--count", "100", "--budget", "0.0001", "--render", "x.png"],
     "100 glyphs need about 122 KiB (1250 bytes each, drawn in a viewport or a render"),
    (["--count", "2.5"], "expected a whole number"), (["--count", "100x"], "got '100x'"),
])
def test_cli_refusals_exit_2_with_the_limit(vdb_file, capsys, argv, match):
    code, err = _refused(["--volume", vdb_file] + argv, capsys)
    assert code == batch.EXIT_ARGS and match in err, err


def test_cli_voxel_size_zero_is_refused_not_made_tiny(tmp_path, capsys):
    code, err = _refused(["--stack", str(tmp_path), "--voxel-size", "0", "1", "1"], capsys)
    assert code == batch.EXIT_ARGS and "voxel_size must be > 0, got 0.0" in err


# ------------------------------------------------------------------------------ output paths
@pytest.mark.parametrize("opt, path, match", [
    ("--out", "/nonexistent/dir/out.blend", "the folder '/nonexistent/dir' does not exist"),
    ("--render", "/nonexistent/dir/out.png", "the folder '/nonexistent/dir' does not exist"),
    ("--render", "/proc/out.png", "cannot write in '/proc'"),
])
def test_unwritable_outputs_are_refused_before_any_work(vdb_file, capsys, opt, path, match):
    code, err = _refused(["--volume", vdb_file, opt, path], capsys)
    assert code == batch.EXIT_DATA and match in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_an_output_that_is_a_folder_or_too_big_for_the_disk(tmp_path, vdb_file, capsys):
    code, err = _refused(["--volume", vdb_file, "--out", str(tmp_path)], capsys)
    assert code == batch.EXIT_DATA and "is a folder; give a file name" in err
    msg = failures.unwritable(str(tmp_path / "x.blend"), "--out", need=1 << 62)
    assert "free, the file needs about" in msg
    assert failures.unwritable(str(tmp_path / "x.blend"), "--out", need=1) == ""
    assert not list(tmp_path.glob(".ptree_write_check_*"))       # the probe is removed


def test_an_output_that_is_a_fifo_is_refused(tmp_path, vdb_file, capsys):
    import os
    fifo = tmp_path / "pipe.blend"
    os.mkfifo(fifo)                       # never a /dev file: saving renames over the target
    for opt in ("--out", "--render"):
        target = str(fifo) if opt == "--out" else str(tmp_path / "pic.png")
        if opt == "--render":
            os.mkfifo(target)
        code, err = _refused(["--volume", vdb_file, opt, target], capsys)
        assert code == batch.EXIT_DATA, err
        assert f"{opt} {target!r} exists and is not a regular file (a device, a fifo" in err
        assert err.count("\n") == 1 and "Traceback" not in err
    # an existing regular file is still fine to replace
    ordinary = tmp_path / "old.blend"
    ordinary.write_bytes(b"")
    assert failures.unwritable(str(ordinary), "--out") == ""


# ------------------------------------------------------------ values the batch would ignore
@pytest.mark.parametrize("argv, match", [
    (["--slice", "Z=0.4", "--region", "CAMERA"],
     "--region restricts the volume scatter, not a slice: a slice (--slice) already lies"),
    (["--slice", "Z=0.4", "--region-object", "Box"],
     "--region-object restricts the volume scatter, not a slice: a slice (--slice)"),
    (["--plane-object", "Plane", "--region", "OBJECT", "--region-object", "Box"],
     "drop --region, or drop --plane-object to scatter inside the region"),
    (["--size", "0"], "glyph_size must be > 0, got 0.0"),
    (["--size", "-0.1"], "glyph_size must be > 0, got -0.1"),
    (["--render", "x.jpg"], "--render writes a PNG picture: give a file name ending in .png, "
     "got 'x.jpg'"),
])
def test_cli_refuses_values_it_would_ignore_or_that_show_nothing(vdb_file, capsys, argv, match):
    code, err = _refused(["--volume", vdb_file] + argv, capsys)
    assert code == batch.EXIT_ARGS and match in err, err
    assert "Traceback" not in err


def test_cli_still_takes_a_region_without_a_slice_and_a_png(vdb_file, capsys):
    from ptree_addon.settings import cli
    args = cli.parser().parse_args(["--volume", vdb_file, "--region", "CAMERA", "--render",
                                    "pic.PNG", "--size", "1e-4"])
    v = cli.cli_values(args)
    assert v["region"] == "CAMERA" and v["glyph_size"] == 1e-4 and not v["glyph_size_auto"]


# ----------------------------------------------------------------------- grids and the budget
def test_grid_refusal_names_the_budget_setting_and_the_downsample_that_fits():
    with pytest.raises(BudgetError) as e:
        check_budget((64, 64, 64), 4, budget=100_000, path="f.vdb", grid="density")
    msg = str(e.value)
    assert "a dense copy of the 64x64x64 grid needs 1 MiB, over the memory budget of 97.7 KiB" \
        in msg
    assert e.value.factor == 3 and "downsample by 3 per axis" in msg
    assert "--downsample 3 / Downsample 3 in the panel" in msg
    assert "raise --budget / Budget in the panel" in msg


def test_build_uses_the_budget_it_is_given():
    v = np.ones((16, 16, 16), np.float32)
    g = Grid(values=v, index_to_world=np.eye(4), source="test", name="density")
    need = v.nbytes * pipeline.BUILD_COPIES    # the build's measured peak, in grid copies
    with pytest.raises(BudgetError, match=f"{pipeline.BUILD_COPIES} dense copies of the "
                       "16x16x16 grid need"):
        pipeline.build(g, pipeline.BuildSettings(), budget=need - 1)
    assert pipeline.build(g, pipeline.BuildSettings(), budget=need).tree.n_leaves >= 1


# --------------------------------------------------------------------- expected failures
@pytest.mark.parametrize("exc, want", [
    (MemoryError("Unable to allocate 7.45 GiB for an array"),
     "out of memory (Unable to allocate 7.45 GiB for an array): lower the count"),
    (OSError(errno.ENOSPC, "No space left on device", "/d/out.blend"),
     "the disk is full (/d/out.blend)"),
    (PermissionError(errno.EACCES, "Permission denied", "/d/out.png"),
     "permission denied (/d/out.png)"),
    (RuntimeError("Error: Cannot open file /d/o.blend@ for writing: No such file\n"),
     "Cannot open file /d/o.blend@ for writing: No such file"),
])
def test_expected_failures_are_one_line(exc, want):
    text = failures.failure_text(exc)
    assert text.startswith(want) and "\n" not in text
