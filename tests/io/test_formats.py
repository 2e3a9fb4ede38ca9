"""The scientific-volume readers (``ptree_addon.io.mrc``, ``nifti``, ``tiff``, ``dicom``, ``vti``
and the ``formats`` dispatcher), bpy-free.

Every test file is written here by the format's own library (mrcfile.new, nibabel.save,
tifffile.imwrite, pydicom datasets) or, for .vti, by hand in each encoding; real files come
from the libraries' wheels (nibabel's and pydicom's test data) and the CT head in
``../shared/data/cthead-8bit``. Each reader is checked for its values and its
``index_to_world`` (world positions of known voxels against what was written and against the
library's own reading), for ``ReadError`` naming the file on bad input, and end to end: a
scatter whose glyphs all lie in non-empty voxels and whose distribution over 4^3 bins of index
space is the grid's own (TV within E[TV] + sqrt(ln(2/delta)/(2N))). Damaged files go through the
shared fuzzing harness (``fuzz_child.py``).
"""
import base64
import gzip
import os
import subprocess
import sys
import zlib

import numpy as np
import pytest

from ptree_addon.sampling import convergence, pipeline
from ptree_addon.io import common, dicom, formats, mrc, nifti, tiff, vti
from ptree_addon.io.errors import BudgetError, ReadError
from tests.core.stats import binomial_expected_tv

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CTHEAD = next((p for p in (os.path.join(ROOT, "..", "shared", "data", "cthead-8bit"),
                           "/work/shared/data/cthead-8bit") if os.path.isdir(p)), None)


def lib(name):
    return pytest.importorskip(name, reason=f"needs {name} (tests/run.sh installs the bundled "
                                            "wheels from ptree_addon/wheels)")


def centre_world(g, ijk):
    """World position of the centre of voxel ijk of a Grid (corner-based index space)."""
    return g.index_to_world_points(np.asarray(ijk, dtype=np.float64)[None, :] + 0.5)[0]



TV_BINS = 4
TV_DELTA = 1e-6


def assert_scatter_in_data(g, count=4000):
    """End to end: a tree over the grid, glyphs drawn, every glyph inside a voxel whose value
    is positive (the importance is the value), mapped back through index_to_world; and the
    glyphs' distribution is the data's (``assert_tv_follows_the_data``)."""
    built = pipeline.build(g, pipeline.BuildSettings(orient="NONE"))
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=count, seed=3, pattern="sobol"))
    assert sc.positions.shape == (count, 3)
    x = _index_of(g, sc.positions)
    shape = np.array(g.values.shape)
    tol = 1e-3 * np.abs(x).max()
    assert np.all(x >= -tol) and np.all(x <= shape + tol), "a glyph outside the volume"
    j = np.clip(np.floor(x).astype(int), 0, shape - 1)
    v = g.values[j[:, 0], j[:, 1], j[:, 2]]
    assert np.all(v > 0), f"{int(np.sum(v <= 0))} glyphs in empty voxels"
    assert_tv_follows_the_data(g, built, count)
    return sc


def _index_of(g, world):
    inv = np.linalg.inv(g.index_to_world)
    p = np.c_[np.asarray(world, dtype=np.float64), np.ones(len(world))]
    return (p @ inv.T)[:, :3]


def assert_tv_follows_the_data(g, built, n):
    """n independent glyphs (pattern "random", order 0), taken back to index space through the
    reader's index_to_world and binned into 4^3 equal boxes, against the grid's own mass in
    those boxes: TV <= E[TV] + t.

    E[TV] is exact for n independent points on these masses (``binomial_expected_tv``). The TV
    of n independent points changes by at most 1/n when one point moves, so McDiarmid's
    inequality gives P(TV - E[TV] >= t) <= exp(-2 n t^2) <= delta for t = sqrt(ln(2 / delta) /
    (2 n)) (two-sided form, as tests/blender/test_addon.py): 0.043 at n = 4000, delta = 1e-6, so
    a correct reader fails once in a million seeds (and the seed is fixed). 4^3 bins keep E[TV]
    small (about 0.04 here) while a wrong axis order, a flipped axis or a half-voxel shift of
    the affine moves mass between bins by far more than E[TV] + t."""
    sc = pipeline.scatter(built, pipeline.SampleSettings(count=n, seed=11, pattern="random",
                                                         order=0))
    x = _index_of(g, sc.positions)
    counts = convergence.histogram(x, [[0, m] for m in g.values.shape], TV_BINS)
    # exact bin masses (a voxel across a bin edge shares its mass; tests/pipeline/
    # test_convergence.py checks them)
    p = convergence.bin_masses(np.asarray(built.importance), TV_BINS)
    tv = convergence.total_variation(counts, p)
    expected = binomial_expected_tv(n, p)
    t = np.sqrt(np.log(2 / TV_DELTA) / (2 * n))
    assert tv <= expected + t, f"TV {tv:.4f} > E[TV] {expected:.4f} + {t:.4f}"
    return tv, expected, t


def blob(shape, centre=None, seed=0):
    """A positive blob with a zero border and noise inside, so empty voxels exist."""
    idx = np.indices(shape).astype(np.float64)
    c = np.array(shape) / 2.0 if centre is None else np.asarray(centre)
    r2 = sum(((idx[a] + 0.5 - c[a]) / (shape[a] / 3.0)) ** 2 for a in range(3))
    rng = np.random.RandomState(seed)
    v = np.where(r2 < 1.0, (1.0 - r2) * (1.0 + 0.3 * rng.rand(*shape)), 0.0)
    return v.astype(np.float32)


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


def read_cthead_bmp(path):
    """One 8-bit palette BMP of the CT head as (rows top-down, cols) uint8 grey values."""
    data = open(path, "rb").read()
    off = int.from_bytes(data[10:14], "little")
    w, h = int.from_bytes(data[18:22], "little"), int.from_bytes(data[22:26], "little", signed=True)
    assert int.from_bytes(data[28:30], "little") == 8
    pal = np.frombuffer(data[54:54 + 1024], np.uint8).reshape(256, 4)[:, 0]
    stride = (w + 3) // 4 * 4
    rows = np.frombuffer(data[off:off + stride * abs(h)], np.uint8).reshape(abs(h), stride)[:, :w]
    img = pal[rows]
    return img[::-1] if h > 0 else img          # bottom-up file rows -> top-down


@pytest.fixture(scope="module")
def cthead():
    if CTHEAD is None:
        pytest.skip("the CT head (../shared/data/cthead-8bit) is not here")
    names = sorted(n for n in os.listdir(CTHEAD) if n.endswith(".bmp"))[::3]   # 33 slices
    return np.stack([read_cthead_bmp(os.path.join(CTHEAD, n)) for n in names])  # (z, rows, cols)


# =============================================================================== MRC / CCP4
def write_mrc(path, data_src, voxel=(1.0, 1.0, 1.0), origin=None, axes=(1, 2, 3), starts=None,
              angles=None, compression=None):
    mrcfile = lib("mrcfile")
    with mrcfile.new(str(path), overwrite=True, compression=compression) as m:
        m.set_data(data_src)
        h = m.header
        h.mapc, h.mapr, h.maps = axes
        # the cell: along X, Y, Z (which stored axis runs along X is given by the axis order)
        nc, nr, ns = data_src.shape[2], data_src.shape[1], data_src.shape[0]
        stored = {axes[0]: nc, axes[1]: nr, axes[2]: ns}
        h.mx, h.my, h.mz = stored[1], stored[2], stored[3]
        h.cella = (voxel[0] * stored[1], voxel[1] * stored[2], voxel[2] * stored[3])
        if angles is not None:
            h.cellb = angles
        if origin is not None:
            h.origin = origin
        if starts is not None:
            h.nxstart, h.nystart, h.nzstart = starts
    return str(path)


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


BOMB_MIB = 512


@pytest.fixture(scope="module")
def zeros_member():
    """A gzip member of 512 MiB of zeros: 2.3 MB at level 1 (made once; a bomb is a small
    file's own gzip member followed by this one, and gzip readers follow members)."""
    c = zlib.compressobj(1, zlib.DEFLATED, 31)
    z = bytes(1 << 20)
    return b"".join(c.compress(z) for _ in range(BOMB_MIB)) + c.flush()


def _bomb(raw: bytes, path, zeros_member):
    path.write_bytes(gzip.compress(raw) + zeros_member)
    return str(path)


def _peak_traced(fn):
    """(result, peak bytes numpy and Python allocated during fn): tracemalloc sees numpy's
    buffers and bytearrays, so a decompress-it-all reader shows its 512 MiB here."""
    import tracemalloc
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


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
    path = _bomb(data, tmp_path / "bomb.map.gz", zeros_member if trailing else b"")
    assert os.path.getsize(path) < 3 << 20
    g, peak = _peak_traced(lambda: formats.read(path))
    np.testing.assert_array_equal(g.values, d.transpose(2, 1, 0))
    # the grid, the header and one 1 MiB chunk of decompressed output, with room: 16 MiB is
    # 32x below what the whole stream would cost
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"
    said = [n for n in g.meta["notes"] if "goes on past" in n]
    assert bool(said) == trailing
    # a bomb whose header claims more than the stream holds is truncated, not read
    short = _bomb(data[:1024 + 100], tmp_path / "short.map.gz", b"")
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


def test_gzip_bomb_nifti_reads_only_its_voxels(tmp_path, zeros_member):
    # nibabel reads a .nii.gz through a gzip stream, slab by slab, up to the voxels it needs:
    # the same bomb costs it nothing extra (checked, so a nibabel change that reads it whole
    # would show here)
    nib = lib("nibabel")
    d = blob((4, 4, 4))
    nib.save(nib.Nifti1Image(d, np.eye(4)), str(tmp_path / "s.nii"))
    path = _bomb((tmp_path / "s.nii").read_bytes(), tmp_path / "bomb.nii.gz", zeros_member)
    g, peak = _peak_traced(lambda: formats.read(path))
    np.testing.assert_allclose(g.values, d)
    assert peak < 16 << 20, f"peak {peak / 2**20:.0f} MiB"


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


# ====================================================================================== NIfTI
def sheared_affine():
    c, s = np.cos(0.4), np.sin(0.4)
    a = np.array([[2.0 * c, -3.0 * s, 0.1, -40.0],
                  [2.0 * s, 3.0 * c, 0.0, 12.5],
                  [0.0, 0.2, 4.0, 7.0],
                  [0, 0, 0, 1]])
    return a


def test_nifti_sform_scaling_and_world(tmp_path):
    nib = lib("nibabel")
    raw = (np.random.RandomState(2).rand(5, 6, 7) * 1000).astype(np.int16)
    a = sheared_affine()
    img = nib.Nifti1Image(raw, a)
    img.header.set_slope_inter(0.5, -10.0)
    img.header.set_xyzt_units("mm")
    path = str(tmp_path / "s.nii")
    nib.save(img, path)
    g = nifti.read_nifti(path)
    assert g.meta["affine"] == "sform" and g.meta["units"] == "mm"
    np.testing.assert_allclose(g.values, raw * 0.5 - 10.0, rtol=1e-6)
    # against nibabel's own reading
    ref = nib.load(path)
    np.testing.assert_allclose(g.values, ref.get_fdata(), rtol=1e-6)
    for ijk in [(0, 0, 0), (4, 5, 6), (1, 3, 2)]:
        np.testing.assert_allclose(centre_world(g, ijk), (ref.affine @ (*ijk, 1))[:3], atol=1e-9)
        np.testing.assert_allclose(centre_world(g, ijk), (a @ (*ijk, 1))[:3], atol=1e-4)
    assert formats.detect(path) == "nifti"


def test_nifti_qform_only_nifti2_and_gzip(tmp_path):
    nib = lib("nibabel")
    v = blob((6, 7, 8))
    a = np.diag([1.5, 2.0, 2.5, 1.0])
    a[:3, 3] = [5, 6, 7]
    img = nib.Nifti1Image(v, None)
    img.set_qform(a, code=1)
    img.set_sform(None, code=0)
    p1 = str(tmp_path / "q.nii.gz")
    nib.save(img, p1)
    g = formats.read(p1)
    assert g.meta["affine"] == "qform"
    np.testing.assert_allclose(centre_world(g, (1, 2, 3)), [6.5, 10.0, 14.5], atol=1e-5)
    p2 = str(tmp_path / "two.nii")
    nib.save(nib.Nifti2Image(v, a), p2)
    g2 = formats.read(p2)
    assert formats.detect(p2) == "nifti" and g2.meta["nifti_version"] == 2
    np.testing.assert_array_equal(g2.values, v)
    from ptree_addon.io.grid import downsample
    np.testing.assert_allclose(formats.read(p2, downsample=2).values, downsample(v, 2),
                               rtol=1e-6)
    assert_scatter_in_data(g2)


def test_nifti_4d_is_a_sequence_of_frames(tmp_path):
    nib = lib("nibabel")
    v = np.stack([blob((5, 6, 7), seed=t) * (t + 1) for t in range(4)], axis=-1)
    path = str(tmp_path / "four.nii")
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    assert formats.frame_count(path) == 4
    for t in (0, 2, 3):
        g = formats.read(path, frame=t)
        assert g.frame == t and g.meta["frames"] == 4
        np.testing.assert_array_equal(g.values, v[..., t])
    assert formats.read(path).frame == 0
    with pytest.raises(ReadError, match="frame 4 is beyond"):
        formats.read(path, frame=4)


def test_nifti_real_files_from_nibabel_match_nibabel():
    nib = lib("nibabel")
    from nibabel.testing import data_path
    for name in ("anatomical.nii", "example4d.nii.gz", "example_nifti2.nii.gz",
                 "functional.nii"):
        path = os.path.join(data_path, name)
        ref = nib.load(path)
        frame = 1 if len(ref.shape) == 4 and ref.shape[3] > 1 else None
        g = formats.read(path, frame=frame)
        want = np.asarray(ref.dataobj[..., frame] if frame is not None else ref.dataobj,
                          dtype=np.float64)
        want = want.reshape(want.shape[:3] if want.ndim >= 3 else want.shape + (1,))
        np.testing.assert_allclose(g.values, np.nan_to_num(want), rtol=1e-6, err_msg=name)
        ijk = np.array(g.shape) // 3
        np.testing.assert_allclose(centre_world(g, ijk), (ref.affine @ (*ijk, 1))[:3],
                                   atol=1e-4, err_msg=name)


def test_nifti_nan_voxels_read_as_zero_with_a_note(tmp_path):
    nib = lib("nibabel")
    v = blob((5, 5, 5))
    v[0, 0, 0] = np.nan
    path = str(tmp_path / "nan.nii")
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    g = formats.read(path)
    assert g.values[0, 0, 0] == 0 and any("NaN" in n for n in g.meta["notes"])
    v[1, 1, 1] = np.inf
    nib.save(nib.Nifti1Image(v, np.eye(4)), path)
    with pytest.raises(ReadError, match="infinite"):
        formats.read(path)


def test_nifti_bad_files(tmp_path):
    nib = lib("nibabel")
    path = str(tmp_path / "ok.nii")
    nib.save(nib.Nifti1Image(blob((8, 8, 8)), np.eye(4)), path)
    data = open(path, "rb").read()
    bad = {"trunc.nii": data[:352 + 100], "header.nii": data[:200]}
    b = bytearray(data)
    b[42:44] = np.int16(30000).tobytes()           # dim[1] huge: more bytes than the file
    bad["dims.nii"] = bytes(b)
    b = bytearray(data)
    b[70:72] = np.int16(1792).tobytes()            # complex128 datatype
    bad["complex.nii"] = bytes(b)
    bad["gz.nii.gz"] = gzip.compress(data)[:300]
    for name, content in bad.items():
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(ReadError) as e:
            formats.read(str(p))
        assert name in str(e.value), (name, str(e.value))


# ======================================================================================= TIFF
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
    g, peak = _peak_traced(lambda: formats.read(bomb))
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


# ====================================================================================== DICOM
def write_series(folder, pixels, row_dir, col_dir, step, origin, dx, dy, slope=1.0,
                 inter=-1024.0, order=None, drop_tag=None, signed=False):
    """A CT series written with pydicom: ``pixels`` (slices, rows, cols) stored values; slice k
    at ``origin + k * step``; files named in ``order`` (a shuffle), not by position."""
    lib("pydicom")
    from pydicom.dataset import Dataset, FileMetaDataset
    from pydicom.uid import CTImageStorage, ExplicitVRLittleEndian, generate_uid
    os.makedirs(folder, exist_ok=True)
    uid = generate_uid(prefix="1.2.826.0.1.3680043.8.498.")
    nz = pixels.shape[0]
    order = list(np.random.RandomState(0).permutation(nz)) if order is None else order
    paths = []
    for n, k in enumerate(order):
        meta = FileMetaDataset()
        meta.MediaStorageSOPClassUID = CTImageStorage
        meta.MediaStorageSOPInstanceUID = generate_uid(prefix="1.2.826.0.1.3680043.8.498.")
        meta.TransferSyntaxUID = ExplicitVRLittleEndian
        ds = Dataset()
        ds.file_meta = meta
        ds.SOPClassUID = CTImageStorage
        ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
        ds.Modality = "CT"
        ds.SeriesInstanceUID = uid
        ds.Rows, ds.Columns = pixels.shape[1], pixels.shape[2]
        ds.PixelSpacing = [dy, dx]
        ds.ImageOrientationPatient = [float(v) for v in list(row_dir) + list(col_dir)]
        ds.ImagePositionPatient = [float(v) for v in np.asarray(origin) + int(k) * np.asarray(step)]
        ds.SamplesPerPixel = 1
        ds.PhotometricInterpretation = "MONOCHROME2"
        ds.BitsAllocated = ds.BitsStored = 16
        ds.HighBit = 15
        ds.PixelRepresentation = 1 if signed else 0
        ds.RescaleSlope = slope
        ds.RescaleIntercept = inter
        ds.InstanceNumber = n + 1
        ds.PixelData = pixels[k].astype("<i2" if signed else "<u2").tobytes()
        if drop_tag and n == 1:
            delattr(ds, drop_tag)
        p = os.path.join(folder, f"IM{n:04d}")
        ds.save_as(p, enforce_file_format=True)
        paths.append(p)
    return paths


def oblique():
    """Row and column directions of an oblique (non-axial) slice: turned about two axes."""
    a, b = 0.5, 0.3
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    r = rz @ rx
    return r[:, 0], r[:, 1], r[:, 2]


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


def _strip_preamble(path, implicit=True):
    """The file rewritten as a legacy raw dataset: no 128-byte preamble, no "DICM", no file
    meta (as old scanners and ACR-NEMA exports write them)."""
    import pydicom
    ds = pydicom.dcmread(path)
    del ds.file_meta
    ds.preamble = None
    ds.save_as(path, implicit_vr=implicit, little_endian=True, enforce_file_format=False)
    with open(path, "rb") as f:
        head = f.read(132)
    assert head[128:132] != b"DICM" and head[:2] == b"\x08\x00", head[:8]
    return path


@pytest.mark.parametrize("implicit", [True, False])
def test_dicom_legacy_files_without_preamble_are_read(tmp_path, implicit):
    lib("pydicom")
    px = (blob((5, 6, 7)).transpose(2, 1, 0) * 1000).astype(np.uint16)
    paths = write_series(str(tmp_path / "part10"), px, *oblique()[:2], 2.0 * oblique()[2],
                         [10, -5, 3], 0.7, 0.9)
    want = formats.read(str(tmp_path / "part10"))
    import shutil
    shutil.copytree(tmp_path / "part10", tmp_path / "raw")
    raw = [_strip_preamble(str(tmp_path / "raw" / os.path.basename(p)), implicit) for p in paths]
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


def _png(w=3, h=2):
    """A valid 8-bit grey PNG written by hand (no image library needed)."""
    import struct

    def chunk(t, body):
        return struct.pack(">I", len(body)) + t + body + \
            struct.pack(">I", zlib.crc32(t + body) & 0xFFFFFFFF)
    raw = b"".join(b"\x00" + bytes(range(w)) for _ in range(h))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))


def test_a_folder_is_an_image_stack_by_its_files_content_not_their_names(tmp_path):
    from ptree_addon.io import image
    # slices named without an extension are a stack; .png files holding text are not
    (tmp_path / "noext").mkdir()
    for k in range(3):
        (tmp_path / "noext" / f"slice{k:03d}").write_bytes(_png())
    assert formats.detect(str(tmp_path / "noext")) == "stack"
    assert len(image.stack_files(str(tmp_path / "noext"))[0]) == 3
    (tmp_path / "fake").mkdir()
    for k in range(3):
        (tmp_path / "fake" / f"{k}.png").write_text("not an image")
    with pytest.raises(ReadError, match="neither DICOM files nor image slices"):
        formats.detect(str(tmp_path / "fake"))
    # each sniffed format: its magic, and nothing for text or a "BM" that opens a sentence
    heads = {"png": _png(), "jpeg": b"\xff\xd8\xff\xe0\x00\x10JFIF", "tiff": b"II*\x00\x08",
             "exr": b"v/1\x01\x02\x00", "hdr": b"#?RADIANCE\n",
             "bmp": b"BM" + bytes(12) + (40).to_bytes(4, "little"),
             "webp": b"RIFF\x00\x00\x00\x00WEBPVP8 "}
    for fmt, head in heads.items():
        assert image.sniff_image(head) == fmt, fmt
    assert image.sniff_image(b"BMW owners' notes, 2026 edition") is None
    assert image.sniff_image(b"hello") is None
    tga = bytes([0, 0, 2]) + bytes(13) + bytes([24, 0])
    assert image.sniff_image(tga, "a.tga") == "tga" and image.sniff_image(tga, "a") is None


# ================================================================================ VTK .vti
def _vti_blocks(raw, hdt, compress, bsize=997):
    if not compress:
        return np.array([len(raw)], hdt).tobytes(), raw
    chunks = [raw[i:i + bsize] for i in range(0, len(raw), bsize)]
    comp = [zlib.compress(c) for c in chunks]
    last = len(chunks[-1]) if len(chunks[-1]) != bsize else 0
    head = np.array([len(chunks), bsize, last] + [len(c) for c in comp], hdt).tobytes()
    return head, b"".join(comp)


def write_vti(path, a, origin=(0, 0, 0), spacing=(1, 1, 1), direction=None, encoding="raw",
              compress=False, header="UInt32", cell=False, name="density", vtype="Float32"):
    """A .vti written by hand, as VTK's XML writer lays it out: ``a`` (nx, ny, nz) point (or
    cell) values; ``encoding`` ascii | binary (inline base64) | raw | base64 (appended)."""
    dt = {"Float32": "<f4", "Float64": "<f8", "UInt8": "u1", "Int16": "<i2"}[vtype]
    hdt = "<u4" if header == "UInt32" else "<u8"
    npts = tuple(n + 1 for n in a.shape) if cell else a.shape
    ext = " ".join(f"0 {n - 1}" for n in npts)
    flat = np.ascontiguousarray(a.transpose(2, 1, 0)).astype(dt)   # x fastest
    raw = flat.tobytes()
    d = "" if direction is None else \
        ' Direction="' + " ".join(str(float(v)) for v in np.asarray(direction).ravel()) + '"'
    comp = ' compressor="vtkZLibDataCompressor"' if compress else ""
    appended = b""
    if encoding == "ascii":
        body = " ".join(repr(float(v)) for v in flat.ravel())
        da = f'<DataArray type="{vtype}" Name="{name}" format="ascii">{body}</DataArray>'
    else:
        head, data = _vti_blocks(raw, hdt, compress)
        if compress:
            b64 = base64.b64encode(head) + base64.b64encode(data)
        else:
            b64 = base64.b64encode(head + data)
        if encoding == "binary":
            da = (f'<DataArray type="{vtype}" Name="{name}" format="binary">\n{b64.decode()}\n'
                  "</DataArray>")
        else:
            appended = head + data if encoding == "raw" else b64
            da = f'<DataArray type="{vtype}" Name="{name}" format="appended" offset="0"/>'
    tag = "CellData" if cell else "PointData"
    xml = (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" '
           f'byte_order="LittleEndian" header_type="{header}"{comp}>\n'
           f'<ImageData WholeExtent="{ext}" Origin="{" ".join(map(str, origin))}" '
           f'Spacing="{" ".join(map(str, spacing))}"{d}>\n<Piece Extent="{ext}">\n'
           f'<{tag} Scalars="{name}">\n{da}\n</{tag}>\n</Piece>\n</ImageData>\n')
    out = xml.encode()
    if encoding in ("raw", "base64"):
        out += f'<AppendedData encoding="{encoding}">\n_'.encode() + appended + \
            b"\n</AppendedData>\n"
    out += b"</VTKFile>\n"
    with open(path, "wb") as f:
        f.write(out)
    return str(path)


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


# ================================================================================ dispatch
def test_detect_by_content_not_extension(tmp_path):
    nib = lib("nibabel")
    # a NIfTI file named .map is read as NIfTI; a map named .nii as a map
    v = blob((5, 5, 5))
    p = str(tmp_path / "really_nifti.map")
    nib.save(nib.Nifti1Image(v, np.eye(4)), str(tmp_path / "x.nii"))
    os.rename(str(tmp_path / "x.nii"), p)
    assert formats.detect(p) == "nifti"
    q = write_mrc(tmp_path / "x.mrc", v)
    os.rename(q, str(tmp_path / "really_map.nii"))
    assert formats.detect(str(tmp_path / "really_map.nii")) == "mrc"
    (tmp_path / "junk.bin").write_bytes(b"\x00" * 2000)
    with pytest.raises(ReadError, match="not a volume file"):
        formats.detect(str(tmp_path / "junk.bin"))
    assert formats.detect(CTHEAD) == "stack" if CTHEAD else True


def test_every_format_describes_itself(tmp_path):
    nib = lib("nibabel")
    lib("tifffile")
    v = blob((5, 6, 7))
    paths = [write_mrc(tmp_path / "d.mrc", np.ascontiguousarray(v.transpose(2, 1, 0))),
             write_vti(tmp_path / "d.vti", v)]
    nib.save(nib.Nifti1Image(v, np.eye(4)), str(tmp_path / "d.nii"))
    paths.append(str(tmp_path / "d.nii"))
    for p in paths:
        info = formats.inspect(p)
        assert tuple(info["shape"]) == (5, 6, 7), (p, info)
        assert formats.describe(info).startswith(info["format"])
        assert formats.read(p).shape == (5, 6, 7)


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


# ===================================================================== damaged files, fuzzed
def _fuzz_harness():
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import fuzz_child
    return fuzz_child


def test_fuzzed_files_read_or_raise_read_error(tmp_path, capsys):
    """Damaged files of every format (bit flips, truncation, hostile 32-bit header values, byte
    overwrites, and for gzip seeds the same inside the compression), through the shared harness
    (tests/io/fuzz_child.py): children under an address-space limit, a line per case, so a crash
    or a hang is the case's own outcome, with the VDB and image fuzzing's outcome classes. Each
    must read or raise ReadError naming the file, never another exception, a crash or a hang.

    Seeds: MRC plain and gzip, NIfTI plain, gzip and 4D, OME-TIFF, .vti appended zlib, raw and
    base64, a DICOM series with one slice damaged (Part 10, and legacy files without the
    preamble). PTREE_FORMAT_FUZZ_CASES sets the cases per seed (default 40: 440 cases, ~7 s), PTREE_FUZZ_MEM_MIB the child's limit (2048),
    PTREE_FUZZ_REPORT=1 writes the table into docs/reliability.md."""
    for name in ("mrcfile", "nibabel", "tifffile", "pydicom"):
        lib(name)
    fz = _fuzz_harness()
    n = int(os.environ.get("PTREE_FORMAT_FUZZ_CASES", 40))
    seed = int(os.environ.get("PTREE_FUZZ_SEED", 1))
    bases = fz.make_format_bases(str(tmp_path / "bases"))
    for name, b in bases.items():        # every seed itself reads
        if b["series"] is None:
            formats.read(str(tmp_path / "bases" / name))
    for folder in ("dcm", "dcm_raw"):
        formats.read(str(tmp_path / "bases" / folder))
    cases = fz.make_format_cases(bases, n, seed)
    assert {c["fmt"] for c in cases} == {"mrc", "nifti", "tiff", "vti", "dicom"}
    results = fz.run_cases(cases, str(tmp_path / "work"),
                           mem_mib=int(os.environ.get("PTREE_FUZZ_MEM_MIB", 2048)),
                           jobs=int(os.environ.get("PTREE_FUZZ_JOBS", 1)))
    import numpy
    md = fz.format_table(cases, results, f"Python {sys.version.split()[0]}, numpy "
                         f"{numpy.__version__}: seed {seed}, {n} cases per seed file")
    with capsys.disabled():
        print("\n" + md)
    if os.environ.get("PTREE_FUZZ_REPORT") == "1":
        fz.write_report("formats", md)
    bad = fz.failures(cases, results)
    assert not bad, "\n".join(fz.describe_failure(c, r) for c, r in bad[:20])
