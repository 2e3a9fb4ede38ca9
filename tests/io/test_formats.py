"""Detection and dispatch (``ptree_addon.io.formats``), bpy-free: a file's format by its
content, not its name; every format describes itself; a folder is an image stack by its files'
content; and damaged files of every format, fuzzed through the shared harness
(``fuzz_child.py``), read or raise ReadError. The readers' own tests: test_mrc.py,
test_nifti.py, test_tiff.py, test_dicom.py, test_vti.py (shared writers: format_files.py)."""
import os
import sys
import zlib

import numpy as np
import pytest

from ptree_addon.io import formats
from ptree_addon.io.errors import ReadError
from tests.io.format_files import CTHEAD, blob, lib, write_mrc, write_vti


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
