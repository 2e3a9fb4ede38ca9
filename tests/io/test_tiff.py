"""The TIFF reader (``ptree_addon.io.tiff``), bpy-free: OME-TIFF physical sizes, ImageJ
hyperstacks, the CT head as a stack, compressed strips (a deflate bomb costs its declared size)
and bad files. The shared writers and checks: tests/io/format_files.py."""
import numpy as np
import pytest

from ptree_addon.io import formats, tiff
from ptree_addon.io.errors import ReadError
from tests.io.format_files import assert_scatter_in_data, blob, centre_world, lib, peak_traced


def test_ome_tiff_physical_size_units_and_rows(tmp_path):
    tifffile = lib("tifffile")
    zyx = (np.random.RandomState(3).rand(4, 5, 6) * 60000).astype(np.uint16)
    path = str(tmp_path / "s.ome.tif")
    tifffile.imwrite(path, zyx, metadata={"axes": "ZYX", "PhysicalSizeX": 0.5,
                                          "PhysicalSizeY": 0.25, "PhysicalSizeZ": 2000.0,
                                          "PhysicalSizeZUnit": "nm"})
    g = formats.read(path)
    assert formats.detect(path) == "tiff"
    assert g.meta["format"] == "OME-TIFF" and g.meta["units"] == "µm"
    assert g.meta["voxel_size_from"] == "OME-XML PhysicalSize"
    assert g.shape == (6, 5, 4)
    np.testing.assert_allclose(g.meta["voxel_size"], (0.5, 0.25, 2.0))
    # the image's top row (row 0) is at the largest y
    for x, row, z in [(0, 0, 0), (5, 4, 3), (2, 1, 3)]:
        j = 4 - row
        assert g.values[x, j, z] == zyx[z, row, x]
        np.testing.assert_allclose(centre_world(g, (x, j, z)),
                                   [(x + 0.5) * 0.5, (j + 0.5) * 0.25, (z + 0.5) * 2.0])
    # against tifffile's own reading
    np.testing.assert_array_equal(g.values, tifffile.imread(path).transpose(2, 1, 0)[:, ::-1])


def test_imagej_hyperstack_time_channel_and_spacing(tmp_path):
    tifffile = lib("tifffile")
    tzcyx = (np.random.RandomState(4).rand(3, 4, 2, 5, 6) * 1000).astype(np.float32)
    path = str(tmp_path / "hyper.tif")
    tifffile.imwrite(path, tzcyx, imagej=True, resolution=(1 / 0.3, 1 / 0.3),
                     metadata={"spacing": 1.5, "unit": "um", "axes": "TZCYX"})
    assert formats.frame_count(path) == 3
    g = tiff.read_tiff(path, frame=2, channel=1)
    assert g.meta["imagej"] and g.frame == 2
    np.testing.assert_allclose(g.meta["voxel_size"], (0.3, 0.3, 1.5), rtol=1e-6)
    np.testing.assert_array_equal(g.values, tzcyx[2, :, 1].transpose(2, 1, 0)[:, ::-1])
    with pytest.raises(ReadError, match="frame 3 is beyond"):
        tiff.read_tiff(path, frame=3)


def test_tiff_stack_of_the_ct_head_scatters_inside(tmp_path, cthead):
    tifffile = lib("tifffile")
    path = str(tmp_path / "cthead.ome.tif")
    tifffile.imwrite(path, cthead, metadata={"axes": "ZYX", "PhysicalSizeX": 1.0,
                                             "PhysicalSizeY": 1.0, "PhysicalSizeZ": 6.0,
                                             "PhysicalSizeXUnit": "mm",
                                             "PhysicalSizeYUnit": "mm",
                                             "PhysicalSizeZUnit": "mm"})
    g = formats.read(path)
    assert g.shape == (256, 256, cthead.shape[0]) and g.meta["units"] == "mm"
    np.testing.assert_allclose(np.diag(g.index_to_world)[:3], (1, 1, 6))
    assert g.values[100, 255 - 120, 10] == cthead[10, 120, 100]
    assert_scatter_in_data(g, 3000)


@pytest.mark.parametrize("compression", ["zlib", "lzma"])
def test_tiff_compressed_strips_read_and_a_deflate_bomb_costs_its_declared_size(tmp_path,
                                                                                compression):
    tifffile = lib("tifffile")
    import struct
    v = (blob((9, 7, 5)) * 1000).astype(np.uint16)
    good = str(tmp_path / "c.tif")
    tifffile.imwrite(good, v.transpose(2, 1, 0), compression=compression,
                     photometric="minisblack")
    np.testing.assert_array_equal(formats.read(good).values[:, ::-1, :], v)   # rows flipped
    # 4 strips of 64 MiB zeros (a 260 KB file) whose pages declare 4x4: tifffile's own
    # decoders decompress each strip whole (141 MiB traced); bounded by the declared strip
    # size, the read stays under 16 MiB
    bomb = str(tmp_path / "bomb.tif")
    tifffile.imwrite(bomb, np.zeros((4, 8192, 8192), np.uint8), compression=compression,
                     rowsperstrip=8192, photometric="minisblack")
    d = bytearray(open(bomb, "rb").read())
    assert len(d) < 2 << 20
    with tifffile.TiffFile(bomb) as t:
        fields = [(pg.tags[n].valueoffset, pg.tags[n].dtype) for pg in t.pages
                  for n in ("ImageWidth", "ImageLength")]
    for off, dt in fields:
        d[off:off + (2 if dt == 3 else 4)] = struct.pack("<H" if dt == 3 else "<I", 4)
    open(bomb, "wb").write(bytes(d))
    g, peak = peak_traced(lambda: formats.read(bomb))
    assert g.shape[:2] == (4, 4) and not g.values.any()
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"


def test_tiff_bad_files(tmp_path):
    tifffile = lib("tifffile")
    path = str(tmp_path / "ok.tif")
    tifffile.imwrite(path, np.ones((3, 16, 16), np.uint16), photometric="minisblack")
    data = open(path, "rb").read()
    bad = {"trunc.tif": data[: len(data) // 3], "head.tif": data[:8],
           "magic.tif": b"II*\x00" + b"\xff" * 200}
    for name, content in bad.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ReadError) as e:
            formats.read(str(p))
        assert name in str(e.value), (name, str(e.value))
