"""The DICOM series reader (``ptree_addon.io.dicom`` and ``dicom_sniff``), bpy-free: oblique
series sorted by position, Hounsfield units, pydicom's own files, bad and mixed series, and
legacy files without the preamble. The shared writers and checks: tests/io/format_files.py."""
import os

import numpy as np
import pytest

from ptree_addon.io import formats
from ptree_addon.io.errors import ReadError
from tests.io.format_files import (assert_scatter_in_data, blob, centre_world, lib, oblique,
                                   strip_preamble, write_series)


def test_dicom_oblique_series_sorted_by_position_with_hounsfield(tmp_path):
    px = (np.random.RandomState(5).rand(7, 5, 6) * 3000).astype(np.uint16)
    row, col, normal = oblique()
    origin = np.array([-100.0, 50.0, 20.0])
    write_series(str(tmp_path / "ser"), px, row, col, 2.5 * normal, origin, 0.7, 0.9,
                 slope=1.0, inter=-1024.0)
    g = formats.read(str(tmp_path / "ser"))
    assert formats.detect(str(tmp_path / "ser")) == "dicom"
    assert g.shape == (6, 5, 7) and g.meta["units"] == "mm" and g.meta["rescaled"]
    for c, r, k in [(0, 0, 0), (5, 4, 6), (2, 3, 4)]:
        assert g.values[c, r, k] == px[k, r, c] - 1024.0
        want = origin + c * 0.7 * row + r * 0.9 * col + k * 2.5 * normal
        np.testing.assert_allclose(centre_world(g, (c, r, k)), want, atol=1e-4)
    # a file of the series reads the series
    g2 = formats.read(str(tmp_path / "ser" / "IM0003"))
    np.testing.assert_array_equal(g2.values, g.values)
    # against pydicom's own reading of one slice
    import pydicom
    f = sorted(os.listdir(tmp_path / "ser"))[0]
    ds = pydicom.dcmread(str(tmp_path / "ser" / f))
    k = int(round(np.dot(np.array(ds.ImagePositionPatient, float) - origin, normal) / 2.5))
    np.testing.assert_array_equal(g.values[:, :, k],
                                  (ds.pixel_array * float(ds.RescaleSlope)
                                   + float(ds.RescaleIntercept)).T)


def test_dicom_series_of_the_ct_head_scatters_inside(tmp_path, cthead):
    """The real CT head written as a DICOM series (coronal-ish orientation), read back and
    scattered: glyphs where the head is."""
    row, col, normal = oblique()
    write_series(str(tmp_path / "head"), cthead.astype(np.uint16), row, col, 6.0 * normal,
                 [0.0, 0.0, 0.0], 1.0, 1.0, slope=2.0, inter=0.0)
    g = formats.read(str(tmp_path / "head"))
    assert g.shape == (256, 256, cthead.shape[0])
    np.testing.assert_array_equal(g.values[:, :, 5], cthead[5].T.astype(np.float32) * 2.0)
    assert_scatter_in_data(g, 3000)


def real_dicom(tmp_path, name):
    """A copy of one of pydicom's real test files in a folder of its own (pydicom's folder
    holds one slice in several encodings under one series UID, which is no series)."""
    from pydicom.data import get_testdata_file
    import shutil
    d = tmp_path / name.replace(".", "_")
    d.mkdir()
    shutil.copy(get_testdata_file(name), d / name)
    return str(d / name)


def test_dicom_real_ct_from_pydicom(tmp_path):
    pydicom = lib("pydicom")
    path = real_dicom(tmp_path, "CT_small.dcm")
    ds = pydicom.dcmread(path)
    g = formats.read(path)
    assert g.shape == (ds.Columns, ds.Rows, 1)
    hu = ds.pixel_array * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
    np.testing.assert_array_equal(g.values[:, :, 0], hu.T)
    ipp = np.array(ds.ImagePositionPatient, float)
    dy, dx = (float(v) for v in ds.PixelSpacing)
    np.testing.assert_allclose(centre_world(g, (3, 7, 0)), ipp + [3 * dx, 7 * dy, 0], atol=1e-5)
    # RLE-compressed data decode without extra packages, and match the uncompressed file
    a = formats.read(real_dicom(tmp_path, "MR_small_RLE.dcm"))
    b = formats.read(real_dicom(tmp_path, "MR_small.dcm"))
    np.testing.assert_array_equal(a.values, b.values)


def test_dicom_bad_series(tmp_path):
    lib("pydicom")
    px = np.ones((4, 6, 6), np.uint16)
    row, col, normal = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    # a missing position: that file named
    paths = write_series(str(tmp_path / "missing"), px, row, col, normal, [0, 0, 0], 1, 1,
                         order=[0, 1, 2, 3], drop_tag="ImagePositionPatient")
    with pytest.raises(ReadError) as e:
        formats.read(str(tmp_path / "missing"))
    assert "ImagePositionPatient" in str(e.value) and os.path.basename(paths[1]) in str(e.value)
    # a missing slice in the middle: uneven spacing
    write_series(str(tmp_path / "gap"), np.ones((5, 6, 6), np.uint16), row, col, normal,
                 [0, 0, 0], 1, 1, order=[0, 1, 3, 4])
    with pytest.raises(ReadError, match="uneven slice spacing"):
        formats.read(str(tmp_path / "gap"))
    # two slices at one position
    write_series(str(tmp_path / "dup"), px, row, col, normal, [0, 0, 0], 1, 1,
                 order=[0, 1, 1, 2])
    with pytest.raises(ReadError, match="share a position"):
        formats.read(str(tmp_path / "dup"))
    # slices of different size in one series
    write_series(str(tmp_path / "size"), px, row, col, normal, [0, 0, 0], 1, 1,
                 order=[0, 1, 2, 3])
    import pydicom
    f = os.path.join(tmp_path, "size", "IM0002")
    ds = pydicom.dcmread(f)
    ds.Rows, ds.Columns = 3, 12
    ds.save_as(f)
    with pytest.raises(ReadError, match="different sizes"):
        formats.read(str(tmp_path / "size"))
    # a truncated real file, a JPEG-LS one (no decoder bundled), a folder of text
    with pytest.raises(ReadError) as e:
        formats.read(real_dicom(tmp_path, "MR_truncated.dcm"))
    assert "MR_truncated.dcm" in str(e.value)
    with pytest.raises(ReadError, match="decoder"):
        formats.read(real_dicom(tmp_path, "MR_small_jpeg_ls_lossless.dcm"))
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("hello")
    with pytest.raises(ReadError, match="neither DICOM"):
        formats.read(str(tmp_path / "notes"))


def _edit_slice(path, **tags):
    import pydicom
    ds = pydicom.dcmread(path)
    for k, v in tags.items():
        setattr(ds, k, v)
    ds.save_as(path)
    return path


@pytest.mark.parametrize("tag, value, match", [
    # one slice turned (a localiser in the series, a re-slice with the same UID)
    ("ImageOrientationPatient", [1.0, 0.0, 0.0, 0.0, 0.8, 0.6], "different orientations"),
    # one slice of another pixel spacing (a zoomed reconstruction with the same UID)
    ("PixelSpacing", [0.5, 0.5], "different pixel spacing")])
def test_dicom_mixed_orientation_or_pixel_spacing_is_refused_naming_the_slice(
        tmp_path, tag, value, match):
    lib("pydicom")
    row, col, normal = np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), np.array([0, 0, 1.0])
    paths = write_series(str(tmp_path / "s"), np.ones((4, 6, 6), np.uint16), row, col, normal,
                         [0, 0, 0], 1, 1, order=[0, 1, 2, 3])
    formats.read(str(tmp_path / "s"))                        # the series itself reads
    _edit_slice(paths[2], **{tag: value})
    with pytest.raises(ReadError, match=match) as e:
        formats.read(str(tmp_path / "s"))
    assert os.path.basename(paths[2]) in str(e.value)         # the odd slice named
    # within the tolerances (1e-4 in the direction cosines, relative 1e-4 in the spacing), a
    # scanner's rounding of the same geometry is one series
    _edit_slice(paths[2], ImageOrientationPatient=[1.0, 0.0, 0.00005, 0.0, 1.0, 0.0],
                PixelSpacing=[1.00005, 1.0])
    assert formats.read(str(tmp_path / "s")).shape == (6, 6, 4)


@pytest.mark.parametrize("implicit", [True, False])
def test_dicom_legacy_files_without_preamble_are_read(tmp_path, implicit):
    lib("pydicom")
    px = (blob((5, 6, 7)).transpose(2, 1, 0) * 1000).astype(np.uint16)
    paths = write_series(str(tmp_path / "part10"), px, *oblique()[:2], 2.0 * oblique()[2],
                         [10, -5, 3], 0.7, 0.9)
    want = formats.read(str(tmp_path / "part10"))
    import shutil
    shutil.copytree(tmp_path / "part10", tmp_path / "raw")
    raw = [strip_preamble(str(tmp_path / "raw" / os.path.basename(p)), implicit) for p in paths]
    assert formats.detect(str(tmp_path / "raw")) == "dicom"       # the folder, by content
    assert formats.detect(raw[0]) == "dicom"                      # and one file of it
    for path in (str(tmp_path / "raw"), raw[3]):
        g = formats.read(path)
        np.testing.assert_array_equal(g.values, want.values)
        np.testing.assert_allclose(g.index_to_world, want.index_to_world, atol=1e-9)
    # a raw file without a position cannot be placed: not taken for a slice (skipped, so the
    # folder holds no series)
    import pydicom
    (tmp_path / "noplace").mkdir()
    f = str(tmp_path / "noplace" / "IM0000")
    shutil.copy(raw[0], f)
    ds = pydicom.dcmread(f, force=True)
    del ds.ImagePositionPatient
    ds.save_as(f, implicit_vr=implicit, little_endian=True, enforce_file_format=False)
    with pytest.raises(ReadError, match="neither DICOM") as e:
        formats.read(str(tmp_path / "noplace"))
    assert "noplace" in str(e.value)
