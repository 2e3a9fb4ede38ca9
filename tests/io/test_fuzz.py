"""Fuzzing the VDB and image readers with damaged files (``tests/io/fuzz_child.py`` does the work).

Seed files are written by ``write_vdb`` / openvdb and by Blender's image saving, then mutated
deterministically from a seed: bit flips, byte-range overwrites, truncation, hostile values in
header, descriptor and tree fields, swapped grid type names, duplicated/removed/swapped grids,
metadata entries and leaf buffers; PNG/BMP truncation, bit flips, huge declared sizes, bad header
fields and chunk edits. Every file is read in a child process (memory-limited, with a timeout)
the ways the add-on reads it; each must end in ``ReadError`` or a valid read, never a signal,
a hang or another exception.

    PTREE_FUZZ_CASES=20000 .venv-bpy50/bin/python -m pytest -s tests/io/test_fuzz.py   # long run
    PTREE_FUZZ_REPORT=1 ...   also write the summary table into docs/reliability.md

Knobs: PTREE_FUZZ_CASES (VDB cases, default 500), PTREE_FUZZ_IMAGE_CASES (default 100, or a
fifth of the VDB cases when those are set), PTREE_FUZZ_SEED (1), PTREE_FUZZ_TIMEOUT (seconds per
case, 30), PTREE_FUZZ_MEM_MIB (the child's address-space limit, 4096), PTREE_FUZZ_JOBS (1).
The runs need a bpy wheel (they skip elsewhere); the regression files' Python-check test runs
everywhere.
"""
import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import fuzz_child as fz  # noqa: E402

from ptree_addon.io import image, vdb, vdb_native  # noqa: E402
from ptree_addon.io.errors import ReadError  # noqa: E402

CASES_DIR = Path(__file__).resolve().parent / "fuzz_cases"
INDEX = CASES_DIR / "cases.json"

needs_bpy = pytest.mark.skipif(importlib.util.find_spec("bpy") is None,
                               reason="needs the bpy wheel (.venv-test-bpy45/50): the children "
                                      "read through Blender's openvdb and image loading")


def _counts():
    n_vdb = int(os.environ.get("PTREE_FUZZ_CASES", 500))
    default_img = 100 if "PTREE_FUZZ_CASES" not in os.environ else max(1, n_vdb // 5)
    return n_vdb, int(os.environ.get("PTREE_FUZZ_IMAGE_CASES", default_img))


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return fz.make_base_files(str(tmp_path_factory.mktemp("fuzz_bases")))


# ---------------------------------------------------------------------------------------------
# the engine

@needs_bpy
def test_mutations_are_deterministic_and_cover_every_class(bases):
    files, _ = bases
    a = fz.make_cases(files, 140, 60, seed=3)
    b = fz.make_cases(files, 140, 60, seed=3)
    assert [c["data"] for c in a] == [c["data"] for c in b]
    assert [c["data"] for c in fz.make_cases(files, 140, 60, seed=4)] != [c["data"] for c in a]
    assert {c["klass"] for c in a if c["kind"] == "vdb"} == set(fz.VDB_CLASSES)
    assert {c["klass"].split(":")[1] for c in a if c["kind"] == "image"} == \
        set(fz.IMAGE_CLASSES)
    assert {c["base"] for c in a} == set(files)          # every seed file is used
    assert all(c["data"] != files[c["base"]] or "not applicable" in c["note"] for c in a)


@needs_bpy
def test_the_layout_walker_understands_every_seed_file(bases):
    # The targeted mutations rely on it: every grid's topology and buffers walked to the byte.
    files, _ = bases
    for name, data in files.items():
        if not name.endswith(".vdb"):
            continue
        lay = fz.VdbLayout(data)
        assert lay.grids, name
        for g in lay.grids:
            assert g["leaves"] and all("buffer" in lf for lf in g["leaves"]), (name, g["name"])
            assert g["leaves"][-1]["buffer"][1] == g["epos"], (name, g["name"])
        assert fz.VdbModel(data, lay).bytes() == data, name


# ---------------------------------------------------------------------------------------------
# the run

@needs_bpy
def test_fuzz_every_case_is_a_read_error_or_a_valid_read(tmp_path, capsys):
    n_vdb, n_img = _counts()
    seed = int(os.environ.get("PTREE_FUZZ_SEED", 1))
    keep = tmp_path / "failed"
    cases, results, env = fz.fuzz(n_vdb, n_img, seed, workdir=str(tmp_path / "work"),
                                  keep=str(keep), jobs=int(os.environ.get("PTREE_FUZZ_JOBS", 1)))
    assert len(results) == n_vdb + n_img and all(r is not None for r in results)
    md = fz.table(fz.summarize(cases, results),
                  f"{env['label']}: seed {seed}, {n_vdb} VDB + {n_img} image cases")
    with capsys.disabled():
        print("\n" + md)
    if os.environ.get("PTREE_FUZZ_REPORT") == "1":
        fz.write_report(env["key"], md)
    bad = fz.failures(cases, results)
    assert not bad, (f"{len(bad)} cases crashed, hung or raised something else (files kept in "
                     f"{keep}):\n" + "\n".join(fz.describe_failure(c, r) for c, r in bad[:20]))


# ---------------------------------------------------------------------------------------------
# files that once crashed or hung: each must now be a ReadError

def _regression_cases():
    if not INDEX.exists():
        return []
    return json.loads(INDEX.read_text())


def test_regression_index_lists_every_file():
    files = {p.name for p in CASES_DIR.iterdir()} - {"cases.json"} if CASES_DIR.exists() \
        else set()
    assert files == {c["file"] for c in _regression_cases()}


@pytest.mark.parametrize("case", [c for c in _regression_cases() if c.get("python_check")],
                         ids=lambda c: c["file"])
def test_regression_refused_before_native_code(case, tmp_path, monkeypatch):
    """The guard for these is a Python check of the file: neither openvdb nor Blender's image
    loading sees them (runs in every environment, openvdb and bpy or not)."""
    monkeypatch.setattr(vdb_native, "import_openvdb",
                        lambda: pytest.fail("openvdb was reached with " + case["file"]))
    p = tmp_path / case["file"].replace(".gz", "")
    p.write_bytes(fz.read_regression_file(str(CASES_DIR / case["file"])))
    with pytest.raises(ReadError, match=case["match"]):
        if ".vdb" in p.name:
            vdb.read_vdb(p, case.get("grid", "density"))
        else:                     # what read_image_file / read_stack do before bpy loads it
            image.check_file(str(p))


@needs_bpy
def test_regression_files_in_a_child(tmp_path):
    """All of them, read every way (list, each grid, vectors, Blender's grid list) in a child
    process, so a regression shows as a failure here rather than a crash of pytest."""
    cases = []
    for c in _regression_cases():
        data = fz.read_regression_file(str(CASES_DIR / c["file"]))
        kind = "vdb" if ".vdb" in c["file"] else "image"
        cases.append({"id": c["file"].split(".")[0], "kind": kind, "klass": "regression",
                      "base": c["file"].replace(".gz", ""), "note": c["what"], "data": data})
    if not cases:
        pytest.skip("no regression files")
    results = fz.run_cases(cases, str(tmp_path), timeout=60, mem_mib=4096)  # the PNG bomb needs it
    for c, r in zip(cases, results):
        assert r["outcome"] == "error", fz.describe_failure(c, r) + json.dumps(r["steps"])[:2000]


# ---------------------------------------------------------------------------------------------
# the harness itself

@needs_bpy
def test_harness_attributes_crashes_and_hangs_and_carries_on(tmp_path):
    actions = ["ok", "segfault", "ok", "abort", "readerror", "hang", "ok", "memory", "raise",
               "exit", "ok"]
    cases = [{"id": f"self{i}", "kind": "selftest", "klass": a, "base": "x.txt", "note": a,
              "data": a.encode()} for i, a in enumerate(actions)]
    results = fz.run_cases(cases, str(tmp_path), timeout=5, per_child=4)
    got = [(r["outcome"], r["steps"][0][2]) for r in results]
    assert got == [("valid", ""), ("crash", "SIGSEGV"), ("valid", ""), ("crash", "SIGABRT"),
                   ("error", "reader"), ("hang", "no answer in 5 s"), ("valid", ""),
                   ("bad", "MemoryError"), ("bad", "TypeError"), ("crash", "exit 3"),
                   ("valid", "")], got
    assert results[1]["steps"][0][0] == "selftest"       # the step it died in
