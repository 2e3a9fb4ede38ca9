"""Is it DICOM? The sniffs ``formats`` detects a file or folder by, and the series reader
uses to pick files: a Part 10 file ("DICM" after the preamble), or a legacy dataset without
the preamble that pydicom, forced, reads as a placed image."""
from __future__ import annotations

from . import common
from .errors import ReadError

FMT = "DICOM"
RAW_REQUIRED = ("Rows", "Columns", "ImagePositionPatient")   # a preamble-less file's proof


def looks_like(head: bytes) -> bool:
    """A DICOM Part 10 file: "DICM" after the 128-byte preamble."""
    return head[128:132] == b"DICM"


_VRS = frozenset(b"AE AS AT CS DA DS DT FL FD IS LO LT OB OD OF OL OV OW PN SH SL SQ SS ST SV "
                 b"TM UC UI UL UN UR US UT UV".split())


def looks_like_raw(head: bytes) -> bool:
    """A legacy DICOM dataset without the 128-byte preamble and "DICM" (ACR-NEMA style, old
    scanners' exports): it starts with an element of group 0x0002 or 0x0008 (file meta or
    identifying), in explicit VR (a known two-letter VR) or implicit VR (a plausible length),
    little endian. A sniff only: such a file is kept when pydicom, forced, finds Rows, Columns
    and ImagePositionPatient in it."""
    if len(head) < 12:
        return False
    group, element = int.from_bytes(head[0:2], "little"), int.from_bytes(head[2:4], "little")
    if group not in (0x0002, 0x0008) or element > 0x1200:
        return False
    if head[4:6] in _VRS:
        return True
    length = int.from_bytes(head[4:8], "little")
    return length < 1 << 16 and length != 0xFFFFFFFF


def raw_image(path: str) -> bool:
    """A preamble-less file that pydicom (forced) reads as an image that can be placed."""
    try:
        pydicom = common.library("pydicom", FMT, path)
        with common.reading(FMT, path, what="read the header of"):
            ds = pydicom.dcmread(path, stop_before_pixels=True, force=True)
            return all(t in ds for t in RAW_REQUIRED)
    except ReadError:
        return False


def folder_has_dicom(folder: str, limit: int = 64) -> bool:
    """Whether a folder holds DICOM files (the first ``limit`` regular files are sniffed)."""
    def dicom(head: bytes, f: str) -> bool:
        return looks_like(head) or looks_like_raw(head) and raw_image(f)
    try:
        return common.any_file_head(folder, 132, dicom, limit)
    except OSError:
        return False
