"""Images and image stacks, the parts that need no Blender: file checks before Blender's loader
sees a file, one channel's values from a pixel array, where an image lies in space, and slices
assembled into a volume. ``ptree_addon.blender.read.image_read`` reads the datablocks (``Image.pixels``,
``bpy.data.images.load``, packed files) and calls these.

What ``Image.pixels`` holds (checked on the bpy 4.5 and 5.0 wheels):

* Byte images (8-bit PNG, BMP, JPEG, generated non-float): the stored 8-bit values / 255,
  *not* linearised: for an sRGB image these are the display-encoded values, whatever the
  colour-space setting. Alpha is straight.
* Float images (EXR, float TIFF, 16-bit PNG, generated float): scene-linear values. Blender
  linearises on load from the file's colour space (a 16-bit sRGB PNG arrives as linear light), and
  premultiplies RGB by alpha (non-colour data keeps the file's straight or premultiplied state;
  alpha mode Channel Packed / None leaves the channels independent).

What we do (``channel_values``): return the values *as the image encodes them*, so an 8-bit and
a 16-bit PNG of the same picture give the same grid. Byte images are used as stored; float images
in the 'sRGB' colour space are re-encoded with the sRGB curve (undoing Blender's linearisation);
other float images (EXR, 'Linear Rec.709', non-colour) stay linear. Premultiplied float RGB is
divided back by alpha, so ``invert`` and ``use_alpha`` mean the same for every image. Luminance
is the Rec. 709 weighted sum of those R, G, B values.
"""
from __future__ import annotations

import os
import re
import struct
from typing import Callable, Optional, Sequence

import numpy as np

from . import tiff
from .errors import ReadError
from .grid import Grid, check_budget, downsample as _downsample

__all__ = ["CHANNELS", "PLANES", "IMAGE_EXTENSIONS", "check_header", "check_file",
           "check_channel", "srgb_encode", "channel_values", "image_plane_matrix",
           "uv_affine_fit", "natural_key", "is_image_file", "sniff_image", "stack_files", "numbered_files",
           "stack_from_slices"]

CHANNELS = ("LUMINANCE", "R", "G", "B", "A")
PLANES = ("IMAGE", "UV")

_REC709 = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)

# Extensions Blender reads as still images; anything else in a slice folder (README, .txt,
# dimensions files) is skipped rather than failing the whole stack.
IMAGE_EXTENSIONS = frozenset((
    ".bmp", ".png", ".jpg", ".jpeg", ".jp2", ".j2c", ".tga", ".tif", ".tiff", ".exr", ".hdr",
    ".webp", ".dpx", ".cin", ".sgi", ".rgb", ".rgba", ".bw", ".psd", ".pdd", ".psb",
))


# --------------------------------------------------------------------------------------------
# Files Blender's own loader must not see (found by fuzzing, see docs/reliability.md)

# bpy 5.0.1 aborts the process (std::bad_alloc) loading a BMP some million pixels wide: it
# allocates ~800 bytes per pixel of width (8.4M wide failed under a 4 GiB limit, 16.7M under 12).
_MAX_BMP_SIDE = 1 << 20


def check_header(head: bytes, size: int, where: str) -> None:
    """Refuse a BMP whose header would crash Blender's loader: bpy 5.0.1 segfaults on a pixel
    offset past the end of the file and aborts the process on a width of millions of pixels,
    even a valid one (4.5 and 5.2 refuse both). So the offset must lie inside the file, the
    sides must be at most 2^20 and, uncompressed, the rows must fit in the file. Other formats
    go to Blender as they are (its PNG reader held up to the same fuzzing). ``head``: the
    file's first 64 bytes (or fewer), ``size``: its length, ``where``: what errors name."""
    if not head.startswith(b"BM"):
        return
    bad = "not a readable BMP file: "
    if len(head) < 26 or size < 26:
        raise ReadError(bad + f"it is truncated ({size} bytes)", where)
    off, dib = struct.unpack_from("<II", head, 10)
    if dib < 12 or 14 + dib > size or (dib > 12 and len(head) < 34):
        raise ReadError(bad + f"its header is truncated or corrupt (header size {dib})", where)
    if not 14 + dib <= off < size:
        raise ReadError(bad + f"its pixel data offset ({off}) lies outside the file ({size} "
                        "bytes)", where)
    if dib == 12:                                       # OS/2 core header: 16-bit sides
        w, h, _, bpp = struct.unpack_from("<HHHH", head, 18)
        comp = 0
    else:
        w, h, _, bpp, comp = struct.unpack_from("<iiHHI", head, 18)
    if w <= 0 or h == 0 or w > _MAX_BMP_SIDE or abs(h) > _MAX_BMP_SIDE:
        raise ReadError(bad + f"its declared size {w} x {h} is implausible (corrupt?)", where)
    if comp in (0, 3, 6) and bpp in (1, 2, 4, 8, 16, 24, 32):   # uncompressed rows
        row = (w * bpp + 31) // 32 * 4
        need = off + row * (abs(h) - 1) + (w * bpp + 7) // 8    # the last row unpadded
        if need > size:
            raise ReadError(bad + f"{w} x {abs(h)} pixels of {bpp} bits need {need} bytes but "
                            f"the file has {size} (truncated or corrupt)", where)


def check_file(path: str) -> None:
    """``check_header`` on a file; ``ReadError`` if it cannot be read either."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
        size = os.path.getsize(path)
    except OSError as exc:
        raise ReadError(f"cannot read the image file: {exc}", path) from None
    check_header(head, size, path)


# --------------------------------------------------------------------------------------------
# Pixel values

def check_channel(channel: str, image_name: str = "", path: str = "") -> str:
    """``channel`` upper-cased, checked to be one of ``CHANNELS``; ``ReadError`` if not."""
    ch = str(channel).upper()
    if ch not in CHANNELS:
        which = f" for image {image_name!r}" if image_name else ""
        raise ReadError(f"unknown channel {channel!r}{which}; use one of {', '.join(CHANNELS)}",
                        path, str(channel))
    return ch


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear to sRGB-encoded (IEC 61966-2-1), in place; values outside [0, 1] follow the curve's
    linear segment below 0 and the power segment above 1."""
    lo = x <= 0.0031308
    hi = ~lo
    x[lo] *= 12.92
    x[hi] = 1.055 * np.power(x[hi], 1.0 / 2.4) - 0.055
    return x


def channel_values(px: np.ndarray, ch: str, *, is_float: bool, premultiplied: bool,
                   srgb: bool, use_alpha: bool, invert: bool, name: str = "",
                   path: str = "") -> np.ndarray:
    """One channel of a float32 pixel buffer ``px`` (height, width, channels), row 0 = the bottom
    (Blender's order), as float32 (width, height) in C order.

    ``ch``: a checked channel (see ``check_channel``). ``is_float``: a float image (its pixels
    are checked to be finite); ``premultiplied``: its float RGB is premultiplied by alpha;
    ``srgb``: its float RGB is linearised sRGB, to be encoded again. ``invert`` and
    ``use_alpha`` as for ``blender.image_read.image_values``; ``name``/``path`` name the image in
    errors.
    """
    h, w, c = px.shape
    if is_float:
        bad = ~np.isfinite(px).all(axis=2)
        if bad.any():
            rows, cols = np.nonzero(bad)
            raise ReadError(f"image {name!r} has {int(bad.sum())} pixels with non-finite "
                            f"(NaN/inf) values, the first at pixel ({int(cols[0])}, "
                            f"{int(rows[0])})", path, ch)

    if c >= 3:
        rgb = px[..., :3]
    else:  # grey (+ alpha) float buffers
        rgb = np.repeat(px[..., :1], 3, axis=2)
    alpha = px[..., 3] if c == 4 else (px[..., 1] if c == 2 else None)

    if ch == "A":
        v = np.ones((h, w), np.float32) if alpha is None else alpha.copy()
    else:
        if is_float and alpha is not None and premultiplied:
            # Back to straight colour so invert and the alpha product below are the same
            # operations as for byte images; fully transparent pixels stay 0.
            with np.errstate(divide="ignore", invalid="ignore"):
                rgb = np.where(alpha[..., None] > 0, rgb / alpha[..., None], 0.0)
            rgb = rgb.astype(np.float32, copy=False)
        if ch != "LUMINANCE":
            rgb = rgb[..., "RGB".index(ch):"RGB".index(ch) + 1]
        if is_float and srgb:
            # Encode before weighting, so luminance is the same sum as for the byte image.
            rgb = srgb_encode(np.maximum(rgb, 0.0))
        v = rgb @ _REC709 if ch == "LUMINANCE" else rgb[..., 0].copy()
    np.maximum(v, 0.0, out=v)
    if invert:
        v = 1.0 - np.minimum(v, 1.0)
    if use_alpha and alpha is not None and ch != "A":
        v = v * np.clip(alpha, 0.0, 1.0)
    # (height, width) with row 0 at the bottom -> (x, y) C-order.
    return np.ascontiguousarray(v.T, dtype=np.float32)


# --------------------------------------------------------------------------------------------
# Placement

def image_plane_matrix(w: int, h: int, pixel_aspect: float) -> np.ndarray:
    """Pixel index -> the XY plane, centred, 2 units high and 2*aspect wide."""
    a = (w / h) * pixel_aspect
    m = np.eye(4)
    m[0, 0] = 2.0 * a / w
    m[1, 1] = 2.0 / h
    m[0, 3] = -a
    m[1, 3] = -1.0
    return m


def uv_affine_fit(uv: np.ndarray, p: np.ndarray, name: str = "",
                  image_name: str = "") -> np.ndarray:
    """4x4 taking (u, v, n, 1) to the object's space, fitted by least squares to the UVs ``uv``
    (n, 2) of points ``p`` (n, 3) (a mesh's loops); the third column is the unit normal of the
    UV plane (so the matrix stays invertible). ``ReadError`` (naming the object ``name`` and the
    image) if the UVs are not one planar affine rectangle."""
    a_mat = np.column_stack([uv, np.ones(len(uv))])
    if np.linalg.matrix_rank(a_mat) < 3:
        raise ReadError(f"the UV map of {name!r} is degenerate (its UVs lie on a line)", "",
                        image_name)
    coef, *_ = np.linalg.lstsq(a_mat, p, rcond=None)      # (3, 3): rows u, v, 1
    resid = np.abs(a_mat @ coef - p).max()
    size = float(np.ptp(p, axis=0).max())
    if size <= 0 or resid > 1e-4 * size:
        raise ReadError(f"the UV map of {name!r} isn't a single planar affine rectangle (the "
                        f"best affine fit misses by {resid:.3g}, object size {size:.3g}); use "
                        f"plane 'IMAGE' or a flat, undistorted UV layout", "", image_name)
    eu, ev, t = coef
    n = np.cross(eu, ev)
    nn = np.linalg.norm(n)
    if nn == 0:
        raise ReadError(f"the UV map of {name!r} is degenerate", "", image_name)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = eu, ev, n / nn, t
    return m


# --------------------------------------------------------------------------------------------
# Stacks

def natural_key(s: str):
    """'2.bmp' before '10.bmp': digit runs compare as numbers."""
    return [(0, int(t), t) if t.isdigit() else (1, 0, t.lower())
            for t in re.split(r"(\d+)", s) if t]


# magic bytes of the still-image formats Blender reads (what ``sniff_image`` names)
_MAGICS = ((b"\x89PNG\r\n\x1a\n", "png"), (b"\xff\xd8\xff", "jpeg"), (b"BM", "bmp"),
           *((m, "tiff") for m in tiff.MAGICS), (b"v/1\x01", "exr"), (b"#?RADIANCE", "hdr"),
           (b"#?RGBE", "hdr"), (b"\x00\x00\x00\x0cjP  \r\n\x87\n", "jp2"),
           (b"\xffO\xffQ", "j2c"), (b"SDPX", "dpx"), (b"XPDS", "dpx"),
           (b"\x80\x2a\x5f\xd7", "cin"), (b"\x01\xda", "sgi"), (b"8BPS", "psd"))


def sniff_image(head: bytes, name: str = "") -> Optional[str]:
    """The still-image format of a file by its first bytes (PNG, JPEG, BMP, TIFF, EXR, HDR,
    JPEG 2000, DPX, Cineon, SGI, PSD; WebP by its RIFF form), or None. TGA has no magic number:
    a plausible TGA header (colour-map type 0/1, image type 1-3 or 9-11, 8-32 bits) with a
    ``.tga`` name. A BMP must also have a plausible header size, as "BM" opens text too."""
    for magic, fmt in _MAGICS:
        if head.startswith(magic):
            if fmt == "bmp" and not (len(head) >= 18 and
                                     int.from_bytes(head[14:18], "little") in (12, 40, 52, 56,
                                                                              64, 108, 124)):
                continue
            return fmt
    if head[:4] == b"RIFF" and head[8:12] == b"WEBP":
        return "webp"
    if name.lower().endswith(".tga") and len(head) >= 18 and head[1] in (0, 1) \
            and head[2] in (1, 2, 3, 9, 10, 11) and head[16] in (8, 15, 16, 24, 32):
        return "tga"
    return None


def is_image_file(path: str) -> bool:
    """A regular file with one of the ``IMAGE_EXTENSIONS``, or an image by its content
    (``sniff_image``: slices named without an extension)."""
    if not os.path.isfile(path):
        return False
    if os.path.splitext(path)[1].lower() in IMAGE_EXTENSIONS:
        return True
    try:
        with open(path, "rb") as f:
            return sniff_image(f.read(32), path) is not None
    except OSError:
        return False


def stack_files(source) -> tuple:
    """``(files, label)`` for a folder (its image files in natural order), a single file or a
    list of paths (in the order given)."""
    if isinstance(source, (str, os.PathLike)):
        folder = os.path.abspath(os.fspath(source))
        if not os.path.isdir(folder):
            if os.path.isfile(folder):
                return [folder], folder
            raise ReadError("image stack folder not found", folder)
        files = [os.path.join(folder, n) for n in sorted(os.listdir(folder), key=natural_key)]
        files = [f for f in files if is_image_file(f)]
        if not files:
            raise ReadError("no image files in the folder (looked for "
                            f"{', '.join(sorted(IMAGE_EXTENSIONS))})", folder)
        return files, folder
    files = [os.path.abspath(os.fspath(p)) for p in source]
    if not files:
        raise ReadError("the list of slice files is empty")
    return files, files[0]


def numbered_files(path: str, name: str) -> list:
    """The numbered siblings on disk of the file ``path`` of image sequence ``name`` (same prefix
    and suffix, any number in place of its last digit run), in numeric order."""
    folder, base = os.path.split(path)
    m = None
    for m in re.finditer(r"\d+", base):
        pass
    if m is None:
        raise ReadError(f"image sequence {name!r} has no frame number in its file name",
                        path)
    prefix, suffix = base[:m.start()], base[m.end():]
    pat = re.compile(re.escape(prefix) + r"(\d+)" + re.escape(suffix) + r"\Z")
    try:
        names = os.listdir(folder or ".")
    except OSError as exc:
        raise ReadError(f"cannot list the folder of image sequence {name!r}: {exc}",
                        path) from exc
    found = [(int(mm.group(1)), n) for n in names if (mm := pat.match(n))]
    found.sort()
    return [os.path.join(folder, n) for _, n in found]


def stack_from_slices(files: list, label, read_slice: Callable[[str], np.ndarray], ch: str, *,
                      voxel_size: Sequence[float] = (1.0, 1.0, 1.0),
                      budget: Optional[int] = None, downsample: int = 1,
                      center: bool = True) -> Grid:
    """Equally sized slices, ``read_slice(path)`` -> float32 (width, height) for each of
    ``files``, as a 3D ``Grid`` (width, height, len(files)) / ``downsample``, slice index = z.

    The budget is checked on the downsampled grid (from the first slice's size) before the
    other slices are read; they are then downsampled a block of ``downsample`` slices at a
    time, so the full-resolution volume is never held. ``voxel_size`` scales index space to
    world; the volume is centred at the origin if ``center``, else its corner sits there.
    """
    k = max(int(downsample), 1)
    vs = np.asarray(voxel_size, dtype=np.float64).reshape(-1)
    if vs.shape != (3,) or not np.all(np.isfinite(vs)) or np.any(vs <= 0):
        raise ReadError(f"voxel_size must be three positive numbers, got {voxel_size!r}",
                        str(label), ch)
    n = len(files)
    first = read_slice(files[0])
    w, h = first.shape
    out_shape = (-(-w // k), -(-h // k), -(-n // k))
    check_budget(out_shape, 4, budget, str(label), ch)
    out = np.empty(out_shape, dtype=np.float32)
    block = np.empty((w, h, min(k, n)), dtype=np.float32)
    fill = 0
    for idx, path in enumerate(files):
        sl = first if idx == 0 else read_slice(path)
        if sl.shape != (w, h):
            raise ReadError(f"slice {idx + 1} of {n} is {sl.shape[0]}x{sl.shape[1]}, but the "
                            f"stack's first slice {os.path.basename(files[0])!r} is {w}x{h}",
                            path, ch)
        block[:, :, fill] = sl
        fill += 1
        if fill == block.shape[2] or idx == n - 1:
            out[:, :, idx // k] = _downsample(block[:, :, :fill], k)[:, :, 0] if k > 1 \
                else block[:, :, 0]
            fill = 0

    m = np.diag([vs[0] * k, vs[1] * k, vs[2] * k, 1.0])
    if center:
        # Centre the full-resolution extent, so downsampling keeps the volume where it was.
        m[:3, 3] = -0.5 * vs * np.array([w, h, n], dtype=np.float64)
    return Grid(values=out, index_to_world=m, source=str(label), name=ch,
                meta={"files": list(files), "size": (w, h, n), "voxel_size": tuple(vs.tolist()),
                      "downsample": k})
