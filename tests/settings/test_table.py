"""The settings table (``ptree_addon.settings.table``): every row reaches the panel, the operators and
the CLI, and every build-relevant row reaches the tree-cache key. Pure Python parts here; the
bpy parts skip without Blender."""
import argparse

import pytest

from ptree_addon.sampling import pipeline
from ptree_addon.settings import table


def _other_value(s, values):
    """A valid value of row ``s`` different from ``values[s.name]``."""
    v = values[s.name]
    if s.kind == "enum":
        return next(c for c in s.choices if c != v)
    if s.kind == "bool":
        return not v
    if s.kind == "int":
        return v + 1 if s.max is None or v + 1 <= s.max else v - 1
    if s.kind == "float":
        return v + 0.25 if s.max is None or v + 0.25 <= s.max else v - 0.25
    if s.kind == "vector":
        return tuple(c * 2 for c in v)
    if s.kind in ("str", "path"):
        return v + "_other"
    if s.kind == "datablock":
        class Named:                      # cache_key keys datablocks by name_full
            name_full = "Other"
        return Named()
    raise AssertionError(s.kind)


def _satisfy(s, values):
    """Values in which row ``s`` applies (e.g. importance ISOSURFACE for iso_value): try each
    choice of each enum and bool row until ``applies`` holds."""
    v = dict(values)
    if s.applies is None or s.applies(v):
        return v
    for other in table.SETTINGS:
        options = other.choices if other.kind == "enum" else (True, False) \
            if other.kind == "bool" else ()
        for c in options:
            if s.applies(dict(v, **{other.name: c})):
                return dict(v, **{other.name: c})
    raise AssertionError(f"cannot make {s.name} apply")


@pytest.mark.parametrize("kind", table.kinds.names())
def test_every_build_setting_changes_the_cache_key(kind):
    rows = table.build_rows(kind)
    assert rows, kind
    for s in rows:
        base = _satisfy(s, table.defaults())
        changed = dict(base, **{s.name: _other_value(s, base)})
        assert table.cache_key(kind, base) != table.cache_key(kind, changed), \
            f"{s.name} is build-relevant but does not change the {kind} cache key"


def test_source_and_importance_rows_are_build_relevant():
    # a reader option or importance setting that is not in the key would silently reuse a
    # stale tree: the groups the tree depends on are build rows by rule, not by memory
    for s in table.group("source", "importance"):
        assert s.build, s.name
    # and the pipeline's build record holds only build rows
    for name in pipeline.BuildSettings.__dataclass_fields__:
        assert table.BY_NAME[name].build, name


def test_sampling_settings_do_not_change_the_key():
    base = table.defaults()
    for s in table.group("sampling", "glyph", "slice"):
        if s.build:
            continue
        changed = dict(base, **{s.name: _other_value(s, base)})
        for kind in table.kinds.names():
            assert table.cache_key(kind, base) == table.cache_key(kind, changed), s.name


def test_setting_that_does_not_apply_reuses_the_tree():
    base = table.defaults()                              # importance VALUE
    assert table.cache_key("VOLUME", base) == table.cache_key("VOLUME", dict(base, iso_value=3.0))
    iso = dict(base, importance="ISOSURFACE")
    assert table.cache_key("VOLUME", iso) != table.cache_key("VOLUME", dict(iso, iso_value=3.0))


@pytest.mark.parametrize("name, bad, match", [
    ("count", 0, r"count must be >= 1"), ("count", 2.5, "integer"),
    ("count", table.MAX_COUNT + 1, "<= " + f"{table.MAX_COUNT:g}".replace("+", "\\+")), ("iso_width", -1.0, "> 0"),
    ("gamma", 0.0, "> 0"), ("voxel_size", (0.0, 1.0, 1.0), "voxel_size must be > 0"),
    ("order", 2.0, "one of"), ("order", True, "one of"), ("pattern", "halton", "one of"),
    ("slab", 1.5, "<= 1"), ("tolerance", float("inf"), "finite"),
])
def test_rows_refuse_out_of_range_values_naming_the_limit(name, bad, match):
    with pytest.raises(table.SettingsError, match=match):
        table.BY_NAME[name].check(bad)


def test_rows_are_well_formed():
    for s in table.SETTINGS:
        assert s.label and s.group in table.GROUPS, s.name
        assert s.check(s.default) == s.default or s.nullable or s.kind == "datablock", s.name
        if s.kind == "enum":
            assert s.enum_items and len(set(s.identifiers)) == len(s.enum_items), s.name
            assert s.default in s.choices, s.name


def test_every_cli_row_is_an_option_of_the_batch_parser():
    from ptree_addon.app import batch
    p = batch.parser()
    dests = {a.dest for a in p._actions}
    strings = {o for a in p._actions for o in a.option_strings}
    for s in table.SETTINGS:
        if s.options:
            assert s.name in dests, f"table row {s.name} has no CLI option"
            assert set(s.options) <= strings, s.name
    # the rows kept out of the CLI are exactly these, each with its own CLI form
    assert {s.name for s in table.SETTINGS if not s.options} == {
        "source", "image", "stack_folder", "file_path", "use_clamp", "clamp_low", "clamp_high",
        "slice_axis", "slice_position", "slice_live", "glyph_size_auto", "animate"}


@pytest.mark.parametrize("text, want", [("100000", 100000), ("1e5", 100000),
                                        ("100_000", 100000), ("100k", 100000), ("2M", 2000000)])
def test_cli_counts_as_people_write_them(text, want):
    from ptree_addon.app import batch
    args = batch.parser().parse_args(["--volume", "x.vdb", "--count", text])
    assert batch.cli_values(args)["count"] == want


@pytest.mark.parametrize("argv, match", [
    (["--iso-width", "-1"], "iso_width must be > 0"), (["--count", "0"], "count must be >= 1"),
    (["--count", "1.5"], "whole number"), (["--voxel-size", "0", "1", "1"], "voxel_size"),
    (["--order", "3"], "order must be one of (0, 1, 2)"), (["--scale-by-value", "2"], "<= 1"),
])
def test_cli_refuses_out_of_range_values(argv, match, capsys):
    from ptree_addon.app import batch
    with pytest.raises(SystemExit) as e:
        batch.cli_values(batch.parser().parse_args(["--volume", "x.vdb"] + argv)) \
            if argv[0] != "--voxel-size" else batch.main(["--stack", "/nonexistent"] + argv)
    assert e.value.code == batch.EXIT_ARGS
    assert match in capsys.readouterr().err


# the only panel rows that are not operator arguments: each is UI state, not a scatter input.
# A row given operator=False by mistake (so scripts cannot pass it) fails here.
UI_ONLY = {"slice_live"}


def test_panel_rows_that_are_no_operator_argument_are_exactly_the_ui_only_ones():
    assert {s.name for s in table.SETTINGS if s.panel and not s.operator} == UI_ONLY


def test_the_tables_choices_are_the_fields_modes():
    # the fields check their modes against tuples of their own (fields is below the table):
    # the same identifiers, so a choice added to a row is not refused by the fields (and the
    # fields' order is kept: their refusals list it)
    from ptree_addon import fields
    assert set(table.BY_NAME["negatives"].choices) == set(fields.NEGATIVES)
    assert table.BY_NAME["orient"].choices == fields.ORIENT
    assert table.BY_NAME["importance"].choices == fields.modes.names()


def test_refusals_name_settings_as_the_cli_spells_them():
    """A refusal written for scripts (name='A' or 'B') reads as the batch's flags there, for
    any setting of the table; other name=value text is left as it is."""
    from ptree_addon.settings.cli import cli_text
    assert cli_text("use negatives='ABS' or 'CLIP', or shift the data") == \
        "use --negatives ABS or CLIP, or shift the data"
    assert cli_text("orient='VECTOR' needs a vec3 grid") == "--orient VECTOR needs a vec3 grid"
    assert cli_text("relax='x' and foo='bar'") == "--relax x and foo='bar'"
