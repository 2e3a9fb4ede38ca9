"""The MRC/CCP4 reader (``ptree_addon.io.mrc``), bpy-free: axis orders, origins and start
indices, modes, gzip and bzip2 (decompressed only as far as the header declares), skewed cells,
bad files and the memory budget. The shared writers and checks: tests/io/format_files.py."""
import os
import sys

import numpy as np
import pytest

from ptree_addon.io import formats, mrc
from ptree_addon.io.errors import BudgetError, ReadError
from tests.io.format_files import (ROOT, assert_scatter_in_data, blob, centre_world, gzip_bomb,
                                   lib, peak_traced, write_mrc)


def test_mrc_axis_order_origin_and_values(tmp_path):
    mrcfile = lib("mrcfile")
    rng = np.random.RandomState(1)
    stored = rng.rand(4, 5, 6).astype(np.float32)       # (sections, rows, columns)
    # columns along Y, rows along Z, sections along X
    path = write_mrc(tmp_path / "perm.map", stored, voxel=(1.5, 2.0, 2.5), axes=(2, 3, 1),
                     origin=(10.0, -20.0, 30.0))
    g = mrc.read_mrc(path)
    assert g.meta["format"] == mrc.FMT and g.meta["placement"] == "origin"
    assert g.shape == (4, 6, 5)           # X = sections, Y = columns, Z = rows
    # value of the voxel at X index i, Y index j, Z index k
    for i, j, k in [(0, 0, 0), (3, 5, 4), (1, 2, 3), (2, 4, 0)]:
        assert g.values[i, j, k] == stored[i, k, j]
        want = np.array([10.0, -20.0, 30.0]) + np.array([i * 1.5, j * 2.0, k * 2.5])
        np.testing.assert_allclose(centre_world(g, (i, j, k)), want, atol=1e-9)
    # mrcfile's own voxel size (X, Y, Z) is the Grid's
    with mrcfile.open(path) as m:
        vs = m.voxel_size
        np.testing.assert_allclose(g.meta["voxel_size"], (vs.x, vs.y, vs.z), rtol=1e-6)
    assert formats.detect(path) == "mrc"
    assert formats.read(path).meta["axis_order"] == (2, 3, 1)


def test_mrc_start_indices_place_the_map_without_an_origin(tmp_path):
    stored = np.ones((3, 4, 5), np.float32)
    path = write_mrc(tmp_path / "start.mrc", stored, voxel=(2.0, 3.0, 4.0), starts=(7, -2, 5))
    g = mrc.read_mrc(path)
    assert g.meta["placement"] == "start indices" and g.shape == (5, 4, 3)
    # nxstart is the columns' (X here), nystart the rows' (Y), nzstart the sections' (Z)
    np.testing.assert_allclose(centre_world(g, (0, 0, 0)), [14.0, -6.0, 20.0])
    np.testing.assert_allclose(centre_world(g, (4, 3, 2)), [14.0 + 8, -6.0 + 9, 20.0 + 8])


@pytest.mark.parametrize("dtype,mode", [(np.int8, 0), (np.int16, 1), (np.float32, 2),
                                        (np.uint16, 6), (np.float16, 12)])
def test_mrc_modes(tmp_path, dtype, mode):
    rng = np.random.RandomState(mode)
    stored = (rng.rand(3, 4, 5) * 100).astype(dtype)
    path = write_mrc(tmp_path / f"m{mode}.mrc", stored)
    g = mrc.read_mrc(path)
    assert g.meta["mode"] == mode and g.values.dtype == np.float32
    np.testing.assert_array_equal(g.values, stored.astype(np.float32).transpose(2, 1, 0))


def test_mrc_gzip_and_downsample(tmp_path):
    stored = blob((8, 10, 12))
    path = write_mrc(tmp_path / "z.map.gz", stored, compression="gzip")
    assert formats.detect(path) == "mrc"
    g = mrc.read_mrc(path)
    assert g.meta["compressed"]
    np.testing.assert_array_equal(g.values, stored.transpose(2, 1, 0))
    d = mrc.read_mrc(path, downsample=2)
    assert d.shape == (6, 5, 4)
    np.testing.assert_allclose(d.values[1, 1, 1], g.values[2:4, 2:4, 2:4].mean(), rtol=1e-5)
    # block b's centre is the centre of its 2x2x2 voxels
    np.testing.assert_allclose(centre_world(d, (1, 1, 1)),
                               0.5 * (centre_world(g, (2, 2, 2)) + centre_world(g, (3, 3, 3))))


@pytest.mark.parametrize("trailing", [True, False])
def test_gzip_bomb_map_decompresses_only_what_the_header_declares(tmp_path, zeros_member,
                                                                  trailing):
    # a 4^3 map, then 512 MiB of zeros in the same gzip file: mrcfile's own gzip reader
    # decompresses it all (to learn the size), peaking at 1 GiB; the reader must stop at the
    # 1024 + nsymbt + 4^3 * 4 bytes the header declares
    d = (np.arange(64, dtype=np.float32).reshape(4, 4, 4) + 1)
    raw = (tmp_path / "s.mrc")
    write_mrc(raw, d)
    data = raw.read_bytes()
    path = gzip_bomb(data, tmp_path / "bomb.map.gz", zeros_member if trailing else b"")
    assert os.path.getsize(path) < 3 << 20
    g, peak = peak_traced(lambda: formats.read(path))
    np.testing.assert_array_equal(g.values, d.transpose(2, 1, 0))
    # the grid, the header and one 1 MiB chunk of decompressed output, with room: 16 MiB is
    # 32x below what the whole stream would cost
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"
    said = [n for n in g.meta["notes"] if "goes on past" in n]
    assert bool(said) == trailing
    # a bomb whose header claims more than the stream holds is truncated, not read
    short = gzip_bomb(data[:1024 + 100], tmp_path / "short.map.gz", b"")
    with pytest.raises(ReadError, match="short.map.gz") as e:
        formats.read(short)
    assert "decompressed" in str(e.value)


def test_bzip2_map_is_decompressed_bounded_too(tmp_path):
    import bz2
    d = blob((5, 6, 7))
    raw = tmp_path / "s.mrc"
    write_mrc(raw, d)
    path = tmp_path / "s.map.bz2"
    path.write_bytes(bz2.compress(raw.read_bytes() + bytes(1 << 20)))
    g = formats.read(str(path))
    np.testing.assert_array_equal(g.values, d.transpose(2, 1, 0))
    assert g.meta["compression"] == "bzip2" and any("goes on past" in n for n in g.meta["notes"])


def test_mrc_non_orthogonal_cell_is_placed_skewed_and_says_so(tmp_path):
    stored = np.ones((2, 3, 4), np.float32)
    path = write_mrc(tmp_path / "hex.ccp4", stored, voxel=(1.0, 1.0, 1.0),
                     angles=(90.0, 90.0, 120.0))
    g = mrc.read_mrc(path)
    assert g.meta["non_orthogonal"]
    assert any("non-orthogonal" in n for n in g.meta["notes"])
    lin = g.index_to_world[:3, :3]
    np.testing.assert_allclose(lin[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(lin[:, 1], [np.cos(np.radians(120)), np.sin(np.radians(120)), 0],
                               atol=1e-12)


def test_plume_map_with_an_axis_order_and_origin_scatters_inside(tmp_path):
    """The plume (blend_examples) as a cryo-EM-like map: sections along Y, a real origin."""
    sys.path.insert(0, ROOT)
    from blend_examples.make_examples import plume_fields
    d, _, h, o = plume_fields((16, 18, 24))          # (x, y, z) density, voxel h, origin o
    # stored (sections, rows, columns) with columns along Z, rows along X, sections along Y
    stored = np.ascontiguousarray(d.transpose(1, 0, 2))
    path = write_mrc(tmp_path / "plume.map", stored, voxel=(h, h, h), axes=(3, 1, 2),
                     origin=tuple(float(c) for c in o))
    g = formats.read(path)
    np.testing.assert_array_equal(g.values, d)
    np.testing.assert_allclose(centre_world(g, (3, 4, 5)), np.asarray(o) + h * np.array([3, 4, 5]),
                               atol=1e-6)
    assert_scatter_in_data(g)


def test_mrc_bad_files_raise_read_error_naming_the_file(tmp_path):
    good = write_mrc(tmp_path / "good.mrc", blob((6, 6, 6)))
    data = open(good, "rb").read()
    cases = {}
    cases["truncated.mrc"] = data[:1024 + 100]
    cases["header_only.mrc"] = data[:500]
    b = bytearray(data)
    b[12:16] = np.int32(4).tobytes()                          # complex mode
    cases["complex.mrc"] = bytes(b)
    b = bytearray(data)
    b[12:16] = np.int32(77).tobytes()                         # unknown mode
    cases["mode77.mrc"] = bytes(b)
    b = bytearray(data)
    b[0:4] = np.int32(1 << 30).tobytes()                      # hostile nx
    cases["huge.mrc"] = bytes(b)
    b = bytearray(data)
    b[64:76] = np.array([1, 1, 3], np.int32).tobytes()        # not a permutation
    cases["axes.mrc"] = bytes(b)
    b = bytearray(data)
    b[0:4] = np.int32(-5).tobytes()
    cases["negative.mrc"] = bytes(b)
    cases["text.map"] = b"this is not a map\n" * 100
    cases["empty.map"] = b""
    for name, content in cases.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ReadError) as e:
            formats.read(str(p))
        assert name in str(e.value), (name, str(e.value))
    with pytest.raises(ReadError, match="no such file"):
        formats.read(str(tmp_path / "missing.map"))


def test_mrc_over_budget_is_refused_before_reading(tmp_path):
    path = write_mrc(tmp_path / "b.mrc", np.ones((16, 16, 16), np.float32))
    with pytest.raises(BudgetError) as e:
        mrc.read_mrc(path, budget=4 * 16 ** 3 - 1)
    assert e.value.factor == 2
    assert mrc.read_mrc(path, budget=4 * 16 ** 3 // 4, downsample=2).shape == (8, 8, 8)
