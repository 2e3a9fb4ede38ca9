"""The VTK .vti reader (``ptree_addon.io.vti``), bpy-free: every encoding, point and cell data,
and bad files (a decompression bomb among them). The shared writers and checks:
tests/io/format_files.py."""
import numpy as np
import pytest

from ptree_addon.io import formats, vti
from ptree_addon.io.errors import ReadError
from tests.io.format_files import assert_scatter_in_data, blob, centre_world, write_vti


VTI_CASES = [("ascii", False, "UInt32")] + [
    (enc, comp, h) for enc in ("binary", "raw", "base64") for comp in (False, True)
    for h in ("UInt32", "UInt64")]


@pytest.mark.parametrize("encoding,compress,header", VTI_CASES)
def test_vti_every_encoding(tmp_path, encoding, compress, header):
    a = np.random.RandomState(6).rand(7, 5, 3).astype(np.float32)
    turn = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # 90 deg about z
    path = write_vti(tmp_path / "a.vti", a, origin=(1.0, 2.0, 3.0), spacing=(0.5, 0.25, 2.0),
                     direction=turn, encoding=encoding, compress=compress, header=header)
    assert formats.detect(path) == "vti"
    g = formats.read(path)
    np.testing.assert_array_equal(g.values, a)
    assert g.meta["compressor"] == ("zlib" if compress else None)
    # point ijk at Origin + Direction @ (Spacing * ijk)
    for ijk in [(0, 0, 0), (6, 4, 2), (3, 1, 2)]:
        want = np.array([1.0, 2.0, 3.0]) + turn @ (np.array([0.5, 0.25, 2.0]) * ijk)
        np.testing.assert_allclose(centre_world(g, ijk), want, atol=1e-12)


def test_vti_cell_data_extent_offset_and_scatter(tmp_path):
    a = blob((9, 8, 7))
    path = write_vti(tmp_path / "c.vti", a, origin=(-1.0, 0.0, 0.0), spacing=(0.1, 0.1, 0.2),
                     cell=True, encoding="raw", compress=True)
    g = vti.read_vti(path)
    assert g.meta["data"] == "cell"
    np.testing.assert_array_equal(g.values, a)
    # cell ijk spans points ijk .. ijk+1: its centre is half a step in
    np.testing.assert_allclose(centre_world(g, (0, 0, 0)), [-0.95, 0.05, 0.1], atol=1e-12)
    assert_scatter_in_data(g)


def test_vti_bad_files(tmp_path):
    a = np.ones((6, 6, 6), np.float32)
    good = write_vti(tmp_path / "g.vti", a, encoding="raw", compress=True)
    data = open(good, "rb").read()
    under = data.index(b"_", data.index(b"<AppendedData"))
    bad = {"trunc.vti": data[:under + 20], "xmlcut.vti": data[:200]}
    # a header that declares more bytes than the extent (a decompression bomb)
    b = bytearray(data)
    b[under + 1 + 8: under + 1 + 12] = np.uint32(1 << 30).tobytes()
    bad["bomb.vti"] = bytes(b)
    b = bytearray(data)
    b[-60:-30] = b"\x00" * 30
    bad["corrupt.vti"] = bytes(b)
    inline = open(write_vti(tmp_path / "i.vti", a, encoding="binary"), "rb").read()
    bad["base64.vti"] = inline.replace(b'format="binary">\n', b'format="binary">\n!!!!')
    bad["entity.vti"] = (b'<?xml version="1.0"?><!DOCTYPE x [<!ENTITY a "aaaa">]>'
                         b'<VTKFile type="ImageData"></VTKFile>')
    bad["poly.vti"] = b'<?xml version="1.0"?><VTKFile type="PolyData"></VTKFile>'
    bad["extent.vti"] = inline.replace(b'WholeExtent="0 5 0 5 0 5"', b'WholeExtent="0 5 0 5 0 9"') \
        .replace(b'Extent="0 5 0 5 0 5"', b'Extent="0 5 0 5 0 9"')
    for name, content in bad.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ReadError) as e:
            vti.read_vti(str(p))
        assert name in str(e.value), (name, str(e.value))
