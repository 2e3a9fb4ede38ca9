"""What the scientific-volume readers share (``ptree_addon.io.common``): no format library is
imported until its format is read, and a missing one is a ReadError saying how to get it; and
the readers' shared end-to-end check (``format_files.assert_tv_follows_the_data``) sees a
misplaced grid."""
import os
import subprocess
import sys

import numpy as np
import pytest

from ptree_addon.sampling import pipeline
from ptree_addon.io import common, mrc
from ptree_addon.io.errors import ReadError
from tests.io.format_files import ROOT, assert_tv_follows_the_data, blob, write_mrc


def test_tv_check_sees_a_misplaced_grid():
    # the TV check's power: the same glyphs judged against a grid whose affine flips x (a reader
    # that got an axis sign wrong) are far outside the bound, while the right affine passes
    from ptree_addon.io.grid import Grid
    g = Grid(blob((12, 10, 8), centre=(4.0, 5.0, 4.0)), np.diag([2.0, 1.0, 0.5, 1.0]))
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    tv, expected, t = assert_tv_follows_the_data(g, built, 4000)
    flipped = Grid(g.values, g.index_to_world @ np.array([[-1.0, 0, 0, 12], [0, 1, 0, 0],
                                                          [0, 0, 1, 0], [0, 0, 0, 1]]))
    with pytest.raises(AssertionError, match="TV"):
        assert_tv_follows_the_data(flipped, built, 4000)


def test_no_library_is_imported_until_its_format_is_read():
    code = ("import sys; import ptree_addon.io.formats, ptree_addon.io.common; "
            "import ptree_addon.io.mrc, ptree_addon.io.nifti, ptree_addon.io.tiff, "
            "ptree_addon.io.dicom, ptree_addon.io.vti; "
            "print(sorted(m for m in ('mrcfile', 'nibabel', 'tifffile', 'pydicom') "
            "if m in sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=ROOT))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_a_missing_library_is_a_read_error_saying_how_to_get_it(monkeypatch, tmp_path):
    import builtins
    real = builtins.__import__

    def no_mrcfile(name, *a, **k):
        if name == "mrcfile":
            raise ImportError("No module named 'mrcfile'")
        return real(name, *a, **k)
    path = write_mrc(tmp_path / "x.mrc", np.ones((2, 2, 2), np.float32))
    monkeypatch.delitem(sys.modules, "mrcfile", raising=False)
    monkeypatch.setattr(builtins, "__import__", no_mrcfile)
    monkeypatch.setattr(common.importlib, "import_module",
                        lambda n: no_mrcfile(n) if n == "mrcfile" else real(n))
    with pytest.raises(ReadError, match="formats"):
        mrc.read_mrc(path)
