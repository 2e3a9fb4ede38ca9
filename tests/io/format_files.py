"""What the scientific-volume reader tests share (tests/io/test_mrc.py, test_nifti.py,
test_tiff.py, test_dicom.py, test_vti.py, test_formats.py and test_common.py; also
tests/io/fuzz_child.py's seed files, tests/blender/test_formats_blender.py and
tests/benchmarks/formats.py): the test files' writers and the checks every reader passes.

Every test file is written by the format's own library (mrcfile.new, nibabel.save,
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
import zlib

import numpy as np
import pytest

from ptree_addon.sampling import convergence, pipeline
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
    # exact bin masses (a voxel across a bin edge shares its mass; tests/sampling/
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


def gzip_bomb(raw: bytes, path, zeros_member):
    path.write_bytes(gzip.compress(raw) + zeros_member)
    return str(path)


def peak_traced(fn):
    """(result, peak bytes numpy and Python allocated during fn): tracemalloc sees numpy's
    buffers and bytearrays, so a decompress-it-all reader shows its 512 MiB here."""
    import tracemalloc
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def sheared_affine():
    c, s = np.cos(0.4), np.sin(0.4)
    a = np.array([[2.0 * c, -3.0 * s, 0.1, -40.0],
                  [2.0 * s, 3.0 * c, 0.0, 12.5],
                  [0.0, 0.2, 4.0, 7.0],
                  [0, 0, 0, 1]])
    return a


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


def strip_preamble(path, implicit=True):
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
